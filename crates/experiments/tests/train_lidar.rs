//! `train-lidar` end to end on a small MulRan tree with Ouster scans written in the real
//! format: preparation, 2 epochs of training, evaluation (plain, rotated, subsampled), run
//! folder contents, resume; bad scans get errors naming the file.

use std::path::Path;

use radarloc_datasets::TupleConfig;
use radarloc_experiments::config::ExperimentConfig;
use radarloc_experiments::train_lidar::{
    read_cloud, run, SubsampleSpec, TrainLidarConfig, TrainLidarRequest, METHOD, METHOD_SUBSAMPLED,
};
use radarloc_lidar_net::{MinkLocConfig, PreprocessConfig};
use radarloc_metric::{BatchSamplerConfig, EpochRecord};
use radarloc_retrieval::QueryRotation;

/// Sejong test region 1 centre (UTM), from the paper.
const SEJONG_C: (f64, f64) = (345090.0743, 4037591.323);

/// Poles at fixed world positions (a 9 m grid with a position-dependent jitter) plus ground.
fn scan_at(x: f64, y: f64) -> Vec<[f32; 4]> {
    let mut pts = Vec::new();
    let (gx, gy) = ((x / 9.0).floor() as i64, (y / 9.0).floor() as i64);
    for i in gx - 4..=gx + 4 {
        for j in gy - 4..=gy + 4 {
            let h = ((i * 7919 + j * 104_729).rem_euclid(97)) as f64 / 97.0;
            if h < 0.55 {
                continue;
            }
            let (px, py) = (i as f64 * 9.0 + 4.0 * h, j as f64 * 9.0 + 3.0 * (1.0 - h));
            let (lx, ly) = ((px - x) as f32, (py - y) as f32);
            for k in 0..(10.0 + 20.0 * h) as usize {
                pts.push([lx, ly, -0.8 + 0.2 * k as f32, 10.0]);
            }
        }
    }
    for k in 0..200 {
        let a = k as f32 * 0.0314;
        pts.push([8.0 * a.cos(), 8.0 * a.sin(), -1.6, 1.0]);
    }
    pts
}

fn write_bin(path: &Path, pts: &[[f32; 4]]) {
    let bytes: Vec<u8> = pts
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    std::fs::write(path, bytes).unwrap();
}

/// A MulRan sequence with LiDAR only: one scan per second along +x from `x0`, `step` m apart.
fn write_sequence(dir: &Path, x0: f64, y0: f64, step: f64, scans: usize) {
    std::fs::create_dir_all(dir.join("Ouster")).unwrap();
    let t0: i64 = 1_566_000_000_000_000_000;
    let mut poses = String::new();
    for i in 0..scans * 10 {
        let t = t0 + i as i64 * 100_000_000;
        let x = x0 + step * i as f64 / 10.0;
        poses += &format!("{t},1,0,0,{x:.4},0,1,0,{y0:.4},0,0,1,0\n");
    }
    std::fs::write(dir.join("global_pose.csv"), poses).unwrap();
    for k in 0..scans {
        let t = t0 + k as i64 * 1_000_000_000 + 50_000_000;
        let x = x0 + step * k as f64 + step * 0.05;
        write_bin(&dir.join(format!("Ouster/{t}.bin")), &scan_at(x, y0));
    }
}

fn tiny_config() -> TrainLidarConfig {
    let mut c = TrainLidarConfig {
        model: MinkLocConfig {
            planes: vec![8, 16, 16, 16],
            conv0_planes: 8,
            top_down: 1,
            output_dim: 16,
            ..MinkLocConfig::default()
        },
        ..TrainLidarConfig::default()
    };
    c.train.epochs = 2;
    c.train.seed = 3;
    c.train.progress = false;
    c.train.sampler = BatchSamplerConfig {
        batch_size: 8,
        batch_size_limit: 8,
        ..BatchSamplerConfig::default()
    };
    c.train.val_batch_size = 8;
    c.train.val_max_batches = 2;
    c.eval.batch_size = 8;
    c.prepare.tuples = TupleConfig {
        positive_radius_m: 5.0,
        non_negative_radius_m: 20.0,
    };
    // The test traversals are too short for a gap beside the validation stretch.
    c.validation.gap_m = 0.0;
    c
}

fn lines(path: &Path) -> Vec<EpochRecord> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn train_lidar_runs_end_to_end_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    // 36 scans 30 m apart from c − 700: the first 7 lie outside the 500 m region (training),
    // the rest inside (evaluation); the query traversal is 1 m to the side.
    for (name, dy) in [("Sejong01", 0.0), ("Sejong02", 1.0)] {
        write_sequence(
            &data.join(name),
            SEJONG_C.0 - 700.0,
            SEJONG_C.1 + dy,
            30.0,
            36,
        );
    }
    let cfg = tiny_config();
    let run_dir = tmp.path().join("run");
    let req = TrainLidarRequest {
        config: cfg.clone(),
        data_root: Some(data.clone()),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(run_dir.clone()),
        resume: None,
        subsample: vec![SubsampleSpec {
            set: "Sejong".into(),
            map: 10,
            query: 12,
        }],
        unseen_root: None,
        validation_only: false,
    };
    let report = run(&req).unwrap();
    assert_eq!(report.epochs, 2);
    // 14 training readings; the validation loss uses a held-out stretch of them (the last
    // 10 % of Sejong01, one scan, and the Sejong02 scan 1 m beside it), not the evaluation set.
    assert_eq!(
        (report.train_readings, report.val_readings),
        (12, 2),
        "{report:?}"
    );
    assert!(report.timings.train_scans_per_s > 0.0);
    assert!(report.timings.eval_network_ms_per_scan > 0.0);
    assert!(report.timings.eval_mean_voxels > 10.0);
    let records = lines(&run_dir.join("metrics.jsonl"));
    assert_eq!(records.len(), 2);
    assert!(records
        .iter()
        .all(|r| r.train.loss.is_finite() && r.train.batches > 0));
    for f in [
        "config.toml",
        "checkpoint.safetensors",
        "weights.safetensors",
        "report.json",
        "report.md",
        "recall_sejong_5m.png",
        "recall_sejong_subsampled_10m.png",
    ] {
        assert!(run_dir.join(f).is_file(), "{f} missing");
    }
    // Sets: the full Sejong set (plain + rotated) and the subsampled one.
    assert_eq!(report.sets.len(), 2);
    let full = &report.sets[0];
    assert_eq!(full.set, "sejong");
    assert_eq!(full.methods.len(), 2);
    assert!(full
        .methods
        .iter()
        .any(|m| m.method == METHOD && m.rotation == QueryRotation::Random));
    let sub = &report.sets[1];
    assert_eq!(sub.set, "sejong (subsampled)");
    assert_eq!((sub.num_map, sub.num_queries), (10, 12));
    assert_eq!(sub.methods[0].method, METHOD_SUBSAMPLED);
    // The subsampled set reuses the rotated queries' descriptors.
    let rotations: Vec<QueryRotation> = sub.methods.iter().map(|m| m.rotation).collect();
    assert_eq!(rotations, vec![QueryRotation::None, QueryRotation::Random]);
    for r in &report.recall_at_1 {
        let v = r.at_5m.unwrap();
        assert!((0.0..=1.0).contains(&v), "{r:?}");
        assert!(r.at_10m.unwrap() >= v);
    }
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(md.contains("MinkLoc (subsampled)"), "{md}");

    // Resume to 3 epochs: one more record, epoch 2.
    let mut more = cfg.clone();
    more.train.epochs = 3;
    let resumed = run(&TrainLidarRequest {
        config: more,
        run_dir: None,
        resume: Some(run_dir.clone()),
        subsample: Vec::new(),
        ..req.clone()
    })
    .unwrap();
    assert_eq!(resumed.epochs, 3);
    let records = lines(&run_dir.join("metrics.jsonl"));
    assert_eq!(
        records.iter().map(|r| r.epoch).collect::<Vec<_>>(),
        vec![0, 1, 2]
    );
    // A fresh run into the same folder is refused.
    let err = run(&req).unwrap_err().to_string();
    assert!(err.contains("--resume"), "{err}");

    // Validation only (for choosing settings): the validation stretch is evaluated, no
    // evaluation set is, even though the root has one.
    let val_dir = tmp.path().join("validation-only");
    let val = run(&TrainLidarRequest {
        run_dir: Some(val_dir.clone()),
        subsample: Vec::new(),
        validation_only: true,
        ..req.clone()
    })
    .unwrap();
    assert!(val.sets.is_empty() && val.recall_at_1.is_empty(), "{val:?}");
    let v = val.validation.as_ref().expect("a validation report");
    assert_eq!(v.methods[0].method, METHOD);
    let md = std::fs::read_to_string(val_dir.join("report.md")).unwrap();
    assert!(
        md.contains("Validation stretch") && !md.contains("sejong"),
        "{md}"
    );
}

#[test]
fn bad_scans_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = PreprocessConfig::default();
    let ground = tmp.path().join("1.bin");
    write_bin(&ground, &[[1.0, 2.0, -1.5, 0.0], [3.0, 1.0, -2.0, 0.0]]);
    let err = read_cloud(&ground, &cfg).unwrap_err().to_string();
    assert!(err.contains("1.bin") && err.contains("ground"), "{err}");
    let nan = tmp.path().join("2.bin");
    write_bin(&nan, &[[1.0, 2.0, 0.5, 0.0], [f32::NAN, 1.0, 0.0, 0.0]]);
    let err = read_cloud(&nan, &cfg).unwrap_err().to_string();
    assert!(err.contains("2.bin"), "{err}");
    let empty = tmp.path().join("3.bin");
    std::fs::write(&empty, b"").unwrap();
    let err = read_cloud(&empty, &cfg).unwrap_err().to_string();
    assert!(err.contains("3.bin"), "{err}");
    let far = tmp.path().join("4.bin");
    write_bin(&far, &[[1000.0, 0.0, 0.5, 0.0]]);
    let err = radarloc_experiments::train_lidar::load_voxels(&far, &cfg, 0.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("4.bin") && err.contains("range"), "{err}");
}

#[test]
fn missing_lidar_data_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let err = run(&TrainLidarRequest {
        config: tiny_config(),
        data_root: Some(tmp.path().join("nowhere")),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(tmp.path().join("run")),
        resume: None,
        subsample: Vec::new(),
        unseen_root: None,
        validation_only: false,
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("nowhere"), "{err}");
}

#[test]
fn shipped_configs_parse() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
    let paper = TrainLidarConfig::from_toml(&Path::new(root).join("minkloc.toml")).unwrap();
    assert_eq!(paper, TrainLidarConfig::default());
    let synth =
        TrainLidarConfig::from_toml(&Path::new(root).join("minkloc-synthetic.toml")).unwrap();
    assert_eq!(synth.train.optimizer.weight_decay, 1e-4);
    assert!(synth.train.epochs < 80);
    // The paper's network plus the LiDAR settings chosen on validation for Table 3.
    let compare = radarloc_experiments::compare::CompareConfig::from_toml(
        &Path::new(root).join("compare-synthetic.toml"),
    )
    .unwrap();
    assert_eq!(synth.model, compare.lidar.model);
    assert_eq!(synth.preprocess, compare.lidar.preprocess);
    assert_eq!(synth.augment, compare.lidar.augment);
    assert_eq!(
        synth.model,
        MinkLocConfig {
            half_turn_pooling: true,
            ..MinkLocConfig::default()
        }
    );
}
