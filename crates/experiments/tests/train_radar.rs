//! `train-radar` end to end on tiny synthetic data: generation, preparation, 2 epochs of
//! training, evaluation on every set, run folder contents, and a resume to 3 epochs.

use std::path::Path;

use radarloc_datasets::{DatasetKind, TupleConfig};
use radarloc_experiments::config::load_toml_or_default;
use radarloc_experiments::evaluate::{evaluate, EvaluateRequest};
use radarloc_experiments::synth::{ensure_synthetic, Preset, Scale, Sensors, SynthConfig};
use radarloc_experiments::train_radar::{
    run, run_seeds, InputConfig, RadarModelKind, TrainRadarConfig, TrainRadarRequest,
};
use radarloc_metric::{BatchSamplerConfig, EpochRecord};
use radarloc_radar_net::{RadarLocConfig, Vgg16NetVladConfig};
use radarloc_retrieval::{EvaluationReport, QueryRotation};

fn tiny_config() -> TrainRadarConfig {
    let mut c = TrainRadarConfig {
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
    c.train.epochs = 2;
    c.train.seed = 5;
    c.train.progress = false;
    c.train.sampler = BatchSamplerConfig {
        batch_size: 8,
        batch_size_limit: 8,
        ..BatchSamplerConfig::default()
    };
    c.train.val_batch_size = 8;
    c.train.val_max_batches = 2;
    c.eval.batch_size = 8;
    // The tiny Sejong training stretch is a few tens of metres long: smaller radii leave
    // room for batches of pairs that are negatives of each other.
    c.prepare.tuples = TupleConfig {
        positive_radius_m: 2.0,
        non_negative_radius_m: 5.0,
    };
    // A validation stretch and gap to scale with it.
    c.validation.link_m = 2.0;
    c.validation.gap_m = 2.0;
    c
}

/// The rows of one evaluation set's table when the VGG-16/NetVLAD baseline ran beside
/// RadarLoc: each method unrotated, then with random query rotation, in Table 2's order.
fn assert_table_rows_with_baseline(s: &EvaluationReport) {
    let names: Vec<&str> = s.methods.iter().map(|m| m.method.as_str()).collect();
    assert_eq!(
        names,
        [
            "Ring key",
            "ScanContext",
            "Ring key",
            "ScanContext",
            "VGG-16/NetVLAD",
            "VGG-16/NetVLAD",
            "RadarLoc",
            "RadarLoc"
        ],
        "{}",
        s.set
    );
}

/// A tiny radar-only synthetic world of `presets` in `<dir>/data`.
fn tiny_world(dir: &Path, presets: Vec<Preset>) -> std::path::PathBuf {
    let data = dir.join("data");
    let synth = SynthConfig {
        presets,
        scale: Scale::Tiny,
        sensors: Sensors::parse("radar").unwrap(),
        ..SynthConfig::default()
    };
    ensure_synthetic(&synth, &data).unwrap();
    data
}

fn lines(path: &Path) -> Vec<EpochRecord> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn train_radar_runs_end_to_end_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    // Sejong (training split + test regions) and the RobotCar-format set: the other MulRan
    // presets go through the same code as Sejong's evaluation set.
    let data = tiny_world(tmp.path(), vec![Preset::Sejong, Preset::Robotcar]);
    let run_dir = tmp.path().join("run");
    let cfg = tiny_config();
    let req = TrainRadarRequest {
        config: cfg.clone(),
        data_root: Some(data.clone()),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(run_dir.clone()),
        resume: None,
        with_runs: Vec::new(),
        unseen_root: None,
        validation_only: false,
    };
    let report = run(&req).unwrap();

    // Run folder.
    for f in [
        "config.toml",
        "metrics.jsonl",
        "checkpoint.safetensors",
        "weights.safetensors",
        "report.json",
        "report.md",
    ] {
        assert!(run_dir.join(f).is_file(), "{f} missing");
    }
    let back: TrainRadarConfig = load_toml_or_default(Some(&run_dir.join("config.toml"))).unwrap();
    assert_eq!(back, cfg);
    let recs = lines(&run_dir.join("metrics.jsonl"));
    assert_eq!(recs.iter().map(|r| r.epoch).collect::<Vec<_>>(), vec![0, 1]);
    assert!(recs
        .iter()
        .all(|r| r.train.batches > 0 && r.train.loss.is_finite() && r.train.triplets > 0));
    assert!(
        report.train_readings > 8,
        "{} training readings",
        report.train_readings
    );
    assert_eq!(report.epochs, 2);

    // Every evaluation set, with the three methods and both rotation variants.
    let names: Vec<&str> = report.sets.iter().map(|s| s.set.as_str()).collect();
    assert!(
        names.iter().any(|n| n.eq_ignore_ascii_case("sejong")),
        "Sejong not evaluated: {names:?}"
    );
    assert!(
        report.sets.iter().any(|s| s.dataset == "robotcar"),
        "no RobotCar set: {names:?}"
    );
    for s in &report.sets {
        assert_eq!(s.methods.len(), 6, "{}", s.set);
        assert!(
            s.num_evaluated().unwrap() > 0,
            "{}: no evaluable query",
            s.set
        );
        for m in &s.methods {
            for radius in [5.0, 10.0] {
                let r1 = m.result.recall_at(radius, 1).unwrap();
                let r25 = m.result.recall_at(radius, 25).unwrap();
                assert!(
                    (0.0..=1.0).contains(&r1) && r1 <= r25,
                    "{} {}: {r1} {r25}",
                    s.set,
                    m.method
                );
            }
        }
        // ScanContext is rotation invariant by construction: both variants agree closely.
        let sc = |rot| {
            s.methods
                .iter()
                .find(|m| m.method == "ScanContext" && m.rotation == rot)
                .unwrap()
                .result
                .recall_at(10.0, 1)
                .unwrap()
        };
        assert!(
            (sc(QueryRotation::None) - sc(QueryRotation::Random)).abs() <= 0.15,
            "{}",
            s.set
        );
        let png = run_dir.join(format!("recall_{}_5m.png", s.set.to_lowercase()));
        assert!(
            std::fs::metadata(&png).unwrap().len() > 1000,
            "{}",
            png.display()
        );
    }
    assert_eq!(report.recall_at_1.len(), report.sets.len() * 6);
    let json = std::fs::read_to_string(run_dir.join("report.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let first: EvaluationReport = serde_json::from_value(v["sets"][0].clone()).unwrap();
    assert_eq!(first, report.sets[0]);
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(
        md.contains("| RadarLoc |") && md.contains("ScanContext") && md.contains("Ring key"),
        "{md}"
    );
    assert!(md.contains("random rotation"));

    // The validation stretch is held out of the training split and evaluated too.
    let v = report.validation.as_ref().expect("a validation report");
    assert_eq!(v.set, "validation");
    assert!(
        report.val_readings > 0 && report.split.val_queries > 0,
        "{:?}",
        report.split
    );
    assert!(md.contains("Validation stretch"), "{md}");

    // `evaluate` on the same root with the run's own settings reproduces the run's rows
    // (the same model, sets, rotations and rankings), and draws a map plot per set.
    let evaluate_with = |config: Option<std::path::PathBuf>, out: &Path| {
        evaluate(&EvaluateRequest {
            run: run_dir.clone(),
            data_root: data.clone(),
            dataset: DatasetKind::Mulran,
            config,
            out: Some(out.to_path_buf()),
        })
        .map_err(|e| e.to_string())
    };
    let out = tmp.path().join("evaluated");
    let ev = evaluate_with(None, &out).unwrap();
    let mulran: Vec<&EvaluationReport> = report
        .sets
        .iter()
        .filter(|s| s.dataset == "mulran")
        .collect();
    assert_eq!(ev.sets.len(), mulran.len());
    for (e, own) in ev.sets.iter().zip(&mulran) {
        assert_eq!(&e.methods, &own.methods, "{}", e.set);
    }
    assert_eq!(ev.map_plots.len(), ev.sets.len());
    for p in &ev.map_plots {
        assert!(std::fs::metadata(out.join(p)).unwrap().len() > 1000, "{p}");
    }
    assert!(out.join("report.json").is_file() && out.join("report.md").is_file());
    // Overrides of anything but [prepare] / [eval] are refused, naming the file.
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "[model]\nplanes = [1, 2, 3, 4]\n").unwrap();
    let e = evaluate_with(Some(bad), &out).unwrap_err();
    assert!(e.contains("bad.toml") && e.contains("[model]"), "{e}");
    // The inference arithmetic may be overridden: the run's own architecture and weights
    // load, the baselines' rows are unchanged and RadarLoc's stay close to f32's.
    let bf16 = tmp.path().join("bf16.toml");
    std::fs::write(&bf16, "[model]\ninference_precision = \"bf16\"\n").unwrap();
    let ev16 = evaluate_with(Some(bf16), &tmp.path().join("evaluated-bf16")).unwrap();
    for (a, b) in ev16.sets.iter().zip(&ev.sets) {
        for (ma, mb) in a.methods.iter().zip(&b.methods) {
            assert_eq!((&ma.method, ma.rotation), (&mb.method, mb.rotation));
            let (ra, rb) = (
                ma.result.recall_at(10.0, 1).unwrap(),
                mb.result.recall_at(10.0, 1).unwrap(),
            );
            if ma.method == "RadarLoc" {
                assert!(
                    (ra - rb).abs() <= 0.05,
                    "{} {}: {ra} vs {rb}",
                    a.set,
                    ma.method
                );
            } else {
                assert_eq!(ma, mb, "{}", a.set);
            }
        }
    }

    // Starting a new run in the same folder is refused.
    assert!(run(&req).unwrap_err().to_string().contains("--resume"));

    // Resume to 3 epochs: one more epoch, metrics continue.
    let mut cfg3 = cfg.clone();
    cfg3.train.epochs = 3;
    let cfg3_written = cfg3.clone();
    let resumed = run(&TrainRadarRequest {
        config: cfg3,
        resume: Some(run_dir.clone()),
        run_dir: None,
        ..req.clone()
    })
    .unwrap();
    assert_eq!(resumed.epochs, 3);
    let back3: TrainRadarConfig = load_toml_or_default(Some(&run_dir.join("config.toml"))).unwrap();
    assert_eq!(back3, cfg3_written);
    let recs3 = lines(&run_dir.join("metrics.jsonl"));
    assert_eq!(
        recs3.iter().map(|r| r.epoch).collect::<Vec<_>>(),
        vec![0, 1, 2]
    );
    assert_eq!(recs3[..2], recs[..]);

    // The VGG-16/NetVLAD baseline through the same trainer, with the RadarLoc run above
    // evaluated beside it (--with-run): its rows must reproduce the RadarLoc run's own
    // figures exactly (same weights, sets and rotations), VGG rows come first.
    let mut vcfg = cfg.clone();
    vcfg.network = RadarModelKind::Vgg16Netvlad;
    vcfg.vgg = Vgg16NetVladConfig {
        channels: [4, 8, 8, 16, 16],
        clusters: 8,
        output_dim: 16,
        ..Vgg16NetVladConfig::default()
    };
    vcfg.input = InputConfig {
        width: 48,
        height: 16,
        ..InputConfig::default()
    };
    vcfg.train.epochs = 1;
    let vgg_dir = tmp.path().join("vgg");
    let vgg = run(&TrainRadarRequest {
        config: vcfg,
        run_dir: Some(vgg_dir.clone()),
        resume: None,
        with_runs: vec![run_dir.clone()],
        ..req.clone()
    })
    .unwrap();
    assert_eq!(vgg.epochs, 1);
    assert!(vgg_dir.join("weights.safetensors").is_file());
    for (s, own) in vgg.sets.iter().zip(&resumed.sets) {
        assert_eq!(s.set, own.set);
        assert_table_rows_with_baseline(s);
        let rl = |r: &EvaluationReport| -> Vec<radarloc_retrieval::RecallResult> {
            r.methods
                .iter()
                .filter(|m| m.method == "RadarLoc")
                .map(|m| m.result.clone())
                .collect()
        };
        assert_eq!(rl(s), rl(own), "{}: RadarLoc rows differ", s.set);
    }
    let md = std::fs::read_to_string(vgg_dir.join("report.md")).unwrap();
    assert!(
        md.contains("| VGG-16/NetVLAD |") && md.contains("| RadarLoc |"),
        "{md}"
    );

    // A folder without trained weights is refused before any training.
    let err = run(&TrainRadarRequest {
        config: cfg.clone(),
        run_dir: Some(tmp.path().join("other")),
        resume: None,
        with_runs: vec![tmp.path().join("nowhere")],
        ..req.clone()
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("nowhere"), "{err}");
}

/// `[baseline] vgg16_netvlad`: one run trains RadarLoc and the VGG-16/NetVLAD baseline on
/// the same data and writes both rows in every table; a resume to more RadarLoc epochs
/// does not retrain the finished baseline.
#[test]
fn train_radar_trains_the_vgg_baseline_beside_radarloc_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tiny_world(tmp.path(), vec![Preset::Sejong]);
    // The baseline's file: a tiny VGG with its own data settings, which the run replaces.
    let vgg_file = tmp.path().join("vgg.toml");
    std::fs::write(
        &vgg_file,
        "network = \"vgg16-netvlad\"\nmax_train_readings = 3\n\
         [vgg]\nchannels = [4, 8, 8, 16, 16]\nclusters = 8\noutput_dim = 16\n\
         [input]\nwidth = 48\nheight = 16\n[train]\nepochs = 1\nseed = 99\n\
         [train.sampler]\nbatch_size = 8\nbatch_size_limit = 8\n",
    )
    .unwrap();
    let mut cfg = tiny_config();
    cfg.train.epochs = 1;
    cfg.baseline.vgg16_netvlad = Some(vgg_file.clone());
    let run_dir = tmp.path().join("run");
    let req = TrainRadarRequest {
        config: cfg.clone(),
        data_root: Some(data.clone()),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(run_dir.clone()),
        resume: None,
        with_runs: Vec::new(),
        unseen_root: None,
        validation_only: false,
    };
    let report = run(&req).unwrap();
    let bdir = run_dir.join("vgg16-netvlad");
    for f in [
        "config.toml",
        "metrics.jsonl",
        "checkpoint.safetensors",
        "weights.safetensors",
    ] {
        assert!(bdir.join(f).is_file(), "baseline {f} missing");
    }
    let b = report.baseline.as_ref().unwrap();
    assert_eq!((b.epochs, report.epochs), (1, 1));
    assert!(b.final_train_loss.unwrap().is_finite());
    // The baseline was trained on the run's data and seed, not its file's.
    let bcfg: TrainRadarConfig = load_toml_or_default(Some(&bdir.join("config.toml"))).unwrap();
    assert_eq!(bcfg.network, RadarModelKind::Vgg16Netvlad);
    assert_eq!(
        (bcfg.max_train_readings, bcfg.train.seed),
        (0, cfg.train.seed)
    );
    assert_eq!(bcfg.input.width, 48);
    let brecs = lines(&bdir.join("metrics.jsonl"));
    assert_eq!(brecs.len(), 1);
    assert_eq!(
        brecs[0].train.elements,
        lines(&run_dir.join("metrics.jsonl"))[0].train.elements,
        "both models see the same training readings"
    );
    let rows = |r: &radarloc_experiments::train_radar::TrainRadarReport, m: &str| {
        r.sets
            .iter()
            .flat_map(|s| s.methods.iter().filter(move |x| x.method == m))
            .map(|x| x.result.clone())
            .collect::<Vec<_>>()
    };
    for s in &report.sets {
        assert_table_rows_with_baseline(s);
    }
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(
        md.contains("| VGG-16/NetVLAD |") && md.contains("| RadarLoc |"),
        "{md}"
    );

    // Resume with one more RadarLoc epoch: the baseline is restored, not retrained.
    let mut cfg2 = cfg.clone();
    cfg2.train.epochs = 2;
    let resumed = run(&TrainRadarRequest {
        config: cfg2,
        resume: Some(run_dir.clone()),
        run_dir: None,
        ..req.clone()
    })
    .unwrap();
    assert_eq!(resumed.epochs, 2);
    let b2 = resumed.baseline.as_ref().unwrap();
    assert_eq!(b2.epochs, 1);
    assert_eq!(b2.final_train_loss, None, "the baseline was retrained");
    assert_eq!(lines(&bdir.join("metrics.jsonl")), brecs);
    assert_eq!(
        rows(&resumed, "VGG-16/NetVLAD"),
        rows(&report, "VGG-16/NetVLAD")
    );
    assert_eq!(lines(&run_dir.join("metrics.jsonl")).len(), 2);
}

#[test]
fn model_kind_names_round_trip() {
    for k in RadarModelKind::ALL {
        assert_eq!(RadarModelKind::parse(k.name()).unwrap(), k);
    }
    let e = RadarModelKind::parse("resnet").unwrap_err().to_string();
    assert!(e.contains("resnet") && e.contains("vgg16-netvlad"), "{e}");
    // The config spelling is the command-line one.
    let c: TrainRadarConfig = toml::from_str("network = \"vgg16-netvlad\"").unwrap();
    assert_eq!(c.network, RadarModelKind::Vgg16Netvlad);
}

#[test]
fn missing_data_root_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let req = TrainRadarRequest {
        config: tiny_config(),
        data_root: Some(tmp.path().join("nowhere")),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(tmp.path().join("run")),
        resume: None,
        with_runs: Vec::new(),
        unseen_root: None,
        validation_only: false,
    };
    let err = run(&req).unwrap_err().to_string();
    assert!(err.contains("nowhere") && err.contains("MulRan"), "{err}");
}

/// `run_seeds`: one run per seed in `seed-<s>/`, a summary whose cells hold each seed's
/// value, and a rerun that reuses the finished runs.
#[test]
fn seeds_train_one_run_each_and_summarise_every_cell() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tiny_world(tmp.path(), vec![Preset::Sejong]);
    let mut cfg = tiny_config();
    cfg.train.epochs = 1;
    let req = TrainRadarRequest {
        config: cfg,
        data_root: Some(data),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(tmp.path().join("seeds")),
        resume: None,
        with_runs: Vec::new(),
        unseen_root: None,
        validation_only: false,
    };
    let s = run_seeds(&req, &[3, 4]).unwrap();
    assert_eq!(s.seeds, vec![3, 4]);
    for seed in [3, 4] {
        let dir = tmp.path().join("seeds").join(format!("seed-{seed}"));
        let cfg: TrainRadarConfig = load_toml_or_default(Some(&dir.join("config.toml"))).unwrap();
        assert_eq!(cfg.train.seed, seed);
    }
    // Validation and every set's rows, each with one value per seed.
    assert!(s.cells.iter().any(|c| c.set == "validation"));
    assert!(s
        .cells
        .iter()
        .all(|c| c.at_5m.len() == 2 && c.at_10m.len() == 2));
    // The two seeds train different RadarLoc weights.
    let w = |seed: u64| {
        std::fs::read(
            tmp.path()
                .join("seeds")
                .join(format!("seed-{seed}"))
                .join("weights.safetensors"),
        )
        .unwrap()
    };
    assert_ne!(w(3), w(4));
    let md = std::fs::read_to_string(tmp.path().join("seeds").join("summary.md")).unwrap();
    assert!(md.contains("±") && md.contains("RadarLoc"), "{md}");
    // A rerun reuses the finished runs and writes the same summary.
    let again = run_seeds(&req, &[3, 4]).unwrap();
    assert_eq!(again.cells, s.cells);
}
