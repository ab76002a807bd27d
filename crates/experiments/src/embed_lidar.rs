//! `embed-lidar`: MinkLoc descriptors of a folder of LiDAR scans (MulRan Ouster `.bin`),
//! embedded with a `train-lidar` run's weights exactly as its evaluation does (ground
//! removal, quantiser, half-turn pooling from its `config.toml`), in file-name order.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::error::{ExperimentError, Result};
use crate::run_dir::write_atomic;
use crate::train_lidar::{load_voxels, LidarEncoder};

/// What `embed-lidar` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct EmbedLidarSummary {
    /// Scans embedded (rows of the output).
    pub scans: usize,
    /// Descriptor dimension.
    pub dim: usize,
    /// The descriptor file.
    pub out: PathBuf,
    /// The row-order file (`<out stem>.txt`: one scan file name per line).
    pub names: PathBuf,
}

fn list_bins(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| ExperimentError::io(dir, e))? {
        let path = entry.map_err(|e| ExperimentError::io(dir, e))?.path();
        if path.is_file()
            && path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("bin"))
        {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(ExperimentError::input(dir, "no .bin LiDAR scans found"));
    }
    Ok(files)
}

/// `(rows, dim)` float32 as NumPy `.npy` bytes (ndarray-npy).
pub fn npy_bytes(data: &[f32], rows: usize, dim: usize) -> Result<Vec<u8>> {
    use ndarray_npy::WriteNpyExt;
    let a = ndarray::ArrayView2::from_shape((rows, dim), data)
        .map_err(|e| ExperimentError::Shape(format!("descriptors: {e}")))?;
    let mut out = Vec::new();
    a.write_npy(&mut out)
        .map_err(|e| ExperimentError::Shape(format!("descriptors: {e}")))?;
    Ok(out)
}

/// Embeds every `.bin` scan of `scans` with the run in `run` into `out` (`.npy`).
pub fn embed_lidar(
    run: &Path,
    scans: &Path,
    out: &Path,
    batch_size: usize,
) -> Result<EmbedLidarSummary> {
    if !out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
    {
        return Err(ExperimentError::input(out, "output must end in .npy"));
    }
    let (encoder, cfg) = LidarEncoder::load_run(run)?;
    let files = list_bins(scans)?;
    let dim = encoder.model().descriptor_dim();
    let mut data = Vec::with_capacity(files.len() * dim);
    for chunk in files.chunks(batch_size.max(1)) {
        let clouds = chunk
            .par_iter()
            .map(|f| load_voxels(f, &cfg.preprocess, 0.0))
            .collect::<Result<Vec<_>>>()?;
        data.extend(encoder.describe(&clouds)?);
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    }
    write_atomic(out, &npy_bytes(&data, files.len(), dim)?)?;
    let names = out.with_extension("txt");
    let list: String = files
        .iter()
        .filter_map(|f| f.file_name().map(|n| format!("{}\n", n.to_string_lossy())))
        .collect();
    write_atomic(&names, list.as_bytes())?;
    Ok(EmbedLidarSummary {
        scans: files.len(),
        dim,
        out: out.to_path_buf(),
        names,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_aligned_and_describes_the_array() {
        let b = npy_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3).unwrap();
        assert_eq!(&b[..6], b"\x93NUMPY");
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hlen]).unwrap();
        assert!(
            header.contains("'shape': (2, 3)") && header.ends_with('\n'),
            "{header}"
        );
        assert_eq!(b.len(), 10 + hlen + 24);
        assert_eq!(&b[10 + hlen..10 + hlen + 4], &1.0f32.to_le_bytes());
    }
}
