//! Training augmentation of point clouds (the paper's, `docs/paper.md`, "Training"),
//! every operation drawing from the caller's seeded RNG:
//!
//! 1. jitter: `N(0, σ 0.1)` per coordinate, clipped to ±0.2 m;
//! 2. random point removal: a uniform 0–10 % of the points;
//! 3. random translation: `N(0, σ 0.3)` per axis, one offset for the cloud;
//! 4. random block erasing (p 0.4): an axis-aligned block (2–33 % of the x–y extent's area,
//!    aspect ratio 0.3–3.3, as `RemoveRandomBlock` of MinkLoc3D) loses its points;
//! 5. random rotation about z: uniform in ±180°;
//! 6. random axis flip: x and y each mirrored with probability 0.25;
//! 7. (not in the paper, off by default) a horizontal shift uniform in a disc of radius
//!    `shift_xy_max_m`, applied after the translation: a revisit driven in another lane
//!    sees the scene shifted by metres, which a polar quantiser does not forgive;
//! 8. (not in the paper, off by default) a half turn: with probability
//!    `half_turn_probability` the cloud is also rotated by 180° about z (after 5), as a
//!    revisit driven in the opposite direction sees it.
//!
//! Unlike the original (which moves removed points to the origin), removed points are
//! dropped. An augmentation never removes every point: at least one point is kept.

use rand::seq::index::sample;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::{LidarNetError, Result};
use crate::preprocess::{deg, rotate_z};

/// Augmentation parameters (paper values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointAugmentConfig {
    /// Jitter standard deviation, metres (0: off).
    pub jitter_sigma: f32,
    /// Jitter clip, metres.
    pub jitter_clip: f32,
    /// Largest fraction of points removed at random (0: off).
    pub remove_max_fraction: f32,
    /// Translation standard deviation per axis, metres (0: off).
    pub translation_sigma: f32,
    /// Probability of erasing one block.
    pub block_probability: f32,
    /// Block area as a fraction of the cloud's x–y extent: `[min, max]`.
    pub block_scale: [f32; 2],
    /// Block aspect ratio range `[min, max]` (log-uniform).
    pub block_ratio: [f32; 2],
    /// Rotation about z drawn uniformly in ±this, degrees (0: off).
    pub max_rotation_deg: f32,
    /// Probabilities of mirroring x, y and z.
    pub flip_probabilities: [f32; 3],
    /// Radius of a uniform horizontal shift of the cloud, metres (0: off, the paper).
    pub shift_xy_max_m: f32,
    /// Probability of an extra 180° rotation about z (0: off, the paper).
    pub half_turn_probability: f32,
}

impl Default for PointAugmentConfig {
    fn default() -> Self {
        PointAugmentConfig {
            jitter_sigma: 0.1,
            jitter_clip: 0.2,
            remove_max_fraction: 0.1,
            translation_sigma: 0.3,
            block_probability: 0.4,
            block_scale: [0.02, 0.33],
            block_ratio: [0.3, 3.3],
            max_rotation_deg: 180.0,
            flip_probabilities: [0.25, 0.25, 0.0],
            shift_xy_max_m: 0.0,
            half_turn_probability: 0.0,
        }
    }
}

impl PointAugmentConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, reason: String| {
            Err(LidarNetError::config("PointAugmentConfig", field, reason))
        };
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        let prob = |v: f32| (0.0..=1.0).contains(&v);
        if !nonneg(self.jitter_sigma) || !nonneg(self.jitter_clip) {
            return bad("jitter_sigma/jitter_clip", "must be finite and ≥ 0".into());
        }
        if !(0.0..1.0).contains(&self.remove_max_fraction) {
            return bad(
                "remove_max_fraction",
                format!("{} must be in [0, 1)", self.remove_max_fraction),
            );
        }
        if !nonneg(self.translation_sigma) {
            return bad("translation_sigma", "must be finite and ≥ 0".into());
        }
        if !(nonneg(self.shift_xy_max_m) && self.shift_xy_max_m <= 100.0) {
            return bad("shift_xy_max_m", "must be in [0, 100] m".into());
        }
        if !prob(self.half_turn_probability) {
            return bad("half_turn_probability", "must be in [0, 1]".into());
        }
        if !prob(self.block_probability) {
            return bad("block_probability", "must be in [0, 1]".into());
        }
        let [s0, s1] = self.block_scale;
        if !(s0 > 0.0 && s0 <= s1 && s1 <= 1.0) {
            return bad(
                "block_scale",
                format!("{:?} must satisfy 0 < min ≤ max ≤ 1", self.block_scale),
            );
        }
        let [r0, r1] = self.block_ratio;
        if !(r0 > 0.0 && r0 <= r1 && r1.is_finite()) {
            return bad(
                "block_ratio",
                format!("{:?} must satisfy 0 < min ≤ max", self.block_ratio),
            );
        }
        if !(nonneg(self.max_rotation_deg) && self.max_rotation_deg <= 180.0) {
            return bad("max_rotation_deg", "must be in [0, 180]".into());
        }
        if !self.flip_probabilities.iter().all(|p| prob(*p)) {
            return bad("flip_probabilities", "each must be in [0, 1]".into());
        }
        Ok(())
    }
}

/// Adds clipped Gaussian noise to every coordinate.
pub fn jitter<R: Rng>(points: &mut [[f32; 3]], sigma: f32, clip: f32, rng: &mut R) {
    let Ok(normal) = Normal::new(0.0f32, sigma) else {
        return;
    };
    if sigma <= 0.0 {
        return;
    }
    for p in points {
        for v in p.iter_mut() {
            *v += normal.sample(rng).clamp(-clip, clip);
        }
    }
}

/// Removes a uniform random fraction in `[0, max_fraction]` of the points (keeps ≥ 1).
pub fn remove_random_points<R: Rng>(points: &mut Vec<[f32; 3]>, max_fraction: f32, rng: &mut R) {
    let n = points.len();
    if n < 2 || max_fraction <= 0.0 {
        return;
    }
    let r: f32 = rng.random_range(0.0..=max_fraction);
    let k = ((n as f32 * r) as usize).min(n - 1);
    if k == 0 {
        return;
    }
    let mut drop = vec![false; n];
    for i in sample(rng, n, k) {
        drop[i] = true;
    }
    let mut it = drop.iter();
    points.retain(|_| !it.next().copied().unwrap_or(false));
}

/// Adds one `N(0, sigma)` offset per axis to every point.
pub fn translate<R: Rng>(points: &mut [[f32; 3]], sigma: f32, rng: &mut R) {
    if sigma <= 0.0 {
        return;
    }
    let Ok(normal) = Normal::new(0.0f32, sigma) else {
        return;
    };
    let t = [normal.sample(rng), normal.sample(rng), normal.sample(rng)];
    for p in points {
        p[0] += t[0];
        p[1] += t[1];
        p[2] += t[2];
    }
}

/// Shifts every point by one offset drawn uniformly in the horizontal disc of radius
/// `max_m` (z unchanged); returns the offset. Draws nothing when `max_m` is 0.
pub fn shift_xy<R: Rng>(points: &mut [[f32; 3]], max_m: f32, rng: &mut R) -> [f32; 2] {
    if max_m <= 0.0 {
        return [0.0, 0.0];
    }
    let r = max_m * rng.random::<f32>().sqrt();
    let a = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    let t = [r * a.cos(), r * a.sin()];
    for p in points {
        p[0] += t[0];
        p[1] += t[1];
    }
    t
}

/// With probability `cfg.block_probability`, erases the points of one random block of
/// the x–y extent (all heights). Keeps the cloud if the block would take every point.
pub fn erase_block<R: Rng>(points: &mut Vec<[f32; 3]>, cfg: &PointAugmentConfig, rng: &mut R) {
    if points.len() < 2 || rng.random::<f32>() >= cfg.block_probability {
        return;
    }
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in points.iter() {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let (ex, ey) = (hi[0] - lo[0], hi[1] - lo[1]);
    let area = ex * ey;
    if area.is_nan() || area <= 0.0 {
        return;
    }
    let [s0, s1] = cfg.block_scale;
    let target = rng.random_range(s0..=s1) * area;
    let [r0, r1] = cfg.block_ratio;
    let ratio = rng.random_range(r0.ln()..=r1.ln()).exp();
    let h = (target * ratio).sqrt().min(ey);
    let w = (target / ratio).sqrt().min(ex);
    let x0 = lo[0] + rng.random::<f32>() * (ex - w);
    let y0 = lo[1] + rng.random::<f32>() * (ey - h);
    let inside = |p: &[f32; 3]| p[0] >= x0 && p[0] < x0 + w && p[1] >= y0 && p[1] < y0 + h;
    if points.iter().all(inside) {
        return;
    }
    points.retain(|p| !inside(p));
}

/// Rotates about z by a uniform angle in ±`max_deg`; returns the angle (radians).
pub fn random_rotation<R: Rng>(points: &mut [[f32; 3]], max_deg: f32, rng: &mut R) -> f32 {
    if max_deg <= 0.0 {
        return 0.0;
    }
    let a = deg(rng.random_range(-max_deg..=max_deg));
    rotate_z(points, a);
    a
}

/// With probability `p`, rotates by 180° about z; returns whether it did. Draws nothing
/// when `p` is 0.
pub fn random_half_turn<R: Rng>(points: &mut [[f32; 3]], p: f32, rng: &mut R) -> bool {
    if p <= 0.0 || rng.random::<f32>() >= p {
        return false;
    }
    for q in points.iter_mut() {
        q[0] = -q[0];
        q[1] = -q[1];
    }
    true
}

/// Mirrors each axis with its probability; returns which axes were flipped.
pub fn random_flip<R: Rng>(
    points: &mut [[f32; 3]],
    probabilities: [f32; 3],
    rng: &mut R,
) -> [bool; 3] {
    let mut flipped = [false; 3];
    for (a, p) in probabilities.iter().enumerate() {
        flipped[a] = *p > 0.0 && rng.random::<f32>() < *p;
    }
    for p in points.iter_mut() {
        for a in 0..3 {
            if flipped[a] {
                p[a] = -p[a];
            }
        }
    }
    flipped
}

/// Every augmentation in the order of the module docs.
pub fn augment<R: Rng>(points: &mut Vec<[f32; 3]>, cfg: &PointAugmentConfig, rng: &mut R) {
    jitter(points, cfg.jitter_sigma, cfg.jitter_clip, rng);
    remove_random_points(points, cfg.remove_max_fraction, rng);
    translate(points, cfg.translation_sigma, rng);
    shift_xy(points, cfg.shift_xy_max_m, rng);
    erase_block(points, cfg, rng);
    random_rotation(points, cfg.max_rotation_deg, rng);
    random_half_turn(points, cfg.half_turn_probability, rng);
    random_flip(points, cfg.flip_probabilities, rng);
}
