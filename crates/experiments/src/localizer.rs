//! A trained run as a place describer: [`Localizer::from_run`] loads a `train-radar`
//! (RadarLoc, VGG-16/NetVLAD) or `train-lidar` (MinkLoc) run folder, and
//! [`Localizer::describe`] turns a scan into the descriptor its evaluation would compute.
//!
//! Radar scans are decoded with the run's decoder settings and area-downsampled to the
//! prepared 384 × 128 image exactly as `prepare` writes it, then go through the evaluation's
//! input path ([`RadarEncoder::describe_prepared`]: the model's input size, normalisation
//! and phase canonicalisation). LiDAR scans are ground-filtered and quantised as the
//! evaluation does ([`crate::train_lidar::load_voxels`]). Every [`Descriptor`] carries the
//! fingerprint of the run that computed it, so a map refuses descriptors of another run.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use radarloc_datasets::read_ouster_bin;
pub use radarloc_datasets::Sensor;
use radarloc_lidar_net::{quantize, remove_ground, xyz, VoxelCloud};
use radarloc_polar::{decode_scan_file, downsample_scan, DecodeConfig, PolarImage, NETWORK_SIZE};
use radarloc_retrieval::RecallConfig;

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::progress::Progress;
use crate::run_dir::{CHECKPOINT_FILE, CONFIG_FILE, WEIGHTS_FILE};
use crate::train_lidar::{load_voxels, LidarEncoder, TrainLidarConfig, METHOD};
use crate::train_radar::{RadarEncoder, TrainRadarConfig};

/// Who computed a descriptor: recorded in a map's `map.json` and checked on every query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    /// Method name (`RadarLoc`, `VGG-16/NetVLAD`, `MinkLoc`).
    pub method: String,
    /// The sensor it describes.
    pub sensor: Sensor,
    /// The run folder, as given.
    pub run: PathBuf,
    /// CRC-32 and length of the run's weights file, and CRC-32 of [`ModelInfo::input`].
    pub fingerprint: String,
    /// Descriptor length.
    pub dim: usize,
    /// The input settings of the run that shape its descriptors (radar: input size,
    /// normalisation, phase canonicalisation, decoder; LiDAR: ground removal and
    /// quantisation, half-turn pooling).
    pub input: serde_json::Value,
}

/// A scan in memory, as a [`Localizer`] describes it.
#[derive(Debug, Clone)]
pub enum Scan {
    /// A raw polar radar scan as decoded from its file (range rows × azimuth columns).
    Radar(PolarImage<u8>),
    /// LiDAR points (x, y, z), before ground removal.
    Lidar(Vec<[f32; 3]>),
}

/// A global descriptor and the fingerprint of the run that computed it.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptor {
    values: Vec<f32>,
    fingerprint: Arc<str>,
}

impl Descriptor {
    /// The values.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The fingerprint of the run that computed it ([`ModelInfo::fingerprint`]).
    pub fn fingerprint(&self) -> &str {
        &self.fingerprint
    }
}

enum Model {
    Radar {
        encoder: Box<RadarEncoder>,
        cfg: Box<TrainRadarConfig>,
        decode: DecodeConfig,
    },
    Lidar {
        encoder: Box<LidarEncoder>,
        cfg: Box<TrainLidarConfig>,
    },
}

/// A trained run that describes scans as its evaluation does.
pub struct Localizer {
    model: Model,
    info: ModelInfo,
    fingerprint: Arc<str>,
}

impl std::fmt::Debug for Localizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Localizer")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

fn json<T: Serialize>(value: &T, path: &Path) -> Result<serde_json::Value> {
    serde_json::to_value(value).map_err(|e| ExperimentError::Json {
        path: path.to_path_buf(),
        source: e,
    })
}

/// `<crc32 of the weights>-<their length>-<crc32 of the input settings>`.
fn fingerprint(weights: &Path, input: &serde_json::Value) -> Result<String> {
    let bytes = std::fs::read(weights).map_err(|e| ExperimentError::io(weights, e))?;
    let settings = input.to_string();
    Ok(format!(
        "{:08x}-{}-{:08x}",
        crc32fast::hash(&bytes),
        bytes.len(),
        crc32fast::hash(settings.as_bytes())
    ))
}

impl Localizer {
    /// Loads the model of a `train-radar` or `train-lidar` run folder (its `config.toml`
    /// and weights). Errors name the file at fault.
    pub fn from_run(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let config = dir.join(CONFIG_FILE);
        if !config.is_file() {
            return Err(ExperimentError::bad_run(
                &config,
                "no such file (not a train-radar or train-lidar run folder)",
            ));
        }
        let model = match TrainRadarConfig::from_toml(&config) {
            Ok(_) => {
                let (encoder, cfg) = RadarEncoder::load_run(dir)?;
                Model::Radar {
                    encoder: Box::new(encoder),
                    decode: cfg.prepare.effective_decode(),
                    cfg: Box::new(cfg),
                }
            }
            Err(radar_err) => match TrainLidarConfig::from_toml(&config) {
                Ok(_) => {
                    let (encoder, cfg) = LidarEncoder::load_run(dir)?;
                    Model::Lidar {
                        encoder: Box::new(encoder),
                        cfg: Box::new(cfg),
                    }
                }
                Err(_) => return Err(radar_err),
            },
        };
        let (method, sensor, dim, input, weights) = match &model {
            Model::Radar {
                encoder,
                cfg,
                decode,
            } => (
                cfg.network.method_name().to_string(),
                Sensor::Radar,
                encoder.descriptor_dim(),
                serde_json::json!({
                    "network_input": json(&cfg.input, &config)?,
                    "canonical_period": cfg.canonical_period(),
                    "normalize": json(&cfg.normalize, &config)?,
                    "decode": json(decode, &config)?,
                }),
                dir.join(WEIGHTS_FILE),
            ),
            Model::Lidar { encoder, cfg } => (
                METHOD.to_string(),
                Sensor::Lidar,
                encoder.model().descriptor_dim(),
                serde_json::json!({
                    "preprocess": json(&cfg.preprocess, &config)?,
                    "half_turn_pooling": cfg.model.half_turn_pooling,
                }),
                dir.join(CHECKPOINT_FILE),
            ),
        };
        let fp = fingerprint(&weights, &input)?;
        Ok(Self {
            model,
            fingerprint: fp.clone().into(),
            info: ModelInfo {
                method,
                sensor,
                run: dir.to_path_buf(),
                fingerprint: fp,
                dim,
                input,
            },
        })
    }

    /// The model's identity and input settings.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The sensor it describes.
    pub fn sensor(&self) -> Sensor {
        self.info.sensor
    }

    /// Descriptor length.
    pub fn dim(&self) -> usize {
        self.info.dim
    }

    /// The run's `prepare` settings (readers and reading selection).
    pub fn prepare_config(&self) -> &crate::prepare::PrepareConfig {
        match &self.model {
            Model::Radar { cfg, .. } => &cfg.prepare,
            Model::Lidar { cfg, .. } => &cfg.prepare,
        }
    }

    /// The run's evaluation protocol (query filter radius, success radii).
    pub fn recall_config(&self) -> &RecallConfig {
        match &self.model {
            Model::Radar { cfg, .. } => &cfg.eval.recall,
            Model::Lidar { cfg, .. } => &cfg.eval.recall,
        }
    }

    /// The run's plot size.
    pub fn plot_config(&self) -> &radarloc_retrieval::PlotConfig {
        match &self.model {
            Model::Radar { cfg, .. } => &cfg.eval.plot,
            Model::Lidar { cfg, .. } => &cfg.eval.plot,
        }
    }

    fn batch_size(&self) -> usize {
        match &self.model {
            Model::Radar { cfg, .. } => cfg.eval.batch_size,
            Model::Lidar { cfg, .. } => cfg.eval.batch_size,
        }
        .max(1)
    }

    /// Reads a scan file of the run's sensor: a raw radar PNG of any supported layout
    /// (decoded with the run's settings), or a MulRan Ouster `.bin`.
    pub fn read_scan(&self, path: impl AsRef<Path>) -> Result<Scan> {
        let path = path.as_ref();
        match &self.model {
            Model::Radar { decode, .. } => {
                Ok(Scan::Radar(decode_scan_file(path, None, decode)?.image))
            }
            Model::Lidar { .. } => Ok(Scan::Lidar(xyz(&read_ouster_bin(path)?))),
        }
    }

    fn wrap(&self, values: Vec<f32>) -> Vec<Descriptor> {
        values
            .chunks_exact(self.dim())
            .map(|v| Descriptor {
                values: v.to_vec(),
                fingerprint: Arc::clone(&self.fingerprint),
            })
            .collect()
    }

    /// The descriptor of one scan.
    pub fn describe(&self, scan: &Scan) -> Result<Descriptor> {
        let mut d = self.describe_batch(std::slice::from_ref(scan))?;
        d.pop()
            .ok_or_else(|| ExperimentError::Shape("no descriptor computed".into()))
    }

    /// The descriptors of scans, in batches of the run's evaluation batch size.
    pub fn describe_batch(&self, scans: &[Scan]) -> Result<Vec<Descriptor>> {
        let values = match &self.model {
            Model::Radar { encoder, .. } => {
                let images = scans
                    .par_iter()
                    .map(|s| match s {
                        Scan::Radar(img) => Ok(downsample_scan(img, NETWORK_SIZE)?),
                        Scan::Lidar(_) => Err(self.wrong_sensor(Sensor::Lidar)),
                    })
                    .collect::<Result<Vec<_>>>()?;
                encoder.describe_prepared(&images, self.batch_size())?
            }
            Model::Lidar { encoder, cfg } => {
                let clouds = scans
                    .par_iter()
                    .map(|s| match s {
                        Scan::Lidar(points) => {
                            let kept = remove_ground(points, cfg.preprocess.ground_z)?;
                            Ok(quantize(&kept, &cfg.preprocess)?)
                        }
                        Scan::Radar(_) => Err(self.wrong_sensor(Sensor::Radar)),
                    })
                    .collect::<Result<Vec<VoxelCloud>>>()?;
                let mut out = Vec::with_capacity(clouds.len() * self.dim());
                for chunk in clouds.chunks(self.batch_size()) {
                    out.extend(encoder.describe(chunk)?);
                }
                out
            }
        };
        Ok(self.wrap(values))
    }

    fn wrong_sensor(&self, got: Sensor) -> ExperimentError {
        ExperimentError::input(
            &self.info.run,
            format!(
                "a {got} scan given to {}, which describes {} scans",
                self.info.method, self.info.sensor
            ),
        )
    }

    /// The descriptors (row-major) of scan files, read in parallel one batch at a time, as
    /// the evaluation reads them; `progress` counts the scans done.
    pub fn describe_files(&self, files: &[PathBuf], progress: &mut Progress) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(files.len() * self.dim());
        for chunk in files.chunks(self.batch_size()) {
            match &self.model {
                Model::Radar {
                    encoder, decode, ..
                } => {
                    let images = chunk
                        .par_iter()
                        .map(|f| {
                            let scan = decode_scan_file(f, None, decode)?;
                            Ok(downsample_scan(&scan.image, NETWORK_SIZE)?)
                        })
                        .collect::<Result<Vec<_>>>()?;
                    out.extend(encoder.describe_prepared(&images, chunk.len())?);
                }
                Model::Lidar { encoder, cfg } => {
                    let clouds = chunk
                        .par_iter()
                        .map(|f| load_voxels(f, &cfg.preprocess, 0.0))
                        .collect::<Result<Vec<_>>>()?;
                    out.extend(encoder.describe(&clouds)?);
                }
            }
            progress.inc(chunk.len());
        }
        Ok(out)
    }

    /// Wraps row-major values computed by this localizer as descriptors.
    pub(crate) fn descriptors_of(&self, values: Vec<f32>) -> Vec<Descriptor> {
        self.wrap(values)
    }
}
