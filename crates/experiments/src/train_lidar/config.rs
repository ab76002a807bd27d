//! The configuration of `train-lidar` (the paper's LiDAR values; `configs/minkloc.toml`).

use serde::{Deserialize, Serialize};

use radarloc_datasets::Sensor;
use radarloc_lidar_net::{MinkLocConfig, PointAugmentConfig, PreprocessConfig};
use radarloc_metric::{AdamConfig, BatchSamplerConfig, MultiStepConfig, TrainerConfig};
use radarloc_retrieval::{PlotConfig, RecallConfig};

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::prepare::PrepareConfig;
use crate::splits::ValidationConfig;
use crate::synth::{Preset, Scale, Sensors, SynthConfig};

const EXPERIMENT: &str = "train-lidar";

/// The trainer with the LiDAR values of the paper (`docs/paper.md`, "Training"): 80 epochs,
/// LR ×0.1 at 50, Adam lr 1e-3 / weight decay 1e-4, batches 32 → 64.
pub fn lidar_trainer_defaults() -> TrainerConfig {
    TrainerConfig {
        epochs: 80,
        optimizer: AdamConfig {
            weight_decay: 1e-4,
            ..AdamConfig::default()
        },
        schedule: MultiStepConfig {
            milestones: vec![50],
            gamma: 0.1,
        },
        sampler: BatchSamplerConfig {
            batch_size: 32,
            batch_size_limit: 64,
            expansion_rate: 1.4,
            expansion_threshold: 0.7,
        },
        ..TrainerConfig::default()
    }
}

/// The synthetic default dataset of the LiDAR experiments, and the unseen world evaluated
/// beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarSyntheticConfig {
    /// Scale of the generated world.
    pub scale: Scale,
    /// Seed of the world.
    pub seed: u64,
    /// Folder under the repository root.
    pub folder: String,
    /// Seed of the unseen world (the same presets and scale with another world seed,
    /// evaluated after training, never used to train, validate or tune); `None`: none.
    pub unseen_seed: Option<u64>,
    /// Folder of the unseen world under the repository root.
    pub unseen_folder: String,
}

impl Default for LidarSyntheticConfig {
    fn default() -> Self {
        Self {
            scale: Scale::Small,
            seed: 0,
            folder: "data/synthetic-small-lidar".into(),
            unseen_seed: None,
            unseen_folder: "data/synthetic-small-lidar-unseen".into(),
        }
    }
}

impl LidarSyntheticConfig {
    /// The simulator request of the world of `seed`: the MulRan presets with radar and
    /// Ouster LiDAR (an evaluation-only world drives the evaluated route parts only).
    pub fn synth_config_of(&self, seed: u64, evaluation_only: bool) -> Result<SynthConfig> {
        Ok(SynthConfig {
            presets: vec![Preset::Sejong, Preset::Kaist, Preset::Riverside],
            scale: self.scale,
            seed,
            sensors: Sensors::parse("radar,lidar")?,
            evaluation_only,
            ..SynthConfig::default()
        })
    }

    /// The simulator request of the training world.
    pub fn synth_config(&self) -> Result<SynthConfig> {
        self.synth_config_of(self.seed, false)
    }
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarEvalConfig {
    /// Recall@N protocol (5 / 10 m, N ≤ 25, 20 m query filter).
    pub recall: RecallConfig,
    /// Clouds per descriptor batch.
    pub batch_size: usize,
    /// Seed of the random query rotations (about z, uniform in ±180°).
    pub rotation_seed: u64,
    /// Also evaluate every set with randomly rotated queries (each cloud rotated about z
    /// by a random angle before quantisation; embeds the queries twice).
    pub rotated_queries: bool,
    /// Also evaluate with every map scan described twice, as recorded and rotated by 180°
    /// about z (as seen driving the other way), a query ranking each map scan by the nearer
    /// of its two descriptors (embeds the map twice). Not in the paper.
    pub half_turn_map: bool,
    /// Plot size.
    pub plot: PlotConfig,
}

impl Default for LidarEvalConfig {
    fn default() -> Self {
        Self {
            recall: RecallConfig::default(),
            batch_size: 16,
            rotation_seed: 1,
            rotated_queries: true,
            half_turn_map: false,
            plot: PlotConfig::default(),
        }
    }
}

/// Configuration of `train-lidar` (paper defaults; `configs/minkloc.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainLidarConfig {
    /// Network.
    pub model: MinkLocConfig,
    /// Trainer (LiDAR defaults: [`lidar_trainer_defaults`]).
    pub train: TrainerConfig,
    /// Training augmentation.
    pub augment: PointAugmentConfig,
    /// Ground removal and quantisation.
    pub preprocess: PreprocessConfig,
    /// `prepare` settings (readers, tuples, evaluation sets).
    pub prepare: PrepareConfig,
    /// The validation stretch held out of the training traversals (loss each epoch, Recall
    /// after training); the evaluation sets are never used for it.
    pub validation: ValidationConfig,
    /// Evaluation.
    pub eval: LidarEvalConfig,
    /// Synthetic default dataset.
    pub synthetic: LidarSyntheticConfig,
    /// Use at most this many training readings (0: all), taken evenly along the list
    /// (after the validation stretch is held out).
    pub max_train_readings: usize,
}

impl Default for TrainLidarConfig {
    fn default() -> Self {
        Self {
            model: MinkLocConfig::default(),
            train: lidar_trainer_defaults(),
            augment: PointAugmentConfig::default(),
            preprocess: PreprocessConfig::default(),
            prepare: PrepareConfig {
                sensors: vec![Sensor::Lidar],
                ..PrepareConfig::default()
            },
            validation: ValidationConfig::default(),
            eval: LidarEvalConfig::default(),
            synthetic: LidarSyntheticConfig::default(),
            max_train_readings: 0,
        }
    }
}

impl ExperimentConfig for TrainLidarConfig {}

impl TrainLidarConfig {
    /// Checks what can be checked before any data is read.
    pub fn validate(&self) -> Result<()> {
        let bad = |message: String| ExperimentError::InvalidConfig {
            experiment: EXPERIMENT,
            message,
        };
        self.train.validate()?;
        self.eval.recall.validate()?;
        self.validation.validate(EXPERIMENT)?;
        self.model
            .validate()
            .map_err(|e| bad(format!("[model] {e}")))?;
        self.augment
            .validate()
            .map_err(|e| bad(format!("[augment] {e}")))?;
        self.preprocess
            .validate()
            .map_err(|e| bad(format!("[preprocess] {e}")))?;
        if self.eval.batch_size == 0 {
            return Err(bad("[eval] batch_size must be at least 1".into()));
        }
        if self.model.half_turn_pooling
            && self
                .preprocess
                .quantizer
                .circular_sectors()
                .is_none_or(|n| n % 2 != 0)
        {
            return Err(bad(
                "[model] half_turn_pooling needs [preprocess.quantizer] kind = \"polar\" with \
                 circular = true and an even number of sectors"
                    .into(),
            ));
        }
        if self.synthetic.unseen_seed == Some(self.synthetic.seed) {
            return Err(bad(format!(
                "[synthetic] unseen_seed {} is the training world's seed",
                self.synthetic.seed
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::overlay_toml;
    use radarloc_lidar_net::QuantizerConfig;
    use std::path::Path;

    #[test]
    fn partial_train_section_keeps_the_lidar_defaults() {
        let c = overlay_toml(
            &TrainLidarConfig::default(),
            "[train]\nepochs = 3\n[train.sampler]\nbatch_size = 8\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(c.train.epochs, 3);
        assert_eq!(c.train.sampler.batch_size, 8);
        assert_eq!(c.train.sampler.batch_size_limit, 64);
        assert_eq!(c.train.optimizer.weight_decay, 1e-4);
        assert_eq!(c.train.schedule.milestones, vec![50]);
        let err = overlay_toml(
            &TrainLidarConfig::default(),
            "[train]\nbogus = 1\n",
            Path::new("x.toml"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("x.toml"), "{err}");
        assert_eq!(TrainLidarConfig::default().validation.fraction, 0.1);
        let bad = TrainLidarConfig {
            validation: ValidationConfig {
                fraction: 0.7,
                ..ValidationConfig::default()
            },
            ..TrainLidarConfig::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn config_can_switch_the_quantiser_variant() {
        let c = overlay_toml(
            &TrainLidarConfig::default(),
            "[preprocess.quantizer]\nkind = \"cartesian\"\nstep_m = [0.3, 0.3, 0.2]\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(
            c.preprocess.quantizer,
            QuantizerConfig::Cartesian {
                step_m: [0.3, 0.3, 0.2]
            }
        );
        // The same variant still merges key by key onto the defaults.
        let c = overlay_toml(
            &TrainLidarConfig::default(),
            "[preprocess.quantizer]\nkind = \"polar\"\nring_m = 0.6\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(
            c.preprocess.quantizer,
            QuantizerConfig::Polar {
                sector_deg: 1.0,
                ring_m: 0.6,
                z_m: 0.2,
                circular: false
            }
        );
        // Half-turn pooling needs a circular sector axis with an even number of sectors.
        let pooled = |extra: &str| {
            overlay_toml(
                &TrainLidarConfig::default(),
                &format!("[model]\nhalf_turn_pooling = true\n{extra}"),
                Path::new("x.toml"),
            )
            .unwrap()
            .validate()
        };
        let e = pooled("").unwrap_err().to_string();
        assert!(
            e.contains("half_turn_pooling") && e.contains("circular"),
            "{e}"
        );
        pooled("[preprocess.quantizer]\nkind = \"polar\"\ncircular = true\n").unwrap();
        let e =
            pooled("[preprocess.quantizer]\nkind = \"polar\"\ncircular = true\nsector_deg = 8.0\n")
                .unwrap_err()
                .to_string();
        assert!(e.contains("even number"), "{e}");
        // A variant switch keeps deny_unknown_fields: fields of the other variant are errors.
        let err = overlay_toml(
            &TrainLidarConfig::default(),
            "[preprocess.quantizer]\nkind = \"cartesian\"\nstep_m = [0.3, 0.3, 0.2]\nring_m = 0.3\n",
            Path::new("x.toml"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("ring_m"), "{err}");
        // A kind switch of the loss (a struct, not a tagged enum) keeps its other values.
        let base = TrainLidarConfig::default();
        let c = overlay_toml(
            &base,
            "[train.loss]\nkind = \"truncated_smooth_ap\"\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_ne!(c.train.loss.kind, base.train.loss.kind);
        assert_eq!(c.train.loss.margin, base.train.loss.margin);
    }
}
