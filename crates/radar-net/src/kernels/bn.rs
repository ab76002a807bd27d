//! Fused 2-D batch normalisation (+ optional ReLU) for `(B, C, H, W)` tensors: one op
//! for the per-channel statistics, one for normalise + affine + ReLU, and a hand-written
//! backward (two passes) instead of the ~15 stock candle ops and their backward graph.
//! Accumulation is in f64; planes `(b, c)` are processed in parallel.

use super::conv::slice;
use super::scratch::{for_chunks_mut, map_chunks};
use candle_core::backend::BackendStorage;
use candle_core::{
    bail, CpuStorage, CustomOp1, CustomOp3, DType, Layout, Result, Shape, Tensor, WithDType,
};

/// `(B, C, H·W)` of a `(B, C, H, W)` layout, or an error naming `op`.
pub(super) fn dims4(l: &Layout, op: &str) -> Result<(usize, usize, usize)> {
    match l.dims() {
        &[b, c, h, w] => Ok((b, c, h * w)),
        d => bail!("{op}: expected a (B, C, H, W) tensor, got {d:?}"),
    }
}

/// `(Σ f(x_i, y_i, z_i).0, Σ f(..).1)` over three equal-length slices, accumulated in `T`
/// over 16 independent lanes (vectorisable; a single running sum is latency-bound), the
/// lanes summed in f64.
#[inline]
fn lanes3<T: WithDType>(x: &[T], y: &[T], z: &[T], f: impl Fn(T, T, T) -> (T, T)) -> (f64, f64) {
    const L: usize = 16;
    let zero = T::from_f64(0.0);
    let (mut s, mut t) = ([zero; L], [zero; L]);
    let (xc, yc, zc) = (x.chunks_exact(L), y.chunks_exact(L), z.chunks_exact(L));
    let (xr, yr, zr) = (xc.remainder(), yc.remainder(), zc.remainder());
    for ((a, b), c) in xc.zip(yc).zip(zc) {
        // whole 16-lane loads first: with the slices indexed inside the loop, a select in
        // `f` (the ReLU mask) compiles to masked scalar loads
        let load = |v: &[T]| -> [T; L] { std::array::from_fn(|j| v[j]) };
        let (a, b, c) = (load(a), load(b), load(c));
        for j in 0..L {
            let (u, v) = f(a[j], b[j], c[j]);
            s[j] += u;
            t[j] += v;
        }
    }
    let mut s0: f64 = s.iter().map(|v| v.to_f64()).sum();
    let mut t0: f64 = t.iter().map(|v| v.to_f64()).sum();
    for ((&a, &b), &c) in xr.iter().zip(yr).zip(zr) {
        let (u, v) = f(a, b, c);
        s0 += u.to_f64();
        t0 += v.to_f64();
    }
    (s0, t0)
}

/// Per-channel sums `(Σ f(plane values))` over all planes of a channel.
fn channel_sums<T: WithDType>(
    x: &[T],
    c: usize,
    hw: usize,
    f: impl Fn(usize, &[T]) -> f64 + Sync,
) -> Vec<f64> {
    let per_plane: Vec<f64> = map_chunks(x, hw, |i, p| f(i % c, p));
    let mut out = vec![0.0; c];
    for (i, v) in per_plane.iter().enumerate() {
        out[i % c] += v;
    }
    out
}

/// Batch mean and biased variance per channel of a `(B, C, hw)` tensor (two-pass, f64);
/// `n = B · hw`.
pub(crate) fn channel_stats<T: WithDType>(
    x: &[T],
    c: usize,
    hw: usize,
    n: f64,
) -> (Vec<f64>, Vec<f64>) {
    let zero = T::from_f64(0.0);
    let mean: Vec<f64> = channel_sums(x, c, hw, |_, p| lanes3(p, p, p, |v, _, _| (v, zero)).0)
        .iter()
        .map(|s| s / n)
        .collect();
    let var = channel_sums(x, c, hw, |ch, p| {
        let m = T::from_f64(mean[ch]);
        lanes3(p, p, p, |v, _, _| ((v - m) * (v - m), zero)).0
    })
    .iter()
    .map(|v| v / n)
    .collect();
    (mean, var)
}

/// `(x) -> (2, C)`: batch mean and biased variance per channel (two-pass, f64).
struct ChannelStats;

impl CustomOp1 for ChannelStats {
    fn name(&self) -> &'static str {
        "bn-channel-stats"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, hw) = dims4(l, self.name())?;
        let n = (b * hw) as f64;
        fn run<T: WithDType>(x: &[T], c: usize, hw: usize, n: f64) -> Vec<T> {
            let (mean, var) = channel_stats(x, c, hw, n);
            mean.iter().chain(&var).map(|&v| T::from_f64(v)).collect()
        }
        let out = match s {
            CpuStorage::F32(_) => CpuStorage::F32(run(slice::<f32>(s, l, self.name())?, c, hw, n)),
            CpuStorage::F64(_) => CpuStorage::F64(run(slice::<f64>(s, l, self.name())?, c, hw, n)),
            o => bail!("{}: unsupported dtype {:?}", self.name(), o.dtype()),
        };
        Ok((out, Shape::from((2, c))))
    }
}

/// `(x, gamma, beta) -> relu?(gamma · (x − mean) · invstd + beta)`.
#[derive(Clone)]
struct BnApply {
    mean: Vec<f64>,
    invstd: Vec<f64>,
    relu: bool,
    /// `mean`/`invstd` are the batch statistics of `x` (train mode): the backward then
    /// flows through them too.
    batch_stats: bool,
}

fn apply_plane<T: WithDType>(x: &[T], y: &mut [T], scale: f64, shift: f64, relu: bool) {
    let (s, t) = (T::from_f64(scale), T::from_f64(shift));
    let zero = T::from_f64(0.0);
    if relu {
        for (o, &v) in y.iter_mut().zip(x) {
            let r = v * s + t;
            *o = if r > zero { r } else { zero };
        }
    } else {
        for (o, &v) in y.iter_mut().zip(x) {
            *o = v * s + t;
        }
    }
}

impl BnApply {
    fn fwd<T: WithDType>(&self, x: &[T], gamma: &[T], beta: &[T], c: usize, hw: usize) -> Vec<T> {
        let scale: Vec<f64> = (0..c).map(|i| gamma[i].to_f64() * self.invstd[i]).collect();
        let shift: Vec<f64> = (0..c)
            .map(|i| beta[i].to_f64() - self.mean[i] * scale[i])
            .collect();
        let mut y = vec![T::from_f64(0.0); x.len()];
        for_chunks_mut(&mut y, hw, |i, yp| {
            let xp = &x[i * hw..(i + 1) * hw];
            apply_plane(xp, yp, scale[i % c], shift[i % c], self.relu);
        });
        y
    }
}

impl CustomOp3 for BnApply {
    fn name(&self) -> &'static str {
        "bn-apply"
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
        let (_, c, hw) = dims4(l1, self.name())?;
        if l2.dims() != [c] || l3.dims() != [c] || self.mean.len() != c || self.invstd.len() != c {
            bail!(
                "{}: {c} channels but gamma {:?}, beta {:?}",
                self.name(),
                l2.dims(),
                l3.dims()
            )
        }
        let n = self.name();
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(_), CpuStorage::F32(_), CpuStorage::F32(_)) => {
                CpuStorage::F32(self.fwd(
                    slice::<f32>(s1, l1, n)?,
                    slice(s2, l2, n)?,
                    slice(s3, l3, n)?,
                    c,
                    hw,
                ))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_), CpuStorage::F64(_)) => {
                CpuStorage::F64(self.fwd(
                    slice::<f64>(s1, l1, n)?,
                    slice(s2, l2, n)?,
                    slice(s3, l3, n)?,
                    c,
                    hw,
                ))
            }
            _ => bail!("{n}: x, gamma and beta must all be f32 or all f64"),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        // [Σ dy', Σ dy'·xhat] per channel, dy' = dy masked by the ReLU
        let sums = x.apply_op3_no_bwd(
            res,
            &grad,
            &BnBwd {
                op: self.clone(),
                stage: BwdStage::Sums,
            },
        )?;
        let dbeta = sums.get(0)?;
        let dgamma = sums.get(1)?;
        let dx = if x.track_op() {
            let g = gamma.to_dtype(DType::F64)?.to_vec1::<f64>()?;
            let s = sums.to_dtype(DType::F64)?.to_vec2::<f64>()?;
            let (Some(sdy), Some(sdyx)) = (s.first(), s.get(1)) else {
                bail!("bn-apply bwd: bad sums shape")
            };
            let stage = BwdStage::Input {
                gamma: g,
                sum_dy: sdy.clone(),
                sum_dy_xhat: sdyx.clone(),
            };
            Some(x.apply_op3_no_bwd(
                res,
                &grad,
                &BnBwd {
                    op: self.clone(),
                    stage,
                },
            )?)
        } else {
            None
        };
        Ok((
            dx,
            gamma.track_op().then_some(dgamma),
            beta.track_op().then_some(dbeta),
        ))
    }
}

#[derive(Clone)]
enum BwdStage {
    Sums,
    Input {
        gamma: Vec<f64>,
        sum_dy: Vec<f64>,
        sum_dy_xhat: Vec<f64>,
    },
}

/// `(x, y, dy) -> sums (2, C)` or `dx`, per [`BwdStage`].
struct BnBwd {
    op: BnApply,
    stage: BwdStage,
}

/// Backward sums of a (ReLU-masked when `relu`: the mask is `y > 0`) batch norm with
/// statistics `mean`/`invstd`: `(Σ d, Σ d · xhat)` per channel, `d` = `dy` masked.
#[allow(clippy::too_many_arguments)]
pub(crate) fn bwd_sums<T: WithDType>(
    x: &[T],
    y: &[T],
    dy: &[T],
    mean: &[f64],
    invstd: &[f64],
    relu: bool,
    c: usize,
    hw: usize,
) -> (Vec<f64>, Vec<f64>) {
    let zero = T::from_f64(0.0);
    let per: Vec<(f64, f64)> = map_chunks(x, hw, |i, xp| {
        let r = i * hw..(i + 1) * hw;
        let (yp, gp) = (&y[r.clone()], &dy[r]);
        let (m, is) = (mean[i % c], invstd[i % c]);
        let mt = T::from_f64(m);
        let (s0, s1) = if relu {
            match masked_sums_f32(xp, yp, gp, m) {
                Some(v) => v,
                None => lanes3(xp, yp, gp, |xv, yv, g| {
                    let d = if yv > zero { g } else { zero };
                    (d, d * (xv - mt))
                }),
            }
        } else {
            lanes3(xp, yp, gp, |xv, _, g| (g, g * (xv - mt)))
        };
        (s0, s1 * is)
    });
    let (mut s0, mut s1) = (vec![0.0; c], vec![0.0; c]);
    for (i, (a, b)) in per.iter().enumerate() {
        s0[i % c] += a;
        s1[i % c] += b;
    }
    (s0, s1)
}

/// `(Σ d, Σ d · (x − m))` with `d = dy · [y > 0]` over one plane, with AVX-512 for f32
/// (`None` for other types or CPUs: the portable loop's select compiles to scalar
/// masked loads).
fn masked_sums_f32<T: WithDType>(x: &[T], y: &[T], dy: &[T], m: f64) -> Option<(f64, f64)> {
    if T::DTYPE != DType::F32 || !super::direct::available() {
        return None;
    }
    let n = x.len();
    if y.len() != n || dy.len() != n {
        return None;
    }
    // SAFETY: T is f32 (checked above), so the slices are f32 slices of length n.
    let cast = |v: &[T]| unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<f32>(), n) };
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: AVX-512F availability was checked above.
        Some(unsafe { avx512_masked_sums(cast(x), cast(y), cast(dy), m as f32) })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (cast, m);
        None
    }
}

/// # Safety
/// AVX-512F must be available; the three slices must have one length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn avx512_masked_sums(x: &[f32], y: &[f32], g: &[f32], m: f32) -> (f64, f64) {
    use std::arch::x86_64::*;
    let n = x.len().min(y.len()).min(g.len());
    let full = n / 16 * 16;
    let zero = _mm512_setzero_ps();
    let mv = _mm512_set1_ps(m);
    let (mut s, mut t) = (zero, zero);
    let mut i = 0;
    while i < full {
        // SAFETY: i + 16 <= n for all three slices.
        let (xv, yv, gv) = unsafe {
            (
                _mm512_loadu_ps(x.as_ptr().add(i)),
                _mm512_loadu_ps(y.as_ptr().add(i)),
                _mm512_loadu_ps(g.as_ptr().add(i)),
            )
        };
        let k = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(yv, zero);
        let d = _mm512_maskz_mov_ps(k, gv);
        s = _mm512_add_ps(s, d);
        t = _mm512_fmadd_ps(d, _mm512_sub_ps(xv, mv), t);
        i += 16;
    }
    let mut lanes = [0f32; 16];
    let mut tl = [0f32; 16];
    // SAFETY: both arrays hold 16 f32.
    unsafe {
        _mm512_storeu_ps(lanes.as_mut_ptr(), s);
        _mm512_storeu_ps(tl.as_mut_ptr(), t);
    }
    let mut s0: f64 = lanes.iter().map(|&v| f64::from(v)).sum();
    let mut t0: f64 = tl.iter().map(|&v| f64::from(v)).sum();
    for j in full..n {
        if y[j] > 0.0 {
            s0 += f64::from(g[j]);
            t0 += f64::from(g[j] * (x[j] - m));
        }
    }
    (s0, t0)
}

/// What the input gradient of a batch norm needs besides the tensors: statistics,
/// `gamma`, the backward sums of [`bwd_sums`], the count `n = B · hw`.
pub(crate) struct BwdCoef<'a> {
    pub mean: &'a [f64],
    pub invstd: &'a [f64],
    pub gamma: &'a [f64],
    pub sum_dy: &'a [f64],
    pub sum_dy_xhat: &'a [f64],
    pub n: f64,
    /// The statistics are the batch's own (train mode): the gradient flows through them.
    pub batch_stats: bool,
    pub relu: bool,
}

impl BwdCoef<'_> {
    /// `dx` of one plane of channel `ch` (`dx` may be written while `dy` is read at the
    /// same index only through [`BwdCoef::plane_in_place`]).
    #[inline]
    fn plane<T: WithDType>(&self, ch: usize, xp: &[T], yp: &[T], gp: &[T], dxp: &mut [T]) {
        let zero = T::from_f64(0.0);
        let relu = self.relu;
        let is = self.invstd[ch];
        let kt = T::from_f64(self.gamma[ch] * is);
        if self.batch_stats {
            // dx = k (d - mean(d) - xhat · mean(d · xhat)), xhat = (x - m) · is
            let (mdy, mdyx) = (self.sum_dy[ch] / self.n, self.sum_dy_xhat[ch] / self.n);
            let (mt, c0, c1) = (
                T::from_f64(self.mean[ch]),
                T::from_f64(mdy),
                T::from_f64(is * mdyx),
            );
            for (o, ((&xv, &yv), &g)) in dxp.iter_mut().zip(xp.iter().zip(yp).zip(gp)) {
                let d = if !relu || yv > zero { g } else { zero };
                *o = kt * (d - c0 - (xv - mt) * c1);
            }
        } else {
            for (o, (&yv, &g)) in dxp.iter_mut().zip(yp.iter().zip(gp)) {
                let d = if !relu || yv > zero { g } else { zero };
                *o = kt * d;
            }
        }
    }

    /// As [`BwdCoef::plane`] with `dy` overwritten by `dx`.
    #[inline]
    fn plane_in_place<T: WithDType>(&self, ch: usize, xp: &[T], yp: &[T], gp: &mut [T]) {
        let zero = T::from_f64(0.0);
        let relu = self.relu;
        let is = self.invstd[ch];
        let kt = T::from_f64(self.gamma[ch] * is);
        let (mdy, mdyx) = if self.batch_stats {
            (self.sum_dy[ch] / self.n, self.sum_dy_xhat[ch] / self.n)
        } else {
            (0.0, 0.0)
        };
        let (mt, c0, c1) = (
            T::from_f64(self.mean[ch]),
            T::from_f64(mdy),
            T::from_f64(is * mdyx),
        );
        for (g, (&xv, &yv)) in gp.iter_mut().zip(xp.iter().zip(yp)) {
            let d = if !relu || yv > zero { *g } else { zero };
            *g = kt * (d - c0 - (xv - mt) * c1);
        }
    }

    /// `dx` of a `(B, C, hw)` batch into `dx` (every element written).
    pub(crate) fn input<T: WithDType>(
        &self,
        x: &[T],
        y: &[T],
        dy: &[T],
        c: usize,
        hw: usize,
        dx: &mut [T],
    ) {
        for_chunks_mut(dx, hw, |i, dxp| {
            let r = i * hw..(i + 1) * hw;
            self.plane(i % c, &x[r.clone()], &y[r.clone()], &dy[r], dxp);
        });
    }

    /// `dx` of a `(B, C, hw)` batch written over `dy`.
    pub(crate) fn input_in_place<T: WithDType>(
        &self,
        x: &[T],
        y: &[T],
        dy: &mut [T],
        c: usize,
        hw: usize,
    ) {
        for_chunks_mut(dy, hw, |i, gp| {
            let r = i * hw..(i + 1) * hw;
            self.plane_in_place(i % c, &x[r.clone()], &y[r], gp);
        });
    }
}

impl BnBwd {
    fn run<T: WithDType>(
        &self,
        x: &[T],
        y: &[T],
        dy: &[T],
        b: usize,
        c: usize,
        hw: usize,
    ) -> Vec<T> {
        let relu = self.op.relu;
        let (mean, invstd) = (&self.op.mean[..], &self.op.invstd[..]);
        match &self.stage {
            BwdStage::Sums => {
                let (s0, s1) = bwd_sums(x, y, dy, mean, invstd, relu, c, hw);
                s0.iter().chain(&s1).map(|&v| T::from_f64(v)).collect()
            }
            BwdStage::Input {
                gamma,
                sum_dy,
                sum_dy_xhat,
            } => {
                let coef = BwdCoef {
                    mean,
                    invstd,
                    gamma,
                    sum_dy,
                    sum_dy_xhat,
                    n: (b * hw) as f64,
                    batch_stats: self.op.batch_stats,
                    relu,
                };
                let mut dx = vec![T::from_f64(0.0); x.len()];
                coef.input(x, y, dy, c, hw, &mut dx);
                dx
            }
        }
    }
}

impl CustomOp3 for BnBwd {
    fn name(&self) -> &'static str {
        "bn-apply-bwd"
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
        let (b, c, hw) = dims4(l1, self.name())?;
        if l2.shape() != l1.shape() || l3.shape() != l1.shape() {
            bail!(
                "{}: x {:?}, y {:?}, dy {:?} differ",
                self.name(),
                l1.shape(),
                l2.shape(),
                l3.shape()
            )
        }
        let n = self.name();
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(_), CpuStorage::F32(_), CpuStorage::F32(_)) => {
                CpuStorage::F32(self.run(
                    slice::<f32>(s1, l1, n)?,
                    slice(s2, l2, n)?,
                    slice(s3, l3, n)?,
                    b,
                    c,
                    hw,
                ))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_), CpuStorage::F64(_)) => {
                CpuStorage::F64(self.run(
                    slice::<f64>(s1, l1, n)?,
                    slice(s2, l2, n)?,
                    slice(s3, l3, n)?,
                    b,
                    c,
                    hw,
                ))
            }
            _ => bail!("{n}: operands must all be f32 or all f64"),
        };
        let shape = match self.stage {
            BwdStage::Sums => Shape::from((2, c)),
            BwdStage::Input { .. } => l1.shape().clone(),
        };
        Ok((out, shape))
    }
}

/// Train-mode batch norm (+ ReLU when `relu`): returns `(y, batch_mean, batch_var)`, the
/// variance biased (divided by B·H·W), both `(C,)` and detached. Differentiable in `x`,
/// `gamma`, `beta` (through the batch statistics, as PyTorch).
pub fn batch_norm_train(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<(Tensor, Tensor, Tensor)> {
    let x = x.contiguous()?;
    let stats = x.apply_op1_no_bwd(&ChannelStats)?;
    let s = stats.to_dtype(DType::F64)?.to_vec2::<f64>()?;
    let (Some(mean), Some(var)) = (s.first(), s.get(1)) else {
        bail!("batch_norm_train: bad statistics shape")
    };
    let invstd = var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect();
    let op = BnApply {
        mean: mean.clone(),
        invstd,
        relu,
        batch_stats: true,
    };
    let y = x.apply_op3(gamma, beta, op)?;
    Ok((y, stats.get(0)?, stats.get(1)?))
}

/// Eval-mode batch norm (+ ReLU) with the given running statistics (treated as
/// constants). Differentiable in `x`, `gamma`, `beta`.
pub fn batch_norm_eval(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    running_mean: &Tensor,
    running_var: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<Tensor> {
    let mean = running_mean.to_dtype(DType::F64)?.to_vec1::<f64>()?;
    let invstd = running_var
        .to_dtype(DType::F64)?
        .to_vec1::<f64>()?
        .iter()
        .map(|v| 1.0 / (v + eps).sqrt())
        .collect();
    x.contiguous()?.apply_op3(
        gamma,
        beta,
        BnApply {
            mean,
            invstd,
            relu,
            batch_stats: false,
        },
    )
}
