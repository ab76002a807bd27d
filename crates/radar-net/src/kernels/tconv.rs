//! Transposed convolution whose kernel equals its stride (the FPN's 2 × 2 stride-2
//! up-sampling): every output pixel receives exactly one kernel tap, so the op is one
//! GEMM per image plus a pixel shuffle. Weight layout `(Ci, Co, s, s)` as in PyTorch.

use super::conv::gather_rows;
use super::conv::{dispatch2, slice};
use super::gemm_util::{matmul, outer_parallelism, View};
use super::scratch::{Pooled, Scratch};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use gemm::Parallelism;
use rayon::prelude::*;

/// Geometry of a kernel = stride transposed convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TConvGeom {
    /// Batch size.
    pub b: usize,
    /// Input channels.
    pub ci: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub co: usize,
    /// Kernel size = stride.
    pub s: usize,
}

impl TConvGeom {
    /// From an input `(B, Ci, H, W)` and a weight `(Ci, Co, s, s)`.
    pub fn new(x: &[usize], weight: &[usize]) -> Result<Self> {
        let (&[b, ci, h, w], &[wci, co, kh, kw]) = (x, weight) else {
            bail!("conv_transpose_k_eq_s: expected a (B, C, H, W) input and a (Ci, Co, s, s) weight, got {x:?} and {weight:?}")
        };
        if wci != ci {
            bail!("conv_transpose_k_eq_s: input has {ci} channels but the weight expects {wci}")
        }
        if kh != kw || kh == 0 {
            bail!(
                "conv_transpose_k_eq_s: only square non-empty kernels are supported, got {kh}x{kw}"
            )
        }
        Ok(Self {
            b,
            ci,
            h,
            w,
            co,
            s: kh,
        })
    }
    fn m(&self) -> usize {
        self.co * self.s * self.s
    }
    fn hw(&self) -> usize {
        self.h * self.w
    }
    fn in_img(&self) -> usize {
        self.ci * self.hw()
    }
    fn out_img(&self) -> usize {
        self.m() * self.hw()
    }
    /// Output shape `(B, Co, H·s, W·s)`.
    pub fn out_shape(&self) -> Shape {
        Shape::from((self.b, self.co, self.h * self.s, self.w * self.s))
    }
    /// Floating-point operations of one pass.
    pub fn flops(&self) -> f64 {
        2.0 * (self.b * self.ci * self.m() * self.hw()) as f64
    }
}

/// Pixel index of `y[(co, a, c), (i, j)]` in the output image: `out[co, i·s + a, j·s + c]`.
/// `f(y_index, out_index)` is called for every pair.
fn for_each_pair(g: &TConvGeom, mut f: impl FnMut(usize, usize)) {
    let (s, hw, wo) = (g.s, g.hw(), g.w * g.s);
    for co in 0..g.co {
        for a in 0..s {
            for c in 0..s {
                let yrow = ((co * s + a) * s + c) * hw;
                for i in 0..g.h {
                    let orow = (co * g.h * s + i * s + a) * wo + c;
                    let yr = yrow + i * g.w;
                    for j in 0..g.w {
                        f(yr + j, orow + j * s);
                    }
                }
            }
        }
    }
}

fn scatter<T: WithDType>(g: &TConvGeom, y: &[T], out: &mut [T]) {
    for_each_pair(g, |yi, oi| out[oi] = y[yi]);
}

fn gather<T: WithDType>(g: &TConvGeom, out: &[T], y: &mut [T]) {
    for_each_pair(g, |yi, oi| y[yi] = out[oi]);
}

fn per_image<T, F>(g: &TConvGeom, n_out: usize, n_in: usize, inp: &[T], out: &mut [T], f: F)
where
    T: WithDType,
    F: Fn(&mut Vec<T>, &[T], &mut [T], Parallelism) + Sync,
{
    if g.b > 1 && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(n_out)
            .zip(inp.par_chunks(n_in))
            .for_each_init(Vec::new, |buf, (o, i)| f(buf, i, o, Parallelism::None));
    } else {
        let mut buf = Vec::new();
        for (o, i) in out.chunks_mut(n_out).zip(inp.chunks(n_in)) {
            f(&mut buf, i, o, outer_parallelism());
        }
    }
}

pub(crate) fn fwd<T: WithDType>(g: &TConvGeom, x: &[T], w: &[T]) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut out = vec![zero; g.b * g.out_img()];
    let (m, hw) = (g.m(), g.hw());
    per_image(g, g.out_img(), g.in_img(), x, &mut out, |y, xb, ob, par| {
        y.resize(m * hw, zero);
        matmul(
            m,
            hw,
            g.ci,
            y,
            false,
            View::rm_t(w, m),
            View::rm(xb, hw),
            par,
        );
        scatter(g, y, ob);
    });
    out
}

/// Inference forward into `out` (every element written) with the bias added: one GEMM
/// for the whole batch, then the pixel shuffle.
pub(crate) fn fwd_into<T: Pooled>(g: &TConvGeom, x: &[T], w: &[T], bias: &[T], out: &mut [T]) {
    let (m, hw, s) = (g.m(), g.hw(), g.s);
    let n = g.b * hw;
    let mut xg = Scratch::take(g.ci * n);
    gather_rows(x, g.ci, hw, &mut xg);
    let mut y = Scratch::take(m * n);
    matmul(
        m,
        n,
        g.ci,
        &mut y,
        false,
        View::rm_t(w, m),
        View::rm(&xg, n),
        outer_parallelism(),
    );
    let wo = g.w * s;
    for (b, ob) in out.chunks_exact_mut(g.out_img()).enumerate() {
        for (co, plane) in ob.chunks_exact_mut(g.h * s * wo).enumerate() {
            let bias = bias[co];
            for a in 0..s {
                for c in 0..s {
                    let yrow = &y[((co * s + a) * s + c) * n + b * hw..][..hw];
                    for i in 0..g.h {
                        let orow = &mut plane[(i * s + a) * wo..(i * s + a + 1) * wo];
                        for (j, &v) in yrow[i * g.w..(i + 1) * g.w].iter().enumerate() {
                            orow[j * s + c] = v + bias;
                        }
                    }
                }
            }
        }
    }
}

pub(crate) fn bwd_input<T: WithDType>(g: &TConvGeom, dout: &[T], w: &[T]) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let mut dx = vec![zero; g.b * g.in_img()];
    let (m, hw) = (g.m(), g.hw());
    per_image(
        g,
        g.in_img(),
        g.out_img(),
        dout,
        &mut dx,
        |y, gb, dxb, par| {
            y.resize(m * hw, zero);
            gather(g, gb, y);
            matmul(
                g.ci,
                hw,
                m,
                dxb,
                false,
                View::rm(w, m),
                View::rm(y, hw),
                par,
            );
        },
    );
    dx
}

pub(crate) fn bwd_weight<T: WithDType>(g: &TConvGeom, x: &[T], dout: &[T]) -> Vec<T> {
    let zero = T::from_f64(0.0);
    let (m, hw) = (g.m(), g.hw());
    let run = |images: std::ops::Range<usize>, par: Parallelism| {
        let mut dw = vec![zero; g.ci * m];
        let mut y = vec![zero; m * hw];
        for (i, bi) in images.enumerate() {
            let xb = &x[bi * g.in_img()..(bi + 1) * g.in_img()];
            gather(g, &dout[bi * g.out_img()..(bi + 1) * g.out_img()], &mut y);
            matmul(
                g.ci,
                m,
                hw,
                &mut dw,
                i > 0,
                View::rm(xb, hw),
                View::rm_t(&y, hw),
                par,
            );
        }
        dw
    };
    if g.b > 1 && rayon::current_num_threads() > 1 {
        let nt = rayon::current_num_threads().min(g.b);
        let per = g.b.div_ceil(nt);
        let parts: Vec<Vec<T>> = (0..nt)
            .into_par_iter()
            .map(|t| run(t * per..((t + 1) * per).min(g.b), Parallelism::None))
            .collect();
        let mut parts = parts.into_iter();
        let mut dw = parts.next().unwrap_or_else(|| vec![zero; g.ci * m]);
        for p in parts {
            for (d, s) in dw.iter_mut().zip(&p) {
                *d += *s;
            }
        }
        dw
    } else {
        run(0..g.b, outer_parallelism())
    }
}

struct TConv;

impl CustomOp2 for TConv {
    fn name(&self) -> &'static str {
        "conv-transpose-k-eq-s"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = TConvGeom::new(l1.dims(), l2.dims())?;
        let out = dispatch2!(self.name(), s1, l1, s2, l2, |x, w| fwd(&g, x, w));
        Ok((out, g.out_shape()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = TConvGeom::new(x.dims(), w.dims())?;
        let grad = grad.contiguous()?;
        let dx = if x.track_op() {
            Some(grad.apply_op2_no_bwd(w, &TConvBwdInput { g })?)
        } else {
            None
        };
        let dw = if w.track_op() {
            Some(x.apply_op2_no_bwd(&grad, &TConvBwdWeight { g })?)
        } else {
            None
        };
        Ok((dx, dw))
    }
}

struct TConvBwdInput {
    g: TConvGeom,
}

impl CustomOp2 for TConvBwdInput {
    fn name(&self) -> &'static str {
        "conv-transpose-k-eq-s-bwd-input"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        if l1.shape() != &g.out_shape() || l2.dims() != [g.ci, g.co, g.s, g.s] {
            bail!(
                "{}: gradient {:?} / weight {:?} do not match {g:?}",
                self.name(),
                l1.shape(),
                l2.shape()
            )
        }
        let out = dispatch2!(self.name(), s1, l1, s2, l2, |d, w| bwd_input(g, d, w));
        Ok((out, Shape::from((g.b, g.ci, g.h, g.w))))
    }
}

struct TConvBwdWeight {
    g: TConvGeom,
}

impl CustomOp2 for TConvBwdWeight {
    fn name(&self) -> &'static str {
        "conv-transpose-k-eq-s-bwd-weight"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        if l1.dims() != [g.b, g.ci, g.h, g.w] || l2.shape() != &g.out_shape() {
            bail!(
                "{}: input {:?} / gradient {:?} do not match {g:?}",
                self.name(),
                l1.shape(),
                l2.shape()
            )
        }
        let out = dispatch2!(self.name(), s1, l1, s2, l2, |x, d| bwd_weight(g, x, d));
        Ok((out, Shape::from((g.ci, g.co, g.s, g.s))))
    }
}

/// Transposed convolution with kernel = stride (`weight (Ci, Co, s, s)`), no padding, no
/// bias: `(B, Ci, H, W) -> (B, Co, H·s, W·s)`. f32 or f64, CPU, differentiable.
pub fn conv_transpose_k_eq_s(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    TConvGeom::new(x.dims(), weight.dims())?;
    x.contiguous()?.apply_op2(&weight.contiguous()?, TConv)
}
