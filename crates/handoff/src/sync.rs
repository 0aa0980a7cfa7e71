//! The atomics, `Arc` and `UnsafeCell` the channels use: the standard library's, or loom's
//! model-checked ones when built with `--cfg fracaxis_loom` (`scripts/loom`). Nothing else in the
//! crate names `std::sync` or `std::cell` directly, so what loom checks is what runs.

#[cfg(fracaxis_loom)]
pub(crate) use loom::{
    cell::UnsafeCell,
    sync::{
        atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering},
        Arc,
    },
};
#[cfg(not(fracaxis_loom))]
pub(crate) use std::sync::{
    atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering},
    Arc,
};

/// `std::cell::UnsafeCell` with loom's access API (`with`, `with_mut`): loom's cell records
/// every access to check it against the atomics' happens-before; this one compiles to the
/// plain pointer.
#[cfg(not(fracaxis_loom))]
#[derive(Debug)]
pub(crate) struct UnsafeCell<T>(std::cell::UnsafeCell<T>);

#[cfg(not(fracaxis_loom))]
impl<T> UnsafeCell<T> {
    pub(crate) const fn new(value: T) -> Self {
        Self(std::cell::UnsafeCell::new(value))
    }

    /// `f` with a pointer for reading.
    #[inline(always)]
    pub(crate) fn with<R>(&self, f: impl FnOnce(*const T) -> R) -> R {
        f(self.0.get())
    }

    /// `f` with a pointer for writing.
    #[inline(always)]
    pub(crate) fn with_mut<R>(&self, f: impl FnOnce(*mut T) -> R) -> R {
        f(self.0.get())
    }
}
