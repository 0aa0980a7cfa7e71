//! The RT cycle of the daemon — SYNC, TPDO1, servo, law, RPDO1, telemetry — allocates nothing:
//! a counting global allocator counts this thread's allocations while the cycle runs the paper's
//! move (and holds, takes requests and new gains) over the in-memory bus against the virtual
//! rotor's node in its own thread.

mod rig;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use fracaxis::axis::{AxisEvent, AxisRequest, Telemetry};
use fracaxis::control::{Gains, TuneSpec};
use fracaxis::rotor::FaultInjection;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static EVENTS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        let _ = EVENTS.try_with(|e| e.set(e.get() + 1));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn the_axis_cycle_allocates_nothing() {
    let c = rig::preset("piidd-h.toml");
    let mut r = rig::rig(&c, FaultInjection::default(), f64::INFINITY);
    let enabled = |t: &Telemetry| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::Enabled,
                ..
            }
        )
    };
    assert!(r.run_until(200, enabled).0);
    let new_gains = Gains::Piidd(
        fracaxis::control::tuning::tune(&TuneSpec {
            rho: 6.0,
            ..c.controller.tune.unwrap()
        })
        .unwrap(),
    );

    // Count only the cycles: the test's own draining of telemetry is outside the window.
    let mut events = 0;
    let mut cycles = 0;
    for k in 0..1500u32 {
        match k {
            10 => assert!(r.requests.push(AxisRequest::Move {
                target: 80.0,
                id: 1,
                record_samples: 0,
            })),
            400 => r.gains.publish(new_gains),
            700 => assert!(r.requests.push(AxisRequest::Stop)),
            800 => assert!(r.requests.push(AxisRequest::Move {
                target: -20.0,
                id: 2,
                record_samples: 0,
            })),
            _ => {}
        }
        EVENTS.with(|e| e.set(0));
        COUNTING.with(|f| f.set(true));
        r.step();
        COUNTING.with(|f| f.set(false));
        let n = EVENTS.with(|e| e.get());
        if n > 0 {
            eprintln!("cycle {k}: {n} allocation events");
        }
        events += n;
        cycles += 1;
        let _ = r.telemetry.drain().count();
    }
    assert_eq!(cycles, 1500);
    assert_eq!(
        events, 0,
        "allocations, reallocations or frees in the RT cycle"
    );
}

#[test]
fn the_counter_sees_allocations() {
    COUNTING.with(|f| f.set(true));
    EVENTS.with(|e| e.set(0));
    let v: Vec<u64> = (0..10).collect();
    COUNTING.with(|f| f.set(false));
    assert_eq!(v.len(), 10);
    assert!(EVENTS.with(|e| e.get()) >= 1);
}
