//! Umbrella over the radarloc-rs crates, so that one dependency brings them all:
//! each crate stays usable on its own (see `ARCHITECTURE.md`).

pub use radarloc_datasets as datasets;
pub use radarloc_experiments as experiments;
pub use radarloc_lidar_net as lidar_net;
pub use radarloc_metric as metric;
pub use radarloc_polar as polar;
pub use radarloc_radar_net as radar_net;
pub use radarloc_retrieval as retrieval;
pub use radarloc_sim as sim;
pub use radarloc_sparse as sparse;
