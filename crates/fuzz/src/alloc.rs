//! The peak-allocation guard: a counting global allocator over [`System`].
//!
//! A binary or test opts in with
//!
//! ```
//! #[global_allocator]
//! static ALLOC: radarloc_fuzz::CountingAlloc = radarloc_fuzz::CountingAlloc;
//! # fn main() {
//! #     let (v, peak) = radarloc_fuzz::measure(1 << 20, "doc", 0, || vec![0u8; 4096]);
//! #     assert!(peak >= 4096 && v.len() == 4096);
//! # }
//! ```
//!
//! (a global allocator can only be a `static`: the one process-wide item of the crate,
//! confined to the fuzz binary and its test). [`measure`] then runs a closure with a
//! **budget**: it returns the peak number of bytes the closure's thread held at once
//! beyond what it held before, and the allocator refuses any single request larger than
//! the budget while the closure runs. Stable Rust has no way to fail such a request
//! gracefully (`set_alloc_error_hook` is unstable), so a refused request aborts the
//! process as an out-of-memory would, but first prints which allocation was refused (with
//! no allocation of its own), and the run can be replayed from its seed. A request under
//! the budget that makes the peak exceed it is reported by [`measure`], so the caller
//! records the input as a failure.
//!
//! Counts are per thread (each fuzzing thread measures its own calls); without
//! [`measure`] the allocator only counts. While the thread panics, nothing is refused and
//! the peak is not raised: the panic hook's allocations (message, backtrace symbols) are
//! not the reader's, and the panic is reported as one.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Write;

/// The counting allocator (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

thread_local! {
    /// Bytes this thread allocated and has not freed (frees of other threads' blocks count
    /// here too, hence signed).
    static LIVE: Cell<isize> = const { Cell::new(0) };
    /// Highest `LIVE` since the last reset.
    static PEAK: Cell<isize> = const { Cell::new(0) };
    /// Largest single request allowed (`usize::MAX`: no limit).
    static LIMIT: Cell<usize> = const { Cell::new(usize::MAX) };
    /// What a refusal prints: the fuzz target and iteration being run.
    static LABEL: Cell<(&'static str, u64)> = const { Cell::new(("", 0)) };
}

fn counted(delta: isize) {
    let _ = LIVE.try_with(|live| {
        let now = live.get().saturating_add(delta);
        live.set(now);
        // What the panic machinery allocates (message, backtrace symbols) is not the
        // reader's: a panic is reported as such.
        if !std::thread::panicking() {
            let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
        }
    });
}

/// Whether a request of `size` bytes may be served; prints why not when it may not.
fn admit(size: usize) -> bool {
    let limit = LIMIT.try_with(Cell::get).unwrap_or(usize::MAX);
    if size <= limit || std::thread::panicking() {
        return true;
    }
    let (target, iteration) = LABEL.try_with(Cell::get).unwrap_or(("", 0));
    // No formatting machinery that allocates: digits into a stack buffer.
    let mut err = std::io::stderr().lock();
    let _ = err.write_all(b"\nradarloc-fuzz: target ");
    let _ = err.write_all(target.as_bytes());
    let _ = err.write_all(b", iteration ");
    let _ = err.write_all(decimal(iteration as u128).as_slice());
    let _ = err.write_all(b": one allocation of ");
    let _ = err.write_all(decimal(size as u128).as_slice());
    let _ = err.write_all(b" bytes is over the budget of ");
    let _ = err.write_all(decimal(limit as u128).as_slice());
    let _ = err.write_all(
        b" bytes: refused (the process now aborts); `--replay` this iteration to save the input\n",
    );
    false
}

/// `n` in decimal, in a fixed buffer.
fn decimal(mut n: u128) -> DecimalBuf {
    let mut buf = DecimalBuf {
        digits: [0; 40],
        start: 40,
    };
    loop {
        buf.start -= 1;
        buf.digits[buf.start] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    buf
}

struct DecimalBuf {
    digits: [u8; 40],
    start: usize,
}

impl DecimalBuf {
    fn as_slice(&self) -> &[u8] {
        &self.digits[self.start..]
    }
}

// SAFETY: every method forwards to `System` with the caller's layout and pointer; the
// counting touches only thread-local `Cell`s (const-initialised, without destructors, so
// accessing them never allocates) and never unwinds.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded unchanged; the caller upholds `alloc`'s contract.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            counted(layout.size() as isize);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded unchanged.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            counted(layout.size() as isize);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged; `ptr` came from this allocator, i.e. from `System`.
        unsafe { System.dealloc(ptr, layout) };
        counted(-(layout.size() as isize));
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > layout.size() && !admit(new_size) {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded unchanged.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            counted(new_size as isize - layout.size() as isize);
        }
        p
    }
}

/// Runs `f` on this thread with single requests over `budget` bytes refused (labelled
/// `target`, `iteration` in the message), and returns its result with the peak number of
/// bytes held at once beyond those held before the call. Without [`CountingAlloc`] as the
/// global allocator the peak is 0.
pub fn measure<T>(
    budget: usize,
    target: &'static str,
    iteration: u64,
    f: impl FnOnce() -> T,
) -> (T, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    LABEL.with(|l| l.set((target, iteration)));
    let previous = LIMIT.with(|l| l.replace(budget));
    let out = f();
    LIMIT.with(|l| l.set(previous));
    let peak = PEAK.with(Cell::get);
    (out, peak.saturating_sub(base).max(0) as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimal_digits() {
        assert_eq!(decimal(0).as_slice(), b"0");
        assert_eq!(decimal(858_993_458_800).as_slice(), b"858993458800");
        assert_eq!(
            decimal(u128::MAX).as_slice(),
            b"340282366920938463463374607431768211455"
        );
    }
}
