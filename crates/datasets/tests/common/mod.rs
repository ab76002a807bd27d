//! Writers for small trees in the real MulRan / RobotCar formats (tests only).
#![allow(dead_code)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use image::{GrayImage, ImageBuffer, Luma};

pub const MULRAN_POLAR: (u32, u32) = (3360, 400);
pub const MULRAN_OXFORD: (u32, u32) = (400, 3371);
pub const ROBOTCAR: (u32, u32) = (400, 3779);

/// Writes an 8-bit gray PNG of `rows` × `cols` with a simple pattern.
pub fn write_gray_png(path: &Path, rows: u32, cols: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img = GrayImage::from_fn(cols, rows, |x, y| Luma([((x + 3 * y) % 251) as u8]));
    img.save(path).unwrap();
}

/// Writes a 16-bit gray PNG.
pub fn write_gray16_png(path: &Path, rows: u32, cols: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_fn(cols, rows, |x, _| Luma([x as u16]));
    img.save(path).unwrap();
}

/// One `global_pose.csv` line: identity rotation rotated by `yaw`, translation (x, y, z).
pub fn mulran_pose_line(t_ns: i64, x: f64, y: f64, yaw: f64) -> String {
    let (s, c) = yaw.sin_cos();
    format!("{t_ns},{c},{},0,{x},{s},{c},0,{y},0,0,1,12.5\n", -s)
}

/// A MulRan sequence in the RadarLoc layout; `poses` are (t_ns, x, y), `radar` and
/// `lidar` are file timestamps; LiDAR files get `points` points (0 = empty scan).
pub struct MulranTree {
    pub dir: PathBuf,
}

impl MulranTree {
    pub fn new(root: &Path, name: &str) -> Self {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        MulranTree { dir }
    }

    pub fn poses(&self, poses: &[(i64, f64, f64)]) -> &Self {
        let mut s = String::new();
        for &(t, x, y) in poses {
            s.push_str(&mulran_pose_line(t, x, y, 0.25));
        }
        std::fs::write(self.dir.join("global_pose.csv"), s).unwrap();
        self
    }

    pub fn radar(&self, folder: &str, stamps: &[i64]) -> &Self {
        let (rows, cols) = if folder.ends_with("polar_oxford_form") {
            MULRAN_OXFORD
        } else {
            MULRAN_POLAR
        };
        for t in stamps {
            write_gray_png(&self.dir.join(folder).join(format!("{t}.png")), rows, cols);
        }
        self
    }

    pub fn lidar(&self, folder: &str, stamps: &[(i64, usize)]) -> &Self {
        let d = self.dir.join(folder);
        std::fs::create_dir_all(&d).unwrap();
        for &(t, n) in stamps {
            let mut bytes = Vec::with_capacity(n * 16);
            for i in 0..n {
                for v in [i as f32, -(i as f32), 0.5, 7.0] {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
            }
            std::fs::write(d.join(format!("{t}.bin")), bytes).unwrap();
        }
        self
    }
}

pub const INS_HEADER: &str = "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,velocity_north,velocity_east,velocity_down,roll,pitch,yaw";
pub const GPS_HEADER: &str = "timestamp,num_satellites,latitude,longitude,altitude,latitude_sigma,longitude_sigma,altitude_sigma,northing,easting,down,utm_zone";

/// A RobotCar traversal: `radar` are (t_us, rows) scans listed in radar.timestamps.
pub struct RobotCarTree {
    pub dir: PathBuf,
}

impl RobotCarTree {
    pub fn new(root: &Path, name: &str) -> Self {
        let dir = root.join(name);
        std::fs::create_dir_all(dir.join("gps")).unwrap();
        RobotCarTree { dir }
    }

    pub fn radar(&self, scans: &[(i64, u32)]) -> &Self {
        let mut ts = String::new();
        for &(t, rows) in scans {
            writeln!(ts, "{t} 1").unwrap();
            write_gray_png(
                &self.dir.join("radar").join(format!("{t}.png")),
                rows,
                ROBOTCAR.1,
            );
        }
        std::fs::write(self.dir.join("radar.timestamps"), ts).unwrap();
        self
    }

    /// ins.csv rows (t_us, northing, easting).
    pub fn ins(&self, rows: &[(i64, f64, f64)]) -> &Self {
        let mut s = format!("{INS_HEADER}\n");
        for &(t, n, e) in rows {
            writeln!(s, "{t},INS_SOLUTION_GOOD,51.76,-1.26,110.5,{n},{e},-110.5,30U,0.1,0.2,0.0,0.01,0.02,1.5").unwrap();
        }
        std::fs::write(self.dir.join("gps").join("ins.csv"), s).unwrap();
        self
    }

    /// gps.csv rows (t_us written zero-padded to 19 characters, northing, easting).
    pub fn gps(&self, rows: &[(i64, f64, f64)]) -> &Self {
        let mut s = format!("{GPS_HEADER}\n");
        for &(t, n, e) in rows {
            writeln!(
                s,
                "{t:019},7,51.762042,-1.262751,65.17,0.76,0.68,0.95,{n},{e},-65.17,30U"
            )
            .unwrap();
        }
        std::fs::write(self.dir.join("gps").join("gps.csv"), s).unwrap();
        self
    }

    /// Planar velodyne_left .bin files with `n` points each.
    pub fn lidar(&self, stamps: &[(i64, usize)]) -> &Self {
        let d = self.dir.join("velodyne_left");
        std::fs::create_dir_all(&d).unwrap();
        for &(t, n) in stamps {
            let mut bytes = Vec::new();
            for channel in 0..4 {
                for i in 0..n {
                    bytes.extend_from_slice(&((channel * 100 + i) as f32).to_le_bytes());
                }
            }
            std::fs::write(d.join(format!("{t}.bin")), bytes).unwrap();
        }
        self
    }
}
