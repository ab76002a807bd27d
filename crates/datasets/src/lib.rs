//! radarloc-datasets (see the crate description in Cargo.toml).
