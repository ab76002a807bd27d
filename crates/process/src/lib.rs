//! Process-wide settings that the project's binaries (`cargo xtask …`, the sparse benchmark)
//! make first thing in `main`, so that what the benchmarks measure is what the commands run.
//!
//! Both settings change the whole process, which is why no library crate makes them on its
//! own: a program that embeds the radarloc crates decides for itself (and can call
//! [`apply_defaults`] the same way).
//!
//! - **candle's element-wise pool off** ([`default_candle_threads`]): candle 0.11.1 runs every
//!   element-wise op of ≥ 64 Ki elements (among them the `zeros_like` and `add` its backprop
//!   does for every node's input gradients) on its own "barrier pool" of
//!   `CANDLE_NUM_THREADS − 1` threads (default: rayon's thread count), whose workers spin
//!   25 000 iterations after each op — on the same cores as the rayon workers that run this
//!   project's kernels. With `CANDLE_NUM_THREADS=1` those ops run on the calling thread; the
//!   RadarLoc and MinkLoc training steps were faster that way at 2 threads (RadarLoc's
//!   batch-16 step 207–221 ms instead of 223–229 ms, MinkLoc's batch-8 step 407–480 ms
//!   instead of 522–536 ms), and a short spin limit with the pool on was slower again. Rayon's
//!   own thread count (`RAYON_NUM_THREADS`) is not touched.
//! - **freed memory kept** ([`keep_freed_memory`], glibc only): by default glibc serves blocks
//!   above a dynamic threshold (≤ 32 MiB) with fresh mappings and hands the heap's free top back
//!   to the kernel once it exceeds twice that threshold. The training steps allocate and free
//!   buffers of several MB per op, so every step page-faulted those pages in again. A fixed
//!   32 MiB mmap threshold and a 1 GiB trim threshold let the next step reuse them, at ≈ 5 %
//!   more peak memory.
//!
//! Each setting is skipped when the user already chose through the environment
//! (`CANDLE_NUM_THREADS`; `GLIBC_TUNABLES`, `MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_`).

/// What [`apply_defaults`] left in force, for a run's log or a benchmark's summary line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Applied {
    /// The value of `CANDLE_NUM_THREADS` after the call.
    pub candle_threads: String,
    /// The allocator policy in force, in words.
    pub malloc: &'static str,
}

/// Makes both settings (see the crate docs) and says what is in force.
///
/// # Safety
/// Call it before any other thread of the process exists (first thing in `main`): it writes
/// the environment, which is not synchronised with concurrent readers, and sets glibc's
/// allocator parameters.
pub unsafe fn apply_defaults() -> Applied {
    // SAFETY: the caller guarantees the process is still single-threaded.
    unsafe {
        default_candle_threads();
        Applied {
            candle_threads: std::env::var("CANDLE_NUM_THREADS").unwrap_or_default(),
            malloc: keep_freed_memory(),
        }
    }
}

/// Sets `CANDLE_NUM_THREADS=1` unless the user set it (candle reads it when it first builds
/// its pool, later).
///
/// # Safety
/// As [`apply_defaults`]: no other thread may exist yet.
pub unsafe fn default_candle_threads() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}

/// Keeps freed memory in the process (glibc: fixed 32 MiB mmap threshold, 1 GiB trim
/// threshold) unless malloc is tuned through the environment. Returns the policy in force.
///
/// # Safety
/// As [`apply_defaults`]: no other thread may exist yet.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub unsafe fn keep_freed_memory() -> &'static str {
    use std::os::raw::c_int;
    // glibc's <malloc.h>
    const M_TRIM_THRESHOLD: c_int = -1;
    const M_MMAP_THRESHOLD: c_int = -3;
    extern "C" {
        fn mallopt(param: c_int, value: c_int) -> c_int;
    }
    if environment_tunes_malloc() {
        return "malloc as tuned by the environment";
    }
    // SAFETY: `mallopt` only sets glibc's allocator parameters (it takes the arena lock
    // itself); the caller guarantees no other thread is allocating yet.
    let ok = unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1 && mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1
    };
    if ok {
        "malloc keeps freed memory (mmap threshold 32 MiB, trim threshold 1 GiB)"
    } else {
        "glibc malloc defaults (mallopt refused the thresholds)"
    }
}

/// Not glibc: the system allocator is left as it is.
///
/// # Safety
/// None needed here; `unsafe` only to match the glibc version's signature.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub unsafe fn keep_freed_memory() -> &'static str {
    "system malloc"
}

/// Whether the user tuned glibc's malloc through the environment.
pub fn environment_tunes_malloc() -> bool {
    [
        "GLIBC_TUNABLES",
        "MALLOC_MMAP_THRESHOLD_",
        "MALLOC_TRIM_THRESHOLD_",
    ]
    .iter()
    .any(|v| std::env::var_os(v).is_some())
}
