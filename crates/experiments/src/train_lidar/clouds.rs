//! LiDAR inputs: one scan read, its ground removed, optionally rotated and quantised, and
//! the training batch source over a list of readings.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use radarloc_datasets::{read_ouster_bin, Reading};
use radarloc_lidar_net::{
    augment, quantize, remove_ground, xyz, LidarNetError, MinkLocBatch, PointAugmentConfig,
    PreprocessConfig, VoxelCloud,
};
use radarloc_metric::{BatchSource, BoxError};

use super::config::TrainLidarConfig;
use crate::error::{ExperimentError, Result};

pub(crate) fn lidar_error(path: &Path, source: LidarNetError) -> ExperimentError {
    ExperimentError::Lidar {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads one scan and removes its ground (typed errors naming the file).
pub fn read_cloud(path: &Path, cfg: &PreprocessConfig) -> Result<Vec<[f32; 3]>> {
    let points = read_ouster_bin(path)?;
    remove_ground(&xyz(&points), cfg.ground_z).map_err(|e| lidar_error(path, e))
}

/// Reads, (optionally) rotates about z by `angle` radians, and quantises one scan.
pub fn load_voxels(path: &Path, cfg: &PreprocessConfig, angle: f32) -> Result<VoxelCloud> {
    let mut pts = read_cloud(path, cfg)?;
    if angle != 0.0 {
        radarloc_lidar_net::preprocess::rotate_z(&mut pts, angle);
    }
    quantize(&pts, cfg).map_err(|e| lidar_error(path, e))
}

/// Training / validation clouds of a list of readings.
pub struct LidarClouds {
    readings: Vec<Reading>,
    augment: PointAugmentConfig,
    preprocess: PreprocessConfig,
    half_turns: bool,
}

impl LidarClouds {
    /// A source over `readings` with the config's preprocessing and augmentation.
    pub fn new(readings: &[Reading], cfg: &TrainLidarConfig) -> Self {
        Self {
            readings: readings.to_vec(),
            augment: cfg.augment,
            preprocess: cfg.preprocess,
            half_turns: cfg.model.half_turn_pooling,
        }
    }

    /// The batch of `indices`; with a seed, cloud `k` is augmented from stream `k + 1` of it.
    pub fn load_batch(&self, indices: &[usize], seed: Option<u64>) -> Result<MinkLocBatch> {
        let clouds = indices
            .par_iter()
            .enumerate()
            .map(|(k, &i)| {
                let reading = self.readings.get(i).ok_or_else(|| {
                    ExperimentError::Shape(format!(
                        "batch element {i} out of range ({} readings)",
                        self.readings.len()
                    ))
                })?;
                let mut pts = read_cloud(&reading.path, &self.preprocess)?;
                if let Some(s) = seed {
                    let mut rng = ChaCha8Rng::seed_from_u64(s);
                    rng.set_stream(k as u64 + 1);
                    augment(&mut pts, &self.augment, &mut rng);
                }
                quantize(&pts, &self.preprocess).map_err(|e| lidar_error(&reading.path, e))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(MinkLocBatch::for_pooling(&clouds, self.half_turns)?)
    }
}

impl BatchSource for LidarClouds {
    type Batch = MinkLocBatch;
    fn load(
        &self,
        indices: &[usize],
        seed: Option<u64>,
    ) -> std::result::Result<MinkLocBatch, BoxError> {
        self.load_batch(indices, seed)
            .map_err(|e| Box::new(e) as BoxError)
    }
}
