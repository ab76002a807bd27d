//! Preview images: a Cartesian radar view, a LiDAR top view and a trajectory map per preset.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{LidarConfig, SynthConfig};
use crate::lidar::{LidarDay, LidarModel};
use crate::presets::Scene;
use crate::radar::RadarScan;
use crate::world::Raster;
use crate::writer;
use crate::{radar_day, radar_model, Result, SequencePlan};

/// Renders a polar scan (azimuth-major, `bins` per azimuth, `bin_m` each) as a square
/// Cartesian grey image of `size` pixels covering `±max_r` metres, forward up.
pub fn cartesian(
    scan: &RadarScan,
    bin_m: f64,
    max_r: f64,
    size: usize,
    clockwise: bool,
) -> Vec<u8> {
    let na = scan.azimuth_ns.len();
    let mut img = vec![0u8; size * size];
    for py in 0..size {
        for px in 0..size {
            // Image up = vehicle forward (x), image left = vehicle left (y).
            let fwd = (0.5 - (py as f64 + 0.5) / size as f64) * 2.0 * max_r;
            let left = (0.5 - (px as f64 + 0.5) / size as f64) * 2.0 * max_r;
            let r = fwd.hypot(left);
            let b = (r / bin_m) as usize;
            if b >= scan.bins {
                continue;
            }
            let az = (if clockwise { -left } else { left })
                .atan2(fwd)
                .rem_euclid(std::f64::consts::TAU);
            let a = ((az / std::f64::consts::TAU * na as f64) as usize).min(na - 1);
            let v = scan.data[a * scan.bins + b] as u32;
            img[py * size + px] = (v * 3).min(255) as u8;
        }
    }
    img
}

/// Writes `<preset>_radar.png`, `<preset>_lidar.png` and `<preset>_map.png` into `dir`.
pub fn write_previews(
    cfg: &SynthConfig,
    scene: &Scene,
    plans: &[SequencePlan],
    raster: &Raster,
    dir: &Path,
) -> Result<()> {
    writer::create_dir(dir)?;
    let name = scene.spec.preset.name();
    let Some(plan) = plans.get(1) else {
        return Ok(());
    };
    let model = radar_model(cfg, scene.spec.preset);
    let bin_m = if scene.spec.preset.is_robotcar() {
        cfg.radar.robotcar_bin_m
    } else {
        cfg.radar.mulran_bin_m
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    if let Some(&start) = plan.radar_starts.get(plan.radar_starts.len() / 2) {
        let scan = model.render(
            raster,
            &plan.timeline,
            plan.t0_ns,
            start,
            radar_day(cfg.seed, scene.spec.preset, plan.day),
            &mut rng,
        );
        let size = 800;
        let img = cartesian(&scan, bin_m, 100.0, size, model.clockwise());
        let rgb: Vec<u8> = img.iter().flat_map(|&v| [v, v, v]).collect();
        writer::write_png_rgb(
            &dir.join(format!("{name}_radar.png")),
            size as u32,
            size as u32,
            &rgb,
        )?;
    }
    // LiDAR top view, ±60 m, coloured by height.
    let lcfg = if scene.spec.preset.is_robotcar() {
        LidarConfig::hdl32e()
    } else {
        cfg.lidar.clone()
    };
    if let Some(&start) = plan.lidar_starts.get(plan.lidar_starts.len() / 2) {
        let pts = LidarModel::new(&lcfg).render(
            raster,
            &plan.timeline,
            plan.t0_ns,
            start,
            LidarDay {
                noise: 1.0,
                dropout: lcfg.dropout,
            },
            &mut rng,
        );
        let size = 800usize;
        let mut rgb = vec![0u8; size * size * 3];
        for p in &pts {
            let px = ((0.5 - p[1] as f64 / 120.0) * size as f64) as isize;
            let py = ((0.5 - p[0] as f64 / 120.0) * size as f64) as isize;
            if px < 0 || py < 0 || px >= size as isize || py >= size as isize {
                continue;
            }
            let h = ((p[2] as f64 + lcfg.height_m) / 15.0).clamp(0.0, 1.0);
            let i = (py as usize * size + px as usize) * 3;
            rgb[i] = (255.0 * h) as u8;
            rgb[i + 1] = (255.0 * (1.0 - (2.0 * h - 1.0).abs())) as u8;
            rgb[i + 2] = (255.0 * (1.0 - h)) as u8;
        }
        writer::write_png_rgb(
            &dir.join(format!("{name}_lidar.png")),
            size as u32,
            size as u32,
            &rgb,
        )?;
    }
    // Trajectory map: world reflectivity, both traversals, test circles.
    let pts: Vec<[f64; 2]> = plans
        .iter()
        .flat_map(|p| p.timeline.knots().iter().step_by(50).map(|k| [k.x, k.y]))
        .collect();
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &pts {
        x0 = x0.min(p[0] - 220.0);
        y0 = y0.min(p[1] - 220.0);
        x1 = x1.max(p[0] + 220.0);
        y1 = y1.max(p[1] + 220.0);
    }
    let size = 1000usize;
    let scale = ((x1 - x0).max(y1 - y0) / size as f64).max(0.25);
    let mut rgb = vec![0u8; size * size * 3];
    for py in 0..size {
        for px in 0..size {
            let x = x0 + (px as f64 + 0.5) * scale;
            let y = y1 - (py as f64 + 0.5) * scale;
            let c = raster.cell(x as f32, y as f32);
            let v = if c.top > 0 {
                90 + c.top.min(160)
            } else {
                c.refl / 3
            };
            let i = (py * size + px) * 3;
            rgb[i] = v;
            rgb[i + 1] = v;
            rgb[i + 2] = v;
        }
    }
    let mut dot = |x: f64, y: f64, col: [u8; 3]| {
        let px = ((x - x0) / scale) as isize;
        let py = ((y1 - y) / scale) as isize;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (qx, qy) = (px + dx, py + dy);
                if qx >= 0 && qy >= 0 && (qx as usize) < size && (qy as usize) < size {
                    let i = (qy as usize * size + qx as usize) * 3;
                    rgb[i..i + 3].copy_from_slice(&col);
                }
            }
        }
    };
    for (k, p) in plans.iter().enumerate() {
        let col = if k == 0 {
            [255, 60, 60]
        } else {
            [60, 160, 255]
        };
        for q in p.timeline.knots().iter().step_by(20) {
            dot(q.x, q.y, col);
        }
    }
    for c in test_circles(scene) {
        for i in 0..720 {
            let a = i as f64 / 720.0 * std::f64::consts::TAU;
            dot(
                c.0[0] + c.1 * a.cos(),
                c.0[1] + c.1 * a.sin(),
                [60, 220, 60],
            );
        }
    }
    writer::write_png_rgb(
        &dir.join(format!("{name}_map.png")),
        size as u32,
        size as u32,
        &rgb,
    )
}

/// The published test circles of a preset in its local frame (centre, radius).
pub fn test_circles(scene: &Scene) -> Vec<([f64; 2], f64)> {
    let o = scene.spec.origin;
    match scene.spec.preset {
        crate::Preset::Sejong => [
            (345090.0743, 4037591.323),
            (345090.483, 4044700.04),
            (350552.0308, 4041000.71),
            (349252.0308, 4044800.71),
        ]
        .iter()
        .map(|&(e, n)| ([e - o[0], n - o[1]], 500.0))
        .collect(),
        crate::Preset::Robotcar => [
            (5735712.768124, 620084.402381),
            (5735611.299219, 620540.270327),
            (5735237.358209, 620543.094379),
            (5734749.303802, 619932.693364),
        ]
        .iter()
        .map(|&(n, e)| ([e - o[0], n - o[1]], 200.0))
        .collect(),
        _ => Vec::new(),
    }
}
