//! `DIR/synth.json`: what was generated, so a caller can tell whether the data exist and
//! match what it needs. Written last: a folder without it is incomplete.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::{Preset, Scale, Sensors, SynthConfig};
use crate::error::{Result, SimError};

/// Bumped whenever the generator's code changes its output for the same seed and config
/// (version 2: calibrated worlds — Sejong new town and longer test stretch, open riverside,
/// shorter pose gap; version 3: the trees of regular rows vary in size; version 4: Sejong's
/// `small` route runs on through 5.5 km of training road after the first test region).
pub const GENERATOR_VERSION: u32 = 4;

/// The manifest's file name.
pub const MANIFEST_FILE: &str = "synth.json";

/// One written sequence / traversal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceEntry {
    pub preset: Preset,
    /// Folder name under the output directory.
    pub name: String,
    /// `mulran` or `robotcar`.
    pub format: String,
    /// 0 = map traversal, 1 = query traversal.
    pub day: usize,
    pub radar_scans: usize,
    pub lidar_scans: usize,
    pub poses: usize,
    pub duration_s: f64,
    pub route_length_m: f64,
}

/// The content of `synth.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub generator: String,
    pub version: u32,
    pub scale: Scale,
    pub seed: u64,
    pub presets: Vec<Preset>,
    pub sensors: Sensors,
    /// [`config_fingerprint`] of the generating config: sensor model constants and preset
    /// worlds. Empty in manifests written before it existed (they never match).
    #[serde(default)]
    pub config_hash: String,
    /// One LiDAR revolution in this many was written ([`Scale::lidar_stride`]). 0 in
    /// manifests written before it was recorded (at `small`: every 20th); a dataset with
    /// LiDAR matches a LiDAR request only at the stride its scale has now. (Recorded here
    /// rather than by bumping [`GENERATOR_VERSION`]: radar-only data are unchanged by it and
    /// stay valid.)
    #[serde(default)]
    pub lidar_stride: usize,
    /// Written with [`SynthConfig::evaluation_only`] (the evaluated route parts only).
    #[serde(default)]
    pub evaluation_only: bool,
    pub sequences: Vec<SequenceEntry>,
}

/// A stable fingerprint (FNV-1a 64, hex) of everything besides the code that fixes the
/// generator's output: the radar and LiDAR model constants and every preset's world
/// description (waypoints, zones and their layouts, scale spans, timing).
pub fn config_fingerprint(cfg: &SynthConfig) -> String {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01B3);
        }
    };
    eat(serde_json::to_string(&cfg.radar)
        .unwrap_or_default()
        .as_bytes());
    eat(serde_json::to_string(&cfg.lidar)
        .unwrap_or_default()
        .as_bytes());
    for p in Preset::ALL {
        eat(format!("{:?}", crate::presets::spec(p)).as_bytes());
    }
    format!("{h:016x}")
}

impl Manifest {
    /// Reads `dir/synth.json`; `Ok(None)` when it does not exist.
    pub fn read(dir: &Path) -> Result<Option<Manifest>> {
        let path = dir.join(MANIFEST_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|source| SimError::Read {
            path: path.clone(),
            source,
        })?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| SimError::Manifest {
                path,
                reason: e.to_string(),
            })
    }

    /// Writes `dir/synth.json`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(MANIFEST_FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| SimError::Manifest {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        crate::writer::write_file(&path, text.as_bytes())
    }

    /// Whether this dataset holds what `cfg` would generate (same generator version, config
    /// fingerprint, scale and seed, every requested preset and sensor present).
    pub fn satisfies(&self, cfg: &SynthConfig) -> bool {
        self.mismatch(cfg).is_none()
    }

    /// Why this dataset does not hold what `cfg` would generate (`None` when it does), in
    /// words for a log line ("regenerating because ...").
    pub fn mismatch(&self, cfg: &SynthConfig) -> Option<String> {
        if self.version != GENERATOR_VERSION {
            return Some(format!(
                "it was written by generator version {}, this is version {GENERATOR_VERSION}",
                self.version
            ));
        }
        let want = config_fingerprint(cfg);
        if self.config_hash != want {
            return Some(format!(
                "its sensor models / preset worlds differ (config fingerprint {:?}, now {want:?})",
                self.config_hash
            ));
        }
        if self.scale != cfg.scale {
            return Some(format!(
                "it holds scale {}, {} was requested",
                self.scale.name(),
                cfg.scale.name()
            ));
        }
        if self.seed != cfg.seed {
            return Some(format!(
                "it was made with seed {}, {} was requested",
                self.seed, cfg.seed
            ));
        }
        let wants_lidar = cfg.sensors.lidar || cfg.sensors.velodyne;
        let stride = cfg.scale.lidar_stride();
        if wants_lidar && self.lidar_stride != stride {
            let had = match self.lidar_stride {
                0 => "an unrecorded LiDAR rate (older manifest)".to_string(),
                n => format!("one LiDAR revolution in {n}"),
            };
            return Some(format!(
                "it holds {had}, scale {} now writes one in {stride}",
                cfg.scale.name()
            ));
        }
        if self.evaluation_only != cfg.evaluation_only {
            return Some(if self.evaluation_only {
                "it holds the evaluated route parts only, the full routes were requested".into()
            } else {
                "it holds the full routes, the evaluated parts only were requested".into()
            });
        }
        if let Some(p) = cfg.presets.iter().find(|p| !self.presets.contains(p)) {
            return Some(format!("preset {} is missing", p.name()));
        }
        let (s, w) = (&self.sensors, &cfg.sensors);
        for (have, want, name) in [
            (s.radar, w.radar, "radar"),
            (s.lidar, w.lidar, "lidar"),
            (s.oxford_form, w.oxford_form, "oxford"),
            (s.velodyne, w.velodyne, "velodyne"),
        ] {
            if want && !have {
                return Some(format!("sensor {name} is missing"));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest_of(cfg: &SynthConfig) -> Manifest {
        Manifest {
            generator: "radarloc-sim".into(),
            version: GENERATOR_VERSION,
            scale: cfg.scale,
            seed: cfg.seed,
            presets: cfg.presets.clone(),
            sensors: cfg.sensors,
            config_hash: config_fingerprint(cfg),
            lidar_stride: cfg.scale.lidar_stride(),
            evaluation_only: cfg.evaluation_only,
            sequences: Vec::new(),
        }
    }

    #[test]
    fn an_evaluation_only_world_does_not_serve_a_full_request() {
        let full = SynthConfig::default();
        let eval = SynthConfig {
            evaluation_only: true,
            ..SynthConfig::default()
        };
        assert_eq!(manifest_of(&full).mismatch(&full), None);
        assert!(manifest_of(&eval)
            .mismatch(&full)
            .unwrap()
            .contains("evaluated route parts only"));
        assert!(manifest_of(&full).mismatch(&eval).is_some());
    }

    #[test]
    fn lidar_data_of_another_rate_do_not_match_but_radar_only_requests_do() {
        let cfg = SynthConfig {
            presets: vec![Preset::Kaist],
            scale: Scale::Small,
            sensors: Sensors::parse("radar,lidar").unwrap(),
            ..SynthConfig::default()
        };
        let m = manifest_of(&cfg);
        assert_eq!(m.mismatch(&cfg), None);

        // Written at the former `small` rate (every 20th revolution).
        let old = Manifest {
            lidar_stride: 20,
            ..m.clone()
        };
        let reason = old.mismatch(&cfg).unwrap();
        assert_eq!(
            reason,
            "it holds one LiDAR revolution in 20, scale small now writes one in 2"
        );
        // The same data serve a radar-only request: the radar scans do not depend on it.
        let radar_only = SynthConfig {
            sensors: Sensors::parse("radar").unwrap(),
            ..cfg.clone()
        };
        assert_eq!(old.mismatch(&radar_only), None);

        // A manifest from before the field existed reads back with 0 and does not match.
        let mut v = serde_json::to_value(&m).unwrap();
        v.as_object_mut().unwrap().remove("lidar_stride");
        let read: Manifest = serde_json::from_value(v).unwrap();
        assert_eq!(read.lidar_stride, 0);
        let reason = read.mismatch(&cfg).unwrap();
        assert!(reason.contains("unrecorded LiDAR rate"), "{reason}");
        assert_eq!(read.mismatch(&radar_only), None);
    }
}
