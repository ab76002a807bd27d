//! Layers and companions: convolutions built from a `VarBuilder`, batch norm, pooling and the
//! per-sample broadcast multiply.

use crate::coords::CoordinateSet;
use crate::eltwise::{channel_stats, with_f32, BatchNormOp};
use crate::error::{Result, SparseError};
use crate::kmap::KernelMap;
use crate::ops::{sparse_conv, sparse_conv_detached, sparse_conv_transpose, ConvBnOp};
use crate::tensor::SparseTensor;
use candle_core::Var;
use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};
use candle_nn::{Init, VarBuilder};
use std::sync::Arc;

fn check_kernel_stride(op: &'static str, kernel: usize, stride: usize) -> Result<()> {
    if kernel == 0 || kernel > 15 {
        return Err(SparseError::BadConfig {
            op,
            field: "kernel",
            value: kernel,
            reason: "must be in 1..=15",
        });
    }
    if stride == 0 || stride > 1 << 16 {
        return Err(SparseError::BadConfig {
            op,
            field: "stride",
            value: stride,
            reason: "must be in 1..=65536",
        });
    }
    Ok(())
}

/// Kaiming-normal weight `(K³, C_in, C_out)` (fan-in `K³ · C_in`, gain √2) and zero bias.
fn conv_params(
    cin: usize,
    cout: usize,
    kernel: usize,
    bias: bool,
    vb: &VarBuilder,
) -> Result<(Tensor, Option<Tensor>)> {
    let kvol = kernel * kernel * kernel;
    let std = (2.0 / (kvol * cin).max(1) as f64).sqrt();
    let weight = vb.get_with_hints(
        (kvol, cin, cout),
        "weight",
        Init::Randn {
            mean: 0.0,
            stdev: std,
        },
    )?;
    let bias = if bias {
        Some(vb.get_with_hints(cout, "bias", Init::Const(0.0))?)
    } else {
        None
    };
    Ok((weight, bias))
}

fn add_bias(y: Tensor, bias: &Option<Tensor>) -> Result<Tensor> {
    Ok(match bias {
        Some(b) => y.broadcast_add(b)?,
        None => y,
    })
}

/// Sparse 3-D convolution (MinkowskiEngine `MinkowskiConvolution`): kernel 1 = 1×1×1,
/// stride 1 = submanifold (output coordinates = input coordinates), stride > 1 = strided
/// onto `input.coords().downsample(stride)`.
///
/// Offsets per axis are `k − (kernel − 1) / 2`, `k = 0..kernel` (centred for odd kernels,
/// `{0, 1}` for kernel 2): output `o` reads input `stride · o + offset`.
/// Parameters: `weight (kernel³, C_in, C_out)`, offset index `(kx · K + ky) · K + kz`, and
/// `bias (C_out)` when asked for.
#[derive(Debug, Clone)]
pub struct SparseConv3d {
    weight: Tensor,
    bias: Option<Tensor>,
    kernel: usize,
    stride: usize,
}

impl SparseConv3d {
    /// A conv `cin → cout` with `kernel³` offsets and stride `stride`.
    pub fn new(
        cin: usize,
        cout: usize,
        kernel: usize,
        stride: usize,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        check_kernel_stride("SparseConv3d", kernel, stride)?;
        let (weight, bias) = conv_params(cin, cout, kernel, bias, &vb)?;
        Ok(Self {
            weight,
            bias,
            kernel,
            stride,
        })
    }

    /// A conv from an existing weight `(kernel³, C_in, C_out)` and optional bias `(C_out)`.
    pub fn from_weights(
        weight: Tensor,
        bias: Option<Tensor>,
        kernel: usize,
        stride: usize,
    ) -> Result<Self> {
        check_kernel_stride("SparseConv3d", kernel, stride)?;
        let kvol = kernel * kernel * kernel;
        if weight.rank() != 3 || weight.dim(0)? != kvol {
            return Err(SparseError::Shape {
                op: "SparseConv3d::from_weights",
                what: "weight",
                got: weight.dims().to_vec(),
                expected: format!("({kvol}, C_in, C_out)"),
            });
        }
        Ok(Self {
            weight,
            bias,
            kernel,
            stride,
        })
    }

    /// The weight `(kernel³, C_in, C_out)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Applies the conv; the kernel map is taken from (or built into) the input coordinate
    /// set's cache.
    pub fn forward(&self, x: &SparseTensor) -> Result<SparseTensor> {
        let (out_coords, map) = self.output_and_map(x, "SparseConv3d::forward")?;
        let y = sparse_conv(x.feats(), &self.weight, &map)?;
        SparseTensor::new(out_coords, add_bias(y, &self.bias)?)
    }

    /// Checks the input's channels and returns the output coordinate set and the kernel map
    /// (from the input coordinate set's cache).
    fn output_and_map(
        &self,
        x: &SparseTensor,
        op: &'static str,
    ) -> Result<(Arc<CoordinateSet>, Arc<KernelMap>)> {
        let cin = self.weight.dim(1)?;
        if x.channels() != cin {
            return Err(SparseError::Shape {
                op,
                what: "input features",
                got: x.feats().dims().to_vec(),
                expected: format!("(N, {cin})"),
            });
        }
        let out_coords = x.coords().downsample(self.stride)?;
        let map = x
            .coords()
            .kernel_map(&out_coords, self.kernel, self.stride)?;
        Ok((out_coords, map))
    }

    /// `bn.forward_t(&self.forward(x)?, train)` as one autograd node (same values and
    /// gradients; the conv output gets no gradient tensor of its own in the graph). A conv with
    /// a bias, or a batch norm that would pass its input through (no channels, or empty in
    /// eval mode), takes the unfused path.
    pub fn forward_bn_t(
        &self,
        x: &SparseTensor,
        bn: &SparseBatchNorm,
        train: bool,
    ) -> Result<SparseTensor> {
        self.forward_bn(x, bn, train, false)
    }

    /// [`SparseConv3d::forward_bn_t`] followed by ReLU, in the same node.
    pub fn forward_bn_relu_t(
        &self,
        x: &SparseTensor,
        bn: &SparseBatchNorm,
        train: bool,
    ) -> Result<SparseTensor> {
        self.forward_bn(x, bn, train, true)
    }

    fn forward_bn(
        &self,
        x: &SparseTensor,
        bn: &SparseBatchNorm,
        train: bool,
        relu: bool,
    ) -> Result<SparseTensor> {
        let cout = self.weight.dim(2)?;
        let passes_through = cout == 0 || (x.is_empty() && !train);
        if self.bias.is_some() || passes_through || !x.feats().device().is_cpu() {
            return bn.apply(&self.forward(x)?, train, relu);
        }
        let (out_coords, map) = self.output_and_map(x, "SparseConv3d::forward_bn_t")?;
        if bn.weight.dim(0)? != cout {
            return Err(SparseError::Shape {
                op: "SparseConv3d::forward_bn_t",
                what: "batch-norm parameters",
                got: bn.weight.dims().to_vec(),
                expected: format!("({cout})"),
            });
        }
        let z = sparse_conv_detached(x.feats(), &self.weight, &map)?;
        let (mean, var) = bn.statistics(&z, train)?;
        let gb = Tensor::stack(&[&bn.weight, &bn.bias], 0)?;
        let op = ConvBnOp {
            map,
            z,
            mean,
            var,
            eps: bn.eps,
            train,
            relu,
        };
        let y = x
            .feats()
            .contiguous()?
            .apply_op3(&self.weight.contiguous()?, &gb, op)?;
        SparseTensor::new(out_coords, y)
    }
}

/// Transposed sparse convolution back onto a known finer coordinate set
/// (MinkowskiEngine `MinkowskiConvolutionTranspose` with given output coordinates): the
/// adjoint of [`SparseConv3d`] `target → input`, i.e. `y[f] += x[o] · W_k` for every fine
/// voxel `f = stride · o + offset_k`. Parameters as for [`SparseConv3d`].
#[derive(Debug, Clone)]
pub struct SparseConvTranspose3d {
    weight: Tensor,
    bias: Option<Tensor>,
    kernel: usize,
    stride: usize,
}

impl SparseConvTranspose3d {
    /// A transposed conv `cin → cout` with `kernel³` offsets and stride `stride`.
    pub fn new(
        cin: usize,
        cout: usize,
        kernel: usize,
        stride: usize,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        check_kernel_stride("SparseConvTranspose3d", kernel, stride)?;
        let (weight, bias) = conv_params(cin, cout, kernel, bias, &vb)?;
        Ok(Self {
            weight,
            bias,
            kernel,
            stride,
        })
    }

    /// The weight `(kernel³, C_in, C_out)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Applies the transposed conv onto `target`, whose tensor stride times the layer's stride
    /// must equal the input's tensor stride (e.g. the coordinates the input was downsampled
    /// from). The map is the target's strided map onto the input set, shared with the conv
    /// that made the input when `target.downsample(stride)` is the input's set.
    pub fn forward(&self, x: &SparseTensor, target: &Arc<CoordinateSet>) -> Result<SparseTensor> {
        let cin = self.weight.dim(1)?;
        if x.channels() != cin {
            return Err(SparseError::Shape {
                op: "SparseConvTranspose3d::forward",
                what: "input features",
                got: x.feats().dims().to_vec(),
                expected: format!("(N, {cin})"),
            });
        }
        if target.tensor_stride() as u64 * self.stride as u64 != x.tensor_stride() as u64
            || target.batch_size() != x.coords().batch_size()
        {
            return Err(SparseError::StrideMismatch {
                op: "SparseConvTranspose3d::forward",
                target: target.tensor_stride(),
                stride: self.stride,
                input: x.tensor_stride(),
            });
        }
        let map = target.kernel_map(x.coords(), self.kernel, self.stride)?;
        let y = sparse_conv_transpose(x.feats(), &self.weight, &map)?;
        SparseTensor::new(target.clone(), add_bias(y, &self.bias)?)
    }
}

/// Batch norm over the features of all voxels of the batch (MinkowskiEngine
/// `MinkowskiBatchNorm` = `BatchNorm1d` on the feature matrix): momentum 0.1, eps 1e-5,
/// affine. Parameters `weight`, `bias`; buffers `running_mean`, `running_var` (in the VarMap,
/// updated in place in training mode with the unbiased batch variance, as PyTorch does).
/// One fused custom op per call (optionally with the following ReLU), with its own backward.
#[derive(Debug, Clone)]
pub struct SparseBatchNorm {
    weight: Tensor,
    bias: Tensor,
    running_mean: Var,
    running_var: Var,
    eps: f32,
    momentum: f32,
}

impl SparseBatchNorm {
    /// Batch norm over `c` channels.
    pub fn new(c: usize, vb: VarBuilder) -> Result<Self> {
        let running_mean = vb.get_with_hints(c, "running_mean", Init::Const(0.0))?;
        let running_var = vb.get_with_hints(c, "running_var", Init::Const(1.0))?;
        Ok(Self {
            weight: vb.get_with_hints(c, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(c, "bias", Init::Const(0.0))?,
            running_mean: Var::from_tensor(&running_mean)?,
            running_var: Var::from_tensor(&running_var)?,
            eps: 1e-5,
            momentum: 0.1,
        })
    }

    /// Training mode (`train = true`) normalises with the batch statistics and updates the
    /// running ones (needs at least 2 voxels: typed error otherwise); eval mode uses the
    /// running statistics (any number of voxels, empty included).
    pub fn forward_t(&self, x: &SparseTensor, train: bool) -> Result<SparseTensor> {
        self.apply(x, train, false)
    }

    /// [`SparseBatchNorm::forward_t`] followed by ReLU, fused into one op.
    pub fn forward_relu_t(&self, x: &SparseTensor, train: bool) -> Result<SparseTensor> {
        self.apply(x, train, true)
    }

    /// The statistics to normalise the `(N, C)` matrix `z` with: the batch mean and biased
    /// variance in training (updating the running ones, PyTorch's momentum rule with the
    /// unbiased variance), the running ones in eval mode.
    fn statistics(&self, z: &Tensor, train: bool) -> Result<(Vec<f32>, Vec<f32>)> {
        let c = self.weight.dim(0)?;
        if train && z.dim(0)? < 2 {
            return Err(SparseError::TooFewVoxels {
                op: "SparseBatchNorm (train)",
                needed: 2,
                got: z.dim(0)?,
            });
        }
        Ok(if train {
            let (mean, var) = with_f32(z, |d| channel_stats(d, c))?;
            let n = z.dim(0)? as f32;
            let m = self.momentum;
            let rm = self.running_mean.as_tensor().to_vec1::<f32>()?;
            let rv = self.running_var.as_tensor().to_vec1::<f32>()?;
            let rm: Vec<f32> = rm
                .iter()
                .zip(&mean)
                .map(|(r, b)| (1.0 - m) * r + m * b)
                .collect();
            let rv: Vec<f32> = rv
                .iter()
                .zip(&var)
                .map(|(r, b)| (1.0 - m) * r + m * b * n / (n - 1.0))
                .collect();
            let dev = z.device();
            self.running_mean.set(&Tensor::from_vec(rm, c, dev)?)?;
            self.running_var.set(&Tensor::from_vec(rv, c, dev)?)?;
            (mean, var)
        } else {
            (
                self.running_mean.as_tensor().to_vec1::<f32>()?,
                self.running_var.as_tensor().to_vec1::<f32>()?,
            )
        })
    }

    pub(crate) fn apply(&self, x: &SparseTensor, train: bool, relu: bool) -> Result<SparseTensor> {
        let c = self.weight.dim(0)?;
        if x.channels() != c {
            return Err(SparseError::Shape {
                op: "SparseBatchNorm",
                what: "input features",
                got: x.feats().dims().to_vec(),
                expected: format!("(N, {c})"),
            });
        }
        if c == 0 || (x.is_empty() && !train) {
            return Ok(x.clone());
        }
        if train && x.len() < 2 {
            return Err(SparseError::TooFewVoxels {
                op: "SparseBatchNorm (train)",
                needed: 2,
                got: x.len(),
            });
        }
        let (mean, var) = self.statistics(x.feats(), train)?;
        let op = BatchNormOp {
            mean,
            var,
            eps: self.eps,
            train,
            relu,
        };
        let y = x
            .feats()
            .contiguous()?
            .apply_op3(&self.weight, &self.bias, op)?;
        x.with_feats(y)
    }
}

fn batch_tensor(x: &SparseTensor) -> Result<Tensor> {
    Ok(Tensor::from_slice(
        x.coords().batch_indices(),
        x.len(),
        x.feats().device(),
    )?)
}

fn check_samples(op: &'static str, x: &SparseTensor) -> Result<()> {
    let c = x.coords();
    match c.batch_counts().iter().position(|&n| n == 0) {
        Some(batch) => Err(SparseError::EmptySample {
            op,
            batch,
            batch_size: c.batch_size(),
        }),
        None => Ok(()),
    }
}

/// Per-sample mean of the features: `(B, C)`. Typed error if a sample has no voxels.
pub fn global_avg_pool(x: &SparseTensor) -> Result<Tensor> {
    check_samples("global_avg_pool", x)?;
    seg_mean(x, x.feats())
}

fn seg_mean(x: &SparseTensor, f: &Tensor) -> Result<Tensor> {
    let c = x.coords();
    let (b, ch) = (c.batch_size(), f.dim(1)?);
    let sums = Tensor::zeros((b, ch), f.dtype(), f.device())?.index_add(&batch_tensor(x)?, f, 0)?;
    let counts: Vec<f32> = c.batch_counts().iter().map(|&n| n as f32).collect();
    let counts = Tensor::from_vec(counts, (b, 1), f.device())?.to_dtype(f.dtype())?;
    Ok(sums.broadcast_div(&counts)?)
}

/// GeM pooling per sample: `(mean(max(x, eps)^p))^(1/p)`, `(B, C)`; `p` is a 1-element tensor
/// (learnable in MinkLoc). Typed error if a sample has no voxels.
pub fn gem_pool(x: &SparseTensor, p: &Tensor, eps: f64) -> Result<Tensor> {
    check_samples("gem_pool", x)?;
    let p = p.flatten_all()?;
    if p.dims() != [1] {
        return Err(SparseError::Shape {
            op: "gem_pool",
            what: "p",
            got: p.dims().to_vec(),
            expected: "one element".into(),
        });
    }
    let feats = x.feats();
    let floor = Tensor::new(eps, feats.device())?.to_dtype(feats.dtype())?;
    let f = feats.broadcast_maximum(&floor)?.broadcast_pow(&p)?;
    Ok(seg_mean(x, &f)?.broadcast_pow(&p.recip()?)?)
}

/// Per-sample maximum of the features: `(B, C)`; the gradient goes to the first row holding
/// the maximum. Typed error if a sample has no voxels.
pub fn global_max_pool(x: &SparseTensor) -> Result<Tensor> {
    check_samples("global_max_pool", x)?;
    let op = SegMax {
        coords: x.coords().clone(),
    };
    Ok(x.feats().contiguous()?.apply_op1(op)?)
}

/// `x[i, :] · s[batch(i), :]`: multiplies every voxel's features by its sample's row of
/// `per_sample (B, C)` (the channel attention of ECA). Differentiable in both.
pub fn broadcast_mul(x: &SparseTensor, per_sample: &Tensor) -> Result<SparseTensor> {
    let (b, c) = (x.coords().batch_size(), x.channels());
    if per_sample.dims() != [b, c] {
        return Err(SparseError::Shape {
            op: "broadcast_mul",
            what: "per-sample factors",
            got: per_sample.dims().to_vec(),
            expected: format!("({b}, {c})"),
        });
    }
    let rows = per_sample.index_select(&batch_tensor(x)?, 0)?;
    x.with_feats(x.feats().mul(&rows)?)
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(d) = s else {
        bail!("{op}: only f32 is supported")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&d[a..b]),
        None => bail!("{op}: operand must be contiguous"),
    }
}

/// Per-sample max and the row that holds it, `(B · C)` each.
fn seg_argmax(coords: &CoordinateSet, x: &[f32], c: usize) -> (Vec<f32>, Vec<usize>) {
    let b = coords.batch_size();
    let mut best = vec![f32::NEG_INFINITY; b * c];
    let mut arg = vec![usize::MAX; b * c];
    for (row, &bi) in coords.batch_indices().iter().enumerate() {
        let base = bi as usize * c;
        for ch in 0..c {
            let v = x[row * c + ch];
            if arg[base + ch] == usize::MAX || v > best[base + ch] {
                best[base + ch] = v;
                arg[base + ch] = row;
            }
        }
    }
    (best, arg)
}

struct SegMax {
    coords: Arc<CoordinateSet>,
}

impl CustomOp1 for SegMax {
    fn name(&self) -> &'static str {
        "sparse-global-max-pool"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let &[n, c] = l.dims() else {
            bail!("{}: expected (N, C), got {:?}", self.name(), l.dims())
        };
        if n != self.coords.len() {
            bail!("{}: {n} rows for {} voxels", self.name(), self.coords.len())
        }
        let x = f32_slice(s, l, self.name())?;
        let (best, _) = seg_argmax(&self.coords, x, c);
        Ok((
            CpuStorage::F32(best),
            Shape::from((self.coords.batch_size(), c)),
        ))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let g = grad.contiguous()?;
        Ok(Some(arg.apply_op2_no_bwd(
            &g,
            &SegMaxBwd {
                coords: self.coords.clone(),
            },
        )?))
    }
}

struct SegMaxBwd {
    coords: Arc<CoordinateSet>,
}

impl CustomOp2 for SegMaxBwd {
    fn name(&self) -> &'static str {
        "sparse-global-max-pool-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let &[n, c] = l1.dims() else {
            bail!("{}: expected (N, C), got {:?}", self.name(), l1.dims())
        };
        if l2.dims() != [self.coords.batch_size(), c] || n != self.coords.len() {
            bail!(
                "{}: shapes {:?} / {:?} do not match",
                self.name(),
                l1.dims(),
                l2.dims()
            )
        }
        let x = f32_slice(s1, l1, self.name())?;
        let g = f32_slice(s2, l2, self.name())?;
        let (_, arg) = seg_argmax(&self.coords, x, c);
        let mut dx = vec![0f32; n * c];
        for (j, &row) in arg.iter().enumerate() {
            if row != usize::MAX {
                dx[row * c + j % c] += g[j];
            }
        }
        Ok((CpuStorage::F32(dx), Shape::from((n, c))))
    }
}
