//! `compare-radar-lidar` end to end on a tiny synthetic Sejong world (radar + Ouster LiDAR):
//! both models trained on the same traversals and evaluated on the same sequences, Table 3,
//! plots; then the same comparison from the saved weights gives the same table.

use radarloc_datasets::TupleConfig;
use std::path::Path;

use radarloc_experiments::compare::{
    run, run_compare_seeds, table3_markdown, CompareConfig, CompareRequest,
};
use radarloc_experiments::config::ExperimentConfig;
use radarloc_experiments::synth::{ensure_synthetic, Preset, Scale, Sensors, SynthConfig};
use radarloc_experiments::train_lidar::TrainLidarConfig;
use radarloc_experiments::train_radar::{InputConfig, TrainRadarConfig};
use radarloc_lidar_net::MinkLocConfig;
use radarloc_metric::BatchSamplerConfig;
use radarloc_radar_net::RadarLocConfig;
use radarloc_retrieval::QueryRotation;

fn sampler() -> BatchSamplerConfig {
    BatchSamplerConfig {
        batch_size: 8,
        batch_size_limit: 8,
        ..BatchSamplerConfig::default()
    }
}

fn tiny_config() -> CompareConfig {
    let tuples = TupleConfig {
        positive_radius_m: 2.0,
        non_negative_radius_m: 5.0,
    };
    let mut radar = TrainRadarConfig {
        model: RadarLocConfig {
            planes: [8, 16, 16, 32],
            conv0_channels: 8,
            fpn_channels: 32,
            ..RadarLocConfig::default()
        },
        input: InputConfig {
            width: 64,
            height: 32,
            ..InputConfig::default()
        },
        ..TrainRadarConfig::default()
    };
    radar.train.epochs = 1;
    radar.train.progress = false;
    radar.train.sampler = sampler();
    radar.train.val_batch_size = 8;
    radar.train.val_max_batches = 1;
    radar.eval.batch_size = 8;
    radar.prepare.tuples = tuples;
    // A validation stretch and gap to scale with the tiny traversals.
    radar.validation.link_m = 2.0;
    radar.validation.gap_m = 2.0;
    let mut lidar = TrainLidarConfig {
        model: MinkLocConfig {
            planes: vec![8, 16, 16, 16],
            conv0_planes: 8,
            top_down: 1,
            output_dim: 16,
            ..MinkLocConfig::default()
        },
        ..TrainLidarConfig::default()
    };
    lidar.train.epochs = 1;
    lidar.train.progress = false;
    lidar.train.sampler = sampler();
    lidar.train.val_batch_size = 8;
    lidar.train.val_max_batches = 1;
    lidar.eval.batch_size = 8;
    lidar.prepare.tuples = tuples;
    lidar.validation.link_m = 2.0;
    lidar.validation.gap_m = 2.0;
    CompareConfig {
        radar,
        lidar,
        ..CompareConfig::default()
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

#[test]
fn compare_trains_both_then_reloads_the_same_table() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let synth = SynthConfig {
        presets: vec![Preset::Sejong],
        scale: Scale::Tiny,
        sensors: Sensors::parse("radar,lidar").unwrap(),
        ..SynthConfig::default()
    };
    ensure_synthetic(&synth, &data).unwrap();
    let cfg = tiny_config();
    let first_dir = tmp.path().join("cmp1");
    let req = CompareRequest {
        config: cfg.clone(),
        data_root: Some(data.clone()),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(first_dir.clone()),
        radar_weights: None,
        lidar_weights: None,
    };
    let report = run(&req).unwrap();
    for f in [
        "config.toml",
        "report.json",
        "report.md",
        "recall_sejong_5m.png",
        "recall_sejong_10m.png",
        "radar/weights.safetensors",
        "lidar/weights.safetensors",
        "lidar/report.md",
    ] {
        assert!(first_dir.join(f).is_file(), "{f} missing");
    }
    assert_eq!(report.radar.epochs, 1);
    assert_eq!(report.lidar.epochs, 1);
    // Recorded queries first, then the same rows with every query rotated at random (radar:
    // the raw scan by whole azimuths; LiDAR: the cloud about z).
    let rows: Vec<String> = report.table.iter().map(|e| e.row()).collect();
    assert_eq!(
        rows,
        vec![
            "RadarLoc",
            "MinkLoc",
            "MinkLoc (subsampled)",
            "Ring key",
            "RadarLoc (random rotation)",
            "MinkLoc (random rotation)",
            "MinkLoc (subsampled) (random rotation)",
            "Ring key (random rotation)"
        ]
    );
    for (plain, rotated) in report.table[..4].iter().zip(&report.table[4..]) {
        assert_eq!(plain.rotation, QueryRotation::None);
        assert_eq!(rotated.rotation, QueryRotation::Random);
        assert_eq!(plain.method, rotated.method);
        assert_eq!(
            (plain.map_scans, plain.query_scans),
            (rotated.map_scans, rotated.query_scans)
        );
    }
    let radar = &report.table[0];
    let lidar = &report.table[1];
    let sub = &report.table[2];
    // The subsampled LiDAR set has at most the radar set's size (all of it when the LiDAR
    // set is the smaller one).
    assert_eq!(sub.map_scans, lidar.map_scans.min(radar.map_scans));
    assert!(sub.query_scans <= lidar.query_scans);
    for e in &report.table {
        let (a, b) = (e.at_5m.unwrap(), e.at_10m.unwrap());
        assert!((0.0..=1.0).contains(&a) && b >= a, "{e:?}");
        assert!(e.map_scans > 0 && e.query_scans > 0, "{e:?}");
    }
    // Both models on their validation stretches of the training region.
    let val: Vec<(&str, String)> = report
        .validation
        .iter()
        .map(|e| (e.set.as_str(), e.row()))
        .collect();
    assert_eq!(
        val,
        vec![
            ("validation", "RadarLoc".to_string()),
            ("validation", "MinkLoc".to_string()),
            ("validation", "Ring key".to_string()),
            ("validation", "RadarLoc (random rotation)".to_string()),
            ("validation", "MinkLoc (random rotation)".to_string()),
            ("validation", "Ring key (random rotation)".to_string())
        ]
    );
    let md = std::fs::read_to_string(first_dir.join("report.md")).unwrap();
    assert!(md.contains(&table3_markdown(&report.table)), "{md}");
    assert!(md.contains(&table3_markdown(&report.validation)), "{md}");
    assert!(md.contains("| MinkLoc (subsampled) |"), "{md}");
    assert!(md.contains("| RadarLoc (random rotation) |"), "{md}");

    // Interrupted before its report: run again into the same folder, both runs resume from
    // their (here finished) checkpoints instead of being refused, and nothing is retrained.
    let resumed_dir = tmp.path().join("cmp-resumed");
    copy_dir(&first_dir, &resumed_dir);
    std::fs::remove_file(resumed_dir.join("report.json")).unwrap();
    let metrics = std::fs::read_to_string(resumed_dir.join("lidar/metrics.jsonl")).unwrap();
    let resumed = run(&CompareRequest {
        run_dir: Some(resumed_dir.clone()),
        ..req.clone()
    })
    .unwrap();
    assert_eq!(
        std::fs::read_to_string(resumed_dir.join("lidar/metrics.jsonl")).unwrap(),
        metrics
    );
    for (a, b) in report.table.iter().zip(&resumed.table) {
        assert_eq!((a.at_5m, a.at_10m), (b.at_5m, b.at_10m), "{a:?}");
    }

    // Seeds: a finished seed folder is reused as it is, the others are trained with their
    // seed; the summary has every validation and Table 3 cell once per seed.
    let seeds_dir = tmp.path().join("seeds");
    copy_dir(&first_dir, &seeds_dir.join("seed-0"));
    let summary = run_compare_seeds(
        &CompareRequest {
            run_dir: Some(seeds_dir.clone()),
            ..req.clone()
        },
        &[0, 1],
    )
    .unwrap();
    assert_eq!(summary.seeds, vec![0, 1]);
    assert_eq!(
        summary.cells.len(),
        report.validation.len() + report.table.len()
    );
    for (c, e) in summary
        .cells
        .iter()
        .zip(report.validation.iter().chain(&report.table))
    {
        assert_eq!(
            (c.set.as_str(), c.method.as_str()),
            (e.set.as_str(), e.row().as_str())
        );
        assert_eq!(c.at_5m.len(), 2);
        assert_eq!(c.at_5m[0], e.at_5m.unwrap(), "{c:?}");
        assert!((0.0..=1.0).contains(&c.at_5m[1]), "{c:?}");
    }
    let seed1 = CompareConfig::from_toml(&seeds_dir.join("seed-1/config.toml")).unwrap();
    assert_eq!((seed1.radar.train.seed, seed1.lidar.train.seed), (1, 1));
    assert!(seeds_dir.join("seed-1/lidar/weights.safetensors").is_file());
    let md = std::fs::read_to_string(seeds_dir.join("summary.md")).unwrap();
    assert!(
        md.starts_with("# compare-radar-lidar over seeds 0, 1"),
        "{md}"
    );
    assert!(seeds_dir.join("summary.json").is_file());

    // From the saved weights: nothing trained, the same table.
    let second_dir = tmp.path().join("cmp2");
    let again = run(&CompareRequest {
        run_dir: Some(second_dir.clone()),
        radar_weights: Some(first_dir.join("radar")),
        lidar_weights: Some(first_dir.join("lidar/checkpoint.safetensors")),
        ..req.clone()
    })
    .unwrap();
    assert_eq!(again.radar.epochs, 1);
    assert_eq!(again.lidar.epochs, 1);
    assert!(
        !second_dir.join("lidar/metrics.jsonl").is_file()
            || std::fs::read_to_string(second_dir.join("lidar/metrics.jsonl"))
                .unwrap()
                .is_empty()
    );
    for (a, b) in report.table.iter().zip(&again.table) {
        assert_eq!(
            (a.at_5m, a.at_10m),
            (b.at_5m, b.at_10m),
            "{} {}",
            a.set,
            a.method
        );
    }
    // A finished comparison folder is not overwritten.
    let err = run(&req).unwrap_err().to_string();
    assert!(err.contains("already holds"), "{err}");
    // Weights that are not there: a clear error.
    let err = run(&CompareRequest {
        run_dir: Some(tmp.path().join("cmp3")),
        radar_weights: Some(tmp.path().join("missing")),
        ..req.clone()
    })
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("missing") && err.contains("checkpoint"),
        "{err}"
    );
}

#[test]
fn shipped_compare_configs_parse() {
    let root = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs"));
    let paper = CompareConfig::from_toml(&root.join("compare.toml")).unwrap();
    assert_eq!(paper.radar, TrainRadarConfig::default());
    assert_eq!(paper.lidar, TrainLidarConfig::default());
    assert_eq!(paper.synthetic.scale, Scale::Paper);
    let synth = CompareConfig::from_toml(&root.join("compare-synthetic.toml")).unwrap();
    // The networks and quantisation steps stay the paper's; data and epochs shrink. MinkLoc
    // gets the circular sector axis and half-turn pooling (opposite-direction revisits),
    // the paper's ±180° rotations without flips, and a sideways shift augmentation.
    assert_eq!(
        synth.lidar.model,
        MinkLocConfig {
            half_turn_pooling: true,
            ..MinkLocConfig::default()
        }
    );
    assert_eq!(
        synth.lidar.preprocess.quantizer.circular_sectors(),
        Some(360)
    );
    assert_eq!(
        radarloc_lidar_net::PreprocessConfig {
            quantizer: TrainLidarConfig::default().preprocess.quantizer,
            ..synth.lidar.preprocess
        },
        TrainLidarConfig::default().preprocess
    );
    let paper_aug = TrainLidarConfig::default().augment;
    assert_eq!(
        synth.lidar.augment.max_rotation_deg,
        paper_aug.max_rotation_deg
    );
    assert_eq!(synth.lidar.augment.flip_probabilities, [0.0; 3]);
    assert_eq!(synth.lidar.augment.shift_xy_max_m, 4.5);
    assert_eq!(
        radarloc_lidar_net::PointAugmentConfig {
            flip_probabilities: paper_aug.flip_probabilities,
            shift_xy_max_m: paper_aug.shift_xy_max_m,
            ..synth.lidar.augment
        },
        paper_aug
    );
    assert!(!synth.lidar.eval.half_turn_map && !paper.lidar.eval.half_turn_map);
    assert_eq!(synth.lidar.train.optimizer.weight_decay, 1e-4);
    assert_eq!(synth.radar.train.optimizer.weight_decay, 1e-3);
    assert!(synth.lidar.train.epochs < 80 && synth.radar.train.epochs < 120);
}
