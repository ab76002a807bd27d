//! Shared helpers of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// `<repo root>/../shared/fixtures`, or `None` (with a printed message) when it is absent.
pub fn fixtures(test: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/fixtures"
    ));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIP {test}: fixture folder {} is absent (it lives beside the repository)",
            dir.display()
        );
        None
    }
}

pub const MULRAN_STAMP: &str = "1567410201812840928";
pub const ROBOTCAR_STAMP: &str = "1547131046353776";
pub const ROBOTCAR_TRAVERSAL: &str = "2019-01-10-14-36-48-radar-oxford-10k-partial";

pub fn mulran_polar(fx: &std::path::Path) -> PathBuf {
    fx.join(format!("real/mulran/KAIST03/polar/{MULRAN_STAMP}.png"))
}

pub fn mulran_oxford_form(fx: &std::path::Path) -> PathBuf {
    fx.join(format!(
        "real/mulran/KAIST03/polar_oxford_form/{MULRAN_STAMP}.png"
    ))
}

pub fn robotcar_dir(fx: &std::path::Path) -> PathBuf {
    fx.join(format!("real/robotcar/{ROBOTCAR_TRAVERSAL}/radar"))
}

pub fn robotcar_scan(fx: &std::path::Path) -> PathBuf {
    robotcar_dir(fx).join(format!("{ROBOTCAR_STAMP}.png"))
}
