//! Coordinate sets: batched integer voxel coordinates with their hash index, the
//! coordinate-manager caches (coarser sets and kernel maps), and point quantisation.

use crate::error::{Result, SparseError};
use crate::hash::KeyTable;
use crate::kmap::{build_kernel_map, KernelMap};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, Weak};

/// Bits of the batch index in a packed key (batch indices `0..1024`).
const BATCH_BITS: u32 = 10;
/// Bits of each spatial axis in a packed key.
const AXIS_BITS: u32 = 18;
/// Exclusive upper bound of the batch index.
pub const MAX_BATCH: usize = 1 << BATCH_BITS;
/// Smallest spatial coordinate a coordinate set can hold.
pub const AXIS_MIN: i32 = -(1 << (AXIS_BITS - 1));
/// Largest spatial coordinate a coordinate set can hold.
pub const AXIS_MAX: i32 = (1 << (AXIS_BITS - 1)) - 1;
const AXIS_MASK: u64 = (1 << AXIS_BITS) - 1;
const BIAS: i64 = 1 << (AXIS_BITS - 1);

/// Packs an in-range axis value.
#[inline]
fn axis_bits(v: i64) -> u64 {
    (v + BIAS) as u64
}

/// Packs `(batch, x, y, z)` into a key whose order is the lexicographic order of the
/// coordinate, or `None` when out of range.
#[inline]
pub(crate) fn pack(b: i64, x: i64, y: i64, z: i64) -> Option<u64> {
    let (lo, hi) = (AXIS_MIN as i64, AXIS_MAX as i64);
    if !(0..MAX_BATCH as i64).contains(&b)
        || !(lo..=hi).contains(&x)
        || !(lo..=hi).contains(&y)
        || !(lo..=hi).contains(&z)
    {
        return None;
    }
    Some(
        ((b as u64) << (3 * AXIS_BITS))
            | (axis_bits(x) << (2 * AXIS_BITS))
            | (axis_bits(y) << AXIS_BITS)
            | axis_bits(z),
    )
}

/// The column key `(batch, x, y)` of a packed key.
#[inline]
pub(crate) fn column_of(key: u64) -> u64 {
    key >> AXIS_BITS
}

/// Packs a column `(batch, x, y)`, or `None` when out of range.
#[inline]
pub(crate) fn pack_column(b: i64, x: i64, y: i64) -> Option<u64> {
    pack(b, x, y, 0).map(column_of)
}

/// The z of a packed key.
#[inline]
pub(crate) fn z_of(key: u64) -> i32 {
    ((key & AXIS_MASK) as i64 - BIAS) as i32
}

/// `(batch, x, y)` of a column key.
#[inline]
pub(crate) fn column_xy(col: u64) -> [i64; 3] {
    let [b, x, y, _] = unpack(col << AXIS_BITS);
    [b as i64, x as i64, y as i64]
}

/// Unpacks a key into `(batch, x, y, z)`.
#[inline]
fn unpack(key: u64) -> [i32; 4] {
    let ax = |shift: u32| (((key >> shift) & AXIS_MASK) as i64 - BIAS) as i32;
    [
        (key >> (3 * AXIS_BITS)) as i32,
        ax(2 * AXIS_BITS),
        ax(AXIS_BITS),
        ax(0),
    ]
}

/// Result of [`quantize`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Quantized {
    /// Unique voxel coordinates `floor(p / step)`, sorted lexicographically by (x, y, z).
    pub coords: Vec<[i32; 3]>,
    /// For every input point, the row of its voxel in `coords`.
    pub point_to_voxel: Vec<u32>,
}

/// Quantises float points with per-axis steps: voxel = `floor(p / step)` per axis (the
/// quotient computed in f32, like MinkowskiEngine's `sparse_quantize` on float32 clouds).
///
/// Returns the unique voxels (sorted by (x, y, z)) and the point → voxel map. Errors on an
/// empty cloud, a non-finite point, a non-positive step or a voxel index outside
/// [`AXIS_MIN`]`..=`[`AXIS_MAX`].
pub fn quantize(points: &[[f32; 3]], steps: [f32; 3]) -> Result<Quantized> {
    for (axis, &value) in steps.iter().enumerate() {
        if !(value.is_finite() && value > 0.0) {
            return Err(SparseError::BadStep { axis, value });
        }
    }
    if points.is_empty() {
        return Err(SparseError::EmptyPointCloud);
    }
    let mut keyed: Vec<(u64, u32)> = Vec::with_capacity(points.len());
    for (index, p) in points.iter().enumerate() {
        let mut q = [0i64; 3];
        for axis in 0..3 {
            let value = p[axis];
            if !value.is_finite() {
                return Err(SparseError::NonFinitePoint { index, axis, value });
            }
            // f32 division, as MinkowskiEngine / numpy do on float32 clouds (so 1.0 / 0.1
            // lands in voxel 10, not 9 as the exact quotient of the two f32 values would)
            q[axis] = (value / steps[axis]).floor() as i64;
        }
        let key = pack(0, q[0], q[1], q[2]).ok_or(SparseError::CoordinateOutOfRange {
            row: index,
            coord: [0, q[0], q[1], q[2]],
            max_batch: MAX_BATCH,
            axis_min: AXIS_MIN as i64,
            axis_max: AXIS_MAX as i64,
        })?;
        keyed.push((key, index as u32));
    }
    keyed.par_sort_unstable();
    let mut coords = Vec::new();
    let mut point_to_voxel = vec![0u32; points.len()];
    let mut last = None;
    for &(key, idx) in &keyed {
        if last != Some(key) {
            let [_, x, y, z] = unpack(key);
            coords.push([x, y, z]);
            last = Some(key);
        }
        point_to_voxel[idx as usize] = (coords.len() - 1) as u32;
    }
    Ok(Quantized {
        coords,
        point_to_voxel,
    })
}

/// Cache key of a kernel map: kernel size, stride and the output coordinate set's address.
type MapKey = (usize, usize, usize);
/// A cached kernel map and a weak handle on its output set (to detect a reused address).
type MapEntry = (Weak<CoordinateSet>, Arc<KernelMap>);

/// A set of batched voxel coordinates `(batch, x, y, z)`, shared (`Arc`) by every tensor that
/// lives on it — the counterpart of MinkowskiEngine's coordinate manager entry.
///
/// Rows keep the caller's order (feature row `i` belongs to coordinate row `i`). Coordinates
/// are level-local indices (spconv's convention): the stride-`s` set made by
/// [`CoordinateSet::downsample`] holds `floor(c / s)`, and [`CoordinateSet::tensor_stride`]
/// records the accumulated stride.
///
/// The set owns two caches, both without globals: the coarser sets made from it (per stride)
/// and the kernel maps from it to an output set (per kernel size, stride and output set), so
/// every layer on the same coordinates, and forward and backward, share one map. A fresh set
/// (e.g. a new training batch) starts with empty caches: maps are rebuilt per batch.
pub struct CoordinateSet {
    coords: Vec<[i32; 4]>,
    batch_size: usize,
    tensor_stride: u32,
    /// Period of the x axis when it is circular (see [`CoordinateSet::new_periodic_x`]).
    x_period: Option<u32>,
    /// Packed keys in ascending order, and the row of each.
    pub(crate) sorted_keys: Vec<u64>,
    pub(crate) sorted_rows: Vec<u32>,
    /// Whether `sorted_rows` is the identity (rows already in key order).
    pub(crate) rows_sorted: bool,
    /// Column `(batch, x, y)` → column id; column `c` is `sorted_*[col_start[c]..col_start[c + 1]]`.
    pub(crate) col_index: KeyTable,
    pub(crate) col_keys: Vec<u64>,
    pub(crate) col_start: Vec<u32>,
    batch_index: Vec<u32>,
    batch_counts: Vec<usize>,
    children: Mutex<HashMap<usize, Arc<CoordinateSet>>>,
    maps: Mutex<HashMap<MapKey, MapEntry>>,
}

impl std::fmt::Debug for CoordinateSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CoordinateSet")
            .field("voxels", &self.coords.len())
            .field("batch_size", &self.batch_size)
            .field("tensor_stride", &self.tensor_stride)
            .field("x_period", &self.x_period)
            .finish_non_exhaustive()
    }
}

impl CoordinateSet {
    /// A coordinate set from rows `(batch, x, y, z)` in any order, with `batch_size` samples
    /// (samples may be empty). Errors on a duplicate, a batch index `>= batch_size` or a
    /// coordinate outside the packable range. An empty set is allowed.
    pub fn new(coords: Vec<[i32; 4]>, batch_size: usize) -> Result<Arc<Self>> {
        Self::with_stride(coords, batch_size, 1)
    }

    /// As [`CoordinateSet::new`], for coordinates at tensor stride `tensor_stride`.
    pub fn with_stride(
        coords: Vec<[i32; 4]>,
        batch_size: usize,
        tensor_stride: u32,
    ) -> Result<Arc<Self>> {
        Self::build(coords, batch_size, tensor_stride, None)
    }

    /// As [`CoordinateSet::new`], with a circular x axis of period `x_period`: every x must
    /// lie in `0..x_period`, and every kernel map reading this set (or one of its coarser
    /// sets) takes the input's x modulo its period — cylindrical padding, as for the sector
    /// axis of a polar quantisation. [`CoordinateSet::downsample`] gives the coarser set the
    /// period `ceil(x_period / stride)`: exact when the stride divides it; otherwise the last
    /// cell of the coarser ring is a partial one, and a strided map of that ring also pairs
    /// its last output cell with input cell 0.
    pub fn new_periodic_x(
        coords: Vec<[i32; 4]>,
        batch_size: usize,
        x_period: u32,
    ) -> Result<Arc<Self>> {
        if x_period == 0 || i64::from(x_period) > i64::from(AXIS_MAX) {
            return Err(SparseError::BadConfig {
                op: "CoordinateSet",
                field: "x_period",
                value: x_period as usize,
                reason: "must be in 1..=131071",
            });
        }
        if let Some(row) = coords
            .iter()
            .position(|c| !(0..x_period as i64).contains(&i64::from(c[1])))
        {
            return Err(SparseError::OutsidePeriod {
                row,
                x: coords[row][1],
                period: x_period,
            });
        }
        Self::build(coords, batch_size, 1, Some(x_period))
    }

    fn build(
        coords: Vec<[i32; 4]>,
        batch_size: usize,
        tensor_stride: u32,
        x_period: Option<u32>,
    ) -> Result<Arc<Self>> {
        if batch_size > MAX_BATCH {
            return Err(SparseError::BadConfig {
                op: "CoordinateSet",
                field: "batch_size",
                value: batch_size,
                reason: "at most 1024 samples per set",
            });
        }
        let mut keyed = Vec::with_capacity(coords.len());
        for (row, c) in coords.iter().enumerate() {
            if c[0] < 0 || c[0] as usize >= batch_size {
                return Err(SparseError::BatchIndexOutOfRange {
                    row,
                    batch: c[0],
                    batch_size,
                });
            }
            let key = pack(c[0] as i64, c[1] as i64, c[2] as i64, c[3] as i64).ok_or(
                SparseError::CoordinateOutOfRange {
                    row,
                    coord: c.map(i64::from),
                    max_batch: MAX_BATCH,
                    axis_min: AXIS_MIN as i64,
                    axis_max: AXIS_MAX as i64,
                },
            )?;
            keyed.push((key, row as u32));
        }
        let rows_sorted = keyed.windows(2).all(|w| w[0].0 < w[1].0);
        if !rows_sorted {
            keyed.par_sort_unstable();
            if let Some(w) = keyed.windows(2).find(|w| w[0].0 == w[1].0) {
                let (a, b) = (w[0].1.min(w[1].1) as usize, w[0].1.max(w[1].1) as usize);
                return Err(SparseError::DuplicateCoordinate {
                    coord: unpack(w[0].0),
                    first: a,
                    second: b,
                });
            }
        }
        let (sorted_keys, sorted_rows): (Vec<u64>, Vec<u32>) = keyed.into_iter().unzip();
        Ok(Arc::new(Self::from_sorted_parts(
            coords,
            batch_size,
            tensor_stride,
            x_period,
            sorted_keys,
            sorted_rows,
            rows_sorted,
        )))
    }

    fn from_sorted_parts(
        coords: Vec<[i32; 4]>,
        batch_size: usize,
        tensor_stride: u32,
        x_period: Option<u32>,
        sorted_keys: Vec<u64>,
        sorted_rows: Vec<u32>,
        rows_sorted: bool,
    ) -> Self {
        let mut col_keys = Vec::new();
        let mut col_start = Vec::new();
        let mut last = None;
        for (i, &k) in sorted_keys.iter().enumerate() {
            let c = column_of(k);
            if last != Some(c) {
                col_keys.push(c);
                col_start.push(i as u32);
                last = Some(c);
            }
        }
        col_start.push(sorted_keys.len() as u32);
        let mut col_index = KeyTable::with_capacity(col_keys.len());
        for (i, &c) in col_keys.iter().enumerate() {
            col_index.insert(c, i as u32);
        }
        let batch_index: Vec<u32> = coords.iter().map(|c| c[0] as u32).collect();
        let mut batch_counts = vec![0usize; batch_size];
        for &b in &batch_index {
            batch_counts[b as usize] += 1;
        }
        Self {
            coords,
            batch_size,
            tensor_stride,
            x_period,
            sorted_keys,
            sorted_rows,
            rows_sorted,
            col_index,
            col_keys,
            col_start,
            batch_index,
            batch_counts,
            children: Mutex::new(HashMap::new()),
            maps: Mutex::new(HashMap::new()),
        }
    }

    /// A batched set from per-sample voxel coordinates: sample `b` gets batch index `b`, rows
    /// are the samples' rows concatenated in order. Errors on a duplicate within a sample.
    pub fn from_samples<S: AsRef<[[i32; 3]]>>(samples: &[S]) -> Result<Arc<Self>> {
        Self::new(Self::batched(samples), samples.len())
    }

    /// As [`CoordinateSet::from_samples`], with a circular x axis of period `x_period`
    /// (see [`CoordinateSet::new_periodic_x`]).
    pub fn from_samples_periodic_x<S: AsRef<[[i32; 3]]>>(
        samples: &[S],
        x_period: u32,
    ) -> Result<Arc<Self>> {
        Self::new_periodic_x(Self::batched(samples), samples.len(), x_period)
    }

    fn batched<S: AsRef<[[i32; 3]]>>(samples: &[S]) -> Vec<[i32; 4]> {
        let n = samples.iter().map(|s| s.as_ref().len()).sum();
        let mut coords = Vec::with_capacity(n);
        for (b, s) in samples.iter().enumerate() {
            coords.extend(s.as_ref().iter().map(|c| [b as i32, c[0], c[1], c[2]]));
        }
        coords
    }

    /// Number of voxels (rows).
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether the set has no voxels.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Number of samples.
    pub fn batch_size(&self) -> usize {
        self.batch_size
    }

    /// Accumulated stride relative to the finest level (1 for a set made by `new`).
    pub fn tensor_stride(&self) -> u32 {
        self.tensor_stride
    }

    /// Period of the x axis if it is circular ([`CoordinateSet::new_periodic_x`]).
    pub fn x_period(&self) -> Option<u32> {
        self.x_period
    }

    /// The rows `(batch, x, y, z)`.
    pub fn coords(&self) -> &[[i32; 4]] {
        &self.coords
    }

    /// Batch index of every row.
    pub fn batch_indices(&self) -> &[u32] {
        &self.batch_index
    }

    /// Voxels per sample.
    pub fn batch_counts(&self) -> &[usize] {
        &self.batch_counts
    }

    /// Whether two handles are the same set (the same `Arc`).
    pub fn same(a: &Arc<Self>, b: &Arc<Self>) -> bool {
        Arc::ptr_eq(a, b)
    }

    /// The stride-`stride` coarser set `unique(floor(c / stride))` per sample, rows sorted by
    /// (batch, x, y, z); cached, so every layer downsampling this set by `stride` gets the same
    /// `Arc` (and hence the same kernel maps further down).
    pub fn downsample(self: &Arc<Self>, stride: usize) -> Result<Arc<Self>> {
        if stride == 0 || stride > 1 << 16 {
            return Err(SparseError::BadConfig {
                op: "downsample",
                field: "stride",
                value: stride,
                reason: "must be in 1..=65536",
            });
        }
        if stride == 1 {
            return Ok(self.clone());
        }
        // the lock is never held across the parallel build below: a rayon worker waiting in
        // that build may run a sibling task that asks this set for the same child (a
        // deadlock on a non-reentrant lock); two callers may both build, the first insert wins
        if let Some(c) = self.lock_children().get(&stride) {
            return Ok(c.clone());
        }
        let s = stride as i32;
        let mut keys: Vec<u64> = self
            .sorted_keys
            .par_iter()
            .map(|&k| {
                let [b, x, y, z] = unpack(k);
                // floor division keeps the result in range: |floor(v / s)| <= |v|
                pack(
                    b as i64,
                    x.div_euclid(s) as i64,
                    y.div_euclid(s) as i64,
                    z.div_euclid(s) as i64,
                )
                .unwrap_or(u64::MAX)
            })
            .collect();
        keys.par_sort_unstable();
        keys.dedup();
        let coords: Vec<[i32; 4]> = keys.par_iter().map(|&k| unpack(k)).collect();
        let rows: Vec<u32> = (0..keys.len() as u32).collect();
        let ts = self.tensor_stride.saturating_mul(stride as u32);
        let period = self.x_period.map(|p| p.div_ceil(stride as u32));
        let child = Arc::new(Self::from_sorted_parts(
            coords,
            self.batch_size,
            ts,
            period,
            keys,
            rows,
            true,
        ));
        Ok(self.lock_children().entry(stride).or_insert(child).clone())
    }

    fn lock_children(&self) -> std::sync::MutexGuard<'_, HashMap<usize, Arc<CoordinateSet>>> {
        self.children.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The kernel map (rule book) of a convolution reading this set and writing `output`,
    /// with kernel size `kernel` and stride `stride`: pairs `(i, o, k)` with
    /// `c_i = stride · c_o + d_k`, `d_k = k − (kernel − 1) / 2` per axis, same batch.
    ///
    /// `output` is `self` for a submanifold / 1×1 conv, `self.downsample(stride)` for a
    /// strided conv; a transposed conv onto this set from a coarser set `C` uses
    /// `self.kernel_map(C, ..)` backwards. Cached per (kernel, stride, output set).
    pub fn kernel_map(
        self: &Arc<Self>,
        output: &Arc<Self>,
        kernel: usize,
        stride: usize,
    ) -> Result<Arc<KernelMap>> {
        if kernel == 0 || kernel > 15 {
            return Err(SparseError::BadConfig {
                op: "kernel_map",
                field: "kernel",
                value: kernel,
                reason: "must be in 1..=15",
            });
        }
        if stride == 0 || stride > 1 << 16 {
            return Err(SparseError::BadConfig {
                op: "kernel_map",
                field: "stride",
                value: stride,
                reason: "must be in 1..=65536",
            });
        }
        let key = (kernel, stride, Arc::as_ptr(output) as usize);
        let cached = |maps: &HashMap<MapKey, MapEntry>| {
            maps.get(&key)
                .filter(|(w, _)| w.upgrade().is_some_and(|o| Arc::ptr_eq(&o, output)))
                .map(|(_, m)| m.clone())
        };
        if let Some(m) = cached(&self.lock_maps()) {
            return Ok(m);
        }
        // built without the lock (see `downsample`); the first insert wins, so every caller
        // shares one map
        let same = Arc::ptr_eq(self, output);
        let m = Arc::new(build_kernel_map(self, output, kernel, stride, same));
        let mut maps = self.lock_maps();
        if let Some(first) = cached(&maps) {
            return Ok(first);
        }
        maps.insert(key, (Arc::downgrade(output), m.clone()));
        Ok(m)
    }

    fn lock_maps(&self) -> std::sync::MutexGuard<'_, HashMap<MapKey, MapEntry>> {
        self.maps.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Number of kernel maps cached in this set (for tests and diagnostics).
    pub fn cached_kernel_maps(&self) -> usize {
        self.lock_maps().len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_orders_lexicographically_and_round_trips() {
        let cs = [
            [0, -5, 3, 2],
            [0, -5, 3, 3],
            [0, -4, -100, 0],
            [1, AXIS_MIN, AXIS_MIN, AXIS_MIN],
            [1023, AXIS_MAX, AXIS_MAX, AXIS_MAX],
        ];
        let keys: Vec<u64> = cs
            .iter()
            .map(|c| pack(c[0] as i64, c[1] as i64, c[2] as i64, c[3] as i64).unwrap())
            .collect();
        assert!(keys.windows(2).all(|w| w[0] < w[1]));
        for (c, k) in cs.iter().zip(&keys) {
            assert_eq!(&unpack(*k), c);
            assert_eq!(z_of(*k), c[3]);
        }
        assert!(pack(0, AXIS_MAX as i64 + 1, 0, 0).is_none());
        assert!(pack(1024, 0, 0, 0).is_none());
        assert!(pack(-1, 0, 0, 0).is_none());
    }

    #[test]
    fn quantize_floors_dedups_and_maps_points() {
        let pts = [
            [0.05, 0.0, -0.01],
            [0.09, 0.01, -0.09],
            [-0.05, 0.0, 0.0],
            [1.0, 2.0, 3.0],
        ];
        let q = quantize(&pts, [0.1, 0.1, 0.1]).unwrap();
        assert_eq!(q.coords, vec![[-1, 0, 0], [0, 0, -1], [10, 20, 30]]);
        assert_eq!(q.point_to_voxel, vec![1, 1, 0, 2]);
        assert!(matches!(
            quantize(&[[f32::NAN, 0.0, 0.0]], [0.1; 3]),
            Err(SparseError::NonFinitePoint {
                index: 0,
                axis: 0,
                ..
            })
        ));
        assert!(matches!(
            quantize(&pts, [0.1, 0.0, 0.1]),
            Err(SparseError::BadStep { axis: 1, .. })
        ));
        assert!(matches!(
            quantize(&[], [0.1; 3]),
            Err(SparseError::EmptyPointCloud)
        ));
        assert!(matches!(
            quantize(&[[1e6, 0.0, 0.0]], [0.01; 3]),
            Err(SparseError::CoordinateOutOfRange { row: 0, .. })
        ));
    }

    #[test]
    fn new_rejects_duplicates_and_bad_batch() {
        let e = CoordinateSet::new(vec![[0, 1, 2, 3], [0, 0, 0, 0], [0, 1, 2, 3]], 1);
        assert!(matches!(
            e,
            Err(SparseError::DuplicateCoordinate {
                first: 0,
                second: 2,
                ..
            })
        ));
        let e = CoordinateSet::new(vec![[2, 1, 2, 3]], 2);
        assert!(matches!(
            e,
            Err(SparseError::BatchIndexOutOfRange {
                row: 0,
                batch: 2,
                ..
            })
        ));
        let s = CoordinateSet::from_samples(&[vec![[0, 0, 0]], vec![], vec![[0, 0, 0], [1, 1, 1]]])
            .unwrap();
        assert_eq!(s.batch_counts(), &[1, 0, 2]);
        assert_eq!(s.batch_indices(), &[0, 2, 2]);
    }

    #[test]
    fn downsample_floors_per_sample_and_is_cached() {
        let s = CoordinateSet::new(
            vec![
                [1, 3, 3, 3],
                [0, -1, 0, 0],
                [0, 0, 1, 1],
                [1, 2, 2, 2],
                [0, 1, 0, 1],
            ],
            2,
        )
        .unwrap();
        let d = s.downsample(2).unwrap();
        assert_eq!(d.coords(), &[[0, -1, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1]]);
        assert_eq!(d.tensor_stride(), 2);
        assert!(Arc::ptr_eq(&d, &s.downsample(2).unwrap()));
    }
}
