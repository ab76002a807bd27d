//! Exact k-nearest-neighbour search over f32 descriptors by Euclidean distance.
//!
//! [`DescriptorIndex::search`] computes approximate squared distances of queries to map rows
//! in the form `‖q‖² + ‖m‖² − 2 q·m` (f32), keeps a few more than `k` candidates per query
//! (a threshold buffer), then re-ranks the candidates by the exact squared distance
//! `Σ (q_i − m_i)²` accumulated in f64 — the very function [`brute_force_knn`] uses. Three
//! candidate searches exist ([`KnnKernel`]), picked at run time: on CPUs with AMX-BF16
//! (and the OS's permission, Linux) bf16 tile dot products fused with the threshold test
//! (`knn/amx.rs`); on AMD CPUs with AVX512_BF16 and no AMX, `VDPBF16PS` register tiles
//! fused with it (`knn/dpbf16.rs`); on other CPUs with AVX-512F a register-tiled f32
//! micro-kernel fused with it (`knn/fused.rs`); none writes the distance matrix. Elsewhere, or when
//! asked, the portable path: one GEMM per block (the `gemm` crate) into a distance block
//! that is then scanned. A rigorous bound on the rounding error of the approximate values
//! (f32: valid for any summation order, so for both f32 searches; bf16: its own, wider
//! bound) decides whether the candidate list provably holds the true top `k`; when it might
//! not (many near-ties), that one query falls back to an exact scan. The result is
//! therefore *identical* to [`brute_force_knn`], indices and distances, not just close.
//!
//! **Ties:** neighbours are ordered by (exact f64 squared distance, map index): among map
//! rows at exactly the same distance the lower index comes first, and the cut at `k` keeps
//! the lower indices.
//!
//! Query blocks run in parallel on the rayon pool; each block's search is single-threaded.

use std::cmp::Ordering;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RetrievalError};

#[cfg(target_arch = "x86_64")]
mod amx;
#[cfg(target_arch = "x86_64")]
mod dpbf16;
#[cfg(target_arch = "x86_64")]
mod fused;

/// A validated, row-major set of finite f32 descriptors of one dimension.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptors {
    data: Vec<f32>,
    dim: usize,
}

impl Descriptors {
    /// Wraps a flat row-major buffer of `rows × dim` values. `set` names the set in errors.
    ///
    /// Errors: dimension 0, a length that is not a multiple of `dim`, no rows, a NaN or
    /// infinite value, or a row whose squared norm does not fit in f32.
    pub fn new(set: &'static str, data: Vec<f32>, dim: usize) -> Result<Self> {
        if dim == 0 {
            return Err(RetrievalError::ZeroDimension { set });
        }
        if !data.len().is_multiple_of(dim) {
            return Err(RetrievalError::RaggedDescriptors {
                set,
                len: data.len(),
                dim,
            });
        }
        if data.is_empty() {
            return Err(RetrievalError::EmptySet { set });
        }
        for (row, values) in data.chunks_exact(dim).enumerate() {
            let mut squared_norm = 0f64;
            for (col, &v) in values.iter().enumerate() {
                if !v.is_finite() {
                    return Err(RetrievalError::NonFinite {
                        set,
                        row,
                        col,
                        value: f64::from(v),
                    });
                }
                squared_norm += f64::from(v) * f64::from(v);
            }
            // Leave headroom: ‖q‖² + ‖m‖² must stay finite in f32 too.
            if squared_norm > f64::from(f32::MAX) / 8.0 {
                return Err(RetrievalError::NormOverflow {
                    set,
                    row,
                    squared_norm,
                });
            }
        }
        Ok(Self { data, dim })
    }

    /// Builds from one `Vec` per descriptor (all of the same length).
    pub fn from_rows(set: &'static str, rows: &[Vec<f32>]) -> Result<Self> {
        let Some(first) = rows.first() else {
            return Err(RetrievalError::EmptySet { set });
        };
        let dim = first.len();
        let mut data = Vec::with_capacity(rows.len() * dim);
        for (row, values) in rows.iter().enumerate() {
            if values.len() != dim {
                return Err(RetrievalError::RowLength {
                    set,
                    row,
                    len: values.len(),
                    expected: dim,
                });
            }
            data.extend_from_slice(values);
        }
        Self::new(set, data, dim)
    }

    /// Number of descriptors.
    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }

    /// Always false: an empty set is rejected by the constructors.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Descriptor dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Descriptor `i` (panics if `i >= len()`, like slice indexing).
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    /// The flat row-major buffer.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }
}

/// Block sizes and kernel of the candidate search. They change speed only, never results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KnnConfig {
    /// Queries per block, the unit of parallel work (the fused kernels round it up to a
    /// multiple of their query group: 14 for AVX-512, 32 for AMX).
    pub query_block: usize,
    /// Map rows per block (one GEMM of the portable path; the rows the fused kernels keep
    /// in L2 while every query group of a block passes over them).
    pub map_block: usize,
    /// Extra candidates kept per query beyond `k` before the exact re-ranking (f32
    /// kernels; the AMX kernel keeps every row within its error bound of the running
    /// k-th value instead, however many).
    pub extra_candidates: usize,
    /// Which candidate search runs.
    pub kernel: KnnKernel,
}

/// The candidate search of [`DescriptorIndex`]. Both give the same results (the exact
/// re-ranking decides); they differ in speed only.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KnnKernel {
    /// The AMX kernel (`knn/amx.rs`: split-bf16 tile dot products with a proven error
    /// bound) when the CPU has AMX-TILE, AMX-BF16 and AVX-512F and the OS grants the tile
    /// state (Linux); else the AVX512-BF16 kernel on AMD CPUs with AVX512_BF16 (where
    /// `VDPBF16PS` runs at the FMA's instruction rate); else as [`KnnKernel::Avx512`].
    #[default]
    Auto,
    /// The AVX512-BF16 kernel (`knn/dpbf16.rs`: `VDPBF16PS` dot products of bf16-rounded
    /// values with the AMX kernel's error bound) when the CPU has AVX-512F and
    /// AVX512_BF16, whatever its vendor, else as [`KnnKernel::Avx512`].
    Bf16,
    /// The fused AVX-512 kernel when the CPU has AVX-512F (detected at run time), else the
    /// portable path.
    Avx512,
    /// The portable path whatever the CPU: a `gemm`-crate GEMM per block into a distance
    /// block, then a threshold scan of it.
    Portable,
}

impl Default for KnnConfig {
    fn default() -> Self {
        Self {
            query_block: 128,
            map_block: 2048,
            extra_candidates: 16,
            kernel: KnnKernel::Auto,
        }
    }
}

impl KnnConfig {
    fn validate(&self) -> Result<()> {
        for (field, value) in [
            ("query_block", self.query_block),
            ("map_block", self.map_block),
        ] {
            if value == 0 {
                return Err(RetrievalError::InvalidConfig {
                    field,
                    reason: "must be at least 1".into(),
                });
            }
        }
        Ok(())
    }
}

/// The `k` nearest map rows of every query, nearest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Neighbours {
    k: usize,
    indices: Vec<usize>,
    distances: Vec<f32>,
}

impl Neighbours {
    /// Neighbours per query: `min(k asked, map size)`.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Number of queries.
    pub fn num_queries(&self) -> usize {
        self.indices.len().checked_div(self.k).unwrap_or(0)
    }

    /// Map indices of query `q`'s neighbours, nearest first.
    pub fn indices(&self, q: usize) -> &[usize] {
        &self.indices[q * self.k..(q + 1) * self.k]
    }

    /// Euclidean distances (not squared) matching [`Neighbours::indices`].
    pub fn distances(&self, q: usize) -> &[f32] {
        &self.distances[q * self.k..(q + 1) * self.k]
    }

    /// One ranking (`Vec` of map indices) per query, for [`crate::recall`].
    pub fn rankings(&self) -> Vec<Vec<usize>> {
        (0..self.num_queries())
            .map(|q| self.indices(q).to_vec())
            .collect()
    }
}

/// An exact kNN index over a fixed set of map descriptors.
#[derive(Debug, Clone)]
pub struct DescriptorIndex {
    map: Descriptors,
    /// ‖m‖² in f32, as the GEMM form uses them.
    squared_norms: Vec<f32>,
    max_norm: f64,
    layout: MapLayout,
    config: KnnConfig,
}

/// The map in the layout of the chosen candidate search.
#[derive(Debug, Clone)]
enum MapLayout {
    /// Portable path: the map in blocks of `map_block` rows, each block stored transposed
    /// (`dim × rows`, element (row j, dim kk) at `block_start + kk * rows + j`): the GEMM's
    /// left operand in the column-major layout it packs fastest.
    Transposed(Vec<f32>),
    /// AVX-512 path: 32-row panels for the fused kernel of [`fused`].
    #[cfg(target_arch = "x86_64")]
    Packed(fused::PackedMap),
    /// AMX path: split-bf16 B tiles for the kernel of [`amx`].
    #[cfg(target_arch = "x86_64")]
    Amx(amx::AmxMap),
    /// AVX512-BF16 path: 32-row panels of bf16 pairs for the kernel of [`dpbf16`].
    #[cfg(target_arch = "x86_64")]
    Bf16(dpbf16::Bf16Map),
}

impl DescriptorIndex {
    /// Indexes `map` with the default [`KnnConfig`].
    pub fn new(map: Descriptors) -> Result<Self> {
        Self::with_config(map, KnnConfig::default())
    }

    /// Indexes `map` with explicit block sizes.
    pub fn with_config(map: Descriptors, config: KnnConfig) -> Result<Self> {
        config.validate()?;
        if u32::try_from(map.len()).is_err() {
            return Err(RetrievalError::MapTooLarge { rows: map.len() });
        }
        let squared_norms: Vec<f32> = map
            .as_slice()
            .chunks_exact(map.dim())
            .map(sum_of_squares::<f32>)
            .collect();
        let max_norm = map
            .as_slice()
            .chunks_exact(map.dim())
            .map(|r| sum_of_squares::<f64>(r).sqrt())
            .fold(0.0, f64::max);
        let dim = map.dim();
        #[cfg(target_arch = "x86_64")]
        if config.kernel == KnnKernel::Auto && amx::available() {
            let packed = amx::AmxMap::new(map.as_slice(), dim, &squared_norms);
            return Ok(Self {
                map,
                squared_norms,
                max_norm,
                layout: MapLayout::Amx(packed),
                config,
            });
        }
        #[cfg(target_arch = "x86_64")]
        if (config.kernel == KnnKernel::Auto && dpbf16::preferred())
            || (config.kernel == KnnKernel::Bf16 && dpbf16::available())
        {
            let packed = dpbf16::Bf16Map::new(map.as_slice(), dim, &squared_norms);
            return Ok(Self {
                map,
                squared_norms,
                max_norm,
                layout: MapLayout::Bf16(packed),
                config,
            });
        }
        #[cfg(target_arch = "x86_64")]
        if config.kernel != KnnKernel::Portable && std::arch::is_x86_feature_detected!("avx512f") {
            let packed = fused::PackedMap::new(map.as_slice(), dim, &squared_norms);
            return Ok(Self {
                map,
                squared_norms,
                max_norm,
                layout: MapLayout::Packed(packed),
                config,
            });
        }
        let mut blocks_t = vec![0f32; map.as_slice().len()];
        for (src, dst) in map
            .as_slice()
            .chunks(config.map_block * dim)
            .zip(blocks_t.chunks_mut(config.map_block * dim))
        {
            let rows = src.len() / dim;
            for (j, row) in src.chunks_exact(dim).enumerate() {
                for (kk, &v) in row.iter().enumerate() {
                    dst[kk * rows + j] = v;
                }
            }
        }
        Ok(Self {
            map,
            squared_norms,
            max_norm,
            layout: MapLayout::Transposed(blocks_t),
            config,
        })
    }

    /// The indexed map descriptors.
    pub fn map(&self) -> &Descriptors {
        &self.map
    }

    /// The `k` nearest map rows of each query (all map rows if the map has fewer than `k`).
    ///
    /// Errors: `k == 0`, or queries of another dimension than the map.
    pub fn search(&self, queries: &Descriptors, k: usize) -> Result<Neighbours> {
        let dim = check_dims(&self.map, queries, k)?;
        let k = k.min(self.map.len());
        let capacity = (k + self.config.extra_candidates).min(self.map.len());
        let qb = match self.layout {
            MapLayout::Transposed(_) => self.config.query_block,
            // Whole groups of the fused kernel.
            #[cfg(target_arch = "x86_64")]
            MapLayout::Packed(_) => self.config.query_block.next_multiple_of(fused::MR),
            #[cfg(target_arch = "x86_64")]
            MapLayout::Amx(_) => self.config.query_block.next_multiple_of(amx::MR),
            #[cfg(target_arch = "x86_64")]
            MapLayout::Bf16(_) => self.config.query_block.next_multiple_of(dpbf16::MR),
        };

        let per_block: Vec<(Vec<usize>, Vec<f32>)> = queries
            .as_slice()
            .par_chunks(qb * dim)
            .map(|block| self.search_block(block, dim, k, capacity))
            .collect();

        let mut indices = Vec::with_capacity(queries.len() * k);
        let mut distances = Vec::with_capacity(queries.len() * k);
        for (i, d) in per_block {
            indices.extend(i);
            distances.extend(d);
        }
        Ok(Neighbours {
            k,
            indices,
            distances,
        })
    }

    /// The bf16 kernels' error bound for `query` against a map whose rows' rounding norms
    /// are bounded by `map_rounding` (see `amx::value_error_bound`).
    #[cfg(target_arch = "x86_64")]
    fn bf16_bound_for(&self, query: &[f32], map_rounding: amx::RoundingNorms) -> f64 {
        amx::value_error_bound(
            query.len(),
            sum_of_squares::<f64>(query).sqrt(),
            amx::RoundingNorms::of(query),
            self.max_norm,
            map_rounding,
        )
    }

    /// The rounding norms of the map's bf16 values, for the kernels that use them.
    #[cfg(target_arch = "x86_64")]
    fn bf16_rounding(&self) -> Option<amx::RoundingNorms> {
        match &self.layout {
            MapLayout::Amx(packed) => Some(packed.rounding()),
            MapLayout::Bf16(packed) => Some(packed.rounding()),
            _ => None,
        }
    }

    fn search_block(
        &self,
        block: &[f32],
        dim: usize,
        k: usize,
        capacity: usize,
    ) -> (Vec<usize>, Vec<f32>) {
        let nq = block.len() / dim;
        let q_norms: Vec<f32> = block.chunks_exact(dim).map(sum_of_squares::<f32>).collect();
        #[cfg(target_arch = "x86_64")]
        let bf16_rounding = self.bf16_rounding();
        #[cfg(not(target_arch = "x86_64"))]
        let bf16_rounding: Option<()> = None;
        let mut tops: Vec<TopCandidates> = match bf16_rounding {
            // The bf16 values' bound is wide: keep every row that may still be in the top
            // k (within twice the bound of the running k-th value), so that no query ever
            // needs the exact scan.
            #[cfg(target_arch = "x86_64")]
            Some(rounding) => block
                .chunks_exact(dim)
                .map(|q| {
                    let bound = self.bf16_bound_for(q, rounding);
                    TopCandidates::within_reach(k, 2.0 * bound)
                })
                .collect(),
            _ => (0..nq).map(|_| TopCandidates::new(capacity)).collect(),
        };
        let mb = self.config.map_block;
        match &self.layout {
            MapLayout::Transposed(blocks_t) => {
                let mut dots = vec![0f32; nq * mb.min(self.map.len())];
                for (block_index, map_block) in blocks_t.chunks(mb * dim).enumerate() {
                    let nm = map_block.len() / dim;
                    let first = block_index * mb;
                    let dots = &mut dots[..nq * nm];
                    neg2_dot_products(block, map_block, dim, nq, nm, dots);
                    let map_norms = &self.squared_norms[first..first + nm];
                    for (qi, top) in tops.iter_mut().enumerate() {
                        top.push_row(q_norms[qi], map_norms, &dots[qi * nm..(qi + 1) * nm], first);
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            MapLayout::Packed(packed) => {
                let groups = fused::pack_queries(block, dim);
                let panels = mb.div_ceil(fused::NR).min(packed.panels());
                // SAFETY: the layout is only `Packed` when the CPU has AVX-512F (checked
                // when the index was built).
                // Its values leave out the per-query constant ‖q‖²: the test below uses
                // only differences of values, and their error bound is no larger.
                unsafe { fused::scan(&groups, packed, panels, &mut tops) };
            }
            #[cfg(target_arch = "x86_64")]
            MapLayout::Amx(packed) => {
                let groups = amx::pack_queries(block, dim);
                let panels = mb.div_ceil(amx::NR).min(packed.panels());
                // SAFETY: the layout is only `Amx` when `amx::available()` returned true
                // (checked when the index was built). Its values leave out ‖q‖² too.
                unsafe { amx::scan(&groups, packed, panels, &mut tops) };
            }
            #[cfg(target_arch = "x86_64")]
            MapLayout::Bf16(packed) => {
                let groups = dpbf16::pack_queries(block, dim);
                let panels = mb.div_ceil(dpbf16::NR).min(packed.panels());
                // SAFETY: the layout is only `Bf16` when `dpbf16::available()` returned
                // true (checked when the index was built). Its values leave out ‖q‖² too.
                unsafe { dpbf16::scan(&groups, packed, panels, &mut tops) };
            }
        }

        // Per query: the candidates that may be in the true top k (or an exact scan when
        // the list cannot prove it holds them). The exact distances of all the block's
        // candidates are then computed in map order, so the map rows stream through the
        // cache once per block instead of being fetched at random per query.
        let mut ranked: Vec<Vec<(f64, usize)>> = Vec::with_capacity(nq);
        let mut pairs: Vec<(usize, usize)> = Vec::new(); // (map index, query in block)
        for (qi, top) in tops.into_iter().enumerate() {
            let query = &block[qi * dim..(qi + 1) * dim];
            let within_reach = top.slack.is_some();
            let candidates = top.into_sorted(); // ascending approx
                                                // Rounding-error bound of the f32 form relative to the exact distance (dot
                                                // products and norms, in any summation order: γ_d (‖q‖ + ‖m‖)², plus the three
                                                // f32 adds), with a safety factor of 2 that also covers the f64 reference. The
                                                // fused kernel's values leave out ‖q‖² (a per-query constant, one add fewer):
                                                // only differences of values are used below, so the same bound holds.
            let q_norm = f64::from(q_norms[qi]).sqrt();
            let unit = f64::from(f32::EPSILON) / 2.0;
            let bound = match bf16_rounding {
                // The bf16 values have their own bound (see `amx::value_error_bound`).
                #[cfg(target_arch = "x86_64")]
                Some(rounding) => self.bf16_bound_for(query, rounding),
                _ => 2.0 * (dim as f64 + 4.0) * unit * (q_norm + self.max_norm).powi(2),
            };
            // Any true top-k neighbour has approx <= kth + 2 * bound.
            let reach = f64::from(candidates[k - 1].0) + 2.0 * bound;
            let last = f64::from(candidates[candidates.len() - 1].0);
            // If the list does not reach beyond that, a neighbour may have been cut: scan
            // exactly. (When the list holds the whole map nothing was cut; a list kept
            // within reach holds every row within reach of its k-th value.)
            let exact_needed = !within_reach && candidates.len() < self.map.len() && last <= reach;
            if exact_needed {
                ranked.push(exact_top_k(&self.map, query, k));
            } else {
                // Only candidates within reach can be in the top k (the first k always are).
                pairs.extend(
                    candidates
                        .iter()
                        .take_while(|&&(a, _)| f64::from(a) <= reach)
                        .map(|&(_, i)| (i, qi)),
                );
                ranked.push(Vec::new());
            }
        }
        pairs.sort_unstable();
        for (n, &(i, qi)) in pairs.iter().enumerate() {
            // The map rows are mostly not in cache: fetch the row two pairs ahead meanwhile.
            if let Some(&(ahead, _)) = pairs.get(n + 2) {
                prefetch_row(self.map.row(ahead));
            }
            let query = &block[qi * dim..(qi + 1) * dim];
            ranked[qi].push((exact_squared_distance(query, self.map.row(i)), i));
        }

        let mut indices = Vec::with_capacity(nq * k);
        let mut distances = Vec::with_capacity(nq * k);
        for mut exact in ranked {
            exact.sort_unstable_by(cmp_neighbour);
            exact.truncate(k);
            for (d2, i) in exact {
                indices.push(i);
                distances.push(d2.sqrt() as f32);
            }
        }
        (indices, distances)
    }
}

/// Reference search: the exact squared distance from every query to every map row, sorted
/// by (distance, index). Same results as [`DescriptorIndex::search`], much slower.
pub fn brute_force_knn(map: &Descriptors, queries: &Descriptors, k: usize) -> Result<Neighbours> {
    let dim = check_dims(map, queries, k)?;
    let k = k.min(map.len());
    let per_query: Vec<Vec<(f64, usize)>> = queries
        .as_slice()
        .par_chunks(dim)
        .map(|q| exact_top_k(map, q, k))
        .collect();
    let mut indices = Vec::with_capacity(queries.len() * k);
    let mut distances = Vec::with_capacity(queries.len() * k);
    for ranked in per_query {
        for (d2, i) in ranked {
            indices.push(i);
            distances.push(d2.sqrt() as f32);
        }
    }
    Ok(Neighbours {
        k,
        indices,
        distances,
    })
}

fn check_dims(map: &Descriptors, queries: &Descriptors, k: usize) -> Result<usize> {
    if k == 0 {
        return Err(RetrievalError::InvalidConfig {
            field: "k",
            reason: "must be at least 1".into(),
        });
    }
    if map.dim() != queries.dim() {
        return Err(RetrievalError::DimensionMismatch {
            map_dim: map.dim(),
            query_dim: queries.dim(),
        });
    }
    Ok(map.dim())
}

/// Partial sums of [`exact_squared_distance`]: four 8-lane f64 vectors, so the additions
/// of one call form four independent chains instead of one.
const EXACT_LANES: usize = 32;

/// Σ (a_i − b_i)² accumulated in f64 ([`EXACT_LANES`] interleaved partial sums, element i
/// into sum i mod 32, then a fixed pairwise reduction): the distance both searches rank by.
/// The AVX-512 build of the same code (picked at run time) performs the same operations in
/// the same order, so it returns the same bits as the portable one.
fn exact_squared_distance(a: &[f32], b: &[f32]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU supports AVX-512F, checked just above.
        return unsafe { exact_squared_distance_avx512(a, b) };
    }
    exact_squared_distance_lanes(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn exact_squared_distance_avx512(a: &[f32], b: &[f32]) -> f64 {
    exact_squared_distance_lanes(a, b)
}

#[inline(always)]
fn exact_squared_distance_lanes(a: &[f32], b: &[f32]) -> f64 {
    let mut acc = [0f64; EXACT_LANES];
    let (ca, cb) = (a.chunks_exact(EXACT_LANES), b.chunks_exact(EXACT_LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..EXACT_LANES {
            let d = f64::from(x[l]) - f64::from(y[l]);
            acc[l] += d * d;
        }
    }
    for (l, (&x, &y)) in ra.iter().zip(rb).enumerate() {
        let d = f64::from(x) - f64::from(y);
        acc[l] += d * d;
    }
    let mut width = EXACT_LANES / 2;
    while width > 0 {
        for l in 0..width {
            acc[l] += acc[l + width];
        }
        width /= 2;
    }
    acc[0]
}

/// Σ v² of an f32 row in `T` (f32 or f64) with 16 interleaved partial sums, so it
/// vectorises. The order only changes rounding, which the error bound of the search allows
/// for (it holds for any summation order).
fn sum_of_squares<T>(row: &[f32]) -> T
where
    T: Copy + Default + From<f32> + std::ops::Add<Output = T> + std::ops::Mul<Output = T>,
{
    const LANES: usize = 16;
    let mut acc = [T::default(); LANES];
    let chunks = row.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for l in 0..LANES {
            let v = T::from(chunk[l]);
            acc[l] = acc[l] + v * v;
        }
    }
    for (l, &v) in rest.iter().enumerate() {
        let v = T::from(v);
        acc[l] = acc[l] + v * v;
    }
    let mut width = LANES / 2;
    while width > 0 {
        for l in 0..width {
            acc[l] = acc[l] + acc[l + width];
        }
        width /= 2;
    }
    acc[0]
}

/// Asks the CPU to bring `row` into cache (a hint: no effect on results; none off x86-64).
#[inline]
fn prefetch_row(row: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    for line in row.chunks(16) {
        // SAFETY: prefetching is a hint that never faults; the pointer is in bounds anyway.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                line.as_ptr().cast(),
            );
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = row;
}

fn exact_top_k(map: &Descriptors, query: &[f32], k: usize) -> Vec<(f64, usize)> {
    let mut all: Vec<(f64, usize)> = map
        .as_slice()
        .chunks_exact(map.dim())
        .enumerate()
        .map(|(i, m)| (exact_squared_distance(query, m), i))
        .collect();
    if k < all.len() {
        all.select_nth_unstable_by(k - 1, cmp_neighbour);
        all.truncate(k);
    }
    all.sort_by(cmp_neighbour);
    all
}

fn cmp_neighbour(a: &(f64, usize), b: &(f64, usize)) -> Ordering {
    a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
}

/// `dst[i * nm + j] = −2 · q_i · m_j` for a row-major query block (`nq × dim`) and a
/// transposed map block (`dim × nm`, element (j, kk) at `map_t[kk * nm + j]`).
fn neg2_dot_products(
    queries: &[f32],
    map_t: &[f32],
    dim: usize,
    nq: usize,
    nm: usize,
    dst: &mut [f32],
) {
    assert!(queries.len() >= nq * dim && map_t.len() >= nm * dim && dst.len() >= nq * nm);
    // SAFETY: the assert above guarantees that every element gemm reads or writes is in
    // bounds. gemm computes the nm × nq product D = M · Qᵀ: dst element (j, i) at
    // dst[i * nm + j] (row stride 1, column stride nm); lhs M element (j, kk) at
    // map_t[kk * nm + j] (row stride 1, column stride nm); rhs Qᵀ element (kk, i) at
    // queries[i * dim + kk] (row stride 1, column stride dim). The slices do not overlap.
    unsafe {
        gemm::gemm(
            nm,
            nq,
            dim,
            dst.as_mut_ptr(),
            nm as isize,
            1,
            false,
            map_t.as_ptr(),
            nm as isize,
            1,
            queries.as_ptr(),
            dim as isize,
            1,
            0.0f32,
            -2.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Buffer size of [`TopCandidates`] in multiples of its capacity: small enough that the
/// threshold drops quickly (each cut roughly halves the share of map rows that pass it).
const BUFFER_FACTOR: usize = 2;

/// Room beyond `k` of a [`TopCandidates::within_reach`] buffer before its first cut.
const REACH_ROOM: usize = 32;

/// The `capacity` smallest approximate distances of one query seen so far. Values below
/// the running threshold are appended; when the buffer reaches [`BUFFER_FACTOR`] times the
/// capacity it is cut back to the capacity with a selection, which lowers the threshold.
/// Amortised O(1) per map row: the row is compared with the threshold 16 lanes at a time and
/// only the lanes below it are visited.
///
/// Built with [`TopCandidates::within_reach`] it keeps instead every value below (k-th
/// smallest value so far + `slack`), however many: a cut selects the k-th value, sets the
/// threshold there + `slack` and drops what lies at or above it.
#[derive(Debug)]
struct TopCandidates {
    /// [`candidate_key`]s: sorting them sorts by (approximate value, index).
    buf: Vec<u64>,
    threshold: f32,
    /// Values kept by a cut (`k` when within reach).
    capacity: usize,
    /// Buffer length that triggers a cut.
    trigger: usize,
    /// Within-reach mode: the slack above the running k-th value.
    slack: Option<f64>,
}

impl TopCandidates {
    fn new(capacity: usize) -> Self {
        Self {
            buf: Vec::with_capacity(BUFFER_FACTOR * capacity + 1),
            threshold: f32::INFINITY,
            capacity,
            trigger: BUFFER_FACTOR * capacity,
            slack: None,
        }
    }

    /// Keeps every value below the running k-th smallest value + `slack` (≥ 0). If
    /// `slack` exceeds twice the error bound of the values, every true top-k row is kept
    /// (its value is below the true k-th's exact distance + bound, and the k-th smallest
    /// value seen so far is at least the final one, itself above the true k-th distance −
    /// bound).
    fn within_reach(k: usize, slack: f64) -> Self {
        let trigger = BUFFER_FACTOR * (k + REACH_ROOM);
        Self {
            buf: Vec::with_capacity(trigger + 1),
            threshold: f32::INFINITY,
            capacity: k,
            trigger,
            slack: Some(slack),
        }
    }

    /// Offers one block row: `approx_j = q_norm + map_norms[j] + neg2_dots[j]`. The row is
    /// scanned in chunks of 16 whose minimum (computed lane-wise, so it vectorises) is
    /// compared with the threshold first; most chunks are skipped without a branch per item.
    fn push_row(&mut self, q_norm: f32, map_norms: &[f32], neg2_dots: &[f32], first: usize) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F, checked just above.
            return unsafe { self.push_row_avx512(q_norm, map_norms, neg2_dots, first) };
        }
        self.push_row_lanes(q_norm, map_norms, neg2_dots, first)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn push_row_avx512(
        &mut self,
        q_norm: f32,
        map_norms: &[f32],
        neg2_dots: &[f32],
        first: usize,
    ) {
        self.push_row_lanes(q_norm, map_norms, neg2_dots, first)
    }

    #[inline(always)]
    fn push_row_lanes(&mut self, q_norm: f32, map_norms: &[f32], neg2_dots: &[f32], first: usize) {
        const LANES: usize = 16;
        let (norm_chunks, dot_chunks) =
            (map_norms.chunks_exact(LANES), neg2_dots.chunks_exact(LANES));
        let tail_start = map_norms.len() - norm_chunks.remainder().len();
        for (c, (mn, d)) in norm_chunks.zip(dot_chunks).enumerate() {
            let threshold = self.threshold;
            let (Ok(mn), Ok(d)) = (<&[f32; LANES]>::try_from(mn), <&[f32; LANES]>::try_from(d))
            else {
                unreachable!("chunks_exact yields chunks of LANES")
            };
            let mut approx = [0f32; LANES];
            let mut hits = 0u32;
            for l in 0..LANES {
                approx[l] = q_norm + mn[l] + d[l];
                hits |= u32::from(approx[l] < threshold) << l;
            }
            // Visit only the lanes below the threshold (usually none or one).
            while hits != 0 {
                let l = hits.trailing_zeros() as usize;
                hits &= hits - 1;
                self.offer(approx[l], first + c * LANES + l);
            }
        }
        for j in tail_start..map_norms.len() {
            self.offer(q_norm + map_norms[j] + neg2_dots[j], first + j);
        }
    }

    #[inline]
    fn offer(&mut self, approx: f32, index: usize) {
        if approx < self.threshold {
            self.buf.push(candidate_key(approx, index));
            if self.buf.len() >= self.trigger {
                self.compact();
            }
        }
    }

    fn compact(&mut self) {
        if self.buf.len() > self.capacity {
            self.buf.select_nth_unstable(self.capacity - 1);
            let kth_key = self.buf[self.capacity - 1];
            let kth = key_value(kth_key);
            match self.slack {
                None => {
                    self.buf.truncate(self.capacity);
                    self.threshold = kth;
                }
                Some(slack) => {
                    // kth + slack, rounded up to f32 (never below the exact sum).
                    let exact = f64::from(kth) + slack;
                    let mut t = exact as f32;
                    if f64::from(t) < exact {
                        t = t.next_up();
                    }
                    self.threshold = self.threshold.min(t);
                    let threshold = self.threshold;
                    // (The first k always stay, whatever the slack.)
                    self.buf
                        .retain(|&key| key <= kth_key || key_value(key) < threshold);
                    // Many values within reach (near-ties): cut less often.
                    self.trigger = self.trigger.max(BUFFER_FACTOR * self.buf.len());
                }
            }
        }
    }

    /// The kept candidates as (approximate value, map index), ascending.
    fn into_sorted(mut self) -> Vec<(f32, usize)> {
        self.compact();
        self.buf.sort_unstable();
        self.buf
            .into_iter()
            .map(|key| (key_value(key), (key & 0xffff_ffff) as usize))
            .collect()
    }
}

/// Packs (approximate value, map index < 2³²) into one u64 whose integer order is the
/// order of (`f32::total_cmp` of the value, index): the value's bits mapped to an unsigned
/// key (sign bit flipped for positives, all bits for negatives) in the high half.
#[inline]
fn candidate_key(approx: f32, index: usize) -> u64 {
    let bits = approx.to_bits();
    let ordered = if bits >> 31 == 0 {
        bits | 0x8000_0000
    } else {
        !bits
    };
    (u64::from(ordered) << 32) | index as u64
}

/// The value of a [`candidate_key`].
#[inline]
fn key_value(key: u64) -> f32 {
    let ordered = (key >> 32) as u32;
    f32::from_bits(if ordered >> 31 == 1 {
        ordered & 0x7fff_ffff
    } else {
        !ordered
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(set: &'static str, n: usize, dim: usize, seed: u64) -> Descriptors {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let data = (0..n * dim)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        Descriptors::new(set, data, dim).unwrap()
    }

    #[test]
    fn matches_brute_force_on_random_data() {
        let map = random("map", 1500, 48, 1);
        let queries = random("queries", 300, 48, 2);
        // Small blocks so several map and query blocks (and ragged last blocks) are used.
        let config = KnnConfig {
            query_block: 37,
            map_block: 256,
            extra_candidates: 8,
            ..KnnConfig::default()
        };
        let slow = brute_force_knn(&map, &queries, 25).unwrap();
        for index in both_kernels(&map, &config) {
            let fast = index.search(&queries, 25).unwrap();
            assert_eq!(fast.k(), 25);
            assert_eq!(fast.num_queries(), 300);
            assert_eq!(fast, slow);
        }
        // Nearest first.
        for q in 0..300 {
            assert!(slow.distances(q).windows(2).all(|w| w[0] <= w[1]));
        }
    }

    #[test]
    fn matches_brute_force_with_default_blocks_duplicates_and_shared_candidates() {
        // 2 600 map rows (two map blocks), a tenth of them exact copies of others, and
        // queries that are map rows plus tiny noise or exact copies: many distance ties,
        // candidates shared between the queries of one block, several threshold cuts.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let dim = 40;
        let mut rows: Vec<Vec<f32>> = (0..2340)
            .map(|_| (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect())
            .collect();
        for i in 0..260 {
            let copy = rows[i * 7].clone();
            rows.push(copy);
        }
        let queries: Vec<Vec<f32>> = (0..400)
            .map(|i| {
                let base = &rows[(i * 13) % rows.len()];
                if i % 3 == 0 {
                    base.clone()
                } else {
                    base.iter()
                        .map(|v| v + rng.random_range(-0.05f32..0.05))
                        .collect()
                }
            })
            .collect();
        let map = Descriptors::from_rows("map", &rows).unwrap();
        let queries = Descriptors::from_rows("queries", &queries).unwrap();
        let slow = brute_force_knn(&map, &queries, 25).unwrap();
        for index in both_kernels(&map, &KnnConfig::default()) {
            assert_eq!(index.search(&queries, 25).unwrap(), slow);
        }
        // An exact copy finds itself (or its lower-index twin) at distance 0.
        assert_eq!(slow.distances(0)[0], 0.0);
        assert_eq!(slow.indices(0)[0], 0);
    }

    /// Indexes `map` with `config` under every kernel (`Auto`, `Bf16`, `Avx512`,
    /// `Portable`); checks that each runs the code path it should on this CPU: `Auto` the
    /// AMX kernel where AMX is usable, else the AVX512-BF16 kernel where it is preferred,
    /// else the fused f32 kernel; `Bf16` the AVX512-BF16 kernel where the CPU has
    /// AVX512_BF16; `Avx512` the fused kernel where the CPU has AVX-512F. So every search
    /// that can run here is compared with the brute-force scan.
    fn both_kernels(map: &Descriptors, config: &KnnConfig) -> [DescriptorIndex; 4] {
        let with = |kernel| {
            let config = KnnConfig {
                kernel,
                ..config.clone()
            };
            DescriptorIndex::with_config(map.clone(), config).unwrap()
        };
        let (auto, bf16, avx512, portable) = (
            with(KnnKernel::Auto),
            with(KnnKernel::Bf16),
            with(KnnKernel::Avx512),
            with(KnnKernel::Portable),
        );
        #[cfg(target_arch = "x86_64")]
        {
            let has_avx512 = std::arch::is_x86_feature_detected!("avx512f");
            if amx::available() {
                assert!(matches!(auto.layout, MapLayout::Amx(_)));
            } else if dpbf16::preferred() {
                assert!(matches!(auto.layout, MapLayout::Bf16(_)));
            } else if has_avx512 {
                assert!(matches!(auto.layout, MapLayout::Packed(_)));
            }
            if dpbf16::available() {
                assert!(matches!(bf16.layout, MapLayout::Bf16(_)));
            } else if has_avx512 {
                assert!(matches!(bf16.layout, MapLayout::Packed(_)));
            }
            if has_avx512 {
                assert!(matches!(avx512.layout, MapLayout::Packed(_)));
            }
        }
        assert!(matches!(portable.layout, MapLayout::Transposed(_)));
        [auto, bf16, avx512, portable]
    }

    /// The AMX kernel's values (`‖m‖² − 2 q·m` from split-bf16 tiles) against the same
    /// quantity in f64: every error within `amx::value_error_bound`, on rows of widely
    /// spread magnitudes (so the low bf16 halves matter) and ragged sizes. Skipped (with
    /// a note) where AMX is not usable.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn amx_values_stay_within_their_error_bound() {
        if !amx::available() {
            eprintln!("AMX not usable on this machine: AMX value test skipped");
            return;
        }
        bf16_values_stay_within_their_error_bound(|map_rows, dim, norms, queries, tops| {
            let packed = amx::AmxMap::new(map_rows, dim, norms);
            let groups = amx::pack_queries(queries, dim);
            // SAFETY: `amx::available()` returned true above.
            unsafe { amx::scan(&groups, &packed, 2, tops) };
            packed.rounding()
        });
    }

    /// The same check for the AVX512-BF16 kernel's values (`VDPBF16PS`), whose bound is
    /// the AMX kernel's. Skipped (with a note) where the CPU lacks AVX512_BF16.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn dpbf16_values_stay_within_their_error_bound() {
        if !dpbf16::available() {
            eprintln!("no AVX512_BF16 on this machine: AVX512-BF16 value test skipped");
            return;
        }
        bf16_values_stay_within_their_error_bound(|map_rows, dim, norms, queries, tops| {
            let packed = dpbf16::Bf16Map::new(map_rows, dim, norms);
            let groups = dpbf16::pack_queries(queries, dim);
            // SAFETY: `dpbf16::available()` returned true above.
            unsafe { dpbf16::scan(&groups, &packed, 2, tops) };
            packed.rounding()
        });
    }

    /// Runs a bf16 kernel (`scan(map rows, dim, map norms, queries, tops)`, returning the
    /// map's rounding norms) over every map row and checks each value against
    /// `amx::value_error_bound`.
    #[cfg(target_arch = "x86_64")]
    fn bf16_values_stay_within_their_error_bound(
        scan: impl Fn(&[f32], usize, &[f32], &[f32], &mut [TopCandidates]) -> amx::RoundingNorms,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        for &(n, dim, nq) in &[(70, 19, 33), (64, 256, 40), (5, 1, 3), (100, 47, 17)] {
            let spread = |rng: &mut ChaCha8Rng| -> f32 {
                let scale = 10f32.powi(rng.random_range(-3..=3));
                rng.random_range(-1.0f32..1.0) * scale
            };
            let map_rows: Vec<f32> = (0..n * dim).map(|_| spread(&mut rng)).collect();
            let query_rows: Vec<f32> = (0..nq * dim).map(|_| spread(&mut rng)).collect();
            let map = Descriptors::new("map", map_rows, dim).unwrap();
            let norms: Vec<f32> = map
                .as_slice()
                .chunks_exact(dim)
                .map(sum_of_squares::<f32>)
                .collect();
            let max_norm = map
                .as_slice()
                .chunks_exact(dim)
                .map(|r| sum_of_squares::<f64>(r).sqrt())
                .fold(0.0, f64::max);
            // Capacity = map size: the threshold stays +∞ and every row is offered.
            let mut tops: Vec<TopCandidates> = (0..nq).map(|_| TopCandidates::new(n)).collect();
            let rounding = scan(map.as_slice(), dim, &norms, &query_rows, &mut tops);
            for (qi, top) in tops.into_iter().enumerate() {
                let q = &query_rows[qi * dim..(qi + 1) * dim];
                let bound = amx::value_error_bound(
                    dim,
                    sum_of_squares::<f64>(q).sqrt(),
                    amx::RoundingNorms::of(q),
                    max_norm,
                    rounding,
                );
                let values = top.into_sorted();
                assert_eq!(values.len(), n);
                for (approx, i) in values {
                    let m = map.row(i);
                    let dot: f64 = q
                        .iter()
                        .zip(m)
                        .map(|(&a, &b)| f64::from(a) * f64::from(b))
                        .sum();
                    let exact = sum_of_squares::<f64>(m) - 2.0 * dot;
                    let err = (f64::from(approx) - exact).abs();
                    assert!(
                        err <= bound,
                        "query {qi}, row {i}: error {err} > bound {bound}"
                    );
                }
            }
        }
    }

    #[test]
    fn both_kernels_match_brute_force_on_ragged_sizes() {
        // Map sizes around the 32-row panel, dimensions that are not multiples of 16, query
        // counts around the 14-query group (incl. a single query), k above the map size, and
        // block sizes that do and do not divide them.
        let cases = [
            // (map rows, dim, queries, k, query_block, map_block)
            (1, 1, 1, 1, 128, 2048),
            (1, 3, 2, 25, 1, 1),
            (31, 7, 1, 5, 128, 2048),
            (32, 16, 14, 32, 14, 32),
            (33, 17, 15, 40, 5, 40),
            (95, 33, 29, 25, 13, 64),
            (200, 5, 43, 25, 128, 33),
            (650, 256, 30, 25, 16, 100),
        ];
        for (case, &(n, dim, nq, k, query_block, map_block)) in cases.iter().enumerate() {
            let map = random("map", n, dim, 100 + case as u64);
            let queries = random("queries", nq, dim, 200 + case as u64);
            let config = KnnConfig {
                query_block,
                map_block,
                extra_candidates: 4,
                ..KnnConfig::default()
            };
            let slow = brute_force_knn(&map, &queries, k).unwrap();
            assert_eq!(slow.k(), k.min(n));
            for index in both_kernels(&map, &config) {
                let fast = index.search(&queries, k).unwrap();
                assert_eq!(fast, slow, "case {case}: {n} x {dim}, {nq} queries, k {k}");
            }
        }
    }

    #[test]
    fn both_kernels_match_brute_force_on_ties_negatives_and_a_query_in_the_map() {
        // Integer-valued rows (many exact distance ties, negative coordinates) with
        // duplicates, 70 rows (two full panels and a ragged one), queries that are map rows.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let dim = 19;
        let mut rows: Vec<Vec<f32>> = (0..60)
            .map(|_| {
                (0..dim)
                    .map(|_| rng.random_range(-2i32..=2) as f32)
                    .collect()
            })
            .collect();
        for i in 0..10 {
            let copy = rows[i * 5].clone();
            rows.push(copy);
        }
        let queries: Vec<Vec<f32>> = (0..17).map(|i| rows[i * 4].clone()).collect();
        let map = Descriptors::from_rows("map", &rows).unwrap();
        let queries = Descriptors::from_rows("queries", &queries).unwrap();
        let slow = brute_force_knn(&map, &queries, 12).unwrap();
        for extra_candidates in [0, 3, 32] {
            let config = KnnConfig {
                extra_candidates,
                ..KnnConfig::default()
            };
            for index in both_kernels(&map, &config) {
                assert_eq!(index.search(&queries, 12).unwrap(), slow);
            }
        }
        // Query 0 is map row 0 and finds itself first, at distance 0.
        assert_eq!((slow.indices(0)[0], slow.distances(0)[0]), (0, 0.0));
    }

    #[test]
    fn within_reach_lists_keep_everything_below_the_kth_plus_slack() {
        // 0..1000 offered in a scrambled order, k = 5, slack 10.5: the list must end as
        // exactly the values below 4 + 10.5, i.e. 0..=14, in order, with their indices.
        let mut top = TopCandidates::within_reach(5, 10.5);
        for j in 0..1000usize {
            let v = (j * 379) % 1000; // a permutation of 0..1000 (379 is coprime to 1000)
            top.offer(v as f32, v + 7);
        }
        let kept = top.into_sorted();
        let expected: Vec<(f32, usize)> = (0..=14).map(|v| (v as f32, v + 7)).collect();
        assert_eq!(kept, expected);
        // 300 equal values (near-ties beyond any fixed capacity) are all kept.
        let mut top = TopCandidates::within_reach(3, 0.25);
        for j in 0..300 {
            top.offer(1.0, j);
        }
        top.offer(1.5, 999);
        assert_eq!(top.into_sorted().len(), 300);
    }

    #[test]
    fn candidate_keys_sort_like_total_cmp_then_index() {
        let values = [
            f32::NEG_INFINITY,
            -3.5e30,
            -2.0,
            -1e-40,
            -0.0,
            0.0,
            1e-40,
            1.0,
            1.0 + f32::EPSILON,
            7.25e20,
            f32::MAX,
            f32::INFINITY,
        ];
        let mut pairs: Vec<(f32, usize)> = Vec::new();
        for (n, &v) in values.iter().enumerate() {
            for index in [0, 1, 77, u32::MAX as usize - n] {
                pairs.push((v, index));
            }
        }
        for &(v, i) in &pairs {
            let key = candidate_key(v, i);
            assert_eq!(key_value(key).to_bits(), v.to_bits());
            assert_eq!((key & 0xffff_ffff) as usize, i);
        }
        let mut by_key = pairs.clone();
        by_key.sort_by_key(|&(v, i)| candidate_key(v, i));
        let mut by_cmp = pairs;
        by_cmp.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let bits =
            |p: &[(f32, usize)]| p.iter().map(|&(v, i)| (v.to_bits(), i)).collect::<Vec<_>>();
        assert_eq!(bits(&by_key), bits(&by_cmp));
    }

    #[test]
    fn brute_force_distance_is_euclidean() {
        let map = Descriptors::from_rows("map", &[vec![0.0, 0.0], vec![3.0, 4.0], vec![1.0, 0.0]])
            .unwrap();
        let q = Descriptors::from_rows("q", &[vec![0.0, 0.0]]).unwrap();
        let n = brute_force_knn(&map, &q, 3).unwrap();
        assert_eq!(n.indices(0), &[0, 2, 1]);
        assert_eq!(n.distances(0), &[0.0, 1.0, 5.0]);
    }

    #[test]
    fn exact_ties_keep_lower_index_and_fall_back_when_needed() {
        // 200 copies of one row: every distance ties, far beyond the candidate list, so the
        // exactness check must trigger the exact scan and keep indices 0..k in order.
        let mut rows = vec![vec![1.0f32, 2.0, 3.0]; 200];
        rows.push(vec![1.0, 2.0, 3.5]);
        let map = Descriptors::from_rows("map", &rows).unwrap();
        let q = Descriptors::from_rows("q", &[vec![1.0, 2.0, 3.0], vec![1.0, 2.0, 3.6]]).unwrap();
        let config = KnnConfig {
            query_block: 1,
            map_block: 64,
            extra_candidates: 2,
            ..KnnConfig::default()
        };
        for index in both_kernels(&map, &config) {
            let fast = index.search(&q, 5).unwrap();
            assert_eq!(fast.indices(0), &[0, 1, 2, 3, 4]);
            assert_eq!(fast.indices(1)[0], 200);
            assert_eq!(&fast.indices(1)[1..], &[0, 1, 2, 3]);
            assert_eq!(fast, brute_force_knn(&map, &q, 5).unwrap());
        }
    }

    #[test]
    fn k_larger_than_map_returns_whole_map() {
        let map = random("map", 7, 5, 3);
        let q = random("q", 4, 5, 4);
        let fast = DescriptorIndex::new(map.clone())
            .unwrap()
            .search(&q, 25)
            .unwrap();
        assert_eq!(fast.k(), 7);
        let mut all: Vec<usize> = fast.indices(2).to_vec();
        all.sort_unstable();
        assert_eq!(all, (0..7).collect::<Vec<_>>());
        assert_eq!(fast, brute_force_knn(&map, &q, 25).unwrap());
    }

    #[test]
    fn rejects_nan_with_position() {
        let err =
            Descriptors::new("query descriptors", vec![0.0, 1.0, f32::NAN, 2.0], 2).unwrap_err();
        match err {
            RetrievalError::NonFinite { set, row, col, .. } => {
                assert_eq!((set, row, col), ("query descriptors", 1, 0));
            }
            other => panic!("unexpected error {other}"),
        }
        let err = Descriptors::new("map descriptors", vec![f32::INFINITY], 1).unwrap_err();
        assert!(err
            .to_string()
            .contains("map descriptors: non-finite value inf at row 0, column 0"));
    }

    #[test]
    fn rejects_mismatched_dimensions() {
        let map = random("map", 10, 8, 5);
        let q = random("q", 3, 4, 6);
        let err = DescriptorIndex::new(map.clone())
            .unwrap()
            .search(&q, 1)
            .unwrap_err();
        assert!(matches!(
            err,
            RetrievalError::DimensionMismatch {
                map_dim: 8,
                query_dim: 4
            }
        ));
        assert!(matches!(
            brute_force_knn(&map, &q, 1),
            Err(RetrievalError::DimensionMismatch { .. })
        ));
        let err = Descriptors::from_rows("q", &[vec![1.0, 2.0], vec![1.0]]).unwrap_err();
        assert!(matches!(
            err,
            RetrievalError::RowLength {
                row: 1,
                len: 1,
                expected: 2,
                ..
            }
        ));
        let err = Descriptors::new("q", vec![1.0; 7], 2).unwrap_err();
        assert!(matches!(
            err,
            RetrievalError::RaggedDescriptors { len: 7, dim: 2, .. }
        ));
    }

    #[test]
    fn rejects_empty_sets_zero_dim_zero_k_and_huge_norms() {
        assert!(matches!(
            Descriptors::new("map descriptors", vec![], 4),
            Err(RetrievalError::EmptySet {
                set: "map descriptors"
            })
        ));
        assert!(matches!(
            Descriptors::from_rows("query descriptors", &[]),
            Err(RetrievalError::EmptySet { .. })
        ));
        assert!(matches!(
            Descriptors::new("m", vec![1.0], 0),
            Err(RetrievalError::ZeroDimension { .. })
        ));
        let map = random("map", 3, 2, 7);
        let err = DescriptorIndex::new(map.clone())
            .unwrap()
            .search(&map, 0)
            .unwrap_err();
        assert!(matches!(
            err,
            RetrievalError::InvalidConfig { field: "k", .. }
        ));
        assert!(matches!(
            Descriptors::new("m", vec![1e20, 1e20], 2),
            Err(RetrievalError::NormOverflow { row: 0, .. })
        ));
        let bad = KnnConfig {
            query_block: 0,
            ..KnnConfig::default()
        };
        assert!(matches!(
            DescriptorIndex::with_config(map, bad),
            Err(RetrievalError::InvalidConfig {
                field: "query_block",
                ..
            })
        ));
    }
}
