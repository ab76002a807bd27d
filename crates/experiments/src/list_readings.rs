//! `list_readings`: per sequence and sensor, the reading-selection counts (files,
//! rejected by Δt, empty, dropped by displacement, kept) and every kept reading, before
//! any train/test split. Users check a dataset with it; tests and reviewers use it too.
//!
//! Every kept reading's file is read in full, not only its header: a truncated or
//! implausible scan (per-azimuth timestamps zero or not increasing, a LiDAR point beyond
//! the configured range) is an error naming the file rather than a kept reading.

use std::io::{self, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use rayon::prelude::*;

use radarloc_datasets::{
    list_sequences, read_ouster_bin_with, read_velodyne_planar_bin_with, DatasetConfig,
    DatasetError, DatasetKind, Reading, SelectionConfig, SelectionCounts, Sensor, Sequence,
    TimeUnit,
};
use radarloc_polar::{decode_scan_file, DecodeConfig};

use crate::error::Result;
use crate::prepare::decode_policy;

/// One kept reading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReadingRow {
    /// File timestamp (unit in [`SequenceReadings::time_unit`]).
    pub timestamp: i64,
    /// Timestamp of the matched pose (same unit).
    pub pose_timestamp: i64,
    /// First horizontal coordinate of the pose (MulRan UTM x; RobotCar northing), m.
    pub x: f64,
    /// Second horizontal coordinate (MulRan UTM y; RobotCar easting), m.
    pub y: f64,
    /// Raw file.
    pub file: PathBuf,
}

/// Counts and kept readings of one sequence and sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceReadings {
    /// Sequence folder name.
    pub sequence: String,
    /// Sequence folder.
    pub dir: PathBuf,
    /// Sensor.
    pub sensor: Sensor,
    /// Unit of the timestamps (`ns` MulRan, `us` RobotCar).
    pub time_unit: TimeUnit,
    /// Selection counts.
    pub counts: SelectionCounts,
    /// Every kept reading, in time order.
    pub readings: Vec<ReadingRow>,
}

/// Result of [`list_readings`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReadingsReport {
    /// Data root given.
    pub data_root: PathBuf,
    /// Dataset.
    pub dataset: DatasetKind,
    /// Selection parameters used.
    pub selection: SelectionConfig,
    /// One entry per sequence and sensor, sequences sorted by name, radar first.
    pub sequences: Vec<SequenceReadings>,
    /// Sequences left out because they lack the requested sensor (or any sensor).
    pub skipped: Vec<String>,
}

/// Lists the readings of the sequences of `kind` under `data_root` (only `sequence`
/// when given) for `sensor` (every sensor present when `None`).
///
/// A sequence without the requested sensor is skipped with a note in
/// [`ReadingsReport::skipped`]; an error when no sequence is left, when the named
/// sequence does not exist, or when a reader fails (bad file, missing poses, ...).
pub fn list_readings(
    data_root: &Path,
    kind: DatasetKind,
    sequence: Option<&str>,
    sensor: Option<Sensor>,
    config: &DatasetConfig,
) -> Result<ReadingsReport> {
    config.selection.validate()?;
    let dirs = match sequence {
        Some(name) => {
            let dir = data_root.join(name);
            if !dir.is_dir() {
                return Err(DatasetError::MissingDir {
                    path: dir,
                    what: "requested sequence",
                }
                .into());
            }
            vec![dir]
        }
        None => list_sequences(data_root, kind)?,
    };
    let mut report = ReadingsReport {
        data_root: data_root.to_path_buf(),
        dataset: kind,
        selection: config.selection,
        sequences: Vec::new(),
        skipped: Vec::new(),
    };
    for dir in &dirs {
        let seq = Sequence::open(kind, dir, config)?;
        let sensors = match sensor {
            Some(s) if seq.has(s) => vec![s],
            Some(s) => {
                log::warn!("{}: no {s} data, skipped", dir.display());
                report.skipped.push(format!("{}: no {s} data", seq.name()));
                continue;
            }
            None => seq.sensors(),
        };
        if sensors.is_empty() {
            report
                .skipped
                .push(format!("{}: no radar or lidar data", seq.name()));
            continue;
        }
        for s in sensors {
            let selection = seq.select(s, &config.selection)?;
            verify_contents(kind, s, &selection.kept, config)?;
            report.sequences.push(SequenceReadings {
                sequence: seq.name(),
                dir: dir.clone(),
                sensor: s,
                time_unit: kind.time_unit(),
                counts: selection.counts,
                readings: selection
                    .kept
                    .iter()
                    .map(|r| ReadingRow {
                        timestamp: r.timestamp.value,
                        pose_timestamp: r.pose_timestamp.value,
                        x: r.x,
                        y: r.y,
                        file: r.path.clone(),
                    })
                    .collect(),
            });
        }
    }
    if report.sequences.is_empty() {
        return Err(crate::ExperimentError::no_data(
            data_root,
            format!(
                "no {} data to list{}",
                sensor.map_or("sensor".to_string(), |s| s.to_string()),
                report
                    .skipped
                    .iter()
                    .map(|s| format!("\n  {s}"))
                    .collect::<String>()
            ),
        ));
    }
    Ok(report)
}

/// Reads every kept reading's file in full, in parallel (the readers check only headers
/// and sizes): a radar scan is decoded, so a truncated PNG or per-azimuth timestamps that
/// are zero or not increasing are an error naming the file; a LiDAR cloud is read, so a
/// non-finite or implausible point ([`DatasetConfig::lidar`]) is one too.
fn verify_contents(
    kind: DatasetKind,
    sensor: Sensor,
    readings: &[Reading],
    config: &DatasetConfig,
) -> Result<()> {
    let decode = DecodeConfig {
        missing_azimuth_policy: decode_policy(config.robotcar.short_scan),
        ..DecodeConfig::default()
    };
    readings.par_iter().try_for_each(|r| -> Result<()> {
        match (sensor, kind) {
            (Sensor::Radar, _) => drop(decode_scan_file(&r.path, None, &decode)?),
            (Sensor::Lidar, DatasetKind::Mulran) => {
                drop(read_ouster_bin_with(&r.path, &config.lidar)?)
            }
            (Sensor::Lidar, DatasetKind::RobotCar) => {
                drop(read_velodyne_planar_bin_with(&r.path, &config.lidar)?)
            }
        }
        Ok(())
    })
}

/// Writes the report as a readable table: a count line per sequence and sensor, then
/// one line per kept reading.
pub fn write_table(report: &ReadingsReport, out: &mut impl Write) -> io::Result<()> {
    writeln!(
        out,
        "{} data under {} (pose within {} s, displacement > {} m)",
        report.dataset,
        report.data_root.display(),
        report.selection.max_pose_time_diff_s,
        report.selection.min_displacement_m
    )?;
    let w = report
        .sequences
        .iter()
        .map(|s| s.sequence.len())
        .max()
        .unwrap_or(0)
        .max("sequence".len());
    writeln!(
        out,
        "{:<w$} {:>6} {:>7} {:>8} {:>6} {:>8} {:>7}",
        "sequence", "sensor", "files", "rej_dt", "empty", "dropped", "kept"
    )?;
    for s in &report.sequences {
        let c = &s.counts;
        writeln!(
            out,
            "{:<w$} {:>6} {:>7} {:>8} {:>6} {:>8} {:>7}",
            s.sequence, s.sensor, c.files, c.rejected_time, c.empty, c.dropped_displacement, c.kept
        )?;
    }
    for note in &report.skipped {
        writeln!(out, "skipped {note}")?;
    }
    for s in &report.sequences {
        writeln!(out)?;
        writeln!(
            out,
            "{} {} ({} readings, timestamps in {})",
            s.sequence,
            s.sensor,
            s.readings.len(),
            s.time_unit
        )?;
        writeln!(
            out,
            "{:>20} {:>20} {:>16} {:>16}  file",
            "timestamp", "pose_timestamp", "x", "y"
        )?;
        for r in &s.readings {
            writeln!(
                out,
                "{:>20} {:>20} {:>16.3} {:>16.3}  {}",
                r.timestamp,
                r.pose_timestamp,
                r.x,
                r.y,
                r.file.display()
            )?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fmt::Write as _;

    const T0: i64 = 1_566_279_795_000_000_000;
    const MS: i64 = 1_000_000;

    fn gray_png(path: &Path, rows: u32, cols: u32) -> anyhow::Result<()> {
        std::fs::create_dir_all(path.parent().unwrap())?;
        image::GrayImage::from_fn(cols, rows, |x, y| image::Luma([((x ^ y) & 0xff) as u8]))
            .save(path)?;
        Ok(())
    }

    /// Sejong01 in the RadarLoc layout: poses every 100 ms moving 1 m each, 5 radar
    /// scans (one 2 s past the last pose, one at the same position as its predecessor),
    /// 3 Ouster scans (one empty).
    fn write_tree(root: &Path) -> anyhow::Result<PathBuf> {
        let seq = root.join("Sejong01");
        std::fs::create_dir_all(&seq)?;
        let mut poses = String::new();
        for i in 0..20i64 {
            // Standing still between poses 10 and 11.
            let x = 345_000.0 + if i > 10 { (i - 1) as f64 } else { i as f64 };
            writeln!(
                poses,
                "{},1,0,0,{x},0,1,0,4037000.5,0,0,1,10",
                T0 + i * 100 * MS
            )?;
        }
        std::fs::write(seq.join("global_pose.csv"), poses)?;
        for t in [
            T0,
            T0 + 250 * MS,
            T0 + 1000 * MS,
            T0 + 1100 * MS,
            T0 + 3900 * MS,
        ] {
            gray_png(&seq.join("polar").join(format!("{t}.png")), 3360, 400)?;
        }
        std::fs::create_dir_all(seq.join("Ouster"))?;
        std::fs::write(seq.join("Ouster").join(format!("{T0}.bin")), [0u8; 32])?;
        std::fs::write(
            seq.join("Ouster").join(format!("{}.bin", T0 + 500 * MS)),
            [],
        )?;
        std::fs::write(
            seq.join("Ouster").join(format!("{}.bin", T0 + 700 * MS)),
            [0u8; 16],
        )?;
        Ok(seq)
    }

    #[test]
    fn lists_counts_and_kept_readings_of_a_real_format_tree() -> anyhow::Result<()> {
        let tmp = tempfile::tempdir()?;
        let seq = write_tree(tmp.path())?;
        let report = list_readings(
            tmp.path(),
            DatasetKind::Mulran,
            None,
            None,
            &DatasetConfig::default(),
        )?;
        assert_eq!(report.sequences.len(), 2);

        let radar = &report.sequences[0];
        assert_eq!(
            (radar.sequence.as_str(), radar.sensor, radar.time_unit),
            ("Sejong01", Sensor::Radar, TimeUnit::Nanoseconds)
        );
        let c = radar.counts;
        // 3.9 s is 2 s after the last pose (1.9 s): rejected; 1.1 s sits where 1.0 s was.
        assert_eq!(
            (
                c.files,
                c.rejected_time,
                c.empty,
                c.dropped_displacement,
                c.kept
            ),
            (5, 1, 0, 1, 3)
        );
        // 0.25 s is nearer to the 0.2 s pose than to the 0.3 s one.
        let want = vec![
            ReadingRow {
                timestamp: T0,
                pose_timestamp: T0,
                x: 345_000.0,
                y: 4_037_000.5,
                file: seq.join(format!("polar/{T0}.png")),
            },
            ReadingRow {
                timestamp: T0 + 250 * MS,
                pose_timestamp: T0 + 200 * MS,
                x: 345_002.0,
                y: 4_037_000.5,
                file: seq.join(format!("polar/{}.png", T0 + 250 * MS)),
            },
            ReadingRow {
                timestamp: T0 + 1000 * MS,
                pose_timestamp: T0 + 1000 * MS,
                x: 345_010.0,
                y: 4_037_000.5,
                file: seq.join(format!("polar/{}.png", T0 + 1000 * MS)),
            },
        ];
        assert_eq!(radar.readings, want);

        let lidar = &report.sequences[1];
        assert_eq!(lidar.sensor, Sensor::Lidar);
        assert_eq!(
            (lidar.counts.files, lidar.counts.empty, lidar.counts.kept),
            (3, 1, 2)
        );

        // JSON round trip and the table.
        let json = serde_json::to_string(&report)?;
        let back: ReadingsReport = serde_json::from_str(&json)?;
        assert_eq!(back, report);
        let mut table = Vec::new();
        write_table(&report, &mut table)?;
        let table = String::from_utf8(table)?;
        assert!(table.contains("Sejong01"), "{table}");
        assert!(table.contains(&format!("{}", T0 + 250 * MS)), "{table}");
        assert_eq!(
            table.lines().filter(|l| l.contains("polar/")).count(),
            3,
            "{table}"
        );
        Ok(())
    }

    #[test]
    fn sequence_and_sensor_filters() -> anyhow::Result<()> {
        let tmp = tempfile::tempdir()?;
        write_tree(tmp.path())?;
        let report = list_readings(
            tmp.path(),
            DatasetKind::Mulran,
            Some("Sejong01"),
            Some(Sensor::Lidar),
            &DatasetConfig::default(),
        )?;
        assert_eq!(report.sequences.len(), 1);
        assert_eq!(report.sequences[0].counts.kept, 2);

        let err = list_readings(
            tmp.path(),
            DatasetKind::Mulran,
            Some("Sejong02"),
            None,
            &DatasetConfig::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("Sejong02"), "{err}");

        // No RobotCar traversal here.
        let err = list_readings(
            tmp.path(),
            DatasetKind::RobotCar,
            None,
            None,
            &DatasetConfig::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("no robotcar sequence"), "{err}");
        Ok(())
    }

    #[test]
    fn a_bad_file_is_reported_by_name() -> anyhow::Result<()> {
        let tmp = tempfile::tempdir()?;
        let seq = write_tree(tmp.path())?;
        let bad = seq.join("Ouster").join(format!("{}.bin", T0 + 900 * MS));
        std::fs::write(&bad, [0u8; 17])?;
        let err = list_readings(
            tmp.path(),
            DatasetKind::Mulran,
            None,
            Some(Sensor::Lidar),
            &DatasetConfig::default(),
        )
        .unwrap_err();
        assert!(
            err.to_string().contains(&bad.display().to_string()),
            "{err}"
        );
        Ok(())
    }

    /// The real RobotCar fixture (3 scans, gps.csv but no ins.csv), with GPS poses.
    #[test]
    fn robotcar_fixture_with_gps_poses() -> anyhow::Result<()> {
        let Some(root) = radarloc_fixtures::require("real/robotcar") else {
            return Ok(());
        };
        let mut config = DatasetConfig::default();
        config.robotcar.pose_source = radarloc_datasets::RobotCarPoseSource::Gps;
        let report = list_readings(&root, DatasetKind::RobotCar, None, None, &config)?;
        assert_eq!(report.sequences.len(), 1);
        let s = &report.sequences[0];
        assert_eq!(s.time_unit, TimeUnit::Microseconds);
        assert_eq!(
            (s.counts.files, s.counts.rejected_time, s.counts.kept),
            (3, 0, 3)
        );
        assert_eq!(s.readings[0].timestamp, 1_547_131_046_353_776);
        // GPS fixes are 5 Hz-ish: the matched fix is within 0.1 s (100 000 us).
        assert!(s
            .readings
            .iter()
            .all(|r| (r.timestamp - r.pose_timestamp).abs() <= 100_000));

        // The default pose source (ins.csv) is absent in the fixture: a clear error.
        let err = list_readings(
            &root,
            DatasetKind::RobotCar,
            None,
            None,
            &DatasetConfig::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("ins.csv"), "{err}");
        Ok(())
    }
}
