//! radarloc-sim (see the crate description in Cargo.toml).
