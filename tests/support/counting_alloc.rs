//! A counting global allocator for the "allocates nothing" tests. It counts the allocations,
//! reallocations and frees the *current thread* makes while counting is on, so other threads (a
//! virtual rotor, a fake slave, the test harness) may allocate freely meanwhile.
//!
//! Include it with `#[path = "support/counting_alloc.rs"] mod counting_alloc;`: it installs itself
//! as the test binary's global allocator.
#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The allocator: the system's, with a per-thread tally.
pub struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static EVENTS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the thread-local slots may be gone while a thread exits.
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
static GLOBAL: Counting = Counting;

/// Start counting this thread's allocation events from zero.
pub fn start() {
    EVENTS.with(|e| e.set(0));
    COUNTING.with(|c| c.set(true));
}

/// Stop counting; this thread's allocation events since [`start`].
pub fn stop() -> u64 {
    COUNTING.with(|c| c.set(false));
    EVENTS.with(|e| e.get())
}

/// Run `f` on this thread and count its allocation events.
pub fn count<R>(f: impl FnOnce() -> R) -> (R, u64) {
    start();
    let r = f();
    (r, stop())
}
