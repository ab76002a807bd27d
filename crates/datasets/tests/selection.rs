//! Reading selection rules, in memory and on a tree.

use std::path::{Path, PathBuf};

use radarloc_datasets::{
    select_readings, DatasetError, Pose, ScanFile, SelectionConfig, Sensor, Timestamp, TimestampNs,
    TimestampUs,
};

fn pose<T: Timestamp>(t: i64, x: f64, y: f64) -> Pose<T> {
    Pose {
        t: T::from_raw(t),
        x,
        y,
        z: 0.0,
        yaw: None,
        matrix: None,
    }
}

fn scan<T: Timestamp>(t: i64, bytes: u64) -> ScanFile<T> {
    ScanFile {
        t: T::from_raw(t),
        path: PathBuf::from(format!("/seq/Ouster/{t}.bin")),
        bytes,
        azimuths: None,
    }
}

const S: i64 = 1_000_000_000; // one second in ns

#[test]
fn time_tolerance_is_one_second_inclusive_in_each_unit() -> anyhow::Result<()> {
    let seq = Path::new("/seq");
    let cfg = SelectionConfig::default();
    // ns: poses at 0 and 10 s, far apart in space so displacement drops nothing.
    let poses: Vec<Pose<TimestampNs>> = vec![pose(0, 0.0, 0.0), pose(10 * S, 100.0, 0.0)];
    let files = vec![
        scan(S, 16),
        scan(S + 1, 16),
        scan(9 * S - 1, 16),
        scan(9 * S, 16),
    ];
    let sel = select_readings(Sensor::Lidar, seq, &files, &poses, &cfg)?;
    assert_eq!(sel.counts.rejected_time, 2);
    assert_eq!(
        sel.kept
            .iter()
            .map(|r| r.timestamp.value)
            .collect::<Vec<_>>(),
        vec![S, 9 * S]
    );

    // µs: 1 s = 1_000_000 µs (the original loader's pitfall would accept 1000 s).
    let poses: Vec<Pose<TimestampUs>> = vec![pose(0, 0.0, 0.0)];
    let files = vec![
        scan(1_000_000, 16),
        scan(1_000_001, 16),
        scan(500_000_000, 16),
    ];
    let sel = select_readings(Sensor::Radar, seq, &files, &poses, &cfg)?;
    assert_eq!(sel.counts.rejected_time, 2);
    assert_eq!(sel.counts.kept, 1);
    assert_eq!(sel.kept[0].timestamp.value, 1_000_000);
    Ok(())
}

#[test]
fn tie_goes_to_the_earlier_pose() -> anyhow::Result<()> {
    let poses: Vec<Pose<TimestampNs>> = vec![pose(0, 1.0, 2.0), pose(100, 30.0, 40.0)];
    let files = vec![scan(50, 16), scan(51, 16)];
    let sel = select_readings(
        Sensor::Lidar,
        Path::new("/seq"),
        &files,
        &poses,
        &Default::default(),
    )?;
    assert_eq!(
        (
            sel.kept[0].x,
            sel.kept[0].y,
            sel.kept[0].pose_timestamp.value
        ),
        (1.0, 2.0, 0)
    );
    assert_eq!(
        (sel.kept[1].x, sel.kept[1].pose_timestamp.value),
        (30.0, 100)
    );
    Ok(())
}

#[test]
fn displacement_is_measured_to_the_previous_matched_reading_not_the_last_kept() -> anyhow::Result<()>
{
    // Positions 0, 0.06, 0.12, 0.18, 0.5: each is ≤ 0.1 m from its predecessor in the
    // matched list, so 0.12 and 0.18 are dropped even though they are > 0.1 m from the
    // last kept reading (0). 0.5 is kept.
    let xs = [0.0, 0.06, 0.12, 0.18, 0.5];
    let poses: Vec<Pose<TimestampNs>> = xs
        .iter()
        .enumerate()
        .map(|(i, &x)| pose(i as i64 * S, x, 0.0))
        .collect();
    let files: Vec<ScanFile<TimestampNs>> = (0..xs.len()).map(|i| scan(i as i64 * S, 16)).collect();
    let sel = select_readings(
        Sensor::Lidar,
        Path::new("/seq"),
        &files,
        &poses,
        &Default::default(),
    )?;
    assert_eq!(
        sel.kept.iter().map(|r| r.x).collect::<Vec<_>>(),
        vec![0.0, 0.5]
    );
    assert_eq!(sel.counts.dropped_displacement, 3);

    // Exactly 0.1 m is dropped (≤), 0.1 m + 1 mm kept.
    let poses: Vec<Pose<TimestampNs>> = vec![
        pose(0, 0.0, 0.0),
        pose(S, 0.0, 0.1),
        pose(2 * S, 0.0, 0.201),
    ];
    let files: Vec<ScanFile<TimestampNs>> = (0..3).map(|i| scan(i * S, 16)).collect();
    let sel = select_readings(
        Sensor::Lidar,
        Path::new("/seq"),
        &files,
        &poses,
        &Default::default(),
    )?;
    assert_eq!(
        sel.kept.iter().map(|r| r.y).collect::<Vec<_>>(),
        vec![0.0, 0.201]
    );
    Ok(())
}

#[test]
fn steps_run_in_order_match_then_empty_then_displacement() -> anyhow::Result<()> {
    // Reading 1 is empty (skipped before the displacement walk), so reading 2 is compared
    // with reading 0 (0.05 m: dropped), not with the empty one (5 m away).
    let poses: Vec<Pose<TimestampNs>> = vec![
        pose(0, 0.0, 0.0),
        pose(S, 5.0, 0.0),
        pose(2 * S, 0.05, 0.0),
        pose(3 * S, 9.0, 0.0),
    ];
    let files = vec![scan(0, 16), scan(S, 0), scan(2 * S, 32), scan(30 * S, 16)];
    let sel = select_readings(
        Sensor::Lidar,
        Path::new("/seq"),
        &files,
        &poses,
        &Default::default(),
    )?;
    let c = sel.counts;
    assert_eq!(
        (
            c.files,
            c.rejected_time,
            c.empty,
            c.dropped_displacement,
            c.kept
        ),
        (4, 1, 1, 1, 1)
    );
    assert_eq!(
        c.files,
        c.rejected_time + c.empty + c.dropped_displacement + c.kept
    );

    // A 0-byte radar file is not treated as an empty LiDAR scan.
    let files = vec![scan(0, 0), scan(S, 0)];
    let sel = select_readings(
        Sensor::Radar,
        Path::new("/seq"),
        &files,
        &poses,
        &Default::default(),
    )?;
    assert_eq!((sel.counts.empty, sel.counts.kept), (0, 2));
    Ok(())
}

#[test]
fn unsorted_files_are_sorted_and_unsorted_poses_rejected() -> anyhow::Result<()> {
    let poses: Vec<Pose<TimestampNs>> = vec![pose(0, 0.0, 0.0), pose(S, 5.0, 0.0)];
    let files = vec![scan(S, 16), scan(0, 16)];
    let sel = select_readings(
        Sensor::Lidar,
        Path::new("/seq"),
        &files,
        &poses,
        &Default::default(),
    )?;
    assert_eq!(
        sel.kept
            .iter()
            .map(|r| r.timestamp.value)
            .collect::<Vec<_>>(),
        vec![0, S]
    );

    let reversed: Vec<Pose<TimestampNs>> = poses.into_iter().rev().collect();
    let err = select_readings(
        Sensor::Lidar,
        Path::new("/seq"),
        &files,
        &reversed,
        &Default::default(),
    )
    .unwrap_err();
    assert!(matches!(err, DatasetError::InvalidInput(_)), "{err}");

    let bad = SelectionConfig {
        max_pose_time_diff_s: f64::NAN,
        ..Default::default()
    };
    let err =
        select_readings(Sensor::Lidar, Path::new("/seq"), &files, &reversed, &bad).unwrap_err();
    assert!(
        matches!(
            err,
            DatasetError::InvalidConfig {
                field: "max_pose_time_diff_s",
                ..
            }
        ),
        "{err}"
    );
    Ok(())
}
