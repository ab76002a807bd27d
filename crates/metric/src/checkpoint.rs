//! Training checkpoints as bytes (the caller writes them, atomically): one safetensors
//! buffer with the model variables (`model.<name>`), Adam's moments (`adam.m.<name>`,
//! `adam.v.<name>`) and, in the header metadata, the epoch count, Adam's step, the sampler
//! state and the trainer RNG state as JSON.

use std::borrow::Cow;
use std::collections::HashMap;

use safetensors::tensor::{Dtype, SafeTensors, View};
use serde::{Deserialize, Serialize};

use crate::error::{MetricError, Result};
use crate::optim::{AdamState, ParamMoments};
use crate::rng::RngState;
use crate::sampler::SamplerState;

/// `format` metadata value of a checkpoint.
pub const CHECKPOINT_FORMAT: &str = "radarloc-metric-checkpoint";
/// Layout version written and accepted.
pub const CHECKPOINT_VERSION: u32 = 1;

/// One named f32 tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    /// Name (the variable's path, e.g. `fe_net.conv0.1.weight`).
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// Everything needed to continue a run exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Epochs completed.
    pub epochs_done: usize,
    /// Every model variable (parameters and buffers), sorted by name.
    pub model: Vec<NamedTensor>,
    /// Optimiser step count and moments.
    pub adam: AdamState,
    /// Sampler state.
    pub sampler: SamplerState,
    /// Trainer RNG (per-batch augmentation seeds).
    pub rng: RngState,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Meta {
    epochs_done: usize,
    adam_step: u64,
    adam_order: Vec<String>,
    sampler: SamplerState,
    rng: RngState,
}

struct F32View<'a> {
    shape: &'a [usize],
    data: &'a [f32],
}

impl View for F32View<'_> {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Owned(self.data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
    fn data_len(&self) -> usize {
        self.data.len() * 4
    }
}

fn ck(e: impl std::fmt::Display) -> MetricError {
    MetricError::Checkpoint(e.to_string())
}

/// Serialises named tensors (and optional metadata) as safetensors bytes.
pub fn tensors_to_safetensors(
    tensors: &[NamedTensor],
    metadata: Option<HashMap<String, String>>,
) -> Result<Vec<u8>> {
    let views = tensors.iter().map(|t| {
        (
            t.name.clone(),
            F32View {
                shape: &t.shape,
                data: &t.data,
            },
        )
    });
    safetensors::tensor::serialize(views, metadata).map_err(ck)
}

fn read_f32(st: &SafeTensors<'_>, name: &str) -> Result<NamedTensor> {
    let view = st
        .tensor(name)
        .map_err(|e| MetricError::Checkpoint(format!("tensor `{name}`: {e}")))?;
    if view.dtype() != Dtype::F32 {
        return Err(MetricError::Checkpoint(format!(
            "tensor `{name}` is {:?}, expected F32",
            view.dtype()
        )));
    }
    let data = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok(NamedTensor {
        name: name.to_string(),
        shape: view.shape().to_vec(),
        data,
    })
}

impl Checkpoint {
    /// The model variables alone, as safetensors bytes under their own names (loadable as
    /// weights, e.g. by `embed-radar`).
    pub fn weights_safetensors(&self) -> Result<Vec<u8>> {
        tensors_to_safetensors(&self.model, None)
    }

    /// The whole checkpoint as safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut all = Vec::with_capacity(self.model.len() + 2 * self.adam.moments.len());
        for t in &self.model {
            all.push(NamedTensor {
                name: format!("model.{}", t.name),
                ..t.clone()
            });
        }
        for m in &self.adam.moments {
            for (kind, data) in [("m", &m.m), ("v", &m.v)] {
                all.push(NamedTensor {
                    name: format!("adam.{kind}.{}", m.name),
                    shape: m.shape.clone(),
                    data: data.clone(),
                });
            }
        }
        let meta = Meta {
            epochs_done: self.epochs_done,
            adam_step: self.adam.step,
            adam_order: self.adam.moments.iter().map(|m| m.name.clone()).collect(),
            sampler: self.sampler.clone(),
            rng: self.rng.clone(),
        };
        let mut info = HashMap::new();
        info.insert("format".to_string(), CHECKPOINT_FORMAT.to_string());
        info.insert("version".to_string(), CHECKPOINT_VERSION.to_string());
        info.insert(
            "state".to_string(),
            serde_json::to_string(&meta).map_err(ck)?,
        );
        tensors_to_safetensors(&all, Some(info))
    }

    /// Reads a checkpoint written by [`Checkpoint::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(ck)?;
        let info = header
            .metadata()
            .as_ref()
            .ok_or_else(|| ck("no header metadata: not a radarloc-metric checkpoint"))?;
        if info.get("format").map(String::as_str) != Some(CHECKPOINT_FORMAT) {
            return Err(ck(format!(
                "metadata `format` is {:?}, expected {CHECKPOINT_FORMAT:?}",
                info.get("format")
            )));
        }
        if info.get("version").map(String::as_str) != Some(&CHECKPOINT_VERSION.to_string()) {
            return Err(ck(format!(
                "metadata `version` is {:?}, this build reads {CHECKPOINT_VERSION}",
                info.get("version")
            )));
        }
        let state = info
            .get("state")
            .ok_or_else(|| ck("metadata has no `state`"))?;
        let meta: Meta = serde_json::from_str(state).map_err(|e| ck(format!("`state`: {e}")))?;
        let st = SafeTensors::deserialize(bytes).map_err(ck)?;
        let mut names: Vec<String> = st
            .names()
            .into_iter()
            .filter_map(|n| n.strip_prefix("model.").map(str::to_string))
            .collect();
        names.sort();
        let model = names
            .iter()
            .map(|n| {
                read_f32(&st, &format!("model.{n}")).map(|t| NamedTensor {
                    name: n.clone(),
                    ..t
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let moments = meta
            .adam_order
            .iter()
            .map(|n| {
                let m = read_f32(&st, &format!("adam.m.{n}"))?;
                let v = read_f32(&st, &format!("adam.v.{n}"))?;
                Ok(ParamMoments {
                    name: n.clone(),
                    shape: m.shape,
                    m: m.data,
                    v: v.data,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            epochs_done: meta.epochs_done,
            model,
            adam: AdamState {
                step: meta.adam_step,
                moments,
            },
            sampler: meta.sampler,
            rng: meta.rng,
        })
    }
}
