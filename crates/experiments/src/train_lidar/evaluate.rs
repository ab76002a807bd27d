//! Evaluation of one LiDAR evaluation set: MinkLoc with recorded (and optionally randomly
//! rotated) queries, optionally with half-turned map scans, and optionally on the set
//! subsampled to given sizes (the radar set's, for `compare-radar-lidar`).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use radarloc_datasets::{DatasetKind, EvaluationSet, Reading};
use radarloc_retrieval::{
    DescriptorIndex, Descriptors, EvaluationReport, QueryRotation, RecallEvaluator,
};

use super::config::TrainLidarConfig;
use super::encoder::{descriptors, LidarEncoder, SpeedAcc};
use crate::error::{ExperimentError, Result};
use crate::progress::Progress;
use crate::splits::positions;

/// Method name of the LiDAR model in reports.
pub const METHOD: &str = "MinkLoc";
/// Method name of the LiDAR model on the subsampled sets.
pub const METHOD_SUBSAMPLED: &str = "MinkLoc (subsampled)";
/// Method name of the LiDAR model with half-turned map scans ([`super::LidarEvalConfig::half_turn_map`]).
pub const METHOD_HALF_TURN: &str = "MinkLoc + half-turned map";
/// The same on the subsampled sets.
pub const METHOD_HALF_TURN_SUBSAMPLED: &str = "MinkLoc + half-turned map (subsampled)";

/// Sizes to subsample an evaluation set to (`compare-radar-lidar`: the radar set's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubsampleSpec {
    /// Evaluation set name (e.g. `Sejong`).
    pub set: String,
    /// Map readings to keep.
    pub map: usize,
    /// Query readings to keep.
    pub query: usize,
}

/// `m` indices spread evenly over `0..n` (all of them when `m >= n`).
pub fn even_subsample(n: usize, m: usize) -> Vec<usize> {
    if m >= n {
        return (0..n).collect();
    }
    (0..m).map(|i| i * n / m).collect()
}

fn rows(data: &[f32], dim: usize, keep: &[usize]) -> Vec<f32> {
    keep.iter()
        .flat_map(|&i| data[i * dim..(i + 1) * dim].iter().copied())
        .collect()
}

pub(crate) fn evaluate_set(
    enc: &LidarEncoder,
    set: &EvaluationSet,
    subsample: Option<&SubsampleSpec>,
    cfg: &TrainLidarConfig,
    speed: &mut SpeedAcc,
) -> Result<Vec<EvaluationReport>> {
    let t = Instant::now();
    let rc = &cfg.eval.recall;
    let kind = DatasetKind::Mulran.name();
    let dim = enc.model().descriptor_dim();
    let scans = set.map.len() * (1 + usize::from(cfg.eval.half_turn_map))
        + set.query.len() * (1 + usize::from(cfg.eval.rotated_queries));
    let mut progress = Progress::new(format!("embedding LiDAR {}", set.name), scans, "scans");
    let map_d = descriptors(enc, &set.map, None, cfg, speed, Some(&mut progress))?;
    let q_d = descriptors(enc, &set.query, None, cfg, speed, Some(&mut progress))?;
    let eval = RecallEvaluator::new(&positions(&set.map), &positions(&set.query), rc.clone())?;
    let mut report =
        EvaluationReport::new(kind, &set.name, set.map.len(), set.query.len(), rc.clone());
    let map = DescriptorIndex::new(Descriptors::new("map descriptors", map_d.clone(), dim)?)?;
    report.push(
        METHOD,
        QueryRotation::None,
        eval.evaluate_descriptors(
            &map,
            &Descriptors::new("query descriptors", q_d.clone(), dim)?,
        )?,
    )?;
    let rotated = if cfg.eval.rotated_queries {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.eval.rotation_seed);
        let angles: Vec<f32> = (0..set.query.len())
            .map(|_| rng.random_range(-std::f32::consts::PI..std::f32::consts::PI))
            .collect();
        let rotated = descriptors(
            enc,
            &set.query,
            Some(&angles),
            cfg,
            speed,
            Some(&mut progress),
        )?;
        report.push(
            METHOD,
            QueryRotation::Random,
            eval.evaluate_descriptors(
                &map,
                &Descriptors::new("query descriptors", rotated.clone(), dim)?,
            )?,
        )?;
        Some(rotated)
    } else {
        None
    };
    let half_turned = if cfg.eval.half_turn_map {
        let turned = descriptors(
            enc,
            &set.map,
            Some(&vec![std::f32::consts::PI; set.map.len()]),
            cfg,
            speed,
            Some(&mut progress),
        )?;
        let ranks = half_turn_rankings(&map_d, &turned, &q_d, dim, rc.max_n)?;
        report.push(
            METHOD_HALF_TURN,
            QueryRotation::None,
            eval.evaluate_rankings(&ranks)?,
        )?;
        Some(turned)
    } else {
        None
    };
    progress.finish();
    let mut out = vec![report];
    if let Some(spec) = subsample {
        let mk = even_subsample(set.map.len(), spec.map);
        let qk = even_subsample(set.query.len(), spec.query);
        let map_r: Vec<Reading> = mk.iter().map(|&i| set.map[i].clone()).collect();
        let q_r: Vec<Reading> = qk.iter().map(|&i| set.query[i].clone()).collect();
        let sub_eval = RecallEvaluator::new(&positions(&map_r), &positions(&q_r), rc.clone())?;
        let sub_map = DescriptorIndex::new(Descriptors::new(
            "subsampled map descriptors",
            rows(&map_d, dim, &mk),
            dim,
        )?)?;
        let sub_q = Descriptors::new("subsampled query descriptors", rows(&q_d, dim, &qk), dim)?;
        let mut sub = EvaluationReport::new(
            kind,
            &format!("{} (subsampled)", set.name),
            map_r.len(),
            q_r.len(),
            rc.clone(),
        );
        sub.push(
            METHOD_SUBSAMPLED,
            QueryRotation::None,
            sub_eval.evaluate_descriptors(&sub_map, &sub_q)?,
        )?;
        if let Some(rotated) = &rotated {
            let sub_rotated =
                Descriptors::new("subsampled query descriptors", rows(rotated, dim, &qk), dim)?;
            sub.push(
                METHOD_SUBSAMPLED,
                QueryRotation::Random,
                sub_eval.evaluate_descriptors(&sub_map, &sub_rotated)?,
            )?;
        }
        if let Some(turned) = &half_turned {
            let ranks = half_turn_rankings(
                &rows(&map_d, dim, &mk),
                &rows(turned, dim, &mk),
                &rows(&q_d, dim, &qk),
                dim,
                rc.max_n,
            )?;
            sub.push(
                METHOD_HALF_TURN_SUBSAMPLED,
                QueryRotation::None,
                sub_eval.evaluate_rankings(&ranks)?,
            )?;
        }
        log::info!(
            "{}: LiDAR subsampled {} → {} map, {} → {} queries",
            set.name,
            set.map.len(),
            map_r.len(),
            set.query.len(),
            q_r.len()
        );
        out.push(sub);
    }
    log::info!(
        "evaluated LiDAR {} ({} map, {} queries) in {:.1} s",
        set.name,
        set.map.len(),
        set.query.len(),
        t.elapsed().as_secs_f64()
    );
    Ok(out)
}

/// Rankings (up to `max_n` map scans per query) over a map described twice, as recorded
/// (`map`) and half-turned (`turned`), both row-major `(len, dim)`: each map scan ranks by the
/// nearer of its two descriptors.
pub fn half_turn_rankings(
    map: &[f32],
    turned: &[f32],
    queries: &[f32],
    dim: usize,
    max_n: usize,
) -> Result<Vec<Vec<usize>>> {
    view_rankings(&[map, turned], queries, dim, max_n)
}

/// Rankings (up to `max_n` map scans per query) over a map described once per view (each
/// row-major `(len, dim)`, the same scans in the same order): each map scan ranks by the
/// nearest of its descriptors.
pub fn view_rankings(
    views: &[&[f32]],
    queries: &[f32],
    dim: usize,
    max_n: usize,
) -> Result<Vec<Vec<usize>>> {
    let len = views.first().map_or(0, |v| v.len());
    if views.is_empty() || views.iter().any(|v| v.len() != len) || dim == 0 {
        return Err(ExperimentError::Shape(format!(
            "map views: {:?} values of dimension {dim}",
            views.iter().map(|v| v.len()).collect::<Vec<_>>()
        )));
    }
    let n = len / dim;
    let index = DescriptorIndex::new(Descriptors::new("map descriptors", views.concat(), dim)?)?;
    let nb = index.search(
        &Descriptors::new("query descriptors", queries.to_vec(), dim)?,
        views.len() * max_n,
    )?;
    Ok((0..nb.num_queries())
        .map(|q| {
            let mut seen = vec![false; n];
            let mut r = Vec::with_capacity(max_n);
            for &i in nb.indices(q) {
                let m = i % n;
                if !seen[m] {
                    seen[m] = true;
                    r.push(m);
                    if r.len() == max_n {
                        break;
                    }
                }
            }
            r
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_turned_map_ranks_each_scan_once_by_its_nearer_descriptor() {
        // Three map scans in 2-D descriptor space, as recorded and half-turned.
        let map = [0.0, 0.0, 10.0, 0.0, 0.0, 10.0];
        let turned = [5.0, 5.0, -10.0, 0.0, 0.0, -10.0];
        // Query 0 sits on scan 2's half-turned descriptor, query 1 on scan 1 as recorded.
        let q = [0.0, -9.0, 9.0, 0.5];
        let r = half_turn_rankings(&map, &turned, &q, 2, 3).unwrap();
        assert_eq!(r.len(), 2);
        // Scan 2 (turned, distance 1) before scan 0 (recorded, 9) before scan 1 (turned, 13.5).
        assert_eq!(r[0], vec![2, 0, 1]);
        assert_eq!(r[1], vec![1, 0, 2]);
        // max_n cuts the list; each scan appears once.
        assert_eq!(
            half_turn_rankings(&map, &turned, &q, 2, 1).unwrap()[0],
            vec![2]
        );
        assert!(half_turn_rankings(&map, &turned[..4], &q, 2, 3).is_err());
    }

    #[test]
    fn even_subsample_spreads_indices() {
        assert_eq!(even_subsample(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(even_subsample(3, 5), vec![0, 1, 2]);
    }
}
