//! radarloc-retrieval (see the crate description in Cargo.toml).
