//! Thin safe wrappers around the `gemm` crate for row-major matrices given as slices.

use candle_core::WithDType;
use gemm::Parallelism;

/// A matrix view into a slice: element `(r, c)` lives at `r * rs + c * cs`.
#[derive(Clone, Copy)]
pub(crate) struct View<'a, T> {
    pub data: &'a [T],
    pub rs: usize,
    pub cs: usize,
}

impl<'a, T> View<'a, T> {
    /// Row-major `rows × cols` matrix.
    pub fn rm(data: &'a [T], cols: usize) -> Self {
        Self {
            data,
            rs: cols,
            cs: 1,
        }
    }
    /// Transpose of a row-major matrix with `cols` columns.
    pub fn rm_t(data: &'a [T], cols: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: cols,
        }
    }
    fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0 || cols == 0 || (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

/// Parallelism for a GEMM issued from a thread that is not itself inside a parallel loop.
pub(crate) fn outer_parallelism() -> Parallelism {
    let n = rayon::current_num_threads();
    if n > 1 {
        Parallelism::Rayon(n)
    } else {
        Parallelism::None
    }
}

/// `dst (m × n, row-major) = [dst +] lhs (m × k) · rhs (k × n)`.
///
/// Panics (a programming error, never user data: callers size every buffer from the
/// validated geometry) if a view does not fit its slice.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul<T: WithDType>(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [T],
    accumulate: bool,
    lhs: View<'_, T>,
    rhs: View<'_, T>,
    par: Parallelism,
) {
    assert!(T::DTYPE == candle_core::DType::F32 || T::DTYPE == candle_core::DType::F64);
    assert!(dst.len() >= m * n, "gemm dst too small");
    assert!(lhs.fits(m, k) && rhs.fits(k, n), "gemm operand too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(T::from_f64(0.0));
        }
        return;
    }
    // SAFETY: every operand was checked above to hold the strided m×k, k×n and m×n
    // matrices; `dst` is borrowed mutably and does not alias `lhs`/`rhs` (they are shared
    // borrows); T is f32 or f64, which `gemm` supports.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            T::from_f64(1.0),
            T::from_f64(1.0),
            false,
            false,
            false,
            par,
        );
    }
}
