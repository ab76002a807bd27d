//! Network configuration.

use serde::{Deserialize, Serialize};

/// Which RadarLoc architecture to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RadarLocVariant {
    /// The published code: one BasicBlock per level, no channel attention (loads the
    /// published `radarloc.pth`).
    #[default]
    Published,
    /// The paper's text: ECA channel attention after each block
    /// (`fe_net.blocks.<l>.0.eca.conv.weight`, kernel size from the channel count).
    Paper,
}

/// Which convolution implementation the network runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConvKernels {
    /// This crate's fused kernels (circular padding inside im2col, GEMM, own backward).
    #[default]
    Custom,
    /// Stock candle ops (`narrow` + `cat` padding, `conv2d`, `conv_transpose2d`): slow,
    /// kept as the trusted reference.
    Stock,
}

/// Arithmetic of the fused inference path's convolutions (`RadarLoc::forward_t(x, false)`
/// with the custom kernels on CPU; training always runs in f32).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InferencePrecision {
    /// f32 throughout.
    #[default]
    F32,
    /// The direct-kernel convolutions (conv0, blocks 1–3, lateral 3 at batch 16) multiply
    /// bf16-rounded activations and weights with f32 accumulation (`VDPBF16PS`) where the
    /// CPU has AVX512_BF16; everything else, and every CPU without it, stays f32.
    /// Descriptors then differ from f32 by the bf16 rounding (relative ≈ 2⁻⁸ per product).
    Bf16,
}

/// RadarLoc network configuration; defaults are the published model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadarLocConfig {
    /// Published (default) or paper architecture.
    pub variant: RadarLocVariant,
    /// Input channels (1: one polar image).
    pub in_channels: usize,
    /// conv0 filters.
    pub conv0_channels: usize,
    /// conv0 kernel size (odd).
    pub conv0_kernel: usize,
    /// conv0 stride.
    pub conv0_stride: usize,
    /// Planes of the four stride-2 BasicBlock levels.
    pub planes: [usize; 4],
    /// FPN (and descriptor) channels.
    pub fpn_channels: usize,
    /// Initial GeM exponent (learnable).
    pub gem_p: f64,
    /// GeM clamp.
    pub gem_eps: f64,
    /// BatchNorm epsilon.
    pub bn_eps: f64,
    /// BatchNorm running-statistics momentum.
    pub bn_momentum: f64,
    /// Convolution implementation.
    pub kernels: ConvKernels,
    /// Arithmetic of the inference path's convolutions (opt-in bf16).
    pub inference_precision: InferencePrecision,
}

impl Default for RadarLocConfig {
    fn default() -> Self {
        Self {
            variant: RadarLocVariant::Published,
            in_channels: 1,
            conv0_channels: 32,
            conv0_kernel: 5,
            conv0_stride: 2,
            planes: [32, 64, 128, 256],
            fpn_channels: 256,
            gem_p: 3.0,
            gem_eps: 1e-6,
            bn_eps: 1e-5,
            bn_momentum: 0.1,
            kernels: ConvKernels::Custom,
            inference_precision: InferencePrecision::F32,
        }
    }
}

impl RadarLocConfig {
    /// Checks the fields the network cannot be built without.
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |field, reason: &str| {
            Err(crate::RadarNetError::Config {
                field,
                reason: reason.to_string(),
            })
        };
        if self.conv0_kernel.is_multiple_of(2) {
            return bad("conv0_kernel", "must be odd (padding is kernel / 2)");
        }
        if self.conv0_stride == 0 {
            return bad("conv0_stride", "must be at least 1");
        }
        if self.in_channels == 0
            || self.conv0_channels == 0
            || self.fpn_channels == 0
            || self.planes.contains(&0)
        {
            return bad("planes", "channel counts must be positive");
        }
        if !(self.gem_p.is_finite() && self.gem_p > 0.0) {
            return bad("gem_p", "must be a positive finite number");
        }
        if !(self.gem_eps > 0.0 && self.bn_eps > 0.0) {
            return bad("bn_eps", "epsilons must be positive");
        }
        if !(0.0..=1.0).contains(&self.bn_momentum) {
            return bad("bn_momentum", "must lie in [0, 1]");
        }
        Ok(())
    }

    /// Input height and width must be multiples of this (the FPN up-samples level 4 onto
    /// level 3).
    pub fn size_multiple(&self) -> usize {
        self.conv0_stride * 16
    }
}
