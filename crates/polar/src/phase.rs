//! Azimuth phase canonicalisation: makes a network whose descriptor is exactly invariant
//! to azimuth rolls by multiples of its width stride `P` exactly invariant to **every**
//! integer column roll.
//!
//! A network with circular padding along azimuth, stride-`P` downsampling in total and a
//! global pooling gives the same descriptor for an image and its copy rolled by a multiple
//! of `P` columns, but not for other rolls (the sampling grid of the strided layers moves
//! against the image). Canonicalisation removes the roll modulo `P` before the network:
//!
//! 1. fold the image's column sums (exact integers of the u8 image) modulo `P`:
//!    `f[r] = Σ_k colsum[r + P·k]`, `r < P`;
//! 2. the canonical phase `φ` is the start of the lexicographically largest cyclic
//!    rotation of `f` (the smallest such start when `f` is itself periodic);
//! 3. roll the image by `−φ` columns.
//!
//! Rolling the input by `s` columns rolls `f` cyclically by `s`, so `φ` moves to
//! `(φ + s) mod P` and the two canonical images differ by a roll of a multiple of `P`:
//! the network's descriptor of them is the same. The only exception is an `f` with a
//! period `q < P` (e.g. a constant image), where the images differ by a multiple of `q`.
//!
//! This is an addition beyond the RadarLoc paper (a switch of `train-radar`'s `[input]`).

use crate::error::{PolarError, Result};
use crate::image::PolarImage;

fn check_period(width: usize, period: usize) -> Result<()> {
    if period == 0 || width == 0 || !width.is_multiple_of(period) {
        return Err(PolarError::InvalidInput {
            what: format!("azimuth phase period {period}"),
            reason: format!("must be positive and divide the image width {width}"),
        });
    }
    Ok(())
}

/// The image's column sums folded modulo `period`: `f[r] = Σ_k Σ_rows image[row][r + P·k]`.
///
/// Errors if `period` is zero or does not divide the width.
pub fn folded_column_sums(image: &PolarImage<u8>, period: usize) -> Result<Vec<u64>> {
    let w = image.width();
    check_period(w, period)?;
    let mut f = vec![0u64; period];
    for row in image.rows() {
        for (c, &v) in row.iter().enumerate() {
            f[c % period] += u64::from(v);
        }
    }
    Ok(f)
}

/// The start of the lexicographically largest cyclic rotation of `f` (the smallest such
/// start if several rotations are equal, i.e. if `f` is periodic); 0 for an empty `f`.
pub fn max_rotation_start(f: &[u64]) -> usize {
    let n = f.len();
    let mut best = 0;
    for cand in 1..n {
        // Compare rotation `cand` against rotation `best`, element by element.
        for k in 0..n {
            let (a, b) = (f[(cand + k) % n], f[(best + k) % n]);
            if a != b {
                if a > b {
                    best = cand;
                }
                break;
            }
        }
    }
    best
}

/// The canonical azimuth phase `φ ∈ [0, period)` of an image (see the module docs).
///
/// Errors if `period` is zero or does not divide the width.
pub fn canonical_azimuth_phase(image: &PolarImage<u8>, period: usize) -> Result<usize> {
    Ok(max_rotation_start(&folded_column_sums(image, period)?))
}

/// Rolls the image by `−φ` columns, its [`canonical_azimuth_phase`]; returns `φ`.
///
/// Errors if `period` is zero or does not divide the width.
pub fn canonicalize_azimuth_phase_in_place(
    image: &mut PolarImage<u8>,
    period: usize,
) -> Result<usize> {
    let phase = canonical_azimuth_phase(image, period)?;
    crate::augment::roll_azimuth_in_place(image, -(phase as isize));
    Ok(phase)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::augment::roll_azimuth;
    use rand::{Rng, SeedableRng};

    fn random_image(h: usize, w: usize, seed: u64) -> PolarImage<u8> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let data = (0..h * w).map(|_| rng.random::<u8>()).collect();
        PolarImage::from_vec(h, w, data).unwrap()
    }

    #[test]
    fn canonical_images_of_rolled_copies_differ_by_multiples_of_the_period() {
        for (w, p, seed) in [(384, 32, 1), (96, 16, 2), (64, 64, 3), (40, 8, 4)] {
            let img = random_image(16, w, seed);
            let mut base = img.clone();
            let phi = canonicalize_azimuth_phase_in_place(&mut base, p).unwrap();
            assert!(phi < p);
            for s in [1isize, 7, 31, 100, -5, w as isize - 1] {
                let mut rolled = roll_azimuth(&img, s);
                let phi_s = canonicalize_azimuth_phase_in_place(&mut rolled, p).unwrap();
                assert_eq!(phi_s, (phi as isize + s).rem_euclid(p as isize) as usize);
                // The canonical copy is the canonical base rolled by a multiple of p.
                assert!(
                    (0..w / p).any(|m| roll_azimuth(&base, (m * p) as isize) == rolled),
                    "w {w} p {p} roll {s}: canonical images differ by more than a multiple of {p}"
                );
            }
        }
    }

    #[test]
    fn folded_sums_and_maximal_rotation_by_hand() {
        // 2 rows × 6 columns, period 3: column sums 1+2, 0+0, 5+0, 2+2, 0+1, 0+0.
        let img = PolarImage::from_vec(2, 6, vec![1, 0, 5, 2, 0, 0, 2, 0, 0, 2, 1, 0]).unwrap();
        assert_eq!(folded_column_sums(&img, 3).unwrap(), vec![7, 1, 5]);
        assert_eq!(canonical_azimuth_phase(&img, 3).unwrap(), 0);
        // The largest first element wins; ties on it go to the next elements:
        // [9, 2, 9, 5] → start 2 (9, 5, 9, 2) beats start 0 (9, 2, 9, 5).
        assert_eq!(max_rotation_start(&[5, 9, 5, 2]), 1);
        assert_eq!(max_rotation_start(&[9, 2, 9, 5]), 2);
        assert_eq!(max_rotation_start(&[3, 1, 3, 1]), 0);
        assert_eq!(max_rotation_start(&[1, 3, 1, 3]), 1);
        assert_eq!(max_rotation_start(&[]), 0);
    }

    #[test]
    fn bad_periods_are_errors() {
        let img = random_image(4, 12, 0);
        for p in [0, 5, 13] {
            let e = canonical_azimuth_phase(&img, p).unwrap_err().to_string();
            assert!(e.contains("divide the image width 12"), "{e}");
        }
    }
}
