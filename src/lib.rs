//! Umbrella over the radarloc-rs crates, so that one dependency brings them all:
//! each crate stays usable on its own (see `ARCHITECTURE.md`).
//!
//! # Localisation in a few lines
//!
//! A trained run describes scans as its evaluation does ([`Localizer`]); a [`Map`] holds
//! the descriptors and poses of every kept reading of one drive (the folder that
//! `cargo xtask build-map` writes) and finds the nearest entries of a descriptor, by exact
//! search unless loaded with [`MapIndex::Approximate`]. A map refuses the descriptors of
//! any run but its own.
//!
//! ```no_run
//! use radarloc::{DatasetKind, Localizer, Map, MapSource};
//!
//! # fn main() -> radarloc::Result<()> {
//! let localizer = Localizer::from_run("runs/radarloc")?;
//! let source = MapSource::new("data/mulran", DatasetKind::Mulran, "KAIST01");
//! Map::build(&localizer, &source, "maps/kaist01")?;
//!
//! let map = Map::load("maps/kaist01")?;
//! let scan = localizer.read_scan("data/mulran/KAIST02/polar/1567410201812840928.png")?;
//! for m in map.nearest(&localizer.describe(&scan)?, 5)? {
//!     println!("{}: {} at ({:.1}, {:.1}), distance {:.3}", m.rank, m.pose.timestamp, m.pose.x, m.pose.y, m.distance);
//! }
//! # Ok(())
//! # }
//! ```

pub use radarloc_datasets as datasets;
pub use radarloc_experiments as experiments;
pub use radarloc_lidar_net as lidar_net;
pub use radarloc_metric as metric;
pub use radarloc_polar as polar;
pub use radarloc_radar_net as radar_net;
pub use radarloc_retrieval as retrieval;
pub use radarloc_sim as sim;
pub use radarloc_sparse as sparse;

pub use radarloc_datasets::{DatasetKind, Sensor};
pub use radarloc_experiments::localizer::{Descriptor, Localizer, ModelInfo, Scan};
pub use radarloc_experiments::map::{AnnConfig, Map, MapIndex, MapMeta, MapPose, MapSource, Match};
pub use radarloc_experiments::{ExperimentError as Error, Result};
