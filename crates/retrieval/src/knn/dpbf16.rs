//! AVX512-BF16 candidate search: `VDPBF16PS` dot products of bf16 values with f32
//! accumulation, fused with the top-k threshold test (x86-64 only, chosen at run time when
//! the CPU has AVX512_BF16 and no usable AMX, on CPUs where the instruction runs at the
//! f32 FMA's instruction rate: twice the multiply-adds per instruction).
//!
//! **Precision.** The same single bf16 rounding (round to nearest even) of queries and
//! map as the AMX kernel (`amx.rs`), zero padding to an even length, products of bf16 pairs
//! exact in f32 and accumulated in f32 (the instruction flushes subnormal inputs and
//! outputs to zero and rounds to nearest even, whatever MXCSR says). The AMX kernel's
//! bound (`amx::value_error_bound`) assumes exactly this — the f32 accumulation of the
//! exact products in any order, any rounding of relative error ≤ 2⁻²³, DAZ/FTZ flushing, at
//! most `dim` padded to 32 accumulations per lane — so it holds here unchanged, and the
//! caller keeps every row within twice that bound of the running k-th value
//! (`TopCandidates::within_reach`) before the exact re-ranking.
//!
//! **Layout.** As the f32 kernel (`fused.rs`), with pairs of dimensions in place of
//! dimensions: the map in panels of [`NR`] = 32 rows, per pair `p` of the (even-padded)
//! dimension one 128-byte row of 32 dwords (row `j`'s dword: `bf16(m[2p])` in the low half,
//! `bf16(m[2p + 1])` in the high half, the layout `VDPBF16PS` multiplies lane-wise). Query
//! groups of [`MR`] = 14 queries store each pair of a query as one dword, broadcast to all
//! lanes; 28 zmm accumulators hold the `MR × 32` dot products over the whole dimension.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::{
    __m512, __m512bh, _mm512_cmp_ps_mask, _mm512_dpbf16_ps, _mm512_fmadd_ps, _mm512_load_ps,
    _mm512_set1_ps, _mm512_setzero_ps, _mm512_storeu_ps, _mm_prefetch, _CMP_LT_OQ, _MM_HINT_T0,
};

use rayon::prelude::*;

use super::amx::{bf16_round, RoundingNorms};
use super::fused::offer_hits;
use super::TopCandidates;

/// Map rows per packed panel (two zmm registers); equal to the f32 kernel's panel width,
/// whose cold path (`offer_hits`) this kernel shares.
pub(super) const NR: usize = 32;
/// Queries per micro-kernel group (2 × 14 = 28 accumulator registers).
pub(super) const MR: usize = 14;
/// How many pairs (panel rows of 128 bytes) ahead the kernel prefetches.
const PREFETCH_ROWS: usize = 8;

/// Whether this kernel is the fastest candidate search here: the CPU has AVX-512F and
/// AVX512_BF16, and is an AMD one. (AMD's Zen 4 and later issue `VDPBF16PS` at the rate of
/// a 512-bit FMA, twice its multiply-adds; on the Intel CPUs measured, which have AMX
/// besides, it ran at a quarter of the FMA rate, slower than the f32 kernel.)
pub(super) fn preferred() -> bool {
    available() && is_amd()
}

/// Whether the CPU can run this kernel (AVX-512F and AVX512_BF16).
pub(super) fn available() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bf16")
}

/// CPUID vendor string "AuthenticAMD".
fn is_amd() -> bool {
    let leaf0 = std::arch::x86_64::__cpuid(0);
    let mut vendor = [0u8; 12];
    vendor[..4].copy_from_slice(&leaf0.ebx.to_le_bytes());
    vendor[4..8].copy_from_slice(&leaf0.edx.to_le_bytes());
    vendor[8..].copy_from_slice(&leaf0.ecx.to_le_bytes());
    &vendor == b"AuthenticAMD"
}

/// One 64-byte-aligned cache line of 16 dwords (f32 bit patterns of bf16 pairs, or norms).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// The dword of the bf16 pair `(lo, hi)`, as the bits of an f32.
#[inline]
fn pair_bits(lo: f32, hi: f32) -> f32 {
    f32::from_bits(u32::from(bf16_round(lo)) | (u32::from(bf16_round(hi)) << 16))
}

/// Number of dimension pairs (dimension padded to an even length).
fn pairs_of(dim: usize) -> usize {
    dim.div_ceil(2)
}

/// Element `kk` of `row`, zero past its end (the padding dimension).
#[inline]
fn element(row: &[f32], kk: usize) -> f32 {
    row.get(kk).copied().unwrap_or(0.0)
}

/// The map rounded to bf16 and packed into 32-row panels of pair rows, with the squared
/// norms per panel lane.
#[derive(Debug, Clone)]
pub(super) struct Bf16Map {
    /// `panels × pairs × 2` lines.
    lines: Vec<Line>,
    /// `panels × NR` squared norms (+∞ for padding rows).
    norms: Vec<Line>,
    pairs: usize,
    panels: usize,
    /// Maxima over the map rows of their [`RoundingNorms`].
    rounding: RoundingNorms,
}

impl Bf16Map {
    /// Rounds and packs the row-major `data` (`rows × dim`) with its f32 squared norms
    /// (panels in parallel on the rayon pool).
    pub(super) fn new(data: &[f32], dim: usize, squared_norms: &[f32]) -> Self {
        let rows = squared_norms.len();
        let panels = rows.div_ceil(NR);
        let pairs = pairs_of(dim);
        let mut lines = vec![Line([0.0; 16]); panels * pairs * 2];
        lines
            .par_chunks_mut(pairs * 2)
            .zip(data.par_chunks(dim * NR))
            .for_each(|(panel, src)| {
                for (lane, row) in src.chunks_exact(dim).enumerate() {
                    for (p, pair) in panel.chunks_exact_mut(2).enumerate() {
                        pair[lane / 16].0[lane % 16] =
                            pair_bits(element(row, 2 * p), element(row, 2 * p + 1));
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
            lines,
            norms,
            pairs,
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

/// Rounds and packs `nq` row-major queries into groups of [`MR`] (`pairs × MR` dwords each,
/// pair p of query i of the group at `group_start + p * MR + i`), zero-padding the last
/// group.
pub(super) fn pack_queries(block: &[f32], dim: usize) -> Vec<f32> {
    let nq = block.len() / dim;
    let pairs = pairs_of(dim);
    let groups = nq.div_ceil(MR);
    let mut packed = vec![0f32; groups * pairs * MR];
    for (q, row) in block.chunks_exact(dim).enumerate() {
        let (g, i) = (q / MR, q % MR);
        for p in 0..pairs {
            packed[(g * pairs + p) * MR + i] =
                pair_bits(element(row, 2 * p), element(row, 2 * p + 1));
        }
    }
    packed
}

/// Offers every map row to the [`TopCandidates`] of every query of the block (`tops[q]`
/// for query `q`; values `approx' = ‖m‖² − 2 q·m` from the bf16 dot products), map blocks
/// of `map_block_panels` panels at a time.
///
/// # Safety
/// [`available`] must have returned true (AVX-512F and AVX512_BF16).
#[target_feature(enable = "avx512f,avx512bf16")]
pub(super) unsafe fn scan(
    packed_queries: &[f32],
    map: &Bf16Map,
    map_block_panels: usize,
    tops: &mut [TopCandidates],
) {
    let pairs = map.pairs;
    let groups = tops.len().div_ceil(MR);
    assert!(packed_queries.len() == groups * pairs * MR && map_block_panels > 0);
    assert!(map.lines.len() == map.panels * pairs * 2 && map.norms.len() == map.panels * 2);
    // Thresholds of every query in group order; padding queries never accept (−∞).
    let mut thresholds = vec![f32::NEG_INFINITY; groups * MR];
    for (t, top) in thresholds.iter_mut().zip(tops.iter()) {
        *t = top.threshold;
    }
    let mut first_panel = 0;
    while first_panel < map.panels {
        let end_panel = (first_panel + map_block_panels).min(map.panels);
        for g in 0..groups {
            let group = &packed_queries[g * pairs * MR..(g + 1) * pairs * MR];
            let tops_end = ((g + 1) * MR).min(tops.len());
            let group_tops = &mut tops[g * MR..tops_end];
            let group_thresholds = &mut thresholds[g * MR..(g + 1) * MR];
            for p in first_panel..end_panel {
                // SAFETY: AVX-512F and AVX512_BF16 are enabled for this function; `group`
                // holds pairs × MR dwords and panel p of the map pairs × NR dwords plus NR
                // norms (asserted above, p < panels).
                unsafe { panel(group, map, p, group_tops, group_thresholds) };
            }
        }
        first_panel = end_panel;
    }
}

/// Reinterprets 16 dwords of bf16 pairs as the operand type of `VDPBF16PS`.
#[inline(always)]
fn as_bf16_pairs(v: __m512) -> __m512bh {
    // SAFETY: both are 64-byte plain SIMD values; every bit pattern is valid for either.
    unsafe { std::mem::transmute::<__m512, __m512bh>(v) }
}

/// One group of [`MR`] queries against panel `p`: the register-tiled bf16 dot products,
/// then the masked threshold test and the offers of the lanes that pass.
///
/// # Safety
/// AVX-512F and AVX512_BF16; `group.len() == map.pairs * MR`; `p < map.panels`;
/// `thresholds.len() == MR`; `tops.len() <= MR`.
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
unsafe fn panel(
    group: &[f32],
    map: &Bf16Map,
    p: usize,
    tops: &mut [TopCandidates],
    thresholds: &mut [f32],
) {
    let pairs = map.pairs;
    let mut c0: [__m512; MR] = [_mm512_setzero_ps(); MR];
    let mut c1: [__m512; MR] = [_mm512_setzero_ps(); MR];
    // SAFETY (whole block): panel p spans lines [p·pairs·2, (p+1)·pairs·2) of `map.lines`
    // (checked by the caller's assert), each 64-byte aligned; `group` holds pairs × MR
    // dwords.
    unsafe {
        let mut b = map.lines.as_ptr().add(p * pairs * 2).cast::<f32>();
        let mut a = group.as_ptr();
        for _ in 0..pairs {
            // The panel streams from L2: ask for the lines PREFETCH_ROWS pairs ahead (past
            // the panel's end they are the next panel's; prefetches never fault).
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PREFETCH_ROWS * NR).cast());
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PREFETCH_ROWS * NR + 16).cast());
            let b0 = as_bf16_pairs(_mm512_load_ps(b));
            let b1 = as_bf16_pairs(_mm512_load_ps(b.add(16)));
            for i in 0..MR {
                let ai = as_bf16_pairs(_mm512_set1_ps(*a.add(i)));
                c0[i] = _mm512_dpbf16_ps(c0[i], ai, b0);
                c1[i] = _mm512_dpbf16_ps(c1[i], ai, b1);
            }
            b = b.add(NR);
            a = a.add(MR);
        }
        let norms = map.norms.as_ptr().add(p * 2).cast::<f32>();
        let n0 = _mm512_load_ps(norms);
        let n1 = _mm512_load_ps(norms.add(16));
        let minus_two = _mm512_set1_ps(-2.0);
        for (i, top) in tops.iter_mut().enumerate() {
            let d0 = _mm512_fmadd_ps(c0[i], minus_two, n0);
            let d1 = _mm512_fmadd_ps(c1[i], minus_two, n1);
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
    fn pairs_pack_low_element_in_the_low_half() {
        let bits = pair_bits(1.0, -2.0).to_bits();
        assert_eq!(bits & 0xffff, 0x3f80);
        assert_eq!(bits >> 16, 0xc000);
        // Odd dimension: the last pair's high half is the zero padding.
        let packed = pack_queries(&[1.0, 2.0, 3.0], 3);
        assert_eq!(packed.len(), 2 * MR);
        assert_eq!(packed[MR].to_bits(), 0x4040);
        assert!(packed[1..MR].iter().all(|v| v.to_bits() == 0));
    }

    #[test]
    fn map_panels_hold_each_row_in_its_lane() {
        let dim = 3;
        let rows = 40; // two panels, the second one padded
        let data: Vec<f32> = (0..rows * dim).map(|v| v as f32).collect();
        let norms: Vec<f32> = data
            .chunks_exact(dim)
            .map(|r| r.iter().map(|x| x * x).sum())
            .collect();
        let map = Bf16Map::new(&data, dim, &norms);
        assert_eq!((map.panels(), map.pairs), (2, 2));
        for j in 0..rows {
            let (panel, lane) = (j / NR, j % NR);
            for p in 0..2 {
                let line = &map.lines[(panel * 2 + p) * 2 + lane / 16];
                let want = pair_bits(
                    element(&data[j * dim..(j + 1) * dim], 2 * p),
                    element(&data[j * dim..(j + 1) * dim], 2 * p + 1),
                );
                assert_eq!(
                    line.0[lane % 16].to_bits(),
                    want.to_bits(),
                    "row {j} pair {p}"
                );
            }
            assert_eq!(map.norms[j / 16].0[j % 16], norms[j]);
        }
        assert!(map.norms[rows / 16].0[rows % 16].is_infinite());
    }
}
