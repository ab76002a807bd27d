//! AVX-512 candidate search fused with the top-k threshold test (x86-64 only, chosen at run
//! time when the CPU has AVX-512F).
//!
//! The map is packed once into panels of [`NR`] = 32 rows, each stored `dim × 32` (element
//! (row j, dim kk) at `panel_start + kk * 32 + j`, 64-byte aligned), the last panel padded
//! with zero rows whose squared norm is +∞ so they never pass a threshold. A query block is
//! packed into groups of [`MR`] queries (`dim × MR`). The micro-kernel keeps the `MR × 32`
//! dot products of one group and one panel in 28 zmm accumulators over the whole dimension
//! (one FMA chain per lane, queries broadcast from memory), then forms
//! `approx' = ‖m‖² − 2 q·m` per lane (‖q‖² is a per-query constant and is left out) and
//! compares the 32 lanes with each query's current threshold under a mask: only the lanes
//! below it (a few per query over a whole map) reach the query's [`TopCandidates`]. The
//! `queries × map` distance matrix is never written.
//!
//! Loop order per query block: map blocks of `map_block` rows (kept in L2) × query groups
//! (one group, `MR × dim` floats, stays in L1) × panels of the map block.
//!
//! Rounding: every lane's dot product is one sequential f32 FMA chain over the dimension
//! and `approx'` one more fused multiply-add, so the error bound of the portable GEMM form
//! (`γ_d (‖q‖ + ‖m‖)²`, see `DescriptorIndex::search_block`) holds unchanged; the caller's
//! exact re-ranking makes the result identical to the brute-force scan.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::{
    __m512, _mm512_cmp_ps_mask, _mm512_fmadd_ps, _mm512_load_ps, _mm512_set1_ps, _mm512_setzero_ps,
    _mm512_storeu_ps, _mm_prefetch, _CMP_LT_OQ, _MM_HINT_T0,
};

use super::TopCandidates;

/// Map rows per packed panel (two zmm registers).
pub(super) const NR: usize = 32;
/// Queries per micro-kernel group (2 × 14 = 28 accumulator registers).
pub(super) const MR: usize = 14;
/// How many dimensions (panel rows of 128 bytes) ahead the kernel prefetches.
const PREFETCH_ROWS: usize = 8;

/// One 64-byte-aligned cache line of 16 floats: the storage unit of the packed panels.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// The map packed into 32-row panels, with the squared norms per panel lane.
#[derive(Debug, Clone)]
pub(super) struct PackedMap {
    /// `panels × dim × NR` floats.
    lines: Vec<Line>,
    /// `panels × NR` squared norms (+∞ for padding rows).
    norms: Vec<Line>,
    dim: usize,
    panels: usize,
}

impl PackedMap {
    /// Packs the row-major `data` (`rows × dim`) with its f32 squared norms.
    pub(super) fn new(data: &[f32], dim: usize, squared_norms: &[f32]) -> Self {
        let rows = squared_norms.len();
        let panels = rows.div_ceil(NR);
        let mut lines = vec![Line([0.0; 16]); panels * dim * NR / 16];
        let mut norms = vec![Line([f32::INFINITY; 16]); panels * NR / 16];
        for (panel, rows) in lines
            .chunks_exact_mut(dim * NR / 16)
            .zip(data.chunks(dim * NR))
        {
            // One panel: dim rows of NR floats (two lines each).
            for (kk, pair) in panel.chunks_exact_mut(2).enumerate() {
                let [low, high] = pair else {
                    unreachable!("chunks_exact_mut(2)")
                };
                for (lane, row) in rows.chunks_exact(dim).enumerate() {
                    let line = if lane < 16 { &mut *low } else { &mut *high };
                    line.0[lane % 16] = row[kk];
                }
            }
        }
        for (j, &norm) in squared_norms.iter().enumerate() {
            norms[j / 16].0[j % 16] = norm;
        }
        Self {
            lines,
            norms,
            dim,
            panels,
        }
    }

    /// Number of panels (map rows rounded up to a multiple of [`NR`], divided by it).
    pub(super) fn panels(&self) -> usize {
        self.panels
    }
}

/// Packs `nq` row-major queries into groups of [`MR`] (`dim × MR` each, element (query i,
/// dim kk) at `group_start + kk * MR + i`), zero-padding the last group.
pub(super) fn pack_queries(block: &[f32], dim: usize) -> Vec<f32> {
    let nq = block.len() / dim;
    let groups = nq.div_ceil(MR);
    let mut packed = vec![0f32; groups * dim * MR];
    for (q, row) in block.chunks_exact(dim).enumerate() {
        let (g, i) = (q / MR, q % MR);
        for (kk, &v) in row.iter().enumerate() {
            packed[(g * dim + kk) * MR + i] = v;
        }
    }
    packed
}

/// Offers every map row to the [`TopCandidates`] of every query of the block (`tops[q]`
/// for query `q`; values `approx' = ‖m‖² − 2 q·m`), map blocks of `map_block_panels`
/// panels at a time.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn scan(
    packed_queries: &[f32],
    map: &PackedMap,
    map_block_panels: usize,
    tops: &mut [TopCandidates],
) {
    let dim = map.dim;
    let groups = tops.len().div_ceil(MR);
    assert!(packed_queries.len() == groups * dim * MR && map_block_panels > 0);
    assert!(map.lines.len() == map.panels * dim * NR / 16 && map.norms.len() == map.panels * 2);
    // Thresholds of every query in group order; padding queries never accept (−∞).
    let mut thresholds = vec![f32::NEG_INFINITY; groups * MR];
    for (t, top) in thresholds.iter_mut().zip(tops.iter()) {
        *t = top.threshold;
    }
    let mut first_panel = 0;
    while first_panel < map.panels {
        let end_panel = (first_panel + map_block_panels).min(map.panels);
        for g in 0..groups {
            let group = &packed_queries[g * dim * MR..(g + 1) * dim * MR];
            let tops_end = ((g + 1) * MR).min(tops.len());
            let group_tops = &mut tops[g * MR..tops_end];
            let group_thresholds = &mut thresholds[g * MR..(g + 1) * MR];
            for p in first_panel..end_panel {
                // SAFETY: AVX-512F is enabled for this function; `group` holds dim × MR
                // floats and panel p of the map dim × NR floats plus NR norms (asserted
                // above, p < panels).
                unsafe { panel(group, map, p, group_tops, group_thresholds) };
            }
        }
        first_panel = end_panel;
    }
}

/// One group of [`MR`] queries against panel `p`: the register-tiled dot products, then the
/// masked threshold test and the offers of the lanes that pass.
///
/// # Safety
/// AVX-512F; `group.len() == map.dim * MR`; `p < map.panels`; `thresholds.len() == MR`.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn panel(
    group: &[f32],
    map: &PackedMap,
    p: usize,
    tops: &mut [TopCandidates],
    thresholds: &mut [f32],
) {
    let dim = map.dim;
    let mut c0: [__m512; MR] = [_mm512_setzero_ps(); MR];
    let mut c1: [__m512; MR] = [_mm512_setzero_ps(); MR];
    // SAFETY (whole block): panel p spans lines [p·dim·2, (p+1)·dim·2) of `map.lines`
    // (checked by the caller's assert), each 64-byte aligned; `group` holds dim × MR floats.
    unsafe {
        let mut b = map.lines.as_ptr().add(p * dim * 2).cast::<f32>();
        let mut a = group.as_ptr();
        for _ in 0..dim {
            // The panel streams from L2: ask for the lines PREFETCH_ROWS dims ahead (past
            // the panel's end they are the next panel's, the next one this loop visits;
            // prefetches never fault).
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PREFETCH_ROWS * NR).cast());
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PREFETCH_ROWS * NR + 16).cast());
            let b0 = _mm512_load_ps(b);
            let b1 = _mm512_load_ps(b.add(16));
            for i in 0..MR {
                let ai = _mm512_set1_ps(*a.add(i));
                c0[i] = _mm512_fmadd_ps(ai, b0, c0[i]);
                c1[i] = _mm512_fmadd_ps(ai, b1, c1[i]);
            }
            b = b.add(NR);
            a = a.add(MR);
        }
        let norms = map.norms.as_ptr().add(p * 2).cast::<f32>();
        let n0 = _mm512_load_ps(norms);
        let n1 = _mm512_load_ps(norms.add(16));
        let minus_two = _mm512_set1_ps(-2.0);
        for i in 0..MR {
            let d0 = _mm512_fmadd_ps(c0[i], minus_two, n0);
            let d1 = _mm512_fmadd_ps(c1[i], minus_two, n1);
            let t = _mm512_set1_ps(thresholds[i]);
            let hits = u32::from(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(d0, t))
                | (u32::from(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(d1, t)) << 16);
            if hits != 0 {
                let mut values = [0f32; NR];
                _mm512_storeu_ps(values.as_mut_ptr(), d0);
                _mm512_storeu_ps(values.as_mut_ptr().add(16), d1);
                offer_hits(&mut tops[i], &mut thresholds[i], &values, hits, p * NR);
            }
        }
    }
}

/// The cold path: offers the lanes set in `hits` (map rows `first + lane`); shared with the
/// AMX kernel.
#[cold]
#[inline(never)]
pub(super) fn offer_hits(
    top: &mut TopCandidates,
    threshold: &mut f32,
    values: &[f32; NR],
    mut hits: u32,
    first: usize,
) {
    while hits != 0 {
        let l = hits.trailing_zeros() as usize;
        hits &= hits - 1;
        top.offer(values[l], first + l);
    }
    *threshold = top.threshold;
}
