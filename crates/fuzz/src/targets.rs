//! The fuzz targets (one per public reader, on its in-memory twin) and their seeds: the
//! real fixture files when the fixture folder is there, plus inputs built here in each
//! real layout, so a run never lacks seeds.

use std::path::{Path, PathBuf};

use radarloc_datasets::poses::{parse_mulran_poses, parse_robotcar_gps, parse_robotcar_ins};
use radarloc_datasets::{
    parse_ouster_bin, parse_radar_timestamps, parse_velodyne_planar_bin, png_info_from_bytes,
    EvalSetConfig, EvaluationSet, PointCloudConfig, Reading, Sensor, TaggedTimestamp, TimeUnit,
    TrainingTuples, TupleConfig,
};
use radarloc_polar::{
    decode_downsampled, decode_polar_bytes, decode_scan_bytes, encode_gray8_png, DecodeConfig,
    DOWNSAMPLED_SIZES,
};

use crate::mutate::{Format, Seed};
use crate::FuzzError;

/// A public reader under test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Target {
    /// `radarloc_polar::decode_scan_bytes` (raw scans of the three layouts).
    ScanPng,
    /// `radarloc_polar::decode_polar_bytes` (`show-scan`'s input: scans and downsampled).
    PolarFilePng,
    /// `radarloc_polar::decode_downsampled` at 384 × 128 and 120 × 40.
    DownsampledPng,
    /// `radarloc_datasets::png_info_from_bytes` (the readers' header check).
    PngHeader,
    /// `radarloc_datasets::parse_ouster_bin` (interleaved float32 points).
    OusterBin,
    /// `radarloc_datasets::parse_velodyne_planar_bin` (planar float32 points).
    VelodyneBin,
    /// `radarloc_datasets::parse_radar_timestamps`.
    RadarTimestamps,
    /// `radarloc_datasets::poses::parse_mulran_poses` (`global_pose.csv`).
    MulranPoses,
    /// `radarloc_datasets::poses::parse_robotcar_ins` (`gps/ins.csv`).
    RobotcarIns,
    /// `radarloc_datasets::poses::parse_robotcar_gps` (`gps/gps.csv`).
    RobotcarGps,
    /// `radarloc_datasets::TrainingTuples::from_json`.
    TrainingTuples,
    /// `radarloc_datasets::EvaluationSet::from_json`.
    EvaluationSet,
}

/// What one call returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The reader accepted the input.
    Ok,
    /// The reader returned an error.
    Err,
}

/// Where the in-memory readers believe the input lies (for messages, and as the location
/// of the derived JSON files whose data root is three folders up).
const PSEUDO_PATH: &str = "fuzz/prepared/mulran/radar/input";

impl Target {
    /// Every target, in the order `--target all` runs them.
    pub const ALL: [Target; 12] = [
        Target::ScanPng,
        Target::PolarFilePng,
        Target::DownsampledPng,
        Target::PngHeader,
        Target::OusterBin,
        Target::VelodyneBin,
        Target::RadarTimestamps,
        Target::MulranPoses,
        Target::RobotcarIns,
        Target::RobotcarGps,
        Target::TrainingTuples,
        Target::EvaluationSet,
    ];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Target::ScanPng => "scan-png",
            Target::PolarFilePng => "polar-file-png",
            Target::DownsampledPng => "downsampled-png",
            Target::PngHeader => "png-header",
            Target::OusterBin => "ouster-bin",
            Target::VelodyneBin => "velodyne-bin",
            Target::RadarTimestamps => "radar-timestamps",
            Target::MulranPoses => "mulran-poses",
            Target::RobotcarIns => "robotcar-ins",
            Target::RobotcarGps => "robotcar-gps",
            Target::TrainingTuples => "training-tuples",
            Target::EvaluationSet => "evaluation-set",
        }
    }

    /// The target called `name`.
    pub fn from_name(name: &str) -> Option<Target> {
        Target::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Calls the reader on `bytes`. Text readers get the bytes as UTF-8 (an input that is
    /// not is an error, as the file readers report it).
    pub fn call(self, bytes: &[u8]) -> Outcome {
        let path = Path::new(PSEUDO_PATH);
        let decode = DecodeConfig::default();
        let points = PointCloudConfig::default();
        let text = || std::str::from_utf8(bytes).ok();
        let ok = match self {
            Target::ScanPng => decode_scan_bytes(bytes, path, None, &decode).is_ok(),
            Target::PolarFilePng => decode_polar_bytes(bytes, path, &decode).is_ok(),
            Target::DownsampledPng => DOWNSAMPLED_SIZES
                .iter()
                .map(|s| decode_downsampled(bytes, path, s.width, s.height).is_ok())
                .fold(false, |a, b| a | b),
            Target::PngHeader => png_info_from_bytes(bytes, path).is_ok(),
            Target::OusterBin => parse_ouster_bin(bytes, path, &points).is_ok(),
            Target::VelodyneBin => parse_velodyne_planar_bin(bytes, path, &points).is_ok(),
            Target::RadarTimestamps => {
                text().is_some_and(|t| parse_radar_timestamps(t, path).is_ok())
            }
            Target::MulranPoses => text().is_some_and(|t| parse_mulran_poses(t, path).is_ok()),
            Target::RobotcarIns => text().is_some_and(|t| parse_robotcar_ins(t, path).is_ok()),
            Target::RobotcarGps => text().is_some_and(|t| parse_robotcar_gps(t, path).is_ok()),
            Target::TrainingTuples => text().is_some_and(|t| {
                TrainingTuples::from_json(t, path, &TupleConfig::default()).is_ok()
            }),
            Target::EvaluationSet => text().is_some_and(|t| {
                EvaluationSet::from_json(t, path, &EvalSetConfig::default()).is_ok()
            }),
        };
        if ok {
            Outcome::Ok
        } else {
            Outcome::Err
        }
    }

    /// The seeds: the fixtures under `fixtures` this target reads (when given), then the
    /// inputs built here. Every seed is a valid input of the reader.
    pub fn seeds(self, fixtures: Option<&Path>) -> Result<Vec<Seed>, FuzzError> {
        let mut seeds = Vec::new();
        if let Some(dir) = fixtures {
            for (rel, format) in self.fixture_files() {
                let path = dir.join(rel);
                let mut bytes = std::fs::read(&path).map_err(|source| FuzzError::Io {
                    path: path.clone(),
                    source,
                })?;
                if self == Target::VelodyneBin {
                    bytes = interleaved_to_planar(&bytes);
                }
                if self == Target::RobotcarGps {
                    bytes = first_lines(&bytes, GPS_LINES);
                }
                seeds.push(Seed {
                    name: rel.to_owned(),
                    bytes,
                    format,
                });
            }
        }
        seeds.extend(self.built_seeds()?);
        Ok(seeds)
    }

    /// Fixture files (relative to the fixture folder) this target is seeded with.
    pub fn fixture_files(self) -> Vec<(&'static str, Format)> {
        let scans = [
            MULRAN_POLAR,
            MULRAN_OXFORD,
            ROBOTCAR_0,
            ROBOTCAR_1,
            ROBOTCAR_2,
        ];
        let png = |files: &[&'static str]| files.iter().map(|f| (*f, Format::Png)).collect();
        match self {
            Target::ScanPng => png(&scans),
            Target::PolarFilePng | Target::PngHeader => png(&[
                MULRAN_POLAR,
                MULRAN_OXFORD,
                ROBOTCAR_0,
                OPENCV_MULRAN_384,
                OPENCV_ROBOTCAR_120,
            ]),
            Target::DownsampledPng => png(&[
                OPENCV_MULRAN_384,
                OPENCV_MULRAN_120,
                OPENCV_ROBOTCAR_384,
                OPENCV_ROBOTCAR_120,
            ]),
            Target::OusterBin | Target::VelodyneBin => vec![(KITTI, Format::Floats)],
            Target::RadarTimestamps => vec![(RADAR_TIMESTAMPS, Format::Text)],
            Target::RobotcarGps => vec![(GPS_CSV, Format::Text)],
            Target::MulranPoses
            | Target::RobotcarIns
            | Target::TrainingTuples
            | Target::EvaluationSet => Vec::new(),
        }
    }

    fn built_seeds(self) -> Result<Vec<Seed>, FuzzError> {
        let png = |name: &str, bytes: Vec<u8>| Seed {
            name: format!("built: {name}"),
            bytes,
            format: Format::Png,
        };
        let text = |name: &str, text: String| Seed {
            name: format!("built: {name}"),
            bytes: text.into_bytes(),
            format: Format::Text,
        };
        let floats = |name: &str, bytes: Vec<u8>| Seed {
            name: format!("built: {name}"),
            bytes,
            format: Format::Floats,
        };
        let scans = || -> Result<Vec<Seed>, FuzzError> {
            Ok(vec![
                png("MulRan polar 400×3360", mulran_polar()?),
                png(
                    "MulRan oxford form 3371×400",
                    oxford_form(3360, 400, 1_567_410_201_563_630_080, 625_000)?,
                ),
                png(
                    "RobotCar 3779×400",
                    oxford_form(3768, 400, 1_547_131_046_353_776, 625)?,
                ),
                png(
                    "RobotCar 3779×399",
                    oxford_form(3768, 399, 1_547_131_046_353_776, 625)?,
                ),
            ])
        };
        let downsampled = || -> Result<Vec<Seed>, FuzzError> {
            DOWNSAMPLED_SIZES
                .iter()
                .map(|s| {
                    Ok(png(
                        &format!("downsampled {}×{}", s.width, s.height),
                        gray_png(s.width, s.height, |r, a| ((r * 3 + a) % 251) as u8)?,
                    ))
                })
                .collect()
        };
        Ok(match self {
            Target::ScanPng => scans()?,
            Target::PolarFilePng | Target::PngHeader => {
                let mut s = scans()?;
                s.extend(downsampled()?);
                s
            }
            Target::DownsampledPng => downsampled()?,
            Target::OusterBin => vec![floats("interleaved, 4096 points", interleaved_cloud(4096))],
            Target::VelodyneBin => vec![floats(
                "planar, 4096 points",
                interleaved_to_planar(&interleaved_cloud(4096)),
            )],
            Target::RadarTimestamps => {
                vec![text("radar.timestamps, 40 scans", radar_timestamps(40))]
            }
            Target::MulranPoses => vec![text("global_pose.csv, 60 poses", mulran_poses(60))],
            Target::RobotcarIns => vec![text("ins.csv, 60 poses", robotcar_ins(60))],
            Target::RobotcarGps => vec![text("gps.csv, 60 fixes", robotcar_gps(60))],
            Target::TrainingTuples => vec![text("train.json, 24 readings", tuples_json(24)?)],
            Target::EvaluationSet => vec![text("eval.json, 12 + 12 readings", eval_json(12)?)],
        })
    }
}

/// Lines of the real `gps.csv` kept as a seed (the whole file is 3000 lines; a prefix
/// keeps an iteration short and covers the same code).
const GPS_LINES: usize = 200;

const MULRAN_POLAR: &str = "real/mulran/KAIST03/polar/1567410201812840928.png";
const MULRAN_OXFORD: &str = "real/mulran/KAIST03/polar_oxford_form/1567410201812840928.png";
const ROBOTCAR_0: &str =
    "real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial/radar/1547131046353776.png";
const ROBOTCAR_1: &str =
    "real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial/radar/1547131046606586.png";
const ROBOTCAR_2: &str =
    "real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial/radar/1547131046858560.png";
const RADAR_TIMESTAMPS: &str =
    "real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial/radar.timestamps";
const GPS_CSV: &str = "real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial/gps/gps.csv";
const KITTI: &str = "real/lidar/kitti00_000094.bin";
const OPENCV_MULRAN_384: &str = "opencv/mulran_1567410201812840928_384x128.png";
const OPENCV_MULRAN_120: &str = "opencv/mulran_1567410201812840928_120x40.png";
const OPENCV_ROBOTCAR_384: &str = "opencv/robotcar_1547131046353776_384x128.png";
const OPENCV_ROBOTCAR_120: &str = "opencv/robotcar_1547131046353776_120x40.png";

/// Every fixture file some target is seeded with.
pub fn all_fixture_files() -> Vec<&'static str> {
    let mut files: Vec<&'static str> = Target::ALL
        .iter()
        .flat_map(|t| t.fixture_files().into_iter().map(|(f, _)| f))
        .collect();
    files.sort_unstable();
    files.dedup();
    files
}

fn gray_png(
    width: usize,
    height: usize,
    f: impl Fn(usize, usize) -> u8,
) -> Result<Vec<u8>, FuzzError> {
    let px: Vec<u8> = (0..width * height)
        .map(|i| f(i / width, i % width))
        .collect();
    encode_gray8_png(width, height, &px, Path::new("seed")).map_err(FuzzError::Seed)
}

fn mulran_polar() -> Result<Vec<u8>, FuzzError> {
    gray_png(400, 3360, |r, a| {
        if r % 97 == a % 13 {
            200
        } else {
            ((r + a) % 23) as u8
        }
    })
}

/// An Oxford-form scan: `azimuths` rows of 11 metadata bytes (timestamp `t0 + a·dt`,
/// encoder `7 + 14a`, valid 255) and `bins` range bins.
fn oxford_form(bins: usize, azimuths: usize, t0: i64, dt: i64) -> Result<Vec<u8>, FuzzError> {
    let w = 11 + bins;
    gray_png(w, azimuths, |a, c| {
        let t = (t0 + dt * a as i64).to_le_bytes();
        let enc = (7 + 14 * a as u16).to_le_bytes();
        match c {
            0..=7 => t[c],
            8 | 9 => enc[c - 8],
            10 => 255,
            _ => ((c * 7 + a) % 61) as u8,
        }
    })
}

/// Points on a ring of walls 5–60 m away, interleaved x, y, z, intensity.
fn interleaved_cloud(n: usize) -> Vec<u8> {
    (0..n)
        .flat_map(|i| {
            let angle = i as f32 * 0.0123;
            let r = 5.0 + (i % 550) as f32 * 0.1;
            [
                r * angle.cos(),
                r * angle.sin(),
                -1.0 + (i % 32) as f32 * 0.1,
                (i % 97) as f32,
            ]
        })
        .flat_map(f32::to_le_bytes)
        .collect()
}

fn interleaved_to_planar(bytes: &[u8]) -> Vec<u8> {
    let n = bytes.len() / 16;
    let mut out = Vec::with_capacity(n * 16);
    for k in 0..4 {
        for p in 0..n {
            out.extend_from_slice(&bytes[16 * p + 4 * k..16 * p + 4 * k + 4]);
        }
    }
    out
}

fn first_lines(bytes: &[u8], n: usize) -> Vec<u8> {
    let end = bytes
        .iter()
        .enumerate()
        .filter(|(_, b)| **b == b'\n')
        .nth(n.saturating_sub(1))
        .map_or(bytes.len(), |(i, _)| i + 1);
    bytes[..end].to_vec()
}

fn radar_timestamps(n: i64) -> String {
    (0..n)
        .map(|k| format!("{} 1\n", 1_547_131_046_353_776 + 250_000 * k))
        .collect()
}

fn mulran_poses(n: i64) -> String {
    (0..n)
        .map(|k| {
            let (s, c) = (0.01 * k as f64).sin_cos();
            format!(
                "{},{c:.9},{:.9},0,{:.6},{s:.9},{c:.9},0,4037591.323,0,0,1,12.5\n",
                1_566_279_795_000_000_000 + 100_000_000 * k,
                -s,
                345_090.074 + k as f64
            )
        })
        .collect()
}

fn robotcar_ins(n: i64) -> String {
    let mut s = radarloc_datasets::poses::INS_HEADER.to_owned();
    s.push('\n');
    for k in 0..n {
        s.push_str(&format!(
            "{},INS_SOLUTION_GOOD,51.76,-1.26,110.5,{:.6},620084.4,-110.5,30U,0.1,0.2,0.0,0.01,0.02,1.5\n",
            1_547_131_046_353_776 + 20_000 * k,
            5_735_712.768 + 0.2 * k as f64
        ));
    }
    s
}

fn robotcar_gps(n: i64) -> String {
    let mut s = radarloc_datasets::poses::GPS_HEADER.to_owned();
    s.push('\n');
    for k in 0..n {
        s.push_str(&format!(
            "{:019},7,51.762042,-1.262751,65.17,0.76,0.68,0.95,{:.6},620084.4,-65.17,30U\n",
            1_547_131_010_502_681i64 + 200_000 * k,
            5_735_712.768 + k as f64
        ));
    }
    s
}

fn readings(root: &Path, sequence: &str, n: usize, y: f64) -> Vec<Reading> {
    (0..n)
        .map(|i| {
            let t = TaggedTimestamp {
                value: 1_566_279_795_000_000_000 + 250_000_000 * i as i64,
                unit: TimeUnit::Nanoseconds,
            };
            Reading {
                sensor: Sensor::Radar,
                timestamp: t,
                pose_timestamp: t,
                x: 345_000.0 + 3.0 * i as f64,
                y,
                path: root
                    .join(sequence)
                    .join("polar")
                    .join(format!("{}.png", t.value)),
                sequence_dir: root.join(sequence),
                azimuths: None,
            }
        })
        .collect()
}

/// Saves a derived file under a temporary data root and returns its text.
fn saved_text(
    save: impl FnOnce(&Path, &Path) -> radarloc_datasets::Result<bool>,
) -> Result<String, FuzzError> {
    let dir = tempfile::tempdir().map_err(|source| FuzzError::Io {
        path: std::env::temp_dir(),
        source,
    })?;
    let root = dir.path();
    let file: PathBuf = root.join("prepared/mulran/radar/seed.json");
    save(&file, root).map_err(FuzzError::SeedData)?;
    std::fs::read_to_string(&file).map_err(|source| FuzzError::Io { path: file, source })
}

fn tuples_json(n: usize) -> Result<String, FuzzError> {
    saved_text(|file, root| {
        TrainingTuples::build(&readings(root, "Sejong01", n, 0.0), TupleConfig::default())?
            .save_in_root(file, root)
    })
}

fn eval_json(n: usize) -> Result<String, FuzzError> {
    saved_text(|file, root| {
        EvaluationSet::build(
            "sejong",
            &readings(root, "Sejong01", n, 0.0),
            &readings(root, "Sejong02", n, 1.5),
            EvalSetConfig::default(),
        )?
        .save_in_root(file, root)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_seed_is_accepted_by_its_reader() {
        for target in Target::ALL {
            let seeds = target.seeds(None).unwrap();
            assert!(!seeds.is_empty(), "{}", target.name());
            for s in &seeds {
                assert_eq!(
                    target.call(&s.bytes),
                    Outcome::Ok,
                    "{}: {}",
                    target.name(),
                    s.name
                );
            }
        }
    }

    #[test]
    fn names_round_trip() {
        for t in Target::ALL {
            assert_eq!(Target::from_name(t.name()), Some(t));
        }
        assert_eq!(Target::from_name("nope"), None);
    }
}
