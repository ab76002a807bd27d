//! Hand-written CPU kernels, exposed as candle custom ops with their own backward passes.

mod bn;
mod conv;
mod eltwise;
mod gemm_util;
mod tconv;

pub use bn::{batch_norm_eval, batch_norm_train};
pub use conv::{cyl_conv2d, cyl_conv2d_bwd_input, cyl_conv2d_bwd_weight, CylConvGeom};
pub use eltwise::add_relu_fused;
pub use tconv::{conv_transpose_k_eq_s, TConvGeom};
