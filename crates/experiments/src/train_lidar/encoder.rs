//! MinkLoc behind the trainer's encoder trait, and the LiDAR descriptors of readings.

use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rayon::prelude::*;

use radarloc_datasets::Reading;
use radarloc_lidar_net::{
    is_buffer, seeded_init, LidarNetError, MinkLoc, MinkLocBatch, MinkLocConfig, VoxelCloud,
};
use radarloc_metric::{Checkpoint, Encoder};
use serde::{Deserialize, Serialize};

use super::clouds::load_voxels;
use super::config::TrainLidarConfig;
use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::progress::Progress;
use crate::run_dir::{load_checkpoint, CHECKPOINT_FILE, CONFIG_FILE};

/// MinkLoc behind the trainer's encoder trait.
pub struct LidarEncoder {
    varmap: VarMap,
    model: MinkLoc,
}

fn net_err(e: LidarNetError) -> radarloc_metric::MetricError {
    radarloc_metric::MetricError::Candle(candle_core::Error::wrap(e))
}

impl LidarEncoder {
    /// A fresh network with weights drawn from a seeded RNG.
    pub fn new(cfg: &MinkLocConfig, seed: u64) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = MinkLoc::new(cfg, vb).map_err(|e| ExperimentError::model("MinkLoc", e))?;
        let enc = Self { varmap, model };
        seeded_init(&enc.variables(), seed).map_err(|e| ExperimentError::model("MinkLoc", e))?;
        Ok(enc)
    }

    /// The trained model of a `train-lidar` run folder: its `config.toml` and the weights
    /// of its `checkpoint.safetensors`.
    pub fn load_run(dir: &Path) -> Result<(Self, TrainLidarConfig)> {
        let cfg = TrainLidarConfig::from_toml(&dir.join(CONFIG_FILE))?;
        cfg.validate()?;
        let enc = Self::new(&cfg.model, 0)?;
        let ck = load_checkpoint(&dir.join(CHECKPOINT_FILE))?;
        enc.load(&ck)
            .map_err(|e| ExperimentError::bad_run(dir.join(CHECKPOINT_FILE), e))?;
        Ok((enc, cfg))
    }

    /// Loads the weights of a checkpoint (`checkpoint.safetensors` of a run).
    pub fn load(&self, ck: &Checkpoint) -> Result<()> {
        Ok(radarloc_metric::restore_variables(
            &self.variables(),
            &ck.model,
        )?)
    }

    /// The network.
    pub fn model(&self) -> &MinkLoc {
        &self.model
    }

    /// Descriptors of `clouds` in eval mode, row-major `(len, dim)`.
    pub fn describe(&self, clouds: &[VoxelCloud]) -> Result<Vec<f32>> {
        let batch = self.model.batch(clouds)?;
        let d = self.embed(&batch, false)?;
        Ok(d.flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(radarloc_metric::MetricError::from)?)
    }
}

impl Encoder for LidarEncoder {
    type Batch = MinkLocBatch;
    fn embed(&self, batch: &MinkLocBatch, train: bool) -> radarloc_metric::Result<Tensor> {
        self.model.forward_t(batch, train).map_err(net_err)
    }
    fn variables(&self) -> Vec<(String, Var)> {
        let data = match self.varmap.data().lock() {
            Ok(d) => d,
            Err(poisoned) => poisoned.into_inner(),
        };
        let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
    fn is_trainable(&self, name: &str) -> bool {
        !is_buffer(name)
    }
}

/// Speed figures of a run.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct LidarTimings {
    /// Training scans per second over this call's epochs (load, augment, quantise, forward,
    /// backward, Adam; the loader runs ahead on its own thread).
    pub train_scans_per_s: f64,
    /// Evaluation: milliseconds per scan for read + ground removal + quantisation.
    pub eval_preprocess_ms_per_scan: f64,
    /// Evaluation: milliseconds per scan of the network (eval mode, batched).
    pub eval_network_ms_per_scan: f64,
    /// Mean voxels per evaluated scan.
    pub eval_mean_voxels: f64,
}

/// Accumulates the evaluation's speed figures.
#[derive(Default)]
pub(crate) struct SpeedAcc {
    scans: usize,
    voxels: usize,
    preprocess_s: f64,
    network_s: f64,
}

impl SpeedAcc {
    pub fn finish(&self, train_scans_per_s: f64) -> LidarTimings {
        let n = self.scans.max(1) as f64;
        LidarTimings {
            train_scans_per_s,
            eval_preprocess_ms_per_scan: 1e3 * self.preprocess_s / n,
            eval_network_ms_per_scan: 1e3 * self.network_s / n,
            eval_mean_voxels: self.voxels as f64 / n,
        }
    }
}

/// Descriptors of readings (eval mode), each rotated about z by its angle (radians),
/// advancing `progress` by one per scan.
pub(crate) fn descriptors(
    enc: &LidarEncoder,
    readings: &[Reading],
    angles: Option<&[f32]>,
    cfg: &TrainLidarConfig,
    speed: &mut SpeedAcc,
    mut progress: Option<&mut Progress>,
) -> Result<Vec<f32>> {
    let mut out = Vec::with_capacity(readings.len() * enc.model.descriptor_dim());
    let idx: Vec<usize> = (0..readings.len()).collect();
    for chunk in idx.chunks(cfg.eval.batch_size.max(1)) {
        let t = Instant::now();
        let clouds = chunk
            .par_iter()
            .map(|&i| {
                let a = angles.and_then(|a| a.get(i).copied()).unwrap_or(0.0);
                load_voxels(&readings[i].path, &cfg.preprocess, a)
            })
            .collect::<Result<Vec<_>>>()?;
        speed.preprocess_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        out.extend(enc.describe(&clouds)?);
        speed.network_s += t.elapsed().as_secs_f64();
        speed.scans += clouds.len();
        speed.voxels += clouds.iter().map(VoxelCloud::len).sum::<usize>();
        if let Some(p) = progress.as_deref_mut() {
            p.inc(clouds.len());
        }
    }
    Ok(out)
}
