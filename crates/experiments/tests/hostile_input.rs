//! Hostile data roots through the commands' functions: a truncated scan, RobotCar scans
//! with blank or decreasing per-azimuth timestamps, an NCLT-layout LiDAR file, images of
//! sizes no layout has, and two `prepare` runs on one root. Each bad file is an error
//! naming it.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use radarloc_datasets::{DatasetConfig, DatasetKind, RobotCarPoseSource, Sensor};
use radarloc_experiments::list_readings::list_readings;
use radarloc_experiments::prepare::{prepare, prepared_dir, PrepareConfig, SUMMARY_FILE};
use radarloc_experiments::show_scan::{
    show_scan, CartesianConfig, DecodeConfig, ScanLayout, ShowScanOptions,
};
use radarloc_polar::write_gray_png_atomic;

mod common;
use common::{write_mulran, T0_NS};

const T0_US: i64 = 1_547_131_046_353_776;

/// A RobotCar traversal with `scans` scans 1 s apart (10 m north each), GPS fixes at
/// 10 Hz; `azimuth_time(k, a)` gives scan k's per-azimuth timestamps.
fn write_robotcar(dir: &Path, scans: usize, azimuth_time: impl Fn(usize, usize) -> i64) {
    std::fs::create_dir_all(dir.join("radar")).unwrap();
    std::fs::create_dir_all(dir.join("gps")).unwrap();
    let mut gps = String::from(radarloc_datasets::poses::GPS_HEADER);
    gps.push('\n');
    for i in 0..scans * 10 {
        let t = T0_US + i as i64 * 100_000;
        let n = 5_735_000.0 + i as f64;
        writeln!(
            gps,
            "{t:019},7,51.76,-1.26,65.0,0.7,0.6,0.9,{n:.3},620000.0,-65.0,30U"
        )
        .unwrap();
    }
    std::fs::write(dir.join("gps/gps.csv"), gps).unwrap();
    let mut stamps = String::new();
    let w = 11 + 3768;
    for k in 0..scans {
        let t = T0_US + k as i64 * 1_000_000;
        writeln!(stamps, "{t} 1").unwrap();
        let mut px = vec![0u8; 400 * w];
        for a in 0..400 {
            let row = &mut px[a * w..(a + 1) * w];
            row[0..8].copy_from_slice(&azimuth_time(k, a).to_le_bytes());
            row[8..10].copy_from_slice(&(13 + 14 * a as u16).to_le_bytes());
            row[10] = 255;
            row[11 + (a * 7) % 3768] = 200;
        }
        write_gray_png_atomic(&dir.join(format!("radar/{t}.png")), w, 400, &px).unwrap();
    }
    std::fs::write(dir.join("radar.timestamps"), stamps).unwrap();
}

fn good_time(k: usize, a: usize) -> i64 {
    T0_US + k as i64 * 1_000_000 + 625 * a as i64
}

fn gps_config() -> DatasetConfig {
    let mut c = DatasetConfig::default();
    c.robotcar.pose_source = RobotCarPoseSource::Gps;
    c
}

#[test]
fn list_readings_fails_on_a_truncated_scan_it_would_keep() {
    let root = tempfile::tempdir().unwrap();
    let files = write_mulran(
        &root.path().join("KAIST01"),
        355_000.0,
        4_030_000.0,
        10.0,
        3,
    );
    let report = list_readings(
        root.path(),
        DatasetKind::Mulran,
        None,
        None,
        &DatasetConfig::default(),
    )
    .unwrap();
    assert_eq!(report.sequences[0].counts.kept, 3);

    // The header still says 400 × 3360: only the pixel data is cut.
    let bytes = std::fs::read(&files[1]).unwrap();
    std::fs::write(&files[1], &bytes[..bytes.len() / 2]).unwrap();
    let err = list_readings(
        root.path(),
        DatasetKind::Mulran,
        None,
        None,
        &DatasetConfig::default(),
    )
    .unwrap_err();
    assert!(
        err.to_string().contains(&files[1].display().to_string()),
        "{err}"
    );
}

#[test]
fn robotcar_scans_with_zero_or_decreasing_azimuth_times_fail_everywhere() {
    for (what, bad_time) in [
        (
            "zero",
            Box::new(|_: usize, _: usize| 0i64) as Box<dyn Fn(usize, usize) -> i64>,
        ),
        (
            "decreasing",
            Box::new(|k: usize, a: usize| good_time(k, 399 - a)),
        ),
    ] {
        let root = tempfile::tempdir().unwrap();
        let trav = root.path().join("2019-01-15-13-06-37-radar-oxford-10k");
        write_robotcar(&trav, 4, |k, a| {
            if k == 2 {
                bad_time(k, a)
            } else {
                good_time(k, a)
            }
        });
        let bad = trav.join(format!("radar/{}.png", T0_US + 2_000_000));

        let err = list_readings(
            root.path(),
            DatasetKind::RobotCar,
            None,
            None,
            &gps_config(),
        )
        .unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains(&bad.display().to_string()), "{what}: {msg}");
        assert!(msg.contains("azimuth"), "{what}: {msg}");

        let config = PrepareConfig {
            dataset: gps_config(),
            ..PrepareConfig::default()
        };
        let err = prepare(root.path(), DatasetKind::RobotCar, &config, None).unwrap_err();
        assert!(
            err.to_string().contains(&bad.display().to_string()),
            "{what}: {err}"
        );

        let out = root.path().join("view.png");
        let err = show_scan(&show_options(bad.clone(), out.clone())).unwrap_err();
        assert!(
            err.to_string().contains(&bad.display().to_string()),
            "{what}: {err}"
        );
        assert!(!out.exists());
    }
}

fn show_options(file: PathBuf, out: PathBuf) -> ShowScanOptions {
    ShowScanOptions {
        file,
        out,
        cartesian: CartesianConfig {
            size_px: 32,
            ..CartesianConfig::default()
        },
        decode: DecodeConfig::default(),
        source_hint: ScanLayout::MulranPolar,
    }
}

#[test]
fn show_scan_accepts_only_the_layouts_and_the_two_downsampled_sizes() {
    let dir = tempfile::tempdir().unwrap();
    for (w, h, ok) in [
        (384, 128, true),
        (120, 40, true),
        (400, 3360, true),
        (399, 3360, false),
        (401, 3360, false),
        (3779, 401, false),
        (192, 64, false),
        (1000, 1000, false),
    ] {
        let file = dir.path().join(format!("{w}x{h}.png"));
        write_gray_png_atomic(&file, w, h, &vec![7u8; w * h]).unwrap();
        let out = dir.path().join(format!("{w}x{h}_view.png"));
        match show_scan(&show_options(file.clone(), out.clone())) {
            Ok(summary) => assert!(ok, "{w}×{h} drawn as {}", summary.layout),
            Err(err) => {
                assert!(!ok, "{w}×{h}: {err}");
                let msg = err.to_string();
                assert!(msg.contains(&format!("{w}×{h}")), "{msg}");
                assert!(msg.contains(&file.display().to_string()), "{msg}");
                assert!(!out.exists());
            }
        }
    }
}

#[test]
fn an_nclt_layout_lidar_file_fails_list_readings() {
    let root = tempfile::tempdir().unwrap();
    let seq = root.path().join("Sejong01");
    write_mulran(&seq, 355_000.0, 4_030_000.0, 10.0, 1);
    std::fs::create_dir_all(seq.join("Ouster")).unwrap();
    // 8-byte NCLT points (uint16 x, y, z, uint8 intensity, label); an even count.
    let nclt: Vec<u8> = (0..4096u32)
        .flat_map(|i| {
            let raw = |m: f64| (((m + 100.0) / 0.005) as u16).to_le_bytes();
            let (x, y, z) = (f64::from(i % 60) - 30.0, f64::from(i % 40) - 20.0, -1.0);
            [raw(x), raw(y), raw(z), [(i % 200) as u8, 0]].concat()
        })
        .collect();
    let bad = seq.join(format!("Ouster/{T0_NS}.bin"));
    std::fs::write(&bad, nclt).unwrap();
    let err = list_readings(
        root.path(),
        DatasetKind::Mulran,
        None,
        Some(Sensor::Lidar),
        &DatasetConfig::default(),
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains(&bad.display().to_string()) && msg.contains("1000 m"),
        "{msg}"
    );
}

/// `prepare` of a RobotCar root, its error as text (a thread's result).
fn run_prepare(root: &Path, config: &PrepareConfig) -> Result<(), String> {
    prepare(root, DatasetKind::RobotCar, config, None)
        .map(drop)
        .map_err(|e| e.to_string())
}

#[test]
fn a_second_prepare_waits_for_the_first() {
    let root = tempfile::tempdir().unwrap();
    let trav = root.path().join("2019-01-15-13-06-37-radar-oxford-10k");
    write_robotcar(&trav, 3, good_time);
    let config = PrepareConfig {
        dataset: gps_config(),
        ..PrepareConfig::default()
    };

    // Hold the lock as a running prepare would.
    let lock_path = root.path().join("prepared/.lock");
    std::fs::create_dir_all(lock_path.parent().unwrap()).unwrap();
    let held = std::fs::File::create(&lock_path).unwrap();
    held.lock().unwrap();
    let summary =
        prepared_dir(root.path(), DatasetKind::RobotCar, Sensor::Radar).join(SUMMARY_FILE);
    std::thread::scope(|s| {
        let second = s.spawn(|| run_prepare(root.path(), &config));
        std::thread::sleep(Duration::from_millis(1500));
        assert!(!second.is_finished(), "prepare did not wait for the lock");
        assert!(!summary.exists());
        held.unlock().unwrap();
        second.join().unwrap().unwrap();
    });
    assert!(summary.is_file());

    // Two at once on one root: both succeed and leave one consistent summary.
    std::fs::remove_file(&summary).unwrap();
    std::thread::scope(|s| {
        let a = s.spawn(|| run_prepare(root.path(), &config));
        let b = s.spawn(|| run_prepare(root.path(), &config));
        a.join().unwrap().unwrap();
        b.join().unwrap().unwrap();
    });
    let text = std::fs::read_to_string(&summary).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(json["dataset"], "robotcar");
}
