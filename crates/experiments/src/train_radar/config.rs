//! The configuration of `train-radar` (paper defaults in every section's `Default`;
//! `configs/radarloc.toml`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use radarloc_metric::TrainerConfig;
use radarloc_polar::{NormalizeConfig, RadarAugmentConfig, NETWORK_SIZE};
use radarloc_radar_net::{RadarLocConfig, Vgg16NetVladConfig};
use radarloc_retrieval::{PlotConfig, RecallConfig, ScanContextConfig};

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::prepare::PrepareConfig;
use crate::splits::ValidationConfig;
use crate::synth::Scale;

const EXPERIMENT: &str = "train-radar";

/// Network input size (downsampled further from the prepared 384 × 128 images when
/// smaller; RadarLoc needs multiples of its size multiple, 32).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputConfig {
    /// Azimuth columns.
    pub width: usize,
    /// Range rows.
    pub height: usize,
    /// Apply the training roll to the prepared 384-column image before it is downsampled
    /// to the input, so that a roll is any multiple of 360° / 384 (sub-column at a smaller
    /// input, area-interpolated). `false`: roll the downsampled input by whole input
    /// columns.
    pub roll_before_resize: bool,
    /// Azimuth phase canonicalisation (our addition beyond the paper, default off): roll
    /// every network input, in training (after the augmentation roll and flip) and in
    /// evaluation, by its canonical phase modulo the network's width stride (RadarLoc 32,
    /// VGG-16 16 input columns; `radarloc_polar::canonicalize_azimuth_phase_in_place`, at
    /// the input resolution). The network is exactly invariant to rolls by multiples of
    /// its stride, so its descriptors become exactly invariant to every integer column
    /// roll of the input (not to rotations of the raw scan by other angles). Stored in the
    /// run's `config.toml`, so a run's weights are always embedded the same way.
    pub canonical_phase: bool,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            width: NETWORK_SIZE.width,
            height: NETWORK_SIZE.height,
            roll_before_resize: true,
            canonical_phase: false,
        }
    }
}

/// Which learned radar model `train-radar` trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RadarModelKind {
    /// RadarLoc (`[model]`).
    #[default]
    Radarloc,
    /// The VGG-16/NetVLAD baseline (`[vgg]`).
    Vgg16Netvlad,
}

impl RadarModelKind {
    /// Every kind, in the order of the report tables.
    pub const ALL: [RadarModelKind; 2] = [RadarModelKind::Vgg16Netvlad, RadarModelKind::Radarloc];

    /// The name of its rows in the reports.
    pub fn method_name(self) -> &'static str {
        match self {
            RadarModelKind::Radarloc => "RadarLoc",
            RadarModelKind::Vgg16Netvlad => "VGG-16/NetVLAD",
        }
    }

    /// The command-line / config spelling (`radarloc`, `vgg16-netvlad`).
    pub fn name(self) -> &'static str {
        match self {
            RadarModelKind::Radarloc => "radarloc",
            RadarModelKind::Vgg16Netvlad => "vgg16-netvlad",
        }
    }

    /// Parses [`RadarModelKind::name`].
    pub fn parse(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| ExperimentError::UnknownName {
                what: "model",
                name: s.to_string(),
                expected: "radarloc, vgg16-netvlad",
            })
    }
}

/// The synthetic default dataset (used when no data root is given), and the unseen world
/// every method is also evaluated on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticConfig {
    /// Scale of the generated world.
    pub scale: Scale,
    /// Seed of the world.
    pub seed: u64,
    /// Folder under the repository root.
    pub folder: String,
    /// Seed of the unseen world: the same presets and scale with another world seed,
    /// evaluated after training and never used to train, validate or tune (`None`: no
    /// unseen world).
    pub unseen_seed: Option<u64>,
    /// Folder of the unseen world under the repository root.
    pub unseen_folder: String,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            scale: Scale::Small,
            seed: 0,
            folder: "data/synthetic-small".into(),
            unseen_seed: None,
            unseen_folder: "data/synthetic-small-unseen".into(),
        }
    }
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadarEvalConfig {
    /// Recall@N protocol (5 / 10 m, N ≤ 25, 20 m query filter).
    pub recall: RecallConfig,
    /// ScanContext re-ranking.
    pub scan_context: ScanContextConfig,
    /// Descriptor batch size.
    pub batch_size: usize,
    /// Seed of the random query rotations.
    pub rotation_seed: u64,
    /// Evaluate with randomly rotated queries: each query's raw polar scan is rotated by a
    /// uniformly random whole number of its azimuths (0–399 of 400), then downsampled, for
    /// every method.
    pub rotated_queries: bool,
    /// Also evaluate with queries rolled by a random whole number of columns of the
    /// prepared 384-column image (an extra row; with `canonical_phase` a learned model is
    /// exactly invariant to it by construction).
    pub column_rotation: bool,
    /// Plot size.
    pub plot: PlotConfig,
}

impl Default for RadarEvalConfig {
    fn default() -> Self {
        Self {
            recall: RecallConfig::default(),
            scan_context: ScanContextConfig::default(),
            batch_size: 16,
            rotation_seed: 1,
            rotated_queries: true,
            column_rotation: false,
            plot: PlotConfig::default(),
        }
    }
}

/// Configuration of `train-radar` (paper defaults, every section's own `Default`;
/// `configs/radarloc.toml`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainRadarConfig {
    /// Which network to train (`radarloc` or `vgg16-netvlad`).
    pub network: RadarModelKind,
    /// RadarLoc network.
    pub model: RadarLocConfig,
    /// VGG-16/NetVLAD network.
    pub vgg: Vgg16NetVladConfig,
    /// Trainer: epochs, loss, optimiser, schedule, sampler.
    pub train: TrainerConfig,
    /// Training augmentation.
    pub augment: RadarAugmentConfig,
    /// Image normalisation.
    pub normalize: NormalizeConfig,
    /// Network input size.
    pub input: InputConfig,
    /// `prepare` settings (readers, tuples, evaluation sets).
    pub prepare: PrepareConfig,
    /// The validation stretch held out of the training split (its loss is logged each
    /// epoch; its Recall is reported after training and is what defaults are chosen on).
    pub validation: ValidationConfig,
    /// Evaluation.
    pub eval: RadarEvalConfig,
    /// Synthetic default dataset.
    pub synthetic: SyntheticConfig,
    /// Use at most this many training readings (0: all), taken evenly along the list
    /// (after the validation stretch is held out).
    pub max_train_readings: usize,
    /// Baseline trained beside RadarLoc in the same run (`[baseline]`; default: none).
    pub baseline: BaselineConfig,
}

impl ExperimentConfig for TrainRadarConfig {}

/// The VGG-16/NetVLAD baseline trained in the same run as RadarLoc (`[baseline]`), so that
/// every table of the run holds Ring key, ScanContext, VGG-16/NetVLAD and RadarLoc.
///
/// The baseline's network, input, trainer, augmentation and normalisation come from its
/// own config file; its data, validation, evaluation and seed are the run's (the
/// `[synthetic]`, `[prepare]`, `[validation]`, `[eval]`, `train.seed` and `train.progress`
/// of the RadarLoc config replace the file's), so both models are trained on readings of
/// the same split and evaluated on the same sets and rotations. It is trained after
/// RadarLoc into the run's `vgg16-netvlad/` folder; a resumed run resumes it from there
/// and retrains neither model past the epochs it already has.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaselineConfig {
    /// Config file of the VGG-16/NetVLAD baseline, relative to the repository root (or
    /// absolute); `None`: no baseline.
    pub vgg16_netvlad: Option<PathBuf>,
    /// Training readings of the baseline (0: all; `None`: the run's
    /// `max_train_readings`), taken evenly along the training split.
    pub max_train_readings: Option<usize>,
}

/// The baseline's folder inside a run folder.
pub const BASELINE_DIR: &str = "vgg16-netvlad";

fn bad(message: String) -> ExperimentError {
    ExperimentError::InvalidConfig {
        experiment: EXPERIMENT,
        message,
    }
}

impl TrainRadarConfig {
    /// Checks what can be checked before any data is read.
    pub fn validate(&self) -> Result<()> {
        self.train.validate()?;
        self.augment.validate()?;
        self.normalize.validate()?;
        self.eval.recall.validate()?;
        self.validation.validate(EXPERIMENT)?;
        let i = self.input;
        let m = match self.network {
            RadarModelKind::Radarloc => {
                self.model
                    .validate()
                    .map_err(|e| bad(format!("[model] {e}")))?;
                self.model.size_multiple()
            }
            RadarModelKind::Vgg16Netvlad => {
                self.vgg.validate().map_err(|e| bad(format!("[vgg] {e}")))?;
                if i.width < self.vgg.min_size() || i.height < self.vgg.min_size() {
                    return Err(bad(format!(
                        "[input] {} × {} is smaller than VGG-16's total stride {}",
                        i.width,
                        i.height,
                        self.vgg.min_size()
                    )));
                }
                1
            }
        };
        if i.width == 0
            || i.height == 0
            || !i.width.is_multiple_of(m)
            || !i.height.is_multiple_of(m)
        {
            return Err(bad(format!(
                "[input] {} × {} must be positive multiples of {m}",
                i.width, i.height
            )));
        }
        if i.width > NETWORK_SIZE.width || i.height > NETWORK_SIZE.height {
            return Err(bad(format!(
                "[input] {} × {} is larger than the prepared {} × {} images",
                i.width, i.height, NETWORK_SIZE.width, NETWORK_SIZE.height
            )));
        }
        if i.canonical_phase && !i.width.is_multiple_of(self.width_stride()) {
            return Err(bad(format!(
                "[input] canonical_phase needs a width that is a multiple of the network's width stride {} (width {})",
                self.width_stride(),
                i.width
            )));
        }
        if self.eval.batch_size == 0 {
            return Err(bad("[eval] batch_size must be at least 1".into()));
        }
        if self.baseline.vgg16_netvlad.is_some() && self.network != RadarModelKind::Radarloc {
            return Err(bad(format!(
                "[baseline] vgg16_netvlad trains a baseline beside RadarLoc, but network is {}",
                self.network.name()
            )));
        }
        if self.synthetic.unseen_seed == Some(self.synthetic.seed) {
            return Err(bad(format!(
                "[synthetic] unseen_seed {} is the training world's seed",
                self.synthetic.seed
            )));
        }
        Ok(())
    }

    /// The resolved configuration of the `[baseline]` VGG-16/NetVLAD model (`None` when
    /// there is none): its file (relative paths from `repo_root`) with this config's data,
    /// validation, evaluation, seed and progress settings ([`BaselineConfig`]), validated.
    /// The file must select `network = "vgg16-netvlad"` and hold no `[baseline]` of its own.
    pub fn baseline_config(&self, repo_root: &Path) -> Result<Option<TrainRadarConfig>> {
        let Some(file) = &self.baseline.vgg16_netvlad else {
            return Ok(None);
        };
        let path = repo_root.join(file);
        let mut b = TrainRadarConfig::from_toml(&path)?;
        let bad = |message: String| ExperimentError::Config {
            path: path.clone(),
            message: format!("[baseline] {message}"),
        };
        if b.network != RadarModelKind::Vgg16Netvlad {
            return Err(bad(format!(
                "network is {}, expected vgg16-netvlad",
                b.network.name()
            )));
        }
        if b.baseline != BaselineConfig::default() {
            return Err(bad(
                "a baseline config cannot name a baseline of its own".into()
            ));
        }
        self.share_data_with(&mut b);
        b.validate().map_err(|e| bad(e.to_string()))?;
        Ok(Some(b))
    }

    /// Gives `other` this config's data, validation, evaluation, seed and progress settings.
    fn share_data_with(&self, other: &mut TrainRadarConfig) {
        other.synthetic = self.synthetic.clone();
        other.prepare = self.prepare.clone();
        other.validation = self.validation;
        other.eval = self.eval.clone();
        other.max_train_readings = self
            .baseline
            .max_train_readings
            .unwrap_or(self.max_train_readings);
        other.train.seed = self.train.seed;
        other.train.progress = self.train.progress;
    }

    /// The network's total stride along azimuth, in input columns: its descriptor is
    /// exactly invariant to input rolls by multiples of it (RadarLoc: conv0 × four
    /// stride-2 levels; VGG-16: four 2 × 2 poolings).
    pub fn width_stride(&self) -> usize {
        match self.network {
            RadarModelKind::Radarloc => self.model.size_multiple(),
            RadarModelKind::Vgg16Netvlad => self.vgg.min_size(),
        }
    }

    /// The canonicalisation period of the network inputs: the width stride when
    /// [`InputConfig::canonical_phase`] is on.
    pub fn canonical_period(&self) -> Option<usize> {
        self.input.canonical_phase.then(|| self.width_stride())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
    }

    #[test]
    fn shipped_configs_parse_and_validate() {
        let dir = repo().join("configs");
        for (file, network) in [
            ("radarloc.toml", RadarModelKind::Radarloc),
            ("radarloc-synthetic.toml", RadarModelKind::Radarloc),
            ("vgg16-netvlad.toml", RadarModelKind::Vgg16Netvlad),
            ("vgg16-netvlad-synthetic.toml", RadarModelKind::Vgg16Netvlad),
        ] {
            let c = TrainRadarConfig::from_toml(&dir.join(file)).unwrap();
            c.validate().unwrap();
            assert_eq!(c.network, network, "{file}");
        }
    }

    #[test]
    fn shipped_radarloc_configs_train_the_vgg_baseline_on_their_data() {
        let root = repo();
        for (file, baseline) in [
            ("radarloc-synthetic.toml", "vgg16-netvlad-synthetic.toml"),
            ("radarloc.toml", "vgg16-netvlad.toml"),
        ] {
            let mut c = TrainRadarConfig::from_toml(&root.join("configs").join(file)).unwrap();
            assert_eq!(
                c.baseline.vgg16_netvlad.as_deref(),
                Some(Path::new("configs").join(baseline).as_path()),
                "{file}"
            );
            c.train.seed = 7;
            c.max_train_readings = 123;
            c.baseline.max_train_readings = None;
            c.validation.fraction = 0.2;
            let b = c.baseline_config(&root).unwrap().unwrap();
            assert_eq!(b.network, RadarModelKind::Vgg16Netvlad, "{file}");
            // The run's data, validation, evaluation and seed; the baseline's own network
            // and trainer.
            assert_eq!((b.train.seed, b.max_train_readings), (7, 123), "{file}");
            assert_eq!(
                (&b.prepare, &b.eval, &b.synthetic, &b.validation),
                (&c.prepare, &c.eval, &c.synthetic, &c.validation)
            );
            assert_eq!(b.baseline, BaselineConfig::default());
            c.baseline.max_train_readings = Some(50);
            assert_eq!(
                c.baseline_config(&root)
                    .unwrap()
                    .unwrap()
                    .max_train_readings,
                50
            );
        }
        // Built-in default: no baseline.
        assert!(TrainRadarConfig::default()
            .baseline_config(&root)
            .unwrap()
            .is_none());
    }

    #[test]
    fn bad_baseline_configs_are_clear_errors() {
        let tmp = tempfile::tempdir().unwrap();
        let with = |file: &str| TrainRadarConfig {
            baseline: BaselineConfig {
                vgg16_netvlad: Some(PathBuf::from(file)),
                max_train_readings: None,
            },
            ..TrainRadarConfig::default()
        };
        let e = with("nowhere.toml")
            .baseline_config(tmp.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("nowhere.toml"), "{e}");
        std::fs::write(tmp.path().join("rl.toml"), "network = \"radarloc\"\n").unwrap();
        let e = with("rl.toml")
            .baseline_config(tmp.path())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("rl.toml") && e.contains("expected vgg16-netvlad"),
            "{e}"
        );
        std::fs::write(
            tmp.path().join("small.toml"),
            "network = \"vgg16-netvlad\"\n[input]\nwidth = 8\nheight = 8\n",
        )
        .unwrap();
        let e = with("small.toml")
            .baseline_config(tmp.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("small.toml") && e.contains("[input]"), "{e}");
        let c = TrainRadarConfig {
            network: RadarModelKind::Vgg16Netvlad,
            ..with("x.toml")
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("[baseline]"), "{e}");
        let r: std::result::Result<TrainRadarConfig, _> =
            toml::from_str("[baseline]\nvgg = \"a.toml\"\n");
        assert!(r.is_err());
    }

    #[test]
    fn config_rejects_bad_values() {
        let mut c = TrainRadarConfig::default();
        c.validate().unwrap();
        c.input.width = 100;
        assert!(c.validate().unwrap_err().to_string().contains("[input]"));
        let c = TrainRadarConfig {
            input: InputConfig {
                width: 768,
                height: 128,
                ..InputConfig::default()
            },
            ..TrainRadarConfig::default()
        };
        assert!(c.validate().is_err());
        let mut c = TrainRadarConfig::default();
        c.synthetic.unseen_seed = Some(c.synthetic.seed);
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("unseen_seed"));
    }

    #[test]
    fn canonical_phase_needs_a_width_multiple_of_the_stride() {
        let c = TrainRadarConfig {
            network: RadarModelKind::Vgg16Netvlad,
            input: InputConfig {
                width: 104,
                height: 32,
                roll_before_resize: false,
                canonical_phase: true,
            },
            ..TrainRadarConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("width stride 16"), "{e}");
        let ok = TrainRadarConfig {
            input: InputConfig {
                canonical_phase: false,
                ..c.input
            },
            ..c
        };
        ok.validate().unwrap();
    }

    #[test]
    fn model_kind_names_round_trip() {
        for k in RadarModelKind::ALL {
            assert_eq!(RadarModelKind::parse(k.name()).unwrap(), k);
        }
        let e = RadarModelKind::parse("resnet").unwrap_err().to_string();
        assert!(e.contains("radarloc, vgg16-netvlad"), "{e}");
    }
}
