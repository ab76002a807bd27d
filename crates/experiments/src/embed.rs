//! `embed` experiment (not built yet).
