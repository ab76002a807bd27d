//! Navtech-like scanning radar.
//!
//! Each azimuth is rendered at its own time (the vehicle moves during the 250 ms sweep):
//! several sub-rays across the beam march through the [`Raster`] one range bin at a time,
//! collecting `transmission × reflectivity` and losing energy in every cell they cross
//! (buildings stop them, fences and foliage let part through). The echo amplitude gets the
//! range-dependent gain (weak near range, fall-off far away), a little range blur,
//! multiplicative Rayleigh speckle, an exponential noise floor and the near-range ring, and
//! is written as `floor(20·log10(amplitude))` — the real sensors' pixel values are exactly
//! such integer-amplitude decibels (0, 6, 9, 12, 13, 15, ...).

use rand::RngCore;
use rand_chacha::ChaCha8Rng;

use crate::config::RadarConfig;
use crate::trajectory::Timeline;
use crate::world::{Raster, CELL_M};

/// Range at which the near-range sensitivity reduction halves the gain, metres.
const NEAR_GAIN_M: f64 = 9.0;
/// Noise and speckle are drawn every this many bins and interpolated in between.
const NOISE_STRIDE: usize = 3;
/// Per-bin decay of the range sidelobe tail behind strong returns.
const RANGE_TAIL: f32 = 0.9;
/// Spoke amplitude relative to the azimuth's strongest return (-80 dB).
const SPOKE_LEVEL: f32 = 0.0001;
/// Amplitudes below this are converted to decibels by table.
const DB_LUT_LEN: usize = 1 << 16;

/// One rendered sweep: `azimuths × bins` bytes, azimuth-major.
#[derive(Clone, Debug)]
pub struct RadarScan {
    pub bins: usize,
    pub data: Vec<u8>,
    /// Per-azimuth timestamps, nanoseconds.
    pub azimuth_ns: Vec<i64>,
    /// Per-azimuth encoder values (0..5600).
    pub encoder: Vec<u16>,
}

/// Day-specific sensor behaviour.
#[derive(Clone, Copy, Debug)]
pub struct RadarDay {
    /// Multiplies the signal amplitude.
    pub gain: f32,
    /// Multiplies the noise floor.
    pub noise: f32,
}

/// A radar with its lookup tables, for one bin layout.
#[derive(Clone, Debug)]
pub struct RadarModel {
    bins: usize,
    bin_m: f32,
    azimuths: usize,
    sweep_ns: i64,
    encoder_offset: u16,
    sub: Vec<(f32, f32)>,
    amp: [f32; 256],
    trans: [f32; 256],
    gain: Vec<f32>,
    noise: Vec<f32>,
    spoke_shape: Vec<f32>,
    ring: Vec<f32>,
    exp_table: Vec<f32>,
    rayleigh_table: Vec<f32>,
    db_lut: Vec<u8>,
    azimuth_sign: f64,
}

impl RadarModel {
    /// A model with `bins` range bins of `bin_m`; `encoder_offset` is the first azimuth's
    /// encoder value (7 for MulRan, 13 for RobotCar); `clockwise` is the rotation sense of
    /// increasing azimuths seen from above (MulRan: counter-clockwise; RobotCar: clockwise,
    /// as in the Oxford SDK).
    pub fn new(
        cfg: &RadarConfig,
        bins: usize,
        bin_m: f64,
        encoder_offset: u16,
        clockwise: bool,
    ) -> RadarModel {
        let sigma = cfg.beam_width_deg.to_radians() / 2.355;
        let k = cfg.sub_rays;
        let sub: Vec<(f32, f32)> = (0..k)
            .map(|j| {
                let off = if k == 1 {
                    0.0
                } else {
                    (j as f64 / (k - 1) as f64 - 0.5) * 2.6 * sigma
                };
                (off as f32, (-0.5 * (off / sigma).powi(2)).exp() as f32)
            })
            .collect();
        let wsum: f32 = sub.iter().map(|s| s.1).sum();
        let sub = sub.into_iter().map(|(o, w)| (o, w / wsum)).collect();
        let mut amp = [0f32; 256];
        let mut trans = [0f32; 256];
        let steps_per_cell = bin_m / CELL_M as f64;
        for v in 0..256 {
            amp[v] = (10f64.powf(v as f64 / 255.0 * cfg.reflectivity_span_db / 20.0) - 1.0) as f32;
            trans[v] = (1.0 - v as f64 / 256.0).powf(steps_per_cell) as f32;
        }
        let max_r = bins as f64 * bin_m;
        let gain = (0..bins)
            .map(|b| {
                let r = (b as f64 + 0.5) * bin_m;
                let fall = (cfg.gain_reference_m / r.max(1.0)).powf(cfg.gain_exponent);
                let near = r * r / (r * r + NEAR_GAIN_M * NEAR_GAIN_M);
                (fall * near) as f32
            })
            .collect();
        let noise = (0..bins)
            .map(|b| {
                let f = (b as f64 + 0.5) * bin_m / max_r;
                let near = (f * max_r / 25.0).min(1.0);
                (cfg.noise_scale * (0.2 + 0.8 * near) * (1.0 - 0.55 * f.powi(3))) as f32
            })
            .collect();
        let spoke_shape = (0..bins)
            .map(|b| (1.0 - 0.6 * (b as f64 / bins as f64)) as f32)
            .collect();
        let ring_len =
            ((cfg.ring_bins + cfg.ring_fade_bins) as f64 * 0.0595 / bin_m).round() as usize;
        let full = (cfg.ring_bins as f64 * 0.0595 / bin_m).round() as usize;
        let ring = (0..bins.min(ring_len.max(1)))
            .map(|b| {
                let f = if b < full {
                    1.0
                } else {
                    1.0 - (b - full) as f64 / (ring_len - full).max(1) as f64
                };
                10f64.powf(cfg.ring_db * f / 20.0) as f32 * f.max(0.0) as f32
            })
            .collect();
        let n = 1 << 16;
        let exp_table = (0..n)
            .map(|i| -((i as f64 + 0.5) / n as f64).ln() as f32)
            .collect();
        let rayleigh_table = (0..n)
            .map(|i| (-((i as f64 + 0.5) / n as f64).ln()).sqrt() as f32)
            .collect();
        let db_lut = (0..DB_LUT_LEN)
            .map(|a| {
                if a < 2 {
                    0
                } else {
                    (20.0 * (a as f64).log10()).floor().min(255.0) as u8
                }
            })
            .collect();
        RadarModel {
            azimuth_sign: if clockwise { -1.0 } else { 1.0 },
            db_lut,
            bins,
            bin_m: bin_m as f32,
            azimuths: cfg.azimuths,
            sweep_ns: (cfg.sweep_s * 1e9).round() as i64,
            encoder_offset,
            sub,
            amp,
            trans,
            gain,
            noise,
            spoke_shape,
            ring,
            exp_table,
            rayleigh_table,
        }
    }

    /// Whether increasing azimuths turn clockwise seen from above.
    pub fn clockwise(&self) -> bool {
        self.azimuth_sign < 0.0
    }

    /// Range bins per azimuth.
    pub fn bins(&self) -> usize {
        self.bins
    }

    /// Sweep duration, nanoseconds.
    pub fn sweep_ns(&self) -> i64 {
        self.sweep_ns
    }

    /// Renders the sweep starting at `start_ns` (the first azimuth's time); `t0_ns` is the
    /// timeline's time zero.
    pub fn render(
        &self,
        raster: &Raster,
        timeline: &Timeline,
        t0_ns: i64,
        start_ns: i64,
        day: RadarDay,
        rng: &mut ChaCha8Rng,
    ) -> RadarScan {
        let (na, nb) = (self.azimuths, self.bins);
        let mut data = vec![0u8; na * nb];
        let mut azimuth_ns = Vec::with_capacity(na);
        let mut encoder = Vec::with_capacity(na);
        let mut echo = vec![0f32; nb];
        let mut blurred = vec![0f32; nb];
        let step = 5600.0 / na as f64;
        for a in 0..na {
            let t_ns = start_ns + (a as i64 * self.sweep_ns) / na as i64;
            azimuth_ns.push(t_ns);
            let enc = ((self.encoder_offset as f64 + a as f64 * step).round() as u32 % 5600) as u16;
            encoder.push(enc);
            let theta = self.azimuth_sign * enc as f64 / 5600.0 * std::f64::consts::TAU;
            let pose = timeline.pose((t_ns - t0_ns) as f64 * 1e-9);
            echo.iter_mut().for_each(|e| *e = 0.0);
            for &(off, w) in &self.sub {
                let phi = pose.yaw + theta + off as f64;
                let (dy, dx) = phi.sin_cos();
                self.march(
                    raster,
                    [pose.x as f32, pose.y as f32],
                    [dx as f32, dy as f32],
                    w,
                    &mut echo,
                );
            }
            // Range blur (the range resolution is coarser than a bin) and the range
            // sidelobe tail that smears strong returns outwards.
            let mut tail = 0.0f32;
            for b in 0..nb {
                let l = echo[b.saturating_sub(1)];
                let r = echo[(b + 1).min(nb - 1)];
                let v = 0.25 * l + 0.5 * echo[b] + 0.25 * r;
                tail = tail * RANGE_TAIL + v * (1.0 - RANGE_TAIL);
                if tail < 1e-6 {
                    // Flush: a decaying tail would turn into slow subnormal floats.
                    tail = 0.0;
                }
                blurred[b] = v + tail;
            }
            // Phase noise of very strong returns lifts the whole azimuth (the bright
            // "spokes" of real scans).
            let peak = blurred
                .iter()
                .zip(&self.gain)
                .map(|(e, g)| e * g)
                .fold(0.0f32, f32::max)
                * day.gain;
            let spoke = peak * SPOKE_LEVEL;
            let row = &mut data[a * nb..(a + 1) * nb];
            let mut bits = 0u64;
            let mut left = 0;
            let mut draw = |rng: &mut ChaCha8Rng| -> usize {
                if left == 0 {
                    bits = rng.next_u64();
                    left = 4;
                }
                left -= 1;
                let v = (bits & 0xFFFF) as usize;
                bits >>= 16;
                v
            };
            // Noise and speckle are correlated over a few bins (the range resolution is
            // coarser than the bin size): fresh draws every NOISE_STRIDE bins, interpolated.
            let mut prev = (self.exp_table[draw(rng)], self.rayleigh_table[draw(rng)]);
            let mut b = 0;
            while b < nb {
                let next = (self.exp_table[draw(rng)], self.rayleigh_table[draw(rng)]);
                for j in 0..NOISE_STRIDE {
                    let k = b + j;
                    if k >= nb {
                        break;
                    }
                    let f = j as f32 / NOISE_STRIDE as f32;
                    let n = prev.0 + (next.0 - prev.0) * f;
                    let sp = prev.1 + (next.1 - prev.1) * f;
                    let sig = blurred[k] * self.gain[k] * day.gain;
                    let amp = sig * sp
                        + (self.noise[k] * day.noise + spoke * self.spoke_shape[k]) * n
                        + self.ring.get(k).copied().unwrap_or(0.0);
                    row[k] = if amp < DB_LUT_LEN as f32 {
                        self.db_lut[amp as usize]
                    } else {
                        (20.0 * amp.floor().log10()).floor().min(255.0) as u8
                    };
                }
                prev = next;
                b += NOISE_STRIDE;
            }
        }
        RadarScan {
            bins: nb,
            data,
            azimuth_ns,
            encoder,
        }
    }

    fn march(&self, raster: &Raster, origin: [f32; 2], dir: [f32; 2], w: f32, echo: &mut [f32]) {
        // Walk in cell units, caching the current tile (TILE = 64 = 1 << 6).
        const SHIFT: i32 = 6;
        const MASK: i32 = (1 << SHIFT) - 1;
        debug_assert_eq!(1usize << SHIFT, crate::world::TILE);
        let org = raster.origin();
        let inv = 1.0 / CELL_M;
        let step = self.bin_m * inv;
        let mut gx = (origin[0] - org[0]) * inv + dir[0] * 0.5 * step;
        let mut gy = (origin[1] - org[1]) * inv + dir[1] * 0.5 * step;
        let (dx, dy) = (dir[0] * step, dir[1] * step);
        let mut t = w;
        let mut cur = (i32::MIN, i32::MIN);
        let mut tile: Option<&[crate::world::Cell]> = None;
        for e in echo.iter_mut() {
            let (cx, cy) = (gx.floor() as i32, gy.floor() as i32);
            gx += dx;
            gy += dy;
            let key = (cx >> SHIFT, cy >> SHIFT);
            if key != cur {
                cur = key;
                tile = raster.tile(key.0, key.1);
            }
            let Some(cells) = tile else {
                continue;
            };
            let c = cells[(((cy & MASK) << SHIFT) | (cx & MASK)) as usize];
            *e += t * self.amp[c.refl as usize];
            t *= self.trans[c.atten as usize];
            if t < 2e-4 * w {
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{DayPlan, Route};
    use crate::world::{Material, Object, Presence, Shape};
    use rand::SeedableRng;

    fn setup() -> (Raster, Timeline) {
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
        let mut raster = Raster::around(route.points(), 210.0);
        // A wall 40 m north of the road, and one 80 m north behind it.
        for y in [40.0f32, 80.0] {
            raster.add(&Object {
                shape: Shape::Segment {
                    a: [-50.0, y],
                    b: [150.0, y],
                    half_w: 0.3,
                },
                material: Material::Building,
                bottom: 0.0,
                top: 10.0,
                refl_delta: 0,
                presence: Presence::Static,
            });
        }
        (raster, tl)
    }

    #[test]
    fn wall_appears_at_its_range_and_occludes_what_is_behind() {
        let (raster, tl) = setup();
        let cfg = RadarConfig::default();
        let m = RadarModel::new(&cfg, cfg.mulran_bins, cfg.mulran_bin_m, 7, false);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let scan = m.render(
            &raster,
            &tl,
            0,
            0,
            RadarDay {
                gain: 1.0,
                noise: 1.0,
            },
            &mut rng,
        );
        assert_eq!(scan.data.len(), 400 * 3360);
        assert_eq!(scan.encoder[0], 7);
        assert_eq!(scan.encoder[399], 5593);
        assert_eq!(scan.azimuth_ns[399], 399 * 250_000_000 / 400);
        // Azimuth 100 looks left (north, +90°) when the vehicle heads east.
        let row = &scan.data[100 * 3360..101 * 3360];
        // The wall is 40 m + 1.75 m north of the vehicle (right lane).
        let b_wall = (41.75 / cfg.mulran_bin_m) as usize;
        let peak = row[b_wall - 15..b_wall + 15].iter().copied().max().unwrap();
        let b_back = (81.75 / cfg.mulran_bin_m) as usize;
        let behind = row[b_back - 15..b_back + 15].iter().copied().max().unwrap();
        let between: f64 = row[b_wall + 100..b_back - 100]
            .iter()
            .map(|&v| v as f64)
            .sum::<f64>()
            / (b_back - b_wall - 200) as f64;
        assert!(peak > 55, "wall peak {peak}");
        assert!(behind < peak - 20, "occluded wall {behind} vs {peak}");
        assert!(between < 20.0, "noise floor {between}");
        // The near-range ring.
        assert!(row[0] >= 25, "ring {}", row[0]);
        // Looking right (south, azimuth 300) there is nothing: only noise.
        let south = &scan.data[300 * 3360..301 * 3360];
        assert!(south[500..].iter().all(|&v| v < 45));
    }
}
