//! The drive's cyclic path (begin_cycle, await_feedback, send_command) allocates nothing: a
//! counting global allocator watches 1000 cycles on the in-memory bus against the fake slave.
//! The slave runs in its own thread and may allocate; only this thread's allocations count.

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
#[path = "support/fake_drive.rs"]
mod fake;

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fracaxis::bus::memory::MemoryHub;
use fracaxis::canopen::NodeId;
use fracaxis::drive::{Drive, DriveSettings, Feedback};

#[test]
fn cyclic_exchange_allocates_nothing() {
    let node = NodeId::new(3).unwrap();
    let knobs = Arc::new(fake::Knobs::default());
    let (host, slave) = MemoryHub::pair(256);
    let t = fake::spawn(slave, node, knobs.clone());
    let settings = DriveSettings {
        node_id: node,
        drive_heartbeat_ms: 20,
        host_heartbeat_ms: 20,
        heartbeat_timeout_factor: 10,
        tpdo_timeout: Duration::from_millis(50),
        ..DriveSettings::default()
    };
    let mut drive = Drive::bring_up(host, settings, fracaxis::rt::monotonic).unwrap();
    let mut clock = fracaxis::rt::monotonic;
    drive
        .run_until_enabled(&mut clock, Duration::from_millis(2))
        .unwrap();
    // The RT thread's clock: Instant, read without allocating.
    let origin = Instant::now();
    let mut rt_clock = move || origin.elapsed();
    let mut fresh = 0;
    // The counter counts: one box is two events (alloc + dealloc).
    let ((), boxed) = counting_alloc::count(|| drop(std::hint::black_box(Box::new(7u64))));
    assert_eq!(boxed, 2);
    counting_alloc::start();
    for k in 0..1000i32 {
        let now = rt_clock();
        drive.begin_cycle(now).unwrap();
        if let Feedback::Fresh(_) = drive.await_feedback(&mut rt_clock).unwrap() {
            fresh += 1;
        }
        drive.send_command((k % 100) as i16).unwrap();
    }
    let n = counting_alloc::stop();
    knobs.stop.store(true, Ordering::SeqCst);
    t.join().unwrap();
    assert_eq!(fresh, 1000);
    assert_eq!(n, 0, "{n} allocations in 1000 cycles");
}
