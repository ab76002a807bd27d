//! Kernel maps (rule books): for every kernel offset, the (input row, output row) pairs of a
//! sparse convolution, grouped so that threads can own disjoint output rows.

use crate::coords::{column_of, column_xy, pack_column, z_of, CoordinateSet};
use rayon::prelude::*;
use std::sync::OnceLock;

/// Output rows per bucket of [`RuleBook`]'s row index: kernels partition the output rows into
/// blocks of a multiple of this many rows.
pub(crate) const BUCKET_ROWS: usize = 32;

/// Pairs of one direction of a kernel map: for offset `k`,
/// `inp[starts[k]..starts[k + 1]]` / `out[..]` are the pairs, sorted by output row (each
/// output row appears at most once per offset). `identity` marks an offset whose pairs are
/// `(r, r)` for every row (the centre of a submanifold conv): those pairs are not stored.
#[derive(Debug, Clone)]
pub struct RuleBook {
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
    pub(crate) kvol: usize,
    pub(crate) starts: Vec<usize>,
    pub(crate) inp: Vec<u32>,
    pub(crate) out: Vec<u32>,
    pub(crate) identity: Option<usize>,
    /// Per offset `k`, the first pair (absolute index) whose output row is
    /// `≥ b · BUCKET_ROWS`, for `b = 0..=n_buckets`: `(n_buckets + 1)` entries per offset.
    /// Built on first use, so a block's pair range is two look-ups instead of two binary
    /// searches over a large `out` array (cache misses that dominated small-channel convs).
    pub(crate) buckets: OnceLock<Vec<u32>>,
}

impl RuleBook {
    /// Rows read.
    pub fn n_in(&self) -> usize {
        self.n_in
    }
    /// Rows written.
    pub fn n_out(&self) -> usize {
        self.n_out
    }
    /// Kernel offsets (`kernel³`).
    pub fn kernel_volume(&self) -> usize {
        self.kvol
    }
    /// All (input, output) pairs, the identity offset included.
    pub fn pairs(&self) -> usize {
        self.inp.len()
            + if self.identity.is_some() {
                self.n_out
            } else {
                0
            }
    }
    /// Pairs `(input rows, output rows)` of offset `k` (empty for the identity offset).
    pub fn offset_pairs(&self, k: usize) -> (&[u32], &[u32]) {
        let r = self.starts[k]..self.starts[k + 1];
        (&self.inp[r.clone()], &self.out[r])
    }
    /// The offset stored implicitly as the identity, if any.
    pub fn identity_offset(&self) -> Option<usize> {
        self.identity
    }

    /// Pair range of offset `k` whose output rows are in `lo..hi`; `lo` and `hi` must be
    /// multiples of [`BUCKET_ROWS`] or `hi == n_out`.
    #[inline]
    pub(crate) fn range_for(&self, k: usize, lo: usize, hi: usize) -> std::ops::Range<usize> {
        debug_assert!(lo.is_multiple_of(BUCKET_ROWS));
        debug_assert!(hi.is_multiple_of(BUCKET_ROWS) || hi == self.n_out);
        let nb = self.n_out.div_ceil(BUCKET_ROWS);
        let t = self.bucket_index();
        let row = &t[k * (nb + 1)..(k + 1) * (nb + 1)];
        row[lo / BUCKET_ROWS] as usize..row[hi.div_ceil(BUCKET_ROWS)] as usize
    }

    /// The bucket index (see `buckets`), built on first use.
    ///
    /// Built sequentially on purpose: callers reach it from inside rayon tasks, and a
    /// parallel initialiser would let a thread blocked in `get_or_init` steal a task that
    /// waits on the same `OnceLock` — a deadlock (seen in the race-freedom test).
    fn bucket_index(&self) -> &[u32] {
        self.buckets.get_or_init(|| {
            let nb = self.n_out.div_ceil(BUCKET_ROWS);
            let per: Vec<Vec<u32>> = (0..self.kvol)
                .map(|k| {
                    let (s, e) = (self.starts[k], self.starts[k + 1]);
                    let mut row = Vec::with_capacity(nb + 1);
                    let mut p = s;
                    for b in 0..nb {
                        let lo = (b * BUCKET_ROWS) as u32;
                        while p < e && self.out[p] < lo {
                            p += 1;
                        }
                        row.push(p as u32);
                    }
                    row.push(e as u32);
                    row
                })
                .collect();
            per.concat()
        })
    }

    /// The reverse direction: the same pairs grouped by (and sorted by) input row.
    fn transposed(&self, mirror: bool) -> RuleBook {
        if mirror {
            // Submanifold with an odd kernel: (i, o) is a pair of offset k iff (o, i) is a
            // pair of the mirrored offset kvol − 1 − k, already sorted by i.
            let mut starts = vec![0usize];
            let mut inp = Vec::with_capacity(self.inp.len());
            let mut out = Vec::with_capacity(self.out.len());
            for k in 0..self.kvol {
                let (i, o) = self.offset_pairs(self.kvol - 1 - k);
                inp.extend_from_slice(i);
                out.extend_from_slice(o);
                starts.push(inp.len());
            }
            return RuleBook {
                n_in: self.n_out,
                n_out: self.n_in,
                kvol: self.kvol,
                starts,
                inp,
                out,
                identity: self.identity.map(|c| self.kvol - 1 - c),
                buckets: OnceLock::new(),
            };
        }
        let per: Vec<(Vec<u32>, Vec<u32>)> = (0..self.kvol)
            .into_par_iter()
            .map(|k| {
                let (i, o) = self.offset_pairs(k);
                let mut p: Vec<(u32, u32)> = i.iter().copied().zip(o.iter().copied()).collect();
                p.sort_unstable();
                // new input = old output, new output = old input
                p.into_iter().map(|(a, b)| (b, a)).unzip()
            })
            .collect();
        let (starts, inp, out) = concat(per);
        RuleBook {
            n_in: self.n_out,
            n_out: self.n_in,
            kvol: self.kvol,
            starts,
            inp,
            out,
            identity: self.identity,
            buckets: OnceLock::new(),
        }
    }
}

fn concat(per: Vec<(Vec<u32>, Vec<u32>)>) -> (Vec<usize>, Vec<u32>, Vec<u32>) {
    let mut starts = Vec::with_capacity(per.len() + 1);
    starts.push(0);
    let total: usize = per.iter().map(|p| p.0.len()).sum();
    let (mut inp, mut out) = (Vec::with_capacity(total), Vec::with_capacity(total));
    for (i, o) in per {
        inp.extend_from_slice(&i);
        out.extend_from_slice(&o);
        starts.push(inp.len());
    }
    (starts, inp, out)
}

/// A kernel map between an input and an output coordinate set, with both directions: `fwd`
/// (grouped by output row; the forward of a conv, the input gradient of a transposed conv) and
/// `bwd` (grouped by input row, built on first use; the input gradient of a conv, the forward
/// of a transposed conv). Shared through `Arc` by the ops of forward and backward.
#[derive(Debug)]
pub struct KernelMap {
    kernel: usize,
    stride: usize,
    mirror: bool,
    fwd: RuleBook,
    bwd: OnceLock<RuleBook>,
}

impl KernelMap {
    /// Kernel size per axis.
    pub fn kernel(&self) -> usize {
        self.kernel
    }
    /// Stride.
    pub fn stride(&self) -> usize {
        self.stride
    }
    /// Pairs grouped by output row.
    pub fn forward_rules(&self) -> &RuleBook {
        &self.fwd
    }
    /// Pairs grouped by input row.
    ///
    /// Built (in parallel) outside the `OnceLock`'s initialiser: callers reach this from
    /// inside rayon tasks, and a worker blocked in `get_or_init` could steal a task waiting
    /// on the same lock (the deadlock of the bucket index). Two callers may both build; the
    /// first stored copy is the one everybody uses.
    pub fn backward_rules(&self) -> &RuleBook {
        if let Some(b) = self.bwd.get() {
            return b;
        }
        let built = self.fwd.transposed(self.mirror);
        let _ = self.bwd.set(built);
        self.bwd.get().unwrap_or_else(|| unreachable!("set above"))
    }
    /// All (input, output) pairs, the implicit identity offset included: the FLOPs of one
    /// forward pass are `2 · pairs · c_in · c_out`.
    pub fn pairs(&self) -> usize {
        self.fwd.pairs()
    }
}

/// Builds the map `input → output`: pairs `(i, o, k)` with `c_i = s · c_o + d_k`,
/// `d_k = (kx, ky, kz) − (K − 1) / 2`, same batch; x of `c_i` modulo the input's period when
/// its x axis is circular. Output-centric over the output set's
/// (batch, x, y) columns: one column lookup per (output column, kx, ky), then a merge along z,
/// so a K³ kernel costs K² hash lookups per column rather than K³ per voxel. Parallel over
/// chunks of columns; the chunks' pairs are concatenated in order.
pub(crate) fn build_kernel_map(
    input: &CoordinateSet,
    output: &CoordinateSet,
    kernel: usize,
    stride: usize,
    same: bool,
) -> KernelMap {
    let k = kernel;
    let kvol = k * k * k;
    let c = ((k - 1) / 2) as i64;
    let s = stride as i64;
    let identity = (same && stride == 1).then_some((c as usize * k + c as usize) * k + c as usize);
    let ncols = output.col_keys.len();
    let threads = rayon::current_num_threads().max(1);
    let chunk = ncols.div_ceil(8 * threads).max(64);
    let nchunks = ncols.div_ceil(chunk);
    let per_chunk: Vec<Vec<(Vec<u32>, Vec<u32>)>> = (0..nchunks)
        .into_par_iter()
        .map(|ch| {
            let (c0, c1) = (ch * chunk, ((ch + 1) * chunk).min(ncols));
            // an offset pairs each output voxel with at most one input voxel: reserving the
            // chunk's voxel count per offset avoids regrowing (copying, re-faulting) the lists;
            // untouched reserved pages are never faulted in
            let nv = (output.col_start[c1] - output.col_start[c0]) as usize;
            let mut lists: Vec<(Vec<u32>, Vec<u32>)> = (0..kvol)
                .map(|_| (Vec::with_capacity(nv), Vec::with_capacity(nv)))
                .collect();
            for col in c0..c1 {
                let ck = output.col_keys[col];
                let [b, ox, oy] = column_xy(ck);
                let (os, oe) = (
                    output.col_start[col] as usize,
                    output.col_start[col + 1] as usize,
                );
                let okeys = &output.sorted_keys[os..oe];
                let orows = &output.sorted_rows[os..oe];
                for kx in 0..k {
                    let ix = s * ox + kx as i64 - c;
                    let ix = match input.x_period() {
                        Some(n) => ix.rem_euclid(i64::from(n)),
                        None => ix,
                    };
                    for ky in 0..k {
                        let iy = s * oy + ky as i64 - c;
                        let Some(ic) = pack_column(b, ix, iy).and_then(|q| input.col_index.get(q))
                        else {
                            continue;
                        };
                        let (is, ie) = (
                            input.col_start[ic as usize] as usize,
                            input.col_start[ic as usize + 1] as usize,
                        );
                        let ikeys = &input.sorted_keys[is..ie];
                        let irows = &input.sorted_rows[is..ie];
                        debug_assert!(ikeys.iter().all(|&q| column_of(q) == column_of(ikeys[0])));
                        let base = (kx * k + ky) * k;
                        let mut p = 0usize;
                        for (&okey, &orow) in okeys.iter().zip(orows) {
                            let lo = s * z_of(okey) as i64 - c;
                            let hi = lo + k as i64 - 1;
                            while p < ikeys.len() && (z_of(ikeys[p]) as i64) < lo {
                                p += 1;
                            }
                            let mut q = p;
                            while q < ikeys.len() {
                                let iz = z_of(ikeys[q]) as i64;
                                if iz > hi {
                                    break;
                                }
                                let off = base + (iz - lo) as usize;
                                if Some(off) != identity {
                                    let l = &mut lists[off];
                                    l.0.push(irows[q]);
                                    l.1.push(orow);
                                }
                                q += 1;
                            }
                        }
                    }
                }
            }
            lists
        })
        .collect();
    // per offset: concatenate the chunks (in column order = output key order) straight into
    // the final arrays
    let total: usize = per_chunk
        .iter()
        .flat_map(|c| c.iter().map(|l| l.0.len()))
        .sum();
    let mut starts = Vec::with_capacity(kvol + 1);
    starts.push(0usize);
    let (mut inp, mut out) = (Vec::with_capacity(total), Vec::with_capacity(total));
    for k in 0..kvol {
        for c in &per_chunk {
            inp.extend_from_slice(&c[k].0);
            out.extend_from_slice(&c[k].1);
        }
        starts.push(inp.len());
    }
    drop(per_chunk);
    if !output.rows_sorted {
        // visiting order is key order; group by output row for the row-range partition
        let mut ranges: Vec<(&mut [u32], &mut [u32])> = Vec::with_capacity(kvol);
        let (mut ri, mut ro) = (inp.as_mut_slice(), out.as_mut_slice());
        for k in 0..kvol {
            let n = starts[k + 1] - starts[k];
            let (a, b) = std::mem::take(&mut ri).split_at_mut(n);
            let (c, d) = std::mem::take(&mut ro).split_at_mut(n);
            ranges.push((a, c));
            ri = b;
            ro = d;
        }
        ranges.into_par_iter().for_each(|(i, o)| {
            let mut p: Vec<(u32, u32)> = o.iter().copied().zip(i.iter().copied()).collect();
            p.sort_unstable();
            for ((di, do_), (po, pi)) in i.iter_mut().zip(o.iter_mut()).zip(p) {
                *di = pi;
                *do_ = po;
            }
        });
    }
    KernelMap {
        kernel,
        stride,
        mirror: same && stride == 1 && k % 2 == 1,
        fwd: RuleBook {
            n_in: input.len(),
            n_out: output.len(),
            kvol,
            starts,
            inp,
            out,
            identity,
            buckets: OnceLock::new(),
        },
        bwd: OnceLock::new(),
    }
}
