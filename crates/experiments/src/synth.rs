//! `synth`: generate the synthetic world in the MulRan / RobotCar formats (crate `radarloc-sim`).
//!
//! [`run`] always (re)generates; [`ensure_synthetic`] generates only when `DIR/synth.json` is
//! missing or does not cover the request — the entry point for experiments that need the
//! synthetic default dataset (e.g. `train-radar` with no `--data-root`).

use std::path::Path;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
pub use radarloc_sim::{Manifest, Preset, Scale, Sensors, SimError, SynthConfig};

/// An indicatif bar behind the simulator's progress trait.
struct Bar(ProgressBar);

impl radarloc_sim::Progress for Bar {
    fn start(&self, total: u64) {
        self.0.set_length(total);
    }
    fn inc(&self, n: u64) {
        self.0.inc(n);
    }
    fn message(&self, msg: &str) {
        self.0.set_message(msg.to_string());
    }
}

/// Generates `cfg` into `out` with a progress bar; returns the manifest written.
pub fn run(cfg: &SynthConfig, out: &Path) -> radarloc_sim::Result<Manifest> {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} scans ({per_sec}, eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let manifest = radarloc_sim::generate(cfg, out, &Bar(bar.clone()))?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    let radar: usize = manifest.sequences.iter().map(|s| s.radar_scans).sum();
    let lidar: usize = manifest.sequences.iter().map(|s| s.lidar_scans).sum();
    log::info!(
        "synth: {} radar + {} LiDAR scans in {:.1} s ({:.1} scans/s) into {}",
        radar,
        lidar,
        secs,
        (radar + lidar) as f64 / secs.max(1e-9),
        out.display()
    );
    for s in &manifest.sequences {
        log::info!(
            "  {:<40} {:>6} radar {:>6} lidar {:>6} poses {:>8.1} s {:>8.0} m",
            s.name,
            s.radar_scans,
            s.lidar_scans,
            s.poses,
            s.duration_s,
            s.route_length_m
        );
    }
    Ok(manifest)
}

/// Generates `cfg` into `out` unless `out/synth.json` already covers it.
pub fn ensure_synthetic(cfg: &SynthConfig, out: &Path) -> radarloc_sim::Result<Manifest> {
    if let Some(m) = Manifest::read(out)? {
        if m.satisfies(cfg) {
            log::info!(
                "synthetic data in {} are up to date ({})",
                out.display(),
                radarloc_sim::MANIFEST_FILE
            );
            return Ok(m);
        }
        log::info!(
            "synthetic data in {} do not match the request: regenerating",
            out.display()
        );
    }
    run(cfg, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ensure_generates_once_then_reuses() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            presets: vec![Preset::Kaist],
            scale: Scale::Tiny,
            sensors: Sensors::parse("radar").unwrap(),
            ..SynthConfig::default()
        };
        let m = ensure_synthetic(&cfg, dir.path()).unwrap();
        assert_eq!(m.sequences.len(), 2);
        let manifest = dir.path().join(radarloc_sim::MANIFEST_FILE);
        let t0 = std::fs::metadata(&manifest).unwrap().modified().unwrap();
        let again = ensure_synthetic(&cfg, dir.path()).unwrap();
        assert_eq!(again, m);
        assert_eq!(
            std::fs::metadata(&manifest).unwrap().modified().unwrap(),
            t0
        );
        // Another seed does not match: regenerated.
        let other = SynthConfig { seed: 5, ..cfg };
        assert_eq!(ensure_synthetic(&other, dir.path()).unwrap().seed, 5);
    }
}
