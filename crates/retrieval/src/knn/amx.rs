//! AMX candidate search: bf16 tile dot products with a proven error bound (x86-64 Linux
//! only, chosen at run time when the CPU has AMX-TILE, AMX-BF16 and AVX-512F and the kernel
//! grants the tile state).
//!
//! **Precision.** Every f32 value `x` of the queries and the map is rounded to bf16
//! (`bf16(x)`, round to nearest even, relative error ≤ `u_b = 2⁻⁸`), zero-padded to a
//! multiple of 32 elements. The AMX `TDPBF16PS` instruction multiplies bf16 pairs exactly
//! and accumulates in f32, so the dot product of the rounded vectors differs from `q·m` by
//! at most `(2 u_b + u_b²) Σ|q_i m_i|` plus the f32 accumulation error (the bound used is
//! tighter: Cauchy–Schwarz with the actual norms of the rounding residuals,
//! [`RoundingNorms`]); [`value_error_bound`] bounds the whole error of the value `approx' = ‖m‖² − 2 q·m` the
//! threshold test uses, and the caller's re-ranking by the exact distance (with that bound
//! deciding which candidates may still be in the top k, or an exact scan where the list
//! cannot prove it) makes the result identical to the brute-force scan. The bound is wider
//! than the f32 kernels' (about `0.01 ‖q‖ ‖m‖` for N(0, 1) rows), so instead of a fixed number of extra
//! candidates this kernel's lists keep every row within twice the bound of the running
//! k-th value (`TopCandidates::within_reach`): they always hold the true top k, and no
//! query needs the exact scan. Splitting each value into two bf16 halves
//! (`hi + lo`, two or three tile products per pair) would make the bound ~2⁸ times tighter
//! at two or three times the tile work; on the 6 000 × 6 000 × 256 benchmark both were
//! measured slower than the single rounding (BENCHMARKS.md, issue 4).
//!
//! **Layout.** The map is packed once into panels of [`NR`] = 32 rows; per panel and
//! 32-element chunk of the (padded) dimension two 1 KiB B tiles (16 map rows each, in the VNNI
//! pair layout the instruction reads: tile row `p` holds elements `2p, 2p + 1` of each of
//! the 16 rows). A query block is packed into groups of [`MR`] = 32 queries, two 1 KiB A
//! tiles per chunk (16 queries × 32 elements). The kernel keeps a 32 × 32 block of dot
//! products in the four accumulator tiles `tmm0..3` over the whole dimension
//! (`tmm4, tmm5`: A, `tmm6, tmm7`: B), stores it, and compares each query's 32 values with
//! its current threshold under an AVX-512 mask, as the AVX-512 kernel does (`fused.rs`).
//!
//! Loop order per query block: map blocks of `map_block_panels` panels (kept in L2) ×
//! query groups × panels of the map block.

#![cfg(target_arch = "x86_64")]

use std::arch::asm;
use std::arch::x86_64::{
    _mm512_cmp_ps_mask, _mm512_fmadd_ps, _mm512_load_ps, _mm512_set1_ps, _mm512_storeu_ps,
    _CMP_LT_OQ,
};

use rayon::prelude::*;

use super::fused::offer_hits;
use super::TopCandidates;

/// Map rows per packed panel (two B tiles); equal to the fused kernel's panel width, whose
/// cold path (`offer_hits`) this kernel shares.
pub(super) const NR: usize = 32;
/// Queries per group (two A tiles).
pub(super) const MR: usize = 32;
/// bf16 elements per tile row (64 bytes): the chunk of the dimension per step.
const KC: usize = 32;
/// bf16 elements per tile (16 rows × 64 bytes).
const TILE: usize = 16 * KC;

/// Whether the AMX kernel can run here: the CPU reports AMX-TILE, AMX-BF16 and AVX-512F,
/// the OS has enabled the tile state in XCR0, and Linux grants this process its use
/// (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`; idempotent, so asking once per
/// index build is fine).
pub(super) fn available() -> bool {
    if !std::arch::is_x86_feature_detected!("avx512f") {
        return false;
    }
    let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
    let (amx_bf16, amx_tile) = ((leaf7.edx >> 22) & 1 == 1, (leaf7.edx >> 24) & 1 == 1);
    let osxsave = (std::arch::x86_64::__cpuid(1).ecx >> 27) & 1 == 1;
    if !(amx_bf16 && amx_tile && osxsave) {
        return false;
    }
    // SAFETY: XGETBV with ECX = 0 is valid when CPUID reports OSXSAVE (checked above).
    let xcr0 = unsafe { std::arch::x86_64::_xgetbv(0) };
    if xcr0 & (0b11 << 17) != 0b11 << 17 {
        return false;
    }
    request_tile_permission()
}

#[cfg(target_os = "linux")]
fn request_tile_permission() -> bool {
    const SYS_ARCH_PRCTL: i64 = 158;
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    let ret: i64;
    // SAFETY: the arch_prctl system call with these arguments only changes this process's
    // permitted extended-state components; it reads and writes no user memory. The kernel
    // clobbers rcx and r11 on `syscall`.
    unsafe {
        asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        );
    }
    ret == 0
}

#[cfg(not(target_os = "linux"))]
fn request_tile_permission() -> bool {
    false
}

/// bf16 bits of `x` rounded to nearest even (finite `x` whose magnitude is far below
/// `f32::MAX`, as validated descriptors are).
#[inline]
pub(super) fn bf16_round(x: f32) -> u16 {
    let bits = x.to_bits();
    ((bits + 0x7fff + ((bits >> 16) & 1)) >> 16) as u16
}

#[cfg(test)]
fn bf16_value(h: u16) -> f32 {
    f32::from_bits(u32::from(h) << 16)
}

/// Length of the bf16 vectors, padded to whole chunks.
fn padded_len(dim: usize) -> usize {
    dim.next_multiple_of(KC)
}

/// Fills `out` (`padded_len(dim)` values) with the bf16 rounding of `row`, zero padding.
fn round_row(row: &[f32], out: &mut [u16]) {
    for (o, &x) in out.iter_mut().zip(row) {
        *o = bf16_round(x);
    }
    out[row.len()..].fill(0);
}

/// One 64-byte-aligned block of 32 bf16 values (a tile row).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Row([u16; KC]);

/// One 64-byte-aligned cache line of 16 floats.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// The map rounded to bf16 and packed into B tiles, with the squared norms per panel lane.
#[derive(Debug, Clone)]
pub(super) struct AmxMap {
    /// `panels × chunks × 2` tiles of 16 rows.
    rows: Vec<Row>,
    /// `panels × NR` squared norms (+∞ for padding rows).
    norms: Vec<Line>,
    chunks: usize,
    panels: usize,
    /// Maxima over the map rows of their [`RoundingNorms`].
    rounding: RoundingNorms,
}

impl AmxMap {
    /// Rounds and packs the row-major `data` (`rows × dim`) with its f32 squared norms
    /// (panels in parallel on the rayon pool).
    pub(super) fn new(data: &[f32], dim: usize, squared_norms: &[f32]) -> Self {
        let rows = squared_norms.len();
        let panels = rows.div_ceil(NR);
        let len = padded_len(dim);
        let chunks = len / KC;
        let mut packed = vec![Row([0; KC]); panels * chunks * 2 * 16];
        packed
            .par_chunks_mut(chunks * 2 * 16)
            .zip(data.par_chunks(dim * NR))
            .for_each(|(panel, src)| {
                let mut rounded_rows = vec![0u16; NR * len];
                for (row, out) in src
                    .chunks_exact(dim)
                    .zip(rounded_rows.chunks_exact_mut(len))
                {
                    round_row(row, out);
                }
                // Tile (c, h), tile row p, pair (j, e): row h·16 + j, element c·32 + 2p + e.
                for (t, tile) in panel.chunks_exact_mut(16).enumerate() {
                    let (c, h) = (t / 2, t % 2);
                    for (p, tile_row) in tile.iter_mut().enumerate() {
                        for j in 0..16 {
                            let r = h * 16 + j;
                            let base = r * len + c * KC + 2 * p;
                            tile_row.0[2 * j] = rounded_rows[base];
                            tile_row.0[2 * j + 1] = rounded_rows[base + 1];
                        }
                    }
                }
            });
        let mut norms = vec![Line([f32::INFINITY; 16]); panels * NR / 16];
        for (j, &norm) in squared_norms.iter().enumerate() {
            norms[j / 16].0[j % 16] = norm;
        }
        let rounding = data
            .par_chunks(dim)
            .map(RoundingNorms::of)
            .reduce(RoundingNorms::default, RoundingNorms::max);
        Self {
            rows: packed,
            norms,
            chunks,
            panels,
            rounding,
        }
    }

    /// Bounds on the rounding norms of every map row.
    pub(super) fn rounding(&self) -> RoundingNorms {
        self.rounding
    }

    /// Number of panels (map rows rounded up to a multiple of [`NR`], divided by it).
    pub(super) fn panels(&self) -> usize {
        self.panels
    }
}

/// Rounds and packs `nq` row-major queries into groups of [`MR`] (two A tiles per chunk:
/// tile (c, h), row i, element kk = query h·16 + i of the group, element c·32 + kk),
/// zero-padding the last group.
pub(super) fn pack_queries(block: &[f32], dim: usize) -> Vec<u16> {
    let nq = block.len() / dim;
    let len = padded_len(dim);
    let chunks = len / KC;
    let groups = nq.div_ceil(MR);
    let mut packed = vec![0u16; groups * chunks * 2 * TILE];
    let mut rounded_row = vec![0u16; len];
    for (q, row) in block.chunks_exact(dim).enumerate() {
        round_row(row, &mut rounded_row);
        let (g, h, i) = (q / MR, (q % MR) / 16, q % 16);
        for c in 0..chunks {
            let start = ((g * chunks + c) * 2 + h) * TILE + i * KC;
            packed[start..start + KC].copy_from_slice(&rounded_row[c * KC..(c + 1) * KC]);
        }
    }
    packed
}

/// Upper bounds on `‖bf16(x)‖` and `‖x − bf16(x)‖` of one vector (or, as maxima, of every
/// row of the map): what the bf16 rounding error of a dot product depends on.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct RoundingNorms {
    /// `‖bf16(x)‖` (rounded up).
    pub(super) rounded: f64,
    /// `‖x − bf16(x)‖` (rounded up).
    pub(super) residual: f64,
}

impl RoundingNorms {
    /// The norms of one row: the residuals `x − bf16(x)` are exact in f32, their squares
    /// and the squares of the bf16 values exact in f64; the f64 sums and square roots are
    /// rounded up by a relative `(dim + 2) · 2⁻⁵²`.
    pub(super) fn of(row: &[f32]) -> Self {
        let (mut rounded, mut residual) = (0f64, 0f64);
        for &x in row {
            let h = f32::from_bits(u32::from(bf16_round(x)) << 16);
            let r = f64::from(x - h);
            rounded += f64::from(h) * f64::from(h);
            residual += r * r;
        }
        let up = 1.0 + (row.len() as f64 + 2.0) * f64::EPSILON;
        Self {
            rounded: rounded.sqrt() * up,
            residual: residual.sqrt() * up,
        }
    }

    /// Component-wise maximum.
    pub(super) fn max(self, other: Self) -> Self {
        Self {
            rounded: self.rounded.max(other.rounded),
            residual: self.residual.max(other.residual),
        }
    }
}

/// Bound on `|approx' − (‖m‖² − 2 q·m)|` for the values of this kernel: a query of norm
/// `q_norm` with rounding norms `q`, any map row of norm at most `max_norm` whose rounding
/// norms are bounded by `map`, `dim` dimensions.
///
/// With `q = q_h + q_r` (`q_h = bf16(q)`) and `m = m_h + m_r`, `q·m − q_h·m_h =
/// q_h·m_r + q_r·m_h + q_r·m_r`, bounded by Cauchy–Schwarz with the rounding norms (about
/// half of the worst case `(2 u_b + u_b²) ‖q‖ ‖m‖` for rounding errors spread over the
/// dimensions, `u_b = 2⁻⁸`). Further terms: the f32 squared norm (`γ_d ‖m‖²`, any order);
/// the f32 accumulation of the `n` (`dim` padded to 32) exact bf16 products in any order
/// and with any rounding mode of relative error ≤ 2⁻²³ (`γ_n Σ|q_h,i m_h,i| ≤ γ_n ‖q_h‖
/// ‖m_h‖`); flushing of subnormal inputs, products and partial sums to zero (AMX's DAZ/FTZ,
/// at most 2⁻¹²⁶ times the partner element or absolute per step); the last fused
/// multiply-add; the f64 reference distance's own rounding. A margin of 1 % on top.
pub(super) fn value_error_bound(
    dim: usize,
    q_norm: f64,
    q: RoundingNorms,
    max_norm: f64,
    map: RoundingNorms,
) -> f64 {
    let gamma = |n: usize, unit: f64| {
        let nu = n as f64 * unit;
        nu / (1.0 - nu)
    };
    let u32_rn = f64::from(f32::EPSILON) / 2.0;
    let n = padded_len(dim);
    let m = max_norm;
    let norm_err = gamma(dim, u32_rn) * m * m;
    let tiny = 2f64.powi(-126);
    let rounding = q.rounded * map.residual + q.residual * map.rounded + q.residual * map.residual;
    let dot_err = rounding
        + gamma(n, 2.0 * u32_rn) * q.rounded * map.rounded
        + 4.0 * n as f64 * tiny * (1.0 + q.rounded + map.rounded);
    let fma_err = u32_rn * (m * m + norm_err + 2.0 * (q_norm * m + dot_err));
    // The f64 reference distance's own rounding (γ_d in f64 of Σ(q_i − m_i)² ≤ (‖q‖ + ‖m‖)²).
    let reference_err = gamma(dim + 1, f64::EPSILON / 2.0) * (q_norm + m) * (q_norm + m);
    1.01 * (norm_err + 2.0 * dot_err + fma_err + reference_err)
}

/// Offers every map row to the [`TopCandidates`] of every query of the block (`tops[q]`
/// for query `q`; values `approx' = ‖m‖² − 2 q·m`), map blocks of `map_block_panels`
/// panels at a time.
///
/// # Safety
/// [`available`] must have returned true in this process (AMX-TILE, AMX-BF16, AVX-512F,
/// tile state permitted).
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn scan(
    packed_queries: &[u16],
    map: &AmxMap,
    map_block_panels: usize,
    tops: &mut [TopCandidates],
) {
    let groups = tops.len().div_ceil(MR);
    let chunks = map.chunks;
    assert!(packed_queries.len() == groups * chunks * 2 * TILE && map_block_panels > 0);
    assert!(map.rows.len() == map.panels * chunks * 2 * 16 && map.norms.len() == map.panels * 2);
    let mut thresholds = vec![f32::NEG_INFINITY; groups * MR];
    for (t, top) in thresholds.iter_mut().zip(tops.iter()) {
        *t = top.threshold;
    }
    // Palette 1; tiles 0..8 all 16 rows × 64 bytes.
    let mut config = Line([0.0; 16]);
    {
        let bytes: &mut [u8; 64] = bytemuck_line(&mut config);
        bytes[0] = 1;
        for t in 0..8 {
            bytes[16 + 2 * t] = 64;
            bytes[48 + t] = 16;
        }
    }
    // SAFETY: AMX is usable (caller's contract); the configuration is 64 readable bytes.
    // The tile configuration is thread state that only this function's asm blocks use
    // (the compiler emits no AMX instructions of its own), released at the end.
    unsafe {
        asm!("ldtilecfg [{cfg}]", cfg = in(reg) (&raw const config).cast::<u8>(), options(nostack, readonly));
    }
    let mut out = [Line([0.0; 16]); 2 * MR];
    let mut first_panel = 0;
    while first_panel < map.panels {
        let end_panel = (first_panel + map_block_panels).min(map.panels);
        for g in 0..groups {
            let group = &packed_queries[g * chunks * 2 * TILE..(g + 1) * chunks * 2 * TILE];
            let tops_end = ((g + 1) * MR).min(tops.len());
            let group_tops = &mut tops[g * MR..tops_end];
            let group_thresholds = &mut thresholds[g * MR..(g + 1) * MR];
            for p in first_panel..end_panel {
                // SAFETY: tiles configured above; `group` holds chunks × 2 A tiles, panel p
                // of the map chunks × 2 B tiles (asserted above, p < panels); `out` holds
                // 32 × 32 floats.
                unsafe { panel(group, map, p, &mut out, group_tops, group_thresholds) };
            }
        }
        first_panel = end_panel;
    }
    // SAFETY: releases the tile state configured above.
    unsafe {
        asm!("tilerelease", options(nostack, nomem));
    }
}

/// The 64 bytes of a [`Line`] (tile configuration).
fn bytemuck_line(line: &mut Line) -> &mut [u8; 64] {
    // SAFETY: `Line` is 64 bytes of plain data (repr(C), align 64), every bit pattern of
    // which is a valid `[u8; 64]` and vice versa.
    unsafe { &mut *(&raw mut *line).cast::<[u8; 64]>() }
}

/// One group of [`MR`] queries against panel `p`: the tile dot products, then the masked
/// threshold test and the offers of the lanes that pass.
///
/// # Safety
/// Tiles configured by [`scan`]; `group.len() == map.chunks * 2 * TILE`; `p < map.panels`;
/// `thresholds.len() == MR`; `tops.len() <= MR`.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn panel(
    group: &[u16],
    map: &AmxMap,
    p: usize,
    out: &mut [Line; 2 * MR],
    tops: &mut [TopCandidates],
    thresholds: &mut [f32],
) {
    let chunks = map.chunks;
    // SAFETY (whole block): the A tiles of the group are `chunks × 2 × 1 KiB` from
    // `group`, the B tiles of panel p the same amount from row `p · chunks · 32` of
    // `map.rows`; the loop reads exactly those (2 KiB per chunk on each side, chunks ≥ 1)
    // with row stride 64. `out` is 32 rows of 128 bytes: tmm0/tmm1 fill the left/right
    // halves of rows 0..16, tmm2/tmm3 of rows 16..32.
    unsafe {
        let a = group.as_ptr();
        let b = map.rows.as_ptr().add(p * chunks * 32).cast::<u16>();
        let c = out.as_mut_ptr().cast::<f32>();
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "2:",
            "tileloadd tmm4, [{a} + {s}*1]",
            "tileloadd tmm5, [{a} + {s}*1 + 1024]",
            "tileloaddt1 tmm6, [{b} + {s}*1]",
            "tileloaddt1 tmm7, [{b} + {s}*1 + 1024]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "add {a}, 2048",
            "add {b}, 2048",
            "dec {n}",
            "jnz 2b",
            "tilestored [{c} + {s2}*1], tmm0",
            "tilestored [{c} + {s2}*1 + 64], tmm1",
            "tilestored [{c} + {s2}*1 + 2048], tmm2",
            "tilestored [{c} + {s2}*1 + 2112], tmm3",
            a = inout(reg) a => _,
            b = inout(reg) b => _,
            n = inout(reg) chunks => _,
            c = in(reg) c,
            s = in(reg) 64usize,
            s2 = in(reg) 128usize,
            out("tmm0") _, out("tmm1") _, out("tmm2") _, out("tmm3") _,
            out("tmm4") _, out("tmm5") _, out("tmm6") _, out("tmm7") _,
            options(nostack),
        );
        let norms = map.norms.as_ptr().add(p * 2).cast::<f32>();
        let n0 = _mm512_load_ps(norms);
        let n1 = _mm512_load_ps(norms.add(16));
        let minus_two = _mm512_set1_ps(-2.0);
        for (i, top) in tops.iter_mut().enumerate() {
            let row = out.as_ptr().add(2 * i).cast::<f32>();
            let d0 = _mm512_fmadd_ps(_mm512_load_ps(row), minus_two, n0);
            let d1 = _mm512_fmadd_ps(_mm512_load_ps(row.add(16)), minus_two, n1);
            let t = _mm512_set1_ps(thresholds[i]);
            let hits = u32::from(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(d0, t))
                | (u32::from(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(d1, t)) << 16);
            if hits != 0 {
                let mut values = [0f32; NR];
                _mm512_storeu_ps(values.as_mut_ptr(), d0);
                _mm512_storeu_ps(values.as_mut_ptr().add(16), d1);
                offer_hits(top, &mut thresholds[i], &values, hits, p * NR);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_rounds_to_nearest_even() {
        // Ties round to even: 1 + 2^-8 is halfway between 1 and 1 + 2^-7.
        assert_eq!(bf16_value(bf16_round(1.0 + 2f32.powi(-8))), 1.0);
        assert_eq!(
            bf16_value(bf16_round(1.0 + 3.0 * 2f32.powi(-8))),
            1.0 + 2.0 * 2f32.powi(-7)
        );
        assert_eq!(bf16_value(bf16_round(-2.5)), -2.5);
        assert_eq!(bf16_value(bf16_round(0.0)), 0.0);
        for &x in &[
            1.0f32,
            -0.3,
            std::f32::consts::PI,
            1e-30,
            -7.5e12,
            123.456,
            1.0 - 1e-7,
        ] {
            let h = f64::from(bf16_value(bf16_round(x)));
            let x = f64::from(x);
            assert!((x - h).abs() <= x.abs() * 2f64.powi(-8), "{x} -> {h}");
        }
    }

    #[test]
    fn rounding_norms_bound_the_actual_residuals() {
        let row: Vec<f32> = (0..300)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.0137)
            .collect();
        let norms = RoundingNorms::of(&row);
        let (mut h2, mut r2) = (0f64, 0f64);
        for &x in &row {
            let h = f64::from(bf16_value(bf16_round(x)));
            h2 += h * h;
            r2 += (f64::from(x) - h).powi(2);
        }
        assert!(norms.rounded >= h2.sqrt() && norms.rounded <= h2.sqrt() * (1.0 + 1e-12));
        assert!(norms.residual >= r2.sqrt() && norms.residual <= r2.sqrt() * (1.0 + 1e-12));
        // Residuals: at most 2⁻⁸ of each value, so of the norm too.
        let norm = row
            .iter()
            .map(|&x| f64::from(x).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(norms.residual > 0.0 && norms.residual <= norm * 2f64.powi(-8) * (1.0 + 1e-12));
        assert_eq!(RoundingNorms::of(&[0.0, 1.0, -0.5]).residual, 0.0);
    }

    #[test]
    fn value_error_bound_is_small_and_grows_with_the_norms() {
        let side = |norm: f64| RoundingNorms {
            rounded: norm,
            residual: norm * 2f64.powi(-9),
        };
        // About 2 · 2 · 2⁻⁹ · ‖q‖ ‖m‖ for these residuals.
        let b = value_error_bound(256, 16.0, side(16.0), 17.0, side(17.0));
        assert!(b > 4.0 * 2f64.powi(-9) * 16.0 * 17.0 && b < 2.5, "{b}");
        assert!(value_error_bound(256, 32.0, side(32.0), 17.0, side(17.0)) > b);
        assert!(value_error_bound(512, 16.0, side(16.0), 17.0, side(17.0)) > b);
    }
}
