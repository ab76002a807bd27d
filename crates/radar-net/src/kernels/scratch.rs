//! Per-thread scratch buffers for the kernels' temporaries (im2col matrices, padded
//! copies, gathered gradients), kept between calls so that a forward or backward pass
//! does not page-fault and zero-fill fresh megabytes for every convolution.
//!
//! A buffer is taken from the calling thread's pool and returned when the guard drops.
//! Its contents are whatever the previous user left: callers overwrite every element
//! they read (the kernels say so where they take one).

use candle_core::WithDType;
use std::cell::RefCell;
use std::ops::{Deref, DerefMut};

/// Element types with a thread-local pool.
pub(crate) trait Pooled: WithDType {
    fn with_pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R;
}

thread_local! {
    static POOL_F32: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
    static POOL_F64: RefCell<Vec<Vec<f64>>> = const { RefCell::new(Vec::new()) };
}

impl Pooled for f32 {
    fn with_pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R {
        POOL_F32.with(|p| f(&mut p.borrow_mut()))
    }
}

impl Pooled for f64 {
    fn with_pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R {
        POOL_F64.with(|p| f(&mut p.borrow_mut()))
    }
}

/// Buffers kept per thread (more are dropped on return): enough for everything a fused
/// train-mode chain keeps from its forward to its backward (about four per block) plus
/// the kernels' temporaries, so that a training step allocates nothing after the first.
const KEEP: usize = 48;

/// A scratch buffer of `len` elements (unspecified contents) returned to the pool on drop.
pub(crate) struct Scratch<T: Pooled> {
    v: Vec<T>,
    len: usize,
}

impl<T: Pooled> Scratch<T> {
    /// A buffer of `len` elements whose contents are unspecified (left by an earlier user).
    pub fn take(len: usize) -> Self {
        let mut v = T::with_pool(|p| {
            // the smallest pooled buffer that is large enough, else the largest one
            let fit = (0..p.len())
                .filter(|&i| p[i].len() >= len)
                .min_by_key(|&i| p[i].len());
            let pick = fit.or_else(|| (0..p.len()).max_by_key(|&i| p[i].len()));
            pick.map(|i| p.swap_remove(i)).unwrap_or_default()
        });
        if v.len() < len {
            v.resize(len, T::from_f64(0.0));
        }
        Self { v, len }
    }

    /// A buffer of `len` zeros.
    pub fn zeroed(len: usize) -> Self {
        let mut s = Self::take(len);
        s.fill(T::from_f64(0.0));
        s
    }
}

impl<T: Pooled> Deref for Scratch<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        &self.v[..self.len]
    }
}

impl<T: Pooled> DerefMut for Scratch<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        &mut self.v[..self.len]
    }
}

impl<T: Pooled> Drop for Scratch<T> {
    fn drop(&mut self) {
        let v = std::mem::take(&mut self.v);
        T::with_pool(|p| {
            if p.len() < KEEP {
                p.push(v);
            } else if let Some(i) = (0..p.len()).min_by_key(|&i| p[i].len()) {
                if p[i].len() < v.len() {
                    p[i] = v;
                }
            }
        });
    }
}

/// `f(i, chunk_i)` for the chunks of `len` elements of `data`, collected in order: on the
/// rayon pool when it has several threads, else on the calling thread (no hand-off).
pub(crate) fn map_chunks<T, R, F>(data: &[T], len: usize, f: F) -> Vec<R>
where
    T: Sync,
    R: Send,
    F: Fn(usize, &[T]) -> R + Sync + Send,
{
    use rayon::prelude::*;
    if rayon::current_num_threads() > 1 {
        data.par_chunks(len)
            .enumerate()
            .map(|(i, c)| f(i, c))
            .collect()
    } else {
        data.chunks(len).enumerate().map(|(i, c)| f(i, c)).collect()
    }
}

/// `f(i, chunk_i)` for the chunks of `len` elements of `out`, as [`map_chunks`].
pub(crate) fn for_chunks_mut<T, F>(out: &mut [T], len: usize, f: F)
where
    T: Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    use rayon::prelude::*;
    if rayon::current_num_threads() > 1 {
        out.par_chunks_mut(len)
            .enumerate()
            .for_each(|(i, c)| f(i, c));
    } else {
        for (i, c) in out.chunks_mut(len).enumerate() {
            f(i, c);
        }
    }
}
