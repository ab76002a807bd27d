//! Reference implementations with stock candle ops only (slow but trusted): the kernels
//! in [`crate::kernels`] are tested against these.

use candle_core::{Result, Tensor};

/// Cylindrical padding: circular by `pad` along the width (dim 3), zeros by `pad` along the
/// height (dim 2), built from `narrow` + `cat` + `pad_with_zeros`.
pub fn cyl_pad(x: &Tensor, pad: usize) -> Result<Tensor> {
    if pad == 0 {
        return Ok(x.clone());
    }
    let w = x.dim(3)?;
    let left = x.narrow(3, w - pad, pad)?;
    let right = x.narrow(3, 0, pad)?;
    Tensor::cat(&[&left, x, &right], 3)?.pad_with_zeros(2, pad, pad)
}

/// Cylindrical convolution with stock candle ops: [`cyl_pad`] then `conv2d`.
pub fn cyl_conv2d(x: &Tensor, weight: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    cyl_pad(x, pad)?.conv2d(weight, 0, stride, 1, 1)
}

/// Transposed convolution, kernel = stride, with stock `conv_transpose2d`.
pub fn conv_transpose_k_eq_s(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    let s = weight.dim(2)?;
    x.conv_transpose2d(weight, 0, 0, s, 1)
}
