//! `list_readings` experiment (not built yet).
