//! Sparse 3-D convolution on candle — what MinkowskiEngine does for MinkLoc, in plain Rust:
//! no CUDA, no C++ build.
//!
//! # Pieces
//!
//! - [`quantize`] turns float points into unique integer voxels (`floor(p / step)` per axis,
//!   sorted by (x, y, z)) and the point → voxel map.
//! - [`CoordinateSet`] holds batched coordinates `(batch, x, y, z)` with a hash index over
//!   their (batch, x, y) columns. Build one with [`CoordinateSet::new`] (rows in any order,
//!   explicit batch size) or [`CoordinateSet::from_samples`] (one `Vec<[i32; 3]>` per
//!   sample). It is shared by `Arc` among all tensors on it, like MinkowskiEngine's
//!   coordinate manager, and owns the caches: coarser sets ([`CoordinateSet::downsample`])
//!   and kernel maps ([`CoordinateSet::kernel_map`]) per kernel size, stride and output set.
//!   Layers on the same coordinates, and forward and backward, share one map; a new set (a
//!   new batch) rebuilds them, as in training. [`CoordinateSet::new_periodic_x`] /
//!   [`CoordinateSet::from_samples_periodic_x`] make the x axis circular (x in
//!   `0..period`): kernel maps take x modulo the period — cylindrical padding, e.g. for the
//!   sector axis of a polar quantisation — and a coarser set has period
//!   `ceil(period / stride)`.
//! - [`SparseTensor`] = `Arc<CoordinateSet>` + candle features `(N, C)`;
//!   [`SparseTensor::add`] / [`add`] (residual, same coordinates), [`SparseTensor::add_relu`]
//!   (fused), [`relu`].
//! - Layers built from a [`candle_nn::VarBuilder`]:
//!   - [`SparseConv3d::new`]`(cin, cout, kernel, stride, bias, vb)` + `forward(&x)`:
//!     kernel 1 = 1×1×1, stride 1 = submanifold (output coordinates = input), stride > 1 =
//!     strided onto `x.coords().downsample(stride)` (= `unique(floor(c / stride))`).
//!   - [`SparseConvTranspose3d::new`]`(cin, cout, kernel, stride, bias, vb)` +
//!     `forward(&x, &target_coords)`: back onto a known finer set (e.g. the set `x` was
//!     downsampled from), reusing that strided conv's kernel map.
//!   - Parameters: `weight` of shape `(kernel³, C_in, C_out)` (MinkowskiEngine's layout;
//!     offset index `(kx · K + ky) · K + kz`), optional `bias (C_out)`. Kernel offsets per
//!     axis are `k − (K − 1) / 2`: centred for odd K, `{0, 1}` for K = 2; output `o` reads
//!     input `stride · o + offset` (spconv's and MinkowskiEngine's convention for these
//!     kernels). Weights: Kaiming normal (fan-in `K³ · C_in`), bias zero.
//!   - [`SparseBatchNorm::new`]`(c, vb)` + `forward_t(&x, train)`: momentum 0.1, eps 1e-5;
//!     `weight`, `bias`, buffers `running_mean`, `running_var` in the VarMap;
//!     `forward_relu_t` fuses the following ReLU.
//!   - [`SparseConv3d::forward_bn_t`]`(&x, &bn, train)` / `forward_bn_relu_t`: the conv and
//!     its batch norm (+ ReLU) as *one* autograd node — same values and gradients as the two
//!     calls, but candle never zero-fills and accumulates a gradient tensor for the conv
//!     output (candle's backprop does `zeros_like` + `add` for every node's gradient), and
//!     the node's backward feeds the batch-norm backward straight into the conv's input and
//!     weight gradients.
//! - Pooling per sample, all `(B, C)`: [`global_avg_pool`], [`global_max_pool`],
//!   [`gem_pool`]`(x, p, eps)` (`p` a 1-element tensor); [`broadcast_mul`]`(x, (B, C))` for
//!   ECA channel attention.
//! - Low level: [`sparse_conv`] / [`sparse_conv_transpose`] (candle custom ops over an
//!   `Arc<KernelMap>`), [`KernelMap`] / [`RuleBook`] (pair counts for FLOP accounting).
//!
//! Errors are [`SparseError`] (convertible to and from `candle_core::Error`).
//!
//! # Empty and tiny inputs
//!
//! Convolutions, ReLU, add and eval-mode batch norm accept empty sets (and samples without
//! voxels) and return empty outputs. Training batch norm needs ≥ 2 voxels
//! ([`SparseError::TooFewVoxels`]); the poolings need every sample to have a voxel
//! ([`SparseError::EmptySample`]); [`quantize`] rejects an empty cloud
//! ([`SparseError::EmptyPointCloud`]). Coordinates must fit 18 bits per axis
//! ([`AXIS_MIN`]`..=`[`AXIS_MAX`]) and batch indices 10 bits ([`MAX_BATCH`] samples).
//!
//! # The kernel
//!
//! Kernel maps are built output-centric over (batch, x, y) columns: per output column and
//! (kx, ky) one hash lookup of the input column, then a merge along z — K² lookups per column
//! instead of K³ per voxel — in parallel over column chunks. For every offset the map stores
//! (input row, output row) pairs sorted by output row; the submanifold centre is an implicit
//! identity (a plain GEMM with the `gemm` crate). Every other offset runs gather → GEMM →
//! scatter-add: with `C_out % 16 == 0` as one fused register-tiled micro-kernel (4 gathered
//! rows × up to 64 output columns of FMAs, rows read straight from the feature matrix, the
//! tile added into the output rows), otherwise as an explicit gather, a `gemm` call and a
//! scatter. The *output rows are partitioned into blocks*, one rayon task per block running all
//! offsets: the scatter never races (spconv's CPU scatter does), and the block stays in cache.
//! A block's pair range per offset comes from a per-rule-book index of 32-row buckets (built
//! once, shared by every conv on the map), not from binary searches. On x86-64 CPUs with
//! AVX-512F (detected at run time) the register tiles are explicit 512-bit intrinsics with 16
//! accumulators; elsewhere a portable version of the same loops.
//! The input gradient is the same kernel over the map grouped by input row (built once on
//! first use and cached in the map; for odd submanifold kernels it is the mirrored map) with
//! transposed weights; the weight gradient accumulates `x[i]ᵀ · dy[o]` in register tiles
//! (8, 4 or 1 input channels × 16–64 output columns): for small `C_in · C_out` (≤ 64 × 64)
//! per block of output rows over all offsets (the block's `dy` rows stay in cache; one
//! private gradient per thread, summed at the end), otherwise per offset over pair chunks
//! (one partial per chunk, summed per offset). When both gradients are needed and both
//! channel counts are multiples of 16 with `C_in · C_out ≤ 64 × 64` (every conv of the
//! benchmark's single-conv cases; the trunk's up to 64 → 64), they are computed in *one* pass
//! over the map grouped by input row: a task owns a block of input rows (so its `dx` rows are
//! written by it alone), and for each offset takes the block's pairs in sub-chunks of 64: the
//! input-gradient tile gathers their `dy` rows, then the weight-gradient tiles read those rows
//! and the block's `x` rows again from L1 into a per-thread gradient (`x` and `dy` streamed
//! from memory once, one parallel region instead of two). Batch norm (+ ReLU), add (+ ReLU) and ReLU are fused custom ops
//! too, so a network's hot path avoids chains of candle element-wise ops; the batch-norm
//! backward recomputes the ReLU mask from its input (two arrays read, not three). Outputs are
//! not zero-filled in a separate pass: conv outputs are zeroed block by block inside the task
//! that accumulates into the block (in cache), element-wise outputs are written directly.
//! f32 only, CPU only.
//!
//! # Caches and rayon
//!
//! The caches of a [`CoordinateSet`] (coarser sets, kernel maps) and of a [`KernelMap`] (its
//! backward rule book, its bucket index) may be reached from inside rayon tasks (e.g. a
//! caller building several batches in parallel). No lock or `OnceLock` initialiser is held
//! across parallel work: a worker waiting inside a parallel build can run a sibling task that
//! asks for the same entry, which would deadlock on a non-reentrant lock. The parallel builds
//! run outside the locks (two callers may both build; the first insert wins, so every caller
//! shares one map); the bucket index, built under its `OnceLock`, is built sequentially.
//!
//! # Process settings (made by the binaries, not by this crate)
//!
//! The crate sets no process-wide state. Two settings of the process decide much of a training
//! step's speed, and the project's binaries (`cargo xtask`, this crate's benchmark) make them
//! at the start of `main` through the `radarloc-process` crate unless the user set them:
//! - `CANDLE_NUM_THREADS=1`: candle 0.11.1 runs element-wise ops of ≥ 64 Ki elements — among
//!   them the `zeros_like` and `add` its backprop does for every node's input gradients — on a
//!   pool of `CANDLE_NUM_THREADS − 1` threads that spin 25 000 iterations after each op, on the
//!   same cores as the rayon workers running these kernels; with the pool off those ops run on
//!   the calling thread.
//! - glibc keeps freed memory (fixed 32 MiB mmap threshold, 1 GiB trim threshold; skipped when
//!   `GLIBC_TUNABLES` / `MALLOC_*_THRESHOLD_` is set): by default it returned the multi-MB
//!   conv outputs and gradients to the kernel after each op, and every step page-faulted them
//!   in again (a batch-8 stride-2 conv's forward + backward: ≈ 6 300 page faults per call and
//!   20.6 ms on one thread, 11.7 ms with freed memory kept).
//!
//! Speed against spconv 2.3.8 (CPU) on the peers' scans: `benches/sparse_conv.rs`, figures in
//! the project's `BENCHMARKS.md`.
//!
//! # A `cuda` feature (not implemented: no GPU here)
//!
//! A GPU path would add a `cuda` cargo feature, off by default, that enables
//! `candle-core/cuda` and a `build.rs` compiling `kernels/*.cu` to PTX only under
//! `cfg(feature = "cuda")` (as candle's custom-op example does), so the CPU build never needs
//! nvcc. It would reuse the same structures: [`RuleBook`]'s flat `starts` / `inp` / `out`
//! arrays upload once per map (lazily, cached beside the CPU copy in the [`KernelMap`], keyed
//! by device) and each custom op gains `cuda_fwd`: per offset a gather kernel into a
//! contiguous buffer, a cuBLAS SGEMM with `W_k`, and a scatter-add kernel — race-free without
//! atomics because each offset's output rows are unique and the offsets run one after another
//! on a stream (or all offsets at once with atomics / a segmented reduction keyed by the same
//! output-sorted order). The weight gradient becomes one batched GEMM over offsets. Kernel-map
//! building would move to the GPU last (a GPU hash table over the same packed 64-bit keys);
//! until then the maps are built on the CPU and uploaded.

mod coords;
mod eltwise;
mod error;
mod hash;
mod kernel;
mod kmap;
mod nn;
mod ops;
mod tensor;

pub use coords::{quantize, CoordinateSet, Quantized, AXIS_MAX, AXIS_MIN, MAX_BATCH};
pub use error::{Result, SparseError};
pub use kmap::{KernelMap, RuleBook};
pub use nn::{
    broadcast_mul, gem_pool, global_avg_pool, global_max_pool, SparseBatchNorm, SparseConv3d,
    SparseConvTranspose3d,
};
pub use ops::{sparse_conv, sparse_conv_transpose};
pub use tensor::{add, relu, SparseTensor};
