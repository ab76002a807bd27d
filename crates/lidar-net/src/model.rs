//! The MinkLoc network (RadarLoc's LiDAR branch, after MinkLoc3Dv2's `MinkFPN` + GeM):
//!
//! ```text
//! conv0 5×5×5, 1 → 32, BN, ReLU                                   (stride 1)
//! level l = 1..7: conv 2×2×2 stride 2 (inplanes → inplanes), BN, ReLU,
//!                 ECA basic block (inplanes → planes[l]: 3×3×3 conv, BN, ReLU,
//!                 3×3×3 conv, BN, ECA, + residual (1×1×1 conv + BN when the width
//!                 changes), ReLU)                                  (stride 2^l)
//! top-down: x = 1×1×1(level 7 → 256);
//!           for l = 6, 5: x = tconv 2×2×2 stride 2(x) onto level l + 1×1×1(level l → 256)
//! GeM (p = 3 learnable, eps 1e-6) per cloud → (B, 256)
//! ```
//!
//! Planes 32, 64, 64, 128, 128, 128, 128; convolutions have no bias (MinkowskiEngine's
//! default). Parameter names follow the PyTorch state dict of MinkLoc3Dv2
//! (`backbone.conv0.kernel`, `backbone.bn0.bn.weight`, `backbone.blocks.3.0.eca.conv.weight`,
//! `pooling.pooling.p`, ...), with the sparse crate's `weight` for the transposed convs.
//! Batch norms hold buffers (`running_mean`, `running_var`: [`is_buffer`]); train mode
//! uses batch statistics, eval mode the running ones.

use std::sync::Arc;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{Init, VarBuilder};
use radarloc_sparse::{
    broadcast_mul, gem_pool, global_avg_pool, CoordinateSet, SparseBatchNorm, SparseConv3d,
    SparseConvTranspose3d, SparseTensor,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::{LidarNetError, Result};
use crate::preprocess::VoxelCloud;

/// Network shape (paper defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MinkLocConfig {
    /// Output planes of the ECA basic block of each level (one level per entry).
    pub planes: Vec<usize>,
    /// Channels of conv0.
    pub conv0_planes: usize,
    /// Kernel of conv0.
    pub conv0_kernel: usize,
    /// Top-down steps: the head starts at the last level and goes up this many levels
    /// (2: levels 7 → 6 → 5).
    pub top_down: usize,
    /// Channels of the head and of the descriptor.
    pub output_dim: usize,
    /// Initial GeM exponent (learnable).
    pub gem_p: f64,
    /// GeM clamp.
    pub gem_eps: f64,
    /// ECA channel attention in the blocks.
    pub eca: bool,
    /// Half-turn pooling (not in the paper; off by default): every cloud is described
    /// together with its copy turned by 180° about z (sector index + n / 2 modulo the n
    /// sectors of a circular polar quantisation; [`MinkLocBatch::with_half_turns`]), and
    /// the descriptor is the generalised mean, with GeM's learnable p, of the two GeM
    /// descriptors. A cloud and its half-turned copy then have exactly the same descriptor,
    /// whatever the weights: a place revisited in the opposite direction looks the same.
    /// Doubles the network's work per cloud.
    pub half_turn_pooling: bool,
}

impl Default for MinkLocConfig {
    fn default() -> Self {
        MinkLocConfig {
            planes: vec![32, 64, 64, 128, 128, 128, 128],
            conv0_planes: 32,
            conv0_kernel: 5,
            top_down: 2,
            output_dim: 256,
            gem_p: 3.0,
            gem_eps: 1e-6,
            eca: true,
            half_turn_pooling: false,
        }
    }
}

impl MinkLocConfig {
    /// Checks the shape.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |field, reason: String| Err(LidarNetError::config("MinkLocConfig", field, reason));
        if self.planes.is_empty() || self.planes.contains(&0) {
            return bad(
                "planes",
                format!("{:?}: at least one level, none of width 0", self.planes),
            );
        }
        if self.planes.len() > 12 {
            return bad("planes", "at most 12 levels".into());
        }
        if self.top_down >= self.planes.len() {
            return bad(
                "top_down",
                format!(
                    "{} must be below the number of levels ({})",
                    self.top_down,
                    self.planes.len()
                ),
            );
        }
        if self.conv0_planes == 0 || self.output_dim == 0 {
            return bad("conv0_planes/output_dim", "must be positive".into());
        }
        if self.conv0_kernel == 0 || self.conv0_kernel > 15 {
            return bad(
                "conv0_kernel",
                format!("{} must be in 1..=15", self.conv0_kernel),
            );
        }
        if !self.gem_p.is_finite()
            || self.gem_p <= 0.0
            || self.gem_eps.is_nan()
            || self.gem_eps <= 0.0
        {
            return bad("gem_p/gem_eps", "must be positive".into());
        }
        Ok(())
    }

    /// Total stride of the descriptor's level (2^(levels − top_down)).
    pub fn head_stride(&self) -> usize {
        1 << (self.planes.len() - self.top_down)
    }
}

/// Whether a variable is a buffer (not updated by the optimiser).
pub fn is_buffer(name: &str) -> bool {
    name.ends_with("running_mean") || name.ends_with("running_var")
}

/// A MinkowskiEngine-style conv with its weight named `kernel`, no bias.
fn conv(
    cin: usize,
    cout: usize,
    kernel: usize,
    stride: usize,
    vb: &VarBuilder,
) -> Result<SparseConv3d> {
    let kvol = kernel * kernel * kernel;
    let std = (2.0 / (kvol * cout) as f64).sqrt();
    let w = vb.get_with_hints(
        (kvol, cin, cout),
        "kernel",
        Init::Randn {
            mean: 0.0,
            stdev: std,
        },
    )?;
    Ok(SparseConv3d::from_weights(w, None, kernel, stride)?)
}

fn bn(c: usize, vb: VarBuilder) -> Result<SparseBatchNorm> {
    Ok(SparseBatchNorm::new(c, vb.pp("bn"))?)
}

/// ECA (efficient channel attention): sigmoid(conv1d_k(avg pool)) per cloud and channel.
#[derive(Debug, Clone)]
pub struct Eca {
    weight: Tensor,
    k: usize,
}

impl Eca {
    /// Kernel size of ECA for `channels` (γ 2, b 1): the odd number nearest above
    /// `|log2(C) + 1| / 2`.
    pub fn kernel_size(channels: usize) -> usize {
        let t = (((channels as f64).log2() + 1.0) / 2.0).abs() as usize;
        if t % 2 == 1 {
            t
        } else {
            t + 1
        }
    }

    fn new(channels: usize, vb: VarBuilder) -> Result<Self> {
        let k = Self::kernel_size(channels);
        let b = 1.0 / (k as f64).sqrt();
        let weight = vb.get_with_hints((1, 1, k), "weight", Init::Uniform { lo: -b, up: b })?;
        Ok(Eca { weight, k })
    }

    fn forward(&self, x: &SparseTensor) -> Result<SparseTensor> {
        // The pooling's index_add needs contiguous features (train-mode BN output is not).
        let y = global_avg_pool(&x.with_feats(x.feats().contiguous()?)?)?; // (B, C)
        let y = y
            .unsqueeze(1)?
            .conv1d(&self.weight, (self.k - 1) / 2, 1, 1, 1)?
            .squeeze(1)?;
        let y = candle_nn::ops::sigmoid(&y)?;
        Ok(broadcast_mul(x, &y)?)
    }
}

/// A basic residual block (two 3×3×3 submanifold convs) with optional ECA.
#[derive(Debug, Clone)]
pub struct BasicBlock {
    conv1: SparseConv3d,
    norm1: SparseBatchNorm,
    conv2: SparseConv3d,
    norm2: SparseBatchNorm,
    eca: Option<Eca>,
    downsample: Option<(SparseConv3d, SparseBatchNorm)>,
}

impl BasicBlock {
    fn new(cin: usize, cout: usize, eca: bool, vb: VarBuilder) -> Result<Self> {
        let downsample = if cin != cout {
            let d = vb.pp("downsample");
            Some((conv(cin, cout, 1, 1, &d.pp("0"))?, bn(cout, d.pp("1"))?))
        } else {
            None
        };
        Ok(BasicBlock {
            conv1: conv(cin, cout, 3, 1, &vb.pp("conv1"))?,
            norm1: bn(cout, vb.pp("norm1"))?,
            conv2: conv(cout, cout, 3, 1, &vb.pp("conv2"))?,
            norm2: bn(cout, vb.pp("norm2"))?,
            eca: if eca {
                Some(Eca::new(cout, vb.pp("eca").pp("conv"))?)
            } else {
                None
            },
            downsample,
        })
    }

    fn forward_t(&self, x: &SparseTensor, train: bool) -> Result<SparseTensor> {
        // conv + batch norm (+ ReLU) pairs are single fused autograd nodes
        let out = self.conv1.forward_bn_relu_t(x, &self.norm1, train)?;
        let mut out = self.conv2.forward_bn_t(&out, &self.norm2, train)?;
        if let Some(eca) = &self.eca {
            out = eca.forward(&out)?;
        }
        let residual = match &self.downsample {
            Some((c, n)) => c.forward_bn_t(x, n, train)?,
            None => x.clone(),
        };
        Ok(out.add_relu(&residual)?)
    }
}

/// A batch of quantised clouds on one shared coordinate set (sample `b` = cloud `b`; with
/// half turns, sample `B + b` = cloud `b` turned by 180°).
#[derive(Debug, Clone)]
pub struct MinkLocBatch {
    coords: Arc<CoordinateSet>,
    half_turned: bool,
}

impl MinkLocBatch {
    /// Builds the batch; errors on an empty batch, an empty cloud or clouds of different
    /// sector periods. Clouds of a circular polar quantisation ([`VoxelCloud::x_period`])
    /// give a coordinate set whose sector axis wraps around in every convolution.
    pub fn new(clouds: &[VoxelCloud]) -> Result<Self> {
        let period = Self::common_period(clouds)?;
        let samples: Vec<&[[i32; 3]]> = clouds.iter().map(|c| c.coords.as_slice()).collect();
        let coords = match period {
            Some(n) => CoordinateSet::from_samples_periodic_x(&samples, n)?,
            None => CoordinateSet::from_samples(&samples)?,
        };
        Ok(MinkLocBatch {
            coords,
            half_turned: false,
        })
    }

    /// The batch of `clouds` followed by their copies turned by 180° about z (the input of
    /// [`MinkLocConfig::half_turn_pooling`]): every cloud needs a circular polar quantisation
    /// with an even number `n` of sectors, and its copy has sector `(s + n / 2) mod n` for
    /// sector `s`. Errors as [`MinkLocBatch::new`], and on a cloud without such sectors.
    pub fn with_half_turns(clouds: &[VoxelCloud]) -> Result<Self> {
        let period = Self::common_period(clouds)?;
        let Some(n) = period.filter(|n| n % 2 == 0) else {
            return Err(LidarNetError::Batch(format!(
                "half turns need clouds of a circular polar quantisation with an even number of \
                 sectors (sector period {period:?})"
            )));
        };
        let h = (n / 2) as i32;
        let turned: Vec<Vec<[i32; 3]>> = clouds
            .iter()
            .map(|c| {
                c.coords
                    .iter()
                    .map(|v| [(v[0] + h).rem_euclid(n as i32), v[1], v[2]])
                    .collect()
            })
            .collect();
        let mut samples: Vec<&[[i32; 3]]> = clouds.iter().map(|c| c.coords.as_slice()).collect();
        samples.extend(turned.iter().map(Vec::as_slice));
        Ok(MinkLocBatch {
            coords: CoordinateSet::from_samples_periodic_x(&samples, n)?,
            half_turned: true,
        })
    }

    /// The batch a network with or without [`MinkLocConfig::half_turn_pooling`] reads:
    /// [`MinkLocBatch::with_half_turns`] or [`MinkLocBatch::new`].
    pub fn for_pooling(clouds: &[VoxelCloud], half_turn_pooling: bool) -> Result<Self> {
        if half_turn_pooling {
            Self::with_half_turns(clouds)
        } else {
            Self::new(clouds)
        }
    }

    /// The clouds' common sector period; errors on no cloud, an empty cloud or mixed periods.
    fn common_period(clouds: &[VoxelCloud]) -> Result<Option<u32>> {
        if clouds.is_empty() {
            return Err(LidarNetError::Batch("no cloud".into()));
        }
        if let Some(i) = clouds.iter().position(VoxelCloud::is_empty) {
            return Err(LidarNetError::Batch(format!("cloud {i} has no voxel")));
        }
        let period = clouds[0].x_period;
        if let Some(i) = clouds.iter().position(|c| c.x_period != period) {
            return Err(LidarNetError::Batch(format!(
                "cloud {i} has sector period {:?}, cloud 0 {period:?}",
                clouds[i].x_period
            )));
        }
        Ok(period)
    }

    /// Whether the batch also holds the half-turned copies ([`MinkLocBatch::with_half_turns`]).
    pub fn half_turned(&self) -> bool {
        self.half_turned
    }

    /// Clouds in the batch (half-turned copies not counted).
    pub fn len(&self) -> usize {
        if self.half_turned {
            self.coords.batch_size() / 2
        } else {
            self.coords.batch_size()
        }
    }

    /// Whether the batch holds no cloud (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Voxels over all clouds (and their half-turned copies).
    pub fn voxels(&self) -> usize {
        self.coords.len()
    }

    /// The coordinate set.
    pub fn coords(&self) -> &Arc<CoordinateSet> {
        &self.coords
    }
}

/// The MinkLoc network.
#[derive(Debug, Clone)]
pub struct MinkLoc {
    conv0: SparseConv3d,
    bn0: SparseBatchNorm,
    levels: Vec<(SparseConv3d, SparseBatchNorm, BasicBlock)>,
    lateral: Vec<SparseConv3d>,
    tconvs: Vec<SparseConvTranspose3d>,
    gem_p: Tensor,
    gem_eps: f64,
    output_dim: usize,
    half_turn_pooling: bool,
}

impl MinkLoc {
    /// Builds the network; parameters are created in (or loaded from) `vb`.
    pub fn new(cfg: &MinkLocConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let bb = vb.pp("backbone");
        let mut inplanes = cfg.conv0_planes;
        let conv0 = conv(1, inplanes, cfg.conv0_kernel, 1, &bb.pp("conv0"))?;
        let bn0 = bn(inplanes, bb.pp("bn0"))?;
        let mut levels = Vec::new();
        for (i, &p) in cfg.planes.iter().enumerate() {
            let c = conv(inplanes, inplanes, 2, 2, &bb.pp("convs").pp(i))?;
            let n = bn(inplanes, bb.pp("bn").pp(i))?;
            let b = BasicBlock::new(inplanes, p, cfg.eca, bb.pp("blocks").pp(i).pp("0"))?;
            levels.push((c, n, b));
            inplanes = p;
        }
        let nl = cfg.planes.len();
        let mut lateral = Vec::new();
        let mut tconvs = Vec::new();
        for i in 0..=cfg.top_down {
            let cin = cfg.planes[nl - 1 - i];
            lateral.push(conv(cin, cfg.output_dim, 1, 1, &bb.pp("conv1x1").pp(i))?);
        }
        for i in 0..cfg.top_down {
            tconvs.push(SparseConvTranspose3d::new(
                cfg.output_dim,
                cfg.output_dim,
                2,
                2,
                false,
                bb.pp("tconvs").pp(i),
            )?);
        }
        let gem_p =
            vb.pp("pooling")
                .pp("pooling")
                .get_with_hints(1, "p", Init::Const(cfg.gem_p))?;
        Ok(MinkLoc {
            conv0,
            bn0,
            levels,
            lateral,
            tconvs,
            gem_p,
            gem_eps: cfg.gem_eps,
            output_dim: cfg.output_dim,
            half_turn_pooling: cfg.half_turn_pooling,
        })
    }

    /// The batch this network reads for `clouds`: [`MinkLocBatch::with_half_turns`] with
    /// half-turn pooling, else [`MinkLocBatch::new`].
    pub fn batch(&self, clouds: &[VoxelCloud]) -> Result<MinkLocBatch> {
        MinkLocBatch::for_pooling(clouds, self.half_turn_pooling)
    }

    /// Descriptor length.
    pub fn descriptor_dim(&self) -> usize {
        self.output_dim
    }

    /// The head's feature map (before pooling).
    pub fn features_t(&self, batch: &MinkLocBatch, train: bool) -> Result<SparseTensor> {
        let ones = Tensor::ones((batch.voxels(), 1), DType::F32, &Device::Cpu)?;
        let x = SparseTensor::new(batch.coords.clone(), ones)?;
        let mut x = self.conv0.forward_bn_relu_t(&x, &self.bn0, train)?;
        let mut maps = Vec::with_capacity(self.levels.len());
        for (c, n, b) in &self.levels {
            x = c.forward_bn_relu_t(&x, n, train)?;
            x = b.forward_t(&x, train)?;
            maps.push(x.clone());
        }
        let nl = maps.len();
        let mut y = self.lateral[0].forward(&x)?;
        for (i, t) in self.tconvs.iter().enumerate() {
            let skip = &maps[nl - 2 - i];
            y = t.forward(&y, skip.coords())?;
            y = y.add(&self.lateral[i + 1].forward(skip)?)?;
        }
        Ok(y)
    }

    /// Descriptors `(B, output_dim)`; `train` selects batch statistics in the batch norms.
    pub fn forward_t(&self, batch: &MinkLocBatch, train: bool) -> Result<Tensor> {
        if batch.half_turned() != self.half_turn_pooling {
            return Err(LidarNetError::Batch(format!(
                "the network {} half-turn pooling but the batch {} half-turned copies \
                 (build batches with MinkLoc::batch)",
                if self.half_turn_pooling {
                    "uses"
                } else {
                    "has no"
                },
                if batch.half_turned() {
                    "holds"
                } else {
                    "has no"
                },
            )));
        }
        let y = self.features_t(batch, train)?;
        let y = y.with_feats(y.feats().contiguous()?)?;
        let g = gem_pool(&y, &self.gem_p, self.gem_eps)?;
        if !self.half_turn_pooling {
            return Ok(g);
        }
        // ((g_b^p + g_{B+b}^p) / 2)^(1/p): symmetric in a cloud and its half-turned copy
        let b = batch.len();
        let p = self.gem_p.flatten_all()?;
        let gp = g.broadcast_pow(&p)?;
        let mean = ((gp.narrow(0, 0, b)? + gp.narrow(0, b, b)?)? * 0.5)?;
        Ok(mean.broadcast_pow(&p.recip()?)?)
    }
}

/// Redraws the conv and ECA weights of `vars` from a seeded RNG (candle's CPU RNG cannot be
/// seeded): sparse conv kernels `(K³, C_in, C_out)` ~ N(0, 2 / (K³ · C_out)) (Kaiming
/// normal, fan-out, as MinkLoc's initialiser), ECA weights ~ U(±1/√k). BN and GeM keep
/// their constant initial values.
pub fn seeded_init(vars: &[(String, Var)], seed: u64) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(77);
    let mut sorted: Vec<&(String, Var)> = vars.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, var) in sorted {
        let dims = var.dims().to_vec();
        let n = var.elem_count();
        let values: Option<Vec<f32>> = match dims.as_slice() {
            [1, 1, k] if name.contains(".eca.") => {
                let b = 1.0 / (*k as f64).sqrt();
                Some((0..n).map(|_| rng.random_range(-b..b) as f32).collect())
            }
            [kvol, _, co] if name.ends_with("kernel") || name.ends_with("weight") => {
                let std = (2.0 / (kvol * co) as f64).sqrt();
                let normal = Normal::new(0.0, std)
                    .map_err(|e| LidarNetError::config("seeded_init", "std", e.to_string()))?;
                Some((0..n).map(|_| normal.sample(&mut rng) as f32).collect())
            }
            _ => None,
        };
        if let Some(v) = values {
            var.set(&Tensor::from_vec(v, dims, &Device::Cpu)?)?;
        }
    }
    Ok(())
}
