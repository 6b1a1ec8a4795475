//! A global allocator that counts live bytes, keeps the peak and the largest single request of
//! the current input, and refuses (returns null for) any request that would take the bytes live
//! above the current input's bound.
//!
//! A refused *fallible* allocation (`Vec::try_reserve`) reaches the reader as an error, and the
//! runner reports the input as over the bound all the same (it tried); a refused *infallible* one
//! makes std abort the process with "memory allocation of N bytes failed" (stable Rust cannot
//! turn that into a panic), which fails the test or the bench run loudly, the input left on disk.
//! Either way no input can take more than the bound of the machine's memory.

#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

/// The counting allocator (over [`System`]); `lib.rs` installs it as the global allocator.
pub struct Tracking;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
static LARGEST: AtomicUsize = AtomicUsize::new(0);
/// Live bytes above which a request is refused (`usize::MAX`: no bound armed).
static CEILING: AtomicUsize = AtomicUsize::new(usize::MAX);
/// The largest refused request of the current input (0: none).
static REFUSED: AtomicUsize = AtomicUsize::new(0);

impl Tracking {
    /// Accounts `size` more live bytes; false (nothing accounted) if that passes the ceiling.
    #[inline]
    fn grow(size: usize) -> bool {
        let before = LIVE.fetch_add(size, Relaxed);
        let now = before.saturating_add(size);
        if now > CEILING.load(Relaxed) {
            LIVE.fetch_sub(size, Relaxed);
            REFUSED.fetch_max(size, Relaxed);
            return false;
        }
        PEAK.fetch_max(now, Relaxed);
        LARGEST.fetch_max(size, Relaxed);
        true
    }
}

// SAFETY: every call is forwarded to `System` with the caller's layout; the wrapper only keeps
// counters (atomics, no allocation, no unwinding) and may return null, which GlobalAlloc allows.
unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !Self::grow(layout.size()) {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.alloc(layout) };
        if p.is_null() {
            LIVE.fetch_sub(layout.size(), Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !Self::grow(layout.size()) {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.alloc_zeroed(layout) };
        if p.is_null() {
            LIVE.fetch_sub(layout.size(), Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let old = layout.size();
        if new_size > old && !Self::grow(new_size - old) {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if p.is_null() {
            if new_size > old {
                LIVE.fetch_sub(new_size - old, Relaxed);
            }
        } else if new_size < old {
            LIVE.fetch_sub(old - new_size, Relaxed);
        }
        p
    }
}

/// What one input did to the heap.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InputMemory {
    /// Peak live bytes above those live when the input started.
    pub peak_bytes: usize,
    /// The largest single request (bytes).
    pub largest_bytes: usize,
    /// The largest request refused for passing the bound (0: none).
    pub refused_bytes: usize,
}

/// Starts accounting one input: from now on at most `bound` bytes more than are live now may be
/// live. Returns the baseline for [`end_input`].
pub fn begin_input(bound: usize) -> usize {
    let base = LIVE.load(Relaxed);
    PEAK.store(base, Relaxed);
    LARGEST.store(0, Relaxed);
    REFUSED.store(0, Relaxed);
    CEILING.store(base.saturating_add(bound), Relaxed);
    base
}

/// Ends the input begun at `base`: disarms the bound and returns what the input did.
pub fn end_input(base: usize) -> InputMemory {
    CEILING.store(usize::MAX, Relaxed);
    InputMemory {
        peak_bytes: PEAK.load(Relaxed).saturating_sub(base),
        largest_bytes: LARGEST.load(Relaxed),
        refused_bytes: REFUSED.load(Relaxed),
    }
}

/// Bytes live now (all threads).
pub fn live_bytes() -> usize {
    LIVE.load(Relaxed)
}
