//! Fused residual `relu(a + b)` with its backward (the ReLU mask applied once, shared by
//! both inputs), replacing candle's add, relu and the relu backward's compare + cast + mul.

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
