//! The crate's one error type.
//!
//! This crate never sees a path (see ARCHITECTURE.md): instead every variant names the
//! *set* at fault (`"map descriptors"`, `"query images"`, ...), the row / column / index
//! inside it, or the config field, so the caller can prefix the file it read them from.

/// Everything that can go wrong in `radarloc-retrieval`.
#[derive(Debug, thiserror::Error)]
pub enum RetrievalError {
    /// A descriptor, position or image set with no rows.
    #[error("{set}: empty set (0 rows); retrieval needs at least one map and one query item")]
    EmptySet {
        /// Which set (e.g. `"map descriptors"`).
        set: &'static str,
    },

    /// Descriptors of dimension 0.
    #[error("{set}: descriptor dimension is 0")]
    ZeroDimension {
        /// Which set.
        set: &'static str,
    },

    /// A flat buffer whose length is not `rows * dim`.
    #[error("{set}: {len} values is not a whole number of {dim}-d descriptors")]
    RaggedDescriptors {
        /// Which set.
        set: &'static str,
        /// Length of the flat buffer.
        len: usize,
        /// Expected dimension.
        dim: usize,
    },

    /// Row `row` of a set given as rows has a different length from row 0.
    #[error("{set}: row {row} has {len} values, row 0 has {expected}")]
    RowLength {
        /// Which set.
        set: &'static str,
        /// Offending row.
        row: usize,
        /// Its length.
        len: usize,
        /// Length of row 0.
        expected: usize,
    },

    /// Map and query descriptors of different dimensions.
    #[error(
        "dimension mismatch: map descriptors are {map_dim}-d, query descriptors are {query_dim}-d"
    )]
    DimensionMismatch {
        /// Map dimension.
        map_dim: usize,
        /// Query dimension.
        query_dim: usize,
    },

    /// NaN or infinity in a descriptor, position or image.
    #[error("{set}: non-finite value {value} at row {row}, column {col}")]
    NonFinite {
        /// Which set.
        set: &'static str,
        /// Row (descriptor / position / image index).
        row: usize,
        /// Column (dimension / coordinate / pixel index).
        col: usize,
        /// The value found.
        value: f64,
    },

    /// A descriptor whose squared norm overflows `f32` (distances would be infinite).
    #[error("{set}: row {row} has a squared norm of {squared_norm}, beyond f32 range")]
    NormOverflow {
        /// Which set.
        set: &'static str,
        /// Offending row.
        row: usize,
        /// Its squared norm, computed in f64.
        squared_norm: f64,
    },

    /// Two sets that must have one entry per item disagree in length.
    #[error("{field}: {len} entries, expected {expected} (one per {per})")]
    CountMismatch {
        /// What was counted (e.g. `"query positions"`).
        field: &'static str,
        /// What it has.
        len: usize,
        /// What it should have.
        expected: usize,
        /// What each entry stands for (e.g. `"query descriptor"`).
        per: &'static str,
    },

    /// A ranking that points outside the map.
    #[error("ranking of query {query}: map index {index} out of range ({num_map} map items)")]
    RankingIndex {
        /// Query whose ranking is bad.
        query: usize,
        /// The bad map index.
        index: usize,
        /// Number of map items.
        num_map: usize,
    },

    /// A polar image of the wrong shape.
    #[error("{set}: image {index} is {rows} x {cols} (rows x columns), expected {expected_rows} x {expected_cols}")]
    ImageShape {
        /// Which set.
        set: &'static str,
        /// Image index inside the set.
        index: usize,
        /// Rows found.
        rows: usize,
        /// Columns found.
        cols: usize,
        /// Rows expected.
        expected_rows: usize,
        /// Columns expected.
        expected_cols: usize,
    },

    /// A pixel buffer whose length does not match the stated image size.
    #[error("{set}: image {index} has {len} pixels, not {rows} x {cols}")]
    PixelCount {
        /// Which set.
        set: &'static str,
        /// Image index inside the set.
        index: usize,
        /// Pixels given.
        len: usize,
        /// Stated rows.
        rows: usize,
        /// Stated columns.
        cols: usize,
    },

    /// An invalid config value.
    #[error("config field `{field}`: {reason}")]
    InvalidConfig {
        /// The config field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },

    /// A descriptor map too large for the index (its candidate lists store u32 row indices).
    #[error("map descriptors: {rows} rows, the kNN index holds at most 2^32 - 1")]
    MapTooLarge {
        /// Rows of the map.
        rows: usize,
    },

    /// No query has a map reading within the filter radius, so no recall can be computed.
    #[error(
        "none of the {num_queries} queries has a map item within {radius_m} m: nothing to evaluate"
    )]
    NoEvaluableQueries {
        /// Number of queries given.
        num_queries: usize,
        /// The filter radius (metres).
        radius_m: f64,
    },

    /// kiddo refused to build a tree.
    #[error("{set}: k-d tree construction failed: {reason}")]
    Tree {
        /// Which set.
        set: &'static str,
        /// kiddo's message.
        reason: String,
    },

    /// A report refers to something it does not contain, or two reports disagree.
    #[error("report: {0}")]
    Report(String),

    /// Drawing the Recall@N plot failed.
    #[error("plot: {0}")]
    Plot(String),

    /// JSON (de)serialisation of a report failed.
    #[error("report JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// Result alias of this crate.
pub type Result<T, E = RetrievalError> = std::result::Result<T, E>;
