//! Fused residual `relu(a + b)` with its backward (the ReLU mask applied once, shared by
//! both inputs), replacing candle's add, relu and the relu backward's compare + cast + mul;
//! the FPN head's `a + bias + b` in one pass ([`add_bias_add`]).

use super::bn::dims4;
use super::conv::{dispatch2, slice};
use super::scratch::for_chunks_mut;
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};

const CHUNK: usize = 1 << 14;

struct AddRelu;

fn add_relu<T: WithDType>(a: &[T], b: &[T]) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut y = vec![zero; a.len()];
    for_chunks_mut(&mut y, CHUNK, |i, y| {
        let (a, b) = (&a[i * CHUNK..], &b[i * CHUNK..]);
        for (o, (&u, &v)) in y.iter_mut().zip(a.iter().zip(b)) {
            let s = u + v;
            *o = if s > zero { s } else { zero };
        }
    });
    y
}

fn relu_mask<T: WithDType>(y: &[T], g: &[T]) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut d = vec![zero; y.len()];
    for_chunks_mut(&mut d, CHUNK, |i, d| {
        let (y, g) = (&y[i * CHUNK..], &g[i * CHUNK..]);
        for (o, (&yv, &gv)) in d.iter_mut().zip(y.iter().zip(g)) {
            *o = if yv > zero { gv } else { zero };
        }
    });
    d
}

impl CustomOp2 for AddRelu {
    fn name(&self) -> &'static str {
        "add-relu"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l1.shape() != l2.shape() {
            bail!(
                "add-relu: shapes {:?} and {:?} differ",
                l1.shape(),
                l2.shape()
            )
        }
        let out = dispatch2!(self.name(), s1, l1, s2, l2, |a, b| add_relu(a, b));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = res.apply_op2_no_bwd(&grad.contiguous()?, &ReluMask)?;
        Ok((a.track_op().then(|| d.clone()), b.track_op().then_some(d)))
    }
}

/// `(y, dy) -> dy · [y > 0]`.
struct ReluMask;

impl CustomOp2 for ReluMask {
    fn name(&self) -> &'static str {
        "relu-mask"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l1.shape() != l2.shape() {
            bail!(
                "relu-mask: shapes {:?} and {:?} differ",
                l1.shape(),
                l2.shape()
            )
        }
        let out = dispatch2!(self.name(), s1, l1, s2, l2, |y, g| relu_mask(y, g));
        Ok((out, l1.shape().clone()))
    }
}

/// `relu(a + b)` for two tensors of one shape (f32/f64, CPU), differentiable.
pub fn add_relu_fused(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.contiguous()?.apply_op2(&b.contiguous()?, AddRelu)
}

/// `a + bias[c] + b` for `a`, `b` of one shape `(B, C, H, W)` and `bias (C)`: the FPN
/// head's transposed-conv bias and lateral add in one pass; its backward hands the output
/// gradient to both maps and the per-channel sums to the bias.
struct AddBiasAdd;

fn bias_add2<T: WithDType>(a: &[T], bias: &[T], b: &[T], hw: usize) -> Vec<T> {
    let mut y = vec![T::from_f64(0.0); a.len()];
    let c = bias.len();
    for_chunks_mut(&mut y, hw, |i, y| {
        let (a, b, t) = (&a[i * hw..], &b[i * hw..], bias[i % c]);
        for (o, (&u, &v)) in y.iter_mut().zip(a.iter().zip(b)) {
            *o = u + t + v;
        }
    });
    y
}

/// Per-channel sums of `g (B, C, H·W)`, in f64.
fn channel_sums<T: WithDType>(g: &[T], c: usize, hw: usize) -> Vec<T> {
    let mut s = vec![0f64; c];
    for (i, plane) in g.chunks_exact(hw).enumerate() {
        s[i % c] += plane.iter().map(|v| v.to_f64()).sum::<f64>();
    }
    s.into_iter().map(T::from_f64).collect()
}

impl candle_core::CustomOp3 for AddBiasAdd {
    fn name(&self) -> &'static str {
        "add-bias-add"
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
        let n = self.name();
        let (_, c, hw) = dims4(l1, n)?;
        if l1.shape() != l3.shape() || l2.dims() != [c] {
            bail!(
                "{n}: maps {:?} / {:?} and bias {:?} do not line up",
                l1.shape(),
                l3.shape(),
                l2.shape()
            )
        }
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(_), CpuStorage::F32(_), CpuStorage::F32(_)) => CpuStorage::F32(
                bias_add2(slice(s1, l1, n)?, slice(s2, l2, n)?, slice(s3, l3, n)?, hw),
            ),
            (CpuStorage::F64(_), CpuStorage::F64(_), CpuStorage::F64(_)) => CpuStorage::F64(
                bias_add2(slice(s1, l1, n)?, slice(s2, l2, n)?, slice(s3, l3, n)?, hw),
            ),
            _ => bail!(
                "{n}: only f32 or f64 operands of one dtype are supported, got {:?}, {:?}, {:?}",
                s1.dtype(),
                s2.dtype(),
                s3.dtype()
            ),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        a: &Tensor,
        bias: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let dbias = if bias.track_op() {
            let n = self.name();
            let (_, c, hw) = dims4(grad.layout(), n)?;
            let (gs, gl) = grad.storage_and_layout();
            let candle_core::Storage::Cpu(gs) = &*gs else {
                bail!("{n}: CPU tensors only")
            };
            let t = match gs {
                CpuStorage::F32(_) => Tensor::from_vec(
                    channel_sums(slice::<f32>(gs, gl, n)?, c, hw),
                    c,
                    grad.device(),
                )?,
                CpuStorage::F64(_) => Tensor::from_vec(
                    channel_sums(slice::<f64>(gs, gl, n)?, c, hw),
                    c,
                    grad.device(),
                )?,
                o => bail!("{n}: unsupported dtype {:?}", o.dtype()),
            };
            Some(t)
        } else {
            None
        };
        Ok((
            a.track_op().then(|| grad.clone()),
            dbias,
            b.track_op().then(|| grad.clone()),
        ))
    }
}

/// `a + bias.reshape(1, C, 1, 1) + b` for `a`, `b` of one shape `(B, C, H, W)` and `bias
/// (C)` (f32/f64, CPU), differentiable in all three.
pub fn add_bias_add(a: &Tensor, bias: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.contiguous()?
        .apply_op3(&bias.contiguous()?, &b.contiguous()?, AddBiasAdd)
}
