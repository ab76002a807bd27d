//! The hand-written CPU kernels: gather → GEMM → scatter per kernel offset.
//!
//! Forward (and the input gradient, which is the same computation over the transposed rule
//! book with transposed weights) partitions the *output rows* into blocks; one rayon task owns
//! a block and runs every offset for it, so the scatter-add never races and each block's
//! output rows stay in cache while all offsets accumulate into them. The weight gradient
//! either runs the same output-row blocks over all offsets with one private gradient per
//! thread (small `C_in · C_out`), or splits every offset's pairs into chunks, computes a
//! partial `Xᵀ · dY` per chunk and sums the partials per offset (no shared writes either way).

use crate::kmap::{RuleBook, BUCKET_ROWS};
use gemm::Parallelism;
use rayon::prelude::*;

/// `dst (m × n) = [dst +] lhs (m × k) · rhs (k × n)`, all given by (row, column) strides.
#[allow(clippy::too_many_arguments)]
#[inline]
fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_rs: usize,
    accumulate: bool,
    lhs: &[f32],
    lhs_rs: usize,
    lhs_cs: usize,
    rhs: &[f32],
    rhs_rs: usize,
    rhs_cs: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    let fits =
        |len: usize, r: usize, c: usize, rs: usize, cs: usize| (r - 1) * rs + (c - 1) * cs < len;
    assert!(fits(dst.len(), m, n, dst_rs, 1), "gemm dst too small");
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                dst[r * dst_rs..r * dst_rs + n].fill(0.0);
            }
        }
        return;
    }
    assert!(
        fits(lhs.len(), m, k, lhs_rs, lhs_cs) && fits(rhs.len(), k, n, rhs_rs, rhs_cs),
        "gemm operand too small"
    );
    // SAFETY: the three strided matrices were checked above to lie inside their slices; `dst`
    // is a unique borrow and cannot alias the shared `lhs` / `rhs`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            Parallelism::None,
        );
    }
}

/// Appends rows `idx` of the row-major matrix `src` (`c` columns) to `dst`.
#[inline]
fn gather(dst: &mut Vec<f32>, src: &[f32], c: usize, idx: &[u32]) {
    dst.clear();
    if c == 0 {
        return;
    }
    dst.resize(idx.len() * c, 0.0);
    if c.is_multiple_of(16) {
        // fixed-size chunk copies inline to vector moves (no memcpy call per row)
        for (d, &i) in dst.chunks_exact_mut(c).zip(idx) {
            let i = i as usize;
            let s = &src[i * c..(i + 1) * c];
            for (dd, ss) in d.chunks_exact_mut(16).zip(s.chunks_exact(16)) {
                let ss: &[f32; 16] = ss.try_into().unwrap_or(&[0.0; 16]);
                let dd: &mut [f32; 16] = dd.try_into().unwrap_or_else(|_| unreachable!());
                *dd = *ss;
            }
        }
    } else {
        for (d, &i) in dst.chunks_exact_mut(c).zip(idx) {
            let i = i as usize;
            d.copy_from_slice(&src[i * c..(i + 1) * c]);
        }
    }
}

/// Zeroes an uninitialised chunk in place (in the calling task, so its pages are first
/// touched in cache there) and returns it as initialised.
fn zeroed(c: &mut [std::mem::MaybeUninit<f32>]) -> &mut [f32] {
    for e in c.iter_mut() {
        e.write(0.0);
    }
    // SAFETY: every element of `c` was initialised just above
    unsafe { std::slice::from_raw_parts_mut(c.as_mut_ptr().cast::<f32>(), c.len()) }
}

/// An `n`-element vector whose chunks of `chunk` elements are filled in parallel by `fill`
/// (chunk index, chunk; the chunk is zeroed first, inside the task): the output pages are
/// first touched by the task that computes them, in cache, instead of by a separate
/// zero-filling pass over the whole array (`vec![0.0; n]` memsets reused heap memory).
pub(crate) fn par_zeroed_chunks<S: Send>(
    n: usize,
    chunk: usize,
    init: impl Fn() -> S + Sync + Send,
    fill: impl Fn(&mut S, usize, &mut [f32]) + Sync + Send,
) -> Vec<f32> {
    let mut v: Vec<f32> = Vec::with_capacity(n);
    v.spare_capacity_mut()[..n]
        .par_chunks_mut(chunk.max(1))
        .enumerate()
        .for_each_init(init, |st, (i, c)| fill(st, i, zeroed(c)));
    // SAFETY: the chunks cover `0..n` and each was initialised
    unsafe { v.set_len(n) };
    v
}

/// An `n`-element vector whose chunks of `chunk` elements are written in parallel by
/// `write(chunk index, chunk)` (no zero-filling pass).
///
/// # Safety
/// `write` must initialise every element of every chunk it is given: the vector's length
/// is set to `n` afterwards, so an element it skips would be read uninitialised.
pub(crate) unsafe fn par_written_chunks(
    n: usize,
    chunk: usize,
    write: impl Fn(usize, &mut [std::mem::MaybeUninit<f32>]) + Sync + Send,
) -> Vec<f32> {
    let mut v: Vec<f32> = Vec::with_capacity(n);
    v.spare_capacity_mut()[..n]
        .par_chunks_mut(chunk.max(1))
        .enumerate()
        .for_each(|(i, c)| write(i, c));
    // SAFETY: the chunks cover `0..n` and `write` initialises every element of its chunk
    // (this function's contract)
    unsafe { v.set_len(n) };
    v
}

/// Output rows per task: enough tasks for load balance, blocks small enough to stay in cache;
/// a multiple of [`BUCKET_ROWS`] (the granularity of the rule book's row index).
fn block_rows(n_out: usize, cout: usize) -> usize {
    let threads = rayon::current_num_threads().max(1);
    let by_balance = n_out.div_ceil(4 * threads);
    let by_cache = (64 * 1024 / (4 * cout.max(1))).max(BUCKET_ROWS);
    by_balance
        .clamp(BUCKET_ROWS, by_cache)
        .next_multiple_of(BUCKET_ROWS)
}

#[inline(always)]
fn fma(a: f32, b: f32, c: f32) -> f32 {
    // a fused multiply-add instruction where the target has one (the project builds with
    // target-cpu=native), never a libm call
    #[cfg(target_feature = "fma")]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(target_feature = "fma"))]
    {
        a * b + c
    }
}

/// Fused gather → multiply → scatter-add for one offset and `NT · 16` output columns starting
/// at `col0`: `y[o − lo] += x[i] · W` for every pair `(i, o)`, with a register tile of
/// `R` pairs × `NT` 16-lane vectors (`R · NT = 16` accumulators: enough independent FMA chains
/// for two FMA ports, and fewer loads per FMA than a smaller tile); `W (cin × cout)` row-major.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn pairs_tile<const R: usize, const NT: usize>(
    yb: &mut [f32],
    lo: usize,
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    col0: usize,
    ins: &[u32],
    outs: &[u32],
) {
    let width = NT * 16;
    let mut p = 0;
    while p + R <= ins.len() {
        let xr: [&[f32]; R] = std::array::from_fn(|r| {
            let i = ins[p + r] as usize;
            &x[i * cin..(i + 1) * cin]
        });
        let mut acc = [[[0f32; 16]; NT]; R];
        for ci in 0..cin {
            let wr = &w[ci * cout + col0..ci * cout + col0 + width];
            for r in 0..R {
                let xv = xr[r][ci];
                for t in 0..NT {
                    for l in 0..16 {
                        acc[r][t][l] = fma(xv, wr[t * 16 + l], acc[r][t][l]);
                    }
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            let o = (outs[p + r] as usize - lo) * cout + col0;
            let yr = &mut yb[o..o + width];
            for t in 0..NT {
                for l in 0..16 {
                    yr[t * 16 + l] += a[t][l];
                }
            }
        }
        p += R;
    }
    for (&i, &o) in ins[p..].iter().zip(&outs[p..]) {
        let xr = &x[i as usize * cin..(i as usize + 1) * cin];
        let mut acc = [[0f32; 16]; NT];
        for (ci, &xv) in xr.iter().enumerate() {
            let wr = &w[ci * cout + col0..ci * cout + col0 + width];
            for t in 0..NT {
                for l in 0..16 {
                    acc[t][l] = fma(xv, wr[t * 16 + l], acc[t][l]);
                }
            }
        }
        let o = (o as usize - lo) * cout + col0;
        let yr = &mut yb[o..o + width];
        for t in 0..NT {
            for l in 0..16 {
                yr[t * 16 + l] += acc[t][l];
            }
        }
    }
}

/// [`pairs_tile`] over all output columns (`cout` a multiple of 16), in chunks of ≤ 64.
#[allow(clippy::too_many_arguments)]
fn pairs_direct(
    yb: &mut [f32],
    lo: usize,
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    ins: &[u32],
    outs: &[u32],
) {
    pairs_direct_with(simd(), yb, lo, x, cin, w, cout, ins, outs);
}

/// Whether the explicit AVX-512 tiles can run here.
fn simd() -> bool {
    #[cfg(target_arch = "x86_64")]
    return avx512::available();
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// [`pairs_direct`] with the AVX-512 tiles (`fast`, which must only be set where
/// [`simd`] holds) or the portable ones.
#[allow(clippy::too_many_arguments)]
fn pairs_direct_with(
    fast: bool,
    yb: &mut [f32],
    lo: usize,
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    ins: &[u32],
    outs: &[u32],
) {
    #[cfg(target_arch = "x86_64")]
    if fast && avx512::available() {
        let mut col0 = 0;
        while col0 < cout {
            // SAFETY: AVX-512F is available (checked above); the rest is checked inside.
            unsafe {
                match (cout - col0) / 16 {
                    1 => avx512::pairs_tile::<8, 1>(yb, lo, x, cin, w, cout, col0, ins, outs),
                    2 => avx512::pairs_tile::<8, 2>(yb, lo, x, cin, w, cout, col0, ins, outs),
                    3 => avx512::pairs_tile::<4, 3>(yb, lo, x, cin, w, cout, col0, ins, outs),
                    _ => avx512::pairs_tile::<4, 4>(yb, lo, x, cin, w, cout, col0, ins, outs),
                }
            }
            col0 += 64.min(cout - col0);
        }
        return;
    }
    let _ = fast;
    let mut col0 = 0;
    while col0 < cout {
        match (cout - col0) / 16 {
            1 => pairs_tile::<8, 1>(yb, lo, x, cin, w, cout, col0, ins, outs),
            2 => pairs_tile::<8, 2>(yb, lo, x, cin, w, cout, col0, ins, outs),
            3 => pairs_tile::<4, 3>(yb, lo, x, cin, w, cout, col0, ins, outs),
            _ => pairs_tile::<4, 4>(yb, lo, x, cin, w, cout, col0, ins, outs),
        }
        col0 += 64.min(cout - col0);
    }
}

/// `dst (c × r) = srcᵀ` for a row-major `src (r × c)`, in 16 × 16 tiles (a plain loop's
/// strided writes made this a millisecond per 128 × 128 × 27 weight).
fn transpose(src: &[f32], r: usize, c: usize, dst: &mut [f32]) {
    const T: usize = 16;
    for r0 in (0..r).step_by(T) {
        for c0 in (0..c).step_by(T) {
            for i in r0..(r0 + T).min(r) {
                let row = &src[i * c..(i + 1) * c];
                for j in c0..(c0 + T).min(c) {
                    dst[j * r + i] = row[j];
                }
            }
        }
    }
}

/// `y (n_out × cout) = Σ_k scatter_k(gather_k(x) · W_k)` over the rule book `rb`.
///
/// `w` holds `kvol` matrices; with `transpose_w = false` matrix `k` is `W_k (cin × cout)`
/// row-major, with `transpose_w = true` the stored matrix is `(cout × cin)` and its transpose
/// is used (the input gradient of the forward conv over the same weights).
pub(crate) fn conv_rules(
    rb: &RuleBook,
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    transpose_w: bool,
) -> Vec<f32> {
    let n_out = rb.n_out;
    if n_out == 0 || cout == 0 {
        return vec![0f32; n_out * cout];
    }
    let wk = cin * cout;
    let direct = cout.is_multiple_of(16);
    // the direct kernel reads W_k row-major (cin × cout): transpose once per call if needed
    let wt_buf: Vec<f32>;
    let (w, w_rs, w_cs) = if transpose_w && direct && wk > 0 {
        let mut t = vec![0f32; rb.kvol * wk];
        for (dst, src) in t.chunks_exact_mut(wk).zip(w.chunks_exact(wk)) {
            transpose(src, cout, cin, dst);
        }
        wt_buf = t;
        (wt_buf.as_slice(), cout, 1)
    } else if transpose_w {
        (w, 1, cin)
    } else {
        (w, cout, 1)
    };
    let bs = block_rows(n_out, cout);
    par_zeroed_chunks(
        n_out * cout,
        bs * cout,
        || (Vec::<f32>::new(), Vec::<f32>::new()),
        |(ga, gc), bi, yb| {
            let lo = bi * bs;
            let rows = yb.len() / cout;
            let hi = lo + rows;
            if let Some(id) = rb.identity {
                matmul(
                    rows,
                    cout,
                    cin,
                    yb,
                    cout,
                    false,
                    &x[lo * cin..hi * cin],
                    cin,
                    1,
                    &w[id * wk..(id + 1) * wk],
                    w_rs,
                    w_cs,
                );
            }
            for k in 0..rb.kvol {
                let r = rb.range_for(k, lo, hi);
                let n = r.len();
                if n == 0 {
                    continue;
                }
                let (ins, outs) = (&rb.inp[r.clone()], &rb.out[r]);
                if direct {
                    pairs_direct(yb, lo, x, cin, &w[k * wk..(k + 1) * wk], cout, ins, outs);
                    continue;
                }
                gather(ga, x, cin, ins);
                gc.resize(n * cout, 0.0);
                matmul(
                    n,
                    cout,
                    cin,
                    gc,
                    cout,
                    false,
                    ga,
                    cin,
                    1,
                    &w[k * wk..(k + 1) * wk],
                    w_rs,
                    w_cs,
                );
                for (j, &o) in outs.iter().enumerate() {
                    let o = o as usize - lo;
                    let dst = &mut yb[o * cout..(o + 1) * cout];
                    for (d, s) in dst.iter_mut().zip(&gc[j * cout..(j + 1) * cout]) {
                        *d += *s;
                    }
                }
            }
        },
    )
}

/// Weight-gradient register tile: `part[ci0 + r, col0 ..] += Σ_pairs x[i, ci0 + r] · dy[o, col0 ..]`
/// for `R` input channels × `NT` 16-lane vectors, reading rows straight from `x` / `dy`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn wgrad_tile<const R: usize, const NT: usize>(
    part: &mut [f32],
    x: &[f32],
    cin: usize,
    dy: &[f32],
    cout: usize,
    ci0: usize,
    col0: usize,
    ins: &[u32],
    outs: &[u32],
) {
    let width = NT * 16;
    let mut acc = [[[0f32; 16]; NT]; R];
    for (&i, &o) in ins.iter().zip(outs) {
        let (i, o) = (i as usize, o as usize);
        let xr: &[f32; R] = x[i * cin + ci0..i * cin + ci0 + R]
            .try_into()
            .unwrap_or(&[0.0; R]);
        let dr = &dy[o * cout + col0..o * cout + col0 + width];
        let dv: [[f32; 16]; NT] =
            std::array::from_fn(|t| dr[t * 16..t * 16 + 16].try_into().unwrap_or([0.0; 16]));
        for (a, &xv) in acc.iter_mut().zip(xr) {
            for (at, dt) in a.iter_mut().zip(&dv) {
                for (al, &dl) in at.iter_mut().zip(dt) {
                    *al = fma(xv, dl, *al);
                }
            }
        }
    }
    for (r, a) in acc.iter().enumerate() {
        let row = &mut part[(ci0 + r) * cout + col0..(ci0 + r) * cout + col0 + width];
        for t in 0..NT {
            for l in 0..16 {
                row[t * 16 + l] += a[t][l];
            }
        }
    }
}

/// [`wgrad_tile`] over the whole `cin × cout` block (`cout % 16 == 0`): groups of 8 or 4
/// input channels, single channels for the rest (e.g. `cin = 1` of a first conv).
fn wgrad_direct(
    part: &mut [f32],
    x: &[f32],
    cin: usize,
    dy: &[f32],
    cout: usize,
    ins: &[u32],
    outs: &[u32],
) {
    wgrad_direct_with(simd(), part, x, cin, dy, cout, ins, outs);
}

/// [`wgrad_direct`] with the AVX-512 tiles (`fast`, only where [`simd`] holds) or the
/// portable ones.
#[allow(clippy::too_many_arguments)]
fn wgrad_direct_with(
    fast: bool,
    part: &mut [f32],
    x: &[f32],
    cin: usize,
    dy: &[f32],
    cout: usize,
    ins: &[u32],
    outs: &[u32],
) {
    let fast = fast && simd();
    let mut ci0 = 0;
    while ci0 < cin {
        let left = cin - ci0;
        // 16 accumulators where the block allows: 8 channels × 32 columns (cout = 32) or
        // 4 channels × 64 columns; smaller tiles at the edges
        let rows = if left >= 8 && cout == 32 {
            8
        } else if left >= 4 {
            4
        } else {
            1
        };
        let mut col0 = 0;
        while col0 < cout {
            let cols = cout - col0;
            let width = match rows {
                8 => {
                    wgrad_tile_any::<8, 2>(fast, part, x, cin, dy, cout, ci0, col0, ins, outs);
                    32
                }
                4 if cols >= 64 => {
                    wgrad_tile_any::<4, 4>(fast, part, x, cin, dy, cout, ci0, col0, ins, outs);
                    64
                }
                4 if cols >= 32 => {
                    wgrad_tile_any::<4, 2>(fast, part, x, cin, dy, cout, ci0, col0, ins, outs);
                    32
                }
                4 => {
                    wgrad_tile_any::<4, 1>(fast, part, x, cin, dy, cout, ci0, col0, ins, outs);
                    16
                }
                _ if cols >= 32 => {
                    wgrad_tile_any::<1, 2>(fast, part, x, cin, dy, cout, ci0, col0, ins, outs);
                    32
                }
                _ => {
                    wgrad_tile_any::<1, 1>(fast, part, x, cin, dy, cout, ci0, col0, ins, outs);
                    16
                }
            };
            col0 += width;
        }
        ci0 += rows;
    }
}

/// [`wgrad_tile`], or its AVX-512 version when `fast` (AVX-512F detected).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn wgrad_tile_any<const R: usize, const NT: usize>(
    fast: bool,
    part: &mut [f32],
    x: &[f32],
    cin: usize,
    dy: &[f32],
    cout: usize,
    ci0: usize,
    col0: usize,
    ins: &[u32],
    outs: &[u32],
) {
    #[cfg(target_arch = "x86_64")]
    if fast {
        // SAFETY: AVX-512F was detected by the caller; the rest is checked inside.
        unsafe { avx512::wgrad_tile::<R, NT>(part, x, cin, dy, cout, ci0, col0, ins, outs) };
        return;
    }
    let _ = fast;
    wgrad_tile::<R, NT>(part, x, cin, dy, cout, ci0, col0, ins, outs);
}

/// [`conv_weight_grad`] for small `cin × cout` (`cout % 16 == 0`): tasks own blocks of output
/// rows and run every offset on them, so a block's `dy` rows are read from cache by all
/// offsets (per-offset streaming re-read all of `dy` once per offset: 125 times for a 5×5×5
/// conv); each thread accumulates a private `kvol · cin · cout` gradient, summed at the end.
fn weight_grad_blocked(rb: &RuleBook, x: &[f32], cin: usize, dy: &[f32], cout: usize) -> Vec<f32> {
    let (wk, kvol, n_out) = (cin * cout, rb.kvol, rb.n_out);
    let bs = block_rows(n_out, cout);
    (0..n_out.div_ceil(bs))
        .into_par_iter()
        .fold(
            || vec![0f32; kvol * wk],
            |mut acc, bi| {
                let (lo, hi) = (bi * bs, ((bi + 1) * bs).min(n_out));
                for (k, part) in acc.chunks_exact_mut(wk).enumerate() {
                    if rb.identity == Some(k) {
                        // pairs (r, r): rows lo..hi of both x and dy
                        matmul(
                            cin,
                            cout,
                            hi - lo,
                            part,
                            cout,
                            true,
                            &x[lo * cin..hi * cin],
                            1,
                            cin,
                            &dy[lo * cout..hi * cout],
                            cout,
                            1,
                        );
                        continue;
                    }
                    let r = rb.range_for(k, lo, hi);
                    if !r.is_empty() {
                        wgrad_direct(part, x, cin, dy, cout, &rb.inp[r.clone()], &rb.out[r]);
                    }
                }
                acc
            },
        )
        .reduce(
            || vec![0f32; kvol * wk],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                a
            },
        )
}

/// Pairs per sub-chunk of [`conv_backward_fused`]: the sub-chunk's gathered `dy` rows and its
/// `x` rows (≤ 64 · 4 · (64 + 64) bytes = 32 KiB) stay in L1 between the input-gradient tile
/// that reads them and the weight-gradient tiles that read them again once per channel group.
const FUSED_SUB: usize = 64;

/// Whether [`conv_backward_fused`] handles these channel counts (both register-tiled kernels
/// apply and a per-thread weight gradient is small).
pub(crate) fn fused_backward_applies(cin: usize, cout: usize) -> bool {
    cin > 0
        && cout > 0
        && cin.is_multiple_of(16)
        && cout.is_multiple_of(16)
        && cin * cout <= 64 * 64
}

/// Input *and* weight gradient of the conv over `rb`'s reverse direction in one parallel
/// pass. `rb` is the backward rule book (grouped by the conv's input rows: its `inp` index
/// `dy`, its `out` index `x` / `dx`), `w` the conv's weights `(kvol, cin, cout)` as stored.
/// Returns `(dx (n_in × cin), dW (kvol · cin · cout))`.
///
/// Tasks own blocks of input rows, as in [`conv_rules`] over `rb`: the `dx` rows of a block are
/// written by that task only (race-free). For every offset the block's pairs are taken in
/// sub-chunks of [`FUSED_SUB`]: the input-gradient tile gathers their `dy` rows, then the
/// weight-gradient tiles read the same `dy` rows and the block's `x` rows from L1 into a
/// per-thread `dW` (summed at the end), so `x` and `dy` are streamed from memory once instead
/// of once per gradient. Callers check [`fused_backward_applies`].
pub(crate) fn conv_backward_fused(
    rb: &RuleBook,
    x: &[f32],
    cin: usize,
    dy: &[f32],
    cout: usize,
    w: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    debug_assert!(fused_backward_applies(cin, cout));
    let (wk, kvol, n) = (cin * cout, rb.kvol, rb.n_out);
    assert!(
        x.len() == n * cin && dy.len() == rb.n_in * cout && w.len() == kvol * wk,
        "conv_backward_fused: operand sizes"
    );
    if n == 0 {
        return (Vec::new(), vec![0f32; kvol * wk]);
    }
    // the input-gradient tile reads W_kᵀ (cout × cin) row-major
    let mut wt = vec![0f32; kvol * wk];
    for (dst, src) in wt.chunks_exact_mut(wk).zip(w.chunks_exact(wk)) {
        transpose(src, cin, cout, dst);
    }
    let bs = block_rows(n, cin);
    let mut dx: Vec<f32> = Vec::with_capacity(n * cin);
    let dw = dx.spare_capacity_mut()[..n * cin]
        .par_chunks_mut(bs * cin)
        .enumerate()
        .fold(
            || vec![0f32; kvol * wk],
            |mut acc, (bi, c)| {
                let dxb = zeroed(c);
                let lo = bi * bs;
                let hi = lo + dxb.len() / cin;
                if let Some(id) = rb.identity {
                    // pairs (r, r): rows lo..hi of dy, x and dx
                    let (xb, db) = (&x[lo * cin..hi * cin], &dy[lo * cout..hi * cout]);
                    matmul(
                        hi - lo,
                        cin,
                        cout,
                        dxb,
                        cin,
                        false,
                        db,
                        cout,
                        1,
                        &wt[id * wk..(id + 1) * wk],
                        cin,
                        1,
                    );
                    matmul(
                        cin,
                        cout,
                        hi - lo,
                        &mut acc[id * wk..(id + 1) * wk],
                        cout,
                        true,
                        xb,
                        1,
                        cin,
                        db,
                        cout,
                        1,
                    );
                }
                for k in 0..kvol {
                    let r = rb.range_for(k, lo, hi);
                    let (wtk, part) = (&wt[k * wk..(k + 1) * wk], &mut acc[k * wk..(k + 1) * wk]);
                    let mut a = r.start;
                    while a < r.end {
                        let b = (a + FUSED_SUB).min(r.end);
                        // dy rows (the conv's outputs) and x / dx rows (its inputs)
                        let (orows, irows) = (&rb.inp[a..b], &rb.out[a..b]);
                        pairs_direct(dxb, lo, dy, cout, wtk, cin, orows, irows);
                        wgrad_direct(part, x, cin, dy, cout, irows, orows);
                        a = b;
                    }
                }
                acc
            },
        )
        .reduce(
            || vec![0f32; kvol * wk],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                a
            },
        );
    // SAFETY: the chunks cover `0..n · cin` and each was initialised
    unsafe { dx.set_len(n * cin) };
    (dx, dw)
}

/// Weight gradient: `dW_k (cin × cout) = gather_k(x)ᵀ · gather_k(dy)` over the pairs of `rb`
/// (input rows index `x`, output rows index `dy`). Returns `kvol · cin · cout` values.
pub(crate) fn conv_weight_grad(
    rb: &RuleBook,
    x: &[f32],
    cin: usize,
    dy: &[f32],
    cout: usize,
) -> Vec<f32> {
    let wk = cin * cout;
    if wk > 0 && cout.is_multiple_of(16) && wk <= 64 * 64 && rb.n_out > 0 {
        return weight_grad_blocked(rb, x, cin, dy, cout);
    }
    let mut dw = vec![0f32; rb.kvol * wk];
    if wk == 0 {
        return dw;
    }
    let threads = rayon::current_num_threads().max(1);
    let total = rb.pairs().max(1);
    let chunk = total.div_ceil(4 * threads).max(512);
    // tasks: (offset, pair range); the identity offset reads rows directly
    let mut tasks: Vec<(usize, usize, usize)> = Vec::new();
    for k in 0..rb.kvol {
        let n = if rb.identity == Some(k) {
            rb.n_out
        } else {
            rb.starts[k + 1] - rb.starts[k]
        };
        let mut a = 0;
        while a < n {
            let b = (a + chunk).min(n);
            tasks.push((k, a, b));
            a = b;
        }
    }
    let partials: Vec<(usize, Vec<f32>)> = tasks
        .par_iter()
        .map_init(
            || (Vec::<f32>::new(), Vec::<f32>::new()),
            |(ga, gd), &(k, a, b)| {
                let mut part = vec![0f32; wk];
                if rb.identity == Some(k) {
                    matmul(
                        cin,
                        cout,
                        b - a,
                        &mut part,
                        cout,
                        false,
                        &x[a * cin..b * cin],
                        1,
                        cin,
                        &dy[a * cout..b * cout],
                        cout,
                        1,
                    );
                } else {
                    let s = rb.starts[k];
                    if cout.is_multiple_of(16) {
                        // sub-chunks keep the rows re-read per channel group in L1
                        let sub = (24 * 1024 / (4 * (cin + cout))).clamp(32, 512);
                        let mut lo = a;
                        while lo < b {
                            let hi = (lo + sub).min(b);
                            let (ins, outs) = (&rb.inp[s + lo..s + hi], &rb.out[s + lo..s + hi]);
                            wgrad_direct(&mut part, x, cin, dy, cout, ins, outs);
                            lo = hi;
                        }
                        return (k, part);
                    }
                    // sub-chunks keep the gathered rows in cache
                    let mut lo = a;
                    while lo < b {
                        let hi = (lo + 256).min(b);
                        gather(ga, x, cin, &rb.inp[s + lo..s + hi]);
                        gather(gd, dy, cout, &rb.out[s + lo..s + hi]);
                        matmul(
                            cin,
                            cout,
                            hi - lo,
                            &mut part,
                            cout,
                            lo > a,
                            ga,
                            1,
                            cin,
                            gd,
                            cout,
                            1,
                        );
                        lo = hi;
                    }
                }
                (k, part)
            },
        )
        .collect();
    for (k, p) in partials {
        for (d, s) in dw[k * wk..(k + 1) * wk].iter_mut().zip(&p) {
            *d += *s;
        }
    }
    dw
}

/// AVX-512 versions of the two register-tiled kernels. The portable ones above compile to
/// 256-bit vectors under `target-cpu=native` on the Xeons this runs on (LLVM prefers 256-bit
/// vectors there), which halves the FMA width and spills a 16-accumulator tile to the stack.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// Whether the CPU has AVX-512F (cached by the standard library).
    #[inline]
    pub(super) fn available() -> bool {
        std::arch::is_x86_feature_detected!("avx512f")
    }

    /// [`super::pairs_tile`] with `R × NT` zmm accumulators.
    ///
    /// # Safety
    /// AVX-512F must be available. Every other access is bounds-checked per row: each pair's
    /// input row `x[i·cin ..][..cin]` and output row `yb[(o − lo)·cout + col0 ..][..NT·16]`
    /// are taken as checked slices, `w` is checked to hold `cin · cout` values and
    /// `col0 + NT·16 ≤ cout`; the raw loads stay inside those slices.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn pairs_tile<const R: usize, const NT: usize>(
        yb: &mut [f32],
        lo: usize,
        x: &[f32],
        cin: usize,
        w: &[f32],
        cout: usize,
        col0: usize,
        ins: &[u32],
        outs: &[u32],
    ) {
        let width = NT * 16;
        assert!(
            col0 + width <= cout && w.len() >= cin * cout,
            "pairs_tile: bad block"
        );
        let wp = w.as_ptr();
        let mut p = 0;
        // SAFETY: see the function's contract; `ci < cin` keeps `xr[r] + ci` inside its row
        // and `ci · cout + col0 + 16 t + 15 < cin · cout` keeps the weight loads inside `w`.
        unsafe {
            while p + R <= ins.len() {
                let mut xr = [std::ptr::null::<f32>(); R];
                for (r, xp) in xr.iter_mut().enumerate() {
                    let i = ins[p + r] as usize;
                    *xp = x[i * cin..(i + 1) * cin].as_ptr();
                }
                let mut acc = [[_mm512_setzero_ps(); NT]; R];
                for ci in 0..cin {
                    let wr = wp.add(ci * cout + col0);
                    let mut wv = [_mm512_setzero_ps(); NT];
                    for (t, v) in wv.iter_mut().enumerate() {
                        *v = _mm512_loadu_ps(wr.add(16 * t));
                    }
                    for (a, xp) in acc.iter_mut().zip(&xr) {
                        let xv = _mm512_set1_ps(*xp.add(ci));
                        for (v, wt) in a.iter_mut().zip(&wv) {
                            *v = _mm512_fmadd_ps(xv, *wt, *v);
                        }
                    }
                }
                for (r, a) in acc.iter().enumerate() {
                    let o = (outs[p + r] as usize - lo) * cout + col0;
                    let yr = yb[o..o + width].as_mut_ptr();
                    for (t, v) in a.iter().enumerate() {
                        let d = yr.add(16 * t);
                        _mm512_storeu_ps(d, _mm512_add_ps(_mm512_loadu_ps(d), *v));
                    }
                }
                p += R;
            }
            for (&i, &o) in ins[p..].iter().zip(&outs[p..]) {
                let i = i as usize;
                let xp = x[i * cin..(i + 1) * cin].as_ptr();
                let mut acc = [_mm512_setzero_ps(); NT];
                for ci in 0..cin {
                    let wr = wp.add(ci * cout + col0);
                    let xv = _mm512_set1_ps(*xp.add(ci));
                    for (t, v) in acc.iter_mut().enumerate() {
                        *v = _mm512_fmadd_ps(xv, _mm512_loadu_ps(wr.add(16 * t)), *v);
                    }
                }
                let o = (o as usize - lo) * cout + col0;
                let yr = yb[o..o + width].as_mut_ptr();
                for (t, v) in acc.iter().enumerate() {
                    let d = yr.add(16 * t);
                    _mm512_storeu_ps(d, _mm512_add_ps(_mm512_loadu_ps(d), *v));
                }
            }
        }
    }

    /// [`super::wgrad_tile`] with `R × NT` zmm accumulators.
    ///
    /// # Safety
    /// AVX-512F must be available. Each pair's `x[i·cin + ci0 ..][..R]` and
    /// `dy[o·cout + col0 ..][..NT·16]` are taken as checked slices, and the output rows
    /// `part[(ci0 + r)·cout + col0 ..][..NT·16]` likewise; the raw accesses stay inside them.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn wgrad_tile<const R: usize, const NT: usize>(
        part: &mut [f32],
        x: &[f32],
        cin: usize,
        dy: &[f32],
        cout: usize,
        ci0: usize,
        col0: usize,
        ins: &[u32],
        outs: &[u32],
    ) {
        let width = NT * 16;
        let mut acc = [[_mm512_setzero_ps(); NT]; R];
        // SAFETY: see the function's contract.
        unsafe {
            for (&i, &o) in ins.iter().zip(outs) {
                let (i, o) = (i as usize, o as usize);
                let xp = x[i * cin + ci0..i * cin + ci0 + R].as_ptr();
                let dp = dy[o * cout + col0..o * cout + col0 + width].as_ptr();
                let mut dv = [_mm512_setzero_ps(); NT];
                for (t, v) in dv.iter_mut().enumerate() {
                    *v = _mm512_loadu_ps(dp.add(16 * t));
                }
                for (r, a) in acc.iter_mut().enumerate() {
                    let xv = _mm512_set1_ps(*xp.add(r));
                    for (v, d) in a.iter_mut().zip(&dv) {
                        *v = _mm512_fmadd_ps(xv, *d, *v);
                    }
                }
            }
            for (r, a) in acc.iter().enumerate() {
                let row = (ci0 + r) * cout + col0;
                let pp = part[row..row + width].as_mut_ptr();
                for (t, v) in a.iter().enumerate() {
                    let d = pp.add(16 * t);
                    _mm512_storeu_ps(d, _mm512_add_ps(_mm512_loadu_ps(d), *v));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values in [-1, 1).
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// The portable register tiles (what runs on CPUs without AVX-512F, forced here) and,
    /// where available, the AVX-512 ones, against a scalar reference for the gather-FMA-scatter
    /// and the weight gradient, over every tile shape (`cout` 16–128: 1–4 vectors and the
    /// 64-column split; `cin` 1–13: 8-, 4- and 1-channel groups; pair counts not a multiple of
    /// the tile's rows).
    #[test]
    fn portable_and_simd_tiles_match_a_scalar_reference() {
        let (n_in, n_out) = (37usize, 29usize);
        for cout in [16usize, 32, 48, 64, 96, 128] {
            for cin in [1usize, 3, 4, 5, 8, 13] {
                let x = values(n_in * cin, (cin * 1000 + cout) as u64);
                let w = values(cin * cout, (cin * 7 + cout) as u64);
                let dy = values(n_out * cout, (cin + cout * 11) as u64);
                // 23 pairs, output rows sorted and unique (one offset of a rule book)
                let outs: Vec<u32> = (0..23u32).map(|p| p + (p / 4)).collect();
                let ins: Vec<u32> = (0..23u32).map(|p| (p * 5 + 3) % n_in as u32).collect();
                let mut y_ref = vec![0f32; n_out * cout];
                let mut dw_ref = vec![0f32; cin * cout];
                for (&i, &o) in ins.iter().zip(&outs) {
                    let (i, o) = (i as usize, o as usize);
                    for ci in 0..cin {
                        for co in 0..cout {
                            y_ref[o * cout + co] += x[i * cin + ci] * w[ci * cout + co];
                            dw_ref[ci * cout + co] += x[i * cin + ci] * dy[o * cout + co];
                        }
                    }
                }
                for fast in [false, true] {
                    if fast && !simd() {
                        continue;
                    }
                    let mut y = vec![0f32; n_out * cout];
                    pairs_direct_with(fast, &mut y, 0, &x, cin, &w, cout, &ins, &outs);
                    let mut dw = vec![0f32; cin * cout];
                    wgrad_direct_with(fast, &mut dw, &x, cin, &dy, cout, &ins, &outs);
                    for (what, got, want) in
                        [("forward", &y, &y_ref), ("weight grad", &dw, &dw_ref)]
                    {
                        let err = got
                            .iter()
                            .zip(want.iter())
                            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                        assert!(
                            err < 1e-4,
                            "{what} cin {cin} cout {cout} simd {fast}: max error {err}"
                        );
                    }
                }
            }
        }
    }
}
