//! Plumbing for the "every query randomly rotated" evaluation.
//!
//! This crate only evaluates descriptors; the caller applies the rotation to its query
//! *inputs* (a roll of the polar image along azimuth, a rotation of the point cloud about
//! z), recomputes the query descriptors and evaluates again. These helpers draw the random
//! rotations from an explicit seed so both variants are reproducible.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Which variant of the queries an evaluation used.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum QueryRotation {
    /// Queries as recorded.
    #[default]
    None,
    /// Every query rotated by its own random angle.
    Random,
}

impl QueryRotation {
    /// Label used in tables and plots.
    pub fn label(self) -> &'static str {
        match self {
            QueryRotation::None => "",
            QueryRotation::Random => "random rotation",
        }
    }

    /// A table row's name: `method` as it is for recorded queries, else `method (label)`.
    pub fn row_label(self, method: &str) -> String {
        match self {
            QueryRotation::None => method.to_string(),
            r => format!("{method} ({})", r.label()),
        }
    }
}

/// One uniform random column shift in `0..cols` per query (a roll of the polar image by
/// `shift × 360° / cols`), drawn from `ChaCha8Rng::seed_from_u64(seed)`.
pub fn random_column_shifts(num_queries: usize, cols: usize, seed: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..num_queries)
        .map(|_| {
            if cols == 0 {
                0
            } else {
                rng.random_range(0..cols)
            }
        })
        .collect()
}

/// One uniform random yaw in `[-π, π)` radians per query (for point clouds).
pub fn random_yaw_angles(num_queries: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..num_queries)
        .map(|_| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifts_are_seeded_in_range_and_spread() {
        let a = random_column_shifts(1000, 120, 7);
        assert_eq!(a, random_column_shifts(1000, 120, 7));
        assert_ne!(a, random_column_shifts(1000, 120, 8));
        assert!(a.iter().all(|&s| s < 120));
        // Roughly uniform: every 30-column quarter gets a fair share of 1000 draws.
        for quarter in 0..4 {
            let n = a.iter().filter(|&&s| s / 30 == quarter).count();
            assert!((180..320).contains(&n), "quarter {quarter}: {n}");
        }
        let yaw = random_yaw_angles(100, 1);
        assert!(yaw
            .iter()
            .all(|y| (-std::f64::consts::PI..std::f64::consts::PI).contains(y)));
        assert_eq!(random_column_shifts(3, 0, 1), vec![0, 0, 0]);
    }
}
