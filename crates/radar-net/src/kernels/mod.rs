//! Hand-written CPU kernels, exposed as candle custom ops with their own backward passes.

mod bn;
mod conv;
mod direct;
mod eltwise;
mod gem;
mod gemm_util;
mod scratch;
mod tconv;
mod train;

pub use bn::{batch_norm_eval, batch_norm_train};
pub use conv::{
    cyl_conv2d, cyl_conv2d_bwd_input, cyl_conv2d_bwd_input_pair, cyl_conv2d_bwd_input_with,
    cyl_conv2d_bwd_weight, cyl_conv2d_with, ConvAlgo, CylConvGeom,
};
pub use eltwise::{add_bias_add, add_relu_fused};
pub use gem::gem_pool;
pub use tconv::{conv_transpose_k_eq_s, TConvGeom};
pub use train::{pack_len, train_chain, BnStats, ConvSpec, Unit};

pub(crate) use conv::{slice, Elem, Epilogue};
pub(crate) use scratch::Scratch;
pub(crate) use tconv::fwd_into as tconv_fwd_into;
