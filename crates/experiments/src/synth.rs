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

/// Why `out` must be (re)generated for `cfg`: `None` when `out/synth.json` covers the
/// request; otherwise the reason, e.g. "it was written by generator version 1, this is
/// version 2" for data made by an older simulator, or a missing / unreadable manifest.
pub fn regeneration_reason(cfg: &SynthConfig, out: &Path) -> Option<String> {
    match Manifest::read(out) {
        Ok(Some(m)) => m.mismatch(cfg),
        Ok(None) => Some(format!("there is no {}", radarloc_sim::MANIFEST_FILE)),
        Err(e) => Some(format!("its manifest cannot be used ({e})")),
    }
}

/// Generates `cfg` into `out` unless `out/synth.json` already covers it (same generator
/// version and config fingerprint, scale, seed, presets and sensors). Data made by an older
/// generator or with other model constants are regenerated, with the reason logged.
pub fn ensure_synthetic(cfg: &SynthConfig, out: &Path) -> radarloc_sim::Result<Manifest> {
    match regeneration_reason(cfg, out) {
        None => {
            if let Ok(Some(m)) = Manifest::read(out) {
                log::info!(
                    "synthetic data in {} are up to date ({})",
                    out.display(),
                    radarloc_sim::MANIFEST_FILE
                );
                return Ok(m);
            }
        }
        Some(reason) => {
            if out.join(radarloc_sim::MANIFEST_FILE).exists() {
                log::warn!(
                    "synthetic data in {}: regenerating because {reason}",
                    out.display()
                );
            }
        }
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

    fn rewrite_manifest(dir: &Path, edit: impl Fn(&mut serde_json::Value)) {
        let path = dir.join(radarloc_sim::MANIFEST_FILE);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        edit(&mut v);
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }

    #[test]
    fn data_of_an_older_generator_or_other_models_are_regenerated() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            presets: vec![Preset::Riverside],
            scale: Scale::Tiny,
            sensors: Sensors::parse("radar").unwrap(),
            ..SynthConfig::default()
        };
        assert_eq!(
            regeneration_reason(&cfg, dir.path()).unwrap(),
            "there is no synth.json"
        );
        let fresh = ensure_synthetic(&cfg, dir.path()).unwrap();
        assert_eq!(fresh.version, radarloc_sim::GENERATOR_VERSION);
        assert_eq!(fresh.config_hash, radarloc_sim::config_fingerprint(&cfg));
        assert_eq!(regeneration_reason(&cfg, dir.path()), None);
        let scan_dir = dir.path().join("Riverside01").join("polar");
        let scans = std::fs::read_dir(&scan_dir).unwrap().count();
        assert!(scans > 10, "{scans} scans");

        // A manifest as the version-1 generator wrote it: no fingerprint field.
        rewrite_manifest(dir.path(), |v| {
            v["version"] = 1.into();
            v.as_object_mut().unwrap().remove("config_hash");
        });
        // A stale scan of the old generator that must not survive regeneration.
        std::fs::write(scan_dir.join("1.png"), b"old").unwrap();
        let reason = regeneration_reason(&cfg, dir.path()).unwrap();
        assert!(
            reason.contains("generator version 1")
                && reason.contains(&format!("version {}", radarloc_sim::GENERATOR_VERSION)),
            "{reason}"
        );
        let again = ensure_synthetic(&cfg, dir.path()).unwrap();
        assert_eq!(again, fresh);
        assert!(!scan_dir.join("1.png").exists());
        assert_eq!(std::fs::read_dir(&scan_dir).unwrap().count(), scans);

        // Same version, other radar model constants (or preset worlds): fingerprint differs.
        let louder = SynthConfig {
            radar: radarloc_sim::RadarConfig {
                noise_scale: 4.0,
                ..radarloc_sim::RadarConfig::default()
            },
            ..cfg.clone()
        };
        let reason = regeneration_reason(&louder, dir.path()).unwrap();
        assert!(reason.contains("config fingerprint"), "{reason}");
        let m = ensure_synthetic(&louder, dir.path()).unwrap();
        assert_eq!(m.config_hash, radarloc_sim::config_fingerprint(&louder));
        assert_ne!(m.config_hash, fresh.config_hash);

        // A corrupt manifest is a reason too, not a dead end.
        std::fs::write(dir.path().join(radarloc_sim::MANIFEST_FILE), "{ not json").unwrap();
        let reason = regeneration_reason(&louder, dir.path()).unwrap();
        assert!(reason.contains("cannot be used"), "{reason}");
        assert_eq!(ensure_synthetic(&louder, dir.path()).unwrap(), m);
    }
}
