//! Per-query failure analysis of a trained MinkLoc run: one CSV row per evaluated LiDAR
//! query of every evaluation set, with what the retrieval did and what the scan holds, and
//! whether radar Ring key found the place at the nearest radar query.
//!
//! ```text
//! cargo run --release -p radarloc-experiments --example lidar_queries -- \
//!     <run dir with config.toml + checkpoint.safetensors> <data root> <out.csv> \
//!     [--half-turn [SHIFT_M]]
//! ```
//!
//! Columns: set, query index, timestamp (ns), x, y, points above the ground, voxels,
//! descriptor L2 norm, geographically nearest map index and distance (m), heading of the
//! query minus that of the nearest map scan (degrees, ±180: driven the other way), top-1 map index,
//! its distance (m), descriptor distance to the top-1 and to the nearest map scan, rank of
//! the first map scan within 5 m (0-based, −1 if none in the top 25), success@1 at 5 / 10 m,
//! Ring key success@1 at 5 m at the radar query nearest in time (−1 without radar data).
//! With `--half-turn`, also Recall@1 with every map scan added a second time rotated by
//! 180° (as seen driving the other way); with `--half-turn SHIFT_M` also half-turned and
//! moved ±SHIFT_M sideways (as seen from the other lane).
//! It also prints the batch-norm running statistics, GeM p, and how often each map scan is
//! the (wrong) top-1 of a failed query (hubs).

// The experiments crate's error type is large; this example only propagates it.
#![allow(clippy::result_large_err)]

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use radarloc_datasets::poses::read_mulran_poses;
use radarloc_datasets::{DatasetKind, Reading, Sensor};
use radarloc_experiments::config::ExperimentConfig;
use radarloc_experiments::prepare::load_eval_sets;
use radarloc_experiments::train_lidar::{
    load_checkpoint, load_lidar_sets, load_voxels, read_cloud, view_rankings, LidarEncoder,
    TrainLidarConfig, CHECKPOINT_FILE, CONFIG_FILE,
};
use radarloc_polar::read_downsampled;
use radarloc_retrieval::{
    DescriptorIndex, Descriptors, PolarGrid, ScanContextConfig, ScanContextIndex, RINGS, SECTORS,
};

type AnyResult<T> = Result<T, Box<dyn std::error::Error>>;

fn stamp(r: &Reading) -> i64 {
    r.path
        .file_stem()
        .and_then(|s| s.to_str())
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

/// Heading (degrees) of a reading: the yaw of the pose nearest in time in its sequence's
/// `global_pose.csv` (cached per sequence).
fn heading(cache: &mut HashMap<PathBuf, Vec<(i64, f64)>>, r: &Reading) -> AnyResult<f64> {
    if !cache.contains_key(&r.sequence_dir) {
        let poses = read_mulran_poses(&r.sequence_dir.join("global_pose.csv"))?
            .into_iter()
            .map(|p| {
                let yaw = p
                    .yaw
                    .or(p.matrix.map(|m| m[1][0].atan2(m[0][0])))
                    .unwrap_or(0.0);
                (p.t.0, yaw.to_degrees())
            })
            .collect();
        cache.insert(r.sequence_dir.clone(), poses);
    }
    let poses = &cache[&r.sequence_dir];
    let t = r.timestamp.value;
    let i = poses
        .partition_point(|p| p.0 < t)
        .min(poses.len().saturating_sub(1));
    Ok(poses.get(i).map_or(0.0, |p| p.1))
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn l2(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

/// Reads the radar images under `root` (a prepared set may name another checkout's folder).
fn grids(root: &Path, readings: &[Reading]) -> AnyResult<Vec<PolarGrid>> {
    readings
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let mut path = root.join(r.sequence_name()).join("polar_120_40");
            path.push(format!("{}.png", stamp(r)));
            let img = read_downsampled(&path, SECTORS, RINGS)?;
            Ok(PolarGrid::from_u8("radar", i, img.data(), RINGS, SECTORS)?)
        })
        .collect()
}

/// Per radar query (timestamp, success@1 within 5 m) of Ring key on the radar set `name`.
fn ring_key_hits(root: &Path, name: &str, cfg: &TrainLidarConfig) -> AnyResult<Vec<(i64, bool)>> {
    let sets = load_eval_sets(root, DatasetKind::Mulran, Sensor::Radar, &cfg.prepare.eval)?;
    let Some(set) = sets.into_iter().find(|s| s.name == name) else {
        return Ok(Vec::new());
    };
    let index = ScanContextIndex::new(&grids(root, &set.map)?, ScanContextConfig::default())?;
    let ranks = index.ring_key_rankings(&grids(root, &set.query)?, 1)?;
    Ok(set
        .query
        .iter()
        .zip(ranks)
        .map(|(q, r)| {
            let ok = r
                .first()
                .is_some_and(|&m| dist(set.map[m].xy(), q.xy()) <= 5.0);
            (stamp(q), ok)
        })
        .collect())
}

/// Eval-mode sanity on a batch of real scans: a scan's descriptor alone, in the batch, and
/// with its points shuffled and quantised again; then train-mode (batch statistics)
/// against eval-mode (running statistics) descriptors. The train-mode pass comes last: it
/// updates the running statistics of this in-memory copy.
fn checks(enc: &LidarEncoder, readings: &[Reading], cfg: &TrainLidarConfig) -> AnyResult<()> {
    use radarloc_lidar_net::quantize;
    use radarloc_metric::Encoder;
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let clouds = readings
        .iter()
        .map(|r| load_voxels(&r.path, &cfg.preprocess, 0.0))
        .collect::<Result<Vec<_>, _>>()?;
    let dim = enc.model().descriptor_dim();
    let rel = |a: &[f32], b: &[f32]| l2(a, b) / l2(a, &vec![0.0; a.len()]).max(1e-12);
    let eval = enc.describe(&clouds)?;
    let alone = enc.describe(&clouds[..1])?;
    let mut pts = read_cloud(&readings[0].path, &cfg.preprocess)?;
    pts.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
    let shuffled = quantize(&pts, &cfg.preprocess)?;
    let d = enc.describe(std::slice::from_ref(&shuffled))?;
    let between = (1..clouds.len())
        .map(|i| rel(&eval[..dim], &eval[i * dim..(i + 1) * dim]))
        .fold(f32::INFINITY, f32::min);
    println!(
        "scan 0: alone vs in a batch of {}: relative L2 {:.1e}; points shuffled: same voxels {}, \
         descriptor {:.1e}; nearest other scan of the batch {:.4}",
        clouds.len(),
        rel(&eval[..dim], &alone),
        shuffled.coords == clouds[0].coords,
        rel(&alone, &d),
        between,
    );
    let batch = enc.model().batch(&clouds)?;
    let train: Vec<f32> = enc.embed(&batch, true)?.flatten_all()?.to_vec1()?;
    let rels: Vec<f32> = (0..clouds.len())
        .map(|i| {
            rel(
                &eval[i * dim..(i + 1) * dim],
                &train[i * dim..(i + 1) * dim],
            )
        })
        .collect();
    println!(
        "eval vs train-mode BN, relative L2 per scan: max {:.4}, mean {:.4}",
        rels.iter().cloned().fold(0.0, f32::max),
        rels.iter().sum::<f32>() / rels.len() as f32,
    );
    Ok(())
}

fn main() -> AnyResult<()> {
    let args: Vec<String> = std::env::args().collect();
    if !(4..=6).contains(&args.len()) {
        return Err(
            "usage: lidar_queries <run dir> <data root> <out.csv> [--half-turn [SHIFT_M]]".into(),
        );
    }
    let half_turn = args.get(4).is_some_and(|a| a == "--half-turn");
    let shift: f32 = match args.get(5) {
        Some(v) => v
            .parse()
            .map_err(|e| format!("SHIFT_M {v:?} is not a number: {e}"))?,
        None => 0.0,
    };
    let run = PathBuf::from(&args[1]);
    let root = PathBuf::from(&args[2]);
    let cfg = TrainLidarConfig::from_toml(&run.join(CONFIG_FILE))?;
    let enc = LidarEncoder::new(&cfg.model, cfg.train.seed)?;
    let ck = load_checkpoint(&run.join(CHECKPOINT_FILE))?;
    enc.load(&ck)?;
    for t in &ck.model {
        let (lo, hi) = t
            .data
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        let nan = t.data.iter().filter(|v| !v.is_finite()).count();
        if t.name.contains("running") || t.name.contains("pooling") || nan > 0 {
            println!(
                "{:<50} min {lo:>12.5} max {hi:>12.5} non-finite {nan}",
                t.name
            );
        }
    }

    let sets = load_lidar_sets(&root, &cfg)?;
    if let Some(set) = sets.first() {
        let scratch = LidarEncoder::new(&cfg.model, cfg.train.seed)?;
        scratch.load(&ck)?;
        checks(&scratch, &set.map[..set.map.len().min(16)], &cfg)?;
    }

    let mut out = std::fs::File::create(&args[3])?;
    writeln!(
        out,
        "set,q,t,x,y,points,voxels,norm,nn_map,nn_m,heading_diff_deg,top1,top1_m,d_top1,d_nn,rank5,ok5,ok10,ringkey5"
    )?;
    let dim = enc.model().descriptor_dim();
    let mut headings = HashMap::new();
    for set in sets {
        let rk = ring_key_hits(&root, &set.name, &cfg)?;
        let embed_at = |rs: &[Reading], angle: f32| -> AnyResult<(Vec<f32>, Vec<usize>)> {
            let mut d = Vec::new();
            let mut vox = Vec::new();
            for chunk in rs.chunks(cfg.eval.batch_size) {
                let clouds = chunk
                    .iter()
                    .map(|r| load_voxels(&r.path, &cfg.preprocess, angle))
                    .collect::<Result<Vec<_>, _>>()?;
                vox.extend(clouds.iter().map(|c| c.len()));
                d.extend(enc.describe(&clouds)?);
            }
            Ok((d, vox))
        };
        let embed_shift = |rs: &[Reading], dy: f32| -> AnyResult<Vec<f32>> {
            let mut d = Vec::new();
            for chunk in rs.chunks(cfg.eval.batch_size) {
                let clouds = chunk
                    .iter()
                    .map(|r| -> AnyResult<_> {
                        let mut p = read_cloud(&r.path, &cfg.preprocess)?;
                        radarloc_lidar_net::preprocess::rotate_z(&mut p, std::f32::consts::PI);
                        for q in p.iter_mut() {
                            q[1] += dy;
                        }
                        Ok(radarloc_lidar_net::quantize(&p, &cfg.preprocess)?)
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                d.extend(enc.describe(&clouds)?);
            }
            Ok(d)
        };
        let embed = |rs: &[Reading]| embed_at(rs, 0.0);
        let (md, _) = embed(&set.map)?;
        let (qd, qvox) = embed(&set.query)?;
        if half_turn {
            // Map scans also as seen driving the other way (rotated by 180°).
            let mut views = vec![md.clone(), embed_at(&set.map, std::f32::consts::PI)?.0];
            if shift > 0.0 {
                // Half-turned and moved sideways by ±SHIFT_M: as seen from the other lane.
                views.push(embed_shift(&set.map, shift)?);
                views.push(embed_shift(&set.map, -shift)?);
            }
            let views: Vec<&[f32]> = views.iter().map(Vec::as_slice).collect();
            let ranks = view_rankings(&views, &qd, dim, 1)?;
            let (mut n, mut ok5, mut ok10) = (0usize, 0usize, 0usize);
            for (qi, q) in set.query.iter().enumerate() {
                let nn_m = set
                    .map
                    .iter()
                    .map(|m| dist(m.xy(), q.xy()))
                    .fold(f64::INFINITY, f64::min);
                if nn_m > cfg.eval.recall.query_filter_radius_m {
                    continue;
                }
                let d = dist(set.map[ranks[qi][0]].xy(), q.xy());
                n += 1;
                ok5 += usize::from(d <= 5.0);
                ok10 += usize::from(d <= 10.0);
            }
            println!(
                "{}: with half-turned map scans R@1 5 m {:.3}, 10 m {:.3}",
                set.name,
                ok5 as f64 / n.max(1) as f64,
                ok10 as f64 / n.max(1) as f64
            );
        }
        let index = DescriptorIndex::new(Descriptors::new("map", md.clone(), dim)?)?;
        let nb = index.search(&Descriptors::new("query", qd.clone(), dim)?, 25)?;
        let mut hubs: HashMap<usize, usize> = HashMap::new();
        let (mut n, mut ok) = (0usize, 0usize);
        for (qi, q) in set.query.iter().enumerate() {
            let (nn, nn_m) = set
                .map
                .iter()
                .enumerate()
                .map(|(i, m)| (i, dist(m.xy(), q.xy())))
                .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
            if nn_m > cfg.eval.recall.query_filter_radius_m {
                continue;
            }
            let dh = (heading(&mut headings, q)? - heading(&mut headings, &set.map[nn])? + 540.0)
                .rem_euclid(360.0)
                - 180.0;
            let ranked = nb.indices(qi);
            let top1 = ranked[0];
            let top1_m = dist(set.map[top1].xy(), q.xy());
            let rank5 = ranked
                .iter()
                .position(|&m| dist(set.map[m].xy(), q.xy()) <= 5.0)
                .map_or(-1, |p| p as i64);
            let qrow = &qd[qi * dim..(qi + 1) * dim];
            let norm = qrow.iter().map(|v| v * v).sum::<f32>().sqrt();
            let points = read_cloud(&q.path, &cfg.preprocess)?.len();
            let t = stamp(q);
            let ring = rk
                .iter()
                .min_by_key(|(rt, _)| (rt - t).abs())
                .map_or(-1, |&(_, h)| i32::from(h));
            n += 1;
            ok += usize::from(top1_m <= 5.0);
            if top1_m > 5.0 {
                *hubs.entry(top1).or_default() += 1;
            }
            writeln!(
                out,
                "{},{qi},{t},{:.2},{:.2},{points},{},{norm:.4},{nn},{nn_m:.2},{dh:.0},{top1},{top1_m:.2},{:.4},{:.4},{rank5},{},{},{ring}",
                set.name,
                q.x,
                q.y,
                qvox[qi],
                l2(qrow, &md[top1 * dim..(top1 + 1) * dim]),
                l2(qrow, &md[nn * dim..(nn + 1) * dim]),
                u8::from(top1_m <= 5.0),
                u8::from(top1_m <= 10.0),
            )?;
        }
        let mut h: Vec<(usize, usize)> = hubs.into_iter().collect();
        h.sort_by_key(|&(_, count)| std::cmp::Reverse(count));
        println!(
            "{}: {n} queries, R@1 5 m {:.3}; most frequent wrong top-1 map scans {:?}",
            set.name,
            ok as f64 / n.max(1) as f64,
            &h[..h.len().min(8)]
        );
    }
    Ok(())
}
