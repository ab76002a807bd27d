//! RadarLoc radar network on candle, with hand-written dense convolution kernels.
//!
//! * [`RadarLoc`]: the published network (cylindrical CNN, four BasicBlocks, FPN from
//!   levels 3 and 4, GeM), or the paper's variant with ECA ([`RadarLocConfig`]).
//!   Parameter names are the PyTorch state-dict keys, so published weights load as they
//!   are ([`weights::load_radarloc`]).
//! * [`kernels`]: cylindrical convolution and the kernel = stride transposed convolution as
//!   candle custom ops (CPU, f32/f64) with their own backward passes, and
//!   [`kernels::train_chain`], which runs conv + BatchNorm + ReLU stems and BasicBlocks in
//!   train mode as one autograd node (what `RadarLoc::forward_t(x, true)` uses, with the
//!   head's GeM and FPN bias + lateral add as single nodes too: [`kernels::gem_pool`],
//!   [`kernels::add_bias_add`]).
//! * [`Vgg16NetVlad`]: the VGG-16/NetVLAD baseline (cylindrical VGG-16 trunk, [`NetVlad`],
//!   linear projection) on the same convolution kernels.
//! * [`stock`]: the same ops with stock candle ops, the trusted (slow) reference.
//!
//! Input: `(B, 1, H, W)` normalised polar images, H = range rows, W = azimuth columns
//! (128 × 384 in the paper); H and W must be multiples of 32.

/// The candle version this crate is built on, for callers that only need tensors.
pub use candle_core;

mod config;
mod error;
pub mod init;
pub mod kernels;
mod model;
pub mod netvlad;
pub mod stock;
pub mod vgg;
pub mod weights;

pub use config::{ConvKernels, InferencePrecision, RadarLocConfig, RadarLocVariant};
pub use error::{RadarNetError, Result};
pub use model::{is_buffer, BasicBlock, BatchNorm2d, CylConv2d, Eca, Gem, RadarLoc, Stages};
pub use netvlad::NetVlad;
pub use vgg::{Vgg16NetVlad, Vgg16NetVladConfig};
