//! Unit tests of the rotor node: frames in, frames out, time passed in.

use super::*;

fn node_id() -> NodeId {
    NodeId::new(5).unwrap()
}

#[test]
fn boots_with_boot_up_message() {
    let mut n = RotorNode::new(RotorSettings::paper(node_id(), Timing::Lockstep)).unwrap();
    let out = n.poll(Duration::ZERO);
    assert_eq!(out.as_slice()[0], CanFrame::new(0x705, &[0]).unwrap());
    assert_eq!(n.nmt_state(), NmtState::PreOperational);
}

#[test]
fn runs_in_a_thread_on_the_memory_bus() {
    use crate::bus::memory::MemoryHub;
    use crate::bus::{BusEvent, CanBus};
    let (rotor_end, mut host) = MemoryHub::pair(256);
    let h = spawn_on_bus(rotor_end, RotorSettings::paper(node_id(), Timing::RealTime)).unwrap();
    let first = host.recv(Duration::from_secs(5)).unwrap();
    assert_eq!(
        first,
        Some(BusEvent::Frame(CanFrame::new(0x705, &[0]).unwrap()))
    );
    let stats = h.stop().unwrap();
    assert_eq!(stats.dropped, 0);
}
