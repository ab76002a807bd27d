//! `show_scan` experiment (not built yet).
