//! `prepare` experiment (not built yet).
