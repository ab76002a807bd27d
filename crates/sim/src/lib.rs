//! radarloc-sim: a procedural, seeded world and radar / LiDAR simulators that write the real
//! MulRan and Oxford Radar RobotCar formats, so the whole pipeline runs with no dataset.
//!
//! # Model
//! - **World** ([`presets`], [`world`]): per preset a route through the real coordinate
//!   frame (UTM for the MulRan presets, the Oxford grid for RobotCar) with roads, side
//!   streets, buildings in rows, walls and fences, street lights, trees, parked cars,
//!   street clutter, off-road blocks and groves; `riverside` adds a river, an embankment
//!   and bridges with very regular street furniture (trees, poles and fences at exact
//!   spacing; since generator version 3 the trees of such rows vary in size by ±25 %). The `sejong` route starts outside the
//!   first published test circle and drives through it (training stretches outside, test
//!   stretches inside); the `robotcar` route crosses three published RobotCar circles.
//! - **Days** ([`trajectory`], [`presets::objects_for_day`]): traversal 1 is the map,
//!   traversal 2 the query. They differ in lateral offset (0–1.5 m), speed profile and
//!   stops, parked cars, moved and one-day objects, sensor gain and noise; the query drives
//!   one stretch in the opposite direction (U-turn, other lane) and back.
//! - **Raster**: objects are burnt once per traversal into a 2.5-D grid of 0.25 m cells
//!   (radar reflectivity and attenuation, obstacle bottom / top), tiles only near the route.
//! - **Radar** ([`radar`]): 400 azimuths, each at its own time during the 250 ms sweep,
//!   sub-rays across the ~1.8° beam marched through the grid with occlusion and partial
//!   see-through; range gain, speckle, noise floor, near-range ring; pixels are integer-
//!   amplitude decibels like the real sensors'.
//! - **LiDAR** ([`lidar`]): Ouster OS1-64 (64 × 1024, ±16.6°, 120 m, 1.8 m high) by grid
//!   ray casting, range noise and dropouts; optional Velodyne HDL-32E for RobotCar. One
//!   revolution in [`Scale::lidar_stride`] is written (`small`: every 2nd, Ouster at 5 Hz,
//!   1.25× as many scans as radar; `paper`: all, 10 Hz).
//! - **Quirks kept on purpose**: one empty Ouster scan per sequence, a pose gap (a few
//!   readings with no pose within 1 s, during the stop), a stretch standing still.
//!
//! Entry point: [`generate`]; what was written is recorded in [`Manifest`] (`synth.json`).

pub mod config;
pub mod error;
pub mod lidar;
pub mod manifest;
pub mod presets;
pub mod preview;
pub mod radar;
pub mod trajectory;
pub mod world;
pub mod writer;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

pub use config::{LidarConfig, Preset, RadarConfig, Scale, Sensors, SynthConfig};
pub use error::{Result, SimError};
pub use manifest::{config_fingerprint, Manifest, SequenceEntry, GENERATOR_VERSION, MANIFEST_FILE};

use lidar::{LidarDay, LidarModel};
use presets::{PresetSpec, Scene};
use radar::{RadarDay, RadarModel};
use trajectory::{DayPlan, Stop, Timeline};
use world::Raster;
use writer::PoseRow;

/// Timing of one traversal's sensors and poses (all in ns).
#[derive(Clone, Debug)]
pub struct SequencePlan {
    pub preset: Preset,
    pub day: usize,
    pub name: String,
    pub t0_ns: i64,
    pub timeline: Timeline,
    /// Start of every radar sweep.
    pub radar_starts: Vec<i64>,
    /// Start of every LiDAR revolution.
    pub lidar_starts: Vec<i64>,
    /// Index into `lidar_starts` of the deliberately empty scan.
    pub empty_lidar: Option<usize>,
    /// Pose timestamps (10 Hz MulRan, 50 Hz RobotCar), with the gap left out.
    pub pose_times: Vec<i64>,
    /// The pose gap `[from, to)`.
    pub gap_ns: (i64, i64),
}

struct ScaleParams {
    standstill_s: f64,
    gap_s: f64,
    stops_per_km: f64,
    uturn_s: f64,
}

fn scale_params(scale: Scale) -> ScaleParams {
    match scale {
        Scale::Tiny => ScaleParams {
            standstill_s: 2.0,
            gap_s: 2.6,
            stops_per_km: 0.0,
            uturn_s: 2.0,
        },
        Scale::Small => ScaleParams {
            standstill_s: 5.0,
            gap_s: 2.4,
            stops_per_km: 0.4,
            uturn_s: 5.0,
        },
        Scale::Paper => ScaleParams {
            standstill_s: 20.0,
            gap_s: 2.4,
            stops_per_km: 1.5,
            uturn_s: 5.0,
        },
    }
}

fn mix(seed: u64, parts: &[u64]) -> u64 {
    let mut h = seed ^ 0x243F_6A88_85A3_08D3;
    for &p in parts {
        h ^= p
            .wrapping_add(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(h << 6)
            .wrapping_add(h >> 2);
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 31;
    }
    h
}

/// The driving plan of `day` on a route of length `len`.
pub fn day_plan(spec: &PresetSpec, len: f64, day: usize, scale: Scale, seed: u64) -> DayPlan {
    let sp = scale_params(scale);
    let mut rng = ChaCha8Rng::seed_from_u64(mix(seed, &[spec.preset as u64, day as u64, 1]));
    let pieces = if day == 0 {
        vec![(0.0, len)]
    } else {
        let within = spec.reverse_within_m.map_or(len, |m| m.min(len));
        let s1 = spec.reverse.0 * within;
        let s2 = (s1 + (spec.reverse.1 * within).min(400.0)).min(len);
        vec![(0.0, s2), (s2, s1), (s1, len)]
    };
    let mut stops = vec![Stop {
        s: len * if day == 0 { 0.3 } else { 0.4 },
        dwell_s: sp.standstill_s,
    }];
    let n = (sp.stops_per_km * len / 1000.0).round() as usize;
    for _ in 0..n {
        stops.push(Stop {
            s: rng.random_range(0.05 * len..0.95 * len),
            dwell_s: rng.random_range(2.0..6.0),
        });
    }
    let cruise = spec.cruise
        * if day == 0 {
            1.0
        } else {
            rng.random_range(0.85..1.15)
        };
    DayPlan {
        pieces,
        stops,
        cruise,
        speed_variation: rng.random_range(0.12..0.25),
        lateral: if day == 0 {
            (0.2, 0.15, 400.0)
        } else {
            (0.75, 0.6, 300.0)
        },
        phases: (
            rng.random_range(0.0..std::f64::consts::TAU),
            rng.random_range(0.0..std::f64::consts::TAU),
        ),
        uturn_s: sp.uturn_s,
    }
}

/// Plans the sensors of one traversal.
pub fn plan_sequence(scene: &Scene, day: usize, cfg: &SynthConfig) -> SequencePlan {
    let spec = &scene.spec;
    let sp = scale_params(cfg.scale);
    let plan = day_plan(spec, scene.route.length(), day, cfg.scale, cfg.seed);
    let timeline = Timeline::drive(&scene.route, &plan);
    let mut rng = ChaCha8Rng::seed_from_u64(mix(cfg.seed, &[spec.preset as u64, day as u64, 2]));
    let t0 = spec.start_ns[day.min(1)];
    let dur_ns = (timeline.duration() * 1e9) as i64;
    let sweep = (cfg.radar.sweep_s * 1e9).round() as i64;
    let mut radar_starts = Vec::new();
    let mut t = t0 + 200_000_000;
    while t + sweep <= t0 + dur_ns {
        // Start on a whole microsecond so RobotCar names equal the first azimuth's time.
        radar_starts.push((t + rng.random_range(-40_000i64..40_000)) / 1000 * 1000);
        t += sweep;
    }
    let lsweep = if spec.preset.is_robotcar() {
        (LidarConfig::hdl32e().sweep_s * 1e9) as i64
    } else {
        (cfg.lidar.sweep_s * 1e9).round() as i64
    };
    let mut lidar_starts = Vec::new();
    let mut t = t0 + 137_000_000;
    let mut k = 0usize;
    while t + lsweep <= t0 + dur_ns {
        if k.is_multiple_of(cfg.scale.lidar_stride()) {
            lidar_starts.push(
                t / 1000 * 1000
                    + rng.random_range(0..1000) * if spec.preset.is_robotcar() { 0 } else { 1 },
            );
        }
        k += 1;
        t += lsweep;
    }
    let empty_lidar = if lidar_starts.len() > 3 {
        Some(lidar_starts.len() / 3)
    } else {
        None
    };
    // The pose gap lies in the deliberate stand-still (GNSS outages at a stop): readings in
    // its middle have no pose within 1 s, but the positions of the readings around it do
    // not jump by the distance driven during the gap (a hole of tens of metres in the map).
    let centre_s = timeline
        .longest_standstill()
        .map(|(a, b)| 0.5 * (a + b))
        .unwrap_or(timeline.duration() * 0.62);
    let gap0 = t0 + ((centre_s - 0.5 * sp.gap_s).max(0.0) * 1e9) as i64;
    let gap_ns = (gap0, gap0 + (sp.gap_s * 1e9) as i64);
    let pose_dt: i64 = if spec.preset.is_robotcar() {
        20_000_000
    } else {
        100_000_000
    };
    let mut pose_times = Vec::new();
    let mut t = t0;
    while t <= t0 + dur_ns {
        if t < gap_ns.0 || t >= gap_ns.1 {
            pose_times.push(t);
        }
        t += pose_dt;
    }
    SequencePlan {
        preset: spec.preset,
        day,
        name: spec.preset.sequences()[day.min(1)].to_string(),
        t0_ns: t0,
        timeline,
        radar_starts,
        lidar_starts,
        empty_lidar,
        pose_times,
        gap_ns,
    }
}

/// Builds the raster of `scene` as it is on `day`.
pub fn day_raster(scene: &Scene, day: usize, seed: u64) -> Raster {
    let radius = 205.0;
    let mut raster = Raster::around(scene.route.points(), radius);
    let layout = scene.spec.layout_at(0.0).clone();
    raster.fill_terrain(presets::terrain(
        &layout,
        mix(seed, &[scene.spec.preset as u64, 3]),
        day,
    ));
    for o in presets::objects_for_day(
        &scene.objects,
        day,
        mix(seed, &[scene.spec.preset as u64, 4]),
    ) {
        raster.add(&o);
    }
    raster
}

/// Progress of [`generate`]: scans written so far and in total.
pub trait Progress: Sync {
    /// Called once with the total number of scans before any is rendered.
    fn start(&self, total: u64);
    /// Called after each written scan.
    fn inc(&self, n: u64);
    /// A short phase description ("Sejong01: rasterising").
    fn message(&self, msg: &str);
}

/// A [`Progress`] that reports nothing.
#[derive(Debug, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn start(&self, _total: u64) {}
    fn inc(&self, _n: u64) {}
    fn message(&self, _msg: &str) {}
}

fn prepare_out(out: &Path, sequences: &[String]) -> Result<()> {
    writer::create_dir(out)?;
    let has_manifest = out.join(MANIFEST_FILE).exists();
    let entries: Vec<PathBuf> = std::fs::read_dir(out)
        .map_err(|source| SimError::Read {
            path: out.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    if !has_manifest {
        // A folder that is not ours must be empty (or hold only an earlier, interrupted
        // run of ours: folders named like our sequences).
        let known = |p: &PathBuf| {
            p.file_name()
                .and_then(|n| n.to_str())
                .map(|n| Preset::ALL.iter().any(|pr| pr.sequences().contains(&n)) || n == "preview")
                .unwrap_or(false)
        };
        if !entries.iter().all(known) {
            return Err(SimError::ForeignOutput {
                path: out.to_path_buf(),
            });
        }
    } else {
        let m = out.join(MANIFEST_FILE);
        std::fs::remove_file(&m).map_err(|source| SimError::Write { path: m, source })?;
    }
    for name in sequences {
        let p = out.join(name);
        if p.exists() {
            std::fs::remove_dir_all(&p).map_err(|source| SimError::Write { path: p, source })?;
        }
    }
    Ok(())
}

/// The pose rows written for `plan` (real-frame coordinates).
pub fn pose_rows(plan: &SequencePlan, spec: &PresetSpec) -> Vec<PoseRow> {
    plan.pose_times
        .iter()
        .map(|&t| {
            let ts = (t - plan.t0_ns) as f64 * 1e-9;
            let p = plan.timeline.pose(ts);
            PoseRow {
                t_ns: t,
                easting: spec.origin[0] + p.x,
                northing: spec.origin[1] + p.y,
                altitude: spec.altitude + 0.002 * p.x,
                yaw: p.yaw,
                velocity: plan.timeline.velocity(ts),
            }
        })
        .collect()
}

/// Generates every preset of `cfg` into `out` (layout of the real datasets, see the crate
/// docs) and writes `out/synth.json` last.
pub fn generate(cfg: &SynthConfig, out: &Path, progress: &dyn Progress) -> Result<Manifest> {
    cfg.validate()?;
    let scenes: Vec<Scene> = cfg
        .presets
        .iter()
        .map(|&p| {
            presets::build_scene_for(presets::spec(p), cfg.scale, cfg.seed, cfg.evaluation_only)
        })
        .collect();
    let plans: Vec<Vec<SequencePlan>> = scenes
        .iter()
        .map(|s| (0..2).map(|d| plan_sequence(s, d, cfg)).collect())
        .collect();
    let names: Vec<String> = plans.iter().flatten().map(|p| p.name.clone()).collect();
    prepare_out(out, &names)?;
    let total: usize = plans
        .iter()
        .flatten()
        .map(|p| {
            let radar = if cfg.sensors.radar || cfg.sensors.oxford_form {
                p.radar_starts.len()
            } else {
                0
            };
            let lidar = if (p.preset.is_robotcar() && cfg.sensors.velodyne)
                || (!p.preset.is_robotcar() && cfg.sensors.lidar)
            {
                p.lidar_starts.len()
            } else {
                0
            };
            radar + lidar
        })
        .sum();
    progress.start(total as u64);
    let mut sequences = Vec::new();
    for (scene, plans) in scenes.iter().zip(&plans) {
        for plan in plans {
            progress.message(&format!("{}: rasterising", plan.name));
            let raster = day_raster(scene, plan.day, cfg.seed);
            log::debug!(
                "{}: {} tiles, {} MB raster",
                plan.name,
                raster.tile_count(),
                raster.bytes() >> 20
            );
            progress.message(&plan.name);
            let entry = write_sequence(cfg, scene, plan, &raster, out, progress)?;
            sequences.push(entry);
            if cfg.preview && plan.day == 1 {
                preview::write_previews(cfg, scene, plans, &raster, &out.join("preview"))?;
            }
        }
    }
    let manifest = Manifest {
        generator: "radarloc-sim".to_string(),
        version: GENERATOR_VERSION,
        scale: cfg.scale,
        seed: cfg.seed,
        presets: cfg.presets.clone(),
        sensors: cfg.sensors,
        config_hash: manifest::config_fingerprint(cfg),
        lidar_stride: cfg.scale.lidar_stride(),
        evaluation_only: cfg.evaluation_only,
        sequences,
    };
    manifest.write(out)?;
    Ok(manifest)
}

/// Day-specific radar behaviour.
pub fn radar_day(seed: u64, preset: Preset, day: usize) -> RadarDay {
    let mut rng = ChaCha8Rng::seed_from_u64(mix(seed, &[preset as u64, day as u64, 5]));
    if day == 0 {
        RadarDay {
            gain: 1.0,
            noise: 1.0,
        }
    } else {
        RadarDay {
            gain: 10f32.powf(rng.random_range(-1.5f32..1.5) / 20.0),
            noise: rng.random_range(0.85..1.2),
        }
    }
}

/// The radar model of a preset's format.
pub fn radar_model(cfg: &SynthConfig, preset: Preset) -> RadarModel {
    if preset.is_robotcar() {
        let mut rc = cfg.radar.clone();
        // The CTS350-X's near-range ring is wider (about 1.5 m) and brighter.
        rc.ring_bins = 20;
        rc.ring_fade_bins = 15;
        rc.ring_db = 40.0;
        // It is also a little more sensitive than the CIR204-H (brighter returns and floor).
        rc.reflectivity_span_db += 5.0;
        rc.noise_scale *= 1.25;
        RadarModel::new(&rc, rc.robotcar_bins, rc.robotcar_bin_m, 13, true)
    } else {
        RadarModel::new(
            &cfg.radar,
            cfg.radar.mulran_bins,
            cfg.radar.mulran_bin_m,
            7,
            false,
        )
    }
}

fn write_sequence(
    cfg: &SynthConfig,
    scene: &Scene,
    plan: &SequencePlan,
    raster: &Raster,
    out: &Path,
    progress: &dyn Progress,
) -> Result<SequenceEntry> {
    let spec = &scene.spec;
    let robotcar = spec.preset.is_robotcar();
    let dir = out.join(&plan.name);
    writer::create_dir(&dir)?;
    let rows = pose_rows(plan, spec);
    if robotcar {
        writer::create_dir(&dir.join("gps"))?;
        writer::write_robotcar_ins(&dir.join("gps").join("ins.csv"), &rows)?;
    } else {
        writer::write_mulran_poses(&dir.join("global_pose.csv"), &rows)?;
    }
    let failed = AtomicBool::new(false);
    let mut radar_scans = 0;
    if cfg.sensors.radar || cfg.sensors.oxford_form {
        let model = radar_model(cfg, spec.preset);
        let rday = radar_day(cfg.seed, spec.preset, plan.day);
        let polar = if robotcar {
            dir.join("radar")
        } else {
            dir.join("polar")
        };
        let oxford = dir.join("polar_oxford_form");
        if cfg.sensors.radar || robotcar {
            writer::create_dir(&polar)?;
        }
        if cfg.sensors.oxford_form && !robotcar {
            writer::create_dir(&oxford)?;
        }
        plan.radar_starts
            .par_iter()
            .enumerate()
            .try_for_each(|(k, &start)| -> Result<()> {
                if failed.load(Ordering::Relaxed) {
                    return Ok(());
                }
                let mut rng = ChaCha8Rng::seed_from_u64(mix(
                    cfg.seed,
                    &[spec.preset as u64, plan.day as u64, 6, k as u64],
                ));
                let scan = model.render(raster, &plan.timeline, plan.t0_ns, start, rday, &mut rng);
                let r = (|| {
                    if robotcar {
                        let name = format!("{}.png", scan.azimuth_ns[0] / 1000);
                        writer::write_oxford_form(&polar.join(name), &scan, true)
                    } else {
                        let name = format!("{}.png", scan.azimuth_ns[scan.azimuth_ns.len() - 1]);
                        if cfg.sensors.radar {
                            writer::write_mulran_polar(&polar.join(&name), &scan)?;
                        }
                        if cfg.sensors.oxford_form {
                            writer::write_oxford_form(&oxford.join(&name), &scan, false)?;
                        }
                        Ok(())
                    }
                })();
                if r.is_err() {
                    failed.store(true, Ordering::Relaxed);
                }
                progress.inc(1);
                r
            })?;
        radar_scans = plan.radar_starts.len();
        if robotcar {
            let ts: Vec<i64> = plan.radar_starts.iter().map(|t| t / 1000).collect();
            writer::write_radar_timestamps(&dir.join("radar.timestamps"), &ts)?;
        }
    }
    let mut lidar_scans = 0;
    let lidar_on = if robotcar {
        cfg.sensors.velodyne
    } else {
        cfg.sensors.lidar
    };
    if lidar_on {
        let lcfg = if robotcar {
            LidarConfig::hdl32e()
        } else {
            cfg.lidar.clone()
        };
        let model = LidarModel::new(&lcfg);
        let ldir = if robotcar {
            dir.join("velodyne_left")
        } else {
            dir.join("Ouster")
        };
        writer::create_dir(&ldir)?;
        let mut drng =
            ChaCha8Rng::seed_from_u64(mix(cfg.seed, &[spec.preset as u64, plan.day as u64, 7]));
        let lday = if plan.day == 0 {
            LidarDay {
                noise: 1.0,
                dropout: lcfg.dropout,
            }
        } else {
            LidarDay {
                noise: drng.random_range(0.8..1.4),
                dropout: lcfg.dropout * drng.random_range(0.5..2.0),
            }
        };
        plan.lidar_starts
            .par_iter()
            .enumerate()
            .try_for_each(|(k, &start)| -> Result<()> {
                if failed.load(Ordering::Relaxed) {
                    return Ok(());
                }
                let name = if robotcar {
                    format!("{}.bin", start / 1000)
                } else {
                    format!("{start}.bin")
                };
                let path = ldir.join(name);
                let r = if plan.empty_lidar == Some(k) {
                    // The real data have broken, empty scans: keep one on purpose.
                    writer::write_file(&path, &[])
                } else {
                    let mut rng = ChaCha8Rng::seed_from_u64(mix(
                        cfg.seed,
                        &[spec.preset as u64, plan.day as u64, 8, k as u64],
                    ));
                    let pts =
                        model.render(raster, &plan.timeline, plan.t0_ns, start, lday, &mut rng);
                    if robotcar {
                        writer::write_planar_bin(&path, &pts)
                    } else {
                        writer::write_interleaved_bin(&path, &pts)
                    }
                };
                if r.is_err() {
                    failed.store(true, Ordering::Relaxed);
                }
                progress.inc(1);
                r
            })?;
        lidar_scans = plan.lidar_starts.len();
    }
    Ok(SequenceEntry {
        preset: spec.preset,
        name: plan.name.clone(),
        format: if robotcar { "robotcar" } else { "mulran" }.to_string(),
        day: plan.day,
        radar_scans,
        lidar_scans,
        poses: rows.len(),
        duration_s: (plan.timeline.duration() * 1000.0).round() / 1000.0,
        route_length_m: scene.route.length(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_writes_more_lidar_than_radar_scans() {
        let cfg = SynthConfig {
            presets: vec![Preset::Kaist],
            scale: Scale::Small,
            ..SynthConfig::default()
        };
        let scene = presets::build_scene(presets::spec(Preset::Kaist), cfg.scale, cfg.seed);
        for day in 0..2 {
            let plan = plan_sequence(&scene, day, &cfg);
            // Ouster 10 Hz, every 2nd revolution kept; radar 4 Hz: 5 / 4 = 1.25.
            let ratio = plan.lidar_starts.len() as f64 / plan.radar_starts.len() as f64;
            assert!((1.2..1.3).contains(&ratio), "day {day}: ratio {ratio}");
            let gaps: Vec<i64> = plan.lidar_starts.windows(2).map(|w| w[1] - w[0]).collect();
            assert!(
                gaps.iter()
                    .all(|&g| (199_990_000..=200_010_000).contains(&g)),
                "day {day}: LiDAR period {:?}",
                &gaps[..3]
            );
        }
    }
}
