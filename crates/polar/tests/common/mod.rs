//! Shared helpers of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

pub const MULRAN_STAMP: &str = "1567410201812840928";
pub const ROBOTCAR_STAMP: &str = "1547131046353776";

/// Fixture paths, relative to the fixture folder (`radarloc_fixtures::root`).
pub const MULRAN_POLAR: &str = "real/mulran/KAIST03/polar/1567410201812840928.png";
pub const MULRAN_OXFORD_FORM: &str =
    "real/mulran/KAIST03/polar_oxford_form/1567410201812840928.png";
pub const ROBOTCAR_DIR: &str = "real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial/radar";

/// The OpenCV reference images: (source, stamp, width, height).
pub const OPENCV_IMAGES: [(&str, &str, usize, usize); 4] = [
    ("mulran", MULRAN_STAMP, 384, 128),
    ("mulran", MULRAN_STAMP, 120, 40),
    ("robotcar", ROBOTCAR_STAMP, 384, 128),
    ("robotcar", ROBOTCAR_STAMP, 120, 40),
];

/// File name of an OpenCV reference image under `opencv/`.
pub fn opencv_name(source: &str, stamp: &str, width: usize, height: usize) -> String {
    format!("{source}_{stamp}_{width}x{height}.png")
}

pub fn mulran_polar(fx: &std::path::Path) -> PathBuf {
    fx.join(MULRAN_POLAR)
}

pub fn mulran_oxford_form(fx: &std::path::Path) -> PathBuf {
    fx.join(MULRAN_OXFORD_FORM)
}

pub fn robotcar_dir(fx: &std::path::Path) -> PathBuf {
    fx.join(ROBOTCAR_DIR)
}

pub fn robotcar_scan(fx: &std::path::Path) -> PathBuf {
    robotcar_dir(fx).join(format!("{ROBOTCAR_STAMP}.png"))
}
