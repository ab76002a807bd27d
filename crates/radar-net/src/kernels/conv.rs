//! Cylindrical convolution: circular padding along the width (azimuth), zero padding
//! along the height (range), square kernel, equal stride on both axes, no bias.
//!
//! Forward, backward-input and backward-weight are im2col/col2im + GEMM (`gemm` crate),
//! with the circular padding fused into the index maps (no padded copy of the input is
//! ever made). Images of a batch run in parallel on rayon; a batch of one parallelises
//! inside the GEMM instead.

use super::gemm_util::{matmul, outer_parallelism, View};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use gemm::Parallelism;
use rayon::prelude::*;

/// Geometry of one cylindrical convolution, validated against the operand shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CylConvGeom {
    /// Batch size.
    pub b: usize,
    /// Input channels.
    pub ci: usize,
    /// Input height (range bins).
    pub h: usize,
    /// Input width (azimuths).
    pub w: usize,
    /// Output channels.
    pub co: usize,
    /// Kernel size (square).
    pub k: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Padding: circular along the width, zeros along the height.
    pub pad: usize,
    /// Output height.
    pub ho: usize,
    /// Output width.
    pub wo: usize,
}

impl CylConvGeom {
    /// Geometry from an input shape `(B, Ci, H, W)` and a weight shape `(Co, Ci, k, k)`.
    pub fn new(x: &[usize], weight: &[usize], stride: usize, pad: usize) -> Result<Self> {
        let (&[b, ci, h, w], &[co, wci, kh, kw]) = (x, weight) else {
            bail!("cyl_conv2d: expected a (B, C, H, W) input and a (Co, Ci, k, k) weight, got {x:?} and {weight:?}")
        };
        if wci != ci {
            bail!("cyl_conv2d: input has {ci} channels but the weight expects {wci} ({x:?} vs {weight:?})")
        }
        if kh != kw || kh == 0 {
            bail!("cyl_conv2d: only square non-empty kernels are supported, got {kh}x{kw}")
        }
        if stride == 0 {
            bail!("cyl_conv2d: stride must be at least 1")
        }
        if pad > w {
            bail!("cyl_conv2d: circular padding {pad} exceeds the input width {w}")
        }
        let k = kh;
        if h + 2 * pad < k || w + 2 * pad < k || h == 0 || w == 0 {
            bail!("cyl_conv2d: input {h}x{w} with padding {pad} is smaller than the kernel {k}x{k}")
        }
        let ho = (h + 2 * pad - k) / stride + 1;
        let wo = (w + 2 * pad - k) / stride + 1;
        Ok(Self {
            b,
            ci,
            h,
            w,
            co,
            k,
            stride,
            pad,
            ho,
            wo,
        })
    }

    /// Rows of the im2col matrix (`Ci · k · k`).
    pub fn kdim(&self) -> usize {
        self.ci * self.k * self.k
    }
    /// Output pixels per image.
    pub fn npix(&self) -> usize {
        self.ho * self.wo
    }
    fn in_img(&self) -> usize {
        self.ci * self.h * self.w
    }
    fn out_img(&self) -> usize {
        self.co * self.npix()
    }
    /// A 1×1 stride-1 convolution reads the input as its own im2col matrix.
    fn is_pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.pad == 0
    }
    /// Output shape `(B, Co, Ho, Wo)`.
    pub fn out_shape(&self) -> Shape {
        Shape::from((self.b, self.co, self.ho, self.wo))
    }
    /// Floating-point operations of one pass (forward, or either backward).
    pub fn flops(&self) -> f64 {
        2.0 * (self.b * self.co * self.npix() * self.kdim()) as f64
    }
    /// Width index read by output column `ow` for kernel column `kw` (circular).
    fn src_col(&self, ow: usize, kw: usize) -> usize {
        let j = ow * self.stride + kw + self.w - self.pad; // j >= 0 as pad <= w
        j % self.w
    }
    /// Output columns `[lo, hi)` whose kernel column `kw` reads inside `[0, w)` without
    /// wrapping, and the input column read by `lo`.
    fn interior(&self, kw: usize) -> (usize, usize, usize) {
        let s = self.stride;
        let lo = if kw < self.pad {
            (self.pad - kw).div_ceil(s)
        } else {
            0
        };
        let hi = match (self.w - 1 + self.pad).checked_sub(kw) {
            Some(last) => (last / s + 1).min(self.wo),
            None => 0,
        };
        if lo >= hi {
            return (0, 0, 0);
        }
        (lo, hi, lo * s + kw - self.pad)
    }
    /// Height index read by output row `oh` for kernel row `kh`, `None` in the zero padding.
    fn src_row(&self, oh: usize, kh: usize) -> Option<usize> {
        (oh * self.stride + kh)
            .checked_sub(self.pad)
            .filter(|&i| i < self.h)
    }
}

/// im2col of one image: `col[(ci, kh, kw), (oh, ow)]`, circular in width, zero in height.
fn im2col<T: WithDType>(g: &CylConvGeom, x: &[T], col: &mut [T]) {
    let (k, npix, hw) = (g.k, g.npix(), g.h * g.w);
    let zero = T::from_f64(0.0);
    for ci in 0..g.ci {
        let xc = &x[ci * hw..(ci + 1) * hw];
        for kh in 0..k {
            for kw in 0..k {
                let row = &mut col[((ci * k + kh) * k + kw) * npix..][..npix];
                for oh in 0..g.ho {
                    let dst = &mut row[oh * g.wo..(oh + 1) * g.wo];
                    match g.src_row(oh, kh) {
                        None => dst.fill(zero),
                        Some(ih) => {
                            let src = &xc[ih * g.w..(ih + 1) * g.w];
                            if g.stride == 1 {
                                // contiguous runs: [start..w) then wrap to [0..)
                                let start = g.src_col(0, kw);
                                let first = (g.w - start).min(g.wo);
                                dst[..first].copy_from_slice(&src[start..start + first]);
                                let mut done = first;
                                while done < g.wo {
                                    let n = (g.wo - done).min(g.w);
                                    dst[done..done + n].copy_from_slice(&src[..n]);
                                    done += n;
                                }
                            } else {
                                let (lo, hi, j0) = g.interior(kw);
                                for (d, v) in dst[lo..hi]
                                    .iter_mut()
                                    .zip(src[j0..].iter().step_by(g.stride))
                                {
                                    *d = *v;
                                }
                                for ow in (0..lo).chain(hi..g.wo) {
                                    dst[ow] = src[g.src_col(ow, kw)];
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// col2im of one image: `dx += scatter(dcol)` along the same index maps as [`im2col`].
fn col2im_add<T: WithDType>(g: &CylConvGeom, dcol: &[T], dx: &mut [T]) {
    let (k, npix, hw) = (g.k, g.npix(), g.h * g.w);
    for ci in 0..g.ci {
        let xc = &mut dx[ci * hw..(ci + 1) * hw];
        for kh in 0..k {
            for kw in 0..k {
                let row = &dcol[((ci * k + kh) * k + kw) * npix..][..npix];
                for oh in 0..g.ho {
                    let Some(ih) = g.src_row(oh, kh) else {
                        continue;
                    };
                    let src = &row[oh * g.wo..(oh + 1) * g.wo];
                    let dst = &mut xc[ih * g.w..(ih + 1) * g.w];
                    if g.stride == 1 {
                        let start = g.src_col(0, kw);
                        let first = (g.w - start).min(g.wo);
                        for (d, s) in dst[start..start + first].iter_mut().zip(&src[..first]) {
                            *d += *s;
                        }
                        let mut done = first;
                        while done < g.wo {
                            let n = (g.wo - done).min(g.w);
                            for (d, s) in dst[..n].iter_mut().zip(&src[done..done + n]) {
                                *d += *s;
                            }
                            done += n;
                        }
                    } else {
                        let (lo, hi, j0) = g.interior(kw);
                        for (d, v) in dst[j0..].iter_mut().step_by(g.stride).zip(&src[lo..hi]) {
                            *d += *v;
                        }
                        for ow in (0..lo).chain(hi..g.wo) {
                            dst[g.src_col(ow, kw)] += src[ow];
                        }
                    }
                }
            }
        }
    }
}

/// Padded copy of one image, `(Ci, H + 2p, W + 2p)`: circular along the width, zeros
/// along the height.
fn pad_image<T: WithDType>(g: &CylConvGeom, x: &[T], xp: &mut Vec<T>) {
    let (p, hp, wp, hw) = (g.pad, g.h + 2 * g.pad, g.w + 2 * g.pad, g.h * g.w);
    let zero = T::from_f64(0.0);
    xp.clear();
    xp.resize(g.ci * hp * wp, zero);
    for ci in 0..g.ci {
        let xc = &x[ci * hw..(ci + 1) * hw];
        for ih in 0..g.h {
            let src = &xc[ih * g.w..(ih + 1) * g.w];
            let dst = &mut xp[(ci * hp + ih + p) * wp..][..wp];
            dst[p..p + g.w].copy_from_slice(src);
            dst[..p].copy_from_slice(&src[g.w - p..]);
            dst[p + g.w..].copy_from_slice(&src[..p]);
        }
    }
}

/// Stride-1 forward of one image without im2col: `k²` GEMMs, one per kernel tap, each
/// reading a shifted strided view of the padded image (`Co × Ci` times `Ci × N'`) and
/// accumulating into `acc` (`Co × N'`, rows of the padded width), then compacted to `ob`.
fn fwd_shifted<T: WithDType>(
    g: &CylConvGeom,
    xb: &[T],
    w: &[T],
    ob: &mut [T],
    xp: &mut Vec<T>,
    acc: &mut Vec<T>,
    par: Parallelism,
) {
    let (k, hp, wp) = (g.k, g.h + 2 * g.pad, g.w + 2 * g.pad);
    let n = (g.ho - 1) * wp + g.wo;
    pad_image(g, xb, xp);
    acc.resize(g.co * n, T::from_f64(0.0));
    let kk = k * k;
    for kh in 0..k {
        for kw in 0..k {
            let tap = kh * k + kw;
            let lhs = View {
                data: &w[tap..],
                rs: g.ci * kk,
                cs: kk,
            };
            let rhs = View {
                data: &xp[kh * wp + kw..],
                rs: hp * wp,
                cs: 1,
            };
            matmul(g.co, n, g.ci, acc, tap > 0, lhs, rhs, par);
        }
    }
    let npix = g.npix();
    for co in 0..g.co {
        let src = &acc[co * n..];
        let dst = &mut ob[co * npix..(co + 1) * npix];
        for oh in 0..g.ho {
            dst[oh * g.wo..(oh + 1) * g.wo].copy_from_slice(&src[oh * wp..oh * wp + g.wo]);
        }
    }
}

fn parallel_batch(b: usize) -> bool {
    b > 1 && rayon::current_num_threads() > 1
}

/// Forward: `out[b] = W (Co × CiKK) · im2col(x[b])`; stride-1 kernels larger than 1 use
/// shifted GEMMs over a padded copy instead of im2col.
pub(crate) fn fwd<T: WithDType>(g: &CylConvGeom, x: &[T], w: &[T]) -> Vec<T> {
    let mut out = vec![T::from_f64(0.0); g.b * g.out_img()];
    let (kd, npix) = (g.kdim(), g.npix());
    let shifted = g.stride == 1 && g.k > 1;
    let one = |bufs: &mut (Vec<T>, Vec<T>), xb: &[T], ob: &mut [T], par: Parallelism| {
        if g.is_pointwise() {
            matmul(
                g.co,
                npix,
                kd,
                ob,
                false,
                View::rm(w, kd),
                View::rm(xb, npix),
                par,
            );
        } else if shifted {
            fwd_shifted(g, xb, w, ob, &mut bufs.0, &mut bufs.1, par);
        } else {
            let col = &mut bufs.0;
            col.resize(kd * npix, T::from_f64(0.0));
            im2col(g, xb, col);
            matmul(
                g.co,
                npix,
                kd,
                ob,
                false,
                View::rm(w, kd),
                View::rm(col, npix),
                par,
            );
        }
    };
    if parallel_batch(g.b) {
        out.par_chunks_mut(g.out_img())
            .zip(x.par_chunks(g.in_img()))
            .for_each_init(
                || (Vec::new(), Vec::new()),
                |bufs, (ob, xb)| one(bufs, xb, ob, Parallelism::None),
            );
    } else {
        let mut bufs = (Vec::new(), Vec::new());
        for (ob, xb) in out.chunks_mut(g.out_img()).zip(x.chunks(g.in_img())) {
            one(&mut bufs, xb, ob, outer_parallelism());
        }
    }
    out
}

/// Backward-input: `dx[b] = col2im(Wᵀ (CiKK × Co) · dout[b])`.
pub(crate) fn bwd_input<T: WithDType>(g: &CylConvGeom, dout: &[T], w: &[T]) -> Vec<T> {
    let mut dx = vec![T::from_f64(0.0); g.b * g.in_img()];
    let (kd, npix) = (g.kdim(), g.npix());
    let one = |dcol: &mut Vec<T>, gb: &[T], dxb: &mut [T], par: Parallelism| {
        if g.is_pointwise() {
            matmul(
                kd,
                npix,
                g.co,
                dxb,
                false,
                View::rm_t(w, kd),
                View::rm(gb, npix),
                par,
            );
        } else {
            dcol.resize(kd * npix, T::from_f64(0.0));
            matmul(
                kd,
                npix,
                g.co,
                dcol,
                false,
                View::rm_t(w, kd),
                View::rm(gb, npix),
                par,
            );
            col2im_add(g, dcol, dxb);
        }
    };
    if parallel_batch(g.b) {
        dx.par_chunks_mut(g.in_img())
            .zip(dout.par_chunks(g.out_img()))
            .for_each_init(Vec::new, |dcol, (dxb, gb)| {
                one(dcol, gb, dxb, Parallelism::None)
            });
    } else {
        let mut dcol = Vec::new();
        for (dxb, gb) in dx.chunks_mut(g.in_img()).zip(dout.chunks(g.out_img())) {
            one(&mut dcol, gb, dxb, outer_parallelism());
        }
    }
    dx
}

/// Backward-weight: `dW = Σ_b dout[b] (Co × HWo) · im2col(x[b])ᵀ`.
pub(crate) fn bwd_weight<T: WithDType>(g: &CylConvGeom, x: &[T], dout: &[T]) -> Vec<T> {
    let (kd, npix) = (g.kdim(), g.npix());
    let wlen = g.co * kd;
    let run = |images: std::ops::Range<usize>, par: Parallelism| {
        let mut dw = vec![T::from_f64(0.0); wlen];
        let mut col = Vec::new();
        for (i, bi) in images.enumerate() {
            let xb = &x[bi * g.in_img()..(bi + 1) * g.in_img()];
            let gb = &dout[bi * g.out_img()..(bi + 1) * g.out_img()];
            let rhs: &[T] = if g.is_pointwise() {
                xb
            } else {
                col.resize(kd * npix, T::from_f64(0.0));
                im2col(g, xb, &mut col);
                &col
            };
            matmul(
                g.co,
                kd,
                npix,
                &mut dw,
                i > 0,
                View::rm(gb, npix),
                View::rm_t(rhs, npix),
                par,
            );
        }
        dw
    };
    if parallel_batch(g.b) {
        let nt = rayon::current_num_threads().min(g.b);
        let per = g.b.div_ceil(nt);
        let parts: Vec<Vec<T>> = (0..nt)
            .into_par_iter()
            .map(|t| run(t * per..((t + 1) * per).min(g.b), Parallelism::None))
            .collect();
        let mut parts = parts.into_iter();
        let mut dw = parts.next().unwrap_or_else(|| vec![T::from_f64(0.0); wlen]);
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

/// Contiguous slice of a CPU storage for `layout`, or an error naming the op.
pub(crate) fn slice<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [T]> {
    let data = s.as_slice::<T>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => bail!(
            "{op}: operand must be contiguous (got strides {:?})",
            l.stride()
        ),
    }
}

macro_rules! dispatch2 {
    ($op:expr, $s1:expr, $l1:expr, $s2:expr, $l2:expr, |$a:ident, $b:ident| $body:expr) => {
        match ($s1, $s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => {
                let $a = slice::<f32>($s1, $l1, $op)?;
                let $b = slice::<f32>($s2, $l2, $op)?;
                CpuStorage::F32($body)
            }
            (CpuStorage::F64(_), CpuStorage::F64(_)) => {
                let $a = slice::<f64>($s1, $l1, $op)?;
                let $b = slice::<f64>($s2, $l2, $op)?;
                CpuStorage::F64($body)
            }
            (a, b) => bail!(
                "{}: only f32 and f64 operands of one dtype are supported, got {:?} and {:?}",
                $op,
                a.dtype(),
                b.dtype()
            ),
        }
    };
}
pub(crate) use dispatch2;

/// The forward op, `(x, w) -> y`, with backward.
struct CylConv {
    stride: usize,
    pad: usize,
}

impl CustomOp2 for CylConv {
    fn name(&self) -> &'static str {
        "cyl-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = CylConvGeom::new(l1.dims(), l2.dims(), self.stride, self.pad)?;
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
        let g = CylConvGeom::new(x.dims(), w.dims(), self.stride, self.pad)?;
        let grad = grad.contiguous()?;
        let dx = if x.track_op() {
            Some(grad.apply_op2_no_bwd(w, &CylConvBwdInput { g })?)
        } else {
            None
        };
        let dw = if w.track_op() {
            Some(x.apply_op2_no_bwd(&grad, &CylConvBwdWeight { g })?)
        } else {
            None
        };
        Ok((dx, dw))
    }
}

/// `(dout, w) -> dx`.
struct CylConvBwdInput {
    g: CylConvGeom,
}

impl CustomOp2 for CylConvBwdInput {
    fn name(&self) -> &'static str {
        "cyl-conv2d-bwd-input"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        let expect = g.out_shape();
        if l1.shape() != &expect || l2.dims() != [g.co, g.ci, g.k, g.k] {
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

/// `(x, dout) -> dw`.
struct CylConvBwdWeight {
    g: CylConvGeom,
}

impl CustomOp2 for CylConvBwdWeight {
    fn name(&self) -> &'static str {
        "cyl-conv2d-bwd-weight"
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
        Ok((out, Shape::from((g.co, g.ci, g.k, g.k))))
    }
}

/// Cylindrical convolution of `x (B, Ci, H, W)` with `weight (Co, Ci, k, k)`: circular
/// padding `pad` along the width, zero padding `pad` along the height, stride `stride`,
/// no bias. f32 or f64, CPU. Differentiable in both arguments.
pub fn cyl_conv2d(x: &Tensor, weight: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    CylConvGeom::new(x.dims(), weight.dims(), stride, pad)?;
    x.contiguous()?
        .apply_op2(&weight.contiguous()?, CylConv { stride, pad })
}

/// Backward-input of [`cyl_conv2d`] alone (for benchmarks and tests): `dx` for `dout`.
pub fn cyl_conv2d_bwd_input(
    dout: &Tensor,
    weight: &Tensor,
    input_dims: &[usize],
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    let g = CylConvGeom::new(input_dims, weight.dims(), stride, pad)?;
    dout.contiguous()?
        .apply_op2_no_bwd(&weight.contiguous()?, &CylConvBwdInput { g })
}

/// Backward-weight of [`cyl_conv2d`] alone (for benchmarks and tests): `dw` for `dout`.
pub fn cyl_conv2d_bwd_weight(
    x: &Tensor,
    dout: &Tensor,
    weight_dims: &[usize],
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    let g = CylConvGeom::new(x.dims(), weight_dims, stride, pad)?;
    x.contiguous()?
        .apply_op2_no_bwd(&dout.contiguous()?, &CylConvBwdWeight { g })
}
