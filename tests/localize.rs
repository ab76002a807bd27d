//! Localisation end to end on a tiny synthetic world: a RadarLoc run trained for one epoch,
//! `build-map` of the map sequence's evaluation readings, `localize` of the query
//! sequence's, and the agreement with the run's own evaluation: the same top-1-within-5 m
//! fraction as its RadarLoc R@1 at 5 m. Then the library API, the approximate index, a
//! folder of raw scans, and maps that are corrupt or built with another run.

use std::path::Path;

use radarloc::experiments::config::ExperimentConfig;
use radarloc::experiments::localize::{localize, LocalizeRequest};
use radarloc::experiments::synth::{ensure_synthetic, Preset, Scale, Sensors, SynthConfig};
use radarloc::experiments::train_radar::{run, TrainRadarConfig, TrainRadarRequest};
use radarloc::retrieval::QueryRotation;
use radarloc::{AnnConfig, DatasetKind, Localizer, Map, MapIndex, MapSource};

fn tiny_config() -> anyhow::Result<TrainRadarConfig> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/radarloc-tiny.toml");
    Ok(TrainRadarConfig::from_toml(&path)?)
}

fn error_of(result: radarloc::Result<impl std::fmt::Debug>) -> String {
    match result {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => e.to_string(),
    }
}

fn copy_dir(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        if entry.path().is_file() {
            std::fs::copy(entry.path(), to.join(entry.file_name()))?;
        }
    }
    Ok(())
}

#[test]
fn localize_agrees_with_the_evaluation_and_bad_maps_fail_clearly() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let data = tmp.path().join("data");
    let synth = SynthConfig {
        presets: vec![Preset::Sejong],
        scale: Scale::Tiny,
        sensors: Sensors::parse("radar")?,
        ..SynthConfig::default()
    };
    ensure_synthetic(&synth, &data)?;
    let run_dir = tmp.path().join("run");
    let report = run(&TrainRadarRequest {
        config: tiny_config()?,
        data_root: Some(data.clone()),
        repo_root: tmp.path().to_path_buf(),
        run_dir: Some(run_dir.clone()),
        resume: None,
        with_runs: Vec::new(),
        unseen_root: None,
        validation_only: false,
    })?;
    let set = report
        .sets
        .iter()
        .find(|s| s.set == "sejong")
        .expect("the Sejong evaluation set");
    let radarloc = set
        .methods
        .iter()
        .find(|m| m.method == "RadarLoc" && m.rotation == QueryRotation::None)
        .expect("RadarLoc on the recorded queries");
    let r1_5m = radarloc.result.recall_at(5.0, 1).expect("R@1 at 5 m");
    let r1_10m = radarloc.result.recall_at(10.0, 1).expect("R@1 at 10 m");

    // build-map of the map sequence's evaluation readings, localize of the query's.
    let localizer = Localizer::from_run(&run_dir)?;
    let source = MapSource {
        within_test_regions: true,
        ..MapSource::new(&data, DatasetKind::Mulran, "Sejong01")
    };
    let map_dir = tmp.path().join("map");
    let map = Map::build(&localizer, &source, &map_dir)?;
    assert_eq!(map.len(), set.num_map);
    let out = tmp.path().join("loc/sejong02.csv");
    let request = LocalizeRequest {
        map: map_dir.clone(),
        run: run_dir.clone(),
        scans: data.join("Sejong02"),
        k: 5,
        out: out.clone(),
        within_test_regions: true,
        index: MapIndex::Exact,
    };
    let summary = localize(&request)?;
    let errors = summary
        .errors
        .clone()
        .expect("the query sequence has poses");
    eprintln!(
        "evaluation R@1: {r1_5m:.4} / {r1_10m:.4} of {:?} queries; localize: {:.4} / {:.4} of {}",
        radarloc.result.num_evaluated, errors.within_5m, errors.within_10m, errors.evaluated
    );
    assert_eq!(errors.evaluated, radarloc.result.num_evaluated);
    assert!(
        (errors.within_5m - r1_5m).abs() <= 0.005,
        "{errors:?} vs {r1_5m}"
    );
    assert!(
        (errors.within_10m - r1_10m).abs() <= 0.005,
        "{errors:?} vs {r1_10m}"
    );

    // The CSV: one row per scan and rank, with the query poses and errors.
    let text = std::fs::read_to_string(&out)?;
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("query_timestamp,rank,map_timestamp,map_x,map_y,distance,query_x,query_y,error_m")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), summary.scans * 5);
    assert!(rows.iter().all(|r| r.len() == 9));
    assert_eq!(rows[0][1], "1");
    assert_eq!(rows[4][1], "5");
    assert!(summary.plot.is_file());

    // The library API gives the command's ranking.
    let loaded = Map::load(&map_dir)?;
    let first_query = rows[0][0];
    let scan_file = data
        .join("Sejong02/polar")
        .join(format!("{first_query}.png"));
    let d = localizer.describe(&localizer.read_scan(&scan_file)?)?;
    let best = loaded.nearest(&d, 5)?;
    assert_eq!(best[0].pose.timestamp.to_string(), rows[0][2]);
    assert_eq!(best.len(), 5);

    // The approximate index on this small map ranks as exact search does.
    let ann = localize(&LocalizeRequest {
        out: tmp.path().join("loc/ann.csv"),
        index: MapIndex::Approximate(AnnConfig::default()),
        ..request.clone()
    })?;
    let ann_errors = ann.errors.expect("poses");
    assert!((ann_errors.within_5m - errors.within_5m).abs() <= 0.005);

    // A folder of raw scans: no poses, no error columns, the same top-1 for the same scan.
    let raw = localize(&LocalizeRequest {
        scans: data.join("Sejong02/polar"),
        out: tmp.path().join("loc/raw.csv"),
        within_test_regions: false,
        k: 1,
        ..request.clone()
    })?;
    assert!(raw.errors.is_none());
    let raw_text = std::fs::read_to_string(tmp.path().join("loc/raw.csv"))?;
    assert!(raw_text.starts_with("query_timestamp,rank,map_timestamp,map_x,map_y,distance\n"));
    let raw_row = raw_text
        .lines()
        .find(|l| l.starts_with(&format!("{first_query},")))
        .expect("the scan is in the raw folder");
    assert_eq!(raw_row.split(',').nth(2), Some(rows[0][2]));

    // Another run (same weights, other input settings) is refused, by the command and by
    // the library, naming the map's map.json.
    let other_run = tmp.path().join("other-run");
    copy_dir(&run_dir, &other_run)?;
    let cfg_path = other_run.join("config.toml");
    let mut cfg: TrainRadarConfig = toml::from_str(&std::fs::read_to_string(&cfg_path)?)?;
    cfg.input.canonical_phase = !cfg.input.canonical_phase;
    std::fs::write(&cfg_path, toml::to_string(&cfg)?)?;
    let e = error_of(localize(&LocalizeRequest {
        run: other_run.clone(),
        ..request.clone()
    }));
    assert!(e.contains("map.json") && e.contains("other-run"), "{e}");
    let other = Localizer::from_run(&other_run)?;
    let e = error_of(loaded.nearest(&other.describe(&other.read_scan(&scan_file)?)?, 1));
    assert!(e.contains("map.json") && e.contains("fingerprint"), "{e}");

    // Corrupt maps: every error names the file at fault.
    let broken =
        |name: &str, edit: &dyn Fn(&Path) -> anyhow::Result<()>| -> anyhow::Result<String> {
            let dir = tmp.path().join(name);
            copy_dir(&map_dir, &dir)?;
            edit(&dir)?;
            Ok(error_of(Map::load(&dir)))
        };
    let e = broken("no-poses", &|d| {
        Ok(std::fs::remove_file(d.join("poses.csv"))?)
    })?;
    assert!(e.contains("poses.csv"), "{e}");
    let e = broken("short-poses", &|d| {
        let text = std::fs::read_to_string(d.join("poses.csv"))?;
        let cut: Vec<&str> = text.lines().collect();
        Ok(std::fs::write(
            d.join("poses.csv"),
            cut[..cut.len() - 1].join("\n"),
        )?)
    })?;
    assert!(e.contains("poses.csv") && e.contains("entries"), "{e}");
    let e = broken("wrong-dim", &|d| {
        let n = map.len();
        let a = ndarray::Array2::<f32>::zeros((n, localizer.dim() - 1));
        Ok(ndarray_npy::write_npy(d.join("descriptors.npy"), &a)?)
    })?;
    assert!(e.contains("descriptors.npy") && e.contains("shape"), "{e}");
    let e = broken("truncated", &|d| {
        let bytes = std::fs::read(d.join("descriptors.npy"))?;
        Ok(std::fs::write(
            d.join("descriptors.npy"),
            &bytes[..bytes.len() / 2],
        )?)
    })?;
    assert!(e.contains("descriptors.npy"), "{e}");
    let e = broken("no-meta", &|d| {
        Ok(std::fs::remove_file(d.join("map.json"))?)
    })?;
    assert!(
        e.contains("map.json") && e.contains("not a map folder"),
        "{e}"
    );
    let e = broken("bad-meta", &|d| {
        Ok(std::fs::write(
            d.join("map.json"),
            "{\"format_version\": 1}",
        )?)
    })?;
    assert!(e.contains("map.json"), "{e}");

    // A map folder is never overwritten.
    let e = error_of(Map::build(&localizer, &source, &map_dir));
    assert!(e.contains("already holds a map"), "{e}");
    Ok(())
}
