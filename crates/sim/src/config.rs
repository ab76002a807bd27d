//! Generation settings: presets, scales, sensors and the sensor models' constants.

use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};

/// A synthetic world mirroring one of the paper's evaluation sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Long mixed urban / suburban route with training area and circular test regions (MulRan format).
    Sejong,
    /// Dense campus with distinct buildings (MulRan format).
    Kaist,
    /// Open river road with few, repetitive structures — the hardest (MulRan format).
    Riverside,
    /// Dense city centre (Oxford Radar RobotCar format).
    Robotcar,
}

impl Preset {
    /// Every preset, in generation order.
    pub const ALL: [Preset; 4] = [
        Preset::Sejong,
        Preset::Kaist,
        Preset::Riverside,
        Preset::Robotcar,
    ];

    /// The lower-case name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Sejong => "sejong",
            Preset::Kaist => "kaist",
            Preset::Riverside => "riverside",
            Preset::Robotcar => "robotcar",
        }
    }

    /// Parses one name; `all` is handled by [`Preset::parse_list`].
    pub fn parse(name: &str) -> Result<Preset> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == name.trim().to_ascii_lowercase())
            .ok_or_else(|| SimError::UnknownName {
                what: "preset",
                name: name.to_string(),
                expected: "sejong, kaist, riverside, robotcar, all",
            })
    }

    /// Parses `all` or a comma-separated list of preset names.
    pub fn parse_list(list: &str) -> Result<Vec<Preset>> {
        if list.trim().eq_ignore_ascii_case("all") {
            return Ok(Preset::ALL.to_vec());
        }
        let mut out = Vec::new();
        for name in list.split(',').filter(|s| !s.trim().is_empty()) {
            let p = Preset::parse(name)?;
            if !out.contains(&p) {
                out.push(p);
            }
        }
        if out.is_empty() {
            return Err(SimError::UnknownName {
                what: "preset",
                name: list.to_string(),
                expected: "sejong, kaist, riverside, robotcar, all",
            });
        }
        Ok(out)
    }

    /// Whether this preset is written in the Oxford Radar RobotCar layout.
    pub fn is_robotcar(self) -> bool {
        self == Preset::Robotcar
    }

    /// The sequence (MulRan) or traversal (RobotCar) folder names, map first.
    pub fn sequences(self) -> [&'static str; 2] {
        match self {
            Preset::Sejong => ["Sejong01", "Sejong02"],
            Preset::Kaist => ["KAIST01", "KAIST02"],
            Preset::Riverside => ["Riverside01", "Riverside02"],
            Preset::Robotcar => [
                "2019-01-15-13-06-37-radar-oxford-10k",
                "2019-01-18-14-14-42-radar-oxford-10k",
            ],
        }
    }
}

/// How much data to generate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    /// A few seconds of driving per traversal, for tests.
    Tiny,
    /// The main job's default dataset (minutes on 2 cores, under 3 GB).
    Small,
    /// Scan counts like the paper's table.
    Paper,
}

impl Scale {
    /// The lower-case name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Scale::Tiny => "tiny",
            Scale::Small => "small",
            Scale::Paper => "paper",
        }
    }

    /// One LiDAR revolution in this many is written (Ouster at 10 Hz, HDL-32E at 20 Hz):
    /// `tiny` every 5th, `small` every 2nd (Ouster 5 Hz: 1.25× as many LiDAR as radar scans,
    /// so MinkLoc has ~1 000 training scans and `compare-radar-lidar`'s subsampled LiDAR
    /// row really subsamples), `paper` every one (10 Hz, 2.5× radar as in MulRan).
    /// Recorded in the manifest: data written at another rate are regenerated.
    pub fn lidar_stride(self) -> usize {
        match self {
            Scale::Tiny => 5,
            Scale::Small => 2,
            Scale::Paper => 1,
        }
    }

    /// Parses `tiny`, `small` or `paper`.
    pub fn parse(name: &str) -> Result<Scale> {
        match name.trim().to_ascii_lowercase().as_str() {
            "tiny" => Ok(Scale::Tiny),
            "small" => Ok(Scale::Small),
            "paper" => Ok(Scale::Paper),
            _ => Err(SimError::UnknownName {
                what: "scale",
                name: name.to_string(),
                expected: "tiny, small, paper",
            }),
        }
    }
}

/// Which sensors to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensors {
    /// Radar scans (`polar/` or RobotCar `radar/`).
    pub radar: bool,
    /// MulRan's `polar_oxford_form/` copy of every radar scan (with per-azimuth metadata).
    pub oxford_form: bool,
    /// Ouster OS1-64 scans (`Ouster/`, MulRan presets only).
    pub lidar: bool,
    /// Velodyne HDL-32E scans (`velodyne_left/`, RobotCar preset only).
    pub velodyne: bool,
}

impl Default for Sensors {
    fn default() -> Self {
        Sensors {
            radar: true,
            oxford_form: false,
            lidar: true,
            velodyne: false,
        }
    }
}

impl Sensors {
    /// Parses a comma-separated list of `radar`, `oxford`, `lidar`, `velodyne` (or `all`).
    pub fn parse(list: &str) -> Result<Sensors> {
        let mut s = Sensors {
            radar: false,
            oxford_form: false,
            lidar: false,
            velodyne: false,
        };
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name.to_ascii_lowercase().as_str() {
                "radar" => s.radar = true,
                "oxford" | "oxford_form" | "polar_oxford_form" => s.oxford_form = true,
                "lidar" | "ouster" => s.lidar = true,
                "velodyne" => s.velodyne = true,
                "all" => {
                    s = Sensors {
                        radar: true,
                        oxford_form: true,
                        lidar: true,
                        velodyne: true,
                    }
                }
                _ => {
                    return Err(SimError::UnknownName {
                        what: "sensor",
                        name: name.to_string(),
                        expected: "radar, oxford, lidar, velodyne, all",
                    })
                }
            }
        }
        if !(s.radar || s.oxford_form || s.lidar || s.velodyne) {
            return Err(SimError::UnknownName {
                what: "sensor list",
                name: list.to_string(),
                expected: "radar, oxford, lidar, velodyne, all",
            });
        }
        Ok(s)
    }
}

/// Navtech radar model constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadarConfig {
    /// Azimuths per sweep.
    pub azimuths: usize,
    /// Sweep duration in seconds (4 Hz rotation).
    pub sweep_s: f64,
    /// MulRan (CIR204-H) range bins.
    pub mulran_bins: usize,
    /// MulRan bin size in metres (200 m / 3360).
    pub mulran_bin_m: f64,
    /// RobotCar (CTS350-X) range bins.
    pub robotcar_bins: usize,
    /// RobotCar bin size in metres (SDK value).
    pub robotcar_bin_m: f64,
    /// Horizontal beam width (full width at half maximum), degrees.
    pub beam_width_deg: f64,
    /// Sub-rays traced across the beam per azimuth.
    pub sub_rays: usize,
    /// Reflectivity-to-amplitude span: a cell reflectivity of 255 is this many dB above 0.
    pub reflectivity_span_db: f64,
    /// Range at which the range-dependent gain is 1 (metres).
    pub gain_reference_m: f64,
    /// Exponent of the amplitude fall-off with range beyond the reference.
    pub gain_exponent: f64,
    /// Scale of the exponential noise-floor amplitude in mid range.
    pub noise_scale: f64,
    /// Near-range ring: bins at full strength.
    pub ring_bins: usize,
    /// Near-range ring: bins over which it fades out.
    pub ring_fade_bins: usize,
    /// Near-range ring level in dB (pixel value).
    pub ring_db: f64,
}

impl Default for RadarConfig {
    fn default() -> Self {
        RadarConfig {
            azimuths: 400,
            sweep_s: 0.25,
            mulran_bins: 3360,
            mulran_bin_m: 200.0 / 3360.0,
            robotcar_bins: 3768,
            robotcar_bin_m: 0.0432,
            beam_width_deg: 1.8,
            sub_rays: 5,
            reflectivity_span_db: 106.0,
            gain_reference_m: 40.0,
            gain_exponent: 0.45,
            noise_scale: 3.0,
            ring_bins: 5,
            ring_fade_bins: 5,
            ring_db: 28.0,
        }
    }
}

/// Ray-cast LiDAR model constants (Ouster OS1-64 by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    /// Laser beams (rows).
    pub beams: usize,
    /// Columns per revolution.
    pub columns: usize,
    /// Highest beam elevation, degrees.
    pub fov_up_deg: f64,
    /// Lowest beam elevation, degrees.
    pub fov_down_deg: f64,
    /// Maximum range, metres.
    pub max_range_m: f64,
    /// Sensor height above the ground, metres.
    pub height_m: f64,
    /// Standard deviation of the range noise, metres.
    pub range_noise_m: f64,
    /// Probability that a return is dropped.
    pub dropout: f64,
    /// Revolution duration in seconds (10 Hz).
    pub sweep_s: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        LidarConfig {
            beams: 64,
            columns: 1024,
            fov_up_deg: 16.6,
            fov_down_deg: -16.6,
            max_range_m: 120.0,
            height_m: 1.8,
            range_noise_m: 0.02,
            dropout: 0.02,
            sweep_s: 0.1,
        }
    }
}

impl LidarConfig {
    /// Velodyne HDL-32E as mounted on the RobotCar (written planar to `velodyne_left/`).
    pub fn hdl32e() -> LidarConfig {
        LidarConfig {
            beams: 32,
            columns: 1084,
            fov_up_deg: 10.67,
            fov_down_deg: -30.67,
            max_range_m: 100.0,
            height_m: 2.0,
            range_noise_m: 0.02,
            dropout: 0.02,
            sweep_s: 0.05,
        }
    }
}

/// Everything `generate` needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    /// Presets to generate.
    pub presets: Vec<Preset>,
    /// Amount of data.
    pub scale: Scale,
    /// Master seed: world, trajectories and sensor noise derive from it.
    pub seed: u64,
    /// Sensors to write.
    pub sensors: Sensors,
    /// Also write preview PNGs (`DIR/preview/`).
    pub preview: bool,
    /// Drive only the evaluated part of each route (at `small` scale: each preset's
    /// `small_eval`; Sejong leaves out its training road): for a world used only for
    /// evaluation, such as the unseen world of the experiments.
    pub evaluation_only: bool,
    /// Radar model.
    pub radar: RadarConfig,
    /// MulRan LiDAR model (Ouster OS1-64).
    pub lidar: LidarConfig,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            presets: Preset::ALL.to_vec(),
            scale: Scale::Small,
            seed: 0,
            sensors: Sensors::default(),
            preview: false,
            evaluation_only: false,
            radar: RadarConfig::default(),
            lidar: LidarConfig::default(),
        }
    }
}

impl SynthConfig {
    /// Checks the ranges of the model constants.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, reason: &str| {
            Err(SimError::Config {
                field,
                reason: reason.to_string(),
            })
        };
        if self.presets.is_empty() {
            return bad("presets", "at least one preset is needed");
        }
        let r = &self.radar;
        if r.azimuths == 0 || r.azimuths > 5600 {
            return bad("radar.azimuths", "must be in 1..=5600");
        }
        if r.mulran_bins == 0 || r.robotcar_bins == 0 {
            return bad("radar.*_bins", "must be positive");
        }
        if !(r.mulran_bin_m > 0.0 && r.robotcar_bin_m > 0.0) {
            return bad("radar.*_bin_m", "must be positive and finite");
        }
        if r.sub_rays == 0 || r.sub_rays > 64 {
            return bad("radar.sub_rays", "must be in 1..=64");
        }
        if !(r.sweep_s > 0.0 && r.sweep_s < 10.0) {
            return bad("radar.sweep_s", "must be in (0, 10) s");
        }
        if !(r.beam_width_deg > 0.0 && r.beam_width_deg < 45.0) {
            return bad("radar.beam_width_deg", "must be in (0, 45)");
        }
        if !(r.noise_scale >= 0.0 && r.gain_reference_m > 0.0 && r.gain_exponent.is_finite()) {
            return bad(
                "radar.noise_scale / gain_*",
                "must be finite, noise >= 0, reference > 0",
            );
        }
        {
            let (field, l) = ("lidar", &self.lidar);
            if l.beams == 0 || l.columns == 0 {
                return bad(field, "beams and columns must be positive");
            }
            if !(l.fov_up_deg > l.fov_down_deg && l.max_range_m > 0.0 && l.sweep_s > 0.0) {
                return bad(field, "needs fov_up > fov_down, max_range > 0, sweep > 0");
            }
            if !(0.0..1.0).contains(&l.dropout) || l.range_noise_m.is_nan() || l.range_noise_m < 0.0
            {
                return bad(field, "dropout must be in [0, 1) and range noise >= 0");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names_and_lists() {
        assert_eq!(Preset::parse_list("all").unwrap().len(), 4);
        assert_eq!(
            Preset::parse_list("kaist,sejong,kaist").unwrap(),
            vec![Preset::Kaist, Preset::Sejong]
        );
        let err = Preset::parse_list("kaist,mars").unwrap_err().to_string();
        assert!(err.contains("mars"), "{err}");
        assert_eq!(Scale::parse("Small").unwrap(), Scale::Small);
        assert!(Scale::parse("huge").is_err());
        let s = Sensors::parse("radar").unwrap();
        assert!(s.radar && !s.lidar && !s.oxford_form);
        assert!(Sensors::parse("radar,sonar").is_err());
        assert!(Sensors::parse("").is_err());
    }

    #[test]
    fn config_defaults_validate_and_bad_values_fail() {
        SynthConfig::default().validate().unwrap();
        let mut c = SynthConfig::default();
        c.radar.sub_rays = 0;
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("radar.sub_rays"), "{err}");
        let partial: SynthConfig = serde_json::from_str(r#"{"seed": 7, "scale": "tiny"}"#).unwrap();
        assert_eq!(partial.seed, 7);
        assert_eq!(partial.radar.azimuths, 400);
        assert!(serde_json::from_str::<SynthConfig>(r#"{"sede": 7}"#).is_err());
    }
}
