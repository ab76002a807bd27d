//! Spinning LiDAR (Ouster OS1-64 by default, Velodyne HDL-32E for RobotCar) by ray casting.
//!
//! Rays march through the 2.5-D [`Raster`] with a grid traversal (Amanatides–Woo): a cell
//! stops a ray when the ray's height over the cell overlaps the cell's `[bottom, top]`
//! (foliage and fences only with probability `2.5 · atten / 255`), otherwise the ray ends on the
//! flat ground or leaves the range. Each column is cast from the pose at its own time.
//! Points are in the sensor frame (x forward, y left, z up); no-return beams are omitted.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::config::LidarConfig;
use crate::trajectory::Timeline;
use crate::world::{Raster, CELL_M, HEIGHT_Q};

/// A LiDAR model with its beam table.
#[derive(Clone, Debug)]
pub struct LidarModel {
    cfg: LidarConfig,
    elev: Vec<(f32, f32)>,
}

/// Day-specific sensor behaviour.
#[derive(Clone, Copy, Debug)]
pub struct LidarDay {
    pub noise: f32,
    pub dropout: f64,
}

impl LidarModel {
    pub fn new(cfg: &LidarConfig) -> LidarModel {
        let n = cfg.beams;
        let elev = (0..n)
            .map(|i| {
                let f = if n == 1 {
                    0.5
                } else {
                    i as f64 / (n - 1) as f64
                };
                let e = (cfg.fov_up_deg + (cfg.fov_down_deg - cfg.fov_up_deg) * f).to_radians();
                (e.cos() as f32, e.sin() as f32)
            })
            .collect();
        LidarModel {
            cfg: cfg.clone(),
            elev,
        }
    }

    /// Revolution duration, nanoseconds.
    pub fn sweep_ns(&self) -> i64 {
        (self.cfg.sweep_s * 1e9).round() as i64
    }

    /// Casts one revolution starting at `start_ns`: points `[x, y, z, intensity]`.
    pub fn render(
        &self,
        raster: &Raster,
        timeline: &Timeline,
        t0_ns: i64,
        start_ns: i64,
        day: LidarDay,
        rng: &mut ChaCha8Rng,
    ) -> Vec<[f32; 4]> {
        let cols = self.cfg.columns;
        let mut out = Vec::with_capacity(cols * self.cfg.beams);
        let sigma = (self.cfg.range_noise_m as f32 * day.noise).max(0.0);
        let noise = Normal::new(0.0f32, sigma.max(1e-6)).ok();
        let sweep = self.sweep_ns();
        for c in 0..cols {
            let t_ns = start_ns + (c as i64 * sweep) / cols as i64;
            let pose = timeline.pose((t_ns - t0_ns) as f64 * 1e-9);
            let az = c as f64 / cols as f64 * std::f64::consts::TAU;
            let (sa, ca) = (az.sin() as f32, az.cos() as f32);
            let (sw, cw) = ((pose.yaw + az).sin() as f32, (pose.yaw + az).cos() as f32);
            for &(ce, se) in &self.elev {
                let Some((range, refl)) = self.cast(
                    raster,
                    [pose.x as f32, pose.y as f32],
                    [cw * ce, sw * ce, se],
                    rng,
                ) else {
                    continue;
                };
                if rng.random_bool(day.dropout.clamp(0.0, 1.0)) {
                    continue;
                }
                let r = range + noise.map(|n| n.sample(rng)).unwrap_or(0.0);
                let intensity = refl as f32 * rng.random_range(0.8f32..1.2);
                out.push([r * ce * ca, r * ce * sa, r * se, intensity]);
            }
        }
        out
    }

    /// Range and reflectivity of the first surface along `dir` (unit 3-D vector, world frame).
    fn cast(
        &self,
        raster: &Raster,
        o: [f32; 2],
        dir: [f32; 3],
        rng: &mut ChaCha8Rng,
    ) -> Option<(f32, u8)> {
        let h = self.cfg.height_m as f32;
        let max_r = self.cfg.max_range_m as f32;
        let t_ground = if dir[2] < -1e-6 {
            h / -dir[2]
        } else {
            f32::INFINITY
        };
        let t_max = max_r.min(t_ground);
        let top_limit = raster.max_top;
        let org = raster.origin();
        // Grid coordinates in cell units.
        let gx = (o[0] - org[0]) / CELL_M;
        let gy = (o[1] - org[1]) / CELL_M;
        let (mut cx, mut cy) = (gx.floor() as i32, gy.floor() as i32);
        let hx = dir[0] / CELL_M; // cells per metre of ray, x
        let hy = dir[1] / CELL_M;
        let step_x = if hx > 0.0 { 1 } else { -1 };
        let step_y = if hy > 0.0 { 1 } else { -1 };
        let dt_x = if hx.abs() > 1e-9 {
            1.0 / hx.abs()
        } else {
            f32::INFINITY
        };
        let dt_y = if hy.abs() > 1e-9 {
            1.0 / hy.abs()
        } else {
            f32::INFINITY
        };
        let mut next_x = if dt_x.is_infinite() {
            f32::INFINITY
        } else if hx > 0.0 {
            ((cx + 1) as f32 - gx) * dt_x
        } else {
            (gx - cx as f32) * dt_x
        };
        let mut next_y = if dt_y.is_infinite() {
            f32::INFINITY
        } else if hy > 0.0 {
            ((cy + 1) as f32 - gy) * dt_y
        } else {
            (gy - cy as f32) * dt_y
        };
        let mut t_in = 0.0f32;
        // Skip the vehicle's own cell.
        let mut first = true;
        while t_in < t_max {
            let t_out = next_x.min(next_y).min(t_max);
            if !first {
                let cell = raster.cell_at(cx, cy);
                if cell.top > 0 {
                    let (zb, zt) = (
                        cell.bottom as f32 * HEIGHT_Q - h,
                        cell.top as f32 * HEIGHT_Q - h,
                    );
                    let (z0, z1) = (t_in * dir[2], t_out * dir[2]);
                    let (lo, hi) = (z0.min(z1), z0.max(z1));
                    if hi >= zb && lo <= zt {
                        let t_hit = if (zb..=zt).contains(&z0) {
                            t_in
                        } else if z0 > zt {
                            zt / dir[2]
                        } else {
                            zb / dir[2]
                        };
                        // Light is stopped more easily than radar: 2.5 × the radar attenuation.
                        let p = (cell.atten as u32 * 5 / 2).min(255);
                        if p >= 255 || (rng.random::<u8>() as u32) < p {
                            return Some((t_hit.max(t_in), cell.refl));
                        }
                    }
                }
            }
            first = false;
            if dir[2] > 0.0 && t_in * dir[2] > top_limit - h {
                return None;
            }
            t_in = t_out;
            if next_x < next_y {
                cx += step_x;
                next_x += dt_x;
            } else {
                cy += step_y;
                next_y += dt_y;
            }
        }
        if t_ground <= max_r {
            let g = raster.cell(o[0] + dir[0] * t_ground, o[1] + dir[1] * t_ground);
            Some((t_ground, g.refl / 2))
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{DayPlan, Route};
    use crate::world::{Material, Object, Presence, Shape};
    use rand::SeedableRng;

    #[test]
    fn ground_and_wall_points_are_where_they_should_be() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let route = Route::from_waypoints(&[[0.0, 0.0], [100.0, 0.0]], (0.0, 0.0), 0.0, &mut rng);
        let plan = DayPlan {
            pieces: vec![(0.0, 100.0)],
            stops: vec![],
            cruise: 10.0,
            speed_variation: 0.0,
            lateral: (0.0, 0.0, 100.0),
            phases: (0.0, 0.0),
            uturn_s: 1.0,
        };
        let tl = Timeline::drive(&route, &plan);
        let mut raster = Raster::around(route.points(), 130.0);
        raster.add(&Object {
            shape: Shape::Segment {
                a: [-50.0, 20.0],
                b: [150.0, 20.0],
                half_w: 0.5,
            },
            material: Material::Building,
            bottom: 0.0,
            top: 15.0,
            refl_delta: 0,
            presence: Presence::Static,
        });
        let cfg = LidarConfig {
            range_noise_m: 0.0,
            ..LidarConfig::default()
        };
        let m = LidarModel::new(&cfg);
        let pts = m.render(
            &raster,
            &tl,
            0,
            0,
            LidarDay {
                noise: 0.0,
                dropout: 0.0,
            },
            &mut rng,
        );
        assert!(pts.len() > 30_000 && pts.len() <= 65_536, "{}", pts.len());
        // Ground points lie 1.8 m below the sensor.
        let ground = pts.iter().filter(|p| p[2] < -1.7).count();
        assert!(pts
            .iter()
            .filter(|p| p[2] < -1.7 && p[1] < 19.0)
            .all(|p| (p[2] + 1.8).abs() < 0.01));
        assert!(pts.iter().all(|p| p[2] > -1.81));
        assert!(ground > 10_000);
        // The wall: 20 m - 0.5 m half width + 1.75 m lane offset = 21.25 m to the left.
        let wall: Vec<_> = pts.iter().filter(|p| p[1] > 15.0 && p[2] > -1.7).collect();
        assert!(!wall.is_empty());
        let bad: Vec<_> = wall
            .iter()
            .filter(|p| (p[1] - 21.25).abs() >= 0.3)
            .collect();
        assert!(
            bad.len() * 200 < wall.len(),
            "{} of {}: {:?}",
            bad.len(),
            wall.len(),
            bad.first()
        );
        // Nothing is above the 15 m wall top.
        assert!(pts.iter().all(|p| p[2] < 15.0 - 1.8 + 0.01));
    }
}
