//! Shared by the convolution tests: random values, the largest difference, and one sparse
//! (transposed) convolution run with autograd.

use anyhow::Result;
use candle_core::{Device, Tensor, Var};
use radarloc_sparse::{sparse_conv, sparse_conv_transpose};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

pub fn randn(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

pub fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

pub struct Got {
    pub y: Vec<f32>,
    pub dx: Vec<f32>,
    pub dw: Vec<f32>,
}

/// Runs conv (or transposed conv) with autograd; returns y, dx, dw for the loss Σ y ⊙ g.
#[allow(clippy::too_many_arguments)]
pub fn run_op(
    transposed: bool,
    x: &[f32],
    n_in: usize,
    cin: usize,
    w: &[f32],
    kvol: usize,
    cout: usize,
    g: &[f32],
    map: &Arc<radarloc_sparse::KernelMap>,
) -> Result<Got> {
    let dev = Device::Cpu;
    let xv = Var::from_tensor(&Tensor::from_slice(x, (n_in, cin), &dev)?)?;
    let wv = Var::from_tensor(&Tensor::from_slice(w, (kvol, cin, cout), &dev)?)?;
    let y = if transposed {
        sparse_conv_transpose(xv.as_tensor(), wv.as_tensor(), map)?
    } else {
        sparse_conv(xv.as_tensor(), wv.as_tensor(), map)?
    };
    let n_out = y.dim(0)?;
    let gt = Tensor::from_slice(g, (n_out, cout), &dev)?;
    let loss = (&y * &gt)?.sum_all()?;
    let grads = loss.backward()?;
    let get = |v: &Var| -> Result<Vec<f32>> {
        Ok(grads
            .get(v.as_tensor())
            .map(|t| t.flatten_all().and_then(|t| t.to_vec1::<f32>()))
            .transpose()?
            .unwrap_or_default())
    };
    Ok(Got {
        y: y.flatten_all()?.to_vec1()?,
        dx: get(&xv)?,
        dw: get(&wv)?,
    })
}
