//! Small data roots in the real formats, written into temporary folders by the tests.
#![allow(dead_code)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use radarloc_polar::write_gray_png_atomic;

/// Time of the first scan of [`write_mulran`], ns.
pub const T0_NS: i64 = 1_566_000_000_000_000_000;

/// Centre of the first Sejong test region (UTM), from the paper.
pub const SEJONG_C: (f64, f64) = (345_090.074_3, 4_037_591.323);

/// `dir/global_pose.csv` and an empty `dir/polar/` of a MulRan sequence whose `scans` scans
/// are one second apart along +x from (`x0`, `y0`), `step` metres apart: poses at 10 Hz
/// from [`T0_NS`].
pub fn write_mulran_poses(dir: &Path, x0: f64, y0: f64, step: f64, scans: usize) {
    std::fs::create_dir_all(dir.join("polar")).unwrap();
    let mut poses = String::new();
    for i in 0..scans * 10 {
        let t = T0_NS + i as i64 * 100_000_000;
        let x = x0 + step * i as f64 / 10.0;
        writeln!(poses, "{t},1,0,0,{x:.4},0,1,0,{y0:.4},0,0,1,0").unwrap();
    }
    std::fs::write(dir.join("global_pose.csv"), poses).unwrap();
}

/// A MulRan sequence (RadarLoc layout): `scans` raw polar scans (400 × 3360, a pattern
/// that differs per scan) one second apart along +x from (`x0`, `y0`), `step` metres apart,
/// poses at 10 Hz. Returns the scans' paths.
pub fn write_mulran(dir: &Path, x0: f64, y0: f64, step: f64, scans: usize) -> Vec<PathBuf> {
    write_mulran_poses(dir, x0, y0, step, scans);
    (0..scans)
        .map(|k| {
            let path = dir.join(format!("polar/{}.png", T0_NS + k as i64 * 1_000_000_000));
            let px: Vec<u8> = (0..400 * 3360)
                .map(|i| ((i * 31 + k * 7) % 251) as u8)
                .collect();
            write_gray_png_atomic(&path, 400, 3360, &px).unwrap();
            path
        })
        .collect()
}
