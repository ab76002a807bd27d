//! Cylindrical convolution: circular padding along the width (azimuth), zero padding
//! along the height (range), square kernel, equal stride on both axes, no bias.
//!
//! The portable path: forward, backward-input and backward-weight as im2col/col2im + GEMM
//! (`gemm` crate), with the circular padding fused into the index maps. Images of a batch
//! run in parallel on rayon; a batch of one parallelises inside the GEMM instead.
//! [`ConvAlgo::Auto`] takes the direct AVX-512 kernels (`direct.rs`) for f32 where they are
//! faster: forward, backward-weight, the stride-1 backward-input (a forward
//! convolution of the output gradient with the flipped, transposed weights) and the
//! 3 × 3 stride-2 backward-input (four small stride-1 correlations, one per parity class
//! of input pixels, with a block's downsample branch fused in: `direct::bwd_input_s2`);
//! strided 1 × 1 convolutions run as one GEMM per image on the subsampled input.

use super::direct;
use super::gemm_util::{matmul, outer_parallelism, View};
use super::scratch::{for_chunks_mut, map_chunks, Pooled, Scratch};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use gemm::Parallelism;
use rayon::prelude::*;

/// Which implementation a cylindrical convolution runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConvAlgo {
    /// [`ConvAlgo::Direct`] where it is available and faster for the shape, else
    /// [`ConvAlgo::Gemm`]; strided 1 × 1 convolutions (forward and backward-weight) as one
    /// GEMM per image on the subsampled input.
    #[default]
    Auto,
    /// im2col / col2im + the `gemm` crate (any CPU, f32 and f64).
    Gemm,
    /// The direct AVX-512 kernels for f32 (forward, backward-weight, and the
    /// backward-input of stride-1 "same" convolutions and of 3 × 3 stride-2 ones on an
    /// even width; other backward-inputs stay on GEMM). Falls back to [`ConvAlgo::Gemm`]
    /// for f64 or without AVX-512F.
    Direct,
}

impl ConvAlgo {
    /// Whether the direct kernel runs for an f32 convolution of geometry `g`; `min_pixels`
    /// is the smallest output image [`ConvAlgo::Auto`] takes it for.
    fn direct(self, g: &CylConvGeom, min_pixels: usize) -> bool {
        match self {
            ConvAlgo::Gemm => false,
            ConvAlgo::Direct => super::direct::available(),
            ConvAlgo::Auto => g.npix() >= min_pixels && super::direct::available(),
        }
    }
}

/// Output pixels per image from which [`ConvAlgo::Auto`] runs the direct forward (measured
/// on the RadarLoc layers, `examples/layers.rs`: faster from 8 × 24 outputs on).
const DIRECT_FWD_MIN_PIXELS: usize = 192;
/// The same for the direct backward-weight (faster from 16 × 48 outputs on).
const DIRECT_BWDW_MIN_PIXELS: usize = 768;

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
}

/// Padded rows of one image split into stride phases: `ph[ci][r][q][j] = xpad[r][j·s + q]`
/// for the padded image `xpad` (`H + 2p` rows, zero rows above and below; `W + 2p` columns,
/// circular). With this layout every im2col row segment is one contiguous copy.
#[derive(Clone, Copy)]
struct Phases {
    /// Padded rows.
    hp: usize,
    /// Columns per phase.
    wq: usize,
    /// Elements of one image.
    len: usize,
}

impl Phases {
    fn new(g: &CylConvGeom) -> Self {
        let hp = g.h + 2 * g.pad;
        let wq = (g.w + 2 * g.pad).div_ceil(g.stride);
        Self {
            hp,
            wq,
            len: g.ci * hp * g.stride * wq,
        }
    }
    /// Offset of phase row `(ci, r, q)`.
    fn row(&self, g: &CylConvGeom, ci: usize, r: usize, q: usize) -> usize {
        ((ci * self.hp + r) * g.stride + q) * self.wq
    }
    /// True when the phase layout is the input itself (no padding, stride 1).
    fn is_identity(g: &CylConvGeom) -> bool {
        g.pad == 0 && g.stride == 1
    }
}

/// Fills `ph` (every element) from one image `x`.
fn split_phases<T: WithDType>(g: &CylConvGeom, pl: &Phases, x: &[T], ph: &mut [T]) {
    let (p, s, w) = (g.pad, g.stride, g.w);
    let wpad = w + 2 * p;
    let zero = T::from_f64(0.0);
    let mut prow = vec![zero; pl.wq * s];
    for ci in 0..g.ci {
        for r in 0..pl.hp {
            let base = pl.row(g, ci, r, 0);
            let dst = &mut ph[base..base + s * pl.wq];
            match r.checked_sub(p).filter(|&ih| ih < g.h) {
                None => dst.fill(zero),
                Some(ih) => {
                    let src = &x[(ci * g.h + ih) * w..][..w];
                    let target: &mut [T] = if s == 1 { dst } else { &mut prow };
                    // circular padding: [w - p, w) ++ [0, w) ++ [0, p)
                    target[..p].copy_from_slice(&src[w - p..]);
                    target[p..p + w].copy_from_slice(src);
                    target[p + w..wpad].copy_from_slice(&src[..p]);
                    if s > 1 {
                        for (q, d) in dst.chunks_exact_mut(pl.wq).enumerate() {
                            for (o, v) in d.iter_mut().zip(prow[q..].iter().step_by(s)) {
                                *o = *v;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// im2col of one image into columns `[off, off + Ho·Wo)` of `col` (row stride `ld`):
/// `col[(ci, kh, kw), (oh, ow)] = xpad[oh·s + kh][ow·s + kw]`. Writes every element of
/// those columns.
fn im2col<T: Pooled>(g: &CylConvGeom, x: &[T], col: &mut [T], ld: usize, off: usize) {
    let (k, s, npix) = (g.k, g.stride, g.npix());
    let pl = Phases::new(g);
    let mut buf;
    let ph: &[T] = if Phases::is_identity(g) {
        x
    } else {
        buf = Scratch::take(pl.len);
        split_phases(g, &pl, x, &mut buf);
        &buf
    };
    for ci in 0..g.ci {
        for kh in 0..k {
            for kw in 0..k {
                let row = &mut col[((ci * k + kh) * k + kw) * ld + off..][..npix];
                let (q, j0) = (kw % s, kw / s);
                for (oh, dst) in row.chunks_exact_mut(g.wo).enumerate() {
                    let src = pl.row(g, ci, oh * s + kh, q) + j0;
                    dst.copy_from_slice(&ph[src..src + g.wo]);
                }
            }
        }
    }
}

/// col2im of one image from columns `[off, off + Ho·Wo)` of `dcol` (row stride `ld`):
/// `dx = scatter(dcol)` along the index maps of [`im2col`]; overwrites all of `dx`, or
/// adds to it when `acc`.
fn col2im<T: Pooled>(g: &CylConvGeom, dcol: &[T], ld: usize, off: usize, dx: &mut [T], acc: bool) {
    let (k, s, npix, w, p) = (g.k, g.stride, g.npix(), g.w, g.pad);
    if k == 1 && p == 0 {
        // a strided 1 × 1 convolution reads each input pixel at most once: a plain scatter
        if !acc {
            dx.fill(T::from_f64(0.0));
        }
        for ci in 0..g.ci {
            let src = &dcol[ci * ld + off..][..npix];
            let plane = &mut dx[ci * g.h * w..(ci + 1) * g.h * w];
            for (oh, row) in src.chunks_exact(g.wo).enumerate() {
                let drow = &mut plane[oh * s * w..(oh * s + 1) * w];
                for (d, &v) in drow.iter_mut().step_by(s).zip(row) {
                    if acc {
                        *d += v;
                    } else {
                        *d = v;
                    }
                }
            }
        }
        return;
    }
    let pl = Phases::new(g);
    let mut dph = Scratch::<T>::zeroed(pl.len);
    for ci in 0..g.ci {
        for kh in 0..k {
            for kw in 0..k {
                let row = &dcol[((ci * k + kh) * k + kw) * ld + off..][..npix];
                let (q, j0) = (kw % s, kw / s);
                for (oh, src) in row.chunks_exact(g.wo).enumerate() {
                    let d = pl.row(g, ci, oh * s + kh, q) + j0;
                    for (o, &v) in dph[d..d + g.wo].iter_mut().zip(src) {
                        *o += v;
                    }
                }
            }
        }
    }
    // fold the padded columns back onto the circle, drop the zero-padding rows
    let wpad = w + 2 * p;
    let mut prow = vec![T::from_f64(0.0); pl.wq * s];
    for ci in 0..g.ci {
        for ih in 0..g.h {
            let dst = &mut dx[(ci * g.h + ih) * w..][..w];
            let base = pl.row(g, ci, ih + p, 0);
            let phased = &dph[base..base + s * pl.wq];
            let padded: &[T] = if s == 1 {
                phased
            } else {
                for (q, d) in phased.chunks_exact(pl.wq).enumerate() {
                    for (v, o) in d.iter().zip(prow[q..].iter_mut().step_by(s)) {
                        *o = *v;
                    }
                }
                &prow
            };
            if acc {
                for (o, v) in dst.iter_mut().zip(&padded[p..p + w]) {
                    *o += *v;
                }
            } else {
                dst.copy_from_slice(&padded[p..p + w]);
            }
            for (o, v) in dst[..p].iter_mut().zip(&padded[p + w..wpad]) {
                *o += *v;
            }
            for (o, v) in dst[w - p..].iter_mut().zip(&padded[..p]) {
                *o += *v;
            }
        }
    }
}

/// Elements of the im2col matrices one GEMM may cover (images are grouped up to this).
const GROUP_BUDGET: usize = 1 << 20;

/// Images per GEMM: as many as fit [`GROUP_BUDGET`], at most `ceil(B / threads)` so that
/// every thread gets a group.
fn group_size(g: &CylConvGeom) -> usize {
    let per = (g.kdim() * g.npix()).max(1);
    let nt = rayon::current_num_threads().max(1);
    (GROUP_BUDGET / per).clamp(1, g.b.div_ceil(nt).max(1))
}

/// Copies image-major `(gi, rows, npix)` into row-major `rows × (gi·npix)`.
pub(crate) fn gather_rows<T: Copy>(src: &[T], rows: usize, npix: usize, dst: &mut [T]) {
    let ld = dst.len() / rows;
    for (i, img) in src.chunks_exact(rows * npix).enumerate() {
        for (r, v) in img.chunks_exact(npix).enumerate() {
            dst[r * ld + i * npix..][..npix].copy_from_slice(v);
        }
    }
}

/// Inverse of [`gather_rows`].
fn scatter_rows<T: Copy>(src: &[T], rows: usize, npix: usize, dst: &mut [T]) {
    let ld = src.len() / rows;
    for (i, img) in dst.chunks_exact_mut(rows * npix).enumerate() {
        for (r, v) in img.chunks_exact_mut(npix).enumerate() {
            v.copy_from_slice(&src[r * ld + i * npix..][..npix]);
        }
    }
}

/// Runs `f(first_image, inputs, outputs, parallelism)` over groups of [`group_size`]
/// images: groups in parallel when there are several and several threads, else one group
/// at a time with a parallel GEMM.
fn per_group<T, F>(g: &CylConvGeom, inp: &[T], n_in: usize, out: &mut [T], n_out: usize, f: F)
where
    T: WithDType,
    F: Fn(usize, &[T], &mut [T], Parallelism) + Sync,
{
    let gs = group_size(g);
    if g.b > gs && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(gs * n_out)
            .zip(inp.par_chunks(gs * n_in))
            .enumerate()
            .for_each(|(j, (o, i))| f(j * gs, i, o, Parallelism::None));
    } else {
        for (j, (o, i)) in out
            .chunks_mut(gs * n_out)
            .zip(inp.chunks(gs * n_in))
            .enumerate()
        {
            f(j * gs, i, o, outer_parallelism());
        }
    }
}

/// What a forward convolution applies to each finished output image (inference fusion):
/// `relu?(y · scale[c] + shift[c] + residual)`.
#[derive(Clone, Copy)]
pub(crate) struct Epilogue<'a, T> {
    /// Per-output-channel scale and shift (a folded eval-mode BatchNorm).
    pub affine: Option<(&'a [T], &'a [T])>,
    /// A tensor of the output's shape (whole batch) to add.
    pub residual: Option<&'a [T]>,
    /// ReLU last.
    pub relu: bool,
}

impl<T: WithDType> Epilogue<'_, T> {
    /// Nothing applied.
    pub fn none() -> Self {
        Self {
            affine: None,
            residual: None,
            relu: false,
        }
    }

    pub fn is_none(&self) -> bool {
        self.affine.is_none() && self.residual.is_none() && !self.relu
    }

    /// Applies to image `img` of the batch, `out` = its `(Co, npix)` output.
    pub fn apply(&self, img: usize, npix: usize, out: &mut [T]) {
        if self.is_none() {
            return;
        }
        let n = out.len();
        for (c, plane) in out.chunks_exact_mut(npix).enumerate() {
            let res = self.residual.map(|r| &r[img * n + c * npix..][..npix]);
            self.apply_row(c, res, plane);
        }
    }

    /// In place on one row of output channel `c`.
    #[inline]
    pub fn apply_row(&self, c: usize, res: Option<&[T]>, row: &mut [T]) {
        let zero = T::from_f64(0.0);
        let (a, b) = match self.affine {
            Some((sc, sh)) => (sc[c], sh[c]),
            None => (T::from_f64(1.0), zero),
        };
        match (res, self.relu) {
            (Some(r), true) => {
                for (o, &v) in row.iter_mut().zip(r) {
                    let t = *o * a + b + v;
                    *o = if t > zero { t } else { zero };
                }
            }
            (Some(r), false) => {
                for (o, &v) in row.iter_mut().zip(r) {
                    *o = *o * a + b + v;
                }
            }
            (None, true) => {
                for o in row.iter_mut() {
                    let t = *o * a + b;
                    *o = if t > zero { t } else { zero };
                }
            }
            (None, false) => {
                for o in row.iter_mut() {
                    *o = *o * a + b;
                }
            }
        }
    }
}

/// Element types of the inference path: picks the forward kernel per dtype.
pub(crate) trait Elem: Pooled {
    /// Forward into `out` with `epi` ([`ConvAlgo::Auto`]'s choice of kernel).
    fn conv_fwd_into(
        g: &CylConvGeom,
        x: &[Self],
        w: &[Self],
        out: &mut [Self],
        epi: &Epilogue<'_, Self>,
    );
    /// As [`Elem::conv_fwd_into`] with bf16 inputs and weights where the direct kernel
    /// would run and the CPU has AVX512_BF16 (f32 accumulation; opt-in inference only);
    /// elsewhere, and for f64, exactly [`Elem::conv_fwd_into`].
    fn conv_fwd_into_bf16(
        g: &CylConvGeom,
        x: &[Self],
        w: &[Self],
        out: &mut [Self],
        epi: &Epilogue<'_, Self>,
    ) {
        Self::conv_fwd_into(g, x, w, out, epi)
    }
    /// `Σ max(v, eps)^p` over a plane, in f64.
    fn pow_sum(plane: &[Self], p: f64, eps: f64) -> f64;
    /// Backward-weight ([`ConvAlgo::Auto`]'s choice of kernel).
    fn conv_bwd_weight(g: &CylConvGeom, x: &[Self], dout: &[Self]) -> Vec<Self>;
    /// Backward-input into `dx` ([`ConvAlgo::Auto`]'s choice of kernel; added to `dx`
    /// when `acc`).
    fn conv_bwd_input_into(g: &CylConvGeom, dout: &[Self], w: &[Self], dx: &mut [Self], acc: bool) {
        bwd_input_into(g, dout, w, dx, acc)
    }
    /// The summed input gradients of a block's strided convolution `g` and its 1 × 1
    /// downsample convolution `gd` of the same input, written to every element of `dx`.
    #[allow(clippy::too_many_arguments)]
    fn conv_bwd_input_pair_into(
        g: &CylConvGeom,
        dout: &[Self],
        w: &[Self],
        gd: &CylConvGeom,
        dout_d: &[Self],
        w_d: &[Self],
        dx: &mut [Self],
    ) {
        Self::conv_bwd_input_into(g, dout, w, dx, false);
        Self::conv_bwd_input_into(gd, dout_d, w_d, dx, true);
    }
}

impl Elem for f32 {
    fn conv_fwd_into(
        g: &CylConvGeom,
        x: &[f32],
        w: &[f32],
        out: &mut [f32],
        epi: &Epilogue<'_, f32>,
    ) {
        if is_strided_pointwise(g) {
            fwd_strided_pointwise(g, x, w, out, epi)
        } else if ConvAlgo::Auto.direct(g, DIRECT_FWD_MIN_PIXELS) {
            direct::fwd_into(g, x, w, out, epi)
        } else {
            fwd_into(g, x, w, out, epi)
        }
    }
    fn conv_fwd_into_bf16(
        g: &CylConvGeom,
        x: &[f32],
        w: &[f32],
        out: &mut [f32],
        epi: &Epilogue<'_, f32>,
    ) {
        if !is_strided_pointwise(g)
            && ConvAlgo::Auto.direct(g, DIRECT_FWD_MIN_PIXELS)
            && direct::bf16_available()
        {
            direct::fwd_into_bf16(g, x, w, out, epi)
        } else {
            Self::conv_fwd_into(g, x, w, out, epi)
        }
    }
    fn conv_bwd_input_into(g: &CylConvGeom, dout: &[f32], w: &[f32], dx: &mut [f32], acc: bool) {
        if !acc && flipped_direct_applies(g) && ConvAlgo::Auto.direct(g, DIRECT_BWDI_MIN_PIXELS) {
            bwd_input_flipped_direct(g, dout, w, dx)
        } else if !acc
            && direct::s2_applies(g)
            && ConvAlgo::Auto.direct(g, DIRECT_BWDI_S2_MIN_PIXELS)
        {
            direct::bwd_input_s2(g, dout, w, None, dx)
        } else {
            bwd_input_into(g, dout, w, dx, acc)
        }
    }
    fn conv_bwd_input_pair_into(
        g: &CylConvGeom,
        dout: &[f32],
        w: &[f32],
        gd: &CylConvGeom,
        dout_d: &[f32],
        w_d: &[f32],
        dx: &mut [f32],
    ) {
        bwd_input_pair_f32(g, dout, w, gd, dout_d, w_d, dx, ConvAlgo::Auto)
    }
    fn conv_bwd_weight(g: &CylConvGeom, x: &[f32], dout: &[f32]) -> Vec<f32> {
        if is_strided_pointwise(g) {
            bwd_weight_strided_pointwise(g, x, dout)
        } else if ConvAlgo::Auto.direct(g, DIRECT_BWDW_MIN_PIXELS) {
            direct::bwd_weight(g, x, dout)
        } else {
            bwd_weight(g, x, dout)
        }
    }
    fn pow_sum(plane: &[f32], p: f64, eps: f64) -> f64 {
        let (p, eps) = (p as f32, eps as f32);
        plane
            .iter()
            .map(|&v| f64::from((p * v.max(eps).ln()).exp()))
            .sum()
    }
}

impl Elem for f64 {
    fn conv_fwd_into(
        g: &CylConvGeom,
        x: &[f64],
        w: &[f64],
        out: &mut [f64],
        epi: &Epilogue<'_, f64>,
    ) {
        if is_strided_pointwise(g) {
            fwd_strided_pointwise(g, x, w, out, epi)
        } else {
            fwd_into(g, x, w, out, epi)
        }
    }
    fn conv_bwd_weight(g: &CylConvGeom, x: &[f64], dout: &[f64]) -> Vec<f64> {
        if is_strided_pointwise(g) {
            bwd_weight_strided_pointwise(g, x, dout)
        } else {
            bwd_weight(g, x, dout)
        }
    }
    fn pow_sum(plane: &[f64], p: f64, eps: f64) -> f64 {
        plane.iter().map(|&v| v.max(eps).powf(p)).sum()
    }
}

/// Forward: `out[b] = W (Co × CiKK) · im2col(x[b])`, several images per GEMM.
pub(crate) fn fwd<T: Pooled>(g: &CylConvGeom, x: &[T], w: &[T]) -> Vec<T> {
    let mut out = vec![T::from_f64(0.0); g.b * g.out_img()];
    fwd_into(g, x, w, &mut out, &Epilogue::none());
    out
}

/// Input images from which [`ConvAlgo::Auto`] runs a stride-1 backward-input as the
/// direct forward kernel on flipped weights (faster than GEMM + col2im from 16 × 48 on).
const DIRECT_BWDI_MIN_PIXELS: usize = 768;

/// Stride 1 with "same" padding: the backward-input is itself a cylindrical convolution
/// of the output gradient (same padding) with the flipped, transposed weights.
fn flipped_direct_applies(g: &CylConvGeom) -> bool {
    g.stride == 1 && 2 * g.pad + 1 == g.k && g.ho == g.h && g.wo == g.w
}

/// `dx = cyl_conv(dout, w')` with `w'[ci][co][a][b] = w[co][ci][k-1-a][k-1-b]`, on the
/// direct forward kernel (`flipped_direct_applies(g)` must hold); overwrites `dx`.
fn bwd_input_flipped_direct(g: &CylConvGeom, dout: &[f32], w: &[f32], dx: &mut [f32]) {
    let k = g.k;
    let mut wf = vec![0f32; g.ci * g.co * k * k];
    for co in 0..g.co {
        for ci in 0..g.ci {
            for a in 0..k {
                for b in 0..k {
                    wf[((ci * g.co + co) * k + a) * k + b] =
                        w[((co * g.ci + ci) * k + (k - 1 - a)) * k + (k - 1 - b)];
                }
            }
        }
    }
    let gt = CylConvGeom {
        ci: g.co,
        co: g.ci,
        ..*g
    };
    direct::fwd_into(&gt, dout, &wf, dx, &Epilogue::none());
}

/// Output pixels per image from which [`ConvAlgo::Auto`] runs the direct stride-2
/// backward-input alone (`examples/layers.rs`, 1 thread: b1.conv1 15 vs 22 ms CPU,
/// b2.conv1 5 vs 6.7 ms, b4.conv1 5.3 vs 4.4 ms through GEMM + col2im).
const DIRECT_BWDI_S2_MIN_PIXELS: usize = 768;
/// The same with a downsample branch fused in (which saves its own pass and the
/// accumulation into `dx`).
const DIRECT_BWDI_PAIR_MIN_PIXELS: usize = 192;

/// [`Elem::conv_bwd_input_pair_into`] for f32 with a chosen implementation.
#[allow(clippy::too_many_arguments)]
fn bwd_input_pair_f32(
    g: &CylConvGeom,
    dout: &[f32],
    w: &[f32],
    gd: &CylConvGeom,
    dout_d: &[f32],
    w_d: &[f32],
    dx: &mut [f32],
    algo: ConvAlgo,
) {
    if pair_fuses(g, gd) && algo.direct(g, DIRECT_BWDI_PAIR_MIN_PIXELS) {
        direct::bwd_input_s2(g, dout, w, Some((gd.co, dout_d, w_d)), dx)
    } else if algo == ConvAlgo::Gemm {
        bwd_input_into(g, dout, w, dx, false);
        bwd_input_into(gd, dout_d, w_d, dx, true);
    } else {
        f32::conv_bwd_input_into(g, dout, w, dx, false);
        f32::conv_bwd_input_into(gd, dout_d, w_d, dx, true);
    }
}

/// A block's strided 3 × 3 convolution `g` and its downsample convolution `gd` (1 × 1,
/// stride 2, same input and output grid): one fused direct backward-input.
fn pair_fuses(g: &CylConvGeom, gd: &CylConvGeom) -> bool {
    direct::s2_applies(g)
        && gd.k == 1
        && gd.stride == 2
        && gd.pad == 0
        && (gd.b, gd.ci, gd.h, gd.w, gd.ho, gd.wo) == (g.b, g.ci, g.h, g.w, g.ho, g.wo)
}

/// A strided 1 × 1 convolution without padding (the downsample branches): its im2col
/// matrix is the subsampled input itself.
fn is_strided_pointwise(g: &CylConvGeom) -> bool {
    g.k == 1 && g.pad == 0 && g.stride > 1
}

/// `sub[ci][oh·Wo + ow] = x[ci][oh·s][ow·s]` for one image (every element written).
fn subsample<T: Copy>(g: &CylConvGeom, x: &[T], sub: &mut [T]) {
    let (s, npix) = (g.stride, g.npix());
    for ci in 0..g.ci {
        let plane = &x[ci * g.h * g.w..(ci + 1) * g.h * g.w];
        for (oh, d) in sub[ci * npix..(ci + 1) * npix]
            .chunks_exact_mut(g.wo)
            .enumerate()
        {
            let row = &plane[oh * s * g.w..];
            if s == 2 {
                // pairs of the row (a form the compiler vectorises), then an odd width's
                // last column
                let full = (g.w / 2).min(g.wo);
                for (o, p) in d[..full].iter_mut().zip(row[..2 * full].chunks_exact(2)) {
                    *o = p[0];
                }
                for (j, o) in d.iter_mut().enumerate().skip(full) {
                    *o = row[2 * j];
                }
            } else {
                for (o, v) in d.iter_mut().zip(row.iter().step_by(s)) {
                    *o = *v;
                }
            }
        }
    }
}

/// Forward of a strided 1 × 1 convolution: `out[b] = W · subsample(x[b])`, one image per
/// GEMM (images in parallel), `epi` applied per image.
fn fwd_strided_pointwise<T: Pooled>(
    g: &CylConvGeom,
    x: &[T],
    w: &[T],
    out: &mut [T],
    epi: &Epilogue<'_, T>,
) {
    let npix = g.npix();
    for_chunks_mut(out, g.out_img(), |i, o| {
        let mut sub = Scratch::take(g.ci * npix);
        subsample(g, &x[i * g.in_img()..(i + 1) * g.in_img()], &mut sub);
        let (l, r) = (View::rm(w, g.ci), View::rm(&sub, npix));
        matmul(g.co, npix, g.ci, o, false, l, r, Parallelism::None);
        epi.apply(i, npix, o);
    });
}

/// Backward-weight of a strided 1 × 1 convolution: `dW = Σ_b dout[b] · subsample(x[b])ᵀ`.
fn bwd_weight_strided_pointwise<T: Pooled>(g: &CylConvGeom, x: &[T], dout: &[T]) -> Vec<T> {
    let npix = g.npix();
    let wlen = g.co * g.ci;
    let one = |i: usize, d: &[T], dw: &mut [T], acc: bool| {
        let mut sub = Scratch::take(g.ci * npix);
        subsample(g, &x[i * g.in_img()..(i + 1) * g.in_img()], &mut sub);
        let (l, r) = (View::rm(d, npix), View::rm_t(&sub, npix));
        matmul(g.co, g.ci, npix, dw, acc, l, r, Parallelism::None);
    };
    let mut dw = vec![T::from_f64(0.0); wlen];
    if rayon::current_num_threads() > 1 {
        let parts = map_chunks(dout, g.out_img(), |i, d| {
            let mut p = vec![T::from_f64(0.0); wlen];
            one(i, d, &mut p, false);
            p
        });
        for p in parts {
            for (o, v) in dw.iter_mut().zip(&p) {
                *o += *v;
            }
        }
    } else {
        for (i, d) in dout.chunks_exact(g.out_img()).enumerate() {
            one(i, d, &mut dw, i > 0);
        }
    }
    dw
}

/// [`fwd`] into `out` (every element written), with `epi` applied to each image.
pub(crate) fn fwd_into<T: Pooled>(
    g: &CylConvGeom,
    x: &[T],
    w: &[T],
    out: &mut [T],
    epi: &Epilogue<'_, T>,
) {
    let (kd, npix) = (g.kdim(), g.npix());
    per_group(g, x, g.in_img(), out, g.out_img(), |b0, xg, og, par| {
        let gi = xg.len() / g.in_img();
        let gn = gi * npix;
        let lhs = View::rm(w, kd);
        if gi == 1 && g.is_pointwise() {
            matmul(g.co, npix, kd, og, false, lhs, View::rm(xg, npix), par);
        } else {
            let mut col = Scratch::take(kd * gn);
            for (i, xb) in xg.chunks_exact(g.in_img()).enumerate() {
                im2col(g, xb, &mut col, gn, i * npix);
            }
            if gi == 1 {
                matmul(g.co, npix, kd, og, false, lhs, View::rm(&col, npix), par);
            } else {
                let mut y = Scratch::take(g.co * gn);
                matmul(g.co, gn, kd, &mut y, false, lhs, View::rm(&col, gn), par);
                scatter_rows(&y, g.co, npix, og);
            }
        }
        for (i, ob) in og.chunks_exact_mut(g.out_img()).enumerate() {
            epi.apply(b0 + i, npix, ob);
        }
    });
}

/// Backward-input: `dx[b] = col2im(Wᵀ (CiKK × Co) · dout[b])`, several images per GEMM.
pub(crate) fn bwd_input<T: Pooled>(g: &CylConvGeom, dout: &[T], w: &[T]) -> Vec<T> {
    let mut dx = vec![T::from_f64(0.0); g.b * g.in_img()];
    bwd_input_into(g, dout, w, &mut dx, false);
    dx
}

/// [`bwd_input`] into `dx` (`B × Ci × H × W`): overwrites every element, or adds to `dx`
/// when `acc`.
pub(crate) fn bwd_input_into<T: Pooled>(
    g: &CylConvGeom,
    dout: &[T],
    w: &[T],
    dx: &mut [T],
    acc: bool,
) {
    let (kd, npix) = (g.kdim(), g.npix());
    per_group(g, dout, g.out_img(), dx, g.in_img(), |_, dg, xg, par| {
        let gi = dg.len() / g.out_img();
        let gn = gi * npix;
        let lhs = View::rm_t(w, kd);
        let mut gathered;
        let rhs: &[T] = if gi == 1 {
            dg
        } else {
            gathered = Scratch::take(g.co * gn);
            gather_rows(dg, g.co, npix, &mut gathered);
            &gathered
        };
        if g.is_pointwise() {
            if gi == 1 {
                matmul(kd, npix, g.co, xg, acc, lhs, View::rm(rhs, npix), par);
            } else {
                let mut d = Scratch::take(kd * gn);
                matmul(kd, gn, g.co, &mut d, false, lhs, View::rm(rhs, gn), par);
                if acc {
                    let mut t = Scratch::take(xg.len());
                    scatter_rows(&d, kd, npix, &mut t);
                    for (o, v) in xg.iter_mut().zip(t.iter()) {
                        *o += *v;
                    }
                } else {
                    scatter_rows(&d, kd, npix, xg);
                }
            }
            return;
        }
        let mut dcol = Scratch::take(kd * gn);
        matmul(kd, gn, g.co, &mut dcol, false, lhs, View::rm(rhs, gn), par);
        for (i, dxb) in xg.chunks_exact_mut(g.in_img()).enumerate() {
            col2im(g, &dcol, gn, i * npix, dxb, acc);
        }
    });
}

/// Backward-weight: `dW = Σ_b dout[b] (Co × HWo) · im2col(x[b])ᵀ`, several images per GEMM.
pub(crate) fn bwd_weight<T: Pooled>(g: &CylConvGeom, x: &[T], dout: &[T]) -> Vec<T> {
    let (kd, npix) = (g.kdim(), g.npix());
    let wlen = g.co * kd;
    let gs = group_size(g);
    let run = |images: std::ops::Range<usize>, par: Parallelism| {
        let mut dw = vec![T::from_f64(0.0); wlen];
        let mut first = true;
        let mut b0 = images.start;
        while b0 < images.end {
            let gi = gs.min(images.end - b0);
            let gn = gi * npix;
            let xg = &x[b0 * g.in_img()..(b0 + gi) * g.in_img()];
            let dg = &dout[b0 * g.out_img()..(b0 + gi) * g.out_img()];
            let (mut col, mut gathered);
            let rhs: &[T] = if gi == 1 && g.is_pointwise() {
                xg
            } else {
                col = Scratch::take(kd * gn);
                for (i, xb) in xg.chunks_exact(g.in_img()).enumerate() {
                    im2col(g, xb, &mut col, gn, i * npix);
                }
                &col
            };
            let lhs: &[T] = if gi == 1 {
                dg
            } else {
                gathered = Scratch::take(g.co * gn);
                gather_rows(dg, g.co, npix, &mut gathered);
                &gathered
            };
            let (l, r) = (View::rm(lhs, gn), View::rm_t(rhs, gn));
            matmul(g.co, kd, gn, &mut dw, !first, l, r, par);
            first = false;
            b0 += gi;
        }
        dw
    };
    if g.b > gs && rayon::current_num_threads() > 1 {
        let nt = rayon::current_num_threads().min(g.b.div_ceil(gs));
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
    algo: ConvAlgo,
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
        let out = match (s1, s2) {
            _ if self.algo == ConvAlgo::Auto && is_strided_pointwise(&g) => {
                dispatch2!(self.name(), s1, l1, s2, l2, |x, w| {
                    let mut out = vec![WithDType::from_f64(0.0); g.b * g.out_img()];
                    fwd_strided_pointwise(&g, x, w, &mut out, &Epilogue::none());
                    out
                })
            }
            (CpuStorage::F32(_), CpuStorage::F32(_))
                if self.algo.direct(&g, DIRECT_FWD_MIN_PIXELS) =>
            {
                let n = self.name();
                CpuStorage::F32(direct::fwd(&g, slice(s1, l1, n)?, slice(s2, l2, n)?))
            }
            _ => dispatch2!(self.name(), s1, l1, s2, l2, |x, w| fwd(&g, x, w)),
        };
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
            Some(grad.apply_op2_no_bwd(w, &CylConvBwdInput { g, algo: self.algo })?)
        } else {
            None
        };
        let dw = if w.track_op() {
            Some(x.apply_op2_no_bwd(&grad, &CylConvBwdWeight { g, algo: self.algo })?)
        } else {
            None
        };
        Ok((dx, dw))
    }
}

/// `(dout, w) -> dx`.
struct CylConvBwdInput {
    g: CylConvGeom,
    algo: ConvAlgo,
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
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_))
                if flipped_direct_applies(g) && self.algo.direct(g, DIRECT_BWDI_MIN_PIXELS) =>
            {
                let n = self.name();
                let mut dx = vec![0f32; g.b * g.in_img()];
                bwd_input_flipped_direct(g, slice(s1, l1, n)?, slice(s2, l2, n)?, &mut dx);
                CpuStorage::F32(dx)
            }
            (CpuStorage::F32(_), CpuStorage::F32(_))
                if direct::s2_applies(g) && self.algo.direct(g, DIRECT_BWDI_S2_MIN_PIXELS) =>
            {
                let n = self.name();
                let mut dx = vec![0f32; g.b * g.in_img()];
                direct::bwd_input_s2(g, slice(s1, l1, n)?, slice(s2, l2, n)?, None, &mut dx);
                CpuStorage::F32(dx)
            }
            _ => dispatch2!(self.name(), s1, l1, s2, l2, |d, w| bwd_input(g, d, w)),
        };
        Ok((out, Shape::from((g.b, g.ci, g.h, g.w))))
    }
}

/// `(x, dout) -> dw`.
struct CylConvBwdWeight {
    g: CylConvGeom,
    algo: ConvAlgo,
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
        let out = match (s1, s2) {
            _ if self.algo == ConvAlgo::Auto && is_strided_pointwise(g) => {
                dispatch2!(self.name(), s1, l1, s2, l2, |x, d| {
                    bwd_weight_strided_pointwise(g, x, d)
                })
            }
            (CpuStorage::F32(_), CpuStorage::F32(_))
                if self.algo.direct(g, DIRECT_BWDW_MIN_PIXELS) =>
            {
                let n = self.name();
                CpuStorage::F32(direct::bwd_weight(g, slice(s1, l1, n)?, slice(s2, l2, n)?))
            }
            _ => dispatch2!(self.name(), s1, l1, s2, l2, |x, d| bwd_weight(g, x, d)),
        };
        Ok((out, Shape::from((g.co, g.ci, g.k, g.k))))
    }
}

/// Cylindrical convolution of `x (B, Ci, H, W)` with `weight (Co, Ci, k, k)`: circular
/// padding `pad` along the width, zero padding `pad` along the height, stride `stride`,
/// no bias. f32 or f64, CPU. Differentiable in both arguments.
pub fn cyl_conv2d(x: &Tensor, weight: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    cyl_conv2d_with(x, weight, stride, pad, ConvAlgo::Auto)
}

/// [`cyl_conv2d`] with a chosen implementation (for tests and benchmarks).
pub fn cyl_conv2d_with(
    x: &Tensor,
    weight: &Tensor,
    stride: usize,
    pad: usize,
    algo: ConvAlgo,
) -> Result<Tensor> {
    CylConvGeom::new(x.dims(), weight.dims(), stride, pad)?;
    x.contiguous()?
        .apply_op2(&weight.contiguous()?, CylConv { stride, pad, algo })
}

/// Backward-input of [`cyl_conv2d`] alone (for benchmarks and tests): `dx` for `dout`.
pub fn cyl_conv2d_bwd_input(
    dout: &Tensor,
    weight: &Tensor,
    input_dims: &[usize],
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    cyl_conv2d_bwd_input_with(dout, weight, input_dims, stride, pad, ConvAlgo::Auto)
}

/// [`cyl_conv2d_bwd_input`] with a chosen implementation.
pub fn cyl_conv2d_bwd_input_with(
    dout: &Tensor,
    weight: &Tensor,
    input_dims: &[usize],
    stride: usize,
    pad: usize,
    algo: ConvAlgo,
) -> Result<Tensor> {
    let g = CylConvGeom::new(input_dims, weight.dims(), stride, pad)?;
    dout.contiguous()?
        .apply_op2_no_bwd(&weight.contiguous()?, &CylConvBwdInput { g, algo })
}

/// The summed input gradients of a block's first convolution (`weight`, `(Co, Ci, k, k)`,
/// stride `stride`, padding `k / 2`) and of its 1 × 1 downsample convolution
/// (`weight_d`, `(Cd, Ci, 1, 1)`, same stride, no padding) of one input of dims
/// `input_dims`, for their output gradients `dout` and `dout_d`, as the fused train-mode
/// chain computes it (f32; for tests and benchmarks).
pub fn cyl_conv2d_bwd_input_pair(
    dout: &Tensor,
    weight: &Tensor,
    dout_d: &Tensor,
    weight_d: &Tensor,
    input_dims: &[usize],
    stride: usize,
    algo: ConvAlgo,
) -> Result<Tensor> {
    let k = weight.dim(2)?;
    let g = CylConvGeom::new(input_dims, weight.dims(), stride, k / 2)?;
    let gd = CylConvGeom::new(input_dims, weight_d.dims(), stride, 0)?;
    if dout.dims() != g.out_shape().dims() || dout_d.dims() != gd.out_shape().dims() {
        bail!(
            "cyl_conv2d_bwd_input_pair: gradients {:?} / {:?} do not match the outputs {:?} / {:?}",
            dout.dims(),
            dout_d.dims(),
            g.out_shape(),
            gd.out_shape()
        )
    }
    if gd.k != 1 || (gd.ho, gd.wo) != (g.ho, g.wo) {
        bail!("cyl_conv2d_bwd_input_pair: the downsample branch must be 1 x 1 on the same output grid, got {gd:?} vs {g:?}")
    }
    let t = |x: &Tensor| x.contiguous()?.flatten_all()?.to_vec1::<f32>();
    let (d, w, dd, wd) = (t(dout)?, t(weight)?, t(dout_d)?, t(weight_d)?);
    let mut dx = vec![0f32; g.b * g.in_img()];
    bwd_input_pair_f32(&g, &d, &w, &gd, &dd, &wd, &mut dx, algo);
    Tensor::from_vec(dx, input_dims, dout.device())
}

/// Backward-weight of [`cyl_conv2d`] alone (for benchmarks and tests): `dw` for `dout`.
pub fn cyl_conv2d_bwd_weight(
    x: &Tensor,
    dout: &Tensor,
    weight_dims: &[usize],
    stride: usize,
    pad: usize,
    algo: ConvAlgo,
) -> Result<Tensor> {
    let g = CylConvGeom::new(x.dims(), weight_dims, stride, pad)?;
    x.contiguous()?
        .apply_op2_no_bwd(&dout.contiguous()?, &CylConvBwdWeight { g, algo })
}
