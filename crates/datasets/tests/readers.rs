//! Readers on small trees written in the real formats.

mod common;

use common::{MulranTree, RobotCarTree};
use radarloc_datasets::{
    list_sequences, read_ouster_bin, read_velodyne_planar_bin, DatasetConfig, DatasetKind,
    MulranConfig, MulranLayout, MulranRadarFolder, MulranSequence, RobotCarConfig,
    RobotCarPoseSource, RobotCarTraversal, Sensor, Sequence, TimeUnit, TimestampNs, TimestampUs,
};

const T0: i64 = 1_566_279_795_000_000_000; // ns, Sejong-like

#[test]
fn mulran_radarloc_layout_lists_scans_and_poses() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Sejong01");
    seq.poses(&[
        (T0, 345_090.5, 4_037_591.25),
        (T0 + 100_000_000, 345_091.5, 4_037_592.25),
    ])
    .radar("polar", &[T0 + 250_000_000, T0])
    .radar("polar_oxford_form", &[T0])
    .lidar("Ouster", &[(T0 + 50_000_000, 3), (T0 + 150_000_000, 0)]);

    let s = MulranSequence::open(&seq.dir)?;
    assert_eq!(s.layout(), MulranLayout::RadarLoc);
    assert_eq!(s.name(), "Sejong01");
    let radar = s.radar_scans()?;
    assert_eq!(
        radar.iter().map(|f| f.t).collect::<Vec<_>>(),
        vec![TimestampNs(T0), TimestampNs(T0 + 250_000_000)]
    );
    assert_eq!(
        radar[0].path,
        seq.dir.join("polar").join(format!("{T0}.png"))
    );
    let lidar = s.lidar_scans()?;
    assert_eq!(
        lidar.iter().map(|f| f.bytes).collect::<Vec<_>>(),
        vec![48, 0]
    );

    let poses = s.poses()?;
    assert_eq!(poses.len(), 2);
    assert_eq!(poses[1].t, TimestampNs(T0 + 100_000_000));
    assert_eq!(
        (poses[1].x, poses[1].y, poses[1].z),
        (345_091.5, 4_037_592.25, 12.5)
    );
    let yaw = poses[0].yaw.unwrap();
    assert!((yaw - 0.25).abs() < 1e-12, "yaw {yaw}");
    let m = poses[0].matrix.unwrap();
    assert_eq!(m[0][3], 345_090.5);
    assert_eq!(m[2][2], 1.0);

    let oxford = MulranSequence::open_with(
        &seq.dir,
        MulranConfig {
            radar_folder: MulranRadarFolder::PolarOxfordForm,
        },
    )?;
    assert_eq!(oxford.radar_scans()?.len(), 1);
    Ok(())
}

#[test]
fn mulran_sensor_data_layout_is_detected() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "KAIST01");
    seq.poses(&[(T0, 1.0, 2.0)])
        .radar("sensor_data/radar/polar", &[T0])
        .lidar("sensor_data/Ouster", &[(T0, 2)]);
    let s = MulranSequence::open(&seq.dir)?;
    assert_eq!(s.layout(), MulranLayout::SensorData);
    assert_eq!(s.radar_dir(), seq.dir.join("sensor_data/radar/polar"));
    assert_eq!(s.radar_scans()?.len(), 1);
    assert_eq!(s.lidar_scans()?.len(), 1);
    let sel = s.select(Sensor::Lidar, &Default::default())?;
    assert_eq!(sel.counts.kept, 1);
    assert_eq!((sel.kept[0].x, sel.kept[0].y), (1.0, 2.0));
    Ok(())
}

#[test]
fn ouster_bin_is_read_interleaved() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "S");
    seq.lidar("Ouster", &[(5, 4)]);
    let pts = read_ouster_bin(&seq.dir.join("Ouster/5.bin"))?;
    assert_eq!(pts.len(), 4);
    assert_eq!(pts[3], [3.0, -3.0, 0.5, 7.0]);
    Ok(())
}

#[test]
fn robotcar_traversal_reads_timestamps_ins_gps_and_planar_lidar() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let t = 1_547_131_046_353_776i64;
    let trav = RobotCarTree::new(tmp.path(), "2019-01-15-13-06-37-radar-oxford-10k");
    trav.radar(&[(t, 400), (t + 250_000, 400)])
        .ins(&[
            (t - 10_000, 5_735_712.5, 620_084.25),
            (t + 240_000, 5_735_713.5, 620_085.25),
        ])
        .gps(&[(t, 5_736_000.133896, 619_890.113928)])
        .lidar(&[(t + 5, 3)]);

    let r = RobotCarTraversal::open(&trav.dir)?;
    let stamps = r.radar_timestamps()?;
    assert_eq!(stamps.len(), 2);
    assert_eq!(stamps[1].t, TimestampUs(t + 250_000));
    assert_eq!(stamps[1].chunk, 1);
    let scans = r.radar_scans()?;
    assert_eq!(scans[0].azimuths, Some(400));

    let ins = r.ins_poses()?;
    assert_eq!((ins[0].x, ins[0].y), (5_735_712.5, 620_084.25));
    assert_eq!(ins[0].z, 110.5);
    assert_eq!(ins[0].yaw, Some(1.5));

    let gps = r.gps_fixes()?;
    assert_eq!(gps[0].t, TimestampUs(t));
    assert_eq!(gps[0].northing, 5_736_000.133896);

    let lidar = r.lidar_scans()?;
    let pts = read_velodyne_planar_bin(&lidar[0].path)?;
    assert_eq!(
        pts,
        vec![
            [0.0, 100.0, 200.0, 300.0],
            [1.0, 101.0, 201.0, 301.0],
            [2.0, 102.0, 202.0, 302.0]
        ]
    );

    let sel = r.select(Sensor::Radar, &Default::default())?;
    assert_eq!(sel.counts.kept, 2);
    assert_eq!(sel.kept[0].timestamp.unit, TimeUnit::Microseconds);
    assert_eq!(sel.kept[0].pose_timestamp.value, t - 10_000);
    assert_eq!(sel.kept[1].x, 5_735_713.5);

    let by_gps = RobotCarTraversal::open_with(
        &trav.dir,
        RobotCarConfig {
            pose_source: RobotCarPoseSource::Gps,
            ..Default::default()
        },
    )?;
    let sel = by_gps.select(Sensor::Radar, &Default::default())?;
    // Both scans are within 1 s of the single GPS fix, and at the same position.
    assert_eq!((sel.counts.kept, sel.counts.dropped_displacement), (1, 1));
    Ok(())
}

#[test]
fn sequences_are_listed_and_opened_per_dataset() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    MulranTree::new(tmp.path(), "Sejong02")
        .poses(&[(T0, 0.0, 0.0)])
        .radar("polar", &[T0]);
    MulranTree::new(tmp.path(), "Sejong01")
        .poses(&[(T0, 0.0, 0.0)])
        .lidar("Ouster", &[(T0, 1)]);
    std::fs::create_dir_all(tmp.path().join("notes"))?;
    let seqs = list_sequences(tmp.path(), DatasetKind::Mulran)?;
    assert_eq!(
        seqs,
        vec![tmp.path().join("Sejong01"), tmp.path().join("Sejong02")]
    );
    let s = Sequence::open(DatasetKind::Mulran, &seqs[0], &DatasetConfig::default())?;
    assert_eq!(s.sensors(), vec![Sensor::Lidar]);
    let s = Sequence::open(DatasetKind::Mulran, &seqs[1], &DatasetConfig::default())?;
    assert_eq!(s.sensors(), vec![Sensor::Radar]);
    assert!(list_sequences(tmp.path(), DatasetKind::RobotCar).is_err());
    Ok(())
}

#[test]
fn derived_path_is_beside_the_raw_folder() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let seq = MulranTree::new(tmp.path(), "Riverside01");
    seq.poses(&[(T0, 0.0, 0.0)]).radar("polar", &[T0]);
    let sel = MulranSequence::open(&seq.dir)?.select(Sensor::Radar, &Default::default())?;
    assert_eq!(
        sel.kept[0].derived_path("polar_384_128"),
        seq.dir.join("polar_384_128").join(format!("{T0}.png"))
    );
    assert_eq!(sel.kept[0].sequence_name(), "Riverside01");
    Ok(())
}
