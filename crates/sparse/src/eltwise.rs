//! Fused element-wise custom ops on feature matrices (batch norm + optional ReLU, add +
//! optional ReLU, ReLU), parallel over row chunks on rayon, with their own backward passes.
//! They replace chains of candle element-wise ops (each a full pass over `N × C` and a fresh
//! allocation) on the hot path of a sparse network.

use crate::kernel::par_written_chunks;
use candle_core::{
    bail, CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor,
};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Rows per parallel chunk.
const ROWS: usize = 512;

fn f32s<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(d) = s else {
        bail!("{op}: only f32 is supported")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&d[a..b]),
        None => bail!("{op}: operand must be contiguous"),
    }
}

fn nc(l: &Layout, op: &str) -> Result<(usize, usize)> {
    match *l.dims() {
        [n, c] => Ok((n, c)),
        ref d => bail!("{op}: expected an (N, C) matrix, got {d:?}"),
    }
}

/// Runs `f` on the contiguous f32 data of `t`.
pub(crate) fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (st, l) = t.storage_and_layout();
    match &*st {
        candle_core::Storage::Cpu(s) => Ok(f(f32s(s, l, "with_f32")?)),
        _ => bail!("radarloc-sparse: only CPU tensors are supported"),
    }
}

fn widen(v: Vec<f32>) -> Vec<f64> {
    v.into_iter().map(f64::from).collect()
}

/// Per-channel mean and biased variance of an `(N, C)` matrix (f64 accumulation).
pub(crate) fn channel_stats(x: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let n = x.len().checked_div(c).unwrap_or(0);
    let (s, q) = x
        .par_chunks(ROWS * c.max(1))
        .map(|ch| {
            // f32 within a chunk of ROWS rows (vectorises), f64 across chunks
            let (mut s, mut q) = (vec![0f32; c], vec![0f32; c]);
            for row in ch.chunks_exact(c) {
                for ((s, q), &v) in s.iter_mut().zip(q.iter_mut()).zip(row) {
                    *s += v;
                    *q += v * v;
                }
            }
            (widen(s), widen(q))
        })
        .reduce(
            || (vec![0f64; c], vec![0f64; c]),
            |(mut a, mut b), (c2, d)| {
                a.iter_mut().zip(&c2).for_each(|(x, y)| *x += y);
                b.iter_mut().zip(&d).for_each(|(x, y)| *x += y);
                (a, b)
            },
        );
    let nf = n.max(1) as f64;
    let mean: Vec<f32> = s.iter().map(|v| (v / nf) as f32).collect();
    let var: Vec<f32> = s
        .iter()
        .zip(&q)
        .map(|(s, q)| ((q / nf - (s / nf) * (s / nf)).max(0.0)) as f32)
        .collect();
    (mean, var)
}

/// The per-channel affine form `y = x · scale + shift` of a batch norm.
fn bn_affine(mean: &[f32], var: &[f32], eps: f32, g: &[f32], b: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let scale: Vec<f32> = var
        .iter()
        .zip(g)
        .map(|(v, g)| (1.0 / (v + eps).sqrt()) * g)
        .collect();
    let shift: Vec<f32> = (0..mean.len()).map(|j| b[j] - mean[j] * scale[j]).collect();
    (scale, shift)
}

/// `relu?(γ · (x − mean) / sqrt(var + eps) + β)` over an `(N, C)` matrix.
#[allow(clippy::too_many_arguments)]
pub(crate) fn bn_forward(
    x: &[f32],
    c: usize,
    mean: &[f32],
    var: &[f32],
    eps: f32,
    g: &[f32],
    b: &[f32],
    relu: bool,
) -> Vec<f32> {
    let (scale, shift) = bn_affine(mean, var, eps, g, b);
    let ch = ROWS * c.max(1);
    assert_eq!(x.len() % c.max(1), 0, "rows × channels");
    assert!(
        scale.len() == c && shift.len() == c,
        "one affine pair per channel"
    );
    // SAFETY: `x.len()` is a multiple of `c` (rows × channels) and so is every chunk, and
    // there are `c` affine pairs, so the zipped row and channel loops below write every
    // element of `yc`.
    unsafe {
        par_written_chunks(x.len(), ch, |i, yc| {
            let xc = &x[i * ch..(i * ch + yc.len())];
            // zipped iterators (no bounds checks) so the channel loop vectorises
            for (yr, xr) in yc.chunks_exact_mut(c).zip(xc.chunks_exact(c)) {
                let it = yr.iter_mut().zip(xr).zip(scale.iter().zip(&shift));
                if relu {
                    it.for_each(|((y, &x), (&a, &b))| {
                        y.write((x * a + b).max(0.0));
                    });
                } else {
                    it.for_each(|((y, &x), (&a, &b))| {
                        y.write(x * a + b);
                    });
                }
            }
        })
    }
}

/// Parameters of [`bn_backward`]: the statistics and affine parameters the forward used.
pub(crate) struct BnParams<'a> {
    pub mean: &'a [f32],
    pub var: &'a [f32],
    pub eps: f32,
    pub gamma: &'a [f32],
    pub beta: &'a [f32],
    pub train: bool,
    pub relu: bool,
}

/// Backward of [`bn_forward`] from its input `x` and the output gradient `dy`: writes every
/// element of `dx` (`N × C`) and returns `(dγ, dβ)`; in training the gradient flows through the batch
/// statistics too. The ReLU mask `y > 0` is recomputed from `x` with the forward's affine
/// form (the same expression, so the same mask), so the output is never read: two passes
/// over two `N × C` arrays (sums, then `dx`) instead of three arrays.
pub(crate) fn bn_backward(
    x: &[f32],
    dy: &[f32],
    c: usize,
    p: &BnParams<'_>,
    dx: &mut [MaybeUninit<f32>],
) -> (Vec<f32>, Vec<f32>) {
    let n = x.len().checked_div(c).unwrap_or(0);
    let (scale, shift) = bn_affine(p.mean, p.var, p.eps, p.gamma, p.beta);
    let inv: Vec<f32> = p.var.iter().map(|v| 1.0 / (v + p.eps).sqrt()).collect();
    let (mean, inv, relu) = (&p.mean[..c], &inv[..c], p.relu);
    let (scale, shift) = (&scale[..c], &shift[..c]);
    // Σ g and Σ g · x̂ per channel; the ReLU passes the gradient where the forward output
    // `x · scale + shift` was positive. Indexed loops over slices of length `c` (no bounds
    // checks left), one version per `relu`, so they vectorise.
    let (sg, sgx) = x
        .par_chunks(ROWS * c.max(1))
        .zip(dy.par_chunks(ROWS * c.max(1)))
        .map(|(xc, gc)| {
            let (mut a, mut b) = (vec![0f32; c], vec![0f32; c]);
            let (a_, b_) = (&mut a[..c], &mut b[..c]);
            for (xr, gr) in xc.chunks_exact(c).zip(gc.chunks_exact(c)) {
                let (xr, gr) = (&xr[..c], &gr[..c]);
                if relu {
                    for j in 0..c {
                        let xv = xr[j];
                        let g = if xv * scale[j] + shift[j] > 0.0 {
                            gr[j]
                        } else {
                            0.0
                        };
                        a_[j] += g;
                        b_[j] += g * ((xv - mean[j]) * inv[j]);
                    }
                } else {
                    for j in 0..c {
                        let g = gr[j];
                        a_[j] += g;
                        b_[j] += g * ((xr[j] - mean[j]) * inv[j]);
                    }
                }
            }
            (widen(a), widen(b))
        })
        .reduce(
            || (vec![0f64; c], vec![0f64; c]),
            |(mut a, mut b), (c2, d)| {
                a.iter_mut().zip(&c2).for_each(|(x, y)| *x += y);
                b.iter_mut().zip(&d).for_each(|(x, y)| *x += y);
                (a, b)
            },
        );
    let nf = n.max(1) as f32;
    let (sgf, sgxf): (Vec<f32>, Vec<f32>) = (
        sg.iter().map(|&v| v as f32).collect(),
        sgx.iter().map(|&v| v as f32).collect(),
    );
    let k: Vec<f32> = (0..c).map(|j| p.gamma[j] * inv[j]).collect();
    let sg_n: Vec<f32> = sgf.iter().map(|v| v / nf).collect();
    let sgx_n: Vec<f32> = sgxf.iter().map(|v| v / nf).collect();
    let (k, sg_n, sgx_n) = (&k[..c], &sg_n[..c], &sgx_n[..c]);
    let train = p.train;
    dx.par_chunks_mut(ROWS * c.max(1))
        .zip(x.par_chunks(ROWS * c.max(1)))
        .zip(dy.par_chunks(ROWS * c.max(1)))
        .for_each(|((oc, xc), gc)| {
            for ((or, xr), gr) in oc
                .chunks_exact_mut(c)
                .zip(xc.chunks_exact(c))
                .zip(gc.chunks_exact(c))
            {
                let (or, xr, gr) = (&mut or[..c], &xr[..c], &gr[..c]);
                match (train, relu) {
                    (true, true) => {
                        for j in 0..c {
                            let xv = xr[j];
                            let g = if xv * scale[j] + shift[j] > 0.0 {
                                gr[j]
                            } else {
                                0.0
                            };
                            let xh = (xv - mean[j]) * inv[j];
                            or[j].write(k[j] * (g - sg_n[j] - xh * sgx_n[j]));
                        }
                    }
                    (true, false) => {
                        for j in 0..c {
                            let xh = (xr[j] - mean[j]) * inv[j];
                            or[j].write(k[j] * (gr[j] - sg_n[j] - xh * sgx_n[j]));
                        }
                    }
                    (false, true) => {
                        for j in 0..c {
                            let g = if xr[j] * scale[j] + shift[j] > 0.0 {
                                gr[j]
                            } else {
                                0.0
                            };
                            or[j].write(k[j] * g);
                        }
                    }
                    (false, false) => {
                        for j in 0..c {
                            or[j].write(k[j] * gr[j]);
                        }
                    }
                }
            }
        });
    (sgxf, sgf)
}

/// `y = relu?(γ · (x − mean) / sqrt(var + eps) + β)`; `mean` / `var` are the batch statistics
/// (training: gradients flow through them) or the running ones (eval).
pub(crate) struct BatchNormOp {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    pub eps: f32,
    pub train: bool,
    pub relu: bool,
}

impl CustomOp3 for BatchNormOp {
    fn name(&self) -> &'static str {
        "sparse-batch-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, c) = nc(l1, self.name())?;
        let (x, g, b) = (
            f32s(s1, l1, self.name())?,
            f32s(s2, l2, self.name())?,
            f32s(s3, l3, self.name())?,
        );
        if g.len() != c || b.len() != c || self.mean.len() != c || self.var.len() != c {
            bail!(
                "{}: {c} channels but parameters of {} / {}",
                self.name(),
                g.len(),
                b.len()
            )
        }
        let y = bn_forward(x, c, &self.mean, &self.var, self.eps, g, b, self.relu);
        Ok((CpuStorage::F32(y), Shape::from((n, c))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let n = x.dim(0)?;
        let op = BatchNormBwd {
            mean: self.mean.clone(),
            var: self.var.clone(),
            eps: self.eps,
            gamma: gamma.to_vec1::<f32>()?,
            beta: beta.to_vec1::<f32>()?,
            train: self.train,
            relu: self.relu,
        };
        let out = x.apply_op2_no_bwd(&grad.contiguous()?, &op)?;
        let dx = out.narrow(0, 0, n)?;
        let dgamma = out.get(n)?;
        let dbeta = out.get(n + 1)?;
        Ok((Some(dx), Some(dgamma), Some(dbeta)))
    }
}

/// `(x, dy) -> [dx; dγ; dβ]` as one `(N + 2, C)` matrix.
struct BatchNormBwd {
    mean: Vec<f32>,
    var: Vec<f32>,
    eps: f32,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    train: bool,
    relu: bool,
}

impl CustomOp2 for BatchNormBwd {
    fn name(&self) -> &'static str {
        "sparse-batch-norm-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, c) = nc(l1, self.name())?;
        let (x, dy) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        if dy.len() != n * c
            || [&self.mean, &self.var, &self.gamma, &self.beta]
                .iter()
                .any(|v| v.len() != c)
        {
            bail!("{}: operand sizes differ", self.name())
        }
        let mut out: Vec<f32> = Vec::with_capacity((n + 2) * c);
        let p = BnParams {
            mean: &self.mean,
            var: &self.var,
            eps: self.eps,
            gamma: &self.gamma,
            beta: &self.beta,
            train: self.train,
            relu: self.relu,
        };
        let (dgamma, dbeta) = bn_backward(x, dy, c, &p, &mut out.spare_capacity_mut()[..n * c]);
        // SAFETY: `bn_backward` wrote all `n · c` elements
        unsafe { out.set_len(n * c) };
        out.extend_from_slice(&dgamma);
        out.extend_from_slice(&dbeta);
        Ok((CpuStorage::F32(out), Shape::from((n + 2, c))))
    }
}

/// `relu?(a + b)`.
pub(crate) struct AddOp {
    pub relu: bool,
}

impl CustomOp2 for AddOp {
    fn name(&self) -> &'static str {
        "sparse-add"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, c) = nc(l1, self.name())?;
        if l2.dims() != [n, c] {
            bail!(
                "{}: shapes {:?} and {:?} differ",
                self.name(),
                l1.dims(),
                l2.dims()
            )
        }
        let (a, b) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        let relu = self.relu;
        let ch = ROWS * c.max(1);
        assert!(
            a.len() == n * c && b.len() == n * c,
            "{}: operand sizes",
            self.name()
        );
        // SAFETY: `a` and `b` hold `n · c` values, so the zip writes every element of `yc`.
        let y = unsafe {
            par_written_chunks(n * c, ch, |i, yc| {
                let r = i * ch..i * ch + yc.len();
                for ((y, a), b) in yc.iter_mut().zip(&a[r.clone()]).zip(&b[r]) {
                    let v = a + b;
                    y.write(if relu { v.max(0.0) } else { v });
                }
            })
        };
        Ok((CpuStorage::F32(y), Shape::from((n, c))))
    }

    fn bwd(
        &self,
        _a: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = if self.relu {
            res.apply_op2_no_bwd(&grad.contiguous()?, &ReluMask)?
        } else {
            grad.clone()
        };
        Ok((Some(g.clone()), Some(g)))
    }
}

/// `relu(x)`.
pub(crate) struct ReluOp;

impl CustomOp1 for ReluOp {
    fn name(&self) -> &'static str {
        "sparse-relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s, l, self.name())?;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(1 << 14)
            .zip(x.par_chunks(1 << 14))
            .for_each(|(yc, xc)| yc.iter_mut().zip(xc).for_each(|(y, x)| *y = x.max(0.0)));
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(res.apply_op2_no_bwd(&grad.contiguous()?, &ReluMask)?))
    }
}

/// `(y, g) -> g · [y > 0]`.
struct ReluMask;

impl CustomOp2 for ReluMask {
    fn name(&self) -> &'static str {
        "sparse-relu-mask"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (y, g) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        if y.len() != g.len() {
            bail!("{}: operand sizes differ", self.name())
        }
        let mut d = vec![0f32; y.len()];
        d.par_chunks_mut(1 << 14)
            .zip(y.par_chunks(1 << 14).zip(g.par_chunks(1 << 14)))
            .for_each(|(dc, (yc, gc))| {
                for ((d, y), g) in dc.iter_mut().zip(yc).zip(gc) {
                    *d = if *y > 0.0 { *g } else { 0.0 };
                }
            });
        Ok((CpuStorage::F32(d), l1.shape().clone()))
    }
}
