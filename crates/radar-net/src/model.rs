//! The RadarLoc network: cylindrical CNN feature extractor, FPN head, GeM pooling.
//!
//! Parameter names are the published PyTorch state-dict keys (`fe_net.conv0.1.weight`,
//! `fe_net.blocks.1.0.bn1.running_mean`, ..., `pooling.p`).

use crate::config::{ConvKernels, InferencePrecision, RadarLocConfig, RadarLocVariant};
use crate::kernels::{CylConvGeom, TConvGeom};
use crate::{kernels, stock, RadarNetError, Result};
use candle_core::{DType, Module, ModuleT, Tensor, Var};
use candle_nn::{init, VarBuilder};
use rayon::prelude::*;

fn param(vb: &VarBuilder, shape: &[usize], name: &str, hint: init::Init) -> Result<Tensor> {
    vb.get_with_hints(shape, name, hint)
        .map_err(|source| RadarNetError::Parameter {
            name: format!("{}.{name}", vb.prefix()),
            source,
        })
}

/// True for state-dict entries that are buffers, not trainable parameters
/// (BatchNorm running statistics): exclude them from an optimiser.
pub fn is_buffer(name: &str) -> bool {
    name.ends_with("running_mean")
        || name.ends_with("running_var")
        || name.ends_with("num_batches_tracked")
}

/// Convolution with circular padding along the width and zero padding along the height
/// (PyTorch: `Sequential(CylindricalPad(p), Conv2d(padding=(p, 0), bias=False))`).
#[derive(Debug, Clone)]
pub struct CylConv2d {
    weight: Tensor,
    stride: usize,
    pad: usize,
    kernels: ConvKernels,
}

impl CylConv2d {
    /// `weight` of shape `(co, ci, k, k)` under `vb`; padding `k / 2`, or `pad` if given.
    pub fn new(
        ci: usize,
        co: usize,
        k: usize,
        stride: usize,
        kernels: ConvKernels,
        vb: &VarBuilder,
    ) -> Result<Self> {
        let fan_out = (co * k * k) as f64;
        let hint = init::Init::Randn {
            mean: 0.0,
            stdev: (2.0 / fan_out).sqrt(),
        };
        let weight = param(vb, &[co, ci, k, k], "weight", hint)?;
        Ok(Self {
            weight,
            stride,
            pad: k / 2,
            kernels,
        })
    }

    /// The weight `(Co, Ci, k, k)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    fn geom(&self, x: &[usize]) -> candle_core::Result<CylConvGeom> {
        CylConvGeom::new(x, self.weight.dims(), self.stride, self.pad)
    }

    /// The convolution as a unit of a fused train-mode chain.
    fn spec(&self) -> candle_core::Result<kernels::ConvSpec> {
        let &[co, ci, k, _] = self.weight.dims() else {
            candle_core::bail!("CylConv2d: weight is not 4-D: {:?}", self.weight.dims())
        };
        if self.pad != k / 2 {
            candle_core::bail!(
                "CylConv2d: fused chains need padding k / 2, got {}",
                self.pad
            )
        }
        Ok(kernels::ConvSpec {
            ci,
            co,
            k,
            stride: self.stride,
        })
    }

    /// Inference forward of `x` (geometry `g`) into `out` with `epi`.
    fn infer_into<T: kernels::Elem>(
        &self,
        g: &CylConvGeom,
        x: &[T],
        out: &mut [T],
        epi: &kernels::Epilogue<'_, T>,
        precision: InferencePrecision,
    ) -> candle_core::Result<()> {
        let (ws, wl) = self.weight.storage_and_layout();
        let w = cpu_slice::<T>(&ws, wl)?;
        match precision {
            InferencePrecision::F32 => T::conv_fwd_into(g, x, w, out, epi),
            InferencePrecision::Bf16 => T::conv_fwd_into_bf16(g, x, w, out, epi),
        }
        Ok(())
    }
}

/// The contiguous CPU data of a tensor's storage.
fn cpu_slice<'a, T: candle_core::WithDType>(
    s: &'a candle_core::Storage,
    l: &candle_core::Layout,
) -> candle_core::Result<&'a [T]> {
    match s {
        candle_core::Storage::Cpu(c) => kernels::slice::<T>(c, l, "RadarLoc inference"),
        _ => candle_core::bail!("RadarLoc inference runs on CPU tensors only"),
    }
}

impl Module for CylConv2d {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self.kernels {
            ConvKernels::Custom => kernels::cyl_conv2d(x, &self.weight, self.stride, self.pad),
            ConvKernels::Stock => stock::cyl_conv2d(x, &self.weight, self.stride, self.pad),
        }
    }
}

/// 2-D batch normalisation with PyTorch semantics: train mode normalises with the batch
/// mean and biased variance over (B, H, W) and updates the running statistics with the
/// unbiased variance; eval mode uses the running statistics.
#[derive(Debug, Clone)]
pub struct BatchNorm2d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Var,
    running_var: Var,
    eps: f64,
    momentum: f64,
    kernels: ConvKernels,
}

impl BatchNorm2d {
    /// `weight`, `bias`, `running_mean`, `running_var` of length `c` under `vb`;
    /// `kernels` picks the fused op or stock candle ops.
    pub fn new(
        c: usize,
        eps: f64,
        momentum: f64,
        kernels: ConvKernels,
        vb: &VarBuilder,
    ) -> Result<Self> {
        let weight = param(vb, &[c], "weight", init::Init::Const(1.0))?;
        let bias = param(vb, &[c], "bias", init::Init::Const(0.0))?;
        let rm = param(vb, &[c], "running_mean", init::Init::Const(0.0))?;
        let rv = param(vb, &[c], "running_var", init::Init::Const(1.0))?;
        Ok(Self {
            weight,
            bias,
            running_mean: Var::from_tensor(&rm)?,
            running_var: Var::from_tensor(&rv)?,
            eps,
            momentum,
            kernels,
        })
    }

    fn update_running(&self, mean: &Tensor, var: &Tensor, n: f64) -> candle_core::Result<()> {
        let m = self.momentum;
        let rm = ((self.running_mean.as_tensor() * (1.0 - m))? + (mean.detach() * m)?)?;
        let rv =
            ((self.running_var.as_tensor() * (1.0 - m))? + (var.detach() * (m * n / (n - 1.0)))?)?;
        self.running_mean.set(&rm)?;
        self.running_var.set(&rv)
    }

    /// Batch norm followed by a ReLU when `relu` (fused in the custom kernels).
    pub fn forward_relu_t(
        &self,
        x: &Tensor,
        train: bool,
        relu: bool,
    ) -> candle_core::Result<Tensor> {
        let n = match x.dims() {
            &[b, _, h, w] => (b * h * w) as f64,
            d => candle_core::bail!("BatchNorm2d expects a (B, C, H, W) tensor, got {d:?}"),
        };
        if train && n < 2.0 {
            candle_core::bail!(
                "BatchNorm2d in train mode needs more than one value per channel, got {:?}",
                x.shape()
            )
        }
        match self.kernels {
            ConvKernels::Custom => {
                if train {
                    let (y, mean, var) =
                        kernels::batch_norm_train(x, &self.weight, &self.bias, self.eps, relu)?;
                    self.update_running(&mean, &var, n)?;
                    Ok(y)
                } else {
                    kernels::batch_norm_eval(
                        x,
                        &self.weight,
                        &self.bias,
                        self.running_mean.as_tensor(),
                        self.running_var.as_tensor(),
                        self.eps,
                        relu,
                    )
                }
            }
            ConvKernels::Stock => {
                let y = self.forward_stock(x, train, n)?;
                if relu {
                    y.relu()
                } else {
                    Ok(y)
                }
            }
        }
    }

    /// Running-statistics update from a fused chain's batch statistics.
    fn update_from(&self, s: &kernels::BnStats, like: &Tensor) -> candle_core::Result<()> {
        let (dev, dt) = (like.device(), self.running_mean.dtype());
        let mean = Tensor::from_slice(&s.mean, s.mean.len(), dev)?.to_dtype(dt)?;
        let var = Tensor::from_slice(&s.var, s.var.len(), dev)?.to_dtype(dt)?;
        self.update_running(&mean, &var, s.n as f64)
    }

    /// Eval-mode scale and shift per channel: `y = x · scale + shift`.
    fn folded<T: candle_core::WithDType>(&self) -> candle_core::Result<(Vec<T>, Vec<T>)> {
        let v = |t: &Tensor| t.to_dtype(DType::F64)?.to_vec1::<f64>();
        let (g, b) = (v(&self.weight)?, v(&self.bias)?);
        let (m, var) = (
            v(self.running_mean.as_tensor())?,
            v(self.running_var.as_tensor())?,
        );
        let scale: Vec<f64> = g
            .iter()
            .zip(&var)
            .map(|(g, v)| g / (v + self.eps).sqrt())
            .collect();
        let shift = b
            .iter()
            .zip(&m)
            .zip(&scale)
            .map(|((b, m), s)| T::from_f64(b - m * s))
            .collect();
        Ok((scale.into_iter().map(T::from_f64).collect(), shift))
    }

    /// Running mean (updated by every train-mode forward).
    pub fn running_mean(&self) -> &Tensor {
        self.running_mean.as_tensor()
    }

    /// Running (unbiased) variance.
    pub fn running_var(&self) -> &Tensor {
        self.running_var.as_tensor()
    }

    fn per_channel(t: &Tensor) -> candle_core::Result<Tensor> {
        t.reshape((1, (), 1, 1))
    }
}

impl BatchNorm2d {
    fn forward_stock(&self, x: &Tensor, train: bool, n: f64) -> candle_core::Result<Tensor> {
        let gamma = Self::per_channel(&self.weight)?;
        let beta = Self::per_channel(&self.bias)?;
        if train {
            let mean = x.mean_keepdim((0, 2, 3))?;
            let xc = x.broadcast_sub(&mean)?;
            let var = xc.sqr()?.mean_keepdim((0, 2, 3))?;
            self.update_running(&mean.flatten_all()?, &var.flatten_all()?, n)?;
            let inv = (var + self.eps)?.sqrt()?.recip()?;
            xc.broadcast_mul(&inv.broadcast_mul(&gamma)?)?
                .broadcast_add(&beta)
        } else {
            let inv = (self.running_var.as_tensor() + self.eps)?.sqrt()?.recip()?;
            let scale = (&self.weight * inv)?;
            let shift = (&self.bias - (self.running_mean.as_tensor() * &scale)?)?;
            x.broadcast_mul(&Self::per_channel(&scale)?)?
                .broadcast_add(&Self::per_channel(&shift)?)
        }
    }
}

impl ModuleT for BatchNorm2d {
    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        self.forward_relu_t(x, train, false)
    }
}

/// Efficient channel attention (ECA): `x · σ(conv1d_k(mean_{H,W}(x)))` over the channel axis.
#[derive(Debug, Clone)]
pub struct Eca {
    weight: Tensor,
    k: usize,
}

impl Eca {
    /// Kernel size from the channel count (γ = 2, b = 1), forced odd.
    pub fn kernel_size(c: usize) -> usize {
        let t = (((c as f64).log2() + 1.0) / 2.0).abs() as usize;
        if t % 2 == 1 {
            t
        } else {
            t + 1
        }
    }

    /// `conv.weight` of shape `(1, 1, k)` under `vb`.
    pub fn new(c: usize, vb: &VarBuilder) -> Result<Self> {
        let k = Self::kernel_size(c);
        let bound = 1.0 / (k as f64).sqrt();
        let weight = param(
            &vb.pp("conv"),
            &[1, 1, k],
            "weight",
            init::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        Ok(Self { weight, k })
    }
}

impl Module for Eca {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, c, _, _) = x.dims4()?;
        let y = x.mean((2, 3))?.reshape((b, 1, c))?;
        let y = y.conv1d(&self.weight, (self.k - 1) / 2, 1, 1, 1)?;
        let a = candle_nn::ops::sigmoid(&y)?.reshape((b, c, 1, 1))?;
        x.broadcast_mul(&a)
    }
}

/// ResNet BasicBlock with cylindrical 3 × 3 convolutions and a 1 × 1 strided downsample
/// branch: `relu(bn2(conv2(relu(bn1(conv1(x))))) [· eca] + bn_ds(conv_ds(x)))`.
#[derive(Debug, Clone)]
pub struct BasicBlock {
    conv1: CylConv2d,
    bn1: BatchNorm2d,
    conv2: CylConv2d,
    bn2: BatchNorm2d,
    ds_conv: CylConv2d,
    ds_bn: BatchNorm2d,
    eca: Option<Eca>,
}

impl BasicBlock {
    /// Parameters under `vb` (`conv1.1`, `bn1`, `conv2.1`, `bn2`, `downsample.{0,1}`, `eca.conv`).
    pub fn new(
        inplanes: usize,
        planes: usize,
        stride: usize,
        cfg: &RadarLocConfig,
        vb: &VarBuilder,
    ) -> Result<Self> {
        let (eps, m, kn) = (cfg.bn_eps, cfg.bn_momentum, cfg.kernels);
        Ok(Self {
            conv1: CylConv2d::new(inplanes, planes, 3, stride, kn, &vb.pp("conv1").pp("1"))?,
            bn1: BatchNorm2d::new(planes, eps, m, kn, &vb.pp("bn1"))?,
            conv2: CylConv2d::new(planes, planes, 3, 1, kn, &vb.pp("conv2").pp("1"))?,
            bn2: BatchNorm2d::new(planes, eps, m, kn, &vb.pp("bn2"))?,
            ds_conv: CylConv2d::new(
                inplanes,
                planes,
                1,
                stride,
                kn,
                &vb.pp("downsample").pp("0"),
            )?,
            ds_bn: BatchNorm2d::new(planes, eps, m, kn, &vb.pp("downsample").pp("1"))?,
            eca: match cfg.variant {
                RadarLocVariant::Published => None,
                RadarLocVariant::Paper => Some(Eca::new(planes, &vb.pp("eca"))?),
            },
        })
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        let y = self
            .bn1
            .forward_relu_t(&self.conv1.forward(x)?, train, true)?;
        let mut y = self.conv2.forward(&y)?.apply_t(&self.bn2, train)?;
        if let Some(eca) = &self.eca {
            y = eca.forward(&y)?;
        }
        let d = self.ds_conv.forward(x)?.apply_t(&self.ds_bn, train)?;
        match self.ds_bn.kernels {
            ConvKernels::Custom => kernels::add_relu_fused(&y, &d),
            ConvKernels::Stock => (y + d)?.relu(),
        }
    }
}

/// Generalised-mean pooling with a learnable exponent:
/// `desc = mean_{H,W}(max(x, eps)^p)^(1/p)`, flattened to `(B, C)`.
#[derive(Debug, Clone)]
pub struct Gem {
    p: Tensor,
    eps: f64,
}

impl Gem {
    /// `p` (shape `[1]`) under `vb`.
    pub fn new(p: f64, eps: f64, vb: &VarBuilder) -> Result<Self> {
        Ok(Self {
            p: param(vb, &[1], "p", init::Init::Const(p))?,
            eps,
        })
    }

    /// The exponent tensor.
    pub fn p(&self) -> &Tensor {
        &self.p
    }
}

impl Module for Gem {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let p = self.p.reshape((1, 1, 1, 1))?;
        let y = x.maximum(self.eps)?.broadcast_pow(&p)?.mean((2, 3))?;
        y.broadcast_pow(&self.p.reshape((1, 1))?.recip()?)
    }
}

/// Intermediate feature maps of one forward pass (for locating a mismatch).
#[derive(Debug, Clone)]
pub struct Stages {
    /// After conv0 + bn0 + ReLU.
    pub conv0: Tensor,
    /// Outputs of the four blocks.
    pub blocks: [Tensor; 4],
    /// FPN output (GeM input).
    pub fpn: Tensor,
}

/// The RadarLoc radar network (`RadarNet(FPNFeatureExtractor, GeM)` of the published code).
#[derive(Debug, Clone)]
pub struct RadarLoc {
    cfg: RadarLocConfig,
    conv0: CylConv2d,
    bn0: BatchNorm2d,
    blocks: Vec<BasicBlock>,
    lateral3: CylConv2d,
    lateral4: CylConv2d,
    tconv_weight: Tensor,
    tconv_bias: Tensor,
    pooling: Gem,
    dtype: DType,
}

impl RadarLoc {
    /// Builds the network from `vb` (weights loaded from a state dict, or fresh
    /// Kaiming-initialised variables from a `VarMap`).
    pub fn new(cfg: &RadarLocConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let fe = vb.pp("fe_net");
        let kn = cfg.kernels;
        let c0 = cfg.conv0_channels;
        let conv0 = CylConv2d::new(
            cfg.in_channels,
            c0,
            cfg.conv0_kernel,
            cfg.conv0_stride,
            kn,
            &fe.pp("conv0").pp("1"),
        )?;
        let bn0 = BatchNorm2d::new(c0, cfg.bn_eps, cfg.bn_momentum, kn, &fe.pp("bn0"))?;
        let mut blocks = Vec::with_capacity(4);
        let mut inplanes = c0;
        for (i, &planes) in cfg.planes.iter().enumerate() {
            let vb = fe.pp("blocks").pp((i + 1).to_string()).pp("0");
            blocks.push(BasicBlock::new(inplanes, planes, 2, cfg, &vb)?);
            inplanes = planes;
        }
        let f = cfg.fpn_channels;
        let lateral3 = CylConv2d::new(cfg.planes[2], f, 1, 1, kn, &fe.pp("conv1x1").pp("3"))?;
        let lateral4 = CylConv2d::new(cfg.planes[3], f, 1, 1, kn, &fe.pp("conv1x1").pp("4"))?;
        let tv = fe.pp("tconv").pp("4");
        // torch's fan_out for a ConvTranspose2d weight (in, out, k, k) is in·k·k
        let tconv_hint = init::Init::Randn {
            mean: 0.0,
            stdev: (2.0 / (f * 4) as f64).sqrt(),
        };
        let tconv_weight = param(&tv, &[f, f, 2, 2], "weight", tconv_hint)?;
        let tconv_bias = param(&tv, &[f], "bias", init::Init::Const(0.0))?;
        let pooling = Gem::new(cfg.gem_p, cfg.gem_eps, &vb.pp("pooling"))?;
        Ok(Self {
            cfg: cfg.clone(),
            conv0,
            bn0,
            blocks,
            lateral3,
            lateral4,
            tconv_weight,
            tconv_bias,
            pooling,
            dtype: vb.dtype(),
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &RadarLocConfig {
        &self.cfg
    }

    /// Descriptor length.
    pub fn descriptor_dim(&self) -> usize {
        self.cfg.fpn_channels
    }

    /// Checks that `x` is a `(B, C, H, W)` batch this network accepts.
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
        let m = self.cfg.size_multiple();
        if h == 0 || w == 0 || h % m != 0 || w % m != 0 {
            return bad(format!(
                "height and width must be positive multiples of {m}"
            ));
        }
        Ok(())
    }

    /// Feature maps of every stage.
    pub fn stages_t(&self, x: &Tensor, train: bool) -> Result<Stages> {
        self.check_input(x)?;
        let conv0 = self
            .bn0
            .forward_relu_t(&self.conv0.forward(x)?, train, true)?;
        let b1 = self.blocks[0].forward_t(&conv0, train)?;
        let b2 = self.blocks[1].forward_t(&b1, train)?;
        let b3 = self.blocks[2].forward_t(&b2, train)?;
        let b4 = self.blocks[3].forward_t(&b3, train)?;
        let z = self.lateral4.forward(&b4)?;
        let z = match self.cfg.kernels {
            ConvKernels::Custom => kernels::conv_transpose_k_eq_s(&z, &self.tconv_weight)?,
            ConvKernels::Stock => stock::conv_transpose_k_eq_s(&z, &self.tconv_weight)?,
        };
        let z = z.broadcast_add(&self.tconv_bias.reshape((1, (), 1, 1))?)?;
        let fpn = (z + self.lateral3.forward(&b3)?)?;
        Ok(Stages {
            conv0,
            blocks: [b1, b2, b3, b4],
            fpn,
        })
    }

    /// Descriptors `(B, fpn_channels)`; `train` selects batch statistics (and updates the
    /// running statistics) instead of the running statistics.
    ///
    /// In eval mode with the custom kernels (published variant, CPU) this runs the fused
    /// inference path ([`RadarLoc::forward_inference`]): the descriptors are then constants
    /// (no gradient flows back). [`RadarLoc::forward_graph_t`] keeps the autograd graph in
    /// eval mode too.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train && self.inference_supported(x) {
            return self.forward_inference(x);
        }
        if train && self.inference_supported(x) && self.blocks.len() == 4 {
            return self.forward_train_fused(x);
        }
        self.forward_graph_t(x, train)
    }

    /// Descriptors through candle ops with autograd (both modes), one op per layer.
    pub fn forward_graph_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let s = self.stages_t(x, train)?;
        Ok(self.pooling.forward(&s.fpn)?)
    }

    /// Train-mode descriptors with the trunk as two fused autograd nodes
    /// ([`kernels::train_chain`]: conv0 + blocks 1–3, then block 4), the FPN head's
    /// convolutions as custom ops with the bias and lateral add as one node
    /// ([`kernels::add_bias_add`]), GeM as one node ([`kernels::gem_pool`]). Same result, gradients and
    /// running-statistics update as `forward_graph_t(x, true)` up to rounding; taken by `forward_t(x, true)` for the
    /// published variant with the custom kernels on CPU (f32/f64).
    pub fn forward_train_fused(&self, x: &Tensor) -> Result<Tensor> {
        self.check_input(x)?;
        if !self.inference_supported(x) || self.blocks.len() != 4 {
            return Err(RadarNetError::Input {
                shape: x.dims().to_vec(),
                dtype: x.dtype(),
                reason: "the fused training path needs the custom kernels, the published variant with four blocks and a CPU f32/f64 tensor".into(),
            });
        }
        let &[b, _, h, w] = x.dims() else {
            unreachable!("check_input accepted a non-4-D tensor")
        };
        let m = self.cfg.size_multiple();
        if b * (h / m) * (w / m) < 2 {
            return Err(RadarNetError::Input {
                shape: x.dims().to_vec(),
                dtype: x.dtype(),
                reason: "train mode needs more than one value per channel in the last block (a larger batch or image)".into(),
            });
        }
        let b3 = self.chain(x, true, &self.blocks[..3])?;
        let b4 = self.chain(&b3, false, &self.blocks[3..])?;
        let z = self.lateral4.forward(&b4)?;
        let z = kernels::conv_transpose_k_eq_s(&z, &self.tconv_weight)?;
        let fpn = kernels::add_bias_add(&z, &self.tconv_bias, &self.lateral3.forward(&b3)?)?;
        Ok(kernels::gem_pool(&fpn, &self.pooling.p, self.pooling.eps)?)
    }

    /// One fused train-mode node: the stem (when `stem`) and `blocks`, with the
    /// running-statistics update of their BatchNorms.
    fn chain(&self, x: &Tensor, stem: bool, blocks: &[BasicBlock]) -> candle_core::Result<Tensor> {
        let mut units = Vec::new();
        let mut parts = Vec::new();
        let mut bns = Vec::new();
        let conv_bn = |c: &CylConv2d, bn: &'_ BatchNorm2d, parts: &mut Vec<Tensor>| {
            parts.extend([c.weight.flatten_all()?, bn.weight.clone(), bn.bias.clone()]);
            c.spec()
        };
        if stem {
            units.push(kernels::Unit::Stem(conv_bn(
                &self.conv0,
                &self.bn0,
                &mut parts,
            )?));
            bns.push(&self.bn0);
        }
        for blk in blocks {
            let conv1 = conv_bn(&blk.conv1, &blk.bn1, &mut parts)?;
            let conv2 = conv_bn(&blk.conv2, &blk.bn2, &mut parts)?;
            let ds = conv_bn(&blk.ds_conv, &blk.ds_bn, &mut parts)?;
            units.push(kernels::Unit::Block { conv1, conv2, ds });
            bns.extend([&blk.bn1, &blk.bn2, &blk.ds_bn]);
        }
        let pack = Tensor::cat(&parts, 0)?;
        let eps = self.bn0.eps;
        let (y, stats) = kernels::train_chain(x, &pack, &units, eps)?;
        if stats.len() != bns.len() {
            candle_core::bail!(
                "train chain returned {} BatchNorm statistics for {} layers",
                stats.len(),
                bns.len()
            )
        }
        for (bn, s) in bns.iter().zip(&stats) {
            bn.update_from(s, x)?;
        }
        Ok(y)
    }

    fn inference_supported(&self, x: &Tensor) -> bool {
        self.cfg.kernels == ConvKernels::Custom
            && self.cfg.variant == RadarLocVariant::Published
            && x.device().is_cpu()
            && matches!(self.dtype, DType::F32 | DType::F64)
    }

    /// Eval-mode descriptors without an autograd graph: every BatchNorm folded into its
    /// convolution's epilogue (with the ReLU and the residual add), activations in reused
    /// per-thread buffers. Same result as `forward_graph_t(x, false)` up to rounding.
    pub fn forward_inference(&self, x: &Tensor) -> Result<Tensor> {
        self.check_input(x)?;
        if !self.inference_supported(x) {
            return Err(RadarNetError::Input {
                shape: x.dims().to_vec(),
                dtype: x.dtype(),
                reason: "the inference path needs the custom kernels, the published variant and a CPU f32/f64 tensor".into(),
            });
        }
        let d = match self.dtype {
            DType::F64 => self.infer::<f64>(x)?,
            _ => self.infer::<f32>(x)?,
        };
        Ok(d)
    }

    fn infer<T: kernels::Elem>(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        use kernels::{Epilogue, Scratch};
        let precision = self.cfg.inference_precision;
        let x = x.contiguous()?;
        let (xs, xl) = x.storage_and_layout();
        let xv = cpu_slice::<T>(&xs, xl)?;
        let dims = x.dims4()?;
        let b = dims.0;
        let mut cur: Scratch<T>;
        // conv0 + bn0 + relu
        let (a0, s0) = self.bn0.folded::<T>()?;
        let g0 = self.conv0.geom(&[dims.0, dims.1, dims.2, dims.3])?;
        cur = Scratch::take(g0.b * g0.co * g0.npix());
        let epi0 = Epilogue {
            affine: Some((&a0[..], &s0[..])),
            residual: None,
            relu: true,
        };
        self.conv0.infer_into(&g0, xv, &mut cur, &epi0, precision)?;
        drop(xs);
        let mut cdims = [b, g0.co, g0.ho, g0.wo];
        // level 3 = the output of the third block = the input of the fourth
        let mut level3: Option<(Scratch<T>, [usize; 4])> = None;
        let last = self.blocks.len().saturating_sub(1);
        for (i, blk) in self.blocks.iter().enumerate() {
            let gd = blk.ds_conv.geom(&cdims)?;
            let g1 = blk.conv1.geom(&cdims)?;
            let odims = [b, g1.co, g1.ho, g1.wo];
            let g2 = blk.conv2.geom(&odims)?;
            let (ad, sd) = blk.ds_bn.folded::<T>()?;
            let (a1, s1) = blk.bn1.folded::<T>()?;
            let (a2, s2) = blk.bn2.folded::<T>()?;
            let n = gd.b * gd.co * gd.npix();
            let mut dsb = Scratch::take(n);
            let epi = Epilogue {
                affine: Some((&ad[..], &sd[..])),
                residual: None,
                relu: false,
            };
            blk.ds_conv
                .infer_into(&gd, &cur, &mut dsb, &epi, precision)?;
            let mut t1 = Scratch::take(n);
            let epi = Epilogue {
                affine: Some((&a1[..], &s1[..])),
                residual: None,
                relu: true,
            };
            blk.conv1.infer_into(&g1, &cur, &mut t1, &epi, precision)?;
            let input = std::mem::replace(&mut cur, Scratch::take(n));
            let epi = Epilogue {
                affine: Some((&a2[..], &s2[..])),
                residual: Some(&dsb[..]),
                relu: true,
            };
            blk.conv2.infer_into(&g2, &t1, &mut cur, &epi, precision)?;
            drop((t1, dsb));
            if i == last {
                level3 = Some((input, cdims));
            }
            cdims = odims;
        }
        let Some((l3, d3)) = level3 else {
            candle_core::bail!("RadarLoc inference: the network has no blocks")
        };
        // FPN: lateral4(b4) -> tconv + bias, + lateral3(b3)
        let g4 = self.lateral4.geom(&cdims)?;
        let mut z4 = Scratch::take(g4.b * g4.co * g4.npix());
        self.lateral4
            .infer_into(&g4, &cur, &mut z4, &Epilogue::none(), precision)?;
        drop(cur);
        let tg = TConvGeom::new(&[b, g4.co, g4.ho, g4.wo], self.tconv_weight.dims())?;
        let (uh, uw) = (g4.ho * tg.s, g4.wo * tg.s);
        let mut up = Scratch::take(b * tg.co * uh * uw);
        {
            let (ws, wl) = self.tconv_weight.storage_and_layout();
            let bias = self.tconv_bias.to_dtype(DType::F64)?.to_vec1::<f64>()?;
            let bias: Vec<T> = bias.into_iter().map(T::from_f64).collect();
            kernels::tconv_fwd_into(&tg, &z4, cpu_slice::<T>(&ws, wl)?, &bias, &mut up);
        }
        drop(z4);
        let g3 = self.lateral3.geom(&d3)?;
        if [g3.co, g3.ho, g3.wo] != [tg.co, uh, uw] {
            candle_core::bail!(
                "RadarLoc inference: FPN levels do not line up ({:?} vs {:?})",
                [g3.co, g3.ho, g3.wo],
                [tg.co, uh, uw]
            )
        }
        let mut fpn = Scratch::take(b * g3.co * g3.npix());
        let epi = Epilogue {
            affine: None,
            residual: Some(&up[..]),
            relu: false,
        };
        self.lateral3
            .infer_into(&g3, &l3, &mut fpn, &epi, precision)?;
        drop((l3, up));
        // GeM
        let p = self
            .pooling
            .p
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let Some(&p) = p.first() else {
            candle_core::bail!("RadarLoc inference: empty GeM exponent")
        };
        let npix = g3.npix();
        let eps = self.pooling.eps;
        let gem =
            |plane: &[T]| T::from_f64((T::pow_sum(plane, p, eps) / npix as f64).powf(1.0 / p));
        let desc: Vec<T> = if rayon::current_num_threads() > 1 {
            fpn.par_chunks(npix).map(gem).collect()
        } else {
            fpn.chunks(npix).map(gem).collect()
        };
        Tensor::from_vec(desc, (b, g3.co), x.device())
    }

    /// Every BatchNorm layer with its state-dict prefix (for checking running statistics).
    pub fn batch_norms(&self) -> Vec<(String, &BatchNorm2d)> {
        let mut v = vec![("fe_net.bn0".to_string(), &self.bn0)];
        for (i, b) in self.blocks.iter().enumerate() {
            let p = format!("fe_net.blocks.{}.0", i + 1);
            v.push((format!("{p}.bn1"), &b.bn1));
            v.push((format!("{p}.bn2"), &b.bn2));
            v.push((format!("{p}.downsample.1"), &b.ds_bn));
        }
        v
    }

    /// GeM pooling.
    pub fn pooling(&self) -> &Gem {
        &self.pooling
    }
}

impl ModuleT for RadarLoc {
    fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<Tensor> {
        RadarLoc::forward_t(self, x, train).map_err(candle_core::Error::wrap)
    }
}
