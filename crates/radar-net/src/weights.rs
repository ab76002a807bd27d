//! Reading state dicts (PyTorch `.pth` pickles and `.safetensors`) into a `VarBuilder`.

use crate::{RadarLoc, RadarLocConfig, RadarNetError, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use std::collections::HashMap;
use std::path::Path;

/// Reads every floating-point tensor of a state dict (`.pth`/`.pt` via candle's pickle
/// reader, or `.safetensors`), converted to `dtype` (the published fixture stores conv
/// weights as F16) and moved to `device`. Integer entries (`num_batches_tracked`) are
/// skipped.
pub fn load_state_dict(
    path: &Path,
    dtype: DType,
    device: &Device,
) -> Result<HashMap<String, Tensor>> {
    let wrap = |source| RadarNetError::WeightsFile {
        path: path.to_path_buf(),
        source,
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let raw: Vec<(String, Tensor)> = match ext.as_deref() {
        Some("pth") | Some("pt") => candle_core::pickle::read_all(path).map_err(wrap)?,
        Some("safetensors") => candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(wrap)?
            .into_iter()
            .collect(),
        _ => {
            return Err(RadarNetError::WeightsExtension {
                path: path.to_path_buf(),
            })
        }
    };
    let mut out = HashMap::with_capacity(raw.len());
    for (name, t) in raw {
        if t.dtype().is_int() {
            continue;
        }
        let t = t
            .to_dtype(dtype)
            .and_then(|t| t.to_device(device))
            .map_err(wrap)?;
        out.insert(name, t);
    }
    Ok(out)
}

/// Loads a RadarLoc network from a weights file (see [`load_state_dict`]); errors name
/// the file.
pub fn load_radarloc(
    path: &Path,
    cfg: &RadarLocConfig,
    dtype: DType,
    device: &Device,
) -> Result<RadarLoc> {
    let sd = load_state_dict(path, dtype, device)?;
    RadarLoc::new(cfg, VarBuilder::from_tensors(sd, dtype, device)).map_err(|e| match e {
        RadarNetError::Parameter { name, source } => RadarNetError::WeightsFile {
            path: path.to_path_buf(),
            source: candle_core::Error::msg(format!("parameter {name}: {source}")),
        },
        other => other,
    })
}
