//! The sparse convolution as candle custom ops: forward, input gradient and weight gradient,
//! all carrying the same `Arc<KernelMap>`.

use crate::eltwise::{bn_backward, bn_forward, with_f32, BnParams};
use crate::kernel::{conv_backward_fused, conv_rules, conv_weight_grad, fused_backward_applies};
use crate::kmap::{KernelMap, RuleBook};
use candle_core::{bail, CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use std::sync::Arc;

/// Which way a kernel map is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dir {
    /// A conv: reads the map's input set, writes its output set.
    Conv,
    /// A transposed conv: reads the map's output set, writes its input set.
    Transposed,
}

fn rules(map: &KernelMap, dir: Dir) -> (&RuleBook, &RuleBook) {
    match dir {
        Dir::Conv => (map.forward_rules(), map.backward_rules()),
        Dir::Transposed => (map.backward_rules(), map.forward_rules()),
    }
}

fn slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(d) => d.as_slice(),
        other => bail!(
            "{op}: only f32 is supported, got {:?}",
            candle_core::backend::BackendStorage::dtype(other)
        ),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => bail!(
            "{op}: operand must be contiguous (strides {:?})",
            l.stride()
        ),
    }
}

fn check_w(op: &str, w: &[usize], kvol: usize) -> Result<(usize, usize)> {
    match *w {
        [k, ci, co] if k == kvol => Ok((ci, co)),
        _ => bail!("{op}: weight must be (kernel³ = {kvol}, c_in, c_out), got {w:?}"),
    }
}

/// `(feats (N_in, C_in), weight (K³, C_in, C_out)) -> (N_out, C_out)`.
struct SparseConvOp {
    map: Arc<KernelMap>,
    dir: Dir,
}

impl CustomOp2 for SparseConvOp {
    fn name(&self) -> &'static str {
        "sparse-conv3d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (f, _) = rules(&self.map, self.dir);
        let (ci, co) = check_w(self.name(), l2.dims(), f.kvol)?;
        if l1.dims() != [f.n_in, ci] {
            bail!(
                "{}: features must be ({}, {ci}), got {:?}",
                self.name(),
                f.n_in,
                l1.dims()
            )
        }
        let x = slice(s1, l1, self.name())?;
        let w = slice(s2, l2, self.name())?;
        let y = conv_rules(f, x, ci, w, co, false);
        Ok((CpuStorage::F32(y), Shape::from((f.n_out, co))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        if x.track_op() && w.track_op() {
            let (_, b) = rules(&self.map, self.dir);
            let (ci, co) = check_w(self.name(), w.dims(), b.kvol)?;
            if fused_backward_applies(ci, co) {
                if x.dims() != [b.n_out, ci] || grad.dims() != [b.n_in, co] {
                    bail!(
                        "{}: backward expects x ({}, {ci}) and dy ({}, {co}), got {:?} and {:?}",
                        self.name(),
                        b.n_out,
                        b.n_in,
                        x.dims(),
                        grad.dims()
                    )
                }
                let (dx, dw) = with_f32(x, |xd| {
                    with_f32(&grad, |g| {
                        with_f32(w, |wd| conv_backward_fused(b, xd, ci, g, co, wd))
                    })
                })???;
                let dev = x.device();
                return Ok((
                    Some(Tensor::from_vec(dx, (b.n_out, ci), dev)?),
                    Some(Tensor::from_vec(dw, (b.kvol, ci, co), dev)?),
                ));
            }
        }
        let dx = if x.track_op() {
            Some(grad.apply_op2_no_bwd(
                w,
                &SparseConvBwdInput {
                    map: self.map.clone(),
                    dir: self.dir,
                },
            )?)
        } else {
            None
        };
        let dw = if w.track_op() {
            Some(x.apply_op2_no_bwd(
                &grad,
                &SparseConvBwdWeight {
                    map: self.map.clone(),
                    dir: self.dir,
                },
            )?)
        } else {
            None
        };
        Ok((dx, dw))
    }
}

/// `(dy (N_out, C_out), weight) -> dx (N_in, C_in)`.
struct SparseConvBwdInput {
    map: Arc<KernelMap>,
    dir: Dir,
}

impl CustomOp2 for SparseConvBwdInput {
    fn name(&self) -> &'static str {
        "sparse-conv3d-bwd-input"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, b) = rules(&self.map, self.dir);
        let (ci, co) = check_w(self.name(), l2.dims(), b.kvol)?;
        if l1.dims() != [b.n_in, co] {
            bail!(
                "{}: gradient must be ({}, {co}), got {:?}",
                self.name(),
                b.n_in,
                l1.dims()
            )
        }
        let dy = slice(s1, l1, self.name())?;
        let w = slice(s2, l2, self.name())?;
        let dx = conv_rules(b, dy, co, w, ci, true);
        Ok((CpuStorage::F32(dx), Shape::from((b.n_out, ci))))
    }
}

/// `(x (N_in, C_in), dy (N_out, C_out)) -> dw (K³, C_in, C_out)`.
struct SparseConvBwdWeight {
    map: Arc<KernelMap>,
    dir: Dir,
}

impl CustomOp2 for SparseConvBwdWeight {
    fn name(&self) -> &'static str {
        "sparse-conv3d-bwd-weight"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (f, _) = rules(&self.map, self.dir);
        let (&[n_in, ci], &[n_out, co]) = (l1.dims(), l2.dims()) else {
            bail!(
                "{}: expected (N_in, C_in) and (N_out, C_out), got {:?} and {:?}",
                self.name(),
                l1.dims(),
                l2.dims()
            )
        };
        if n_in != f.n_in || n_out != f.n_out {
            bail!(
                "{}: map is {} -> {} rows, operands have {n_in} and {n_out}",
                self.name(),
                f.n_in,
                f.n_out
            )
        }
        let x = slice(s1, l1, self.name())?;
        let dy = slice(s2, l2, self.name())?;
        let dw = conv_weight_grad(f, x, ci, dy, co);
        Ok((CpuStorage::F32(dw), Shape::from((f.kvol, ci, co))))
    }
}

/// Sparse convolution of `feats (N_in, C_in)` with `weight (K³, C_in, C_out)` over `map`
/// (reading the map's input set, writing its output set). Differentiable in both arguments.
pub fn sparse_conv(feats: &Tensor, weight: &Tensor, map: &Arc<KernelMap>) -> Result<Tensor> {
    feats.contiguous()?.apply_op2(
        &weight.contiguous()?,
        SparseConvOp {
            map: map.clone(),
            dir: Dir::Conv,
        },
    )
}

/// Transposed sparse convolution over `map` (reading the map's *output* set, writing its
/// *input* set): `y[i] += x[o] · W_k` for every pair `(i, o, k)`. Differentiable in both.
pub fn sparse_conv_transpose(
    feats: &Tensor,
    weight: &Tensor,
    map: &Arc<KernelMap>,
) -> Result<Tensor> {
    feats.contiguous()?.apply_op2(
        &weight.contiguous()?,
        SparseConvOp {
            map: map.clone(),
            dir: Dir::Transposed,
        },
    )
}

/// The conv of `feats` with `weight` over `map` as a plain tensor, outside the autograd graph
/// (the pre-norm input of [`ConvBnOp`]).
pub(crate) fn sparse_conv_detached(
    feats: &Tensor,
    weight: &Tensor,
    map: &Arc<KernelMap>,
) -> Result<Tensor> {
    feats.contiguous()?.apply_op2_no_bwd(
        &weight.contiguous()?,
        &SparseConvOp {
            map: map.clone(),
            dir: Dir::Conv,
        },
    )
}

/// A conv followed by batch norm (and optionally ReLU) as one autograd node:
/// `(x (N_in, C_in), weight (K³, C_in, C_out), [γ; β] (2, C_out)) -> (N_out, C_out)`.
///
/// The conv output `z` is computed beforehand ([`sparse_conv_detached`], so the statistics can
/// be taken from it) and kept here; the node's backward runs the batch-norm backward into a
/// private buffer and feeds it straight to the conv's input and weight gradients. Compared
/// with a conv node followed by a batch-norm node, candle then never materialises (zero-fills,
/// accumulates into) a gradient tensor for `z`.
pub(crate) struct ConvBnOp {
    pub map: Arc<KernelMap>,
    pub z: Tensor,
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    pub eps: f32,
    pub train: bool,
    pub relu: bool,
}

impl CustomOp3 for ConvBnOp {
    fn name(&self) -> &'static str {
        "sparse-conv3d-batch-norm"
    }

    fn cpu_fwd(
        &self,
        _s1: &CpuStorage,
        l1: &Layout,
        _s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let f = self.map.forward_rules();
        let (ci, co) = check_w(self.name(), l2.dims(), f.kvol)?;
        if l1.dims() != [f.n_in, ci] {
            bail!(
                "{}: features must be ({}, {ci}), got {:?}",
                self.name(),
                f.n_in,
                l1.dims()
            )
        }
        if l3.dims() != [2, co] || self.z.dims() != [f.n_out, co] {
            bail!(
                "{}: batch-norm parameters must be (2, {co}) and the conv output ({}, {co}), got {:?} and {:?}",
                self.name(),
                f.n_out,
                l3.dims(),
                self.z.dims()
            )
        }
        let gb = slice(s3, l3, self.name())?;
        let y = with_f32(&self.z, |z| {
            bn_forward(
                z,
                co,
                &self.mean,
                &self.var,
                self.eps,
                &gb[..co],
                &gb[co..],
                self.relu,
            )
        })?;
        Ok((CpuStorage::F32(y), Shape::from((f.n_out, co))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        gb: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (f, b) = rules(&self.map, Dir::Conv);
        let (ci, co) = check_w(self.name(), w.dims(), f.kvol)?;
        let gb_v = gb.flatten_all()?.to_vec1::<f32>()?;
        let p = BnParams {
            mean: &self.mean,
            var: &self.var,
            eps: self.eps,
            gamma: &gb_v[..co],
            beta: &gb_v[co..],
            train: self.train,
            relu: self.relu,
        };
        let mut dz: Vec<f32> = Vec::with_capacity(f.n_out * co);
        let (dgamma, dbeta) = with_f32(&self.z, |z| {
            with_f32(grad, |g| {
                bn_backward(z, g, co, &p, &mut dz.spare_capacity_mut()[..f.n_out * co])
            })
        })??;
        // SAFETY: `bn_backward` wrote all `n_out · c_out` elements
        unsafe { dz.set_len(f.n_out * co) };
        let dev = x.device();
        let (dx, dw) = if x.track_op() && w.track_op() && fused_backward_applies(ci, co) {
            let (d, e) = with_f32(x, |xd| {
                with_f32(w, |wd| conv_backward_fused(b, xd, ci, &dz, co, wd))
            })??;
            (
                Some(Tensor::from_vec(d, (f.n_in, ci), dev)?),
                Some(Tensor::from_vec(e, (f.kvol, ci, co), dev)?),
            )
        } else {
            let dx = if x.track_op() {
                let d = with_f32(w, |wd| conv_rules(b, &dz, co, wd, ci, true))?;
                Some(Tensor::from_vec(d, (f.n_in, ci), dev)?)
            } else {
                None
            };
            let dw = if w.track_op() {
                let d = with_f32(x, |xd| conv_weight_grad(f, xd, ci, &dz, co))?;
                Some(Tensor::from_vec(d, (f.kvol, ci, co), dev)?)
            } else {
                None
            };
            (dx, dw)
        };
        let dgb = if gb.track_op() {
            Some(Tensor::from_vec([dgamma, dbeta].concat(), (2, co), dev)?)
        } else {
            None
        };
        Ok((dx, dw, dgb))
    }
}
