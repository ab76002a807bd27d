//! Area downsampling that reproduces OpenCV's `cv::resize(..., INTER_AREA)` for 8-bit
//! single-channel images.
//!
//! # What OpenCV computes (and this module reproduces)
//!
//! For a downscale (`src ≥ dst` on both axes) OpenCV builds, per axis, a table of
//! `(dst index, src index, weight)` triples. With `scale = 1 / (dst / src)` (computed in
//! f64 exactly that way), destination cell `d` spans `[d·scale, d·scale + scale)` in source
//! coordinates; `cell = min(scale, src − d·scale)`. Its entries are, in this order:
//!
//! 1. the partially covered source pixel on the left, if the cell starts more than 1e-3
//!    inside it, weight `(⌈d·scale⌉ − d·scale) / cell`;
//! 2. every fully covered source pixel, weight `1 / cell`;
//! 3. the partially covered pixel on the right, if more than 1e-3 of it is covered,
//!    weight `min(fraction, 1, cell) / cell`,
//!
//! with the end index clamped to `src − 1`. Weights are stored as f32.
//!
//! The image is then processed one source row at a time, all in f32: each source row is
//! reduced horizontally (`buf[dx] += S[sx] · α`, in table order, starting from 0), and the
//! reduced rows are accumulated vertically (`sum[dx] = β · buf[dx]` for the first source
//! row of a destination row, `sum[dx] += β · buf[dx]` for the next ones, in table order).
//! The result is rounded to nearest with ties to even and saturated to 0..=255
//! (`saturate_cast<uchar>(float)`).
//!
//! When both scale factors are exact integers OpenCV takes its "fast" path instead (the
//! plain mean of each `sx × sy` block, `saturate_cast(sum · (1/area))`); that is done here
//! too. OpenCV's SIMD kernel for the 2 × 2 case rounds halves up, this one rounds them to
//! even: at most 1 grey level apart, and none of RadarLoc's resizes has integer factors on
//! both axes.
//!
//! Every operation above is performed in the same precision and the same order as OpenCV's
//! scalar code (f32 products and sums, no fused multiply-add; the implementation only
//! changes *which* independent sums are computed together, never the order inside one),
//! so outputs are expected to be bit-identical. The parity test requires at most 1 grey
//! level of difference on the four fixture images; they currently match exactly.

use crate::error::{PolarError, Result};
use crate::image::PolarImage;

/// Per-axis table of an area resize. The taps of one destination cell always cover
/// consecutive source pixels (left partial, full ones, right partial), so a cell is stored
/// as its first source index plus `taps` weights: the real ones first, in OpenCV's order,
/// then zero-weight padding, which leaves the f32 sums bit-identical (`x + S·0 = x` for
/// the non-negative finite values involved).
///
/// When long runs of consecutive cells start at consecutive source pixels (`first_d = d +
/// c`, e.g. 400 → 384 columns: runs of about 24 cells), the table also keeps those runs
/// and tap-major weights, so each tap becomes one contiguous multiply–add sweep over the
/// run that the compiler vectorises. Every cell still sums `0 + p_0 + p_1 + …` in the same
/// order, so both forms give identical f32 results.
#[derive(Debug, Clone)]
struct AxisTable {
    taps: usize,
    first: Vec<u32>,
    weight: Vec<f32>,
    runs: Option<Runs>,
}

/// Runs of cells with `first_d − d` constant, and the weights stored tap-major
/// (`weight[k * cells + d]`).
#[derive(Debug, Clone)]
struct Runs {
    runs: Vec<Run>,
    weight: Vec<f32>,
}

#[derive(Debug, Clone, Copy)]
struct Run {
    start: usize,
    end: usize,
    offset: usize,
}

/// Use the run form when runs average at least this many cells.
const MIN_MEAN_RUN: usize = 8;

/// One entry of OpenCV's area table.
#[derive(Debug, Clone, Copy)]
struct Tap {
    dst: usize,
    src: usize,
    weight: f32,
}

/// The table of `computeResizeAreaTab`, as a flat list in OpenCV's order.
fn area_taps(src_size: usize, dst_size: usize, scale: f64) -> Vec<Tap> {
    let mut taps = Vec::with_capacity(src_size + dst_size + 2);
    let ssize = src_size as f64;
    let last = src_size as i64 - 1;
    for d in 0..dst_size {
        let fs1 = d as f64 * scale;
        let fs2 = fs1 + scale;
        let cell = scale.min(ssize - fs1);
        let mut s2 = fs2.floor() as i64;
        s2 = s2.min(last);
        let s1 = (fs1.ceil() as i64).min(s2);
        if s1 as f64 - fs1 > 1e-3 {
            taps.push(Tap {
                dst: d,
                src: (s1 - 1) as usize,
                weight: ((s1 as f64 - fs1) / cell) as f32,
            });
        }
        for s in s1..s2 {
            taps.push(Tap {
                dst: d,
                src: s as usize,
                weight: (1.0 / cell) as f32,
            });
        }
        if fs2 - s2 as f64 > 1e-3 {
            taps.push(Tap {
                dst: d,
                src: s2 as usize,
                weight: ((fs2 - s2 as f64).min(1.0).min(cell) / cell) as f32,
            });
        }
    }
    taps
}

impl AxisTable {
    fn new(taps: &[Tap], dst_size: usize) -> Self {
        let mut first = vec![u32::MAX; dst_size];
        let mut last = vec![0u32; dst_size];
        for t in taps {
            let s = t.src as u32;
            first[t.dst] = first[t.dst].min(s);
            last[t.dst] = last[t.dst].max(s);
        }
        for f in &mut first {
            if *f == u32::MAX {
                *f = 0;
            }
        }
        let width = first
            .iter()
            .zip(&last)
            .map(|(&f, &l)| (l.saturating_sub(f) + 1) as usize)
            .max()
            .unwrap_or(1);
        let mut weight = vec![0f32; dst_size * width];
        for t in taps {
            let k = t.src - first[t.dst] as usize;
            weight[t.dst * width + k] = t.weight;
        }
        let runs = Self::runs(&first, &weight, width);
        Self {
            taps: width,
            first,
            weight,
            runs,
        }
    }

    fn runs(first: &[u32], weight: &[f32], taps: usize) -> Option<Runs> {
        let cells = first.len();
        let mut runs: Vec<Run> = Vec::new();
        for (d, &f) in first.iter().enumerate() {
            let offset = (f as usize).checked_sub(d)?;
            match runs.last_mut() {
                Some(run) if run.offset == offset => run.end = d + 1,
                _ => runs.push(Run {
                    start: d,
                    end: d + 1,
                    offset,
                }),
            }
        }
        if runs.is_empty() || cells / runs.len() < MIN_MEAN_RUN {
            return None;
        }
        let mut tap_major = vec![0f32; taps * cells];
        for (d, w) in weight.chunks_exact(taps).enumerate() {
            for (k, &a) in w.iter().enumerate() {
                tap_major[k * cells + d] = a;
            }
        }
        Some(Runs {
            runs,
            weight: tap_major,
        })
    }
}

/// A precomputed OpenCV-compatible `INTER_AREA` downscale from one image size to another.
/// Build it once and reuse it for every scan of that size.
#[derive(Debug, Clone)]
pub struct AreaResizer {
    src_width: usize,
    src_height: usize,
    dst_width: usize,
    dst_height: usize,
    kind: Kind,
}

#[derive(Debug, Clone)]
enum Kind {
    /// Integer factors on both axes: block means.
    Blocks { fx: usize, fy: usize, inv_area: f32 },
    /// The generic fractional-weight path.
    Generic { x: AxisTable, y: Vec<Tap> },
}

impl AreaResizer {
    /// Plans a resize of `src_width × src_height` images to `dst_width × dst_height`
    /// (width = columns = azimuths, height = rows = range bins, as in `cv2.resize(img,
    /// (width, height))`). Only downscales (or equal sizes) are supported.
    pub fn new(
        src_width: usize,
        src_height: usize,
        dst_width: usize,
        dst_height: usize,
    ) -> Result<Self> {
        let unsupported = |reason| PolarError::UnsupportedResize {
            src_width,
            src_height,
            dst_width,
            dst_height,
            reason,
        };
        if src_width == 0 || src_height == 0 || dst_width == 0 || dst_height == 0 {
            return Err(unsupported("sizes must be non-zero"));
        }
        if dst_width > src_width || dst_height > src_height {
            return Err(unsupported(
                "INTER_AREA upscaling is not implemented (only downscales are)",
            ));
        }
        if src_width > u32::MAX as usize || src_height > u32::MAX as usize {
            return Err(unsupported("source image too large"));
        }
        // As OpenCV: inverse scale first, then its reciprocal.
        let scale_x = 1.0 / (dst_width as f64 / src_width as f64);
        let scale_y = 1.0 / (dst_height as f64 / src_height as f64);
        let ix = scale_x.round();
        let iy = scale_y.round();
        let kind = if (scale_x - ix).abs() < f64::EPSILON && (scale_y - iy).abs() < f64::EPSILON {
            let (fx, fy) = (ix as usize, iy as usize);
            Kind::Blocks {
                fx,
                fy,
                inv_area: 1.0 / (fx * fy) as f32,
            }
        } else {
            let xt = area_taps(src_width, dst_width, scale_x);
            Kind::Generic {
                x: AxisTable::new(&xt, dst_width),
                y: area_taps(src_height, dst_height, scale_y),
            }
        };
        Ok(Self {
            src_width,
            src_height,
            dst_width,
            dst_height,
            kind,
        })
    }

    /// Source `(width, height)` this resizer expects.
    pub fn src_size(&self) -> (usize, usize) {
        (self.src_width, self.src_height)
    }

    /// Destination `(width, height)` this resizer produces.
    pub fn dst_size(&self) -> (usize, usize) {
        (self.dst_width, self.dst_height)
    }

    /// Resizes `src` (which must be `src_width` azimuths × `src_height` range bins).
    pub fn resize(&self, src: &PolarImage<u8>) -> Result<PolarImage<u8>> {
        if src.width() != self.src_width || src.height() != self.src_height {
            return Err(PolarError::InvalidInput {
                what: "area resize source".into(),
                reason: format!(
                    "image is {}×{}, the resizer was built for {}×{}",
                    src.width(),
                    src.height(),
                    self.src_width,
                    self.src_height
                ),
            });
        }
        let mut out = vec![0u8; self.dst_width * self.dst_height];
        self.resize_slice(src.data(), &mut out)?;
        PolarImage::from_vec(self.dst_height, self.dst_width, out)
    }

    /// Resizes a row-major `src_width × src_height` buffer into `dst`
    /// (`dst_width × dst_height`).
    pub fn resize_slice(&self, src: &[u8], dst: &mut [u8]) -> Result<()> {
        let expect_src = self.src_width * self.src_height;
        let expect_dst = self.dst_width * self.dst_height;
        if src.len() != expect_src {
            return Err(PolarError::ShapeMismatch {
                what: "area resize source buffer".into(),
                expected: expect_src,
                found: src.len(),
            });
        }
        if dst.len() != expect_dst {
            return Err(PolarError::ShapeMismatch {
                what: "area resize destination buffer".into(),
                expected: expect_dst,
                found: dst.len(),
            });
        }
        match &self.kind {
            Kind::Blocks { fx, fy, inv_area } => self.blocks(src, dst, *fx, *fy, *inv_area),
            Kind::Generic { x, y } => self.generic(src, dst, x, y),
        }
        Ok(())
    }

    fn blocks(&self, src: &[u8], dst: &mut [u8], fx: usize, fy: usize, inv_area: f32) {
        let sw = self.src_width;
        let mut sums = vec![0u32; self.dst_width];
        for (dy, out_row) in dst.chunks_exact_mut(self.dst_width).enumerate() {
            sums.fill(0);
            for sy in dy * fy..(dy + 1) * fy {
                let row = &src[sy * sw..(sy + 1) * sw];
                for (s, block) in sums.iter_mut().zip(row.chunks_exact(fx)) {
                    *s += block.iter().map(|&v| u32::from(v)).sum::<u32>();
                }
            }
            for (o, &s) in out_row.iter_mut().zip(&sums) {
                *o = saturate_u8(s as f32 * inv_area);
            }
        }
    }

    fn generic(&self, src: &[u8], dst: &mut [u8], x: &AxisTable, y: &[Tap]) {
        let sw = self.src_width;
        let dw = self.dst_width;
        // The source row in f32, followed by `taps` zeros for the padding taps.
        let mut row_f = vec![0f32; sw + x.taps];
        let mut buf = vec![0f32; dw];
        let mut sum = vec![0f32; dw];
        let mut buf_row = usize::MAX;
        let mut prev_dy = y.first().map_or(0, |t| t.dst);
        for tap in y {
            if tap.src != buf_row {
                let row = &src[tap.src * sw..(tap.src + 1) * sw];
                for (f, &v) in row_f.iter_mut().zip(row) {
                    *f = f32::from(v);
                }
                horizontal(&row_f, x, &mut buf);
                buf_row = tap.src;
            }
            let beta = tap.weight;
            if tap.dst != prev_dy {
                let out_row = &mut dst[prev_dy * dw..(prev_dy + 1) * dw];
                for ((o, s), &b) in out_row.iter_mut().zip(sum.iter_mut()).zip(&buf) {
                    *o = saturate_u8(*s);
                    *s = beta * b;
                }
                prev_dy = tap.dst;
            } else {
                for (s, &b) in sum.iter_mut().zip(&buf) {
                    *s += beta * b;
                }
            }
        }
        let out_row = &mut dst[prev_dy * dw..(prev_dy + 1) * dw];
        for (o, &s) in out_row.iter_mut().zip(&sum) {
            *o = saturate_u8(s);
        }
    }
}

/// Horizontal reduction of one source row: `buf[d] = Σ_k row[first_d + k] · α_dk`, summed
/// from 0 in table order. `row` carries `taps` zeros after the pixels, read only by
/// zero-weight padding taps.
fn horizontal(row: &[f32], x: &AxisTable, buf: &mut [f32]) {
    if let Some(runs) = &x.runs {
        horizontal_runs(row, x.taps, runs, buf);
        return;
    }
    match x.taps {
        1 => horizontal_fixed::<1>(row, x, buf),
        2 => horizontal_fixed::<2>(row, x, buf),
        3 => horizontal_fixed::<3>(row, x, buf),
        4 => horizontal_fixed::<4>(row, x, buf),
        5 => horizontal_fixed::<5>(row, x, buf),
        6 => horizontal_fixed::<6>(row, x, buf),
        7 => horizontal_fixed::<7>(row, x, buf),
        8 => horizontal_fixed::<8>(row, x, buf),
        taps => {
            for ((b, &f), w) in buf
                .iter_mut()
                .zip(&x.first)
                .zip(x.weight.chunks_exact(taps))
            {
                let f = f as usize;
                let mut acc = 0f32;
                for (&v, &a) in row[f..f + taps].iter().zip(w) {
                    acc += v * a;
                }
                *b = acc;
            }
        }
    }
}

/// The run form of [`horizontal`]: per run and tap, one contiguous sweep
/// `buf[d] += row[d + offset + k] · α_dk`.
fn horizontal_runs(row: &[f32], taps: usize, runs: &Runs, buf: &mut [f32]) {
    let cells = buf.len();
    buf.fill(0.0);
    for run in &runs.runs {
        let n = run.end - run.start;
        let b = &mut buf[run.start..run.end];
        for k in 0..taps {
            let s0 = run.start + run.offset + k;
            let src = &row[s0..s0 + n];
            let w = &runs.weight[k * cells + run.start..k * cells + run.end];
            for ((b, &v), &a) in b.iter_mut().zip(src).zip(w) {
                *b += v * a;
            }
        }
    }
}

fn horizontal_fixed<const K: usize>(row: &[f32], x: &AxisTable, buf: &mut [f32]) {
    for ((b, &f), w) in buf.iter_mut().zip(&x.first).zip(x.weight.chunks_exact(K)) {
        let f = f as usize;
        let win = &row[f..f + K];
        let mut acc = 0f32;
        for k in 0..K {
            acc += win[k] * w[k];
        }
        *b = acc;
    }
}

/// `saturate_cast<uchar>(float)`: round to nearest, ties to even, clamp to 0..=255
/// (NaN → 0).
fn saturate_u8(v: f32) -> u8 {
    let r = v.round_ties_even();
    if r >= 255.0 {
        255
    } else if r > 0.0 {
        r as u8
    } else {
        0
    }
}

/// One-shot convenience: area-downsample `src` to `dst_width` azimuths × `dst_height`
/// range bins. Prefer [`AreaResizer`] when resizing many images of the same size.
pub fn resize_area(
    src: &PolarImage<u8>,
    dst_width: usize,
    dst_height: usize,
) -> Result<PolarImage<u8>> {
    AreaResizer::new(src.width(), src.height(), dst_width, dst_height)?.resize(src)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights_of(taps: &[Tap], d: usize) -> Vec<(usize, f32)> {
        taps.iter()
            .filter(|t| t.dst == d)
            .map(|t| (t.src, t.weight))
            .collect()
    }

    #[test]
    fn table_of_400_to_384_has_fractional_overlaps_summing_to_one() {
        let taps = area_taps(400, 384, 1.0 / (384.0 / 400.0));
        for d in 0..384 {
            let w = weights_of(&taps, d);
            let total: f32 = w.iter().map(|x| x.1).sum();
            assert!(
                (total - 1.0).abs() < 1e-5,
                "cell {d}: weights sum to {total}"
            );
        }
        // Cell 1 spans [1.041667, 2.083333): 0.958333 of pixel 1, 0.083333 of pixel 2.
        let w1 = weights_of(&taps, 1);
        assert_eq!(w1.len(), 2);
        assert_eq!(w1[0].0, 1);
        assert!((w1[0].1 - 0.958_333 / 1.041_667).abs() < 1e-5);
        assert_eq!(w1[1].0, 2);
        assert!((w1[1].1 - 0.083_333 / 1.041_667).abs() < 1e-5);
    }

    #[test]
    fn integer_factor_tables_have_equal_weights() {
        let taps = area_taps(3360, 40, 84.0);
        for d in 0..40 {
            let w = weights_of(&taps, d);
            assert_eq!(w.len(), 84);
            assert_eq!(w[0].0, d * 84);
            assert!(w.iter().all(|&(_, a)| a == (1.0f64 / 84.0) as f32));
        }
    }

    #[test]
    fn run_and_cell_forms_of_the_horizontal_pass_are_bit_identical() {
        for (src, dst) in [(400usize, 384usize), (3360, 3000), (1000, 999)] {
            let taps = area_taps(src, dst, 1.0 / (dst as f64 / src as f64));
            let with_runs = AxisTable::new(&taps, dst);
            assert!(with_runs.runs.is_some(), "{src} -> {dst} has long runs");
            let cells_only = AxisTable {
                runs: None,
                ..with_runs.clone()
            };
            let mut row: Vec<f32> = (0..src).map(|i| ((i * 7919) % 256) as f32).collect();
            row.extend(std::iter::repeat_n(0.0, with_runs.taps));
            let (mut a, mut b) = (vec![0f32; dst], vec![0f32; dst]);
            horizontal(&row, &with_runs, &mut a);
            horizontal(&row, &cells_only, &mut b);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{src} -> {dst}");
        }
        // 400 -> 120 has no long runs and keeps the cell form.
        let taps = area_taps(400, 120, 1.0 / (120.0 / 400.0));
        assert!(AxisTable::new(&taps, 120).runs.is_none());
    }

    #[test]
    fn rounding_is_ties_to_even_and_saturating() {
        assert_eq!(saturate_u8(0.5), 0);
        assert_eq!(saturate_u8(1.5), 2);
        assert_eq!(saturate_u8(2.5), 2);
        assert_eq!(saturate_u8(2.5001), 3);
        assert_eq!(saturate_u8(-3.0), 0);
        assert_eq!(saturate_u8(300.0), 255);
        assert_eq!(saturate_u8(f32::NAN), 0);
    }
}
