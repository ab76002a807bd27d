//! The VGG-16/NetVLAD radar baseline ("Kidnapped Radar", re-implemented as the RadarLoc
//! paper did): a VGG-16 convolutional trunk on single-channel polar images with circular
//! padding along azimuth, a NetVLAD layer and a linear projection.
//!
//! ```text
//! (B, 1, H, W) ─ 5 stages of 3 × 3 cylindrical convs [2, 2, 3, 3, 3] (64 … 512 channels),
//!                BN + ReLU after each, 2 × 2 max pooling after stages 1–4 (stride 16)
//!              ─ NetVLAD (64 clusters, 512-D local descriptors) → (B, 32 768)
//!              ─ linear projection → (B, 256), L2-normalised
//! ```
//!
//! The convolutions are this crate's [`CylConv2d`] (hand-written kernels or stock ops).
//! VGG-16 has no BatchNorm; trained from scratch on radar images (no ImageNet weights
//! for one channel) the trunk trains far better with it, so `batch_norm = true` (the
//! `vgg16_bn` layout) is the default and `false` gives the plain trunk with conv biases.
//!
//! Max pooling is a custom op ([`max_pool2x2`]): candle 0.11.1's `max_pool2d` backward
//! scales the gradient of each window maximum by `(#maxima) / 4` instead of `1 / #maxima`
//! and does not handle odd sizes.
//!
//! Parameter names: `vgg.stages.<s>.<j>.conv.weight` (+ `.bias` without BN,
//! `.bn.{weight,bias,running_mean,running_var}` with BN), `netvlad.{centroids,conv.weight,
//! conv.bias}`, `projection.{weight,bias}`.

use candle_core::backend::BackendStorage;
use candle_core::{
    bail, CpuStorage, CustomOp1, CustomOp2, DType, Layout, Module, ModuleT, Shape, Tensor,
    WithDType,
};
use candle_nn::{init, VarBuilder};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::netvlad::{l2_normalize, NetVlad};
use crate::{BatchNorm2d, ConvKernels, CylConv2d, RadarNetError, Result};

/// Convolutions per VGG-16 stage.
pub const VGG16_CONVS: [usize; 5] = [2, 2, 3, 3, 3];

/// VGG-16/NetVLAD configuration; defaults are the baseline as the paper describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Vgg16NetVladConfig {
    /// Input channels (1: one polar image).
    pub in_channels: usize,
    /// Output channels of the five stages (VGG-16: 64, 128, 256, 512, 512).
    pub channels: [usize; 5],
    /// BatchNorm after every convolution (`vgg16_bn`); `false`: conv bias + ReLU.
    pub batch_norm: bool,
    /// NetVLAD clusters.
    pub clusters: usize,
    /// L2-normalise the local descriptors before NetVLAD (as the NetVLAD paper).
    pub normalize_input: bool,
    /// Descriptor length after the linear projection.
    pub output_dim: usize,
    /// L2-normalise the projected descriptor.
    pub normalize_output: bool,
    /// Sharpness α of the centroid-derived initial assignment (`w = 2αc`, `b = −α‖c‖²`).
    pub assignment_alpha: f64,
    /// BatchNorm epsilon.
    pub bn_eps: f64,
    /// BatchNorm running-statistics momentum.
    pub bn_momentum: f64,
    /// Convolution implementation.
    pub kernels: ConvKernels,
}

impl Default for Vgg16NetVladConfig {
    fn default() -> Self {
        Self {
            in_channels: 1,
            channels: [64, 128, 256, 512, 512],
            batch_norm: true,
            clusters: 64,
            normalize_input: true,
            output_dim: 256,
            normalize_output: true,
            assignment_alpha: 10.0,
            bn_eps: 1e-5,
            bn_momentum: 0.1,
            kernels: ConvKernels::Custom,
        }
    }
}

impl Vgg16NetVladConfig {
    /// Checks the fields the network cannot be built without.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, reason: &str| {
            Err(RadarNetError::Config {
                field,
                reason: format!("(VGG-16/NetVLAD) {reason}"),
            })
        };
        if self.in_channels == 0 || self.channels.contains(&0) {
            return bad("channels", "channel counts must be positive");
        }
        if self.clusters == 0 {
            return bad("clusters", "must be at least 1");
        }
        if self.output_dim == 0 {
            return bad("output_dim", "must be at least 1");
        }
        if !(self.assignment_alpha.is_finite() && self.assignment_alpha > 0.0) {
            return bad("assignment_alpha", "must be a positive finite number");
        }
        if self.bn_eps.is_nan() || self.bn_eps <= 0.0 {
            return bad("bn_eps", "must be positive");
        }
        if !(0.0..=1.0).contains(&self.bn_momentum) {
            return bad("bn_momentum", "must lie in [0, 1]");
        }
        Ok(())
    }

    /// Total stride of the trunk (four 2 × 2 poolings): the smallest input side.
    pub fn min_size(&self) -> usize {
        16
    }

    /// Multiply-accumulates of one forward pass of the trunk for an `h × w` image (the
    /// convolutions; NetVLAD and the projection are small beside them).
    pub fn trunk_macs(&self, h: usize, w: usize) -> f64 {
        let (mut h, mut w, mut ci) = (h, w, self.in_channels);
        let mut macs = 0.0;
        for (s, (&co, &n)) in self.channels.iter().zip(VGG16_CONVS.iter()).enumerate() {
            for _ in 0..n {
                macs += (h * w * ci * co * 9) as f64;
                ci = co;
            }
            if s < 4 {
                h /= 2;
                w /= 2;
            }
        }
        macs
    }
}

// ---------------------------------------------------------------------------------------
// 2 × 2 max pooling (stride 2, floor: a trailing odd row / column is dropped).

fn contiguous<'a, T>(v: &'a [T], l: &Layout, name: &str) -> Result<&'a [T], candle_core::Error> {
    match l.contiguous_offsets() {
        Some((a, b)) => v.get(a..b).ok_or_else(|| {
            candle_core::Error::msg(format!("{name}: layout out of the storage's bounds"))
        }),
        None => bail!("{name}: input must be contiguous"),
    }
}

fn pool_dims(shape: &Shape, name: &str) -> candle_core::Result<(usize, usize, usize)> {
    let (b, c, h, w) = shape.dims4()?;
    if h < 2 || w < 2 {
        bail!("{name}: input {h} × {w} is smaller than the 2 × 2 window")
    }
    Ok((b * c, h, w))
}

/// Index (within the plane) of the first maximum of the window at output `(i, j)`.
fn window_argmax<T: WithDType>(p: &[T], w: usize, i: usize, j: usize) -> usize {
    let r0 = 2 * i * w + 2 * j;
    let mut best = r0;
    for idx in [r0 + 1, r0 + w, r0 + w + 1] {
        // `>`: the first maximum wins; NaN never replaces a number.
        if p[idx] > p[best] {
            best = idx;
        }
    }
    best
}

fn max_pool_fwd<T: WithDType>(x: &[T], planes: usize, h: usize, w: usize) -> Vec<T> {
    let (ho, wo) = (h / 2, w / 2);
    let mut y = vec![T::zero(); planes * ho * wo];
    y.par_chunks_mut(ho * wo)
        .zip(x.par_chunks(h * w))
        .for_each(|(yp, xp)| {
            for i in 0..ho {
                for j in 0..wo {
                    yp[i * wo + j] = xp[window_argmax(xp, w, i, j)];
                }
            }
        });
    y
}

fn max_pool_bwd<T: WithDType>(x: &[T], g: &[T], planes: usize, h: usize, w: usize) -> Vec<T> {
    let (ho, wo) = (h / 2, w / 2);
    let mut dx = vec![T::zero(); planes * h * w];
    dx.par_chunks_mut(h * w)
        .zip(x.par_chunks(h * w).zip(g.par_chunks(ho * wo)))
        .for_each(|(dp, (xp, gp))| {
            for i in 0..ho {
                for j in 0..wo {
                    dp[window_argmax(xp, w, i, j)] = gp[i * wo + j];
                }
            }
        });
    dx
}

struct MaxPool2x2;

impl CustomOp1 for MaxPool2x2 {
    fn name(&self) -> &'static str {
        "max-pool-2x2"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (planes, h, w) = pool_dims(l.shape(), self.name())?;
        let out = match s {
            CpuStorage::F32(v) => {
                CpuStorage::F32(max_pool_fwd(contiguous(v, l, self.name())?, planes, h, w))
            }
            CpuStorage::F64(v) => {
                CpuStorage::F64(max_pool_fwd(contiguous(v, l, self.name())?, planes, h, w))
            }
            other => bail!("{}: unsupported dtype {:?}", self.name(), other.dtype()),
        };
        let (b, c, _, _) = l.shape().dims4()?;
        Ok((out, Shape::from((b, c, h / 2, w / 2))))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(
            arg.apply_op2_no_bwd(&grad.contiguous()?, &MaxPool2x2Bwd)?,
        ))
    }
}

/// `(x, dy) → dx`: each window's gradient goes to its first maximum.
struct MaxPool2x2Bwd;

impl CustomOp2 for MaxPool2x2Bwd {
    fn name(&self) -> &'static str {
        "max-pool-2x2-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (planes, h, w) = pool_dims(l1.shape(), self.name())?;
        let (b, c, _, _) = l1.shape().dims4()?;
        if l2.shape().dims() != [b, c, h / 2, w / 2] {
            bail!(
                "{}: gradient {:?} does not match the input {:?}",
                self.name(),
                l2.shape(),
                l1.shape()
            )
        }
        let n = self.name();
        let out = match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(g)) => CpuStorage::F32(max_pool_bwd(
                contiguous(x, l1, n)?,
                contiguous(g, l2, n)?,
                planes,
                h,
                w,
            )),
            (CpuStorage::F64(x), CpuStorage::F64(g)) => CpuStorage::F64(max_pool_bwd(
                contiguous(x, l1, n)?,
                contiguous(g, l2, n)?,
                planes,
                h,
                w,
            )),
            (a, g) => bail!("{n}: unsupported dtypes {:?} / {:?}", a.dtype(), g.dtype()),
        };
        Ok((out, l1.shape().clone()))
    }
}

/// 2 × 2 max pooling with stride 2 of a `(B, C, H, W)` tensor (f32/f64, CPU), output
/// `(B, C, ⌊H/2⌋, ⌊W/2⌋)`; the backward sends each window's gradient to its first maximum.
pub fn max_pool2x2(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(MaxPool2x2)
}

// ---------------------------------------------------------------------------------------
// The network.

/// One 3 × 3 cylindrical convolution with BN + ReLU (or bias + ReLU).
#[derive(Debug, Clone)]
struct ConvUnit {
    conv: CylConv2d,
    bn: Option<BatchNorm2d>,
    bias: Option<Tensor>,
}

impl ConvUnit {
    fn new(ci: usize, co: usize, cfg: &Vgg16NetVladConfig, vb: &VarBuilder) -> Result<Self> {
        let conv = CylConv2d::new(ci, co, 3, 1, cfg.kernels, &vb.pp("conv"))?;
        let (bn, bias) = if cfg.batch_norm {
            let bn = BatchNorm2d::new(co, cfg.bn_eps, cfg.bn_momentum, cfg.kernels, &vb.pp("bn"))?;
            (Some(bn), None)
        } else {
            let vb = vb.pp("conv");
            let b = vb
                .get_with_hints(&[co], "bias", init::Init::Const(0.0))
                .map_err(|source| RadarNetError::Parameter {
                    name: format!("{}.bias", vb.prefix()),
                    source,
                })?;
            (None, Some(b))
        };
        Ok(Self { conv, bn, bias })
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        let y = self.conv.forward(x)?;
        match (&self.bn, &self.bias) {
            (Some(bn), _) => bn.forward_relu_t(&y, train, true),
            (None, Some(b)) => y.broadcast_add(&b.reshape((1, (), 1, 1))?)?.relu(),
            (None, None) => y.relu(),
        }
    }
}

/// The VGG-16 convolutional trunk: `(B, C, H, W)` → `(B, channels[4], ⌊H/16⌋, ⌊W/16⌋)`.
#[derive(Debug, Clone)]
pub struct Vgg16Trunk {
    stages: Vec<Vec<ConvUnit>>,
}

impl Vgg16Trunk {
    /// Parameters under `vb` (`stages.<s>.<j>.conv.weight`, ...).
    pub fn new(cfg: &Vgg16NetVladConfig, vb: &VarBuilder) -> Result<Self> {
        let mut stages = Vec::with_capacity(5);
        let mut ci = cfg.in_channels;
        for (s, (&co, &n)) in cfg.channels.iter().zip(VGG16_CONVS.iter()).enumerate() {
            let vs = vb.pp("stages").pp(s.to_string());
            let mut units = Vec::with_capacity(n);
            for j in 0..n {
                units.push(ConvUnit::new(ci, co, cfg, &vs.pp(j.to_string()))?);
                ci = co;
            }
            stages.push(units);
        }
        Ok(Self { stages })
    }

    /// Output of every stage (after its pooling, for stages 1–4).
    pub fn stages_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Vec<Tensor>> {
        let mut out = Vec::with_capacity(self.stages.len());
        let mut y = x.clone();
        let last = self.stages.len().saturating_sub(1);
        for (s, units) in self.stages.iter().enumerate() {
            for u in units {
                y = u.forward_t(&y, train)?;
            }
            if s < last {
                y = max_pool2x2(&y)?;
            }
            out.push(y.clone());
        }
        Ok(out)
    }
}

impl ModuleT for Vgg16Trunk {
    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        let mut s = self.stages_t(x, train)?;
        s.pop()
            .ok_or_else(|| candle_core::Error::msg("VGG-16 trunk without stages"))
    }
}

/// VGG-16/NetVLAD: trunk, NetVLAD, linear projection (the RadarLoc paper's learned
/// baseline).
#[derive(Debug, Clone)]
pub struct Vgg16NetVlad {
    cfg: Vgg16NetVladConfig,
    trunk: Vgg16Trunk,
    netvlad: NetVlad,
    proj_weight: Tensor,
    proj_bias: Tensor,
    dtype: DType,
}

impl Vgg16NetVlad {
    /// Builds the network from `vb` (a state dict, or fresh variables from a `VarMap`).
    pub fn new(cfg: &Vgg16NetVladConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let trunk = Vgg16Trunk::new(cfg, &vb.pp("vgg"))?;
        let d = cfg.channels[4];
        let netvlad = NetVlad::new(cfg.clusters, d, cfg.normalize_input, &vb.pp("netvlad"))?;
        let fan_in = netvlad.output_dim();
        let bound = 1.0 / (fan_in as f64).sqrt();
        let u = init::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let pv = vb.pp("projection");
        let get = |shape: &[usize], name: &str| {
            pv.get_with_hints(shape, name, u)
                .map_err(|source| RadarNetError::Parameter {
                    name: format!("{}.{name}", pv.prefix()),
                    source,
                })
        };
        let proj_weight = get(&[cfg.output_dim, fan_in], "weight")?;
        let proj_bias = get(&[cfg.output_dim], "bias")?;
        Ok(Self {
            cfg: cfg.clone(),
            trunk,
            netvlad,
            proj_weight,
            proj_bias,
            dtype: vb.dtype(),
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &Vgg16NetVladConfig {
        &self.cfg
    }

    /// Descriptor length.
    pub fn descriptor_dim(&self) -> usize {
        self.cfg.output_dim
    }

    /// The NetVLAD layer.
    pub fn netvlad(&self) -> &NetVlad {
        &self.netvlad
    }

    /// The trunk.
    pub fn trunk(&self) -> &Vgg16Trunk {
        &self.trunk
    }

    /// Checks that `x` is a `(B, C, H, W)` batch this network accepts (any `H, W ≥ 16`).
    pub fn check_input(&self, x: &Tensor) -> Result<()> {
        let bad = |reason: String| {
            Err(RadarNetError::Input {
                shape: x.dims().to_vec(),
                dtype: x.dtype(),
                reason,
            })
        };
        let &[b, c, h, w] = x.dims() else {
            return bad("expected a 4-D (batch, channel, range, azimuth) tensor".into());
        };
        if x.dtype() != self.dtype {
            return bad(format!("dtype must be the weights' dtype {:?}", self.dtype));
        }
        if b == 0 {
            return bad("empty batch".into());
        }
        if c != self.cfg.in_channels {
            return bad(format!("expected {} channel(s)", self.cfg.in_channels));
        }
        let m = self.cfg.min_size();
        if h < m || w < m {
            return bad(format!("height and width must be at least {m}"));
        }
        Ok(())
    }

    /// Descriptors `(B, output_dim)`; `train` selects BN batch statistics.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.check_input(x)?;
        let f = self.trunk.forward_t(x, train)?;
        let v = self.netvlad.forward(&f)?;
        let y = v
            .matmul(&self.proj_weight.t()?)?
            .broadcast_add(&self.proj_bias.unsqueeze(0)?)?;
        if self.cfg.normalize_output {
            Ok(l2_normalize(&y, 1)?)
        } else {
            Ok(y)
        }
    }
}

impl ModuleT for Vgg16NetVlad {
    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        Vgg16NetVlad::forward_t(self, x, train).map_err(candle_core::Error::wrap)
    }
}
