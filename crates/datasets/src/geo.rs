//! Radius queries on reading positions (kiddo k-d tree), with an exact inclusive
//! distance test so the boundary semantics do not depend on the tree's arithmetic.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::error::{DatasetError, Result};

/// For each query, the indices (ascending) of the `points` within `radius` (inclusive,
/// Euclidean distance ≤ radius).
pub fn within_radius(
    points: &[[f64; 2]],
    queries: &[[f64; 2]],
    radius: f64,
) -> Result<Vec<Vec<u32>>> {
    if !(radius.is_finite() && radius >= 0.0) {
        return Err(DatasetError::InvalidConfig {
            field: "radius",
            reason: format!("must be finite and >= 0, got {radius}"),
        });
    }
    if let Some(bad) = points
        .iter()
        .chain(queries)
        .find(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(DatasetError::InvalidInput(format!(
            "non-finite reading position {bad:?}"
        )));
    }
    if u32::try_from(points.len()).is_err() {
        return Err(DatasetError::GeoIndex(format!(
            "{} points do not fit u32 indices",
            points.len()
        )));
    }
    if points.is_empty() {
        return Ok(vec![Vec::new(); queries.len()]);
    }
    let tree: ImmutableKdTree<f64, 2> = ImmutableKdTree::new_from_slice(points)
        .map_err(|e| DatasetError::GeoIndex(e.to_string()))?;
    // Slightly larger search radius, then the exact test below decides.
    let search = radius * radius * (1.0 + 1e-9) + 1e-12;
    let mut out = Vec::with_capacity(queries.len());
    for q in queries {
        let mut hits: Vec<u32> = tree
            .query(q)
            .within::<SquaredEuclidean<f64>>(search)
            .execute()
            .into_iter()
            .map(|r| r.item)
            .filter(|&i| {
                points
                    .get(i as usize)
                    .is_some_and(|p| (p[0] - q[0]).hypot(p[1] - q[1]) <= radius)
            })
            .collect();
        hits.sort_unstable();
        out.push(hits);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force on a deterministic pseudo-random cloud at UTM-like magnitudes.
    #[test]
    fn matches_brute_force() {
        let mut s: u64 = 12345;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let points: Vec<[f64; 2]> = (0..500)
            .map(|_| [345_000.0 + 100.0 * next(), 4_037_000.0 + 100.0 * next()])
            .collect();
        let got = within_radius(&points, &points, 5.0).unwrap();
        for (qi, q) in points.iter().enumerate() {
            let want: Vec<u32> = (0..points.len() as u32)
                .filter(|&i| {
                    let p = points[i as usize];
                    (p[0] - q[0]).hypot(p[1] - q[1]) <= 5.0
                })
                .collect();
            assert_eq!(got[qi], want, "query {qi}");
        }
        assert!(got.iter().map(Vec::len).sum::<usize>() > 1000);
    }

    #[test]
    fn boundary_is_inclusive() {
        let points = [[0.0, 0.0], [5.0, 0.0], [5.000_001, 0.0]];
        let got = within_radius(&points, &[[0.0, 0.0]], 5.0).unwrap();
        assert_eq!(got, vec![vec![0, 1]]);
    }

    /// Many readings at exactly the same place (a vehicle parked across revisits) must
    /// not break the tree.
    #[test]
    fn many_identical_points() {
        let mut points = vec![[345_000.5, 4_037_000.25]; 200];
        points.push([345_100.0, 4_037_000.25]);
        let got = within_radius(&points, &points[199..], 1.0).unwrap();
        assert_eq!(got[0], (0..200).collect::<Vec<u32>>());
        assert_eq!(got[1], vec![200]);
        assert_eq!(
            within_radius(&[], &points[..1], 5.0).unwrap(),
            vec![Vec::<u32>::new()]
        );
    }
}
