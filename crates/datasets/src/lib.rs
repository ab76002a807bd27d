//! Readers for the MulRan and Oxford Radar RobotCar datasets, reading selection,
//! train/test splits, training tuples and evaluation sets. No candle, no pixel decoding
//! (the `polar` crate decodes scans); PNG headers are checked here.
//!
//! # Supported layouts
//!
//! **MulRan** (timestamps in nanoseconds, [`TimestampNs`]), read by [`MulranSequence`],
//! which detects either layout:
//!
//! ```text
//! <Seq>/global_pose.csv                      13 fields: t_ns, 3×4 [R|t] row-major (UTM m)
//! <Seq>/polar/<t_ns>.png                     raw polar, 8-bit gray, 3360 rows × 400 cols
//! <Seq>/polar_oxford_form/<t_ns>.png         optional, 400 rows × (11 + 3360) cols
//! <Seq>/Ouster/<t_ns>.bin                    interleaved float32 x, y, z, intensity
//! ```
//! or the official file player's `<Seq>/sensor_data/radar/polar/`,
//! `<Seq>/sensor_data/radar/polar_oxford_form/` and `<Seq>/sensor_data/Ouster/` (poses
//! still in `<Seq>/global_pose.csv`). [`MulranConfig::radar_folder`] picks `polar` or
//! `polar_oxford_form`.
//!
//! **Oxford Radar RobotCar** (timestamps in microseconds, [`TimestampUs`]), read by
//! [`RobotCarTraversal`]:
//!
//! ```text
//! <traversal>/radar.timestamps               "<t_us> <chunk>" per line, strictly increasing, no blank line
//! <traversal>/radar/<t_us>.png               8-bit gray, 400 (or 399) rows × (11 + 3768) cols
//! <traversal>/gps/ins.csv                    poses: x = northing, y = easting
//! <traversal>/gps/gps.csv                    optional; 19-character zero-padded timestamps
//! <traversal>/velodyne_left/<t_us>.bin       optional, planar float32 (4, N)
//! ```
//! A scan with 399 azimuths is accepted with a warning ([`ShortScanPolicy::Pad`]: the
//! `polar` decoder repeats the last azimuth; the row count is reported in
//! [`Reading::azimuths`]) or rejected ([`ShortScanPolicy::Reject`]).
//!
//! # Reading selection ([`select_readings`])
//!
//! Exactly in this order:
//! 1. each file is matched to the nearest pose by timestamp (tie → the earlier pose) and
//!    dropped when |Δt| > 1 s (Δt compared as a unit-free [`std::time::Duration`]);
//! 2. empty LiDAR scans (0-byte files) are skipped with a warning;
//! 3. the list left by 1–2 is walked and reading i is dropped when its xy distance to
//!    reading i−1 **of that list** (not the last kept reading) is ≤ 0.1 m; the first is
//!    always kept.
//!
//! A reading's position is its matched pose's (x, y), f64 metres.
//!
//! # Splits, tuples, evaluation sets
//!
//! [`TestRegions`] holds circles (published: [`TestRegions::sejong`],
//! [`TestRegions::robotcar`]; others from a config): readings strictly inside any circle
//! are test readings. [`TrainingTuples::build`] lists, per reading, the other readings
//! within 5 m (positives) and all readings within 20 m (non-negatives); [`EvaluationSet::build`]
//! keeps the map traversal and the queries with a map reading within 20 m. Both are saved
//! as versioned JSON recording their parameters, with the readings' paths relative to the
//! data root (`save_in_root`), so a moved or copied root reads its own files from any
//! working directory; loading another version or other parameters is an error.
//!
//! # Example
//!
//! ```no_run
//! use std::path::Path;
//! use radarloc_datasets::{
//!     MulranSequence, SelectionConfig, Sensor, TestRegions, TrainingTuples, TupleConfig,
//! };
//!
//! # fn main() -> Result<(), radarloc_datasets::DatasetError> {
//! let seq = MulranSequence::open(Path::new("/data/mulran/Sejong01"))?;
//! let selection = seq.select(Sensor::Radar, &SelectionConfig::default())?;
//! println!("{:?}", selection.counts);
//! let (train, _test) = TestRegions::sejong().split(&selection.kept);
//! let tuples = TrainingTuples::build(&train, TupleConfig::default())?;
//! tuples.save(Path::new("/data/mulran/prepared/train.json"))?;
//! # Ok(())
//! # }
//! ```
//!
//! # Errors
//!
//! Bad input never panics: every failure is a [`DatasetError`] naming the file (and line
//! for text files) and the cause. Files are checked for plausibility, not only syntax:
//! a blank line inside `radar.timestamps` (it would drop a scan), a LiDAR point beyond
//! ±1000 m or not finite ([`PointCloudConfig`]; another layout read as float32 points),
//! a point cloud too big to be a scan. Every reader has an in-memory twin
//! (`parse_*`, [`png_info_from_bytes`], `from_json`) taking the file's bytes or text.

mod dataset;
mod error;
mod geo;
pub mod lidar;
mod mulran;
mod png_header;
pub mod poses;
mod reading;
mod robotcar;
mod selection;
mod split;
mod text;
mod time;
mod tuples;
mod versioned;

pub use dataset::{
    list_sequences, paper_pairs, published_test_regions, DatasetConfig, DatasetKind, MapQueryPair,
    Sequence,
};
pub use error::{DatasetError, Result};
pub use geo::within_radius;
pub use lidar::{
    parse_ouster_bin, parse_velodyne_planar_bin, read_ouster_bin, read_ouster_bin_with,
    read_velodyne_planar_bin, read_velodyne_planar_bin_with, PointCloudConfig,
};
pub use mulran::{MulranConfig, MulranLayout, MulranRadarFolder, MulranSequence};
pub use png_header::{
    png_info_from_bytes, read_png_info, PngInfo, RadarImageLayout, AZIMUTHS, MULRAN_RANGE_BINS,
    OXFORD_METADATA_COLUMNS, ROBOTCAR_RANGE_BINS,
};
pub use poses::{GpsFix, Pose};
pub use reading::{Reading, ScanFile, Sensor};
pub use robotcar::{
    parse_radar_timestamps, RadarTimestamp, RobotCarConfig, RobotCarPoseSource, RobotCarTraversal,
    ShortScanPolicy,
};
pub use selection::{select_readings, Selection, SelectionConfig, SelectionCounts};
pub use split::{Circle, TestRegions};
pub use time::{TaggedTimestamp, TimeUnit, Timestamp, TimestampNs, TimestampUs};
pub use tuples::{EvalSetConfig, EvaluationSet, TrainingTuple, TrainingTuples, TupleConfig};
