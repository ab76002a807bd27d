//! Generalised-mean pooling `y[b, c] = (mean_{h,w} max(x, eps)^p)^(1/p)` with a learnable
//! exponent `p` as one autograd node (the train-mode head): candle's graph for it is a
//! maximum, a logarithm, a broadcast multiply, an exponential and a mean, each a fresh
//! tensor, and as many backward ops with their gradient sums. Here the forward keeps
//! `ln max(x, eps)` and `max(x, eps)^p` per element and the backward is one pass over
//! them (no transcendental functions), the per-plane sums in f64.

use super::bn::dims4;
use super::conv::slice;
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;
use std::sync::Mutex;

/// Element types of the pooling: `ln u` and `u^p` in the element type.
pub(crate) trait GemElem: WithDType {
    /// `(ln u, u^p)` for `u = max(v, eps)`.
    fn ln_pow(v: Self, p: Self, eps: Self) -> (Self, Self);
}

impl GemElem for f32 {
    #[inline]
    fn ln_pow(v: f32, p: f32, eps: f32) -> (f32, f32) {
        let l = v.max(eps).ln();
        (l, (p * l).exp())
    }
}

impl GemElem for f64 {
    #[inline]
    fn ln_pow(v: f64, p: f64, eps: f64) -> (f64, f64) {
        let l = v.max(eps).ln();
        (l, (p * l).exp())
    }
}

/// What the backward needs: `ln u`, `u^p` per element, the plane means `m`.
struct Saved<T> {
    lnu: Vec<T>,
    up: Vec<T>,
    m: Vec<f64>,
}

struct GemOp<T> {
    eps: f64,
    saved: Mutex<Option<Saved<T>>>,
}

/// `f(i, a_i, b_i, c_i)` over the planes of `n` elements of three buffers, collected in
/// order: on the rayon pool when it has several threads, else on the calling thread.
fn per_plane<T, R, F>(n: usize, a: &mut [T], b: &mut [T], c: &[T], f: F) -> Vec<R>
where
    T: Send + Sync,
    R: Send,
    F: Fn(usize, &mut [T], &mut [T], &[T]) -> R + Sync + Send,
{
    if rayon::current_num_threads() > 1 {
        a.par_chunks_mut(n)
            .zip(b.par_chunks_mut(n))
            .zip(c.par_chunks(n))
            .enumerate()
            .map(|(i, ((a, b), c))| f(i, a, b, c))
            .collect()
    } else {
        a.chunks_mut(n)
            .zip(b.chunks_mut(n))
            .zip(c.chunks(n))
            .enumerate()
            .map(|(i, ((a, b), c))| f(i, a, b, c))
            .collect()
    }
}

impl<T: GemElem> GemOp<T> {
    fn forward(&self, x: &[T], planes: usize, p: f64) -> Vec<T> {
        let n = x.len() / planes.max(1);
        let zero = T::from_f64(0.0);
        let (mut lnu, mut up) = (vec![zero; x.len()], vec![zero; x.len()]);
        let (pt, et) = (T::from_f64(p), T::from_f64(self.eps));
        let m = per_plane(n, &mut lnu, &mut up, x, |_, l, u, xs| {
            let mut s = 0f64;
            for ((l, u), &v) in l.iter_mut().zip(u.iter_mut()).zip(xs) {
                (*l, *u) = T::ln_pow(v, pt, et);
                s += u.to_f64();
            }
            s / n as f64
        });
        let y = m.iter().map(|&m| T::from_f64(m.powf(1.0 / p))).collect();
        if let Ok(mut s) = self.saved.lock() {
            *s = Some(Saved { lnu, up, m });
        }
        y
    }

    /// `(dx, dp)` for the output gradient `g` (one value per plane).
    fn backward(&self, x: &[T], p: f64, g: &[T]) -> Result<(Vec<T>, T)> {
        let guard = match self.saved.lock() {
            Ok(s) => s,
            Err(_) => bail!("gem: saved state poisoned by an earlier panic"),
        };
        let Some(s) = guard.as_ref() else {
            bail!("gem: backward before forward")
        };
        let planes = s.m.len();
        if g.len() != planes || x.len() != s.up.len() {
            bail!(
                "gem: gradient of {} planes / input of {} values do not match the forward ({planes} planes, {} values)",
                g.len(),
                x.len(),
                s.up.len()
            )
        }
        let n = x.len() / planes.max(1);
        let zero = T::from_f64(0.0);
        let et = T::from_f64(self.eps);
        let mut dx = vec![zero; x.len()];
        // the planes' `Σ u^p ln u`, with dx written on the way
        let sums: Vec<f64> = {
            let f = |i: usize, d: &mut [T], xs: &[T]| {
                let (lnu, up) = (&s.lnu[i * n..(i + 1) * n], &s.up[i * n..(i + 1) * n]);
                let m = s.m[i];
                let y = m.powf(1.0 / p);
                // dy/dx = (1/n) m^(1/p - 1) u^(p - 1) where x > eps
                let coef = T::from_f64(g[i].to_f64() * y / (n as f64 * m));
                let mut acc = 0f64;
                for (((d, &v), &l), &u) in d.iter_mut().zip(xs).zip(lnu).zip(up) {
                    *d = if v > et { coef * u / v } else { zero };
                    acc += (u * l).to_f64();
                }
                acc
            };
            if rayon::current_num_threads() > 1 {
                dx.par_chunks_mut(n)
                    .zip(x.par_chunks(n))
                    .enumerate()
                    .map(|(i, (d, xs))| f(i, d, xs))
                    .collect()
            } else {
                dx.chunks_mut(n)
                    .zip(x.chunks(n))
                    .enumerate()
                    .map(|(i, (d, xs))| f(i, d, xs))
                    .collect()
            }
        };
        // dy/dp = y · (−ln m / p² + Σ u^p ln u / (p · n · m))
        let dp: f64 = (0..planes)
            .map(|i| {
                let m = s.m[i];
                let y = m.powf(1.0 / p);
                g[i].to_f64() * y * (-m.ln() / (p * p) + sums[i] / (p * n as f64 * m))
            })
            .sum();
        Ok((dx, T::from_f64(dp)))
    }
}

fn exponent<T: WithDType>(s: &CpuStorage, l: &Layout) -> Result<f64> {
    let p = slice::<T>(s, l, "gem")?;
    match p {
        [p] => Ok(p.to_f64()),
        _ => bail!("gem: the exponent must hold one value, got {}", p.len()),
    }
}

impl<T: GemElem> CustomOp2 for GemOp<T> {
    fn name(&self) -> &'static str {
        "gem"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, c, hw) = dims4(l1, self.name())?;
        if s1.dtype() != T::DTYPE || s2.dtype() != T::DTYPE {
            bail!(
                "gem: built for {:?}, got {:?} and {:?}",
                T::DTYPE,
                s1.dtype(),
                s2.dtype()
            )
        }
        if hw == 0 {
            bail!("gem: empty feature map ({:?})", l1.dims())
        }
        let p = exponent::<T>(s2, l2)?;
        let y = self.forward(slice::<T>(s1, l1, self.name())?, b * c, p);
        Ok((T::to_cpu_storage_owned(y), Shape::from((b, c))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (xs, xl) = x.storage_and_layout();
        let (ps, pl) = p.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let (
            candle_core::Storage::Cpu(xs),
            candle_core::Storage::Cpu(ps),
            candle_core::Storage::Cpu(gs),
        ) = (&*xs, &*ps, &*gs)
        else {
            bail!("gem: CPU tensors only")
        };
        let pv = exponent::<T>(ps, pl)?;
        let (dx, dp) = self.backward(
            slice::<T>(xs, xl, self.name())?,
            pv,
            slice::<T>(gs, gl, self.name())?,
        )?;
        let dev = x.device();
        let dx = x
            .track_op()
            .then(|| Tensor::from_vec(dx, x.dims(), dev))
            .transpose()?;
        let dp = p
            .track_op()
            .then(|| Tensor::from_vec(vec![dp], p.dims(), dev))
            .transpose()?;
        Ok((dx, dp))
    }
}

/// GeM pooling of `x (B, C, H, W)` with the exponent `p` (one value, any shape) and
/// clamp `eps`: `(B, C)`, differentiable in `x` and `p` (a gradient of zero where
/// `x <= eps`). f32/f64 CPU tensors.
pub fn gem_pool(x: &Tensor, p: &Tensor, eps: f64) -> Result<Tensor> {
    let x = x.contiguous()?;
    let p = p.contiguous()?;
    match x.dtype() {
        candle_core::DType::F32 => x.apply_op2(
            &p,
            GemOp::<f32> {
                eps,
                saved: Mutex::new(None),
            },
        ),
        candle_core::DType::F64 => x.apply_op2(
            &p,
            GemOp::<f64> {
                eps,
                saved: Mutex::new(None),
            },
        ),
        d => bail!("gem_pool: only f32 and f64 are supported, got {d:?}"),
    }
}
