//! Evaluation of one radar evaluation set (Table 2): Ring key and ScanContext on the
//! 120 × 40 images and every learned model on the 384 × 128 images, with the recorded
//! queries and with randomly rotated ones.
//!
//! A rotated query is its raw polar scan rotated by a seeded, uniformly random whole number
//! of raw azimuths (0–399 of 400) and then downsampled, the same for every method: a test a
//! model can fail, since no method is built to ignore such rotations exactly. Each scan is
//! read or decoded once per variant and embedded once per method and variant; the map is
//! shared by the variants.

use std::time::Instant;

use radarloc_datasets::{EvaluationSet, Reading};
use radarloc_polar::{DecodeConfig, PolarImage, NETWORK_SIZE};
use radarloc_retrieval::{
    random_column_shifts, DescriptorIndex, Descriptors, EvaluationReport, PolarGrid, QueryRotation,
    RecallEvaluator, ScanContextIndex, RINGS, SECTORS,
};

use super::config::{RadarEvalConfig, RadarModelKind};
use super::encoder::RadarEncoder;
use super::input::ScanImages;
use crate::error::Result;
use crate::progress::Progress;
use crate::splits::positions;

/// The raw azimuths of a radar scan (MulRan and RobotCar after padding).
pub const RAW_AZIMUTHS: usize = 400;

/// Row name of the whole-column rotation ([`RadarEvalConfig::column_rotation`]).
pub const COLUMN_ROTATION_SUFFIX: &str = " [column roll]";

/// A learned model evaluated beside the baselines: this run's or an earlier run's.
pub(crate) struct Learned<'a> {
    /// Its rows' method name.
    pub method: String,
    /// Its network.
    pub kind: RadarModelKind,
    /// The model.
    pub encoder: &'a RadarEncoder,
}

/// Every query's top-1 map index of one method, for the hit/miss map plot.
#[derive(Debug, Clone)]
pub(crate) struct TopOne {
    /// The method.
    pub method: String,
    /// `Some(map index)` for evaluable queries.
    pub top1: Vec<Option<usize>>,
}

fn grids(set: &'static str, images: &[PolarImage<u8>]) -> Result<Vec<PolarGrid>> {
    images
        .iter()
        .enumerate()
        .map(|(i, img)| Ok(PolarGrid::from_u8(set, i, img.data(), RINGS, SECTORS)?))
        .collect()
}

/// One query variant: its rotation label, row-name suffix and images.
struct Variant {
    rotation: QueryRotation,
    suffix: &'static str,
    images: ScanImages,
}

/// Evaluates every method on `set` (`dataset` names its format), and returns the report
/// and the top-1 rankings of the learned models' recorded queries.
pub(crate) fn evaluate_set(
    learned: &[Learned],
    dataset: &str,
    set: &EvaluationSet,
    cfg: &RadarEvalConfig,
    decode: &DecodeConfig,
) -> Result<(EvaluationReport, Vec<TopOne>)> {
    let t = Instant::now();
    let rc = &cfg.recall;
    let eval = RecallEvaluator::new(&positions(&set.map), &positions(&set.query), rc.clone())?;
    let mut report = EvaluationReport::new(
        dataset,
        &set.name,
        set.map.len(),
        set.query.len(),
        rc.clone(),
    );
    let nq = set.query.len();
    let map = ScanImages::prepared(&set.map)?;
    let recorded = ScanImages::prepared(&set.query)?;
    let mut variants = Vec::new();
    if cfg.rotated_queries {
        let azimuths = random_column_shifts(nq, RAW_AZIMUTHS, cfg.rotation_seed);
        variants.push(Variant {
            rotation: QueryRotation::Random,
            suffix: "",
            images: ScanImages::raw_rotated(&set.query, &azimuths, decode)?,
        });
    }
    if cfg.column_rotation {
        let cols = random_column_shifts(nq, NETWORK_SIZE.width, cfg.rotation_seed ^ 0xC0);
        variants.push(Variant {
            rotation: QueryRotation::Random,
            suffix: COLUMN_ROTATION_SUFFIX,
            images: recorded.column_rolled(&cols),
        });
    }
    variants.insert(
        0,
        Variant {
            rotation: QueryRotation::None,
            suffix: "",
            images: recorded,
        },
    );

    // Hand-crafted baselines on the 120 × 40 images.
    let sc = ScanContextIndex::new(&grids("map", &map.scan_context)?, cfg.scan_context.clone())?;
    for v in &variants {
        let queries = grids("query", &v.images.scan_context)?;
        report.push(
            &format!("Ring key{}", v.suffix),
            v.rotation,
            eval.evaluate_rankings(&sc.ring_key_rankings(&queries, rc.max_n)?)?,
        )?;
        report.push(
            &format!("ScanContext{}", v.suffix),
            v.rotation,
            eval.evaluate_rankings(&sc.rankings(&queries, rc.max_n)?)?,
        )?;
    }

    // Learned models: map embedded once, each query variant once.
    let images: usize = map.network.len()
        + variants
            .iter()
            .map(|v| v.images.network.len())
            .sum::<usize>();
    let mut progress = Progress::new(
        format!("embedding {dataset} {}", set.name),
        images * learned.len(),
        "scans",
    );
    let mut tops = Vec::new();
    for model in learned {
        let dim = model.encoder.descriptor_dim();
        let index = DescriptorIndex::new(Descriptors::new(
            "map descriptors",
            model.encoder.describe_prepared_with(
                &map.network,
                cfg.batch_size,
                Some(&mut progress),
            )?,
            dim,
        )?)?;
        for (k, v) in variants.iter().enumerate() {
            let q = Descriptors::new(
                "query descriptors",
                model.encoder.describe_prepared_with(
                    &v.images.network,
                    cfg.batch_size,
                    Some(&mut progress),
                )?,
                dim,
            )?;
            report.push(
                &format!("{}{}", model.method, v.suffix),
                v.rotation,
                eval.evaluate_descriptors(&index, &q)?,
            )?;
            if k == 0 {
                tops.push(TopOne {
                    method: model.method.clone(),
                    top1: top_one(&eval, &index, &q)?,
                });
            }
        }
    }
    progress.finish();
    log::info!(
        "evaluated {dataset} {} ({} map, {nq} queries) in {:.1} s",
        set.name,
        set.map.len(),
        t.elapsed().as_secs_f64()
    );
    Ok((report, tops))
}

/// The top-1 map index of every evaluable query.
pub(crate) fn top_one(
    eval: &RecallEvaluator,
    index: &DescriptorIndex,
    queries: &Descriptors,
) -> Result<Vec<Option<usize>>> {
    let mut top1 = vec![None; eval.num_queries()];
    let mut rows = Vec::with_capacity(eval.evaluable_queries().len() * queries.dim());
    for &q in eval.evaluable_queries() {
        rows.extend_from_slice(queries.row(q));
    }
    let nb = index.search(
        &Descriptors::new("query descriptors", rows, queries.dim())?,
        1,
    )?;
    for (i, &q) in eval.evaluable_queries().iter().enumerate() {
        top1[q] = nb.indices(i).first().copied();
    }
    Ok(top1)
}

/// Whether each query's top-1 lies within `radius_m` (`None`: not evaluated).
pub(crate) fn hits(
    map: &[Reading],
    query: &[Reading],
    top1: &[Option<usize>],
    radius_m: f64,
) -> Vec<Option<bool>> {
    query
        .iter()
        .zip(top1)
        .map(|(q, t)| {
            t.and_then(|m| map.get(m)).map(|m| {
                let (a, b) = (q.xy(), m.xy());
                (a[0] - b[0]).hypot(a[1] - b[1]) <= radius_m
            })
        })
        .collect()
}
