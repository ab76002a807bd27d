//! Writers for the real on-disk formats (MulRan and Oxford Radar RobotCar).
//!
//! MulRan: `global_pose.csv` (13 fields, no header, UTM [R|t] row-major), raw polar PNG
//! (3360 rows = range bins × 400 columns = azimuths), `polar_oxford_form` PNG (400 rows ×
//! (11 + 3360) columns with int64 ns timestamp, uint16 encoder and valid byte per azimuth),
//! Ouster `.bin` (interleaved little-endian float32 x, y, z, intensity).
//! RobotCar: radar PNG (400 × (11 + 3768), µs timestamps), `radar.timestamps`,
//! `gps/ins.csv` with the exact header, Velodyne `.bin` (planar float32).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Result, SimError};
use crate::radar::RadarScan;

/// The exact header of RobotCar's `gps/ins.csv`.
pub const INS_HEADER: &str = "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,velocity_north,velocity_east,velocity_down,roll,pitch,yaw";

/// Creates a directory and its parents.
pub fn create_dir(path: &Path) -> Result<()> {
    fs::create_dir_all(path).map_err(|source| SimError::CreateDir {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes bytes to a file.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    fs::write(path, bytes).map_err(|source| SimError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes an 8-bit grey PNG. Deflate by `fdeflate` (the png crate's `Fast` mode): on a
/// noisy raw polar scan it is both smaller (634 KB vs 684 KB) and 4× faster (6 ms vs 28 ms)
/// than zlib level 1 (`examples/png_levels.rs`).
pub fn write_png_gray(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<()> {
    let mut buf = Vec::with_capacity(pixels.len() / 2);
    encode_png(
        &mut buf,
        width,
        height,
        pixels,
        png::ColorType::Grayscale,
        png::Compression::Fast,
    )
    .map_err(|source| SimError::Png {
        path: path.to_path_buf(),
        source,
    })?;
    write_file(path, &buf)
}

/// Writes an 8-bit RGB PNG (previews).
pub fn write_png_rgb(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<()> {
    let mut buf = Vec::new();
    encode_png(
        &mut buf,
        width,
        height,
        pixels,
        png::ColorType::Rgb,
        png::Compression::Balanced,
    )
    .map_err(|source| SimError::Png {
        path: path.to_path_buf(),
        source,
    })?;
    write_file(path, &buf)
}

/// 8-bit PNG of `color` with the adaptive filter.
fn encode_png(
    buf: &mut Vec<u8>,
    width: u32,
    height: u32,
    pixels: &[u8],
    color: png::ColorType,
    compression: png::Compression,
) -> std::result::Result<(), png::EncodingError> {
    let mut encoder = png::Encoder::new(buf, width, height);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(compression);
    encoder.set_filter(png::Filter::Adaptive);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(pixels)?;
    writer.finish()
}

/// One pose row: time, position (real frame: easting, northing, altitude) and yaw
/// (counter-clockwise from east).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRow {
    pub t_ns: i64,
    pub easting: f64,
    pub northing: f64,
    pub altitude: f64,
    pub yaw: f64,
    /// Velocity east / north, m/s.
    pub velocity: [f64; 2],
}

/// MulRan `global_pose.csv`: `t_ns, r11, r12, r13, tx, r21, r22, r23, ty, r31, r32, r33, tz`.
pub fn write_mulran_poses(path: &Path, rows: &[PoseRow]) -> Result<()> {
    let mut s = String::with_capacity(rows.len() * 160);
    for r in rows {
        let (sn, cs) = r.yaw.sin_cos();
        s.push_str(&format!(
            "{},{:.9},{:.9},{:.9},{:.6},{:.9},{:.9},{:.9},{:.6},{:.9},{:.9},{:.9},{:.6}\n",
            r.t_ns, cs, -sn, 0.0, r.easting, sn, cs, 0.0, r.northing, 0.0, 0.0, 1.0, r.altitude
        ));
    }
    write_file(path, s.as_bytes())
}

/// Oxford grid to WGS84, a local linear approximation around Oxford (good to metres over
/// the few kilometres of the synthetic city; only `northing`/`easting` are used as poses).
fn oxford_lat_lon(northing: f64, easting: f64) -> (f64, f64) {
    let (n0, e0, lat0, lon0) = (5_735_000.0, 620_000.0, 51.7505, -1.2557);
    let lat = lat0 + (northing - n0) / 111_250.0;
    let lon = lon0 + (easting - e0) / (111_250.0 * lat0.to_radians().cos());
    (lat, lon)
}

/// RobotCar `gps/ins.csv` (timestamps in µs; yaw in the NED convention: clockwise from north).
pub fn write_robotcar_ins(path: &Path, rows: &[PoseRow]) -> Result<()> {
    let mut s = String::with_capacity(rows.len() * 200);
    s.push_str(INS_HEADER);
    s.push('\n');
    for r in rows {
        let (lat, lon) = oxford_lat_lon(r.northing, r.easting);
        let yaw_ned = crate::trajectory::wrap_angle(std::f64::consts::FRAC_PI_2 - r.yaw);
        s.push_str(&format!(
            "{},INS_SOLUTION_GOOD,{:.9},{:.9},{:.6},{:.6},{:.6},{:.6},30U,{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}\n",
            r.t_ns / 1000,
            lat,
            lon,
            r.altitude,
            r.northing,
            r.easting,
            -r.altitude,
            r.velocity[1],
            r.velocity[0],
            0.0,
            0.0,
            0.0,
            yaw_ned
        ));
    }
    write_file(path, s.as_bytes())
}

/// MulRan raw polar PNG (`polar/<t_ns>.png`): rows = range bins, columns = azimuths.
pub fn write_mulran_polar(path: &Path, scan: &RadarScan) -> Result<()> {
    let na = scan.azimuth_ns.len();
    let nb = scan.bins;
    let mut px = vec![0u8; na * nb];
    for a in 0..na {
        for b in 0..nb {
            px[b * na + a] = scan.data[a * nb + b];
        }
    }
    write_png_gray(path, na as u32, nb as u32, &px)
}

/// Oxford-form radar PNG: one row per azimuth, 11 metadata columns then the bins.
/// `per_us` writes the timestamps in µs (RobotCar) instead of ns (MulRan's oxford form).
pub fn write_oxford_form(path: &Path, scan: &RadarScan, per_us: bool) -> Result<()> {
    let na = scan.azimuth_ns.len();
    let nb = scan.bins;
    let w = 11 + nb;
    let mut px = vec![0u8; na * w];
    for a in 0..na {
        let row = &mut px[a * w..(a + 1) * w];
        let t = if per_us {
            scan.azimuth_ns[a] / 1000
        } else {
            scan.azimuth_ns[a]
        };
        row[0..8].copy_from_slice(&t.to_le_bytes());
        row[8..10].copy_from_slice(&scan.encoder[a].to_le_bytes());
        row[10] = 255;
        row[11..].copy_from_slice(&scan.data[a * nb..(a + 1) * nb]);
    }
    write_png_gray(path, w as u32, na as u32, &px)
}

/// MulRan Ouster `.bin`: interleaved little-endian float32 x, y, z, intensity.
pub fn write_interleaved_bin(path: &Path, points: &[[f32; 4]]) -> Result<()> {
    let mut buf = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_file(path, &buf)
}

/// RobotCar Velodyne `.bin`: planar float32 (all x, then all y, z, intensity).
pub fn write_planar_bin(path: &Path, points: &[[f32; 4]]) -> Result<()> {
    let mut buf = Vec::with_capacity(points.len() * 16);
    for k in 0..4 {
        for p in points {
            buf.extend_from_slice(&p[k].to_le_bytes());
        }
    }
    write_file(path, &buf)
}

/// RobotCar `radar.timestamps`: `<t_us> 1` per line.
pub fn write_radar_timestamps(path: &Path, t_us: &[i64]) -> Result<()> {
    let mut f = fs::File::create(path).map_err(|source| SimError::Write {
        path: path.to_path_buf(),
        source,
    })?;
    let mut s = String::with_capacity(t_us.len() * 20);
    for t in t_us {
        s.push_str(&format!("{t} 1\n"));
    }
    f.write_all(s.as_bytes()).map_err(|source| SimError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// `dir/name`.
pub fn join(dir: &Path, name: impl AsRef<Path>) -> PathBuf {
    dir.join(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan() -> RadarScan {
        let (na, nb) = (4, 6);
        RadarScan {
            bins: nb,
            data: (0..na * nb).map(|i| i as u8).collect(),
            azimuth_ns: vec![1_000_000_123, 1_062_500_123, 1_125_000_123, 1_187_500_123],
            encoder: vec![7, 1407, 2807, 4207],
        }
    }

    #[test]
    fn polar_png_is_the_transpose_of_the_oxford_form() {
        let dir = tempfile::tempdir().unwrap();
        let (p1, p2) = (dir.path().join("a.png"), dir.path().join("b.png"));
        write_mulran_polar(&p1, &scan()).unwrap();
        write_oxford_form(&p2, &scan(), false).unwrap();
        let a = image::open(&p1).unwrap().to_luma8();
        let b = image::open(&p2).unwrap().to_luma8();
        assert_eq!(a.dimensions(), (4, 6));
        assert_eq!(b.dimensions(), (17, 4));
        for az in 0..4u32 {
            for r in 0..6u32 {
                assert_eq!(a.get_pixel(az, r)[0], b.get_pixel(11 + r, az)[0]);
                assert_eq!(a.get_pixel(az, r)[0], (az * 6 + r) as u8);
            }
            let row: Vec<u8> = (0..11).map(|c| b.get_pixel(c, az)[0]).collect();
            let t = i64::from_le_bytes(row[0..8].try_into().unwrap());
            let enc = u16::from_le_bytes(row[8..10].try_into().unwrap());
            assert_eq!(t, scan().azimuth_ns[az as usize]);
            assert_eq!(enc, scan().encoder[az as usize]);
            assert_eq!(row[10], 255);
        }
    }

    #[test]
    fn pose_and_ins_rows_have_the_documented_fields() {
        let dir = tempfile::tempdir().unwrap();
        let row = PoseRow {
            t_ns: 1_547_557_597_000_123_000,
            easting: 620_000.5,
            northing: 5_735_000.25,
            altitude: 62.0,
            yaw: std::f64::consts::FRAC_PI_2,
            velocity: [0.0, 5.0],
        };
        let p = dir.path().join("global_pose.csv");
        write_mulran_poses(&p, &[row]).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let f: Vec<&str> = text.trim().split(',').collect();
        assert_eq!(f.len(), 13);
        assert_eq!(f[0], "1547557597000123000");
        assert_eq!(f[4], "620000.500000");
        assert_eq!(f[8], "5735000.250000");
        assert!((f[5].parse::<f64>().unwrap() - 1.0).abs() < 1e-9); // r21 = sin(yaw)
        let q = dir.path().join("ins.csv");
        write_robotcar_ins(&q, &[row]).unwrap();
        let text = std::fs::read_to_string(&q).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next().unwrap(), INS_HEADER);
        let f: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(f.len(), 15);
        assert_eq!(f[0], "1547557597000123");
        assert_eq!(f[5], "5735000.250000");
        assert_eq!(f[6], "620000.500000");
        assert_eq!(f[8], "30U");
        assert!(f[14].parse::<f64>().unwrap().abs() < 1e-9); // heading north: NED yaw 0
    }

    #[test]
    fn bins_are_interleaved_or_planar() {
        let dir = tempfile::tempdir().unwrap();
        let pts = [[1.0f32, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]];
        let (a, b) = (dir.path().join("a.bin"), dir.path().join("b.bin"));
        write_interleaved_bin(&a, &pts).unwrap();
        write_planar_bin(&b, &pts).unwrap();
        let fl = |p: &Path| -> Vec<f32> {
            std::fs::read(p)
                .unwrap()
                .chunks(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect()
        };
        assert_eq!(fl(&a), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!(fl(&b), vec![1.0, 5.0, 2.0, 6.0, 3.0, 7.0, 4.0, 8.0]);
    }
}
