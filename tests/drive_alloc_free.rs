//! The drive's cyclic path (begin_cycle, await_feedback, send_command) allocates nothing: a
//! counting global allocator watches 1000 cycles on the in-memory bus against the fake slave.
//! The slave runs in its own thread and may allocate; only this thread's allocations count.

#[path = "drive_support/fake.rs"]
mod fake;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fracaxis::bus::memory::MemoryHub;
use fracaxis::canopen::NodeId;
use fracaxis::drive::{monotonic_clock, Drive, DriveSettings, Feedback};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static WATCHED: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    // `try_with`: the slot may be gone while a thread exits.
    if WATCHED.try_with(|w| w.get()).unwrap_or(false) {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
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
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let mut drive = Drive::bring_up(host, settings, monotonic_clock()).unwrap();
    let mut clock = monotonic_clock();
    drive
        .run_until_enabled(&mut clock, Duration::from_millis(2))
        .unwrap();
    // The RT thread's clock: Instant, read without allocating.
    let origin = Instant::now();
    let mut rt_clock = move || origin.elapsed();
    let mut fresh = 0;
    // The counter counts: one box is two events (alloc + dealloc).
    WATCHED.with(|w| w.set(true));
    drop(std::hint::black_box(Box::new(7u64)));
    WATCHED.with(|w| w.set(false));
    assert_eq!(ALLOCS.swap(0, Ordering::SeqCst), 2);
    WATCHED.with(|w| w.set(true));
    for k in 0..1000i32 {
        let now = rt_clock();
        drive.begin_cycle(now).unwrap();
        if let Feedback::Fresh(_) = drive.await_feedback(&mut rt_clock).unwrap() {
            fresh += 1;
        }
        drive.send_command((k % 100) as i16).unwrap();
    }
    WATCHED.with(|w| w.set(false));
    let n = ALLOCS.load(Ordering::SeqCst);
    knobs.stop.store(true, Ordering::SeqCst);
    t.join().unwrap();
    assert_eq!(fresh, 1000);
    assert_eq!(n, 0, "{n} allocations in 1000 cycles");
}
