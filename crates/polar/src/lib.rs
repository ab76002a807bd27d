//! radarloc-polar (see the crate description in Cargo.toml).
