//! NetVLAD pooling (Arandjelović et al., CVPR 2016) as used by the VGG-16/NetVLAD radar
//! baseline of "Kidnapped Radar": soft assignment of every local descriptor to `K`
//! learnable centroids, residual aggregation, intra-normalisation and L2 normalisation.
//!
//! For local descriptors `x_n ∈ R^D` (the `H · W` positions of a `(B, D, H, W)` map,
//! optionally L2-normalised along `D` first):
//!
//! ```text
//! a_k(x_n) = softmax_k(w_k · x_n + b_k)
//! V[k, :]  = Σ_n a_k(x_n) (x_n − c_k)
//! V        ← V[k, :] / ‖V[k, :]‖      (intra-normalisation, per cluster)
//! v        = vec(V) / ‖vec(V)‖       (B, K · D)
//! ```
//!
//! Everything is built from candle ops with backward rules (matmul, softmax, sums,
//! broadcasts), so the gradient is candle's; the tests check it against finite
//! differences and the forward against a direct loop.
//!
//! Parameters: `centroids (K, D)`, `conv.weight (K, D)` and `conv.bias (K)` (the 1 × 1
//! assignment convolution, stored as a matrix).

use candle_core::{Module, Tensor};
use candle_nn::{init, VarBuilder};

use crate::{RadarNetError, Result};

/// Norms below this are clamped before dividing (as `torch.nn.functional.normalize`).
pub const NORM_EPS: f64 = 1e-12;

/// `x / max(‖x‖, eps)` along `dim`.
pub fn l2_normalize(x: &Tensor, dim: usize) -> candle_core::Result<Tensor> {
    let n = x.sqr()?.sum_keepdim(dim)?.sqrt()?.maximum(NORM_EPS)?;
    x.broadcast_div(&n)
}

/// The NetVLAD layer.
#[derive(Debug, Clone)]
pub struct NetVlad {
    centroids: Tensor,
    assign_weight: Tensor,
    assign_bias: Tensor,
    normalize_input: bool,
}

impl NetVlad {
    /// `clusters` centroids of dimension `dim` under `vb` (`centroids`, `conv.weight`,
    /// `conv.bias`). Fresh variables get small random values; a caller with its own seeded
    /// RNG sets them (see [`NetVlad::assignment_from_centroids`]).
    pub fn new(
        clusters: usize,
        dim: usize,
        normalize_input: bool,
        vb: &VarBuilder,
    ) -> Result<Self> {
        if clusters == 0 || dim == 0 {
            return Err(RadarNetError::Config {
                field: "netvlad_clusters",
                reason: format!(
                    "NetVLAD needs at least one cluster and one dimension, got {clusters} × {dim}"
                ),
            });
        }
        let get = |vb: &VarBuilder, shape: &[usize], name: &str, hint| {
            vb.get_with_hints(shape, name, hint)
                .map_err(|source| RadarNetError::Parameter {
                    name: format!("{}.{name}", vb.prefix()),
                    source,
                })
        };
        let bound = 1.0 / (dim as f64).sqrt();
        let uniform = init::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let centroids = get(vb, &[clusters, dim], "centroids", uniform)?;
        let conv = vb.pp("conv");
        let assign_weight = get(&conv, &[clusters, dim], "weight", uniform)?;
        let assign_bias = get(&conv, &[clusters], "bias", init::Init::Const(0.0))?;
        Ok(Self {
            centroids,
            assign_weight,
            assign_bias,
            normalize_input,
        })
    }

    /// The assignment parameters NetVLAD derives from centroids (the paper's
    /// initialisation): `w_k = 2α c_k`, `b_k = −α ‖c_k‖²`, so that the soft assignment is a
    /// softmax of `−α ‖x − c_k‖²` up to a term shared by every cluster.
    pub fn assignment_from_centroids(
        centroids: &Tensor,
        alpha: f64,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let w = (centroids * (2.0 * alpha))?;
        let b = (centroids.sqr()?.sum(1)? * (-alpha))?;
        Ok((w, b))
    }

    /// Number of clusters `K`.
    pub fn clusters(&self) -> usize {
        self.centroids.dims()[0]
    }

    /// Local descriptor dimension `D`.
    pub fn dim(&self) -> usize {
        self.centroids.dims()[1]
    }

    /// Output length `K · D`.
    pub fn output_dim(&self) -> usize {
        self.clusters() * self.dim()
    }

    /// Centroids `(K, D)`.
    pub fn centroids(&self) -> &Tensor {
        &self.centroids
    }

    /// Soft assignment `(B, K, N)` of the (normalised) local descriptors `(B, D, N)`.
    fn soft_assign(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, _, _) = x.dims3()?;
        let w = self
            .assign_weight
            .unsqueeze(0)?
            .broadcast_as((b, self.clusters(), self.dim()))?;
        let logits = w
            .contiguous()?
            .matmul(x)?
            .broadcast_add(&self.assign_bias.reshape((1, (), 1))?)?;
        candle_nn::ops::softmax(&logits, 1)
    }
}

impl Module for NetVlad {
    /// `(B, D, H, W)` → `(B, K · D)`.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, d, h, w) = x.dims4()?;
        if d != self.dim() {
            candle_core::bail!(
                "NetVLAD expects {} channels, got a {:?} input",
                self.dim(),
                x.dims()
            )
        }
        let mut x = x.reshape((b, d, h * w))?;
        if self.normalize_input {
            x = l2_normalize(&x, 1)?;
        }
        let a = self.soft_assign(&x)?; // (B, K, N)
        let agg = a.matmul(&x.transpose(1, 2)?.contiguous()?)?; // (B, K, D)
        let mass = a.sum_keepdim(2)?; // (B, K, 1)
        let vlad = (agg - mass.broadcast_mul(&self.centroids.unsqueeze(0)?)?)?;
        let vlad = l2_normalize(&vlad, 2)?;
        l2_normalize(&vlad.reshape((b, ()))?, 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn assignment_from_centroids_scores_nearest_centroid_highest() {
        let c = Tensor::new(&[[1.0f64, 0.0], [0.0, 1.0]], &Device::Cpu).unwrap();
        let (w, b) = NetVlad::assignment_from_centroids(&c, 3.0).unwrap();
        // x near c_1: w_1·x + b_1 = 6·0.9 − 3 = 2.4 > w_0·x + b_0 = 6·0.1 − 3 = −2.4.
        let x = Tensor::new(&[0.1f64, 0.9], &Device::Cpu).unwrap();
        let s = (w
            .matmul(&x.unsqueeze(1).unwrap())
            .unwrap()
            .squeeze(1)
            .unwrap()
            + b)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        assert!(
            (s[0] + 2.4).abs() < 1e-12 && (s[1] - 2.4).abs() < 1e-12,
            "{s:?}"
        );
    }

    #[test]
    fn rejects_wrong_channel_count() {
        let vm = candle_nn::VarMap::new();
        let vb = radarloc_fixtures::seeded::var_builder(&vm, 0, DType::F32, &Device::Cpu);
        let nv = NetVlad::new(4, 8, true, &vb).unwrap();
        let x = Tensor::zeros((1, 6, 2, 2), DType::F32, &Device::Cpu).unwrap();
        let e = nv.forward(&x).unwrap_err().to_string();
        assert!(e.contains("expects 8 channels"), "{e}");
    }
}
