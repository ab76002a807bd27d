//! Conformance on the real fixture files (`real/` of the fixture folder, see
//! `radarloc-fixtures`): skipped with a message when they are absent, a failure when CI is
//! set, and `fixtures_present` fails either way.

use std::path::Path;

use radarloc_datasets::{
    read_ouster_bin, read_png_info, select_readings, MulranConfig, MulranRadarFolder,
    MulranSequence, RadarImageLayout, RobotCarConfig, RobotCarPoseSource, RobotCarTraversal,
    Sensor, TimeUnit, Timestamp, TimestampNs, TimestampUs,
};

const MULRAN: &str = "real/mulran/KAIST03";
const ROBOTCAR: &str = "real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial";
const KITTI: &str = "real/lidar/kitti00_000094.bin";

#[test]
fn fixtures_present() {
    radarloc_fixtures::assert_present(&[MULRAN, ROBOTCAR, KITTI]);
}

#[test]
fn mulran_scan_headers_match_both_layouts() -> anyhow::Result<()> {
    let Some(seq_dir) = radarloc_fixtures::require(MULRAN) else {
        return Ok(());
    };
    let raw = MulranSequence::open(&seq_dir)?;
    let scans = raw.radar_scans()?;
    assert_eq!(scans.len(), 1);
    assert_eq!(scans[0].t, TimestampNs(1_567_410_201_812_840_928));
    let info = read_png_info(&scans[0].path)?;
    assert_eq!(
        (info.rows, info.cols),
        RadarImageLayout::MulranPolar.shape()
    );
    assert_eq!((info.rows, info.cols), (3360, 400));

    let oxford = MulranSequence::open_with(
        &seq_dir,
        MulranConfig {
            radar_folder: MulranRadarFolder::PolarOxfordForm,
        },
    )?;
    let scans = oxford.radar_scans()?;
    let info = read_png_info(&scans[0].path)?;
    assert_eq!((info.rows, info.cols), (400, 3371));
    // Nanoseconds: the file name is a 2019-09-02 date (KAIST03).
    let secs = scans[0].t.as_secs_f64();
    assert!((1_567_000_000.0..1_568_000_000.0).contains(&secs), "{secs}");
    // The fixture has no global_pose.csv: the reader says so, naming the file.
    let err = raw.select(Sensor::Radar, &Default::default()).unwrap_err();
    assert!(err.to_string().contains("global_pose.csv"), "{err}");
    Ok(())
}

#[test]
fn robotcar_timestamps_scans_and_gps_rows() -> anyhow::Result<()> {
    let Some(dir) = radarloc_fixtures::require(ROBOTCAR) else {
        return Ok(());
    };
    let trav = RobotCarTraversal::open(&dir)?;
    let stamps = trav.radar_timestamps()?;
    assert_eq!(
        stamps.iter().map(|s| s.t).collect::<Vec<_>>(),
        vec![
            TimestampUs(1_547_131_046_353_776),
            TimestampUs(1_547_131_046_606_586),
            TimestampUs(1_547_131_046_858_560)
        ]
    );
    assert!(stamps.iter().all(|s| s.chunk == 1));
    let scans = trav.radar_scans()?;
    assert_eq!(scans.len(), 3);
    for s in &scans {
        assert_eq!(s.azimuths, Some(400));
        let info = read_png_info(&s.path)?;
        assert_eq!((info.rows, info.cols), (400, 3779));
    }
    // Microseconds: the same 2019-01-10 date as the traversal name; 4 Hz sweeps.
    let secs = scans[0].t.as_secs_f64();
    assert!((1_547_078_400.0..1_547_164_800.0).contains(&secs), "{secs}");
    let dt = scans[1].t.abs_diff(scans[0].t).as_secs_f64();
    assert!((0.2..0.3).contains(&dt), "{dt}");

    // gps.csv: 19-character zero-padded µs timestamps, parsed as integers.
    let first_line = std::fs::read_to_string(trav.gps_path())?
        .lines()
        .nth(1)
        .unwrap_or_default()
        .to_string();
    assert!(first_line.starts_with("0001547131010502681,"));
    let fixes = trav.gps_fixes()?;
    assert_eq!(fixes.len(), 2833);
    assert_eq!(fixes[0].t, TimestampUs(1_547_131_010_502_681));
    assert_eq!(
        (fixes[0].northing, fixes[0].easting),
        (5_736_000.133896, 619_890.113928)
    );
    assert_eq!(fixes[0].num_satellites, 7);
    assert!(fixes.windows(2).all(|w| w[0].t <= w[1].t));

    // No ins.csv in the fixture: the default pose source names the missing file.
    let err = trav.ins_poses().unwrap_err();
    assert!(err.to_string().contains("ins.csv"), "{err}");

    // With GPS poses every scan matches a fix well within 1 s.
    let by_gps = RobotCarTraversal::open_with(
        &dir,
        RobotCarConfig {
            pose_source: RobotCarPoseSource::Gps,
            ..Default::default()
        },
    )?;
    let poses = by_gps.poses()?;
    let sel = select_readings(Sensor::Radar, &dir, &scans, &poses, &Default::default())?;
    assert_eq!(sel.counts.rejected_time, 0);
    assert_eq!(sel.counts.files, 3);
    for r in &sel.kept {
        assert_eq!(r.timestamp.unit, TimeUnit::Microseconds);
        assert!(
            (r.timestamp.value - r.pose_timestamp.value).abs() <= 100_000,
            "{r:?}"
        );
        assert!((5_735_000.0..5_737_000.0).contains(&r.x), "{r:?}");
    }
    Ok(())
}

#[test]
fn kitti_bin_through_the_interleaved_reader() -> anyhow::Result<()> {
    let Some(path) = radarloc_fixtures::require(KITTI) else {
        return Ok(());
    };
    let points = read_ouster_bin(Path::new(&path))?;
    assert_eq!(points.len(), 121_618);
    // Velodyne HDL-64E: ranges up to ~120 m, intensities in [0, 1].
    let max_range = points
        .iter()
        .map(|p| p[0].hypot(p[1]))
        .fold(0.0f32, f32::max);
    assert!((50.0..130.0).contains(&max_range), "{max_range}");
    assert!(points.iter().all(|p| (0.0..=1.0).contains(&p[3])));
    Ok(())
}
