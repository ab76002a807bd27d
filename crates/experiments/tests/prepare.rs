//! `prepare` on small MulRan and RobotCar trees written in the real formats.

use std::path::Path;

use radarloc_datasets::{DatasetKind, EvalSetConfig, Sensor, TrainingTuples, TupleConfig};
use radarloc_experiments::config::load_toml_or_default;
use radarloc_experiments::prepare::{
    eval_set_path, load_eval_sets, prepare, train_tuples_path, PrepareConfig,
};

mod common;

use common::{write_mulran_poses, SEJONG_C, T0_NS};

fn write_png(path: &Path, width: u32, height: u32, f: impl Fn(u32, u32) -> u8) {
    let img = image::GrayImage::from_fn(width, height, |x, y| image::Luma([f(x, y)]));
    img.save(path).unwrap();
}

/// A MulRan sequence: one scan per second along +x from `x0`, `step` metres apart, poses at
/// 10 Hz; scan k has a bright ring at range row 100 + 10·k.
fn write_mulran(dir: &Path, x0: f64, y0: f64, step: f64, scans: usize) {
    write_mulran_poses(dir, x0, y0, step, scans);
    for k in 0..scans {
        let t = T0_NS + k as i64 * 1_000_000_000;
        let ring = 100 + 10 * k as u32;
        write_png(&dir.join(format!("polar/{t}.png")), 400, 3360, |_, r| {
            if r.abs_diff(ring) < 4 {
                200
            } else {
                10
            }
        });
    }
}

#[test]
fn mulran_prepare_writes_images_tuples_and_eval_sets() {
    let root = tempfile::tempdir().unwrap();
    let root = root.path();
    // Sejong: 24 scans 50 m apart crossing the region boundary (x from c−800 to c+350).
    for (name, dy) in [("Sejong01", 0.0), ("Sejong02", 1.0)] {
        write_mulran(
            &root.join(name),
            SEJONG_C.0 - 800.0,
            SEJONG_C.1 + dy,
            50.0,
            24,
        );
    }
    // KAIST: no test regions, evaluated whole; query offset by 3 m.
    write_mulran(&root.join("KAIST01"), 355_000.0, 4_030_000.0, 4.0, 6);
    write_mulran(&root.join("KAIST02"), 355_000.0, 4_030_003.0, 4.0, 6);

    let config = PrepareConfig::default();
    let summary = prepare(root, DatasetKind::Mulran, &config, None).unwrap();

    // Readings inside the circle: x − c in (−500, 350] → k = 7..=23 (x = c−450 .. c+350).
    let sejong = summary
        .sequences
        .iter()
        .find(|s| s.name == "Sejong01")
        .unwrap();
    assert_eq!(sejong.counts.kept, 24);
    assert!(sejong.has_test_regions);
    assert_eq!((sejong.train_readings, sejong.test_readings), (7, 17));
    assert_eq!(sejong.images_written, 24);
    let kaist = summary
        .sequences
        .iter()
        .find(|s| s.name == "KAIST01")
        .unwrap();
    assert!(!kaist.has_test_regions);
    assert_eq!(kaist.test_readings, 6);

    // Downsampled images: 384 × 128 and 120 × 40, ring moved to row ≈ (100 + 10k)·128/3360.
    let t5 = T0_NS + 5_000_000_000;
    let big = image::open(root.join(format!("Sejong01/polar_384_128/{t5}.png")))
        .unwrap()
        .to_luma8();
    assert_eq!(big.dimensions(), (384, 128));
    // Rows 146..=153 all fall in output row floor(150 / 26.25) = 5.
    let ring_row = (150.0f64 * 128.0 / 3360.0).floor() as u32;
    assert!(
        big.get_pixel(10, ring_row)[0] > 40,
        "ring not found at row {ring_row}"
    );
    assert!(big.get_pixel(10, ring_row + 10)[0] <= 11);
    let small = image::open(root.join(format!("Sejong01/polar_120_40/{t5}.png")))
        .unwrap()
        .to_luma8();
    assert_eq!(small.dimensions(), (120, 40));

    // Training tuples: the 2 × 7 readings outside the region; 50 m apart, so the only
    // positive of each is the other traversal's reading 1 m away.
    let tuples = TrainingTuples::load(
        &train_tuples_path(root, DatasetKind::Mulran, Sensor::Radar),
        &TupleConfig::default(),
    )
    .unwrap();
    assert_eq!(tuples.len(), 14);
    assert!(tuples.tuples.iter().all(|t| t.positives.len() == 1));

    // Evaluation sets: sejong (test parts) and kaist (whole); riverside absent → note.
    let sets = load_eval_sets(
        root,
        DatasetKind::Mulran,
        Sensor::Radar,
        &EvalSetConfig::default(),
    )
    .unwrap();
    let names: Vec<&str> = sets.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["kaist", "sejong"]);
    assert_eq!((sets[1].map.len(), sets[1].query.len()), (17, 17));
    assert_eq!((sets[0].map.len(), sets[0].query.len()), (6, 6));
    assert!(summary.notes.iter().any(|n| n.contains("riverside")));

    // Second run: everything up to date, same outputs.
    let again = prepare(root, DatasetKind::Mulran, &config, None).unwrap();
    let sejong = again
        .sequences
        .iter()
        .find(|s| s.name == "Sejong01")
        .unwrap();
    assert_eq!((sejong.images_written, sejong.images_up_to_date), (0, 24));
    assert!(eval_set_path(root, DatasetKind::Mulran, Sensor::Radar, "sejong").is_file());
}

#[test]
fn prepare_reports_bad_input_with_the_file() {
    let root = tempfile::tempdir().unwrap();
    let seq = root.path().join("KAIST01");
    write_mulran(&seq, 355_000.0, 4_030_000.0, 4.0, 3);
    // A scan of the wrong size is named in the error.
    let bad = seq.join("polar/1566000000500000000.png");
    write_png(&bad, 400, 3000, |_, _| 0);
    let err = prepare(
        root.path(),
        DatasetKind::Mulran,
        &PrepareConfig::default(),
        None,
    )
    .unwrap_err();
    assert!(err.to_string().contains("1566000000500000000.png"), "{err}");
}

#[test]
fn missing_eval_sets_say_to_run_prepare() {
    let root = tempfile::tempdir().unwrap();
    let err = load_eval_sets(
        root.path(),
        DatasetKind::Mulran,
        Sensor::Radar,
        &EvalSetConfig::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("cargo xtask prepare"), "{err}");
}

#[test]
fn shipped_prepare_config_is_the_paper_default() {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/prepare.toml"
    ));
    let config: PrepareConfig = load_toml_or_default(Some(path)).unwrap();
    assert_eq!(config, PrepareConfig::default());
    let bad = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(bad.path(), "[tuples]\npositive_radius = 5.0\n").unwrap();
    let err = load_toml_or_default::<PrepareConfig>(Some(bad.path())).unwrap_err();
    assert!(err.to_string().contains("positive_radius"), "{err}");
}

/// A RobotCar traversal: one scan per second moving north from `n0`, INS at 50 Hz; the
/// scan `short` has only 399 azimuths.
fn write_robotcar(dir: &Path, n0: f64, e0: f64, step: f64, scans: usize, short: Option<usize>) {
    std::fs::create_dir_all(dir.join("radar")).unwrap();
    std::fs::create_dir_all(dir.join("gps")).unwrap();
    let t0: i64 = 1_547_131_046_353_776;
    let mut ins = String::from(
        "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,\
         velocity_north,velocity_east,velocity_down,roll,pitch,yaw\n",
    );
    for i in 0..scans * 50 {
        let t = t0 + i as i64 * 20_000;
        let n = n0 + step * i as f64 / 50.0;
        ins += &format!(
            "{t},INS_SOLUTION_GOOD,51.7,-1.26,100.0,{n:.6},{e0:.6},-100.0,30U,0,0,0,0,0,0\n"
        );
    }
    std::fs::write(dir.join("gps/ins.csv"), ins).unwrap();
    let mut stamps = String::new();
    for k in 0..scans {
        let t = t0 + k as i64 * 1_000_000;
        stamps += &format!("{t} 1\n");
        let rows = if short == Some(k) { 399 } else { 400 };
        let img = image::GrayImage::from_fn(11 + 3768, rows, |c, a| {
            let ts = (t + a as i64 * 625).to_le_bytes();
            let enc = (13 + 14 * a as u16).to_le_bytes();
            image::Luma([match c {
                0..=7 => ts[c as usize],
                8 | 9 => enc[c as usize - 8],
                10 => 255,
                _ => ((c - 11) % 256) as u8 / 4,
            }])
        });
        img.save(dir.join(format!("radar/{t}.png"))).unwrap();
    }
    std::fs::write(dir.join("radar.timestamps"), stamps).unwrap();
}

#[test]
fn robotcar_prepare_pads_short_scans_and_splits_by_published_regions() {
    let root = tempfile::tempdir().unwrap();
    let root = root.path();
    // Region 1 of RobotCar: (5735712.768124, 620084.402381), r = 200; 8 scans 60 m apart
    // from 300 m south of the centre: northing offsets −300, −240, …, +120 → 6 inside (from −180).
    let (n, e) = (5_735_712.768124 - 300.0, 620_084.402381);
    write_robotcar(
        &root.join("2019-01-15-13-06-37-radar-oxford-10k"),
        n,
        e,
        60.0,
        8,
        Some(3),
    );
    write_robotcar(
        &root.join("2019-01-18-14-14-42-radar-oxford-10k"),
        n,
        e + 2.0,
        60.0,
        8,
        None,
    );
    let summary = prepare(root, DatasetKind::RobotCar, &PrepareConfig::default(), None).unwrap();
    for s in &summary.sequences {
        assert_eq!(
            (s.counts.kept, s.train_readings, s.test_readings),
            (8, 2, 6),
            "{s:?}"
        );
        assert_eq!(s.images_written, 8);
    }
    let sets = load_eval_sets(
        root,
        DatasetKind::RobotCar,
        Sensor::Radar,
        &EvalSetConfig::default(),
    )
    .unwrap();
    assert_eq!(sets.len(), 1);
    assert_eq!(
        (
            sets[0].name.as_str(),
            sets[0].map.len(),
            sets[0].query.len()
        ),
        ("robotcar", 6, 6)
    );
    let train = TrainingTuples::load(
        &train_tuples_path(root, DatasetKind::RobotCar, Sensor::Radar),
        &TupleConfig::default(),
    )
    .unwrap();
    assert_eq!(train.len(), 4);

    // With the reject policy the 399-azimuth scan is an error naming it.
    let mut strict = PrepareConfig::default();
    strict.dataset.robotcar.short_scan = radarloc_datasets::ShortScanPolicy::Reject;
    let err = prepare(root, DatasetKind::RobotCar, &strict, None).unwrap_err();
    assert!(
        err.to_string()
            .contains(&format!("{}.png", 1_547_131_046_353_776i64 + 3_000_000)),
        "{err}"
    );
}

/// Ouster scans (LiDAR only) of a MulRan sequence: `scans` scans 0.5 s apart along +x from
/// `x0`, `step` metres apart, each a small cloud; poses at 10 Hz as in `write_mulran`.
fn write_ouster(dir: &Path, x0: f64, y0: f64, step: f64, scans: usize) {
    std::fs::create_dir_all(dir.join("Ouster")).unwrap();
    let t0: i64 = 1_566_000_000_000_000_000;
    let mut poses = String::new();
    for i in 0..scans * 5 {
        let t = t0 + i as i64 * 100_000_000;
        let x = x0 + step * i as f64 / 5.0;
        poses += &format!("{t},1,0,0,{x:.4},0,1,0,{y0:.4},0,0,1,0\n");
    }
    std::fs::write(dir.join("global_pose.csv"), poses).unwrap();
    for k in 0..scans {
        let t = t0 + k as i64 * 500_000_000;
        let bytes: Vec<u8> = [[5.0f32, 1.0, 0.5, 9.0], [3.0, -2.0, 1.5, 7.0]]
            .iter()
            .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
            .collect();
        std::fs::write(dir.join(format!("Ouster/{t}.bin")), bytes).unwrap();
    }
}

#[test]
fn mulran_prepare_lidar_writes_tuples_and_eval_sets() {
    let root = tempfile::tempdir().unwrap();
    let root = root.path();
    // Sejong: 48 LiDAR scans 25 m apart from c − 810: x − c = −810 + 25 k, inside the 500 m
    // circle for k = 13..=47.
    for (name, dy) in [("Sejong01", 0.0), ("Sejong02", 1.0)] {
        write_ouster(
            &root.join(name),
            SEJONG_C.0 - 810.0,
            SEJONG_C.1 + dy,
            25.0,
            48,
        );
    }
    // A broken (empty) scan is skipped with a warning, as MulRan has some.
    let t_empty = 1_566_000_000_000_000_000i64 + 3 * 500_000_000 + 250_000_000;
    std::fs::write(root.join(format!("Sejong01/Ouster/{t_empty}.bin")), b"").unwrap();
    write_ouster(&root.join("Riverside01"), 355_000.0, 4_030_000.0, 4.0, 5);
    write_ouster(&root.join("Riverside02"), 355_000.0, 4_030_002.0, 4.0, 5);

    let summary = prepare(
        root,
        DatasetKind::Mulran,
        &PrepareConfig::default(),
        Some(&[Sensor::Lidar]),
    )
    .unwrap();
    let sejong = summary
        .sequences
        .iter()
        .find(|s| s.name == "Sejong01" && s.sensor == Sensor::Lidar)
        .unwrap();
    assert_eq!(sejong.counts.empty, 1);
    assert_eq!(sejong.counts.kept, 48);
    assert_eq!((sejong.train_readings, sejong.test_readings), (13, 35));
    assert_eq!(
        sejong.images_written, 0,
        "no image is derived from LiDAR scans"
    );
    // Nothing written for radar.
    assert!(!prepared_dir_exists(root, Sensor::Radar));

    let tuples = TrainingTuples::load(
        &train_tuples_path(root, DatasetKind::Mulran, Sensor::Lidar),
        &TupleConfig::default(),
    )
    .unwrap();
    assert_eq!(tuples.len(), 26);
    assert!(tuples
        .readings
        .iter()
        .all(|r| r.sensor == Sensor::Lidar && r.path.extension().is_some_and(|e| e == "bin")));
    let sets = load_eval_sets(
        root,
        DatasetKind::Mulran,
        Sensor::Lidar,
        &EvalSetConfig::default(),
    )
    .unwrap();
    let names: Vec<&str> = sets.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["riverside", "sejong"]);
    assert_eq!((sets[1].map.len(), sets[1].query.len()), (35, 35));
    assert_eq!((sets[0].map.len(), sets[0].query.len()), (5, 5));

    // A truncated scan (not a multiple of 16 bytes) is named in the error.
    let bad = root.join("Riverside02/Ouster/1566000000250000000.bin");
    std::fs::write(&bad, [0u8; 20]).unwrap();
    let err = prepare(
        root,
        DatasetKind::Mulran,
        &PrepareConfig::default(),
        Some(&[Sensor::Lidar]),
    )
    .unwrap_err();
    assert!(err.to_string().contains("1566000000250000000.bin"), "{err}");
}

fn prepared_dir_exists(root: &Path, sensor: Sensor) -> bool {
    radarloc_experiments::prepare::prepared_dir(root, DatasetKind::Mulran, sensor).exists()
}
