//! Planar positions (metres: UTM easting/northing for MulRan, northing/easting for
//! RobotCar — any consistent planar frame) in a kiddo k-d tree.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::error::{Result, RetrievalError};

/// A 2-D position in metres.
pub type Position = [f64; 2];

/// Checks that a position set is non-empty and finite.
pub(crate) fn validate_positions(set: &'static str, positions: &[Position]) -> Result<()> {
    if positions.is_empty() {
        return Err(RetrievalError::EmptySet { set });
    }
    for (row, p) in positions.iter().enumerate() {
        for (col, &v) in p.iter().enumerate() {
            if !v.is_finite() {
                return Err(RetrievalError::NonFinite {
                    set,
                    row,
                    col,
                    value: v,
                });
            }
        }
    }
    Ok(())
}

/// Euclidean distance between two positions.
pub fn distance(a: &Position, b: &Position) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The map positions in a k-d tree, for radius and nearest queries.
pub struct PositionIndex {
    positions: Vec<Position>,
    tree: ImmutableKdTree<f64, 2>,
}

impl std::fmt::Debug for PositionIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PositionIndex")
            .field("len", &self.positions.len())
            .finish()
    }
}

impl PositionIndex {
    /// Builds the tree. `set` names the positions in errors (e.g. `"map positions"`).
    pub fn new(set: &'static str, positions: &[Position]) -> Result<Self> {
        validate_positions(set, positions)?;
        let tree =
            ImmutableKdTree::new_from_slice(positions).map_err(|e| RetrievalError::Tree {
                set,
                reason: e.to_string(),
            })?;
        Ok(Self {
            positions: positions.to_vec(),
            tree,
        })
    }

    /// Number of positions.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Always false (empty sets are rejected).
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The indexed positions.
    pub fn positions(&self) -> &[Position] {
        &self.positions
    }

    /// Indices of all positions within `radius_m` (inclusive) of `p`, nearest first.
    pub fn within(&self, p: &Position, radius_m: f64) -> Vec<usize> {
        self.tree
            .query(p)
            .within::<SquaredEuclidean<f64>>(radius_m * radius_m)
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .collect()
    }

    /// Index of and distance to the nearest position.
    pub fn nearest(&self, p: &Position) -> (usize, f64) {
        let r = self
            .tree
            .query(p)
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (r.item as usize, r.distance.sqrt())
    }

    /// Whether any position lies within `radius_m` (inclusive) of `p`.
    pub fn has_within(&self, p: &Position, radius_m: f64) -> bool {
        self.nearest(p).1 <= radius_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radius_and_nearest_queries() {
        let map = [
            [0.0, 0.0],
            [3.0, 4.0],
            [10.0, 0.0],
            [0.0, 10.0],
            [100.0, 100.0],
        ];
        let index = PositionIndex::new("map positions", &map).unwrap();
        assert_eq!(index.len(), 5);
        // Boundary inclusive: (3, 4) is exactly 5 m away.
        assert_eq!(index.within(&[0.0, 0.0], 5.0), vec![0, 1]);
        let mut ten = index.within(&[0.0, 0.0], 10.0);
        ten.sort_unstable();
        assert_eq!(ten, vec![0, 1, 2, 3]);
        assert_eq!(index.nearest(&[99.0, 99.0]).0, 4);
        assert!((index.nearest(&[99.0, 99.0]).1 - 2f64.sqrt()).abs() < 1e-12);
        assert!(index.has_within(&[50.0, 0.0], 40.0));
        assert!(!index.has_within(&[50.0, 0.0], 39.9));
        assert_eq!(distance(&[1.0, 1.0], &[4.0, 5.0]), 5.0);
    }

    #[test]
    fn many_duplicate_positions_do_not_break_the_tree() {
        // A stationary vehicle: hundreds of identical positions.
        let mut map = vec![[5.0, 5.0]; 500];
        map.push([6.0, 5.0]);
        let index = PositionIndex::new("map positions", &map).unwrap();
        assert_eq!(index.within(&[5.0, 5.0], 0.5).len(), 500);
        assert_eq!(index.within(&[5.0, 5.0], 1.0).len(), 501);
    }

    #[test]
    fn rejects_empty_and_non_finite_positions() {
        assert!(matches!(
            PositionIndex::new("map positions", &[]),
            Err(RetrievalError::EmptySet { .. })
        ));
        let err =
            PositionIndex::new("query positions", &[[0.0, 0.0], [1.0, f64::NAN]]).unwrap_err();
        assert!(matches!(
            err,
            RetrievalError::NonFinite {
                set: "query positions",
                row: 1,
                col: 1,
                ..
            }
        ));
    }
}
