//! `baselines` experiment (not built yet).
