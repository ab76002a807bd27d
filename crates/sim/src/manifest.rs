//! `DIR/synth.json`: what was generated, so a caller can tell whether the data exist and
//! match what it needs. Written last: a folder without it is incomplete.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::{Preset, Scale, Sensors, SynthConfig};
use crate::error::{Result, SimError};

/// Bumped whenever the generator's output changes for the same seed.
pub const GENERATOR_VERSION: u32 = 1;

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
    pub sequences: Vec<SequenceEntry>,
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

    /// Whether this dataset holds what `cfg` would generate (same version, scale and seed,
    /// every requested preset and sensor present).
    pub fn satisfies(&self, cfg: &SynthConfig) -> bool {
        let s = &self.sensors;
        let w = &cfg.sensors;
        self.version == GENERATOR_VERSION
            && self.scale == cfg.scale
            && self.seed == cfg.seed
            && cfg.presets.iter().all(|p| self.presets.contains(p))
            && (s.radar || !w.radar)
            && (s.lidar || !w.lidar)
            && (s.oxford_form || !w.oxford_form)
            && (s.velodyne || !w.velodyne)
    }
}
