//! Shared helpers of the integration tests.
#![allow(dead_code)]

use anyhow::{Context, Result};
use candle_core::{DType, Tensor};

/// The PyTorch reference files this crate's tests read, under `torch/` of the fixture
/// folder (`radarloc_fixtures`).
pub const TORCH_FILES: [&str; 5] = [
    "torch/radarloc_random.pth",
    "torch/radarloc_random.safetensors",
    "torch/inputs.safetensors",
    "torch/outputs.safetensors",
    "torch/outputs_f64.safetensors",
];

/// `max |got - want| / max |want|` (both cast to f64).
pub fn rel_to_max(got: &Tensor, want: &Tensor) -> Result<f64> {
    anyhow::ensure!(
        got.dims() == want.dims(),
        "shape {:?} vs {:?}",
        got.dims(),
        want.dims()
    );
    let g = got.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let w = want.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let max_ref = w.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let max_diff = g
        .iter()
        .zip(&w)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    anyhow::ensure!(max_diff.is_finite(), "non-finite difference");
    Ok(if max_ref > 0.0 {
        max_diff / max_ref
    } else {
        max_diff
    })
}

/// Asserts `rel_to_max(got, want) <= tol`, printing the figure.
pub fn assert_close(name: &str, got: &Tensor, want: &Tensor, tol: f64) -> Result<()> {
    let r = rel_to_max(got, want).with_context(|| name.to_string())?;
    eprintln!("{name}: rel_to_max = {r:.3e} (tol {tol:.0e})");
    anyhow::ensure!(r <= tol, "{name}: rel_to_max {r:.3e} > {tol:.0e}");
    Ok(())
}

/// L2 norm of a tensor, in f64.
pub fn l2(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(DType::F64)?
        .sqr()?
        .sum_all()?
        .to_scalar::<f64>()?
        .sqrt())
}

/// The fixture's loss: `Σ_k ‖d_{2k} − d_{2k+1}‖ − ‖d_0 − d_2‖`.
pub fn pair_loss(d: &Tensor) -> Result<Tensor> {
    let b = d.dim(0)?;
    let dist = |i: usize, j: usize| -> Result<Tensor> {
        Ok((d.get(i)? - d.get(j)?)?.sqr()?.sum_all()?.sqrt()?)
    };
    let mut loss = dist(0, 1)?;
    for k in 1..b / 2 {
        loss = (loss + dist(2 * k, 2 * k + 1)?)?;
    }
    Ok((loss - dist(0, 2)?)?)
}

/// `t[:n0, :n1, ...]` with the shape of `like`.
pub fn leading_block(t: &Tensor, like: &Tensor) -> Result<Tensor> {
    let mut t = t.clone();
    for (d, &n) in like.dims().iter().enumerate() {
        t = t.narrow(d, 0, n)?;
    }
    Ok(t)
}
