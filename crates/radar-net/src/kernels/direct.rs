//! Direct (implicit-GEMM) cylindrical convolution for f32 on AVX-512: no im2col matrix.
//!
//! The padded image is split into `s²` stride phases, `ph[ci][a][b][i][j] =
//! xpad[i·s + a][j·s + b]`, so that for every kernel tap `(ci, kh, kw)` the inputs of
//! consecutive outputs on the "flat" grid `n = oh·Wq + ow` are consecutive elements,
//! `ph[base(ci, kh mod s, kw mod s) + (kh / s)·Wq + kw / s + n]`. A register-blocked
//! micro-kernel (64 outputs × 6 output channels, 24 accumulators) runs the whole
//! reduction over `Ci·k²` taps with one contiguous load per 16 outputs and a broadcast
//! weight per channel; the columns `ow ≥ Wo` of the flat grid are computed and dropped.
//!
//! Backward-weight uses the same layout: `dW[co][tap] = Σ_n dout_flat[co][n] ·
//! ph[off(tap) + n]`, a micro-kernel of 6 output channels × 4 taps reducing over `n`.
//!
//! The opt-in bf16 forward ([`fwd_into_bf16`], inference only, CPUs with AVX512_BF16)
//! rounds the phase buffer and the weights to bf16 (nearest even) and interleaves pairs of
//! input channels, `pb[c'][phase][n] = (bf16 ph[2c'][phase][n], bf16 ph[2c' + 1][phase][n])`,
//! so that one `VDPBF16PS` multiplies two channels of 16 outputs and accumulates in f32:
//! the same tile of 64 outputs × 6 output channels over half as many (pair) taps.

use super::conv::{CylConvGeom, Epilogue};
use super::scratch::Scratch;
use rayon::prelude::*;

/// Outputs per micro-kernel tile (four 16-lane vectors).
const NT: usize = 64;
/// Output channels per micro-kernel tile.
const CT: usize = 6;

/// True when this CPU can run the direct kernels.
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Layout of the phase-split padded image of one image.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Flat {
    s: usize,
    hq: usize,
    wq: usize,
    /// `n` rounded up to whole tiles.
    npad: usize,
    /// Elements of the phase buffer including the read-ahead slack.
    len: usize,
}

impl Flat {
    pub(crate) fn new(g: &CylConvGeom) -> Self {
        let s = g.stride;
        let hq = (g.h + 2 * g.pad).div_ceil(s);
        let wq = (g.w + 2 * g.pad).div_ceil(s);
        let n = g.ho * wq;
        let npad = n.div_ceil(NT) * NT;
        let reach = (g.k / s) * wq + g.k / s;
        let len = g.ci * s * s * hq * wq + (npad - n) + reach + NT;
        Self {
            s,
            hq,
            wq,
            npad,
            len,
        }
    }
    fn plane(&self) -> usize {
        self.hq * self.wq
    }
    /// Offsets of every tap `(ci, kh, kw)` (in that order) into the phase buffer.
    fn offsets(&self, g: &CylConvGeom) -> Vec<usize> {
        let (s, k) = (self.s, g.k);
        let mut v = Vec::with_capacity(g.kdim());
        for ci in 0..g.ci {
            for kh in 0..k {
                for kw in 0..k {
                    let phase = (ci * s + kh % s) * s + kw % s;
                    v.push(phase * self.plane() + (kh / s) * self.wq + kw / s);
                }
            }
        }
        v
    }
}

/// Fills `ph` (all of it: phases no tap reads, padding rows and slack are zeros) with the
/// phase split of one image `x`; every element is written once (no zero-fill of the whole
/// buffer first).
fn split(g: &CylConvGeom, f: &Flat, x: &[f32], ph: &mut [f32]) {
    let (p, s, w) = (g.pad, f.s, g.w);
    let wpad = w + 2 * p;
    let used = s.min(g.k); // phases 0..used along each axis are read by some tap
    let mut row = vec![0f32; f.wq * s];
    // zeros where the copies below do not write: the padding rows of the phases that taps
    // read, the phases no tap reads, the slack after the last plane
    let plane = f.plane();
    for ci in 0..g.ci {
        for a in 0..s {
            for b in 0..s {
                let base = ((ci * s + a) * s + b) * plane;
                if a >= used || b >= used {
                    ph[base..base + plane].fill(0.0);
                    continue;
                }
                for i in 0..f.hq {
                    let r = i * s + a;
                    if r < p || r - p >= g.h {
                        ph[base + i * f.wq..base + (i + 1) * f.wq].fill(0.0);
                    }
                }
            }
        }
    }
    ph[g.ci * s * s * plane..].fill(0.0);
    for ci in 0..g.ci {
        let xc = &x[ci * g.h * w..(ci + 1) * g.h * w];
        for (ih, src) in xc.chunks_exact(w).enumerate() {
            let r = ih + p;
            let (i, a) = (r / s, r % s);
            if a >= used {
                continue;
            }
            let at = |b: usize| ((ci * s + a) * s + b) * f.plane() + i * f.wq;
            if s == 1 {
                let d = &mut ph[at(0)..at(0) + wpad];
                d[..p].copy_from_slice(&src[w - p..]);
                d[p..p + w].copy_from_slice(src);
                d[p + w..].copy_from_slice(&src[..p]);
                continue;
            }
            row[..p].copy_from_slice(&src[w - p..]);
            row[p..p + w].copy_from_slice(src);
            row[p + w..wpad].copy_from_slice(&src[..p]);
            if s == 2 && used == 2 {
                let (e, o) = (at(0), at(1));
                let (lo, hi) = ph.split_at_mut(o);
                for ((de, dod), pair) in lo[e..e + f.wq]
                    .iter_mut()
                    .zip(&mut hi[..f.wq])
                    .zip(row.chunks_exact(2))
                {
                    *de = pair[0];
                    *dod = pair[1];
                }
                continue;
            }
            for b in 0..used {
                let d = at(b);
                for (o, v) in ph[d..d + f.wq].iter_mut().zip(row[b..].iter().step_by(s)) {
                    *o = *v;
                }
            }
        }
    }
}

/// True when this CPU can run the bf16 forward ([`fwd_into_bf16`]): AVX-512F and
/// AVX512_BF16.
pub(crate) fn bf16_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// bf16 bits of `x` rounded to nearest even (finite `x`).
#[inline]
fn bf16_bits(x: f32) -> u32 {
    let bits = x.to_bits();
    (bits + 0x7fff + ((bits >> 16) & 1)) >> 16
}

/// The dword of the bf16 pair `(lo, hi)` as the bits of an f32 (the operand layout of
/// `VDPBF16PS`: the lower element in the low half).
#[inline]
fn bf16_pair(lo: f32, hi: f32) -> f32 {
    f32::from_bits(bf16_bits(lo) | (bf16_bits(hi) << 16))
}

/// Weights `(Co, Ci·k²)` as bf16 pairs of input channels, packed per tile of [`CT`]
/// channels: `[tile][pair tap][CT]` with pair tap `c'·k² + r` = (channel `2c'`, `2c' + 1`)
/// at kernel position `r`, zero-padded (channels and tiles).
fn pack_weights_bf16(g: &CylConvGeom, w: &[f32]) -> Vec<f32> {
    let kk = g.k * g.k;
    let (kd, kd2) = (g.kdim(), g.ci.div_ceil(2) * kk);
    let tiles = g.co.div_ceil(CT);
    let mut out = vec![0f32; tiles * kd2 * CT];
    for c in 0..g.co {
        let (t, j) = (c / CT, c % CT);
        let wc = &w[c * kd..(c + 1) * kd];
        for t2 in 0..kd2 {
            let (cp, r) = (t2 / kk, t2 % kk);
            let lo = wc[2 * cp * kk + r];
            let hi = if 2 * cp + 1 < g.ci {
                wc[(2 * cp + 1) * kk + r]
            } else {
                0.0
            };
            out[(t * kd2 + t2) * CT + j] = bf16_pair(lo, hi);
        }
    }
    out
}

/// Weights `(Co, Ci·k²)` packed per tile of [`CT`] channels: `[tile][tap][CT]`, zero-padded.
fn pack_weights(co: usize, kd: usize, w: &[f32]) -> Vec<f32> {
    let tiles = co.div_ceil(CT);
    let mut out = vec![0f32; tiles * kd * CT];
    for c in 0..co {
        let (t, j) = (c / CT, c % CT);
        for (tap, &v) in w[c * kd..(c + 1) * kd].iter().enumerate() {
            out[(t * kd + tap) * CT + j] = v;
        }
    }
    out
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::CT;
    use std::arch::x86_64::*;

    /// `out[j][0..64] = Σ_t w[t][j] · x[offs[t] .. +64]` for `j < CT` (row stride `ldo`).
    ///
    /// # Safety
    /// AVX-512F must be available; `x[offs[t] + 63]` must be in bounds for every `t`,
    /// `w` must hold `offs.len() · CT` values and `out` `(CT - 1) · ldo + 64`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn fwd_tile(
        x: *const f32,
        offs: &[usize],
        w: *const f32,
        out: *mut f32,
        ldo: usize,
    ) {
        // SAFETY: the caller upholds this function's contract (see above).
        unsafe {
            let z = _mm512_setzero_ps();
            let mut acc = [[z; 4]; CT];
            for (t, &o) in offs.iter().enumerate() {
                let p = x.add(o);
                let xv = [
                    _mm512_loadu_ps(p),
                    _mm512_loadu_ps(p.add(16)),
                    _mm512_loadu_ps(p.add(32)),
                    _mm512_loadu_ps(p.add(48)),
                ];
                let wp = w.add(t * CT);
                for (j, a) in acc.iter_mut().enumerate() {
                    let b = _mm512_set1_ps(*wp.add(j));
                    for (v, x) in a.iter_mut().zip(xv) {
                        *v = _mm512_fmadd_ps(x, b, *v);
                    }
                }
            }
            for (j, a) in acc.iter().enumerate() {
                for (v, x) in a.iter().enumerate() {
                    _mm512_storeu_ps(out.add(j * ldo + 16 * v), *x);
                }
            }
        }
    }

    /// `acc[j][i][lane] += Σ_{n ≡ lane} d[j·ldd + n] · x[offs[i] + n]` over `n < len` (a
    /// multiple of 16) for `j < CT`, `i < 4`: `acc` holds `CT · 4` vectors of 16 lanes.
    ///
    /// # Safety
    /// AVX-512F must be available; all reads must be in bounds and `acc` must hold
    /// `CT · 4 · 16` values.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn bwdw_tile(
        d: *const f32,
        ldd: usize,
        x: *const f32,
        offs: [usize; 4],
        len: usize,
        acc: *mut f32,
    ) {
        // SAFETY: the caller upholds this function's contract (see above).
        unsafe {
            let z = _mm512_setzero_ps();
            let mut a = [[z; 4]; CT];
            for (j, aj) in a.iter_mut().enumerate() {
                for (i, v) in aj.iter_mut().enumerate() {
                    *v = _mm512_loadu_ps(acc.add((j * 4 + i) * 16));
                }
            }
            let mut n = 0;
            while n < len {
                let xv = [
                    _mm512_loadu_ps(x.add(offs[0] + n)),
                    _mm512_loadu_ps(x.add(offs[1] + n)),
                    _mm512_loadu_ps(x.add(offs[2] + n)),
                    _mm512_loadu_ps(x.add(offs[3] + n)),
                ];
                for (j, aj) in a.iter_mut().enumerate() {
                    let dv = _mm512_loadu_ps(d.add(j * ldd + n));
                    for (v, x) in aj.iter_mut().zip(xv) {
                        *v = _mm512_fmadd_ps(x, dv, *v);
                    }
                }
                n += 16;
            }
            for (j, aj) in a.iter().enumerate() {
                for (i, v) in aj.iter().enumerate() {
                    _mm512_storeu_ps(acc.add((j * 4 + i) * 16), *v);
                }
            }
        }
    }
}

/// `out[j][0..64] = Σ_t pairs(w[t][j]) · pairs(x[offs[t] .. +64])` (bf16 pairs, f32
/// accumulation) for `j < CT` (row stride `ldo`): [`fwd_tile`]'s tile over pair taps.
///
/// # Safety
/// AVX-512F and AVX512_BF16 must be available; `x[offs[t] + 63]` must be in bounds for
/// every `t`, `w` must hold `offs.len() · CT` values and `out` `(CT - 1) · ldo + 64`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn fwd_tile_bf16(x: *const f32, offs: &[usize], w: *const f32, out: *mut f32, ldo: usize) {
    use std::arch::x86_64::*;
    // Reinterprets 16 dwords of bf16 pairs as the operand type of `VDPBF16PS`.
    #[inline(always)]
    fn pairs(v: __m512) -> __m512bh {
        // SAFETY: both are 64-byte plain SIMD values; every bit pattern is valid for both.
        unsafe { std::mem::transmute::<__m512, __m512bh>(v) }
    }
    // SAFETY: the caller upholds this function's contract (see above).
    unsafe {
        let z = _mm512_setzero_ps();
        let mut acc = [[z; 4]; CT];
        for (t, &o) in offs.iter().enumerate() {
            let p = x.add(o);
            let xv = [
                pairs(_mm512_loadu_ps(p)),
                pairs(_mm512_loadu_ps(p.add(16))),
                pairs(_mm512_loadu_ps(p.add(32))),
                pairs(_mm512_loadu_ps(p.add(48))),
            ];
            let wp = w.add(t * CT);
            for (j, a) in acc.iter_mut().enumerate() {
                let b = pairs(_mm512_set1_ps(*wp.add(j)));
                for (v, x) in a.iter_mut().zip(xv) {
                    *v = _mm512_dpbf16_ps(*v, x, b);
                }
            }
        }
        for (j, a) in acc.iter().enumerate() {
            for (v, x) in a.iter().enumerate() {
                _mm512_storeu_ps(out.add(j * ldo + 16 * v), *x);
            }
        }
    }
}

/// The phase buffer `ph` (of `g.ci` channels, see [`split`]) as bf16 pairs of channels in
/// `pb` (`ci.div_ceil(2)` pair channels of `s²` phase planes, then the same slack): an odd
/// last channel is paired with zeros.
fn pair_phases(g: &CylConvGeom, f: &Flat, ph: &[f32], pb: &mut [f32]) {
    let chan = f.s * f.s * f.plane();
    let pairs = g.ci.div_ceil(2);
    for cp in 0..pairs {
        let lo = &ph[2 * cp * chan..(2 * cp + 1) * chan];
        let dst = &mut pb[cp * chan..(cp + 1) * chan];
        if 2 * cp + 1 < g.ci {
            let hi = &ph[(2 * cp + 1) * chan..(2 * cp + 2) * chan];
            for ((d, &a), &b) in dst.iter_mut().zip(lo).zip(hi) {
                *d = bf16_pair(a, b);
            }
        } else {
            for (d, &a) in dst.iter_mut().zip(lo) {
                *d = bf16_pair(a, 0.0);
            }
        }
    }
    // the slack after the last plane is read (and multiplied by zero weights or dropped)
    pb[pairs * chan..].fill(0.0);
}

/// Forward of image `img` in bf16 pairs (see [`fwd_image`], whose layout and epilogue it
/// shares): `offs2` are the pair taps' offsets into the pair buffer, `wpk2` the weights of
/// [`pack_weights_bf16`].
#[allow(clippy::too_many_arguments)]
fn fwd_image_bf16(
    g: &CylConvGeom,
    f: &Flat,
    offs2: &[usize],
    wpk2: &[f32],
    x: &[f32],
    out: &mut [f32],
    par: bool,
    img: usize,
    epi: &Epilogue<'_, f32>,
) {
    let kd2 = offs2.len();
    let mut ph = Scratch::<f32>::take(f.len);
    split(g, f, x, &mut ph);
    let chan = f.s * f.s * f.plane();
    let mut pb = Scratch::<f32>::take(f.len - (g.ci - g.ci.div_ceil(2)) * chan);
    pair_phases(g, f, &ph, &mut pb);
    drop(ph);
    let tiles = g.co.div_ceil(CT);
    let mut y = Scratch::<f32>::take(tiles * CT * f.npad);
    let pb: &[f32] = &pb;
    let tile = |t: usize, yt: &mut [f32]| {
        let wt = &wpk2[t * kd2 * CT..(t + 1) * kd2 * CT];
        for n0 in (0..f.npad).step_by(NT) {
            // SAFETY: `bf16_available()` is asserted at the entry point; `pb` holds
            // `max(offs2) + npad + NT` elements (the pair channels' planes, then the slack
            // of `Flat::len`), `wt` holds `kd2 · CT`, and `yt` holds `CT · npad` with
            // `n0 + NT <= npad`.
            debug_assert!(offs2.iter().all(|&o| o + n0 + NT <= pb.len()));
            debug_assert!(wt.len() == offs2.len() * CT && n0 + NT <= f.npad);
            debug_assert!(yt.len() >= (CT - 1) * f.npad + n0 + NT);
            #[cfg(target_arch = "x86_64")]
            unsafe {
                fwd_tile_bf16(
                    pb.as_ptr().add(n0),
                    offs2,
                    wt.as_ptr(),
                    yt.as_mut_ptr().add(n0),
                    f.npad,
                );
            }
        }
    };
    if par {
        y.par_chunks_mut(CT * f.npad)
            .enumerate()
            .for_each(|(t, yt)| tile(t, yt));
    } else {
        for (t, yt) in y.chunks_mut(CT * f.npad).enumerate() {
            tile(t, yt);
        }
    }
    compact(g, f, &y, out, img, epi);
}

/// Forward of a batch with bf16 inputs and weights (f32 accumulation, AVX512_BF16) into
/// `out`, `epi` applied per image; parallel as [`fwd_into`].
pub(crate) fn fwd_into_bf16(
    g: &CylConvGeom,
    x: &[f32],
    w: &[f32],
    out: &mut [f32],
    epi: &Epilogue<'_, f32>,
) {
    assert!(
        bf16_available(),
        "the bf16 direct kernels need AVX-512F and AVX512_BF16"
    );
    let f = Flat::new(g);
    let pair_geom = CylConvGeom {
        ci: g.ci.div_ceil(2),
        ..*g
    };
    let offs2 = f.offsets(&pair_geom);
    let wpk2 = pack_weights_bf16(g, w);
    let (ni, no) = (g.ci * g.h * g.w, g.co * g.npix());
    let nt = rayon::current_num_threads();
    if g.b >= nt && nt > 1 {
        out.par_chunks_mut(no)
            .zip(x.par_chunks(ni))
            .enumerate()
            .for_each(|(i, (o, xb))| {
                fwd_image_bf16(g, &f, &offs2, &wpk2, xb, o, false, i, epi);
            });
    } else {
        for (i, (o, xb)) in out.chunks_mut(no).zip(x.chunks(ni)).enumerate() {
            fwd_image_bf16(g, &f, &offs2, &wpk2, xb, o, nt > 1, i, epi);
        }
    }
}

/// Forward of image `img` of the batch into `out` (`Co × Ho·Wo`) with `epi`; the channel
/// tiles in parallel when `par`.
#[allow(clippy::too_many_arguments)]
fn fwd_image(
    g: &CylConvGeom,
    f: &Flat,
    offs: &[usize],
    wpk: &[f32],
    x: &[f32],
    out: &mut [f32],
    par: bool,
    img: usize,
    epi: &Epilogue<'_, f32>,
) {
    let kd = g.kdim();
    let mut ph = Scratch::<f32>::take(f.len);
    split(g, f, x, &mut ph);
    let tiles = g.co.div_ceil(CT);
    let mut y = Scratch::<f32>::take(tiles * CT * f.npad);
    let ph: &[f32] = &ph;
    let tile = |t: usize, yt: &mut [f32]| {
        let wt = &wpk[t * kd * CT..(t + 1) * kd * CT];
        for n0 in (0..f.npad).step_by(NT) {
            // SAFETY: `available()` is asserted at the entry point; `ph` holds
            // `max(offs) + npad + NT` elements (see `Flat::len`), `wt` holds `kd · CT`,
            // and `yt` holds `CT · npad` with `n0 + NT <= npad`.
            debug_assert!(offs.iter().all(|&o| o + n0 + NT <= ph.len()));
            debug_assert!(wt.len() == offs.len() * CT && n0 + NT <= f.npad);
            debug_assert!(yt.len() >= (CT - 1) * f.npad + n0 + NT);
            #[cfg(target_arch = "x86_64")]
            unsafe {
                avx512::fwd_tile(
                    ph.as_ptr().add(n0),
                    offs,
                    wt.as_ptr(),
                    yt.as_mut_ptr().add(n0),
                    f.npad,
                );
            }
        }
    };
    if par {
        y.par_chunks_mut(CT * f.npad)
            .enumerate()
            .for_each(|(t, yt)| tile(t, yt));
    } else {
        for (t, yt) in y.chunks_mut(CT * f.npad).enumerate() {
            tile(t, yt);
        }
    }
    compact(g, f, &y, out, img, epi);
}

/// Compaction of the flat grid `y` (`CT`-padded channels × `npad`) into `out`, with the
/// epilogue applied on the way.
fn compact(
    g: &CylConvGeom,
    f: &Flat,
    y: &[f32],
    out: &mut [f32],
    img: usize,
    epi: &Epilogue<'_, f32>,
) {
    let npix = g.npix();
    let no = g.co * npix;
    for c in 0..g.co {
        let src = &y[c * f.npad..];
        let dst = &mut out[c * npix..(c + 1) * npix];
        for (oh, d) in dst.chunks_exact_mut(g.wo).enumerate() {
            d.copy_from_slice(&src[oh * f.wq..oh * f.wq + g.wo]);
            if !epi.is_none() {
                let at = img * no + c * npix + oh * g.wo;
                let res = epi.residual.map(|r| &r[at..at + g.wo]);
                epi.apply_row(c, res, d);
            }
        }
    }
}

/// Forward of a batch (f32, AVX-512) into `out`, `epi` applied per image: images in
/// parallel, or the channel tiles of each image when there are fewer images than threads.
pub(crate) fn fwd_into(
    g: &CylConvGeom,
    x: &[f32],
    w: &[f32],
    out: &mut [f32],
    epi: &Epilogue<'_, f32>,
) {
    assert!(available(), "the direct kernels need AVX-512F");
    let f = Flat::new(g);
    let offs = f.offsets(g);
    let wpk = pack_weights(g.co, g.kdim(), w);
    let (ni, no) = (g.ci * g.h * g.w, g.co * g.npix());
    let nt = rayon::current_num_threads();
    if g.b >= nt && nt > 1 {
        out.par_chunks_mut(no)
            .zip(x.par_chunks(ni))
            .enumerate()
            .for_each(|(i, (o, xb))| {
                fwd_image(g, &f, &offs, &wpk, xb, o, false, i, epi);
            });
    } else {
        for (i, (o, xb)) in out.chunks_mut(no).zip(x.chunks(ni)).enumerate() {
            fwd_image(g, &f, &offs, &wpk, xb, o, nt > 1, i, epi);
        }
    }
}

/// Forward of a batch (f32, AVX-512).
pub(crate) fn fwd(g: &CylConvGeom, x: &[f32], w: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; g.b * g.co * g.npix()];
    fwd_into(g, x, w, &mut out, &Epilogue::none());
    out
}

/// Backward-weight of a batch (f32, AVX-512): `dW = Σ_b dout_flat[b] · ph[b]ᵀ`.
pub(crate) fn bwd_weight(g: &CylConvGeom, x: &[f32], dout: &[f32]) -> Vec<f32> {
    assert!(available(), "the direct kernels need AVX-512F");
    let f = Flat::new(g);
    let offs = f.offsets(g);
    let kd = g.kdim();
    let (ni, no, npix) = (g.ci * g.h * g.w, g.co * g.npix(), g.npix());
    let tiles = g.co.div_ceil(CT);
    let taps4 = kd.div_ceil(4);
    let one = |xb: &[f32], db: &[f32], dw: &mut [f64]| {
        let mut ph = Scratch::<f32>::take(f.len);
        split(g, &f, xb, &mut ph);
        // dout on the flat grid, zero in the dropped columns and the tile padding, and
        // CT-padded in channels
        let mut d = Scratch::<f32>::zeroed(tiles * CT * f.npad);
        for c in 0..g.co {
            let src = &db[c * npix..(c + 1) * npix];
            for (oh, row) in src.chunks_exact(g.wo).enumerate() {
                let o = c * f.npad + oh * f.wq;
                d[o..o + g.wo].copy_from_slice(row);
            }
        }
        let last = *offs.last().unwrap_or(&0);
        let quad = |q: usize| {
            let mut o4 = [last; 4];
            for (i, o) in o4.iter_mut().enumerate() {
                if let Some(&v) = offs.get(q * 4 + i) {
                    *o = v;
                }
            }
            o4
        };
        // vector accumulators [tile][quad][CT][4][16], the flat grid in chunks of `NB`
        // so that the chunk's rows of `d` and `ph` stay in L1/L2 across tiles and quads
        const NB: usize = 512;
        let block = CT * 4 * 16;
        let mut accv = Scratch::<f32>::zeroed(tiles * taps4 * block);
        for n0 in (0..f.npad).step_by(NB) {
            let len = NB.min(f.npad - n0);
            for t in 0..tiles {
                for q in 0..taps4 {
                    // SAFETY: `available()` is asserted at the entry point; the reads
                    // `ph[o4[i] + n]` for `n < npad` stay inside `Flat::len`,
                    // `d[(t·CT + j)·npad + n]` inside `tiles · CT · npad`, and the
                    // accumulator block inside `accv`.
                    debug_assert!(quad(q).iter().all(|&o| o + n0 + len <= ph.len()));
                    debug_assert!((t * CT + CT - 1) * f.npad + n0 + len <= d.len());
                    debug_assert!((t * taps4 + q + 1) * block <= accv.len());
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        avx512::bwdw_tile(
                            d.as_ptr().add(t * CT * f.npad + n0),
                            f.npad,
                            ph.as_ptr().add(n0),
                            quad(q),
                            len,
                            accv.as_mut_ptr().add((t * taps4 + q) * block),
                        );
                    }
                }
            }
        }
        for t in 0..tiles {
            for q in 0..taps4 {
                let blk = &accv[(t * taps4 + q) * block..][..block];
                for (j, lanes4) in blk.chunks_exact(4 * 16).enumerate() {
                    let c = t * CT + j;
                    if c >= g.co {
                        break;
                    }
                    for (i, lanes) in lanes4.chunks_exact(16).enumerate() {
                        let tap = q * 4 + i;
                        if tap < kd {
                            dw[c * kd + tap] += lanes.iter().map(|&v| f64::from(v)).sum::<f64>();
                        }
                    }
                }
            }
        }
    };
    let nt = rayon::current_num_threads().clamp(1, g.b.max(1));
    let per = g.b.div_ceil(nt);
    let part = |t: usize| {
        let mut dw = vec![0f64; g.co * kd];
        for bi in t * per..((t + 1) * per).min(g.b) {
            one(
                &x[bi * ni..(bi + 1) * ni],
                &dout[bi * no..(bi + 1) * no],
                &mut dw,
            );
        }
        dw
    };
    // one thread: stay on the caller's thread (no hand-off to the pool)
    let parts: Vec<Vec<f64>> = if nt > 1 {
        (0..nt).into_par_iter().map(part).collect()
    } else {
        vec![part(0)]
    };
    let mut dw = vec![0f32; g.co * kd];
    for (i, o) in dw.iter_mut().enumerate() {
        *o = parts.iter().map(|p| p[i]).sum::<f64>() as f32;
    }
    dw
}

/// True when [`bwd_input_s2`] handles geometry `g`: a 3 × 3 convolution with stride 2,
/// padding 1 and an even width (the blocks' first convolutions; an odd width mixes the
/// column phases across the circular seam).
pub(crate) fn s2_applies(g: &CylConvGeom) -> bool {
    g.k == 3 && g.stride == 2 && g.pad == 1 && g.w >= 2 && g.w.is_multiple_of(2)
}

/// Where one tap of a stride-2 backward-input phase reads and which weight it takes.
#[derive(Clone, Copy)]
enum S2Tap {
    /// `w[co][ci][kh][kw]` of the 3 × 3 convolution.
    Main { co: usize, kh: usize, kw: usize },
    /// `wd[cd][ci]` of the 1 × 1 downsample convolution.
    Ds { cd: usize },
}

/// Backward-input of a 3 × 3, stride-2, padding-1 cylindrical convolution on an even
/// width ([`s2_applies`]), plus, when `ds = Some((cd, dout_d, w_d))`, that of a 1 × 1
/// stride-2 convolution without padding of the same input (`cd` output channels, weight
/// `(cd, Ci)`, gradient `(B, cd, Ho, Wo)`): the two input gradients summed, written to
/// every element of `dx` (`B × Ci × H × W`).
///
/// Each parity class `(a, b)` of input pixels `(2i + a, 2j + b)` receives a fixed subset
/// of the taps (`kh = 1` for even rows; `kh = 0` one output row down and `kh = 2` for odd
/// rows; the same along the width, circular), so every class is a small stride-1
/// correlation of the output gradient. It runs on the direct forward micro-kernel over
/// the gradient padded by one zero row below and one circular column on the right; the
/// downsample taps join the `(0, 0)` class. No `col2im`, no accumulation pass.
pub(crate) fn bwd_input_s2(
    g: &CylConvGeom,
    dout: &[f32],
    w: &[f32],
    ds: Option<(usize, &[f32], &[f32])>,
    dx: &mut [f32],
) {
    assert!(available(), "the direct kernels need AVX-512F");
    debug_assert!(s2_applies(g));
    let (ho, wo, ci) = (g.ho, g.wo, g.ci);
    let cd = ds.map_or(0, |d| d.0);
    let ch = g.co + cd;
    let wq = wo + 1;
    let plane = (ho + 1) * wq;
    let npad = (ho * wq).div_ceil(NT) * NT;
    let len = ch * plane + npad + wq + 2;
    // taps per class (a, b): (kernel row, row shift) pairs times (kernel column, shift)
    let sub = |a: usize| -> &'static [(usize, usize)] {
        if a == 0 {
            &[(1, 0)]
        } else {
            &[(0, 1), (2, 0)]
        }
    };
    let tiles = ci.div_ceil(CT);
    let classes: Vec<(usize, usize, Vec<usize>, Vec<f32>)> = [(0, 0), (0, 1), (1, 0), (1, 1)]
        .into_iter()
        .map(|(a, b)| {
            let mut taps = Vec::new();
            for co in 0..g.co {
                for &(kh, dh) in sub(a) {
                    for &(kw, dw) in sub(b) {
                        taps.push((co * plane + dh * wq + dw, S2Tap::Main { co, kh, kw }));
                    }
                }
            }
            if a == 0 && b == 0 {
                for c in 0..cd {
                    taps.push(((g.co + c) * plane, S2Tap::Ds { cd: c }));
                }
            }
            let nt = taps.len();
            let mut wpk = vec![0f32; tiles * nt * CT];
            for i in 0..ci {
                let (t, j) = (i / CT, i % CT);
                for (k, &(_, tap)) in taps.iter().enumerate() {
                    wpk[(t * nt + k) * CT + j] = match tap {
                        S2Tap::Main { co, kh, kw } => w[((co * ci + i) * 3 + kh) * 3 + kw],
                        S2Tap::Ds { cd: c } => ds.map_or(0.0, |d| d.2[c * ci + i]),
                    };
                }
            }
            let rows = if a == 0 { ho } else { g.h / 2 };
            (
                a * 2 + b,
                rows,
                taps.into_iter().map(|t| t.0).collect(),
                wpk,
            )
        })
        .collect();
    let (npix, ni) = (g.npix(), ci * g.h * g.w);
    let image = |bi: usize, dxb: &mut [f32], par: bool| {
        let mut d = Scratch::<f32>::take(len);
        for c in 0..ch {
            let src = if c < g.co {
                &dout[(bi * g.co + c) * npix..][..npix]
            } else {
                let (_, dd, _) = ds.expect("downsample channels without a gradient");
                &dd[(bi * cd + c - g.co) * npix..][..npix]
            };
            let dpl = &mut d[c * plane..(c + 1) * plane];
            for (row, dst) in src.chunks_exact(wo).zip(dpl.chunks_exact_mut(wq)) {
                dst[..wo].copy_from_slice(row);
                dst[wo] = row[0];
            }
            dpl[ho * wq..].fill(0.0);
        }
        d[ch * plane..].fill(0.0);
        let d: &[f32] = &d;
        // per tile of CT input channels: both column classes of a row class, then their
        // interleave into the tile's rows 2i + a while the class outputs are in cache
        let tile = |t: usize, dxt: &mut [f32]| {
            let mut ys = [
                Scratch::<f32>::take(CT * npad),
                Scratch::<f32>::take(CT * npad),
            ];
            for a in 0..2 {
                for (b, y) in ys.iter_mut().enumerate() {
                    let (_, rows, offs, wpk) = &classes[a * 2 + b];
                    let nt = offs.len();
                    let wt = &wpk[t * nt * CT..(t + 1) * nt * CT];
                    for n0 in (0..(rows * wq).div_ceil(NT) * NT).step_by(NT) {
                        // SAFETY: `available()` is asserted at the entry point; every read
                        // `d[off + n0 + 63]` stays below `(ch - 1)·plane + wq + 1 + npad
                        // < len`, `wt` holds `nt · CT` values and `y` `CT · npad` with
                        // `n0 + NT <= npad`.
                        debug_assert!(offs.iter().all(|&o| o + n0 + NT <= d.len()));
                        debug_assert!(wt.len() == nt * CT && n0 + NT <= npad);
                        debug_assert!(y.len() >= (CT - 1) * npad + n0 + NT);
                        #[cfg(target_arch = "x86_64")]
                        unsafe {
                            avx512::fwd_tile(
                                d.as_ptr().add(n0),
                                offs,
                                wt.as_ptr(),
                                y.as_mut_ptr().add(n0),
                                npad,
                            );
                        }
                    }
                }
                let rows = classes[a * 2].1;
                let (y0, y1): (&[f32], &[f32]) = (&ys[0], &ys[1]);
                for (c, plane) in dxt.chunks_exact_mut(g.h * g.w).enumerate() {
                    for i in 0..rows {
                        let at = c * npad + i * wq;
                        let (e, o) = (&y0[at..at + wo], &y1[at..at + wo]);
                        let dst = &mut plane[(2 * i + a) * g.w..][..g.w];
                        for (pair, (&p, &q)) in dst.chunks_exact_mut(2).zip(e.iter().zip(o)) {
                            pair[0] = p;
                            pair[1] = q;
                        }
                    }
                }
            }
        };
        let tl = CT * g.h * g.w;
        if par {
            dxb.par_chunks_mut(tl)
                .enumerate()
                .for_each(|(t, dxt)| tile(t, dxt));
        } else {
            for (t, dxt) in dxb.chunks_mut(tl).enumerate() {
                tile(t, dxt);
            }
        }
    };
    let nt = rayon::current_num_threads();
    if g.b >= nt && nt > 1 {
        dx.par_chunks_mut(ni)
            .enumerate()
            .for_each(|(bi, dxb)| image(bi, dxb, false));
    } else {
        for (bi, dxb) in dx.chunks_mut(ni).enumerate() {
            image(bi, dxb, nt > 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeded values in [-1, 1) (a multiplicative LCG, no RNG crate needed here).
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    fn rounded(v: &[f32]) -> Vec<f32> {
        v.iter()
            .map(|&x| f32::from_bits(bf16_bits(x) << 16))
            .collect()
    }

    /// The bf16 forward equals the f32 direct forward of the bf16-rounded input and
    /// weights up to f32 accumulation order (products of bf16 values are exact in f32):
    /// odd and even channel counts (an odd last channel pairs with zeros), strides 1 and 2,
    /// kernels 3 and 5, batch 1 and 3, a channel count off the 6-channel tile, and an
    /// epilogue. Skipped (with a note) on CPUs without AVX512_BF16.
    #[test]
    fn bf16_forward_matches_f32_on_rounded_operands() {
        if !bf16_available() {
            eprintln!("no AVX512_BF16 on this CPU: bf16 forward test skipped");
            return;
        }
        for (i, &(b, ci, h, w, co, k, s)) in [
            (1, 1, 20, 48, 8, 5, 2),
            (3, 5, 16, 32, 13, 3, 1),
            (2, 8, 12, 24, 6, 3, 2),
            (1, 32, 16, 48, 32, 3, 1),
        ]
        .iter()
        .enumerate()
        {
            let g = CylConvGeom::new(&[b, ci, h, w], &[co, ci, k, k], s, k / 2).unwrap();
            let x = values(b * ci * h * w, 2 * i as u64);
            let wt = values(co * ci * k * k, 2 * i as u64 + 1);
            let n = b * co * g.npix();
            let (mut got, mut want) = (vec![0f32; n], vec![0f32; n]);
            fwd_into_bf16(&g, &x, &wt, &mut got, &Epilogue::none());
            fwd_into(
                &g,
                &rounded(&x),
                &rounded(&wt),
                &mut want,
                &Epilogue::none(),
            );
            // |Σ| ≤ Ci·k² (operands in [-1, 1]): f32 reordering error far below 1e-4 of it
            let tol = 1e-6 * (ci * k * k) as f32;
            let worst = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(
                worst <= tol,
                "case {i}: max |bf16 − f32(rounded)| = {worst} > {tol}"
            );
            // and it is not the unrounded f32 result (the bf16 path did run)
            let mut exact = vec![0f32; n];
            fwd_into(&g, &x, &wt, &mut exact, &Epilogue::none());
            assert!(got.iter().zip(&exact).any(|(a, b)| a != b), "case {i}");
        }
    }

    #[test]
    fn bf16_pairs_round_to_nearest_even_low_element_first() {
        assert_eq!(bf16_pair(1.0, -2.0).to_bits(), 0xc000_3f80);
        // 1 + 2⁻⁸ is halfway between 1 and 1 + 2⁻⁷: ties to even (1.0)
        assert_eq!(bf16_bits(1.0 + 2f32.powi(-8)), 0x3f80);
        assert_eq!(bf16_bits(1.0 + 3.0 * 2f32.powi(-8)), 0x3f82);
    }
}
