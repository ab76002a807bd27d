//! The synthetic data at `tiny` scale, read back with the project's own readers:
//! round trip of poses, timestamps and files for every preset (via `radarloc-datasets` and
//! `radarloc-polar`), the deliberate quirks, the test-region split, and the realism of the
//! downsampled radar images against the real fixtures' statistics.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use radarloc_datasets::{
    read_ouster_bin, read_velodyne_planar_bin, MulranSequence, RobotCarTraversal, SelectionConfig,
    Sensor, TestRegions,
};
use radarloc_polar::{decode_scan_file, downsample_scan, DecodeConfig, NETWORK_SIZE};
use radarloc_sim::{
    plan_sequence, pose_rows, presets, Manifest, Preset, Scale, Sensors, SynthConfig,
};

const SEED: u64 = 11;

fn config() -> SynthConfig {
    SynthConfig {
        presets: Preset::ALL.to_vec(),
        scale: Scale::Tiny,
        seed: SEED,
        sensors: Sensors::parse("all").unwrap(),
        ..SynthConfig::default()
    }
}

static DATA: OnceLock<(tempfile::TempDir, Manifest)> = OnceLock::new();

extern "C" {
    /// The C library's `atexit` (std links it on every target this project builds for).
    fn atexit(callback: extern "C" fn()) -> i32;
}

/// Removes the shared dataset when the test process exits: statics are never dropped, so
/// without this every run of this file left its ≈ 1 GB temp dir behind.
extern "C" fn remove_dataset() {
    if let Some((dir, _)) = DATA.get() {
        let _ = std::fs::remove_dir_all(dir.path());
    }
}

/// One tiny dataset with every sensor, generated once for all tests of this file and
/// removed at process exit.
fn dataset() -> &'static (tempfile::TempDir, Manifest) {
    DATA.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        // SAFETY: `remove_dataset` is a plain `extern "C" fn()` that only reads the
        // initialised static; registering it has no other precondition.
        assert_eq!(unsafe { atexit(remove_dataset) }, 0, "atexit failed");
        let m = radarloc_sim::generate(&config(), dir.path(), &radarloc_sim::NoProgress).unwrap();
        (dir, m)
    })
}

/// The OpenCV statistics of the real scans (fixture folder, see `radarloc-fixtures`).
const GOLDEN: &str = "opencv/golden.json";

#[test]
fn fixtures_present() {
    radarloc_fixtures::assert_present(&[GOLDEN]);
}

#[test]
fn manifest_lists_every_sequence_and_reads_back() {
    let (dir, m) = dataset();
    assert_eq!(Manifest::read(dir.path()).unwrap().as_ref(), Some(m));
    let names: Vec<&str> = m.sequences.iter().map(|s| s.name.as_str()).collect();
    for p in Preset::ALL {
        for s in p.sequences() {
            assert!(names.contains(&s), "{s} missing");
            assert!(dir.path().join(s).is_dir());
        }
    }
    assert!(m.satisfies(&config()));
    assert!(!m.satisfies(&SynthConfig {
        seed: SEED + 1,
        ..config()
    }));
    // A foreign, non-empty folder is refused.
    let other = tempfile::tempdir().unwrap();
    std::fs::write(other.path().join("notes.txt"), "mine").unwrap();
    let err = radarloc_sim::generate(&config(), other.path(), &radarloc_sim::NoProgress)
        .unwrap_err()
        .to_string();
    assert!(err.contains("synth.json"), "{err}");
}

#[test]
fn mulran_sequences_round_trip_through_the_readers() {
    let (dir, m) = dataset();
    let cfg = config();
    for preset in [Preset::Sejong, Preset::Kaist, Preset::Riverside] {
        let scene = presets::build_scene(presets::spec(preset), Scale::Tiny, SEED);
        for day in 0..2 {
            let plan = plan_sequence(&scene, day, &cfg);
            let entry = m.sequences.iter().find(|s| s.name == plan.name).unwrap();
            let seq = MulranSequence::open(&dir.path().join(&plan.name)).unwrap();
            // Poses: every row, to the written precision.
            let rows = pose_rows(&plan, &scene.spec);
            let poses = seq.poses().unwrap();
            assert_eq!(poses.len(), rows.len());
            assert_eq!(poses.len(), entry.poses);
            for (p, r) in poses.iter().zip(&rows) {
                assert_eq!(p.t.0, r.t_ns);
                assert!((p.x - r.easting).abs() < 1e-5 && (p.y - r.northing).abs() < 1e-5);
                assert!((p.z - r.altitude).abs() < 1e-5);
                let m = p.matrix.unwrap();
                assert!((m[1][0].atan2(m[0][0]) - r.yaw).abs() < 1e-6);
            }
            // Radar: file names are the end of the sweep (last azimuth), in ns.
            let radar = seq.radar_scans().unwrap();
            assert_eq!(radar.len(), plan.radar_starts.len());
            assert_eq!(radar.len(), entry.radar_scans);
            for (f, &start) in radar.iter().zip(&plan.radar_starts) {
                assert_eq!(f.t.0, start + 399 * 250_000_000 / 400);
            }
            // The raw polar image and its Oxford form decode to the same data, and the
            // Oxford form carries the per-azimuth metadata.
            let first = &radar[radar.len() / 2];
            let raw = decode_scan_file(&first.path, None, &DecodeConfig::default()).unwrap();
            let oxf_path = dir
                .path()
                .join(&plan.name)
                .join("polar_oxford_form")
                .join(first.path.file_name().unwrap());
            let oxf = decode_scan_file(&oxf_path, None, &DecodeConfig::default()).unwrap();
            assert_eq!(raw.image, oxf.image);
            assert_eq!((raw.image.range_bins(), raw.image.azimuths()), (3360, 400));
            let meta = oxf.meta.unwrap();
            assert_eq!(meta.timestamps.last().copied(), Some(first.t.0));
            assert_eq!(meta.encoders.first().copied(), Some(7));
            assert_eq!(meta.encoders.last().copied(), Some(5593));
            // LiDAR: one empty scan, the others complete-ish Ouster clouds.
            let lidar = seq.lidar_scans().unwrap();
            assert_eq!(lidar.len(), plan.lidar_starts.len());
            assert_eq!(lidar.iter().filter(|f| f.bytes == 0).count(), 1);
            let full = lidar.iter().find(|f| f.bytes > 0).unwrap();
            let pts = read_ouster_bin(&full.path).unwrap();
            assert_eq!(pts.len() as u64 * 16, full.bytes);
            assert!(
                pts.len() > 20_000 && pts.len() <= 65_536,
                "{} points",
                pts.len()
            );
            assert!(pts.iter().all(|p| p.iter().all(|v| v.is_finite())));
            assert!(pts
                .iter()
                .all(|p| (p[0].hypot(p[1])) <= 121.0 && p[2] > -1.9));
            // The quirks: a pose gap (readings with no pose within 1 s), a stand-still
            // (readings closer than 0.1 m) and the empty scan.
            let sel = seq
                .select(Sensor::Radar, &SelectionConfig::default())
                .unwrap();
            assert!(sel.counts.rejected_time >= 1, "{:?}", sel.counts);
            assert!(sel.counts.dropped_displacement >= 3, "{:?}", sel.counts);
            let sel = seq
                .select(Sensor::Lidar, &SelectionConfig::default())
                .unwrap();
            assert_eq!(sel.counts.empty, 1, "{:?}", sel.counts);
        }
    }
}

#[test]
fn robotcar_traversals_round_trip_through_the_readers() {
    let (dir, m) = dataset();
    let cfg = config();
    let scene = presets::build_scene(presets::spec(Preset::Robotcar), Scale::Tiny, SEED);
    for day in 0..2 {
        let plan = plan_sequence(&scene, day, &cfg);
        let entry = m.sequences.iter().find(|s| s.name == plan.name).unwrap();
        let tr = RobotCarTraversal::open(&dir.path().join(&plan.name)).unwrap();
        let rows = pose_rows(&plan, &scene.spec);
        let poses = tr.ins_poses().unwrap();
        assert_eq!(poses.len(), rows.len());
        for (p, r) in poses.iter().zip(&rows) {
            assert_eq!(p.t.0, r.t_ns / 1000);
            // RobotCar poses are (northing, easting).
            assert!((p.x - r.northing).abs() < 1e-5 && (p.y - r.easting).abs() < 1e-5);
        }
        let stamps = tr.radar_timestamps().unwrap();
        let scans = tr.radar_scans().unwrap();
        assert_eq!(stamps.len(), entry.radar_scans);
        assert_eq!(scans.len(), plan.radar_starts.len());
        for ((s, f), &start) in stamps.iter().zip(&scans).zip(&plan.radar_starts) {
            assert_eq!(s.t.0, start / 1000);
            assert_eq!(f.t.0, start / 1000);
            assert_eq!(s.chunk, 1);
        }
        // File name = first azimuth's timestamp (µs), encoders 13 … 5599.
        let f = &scans[scans.len() / 2];
        let scan = decode_scan_file(&f.path, None, &DecodeConfig::default()).unwrap();
        assert_eq!(
            (scan.image.range_bins(), scan.image.azimuths()),
            (3768, 400)
        );
        let meta = scan.meta.unwrap();
        assert_eq!(meta.timestamps.first().copied(), Some(f.t.0));
        assert_eq!(meta.encoders.first().copied(), Some(13));
        assert_eq!(meta.encoders.last().copied(), Some(5599));
        // Velodyne: planar floats.
        let lidar = tr.lidar_scans().unwrap();
        assert_eq!(lidar.len(), plan.lidar_starts.len());
        let full = lidar.iter().find(|f| f.bytes > 0).unwrap();
        let pts = read_velodyne_planar_bin(&full.path).unwrap();
        assert!(pts.len() > 10_000, "{} points", pts.len());
        assert!(pts.iter().all(|p| p[2] > -2.1 && p[0].hypot(p[1]) <= 101.0));
        let sel = tr
            .select(Sensor::Radar, &SelectionConfig::default())
            .unwrap();
        assert!(sel.counts.rejected_time >= 1, "{:?}", sel.counts);
        assert!(sel.counts.dropped_displacement >= 3, "{:?}", sel.counts);
    }
}

fn kept_positions(sel: &radarloc_datasets::Selection) -> Vec<(f64, f64)> {
    sel.kept.iter().map(|r| (r.x, r.y)).collect()
}

#[test]
fn tiny_sejong_and_robotcar_cross_a_published_test_region() {
    let (dir, _) = dataset();
    let seq = MulranSequence::open(&dir.path().join("Sejong01")).unwrap();
    let sel = seq
        .select(Sensor::Radar, &SelectionConfig::default())
        .unwrap();
    let regions = TestRegions::sejong();
    let pos = kept_positions(&sel);
    let inside = pos
        .iter()
        .filter(|(x, y)| regions.regions.iter().any(|c| c.contains(*x, *y)))
        .count();
    assert!(
        inside > 0 && inside < pos.len(),
        "{inside} of {} inside",
        pos.len()
    );
    let tr = RobotCarTraversal::open(&dir.path().join(Preset::Robotcar.sequences()[0])).unwrap();
    let sel = tr
        .select(Sensor::Radar, &SelectionConfig::default())
        .unwrap();
    let regions = TestRegions::robotcar();
    let pos = kept_positions(&sel);
    let inside = pos
        .iter()
        .filter(|(x, y)| regions.regions.iter().any(|c| c.contains(*x, *y)))
        .count();
    assert!(
        inside > 0 && inside < pos.len(),
        "{inside} of {} inside",
        pos.len()
    );
}

/// Mean and standard deviation of pixel/255 of the 384 × 128 downsampled scans.
fn downsampled_stats(files: &[PathBuf]) -> (f64, f64) {
    let (mut s, mut q, mut n) = (0.0, 0.0, 0usize);
    for f in files {
        let scan = decode_scan_file(f, None, &DecodeConfig::default()).unwrap();
        let small = downsample_scan(&scan.image, NETWORK_SIZE).unwrap();
        for &v in small.data() {
            let v = v as f64 / 255.0;
            s += v;
            q += v * v;
            n += 1;
        }
    }
    let mean = s / n as f64;
    (mean, (q / n as f64 - mean * mean).sqrt())
}

fn every_fifth(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files.into_iter().step_by(5).collect()
}

fn golden(golden_json: &Path, name: &str) -> (f64, f64) {
    let text = std::fs::read_to_string(golden_json).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let img = &v["images"][name];
    (
        img["mean01"].as_f64().unwrap(),
        img["std01"].as_f64().unwrap(),
    )
}

#[test]
fn downsampled_radar_statistics_are_within_30_percent_of_the_real_scans() {
    let (dir, _) = dataset();
    // The real MulRan figures (KAIST03 fixture, rounded), replaced by golden.json's exact
    // ones when the fixtures are present, which also add the RobotCar scan.
    let mut mulran = (0.041, 0.045);
    let mut robotcar = None;
    if let Some(json) = radarloc_fixtures::require(GOLDEN) {
        mulran = golden(&json, "mulran_1567410201812840928_384x128.png");
        robotcar = Some(golden(&json, "robotcar_1547131046353776_384x128.png"));
    }
    let within = |got: (f64, f64), want: (f64, f64), what: &str| {
        eprintln!(
            "{what}: mean {:.4} std {:.4} (real {:.4} / {:.4})",
            got.0, got.1, want.0, want.1
        );
        assert!(
            (got.0 / want.0 - 1.0).abs() <= 0.3,
            "{what}: mean {} vs {}",
            got.0,
            want.0
        );
        assert!(
            (got.1 / want.1 - 1.0).abs() <= 0.3,
            "{what}: std {} vs {}",
            got.1,
            want.1
        );
    };
    for seq in ["Sejong01", "KAIST02", "Riverside01"] {
        let files = every_fifth(&dir.path().join(seq).join("polar"));
        within(downsampled_stats(&files), mulran, seq);
    }
    if let Some(want) = robotcar {
        let name = Preset::Robotcar.sequences()[1];
        let files = every_fifth(&dir.path().join(name).join("radar"));
        within(downsampled_stats(&files), want, name);
    }
}
