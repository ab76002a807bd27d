//! Retrieval and evaluation for RadarLoc: exact kNN over global descriptors, a geographic
//! index, Recall@N with the paper's protocol, reports (JSON / Markdown / PNG) and the
//! hand-crafted Ring key and ScanContext baselines.
//!
//! No candle and no paths here (see ARCHITECTURE.md): inputs are plain slices and small
//! validated types, outputs are values, strings and PNG bytes the caller writes.
//!
//! - [`knn`]: [`DescriptorIndex`] — exact Euclidean kNN (AMX bf16 tile or AVX-512 f32
//!   dot-product kernels fused with the threshold test, chosen at run time, or GEMM +
//!   threshold scan where neither exists, then an exact re-ranking with a proven error
//!   bound), identical to [`brute_force_knn`] (ties: lower map index first).
//! - [`ann`]: [`ApproximateIndex`] — an HNSW graph (crate `instant-distance`) for maps
//!   larger than exact search serves well; candidates re-ranked by the exact distance.
//! - [`geo`]: [`PositionIndex`] — map positions in a kiddo k-d tree.
//! - [`recall`]: [`RecallEvaluator`] — the 20 m query filter and Recall@1..25 at 5 / 10 m.
//! - [`rotation`]: seeded random query rotations for the rotation-invariance variant.
//! - [`grid`], [`ringkey`], [`scancontext`]: the 40 × 120 polar image and the baselines.
//! - [`report`], [`plot`]: Table 2 in Markdown, per-set JSON, Recall@N PNG (Fig. 4).
//!
//! ```
//! use radarloc_retrieval::{Descriptors, DescriptorIndex, RecallConfig, RecallEvaluator};
//! let map_pos = [[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]];
//! let query_pos = [[9.0, 1.0]];
//! let map = Descriptors::new("map descriptors", vec![0.0, 1.0, 2.0], 1)?;
//! let queries = Descriptors::new("query descriptors", vec![1.1], 1)?;
//! let eval = RecallEvaluator::new(&map_pos, &query_pos, RecallConfig::default())?;
//! let result = eval.evaluate_descriptors(&DescriptorIndex::new(map)?, &queries)?;
//! assert_eq!(result.recall_at(5.0, 1), Some(1.0));
//! # Ok::<(), radarloc_retrieval::RetrievalError>(())
//! ```

pub mod ann;
pub mod error;
pub mod geo;
pub mod grid;
pub mod knn;
pub mod plot;
pub mod recall;
pub mod report;
pub mod ringkey;
pub mod rotation;
pub mod scancontext;
pub mod trajectory;

pub use ann::{AnnConfig, ApproximateIndex, Hit};
pub use error::{Result, RetrievalError};
pub use geo::{Position, PositionIndex};
pub use grid::{PolarGrid, RINGS, SECTORS};
pub use knn::{brute_force_knn, DescriptorIndex, Descriptors, KnnConfig, KnnKernel, Neighbours};
pub use plot::{recall_plot_png, PlotConfig};
pub use recall::{RecallConfig, RecallCurve, RecallEvaluator, RecallResult};
pub use report::{table2_markdown, EvaluationReport, MethodEvaluation};
pub use ringkey::RingKeyIndex;
pub use rotation::{random_column_shifts, random_yaw_angles, QueryRotation};
pub use scancontext::{
    scancontext_distance, ScanContextConfig, ScanContextIndex, ScanContextMatch,
};
pub use trajectory::{trajectory_plot_png, TrajectoryPoint};
