//! Adam as PyTorch's `torch.optim.Adam` computes it — weight decay as L2 added to the
//! gradient (not AdamW's decoupled decay) — and the multi-step learning-rate schedule.
//!
//! Per parameter `p` with gradient `g`, at step `t` (from 1):
//!
//! ```text
//! g ← g + wd · p
//! m ← β1 · m + (1 − β1) · g
//! v ← β2 · v + (1 − β2) · g²
//! p ← p − (lr / (1 − β1ᵗ)) · m / (√v / √(1 − β2ᵗ) + ε)
//! ```
//!
//! The update runs on f32 slices in this order of operations (PyTorch's single-tensor
//! path), so it is deterministic and its moments can be checkpointed exactly.

use candle_core::{backprop::GradStore, DType, Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::error::{MetricError, Result};

/// Adam hyper-parameters (paper: lr 1e-3, weight decay 1e-3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate (before the schedule).
    pub lr: f64,
    /// β1.
    pub beta1: f64,
    /// β2.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// L2 weight decay added to the gradient.
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-3,
        }
    }
}

impl AdamConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let check = |field, v: f64, ok: bool, reason| {
            if ok {
                Ok(())
            } else {
                Err(MetricError::config(field, v, reason))
            }
        };
        check(
            "optimizer.lr",
            self.lr,
            self.lr.is_finite() && self.lr > 0.0,
            "must be > 0",
        )?;
        check(
            "optimizer.beta1",
            self.beta1,
            (0.0..1.0).contains(&self.beta1),
            "must lie in [0, 1)",
        )?;
        check(
            "optimizer.beta2",
            self.beta2,
            (0.0..1.0).contains(&self.beta2),
            "must lie in [0, 1)",
        )?;
        check("optimizer.eps", self.eps, self.eps > 0.0, "must be > 0")?;
        check(
            "optimizer.weight_decay",
            self.weight_decay,
            self.weight_decay.is_finite() && self.weight_decay >= 0.0,
            "must be >= 0",
        )
    }
}

/// Multi-step schedule: `lr · gamma^k`, `k` = number of milestones ≤ the epoch
/// (`torch.optim.lr_scheduler.MultiStepLR`, stepped once per epoch; epochs from 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiStepConfig {
    /// Epochs at which the rate is multiplied by `gamma`.
    pub milestones: Vec<usize>,
    /// Factor.
    pub gamma: f64,
}

impl Default for MultiStepConfig {
    fn default() -> Self {
        Self {
            milestones: vec![80],
            gamma: 0.1,
        }
    }
}

impl MultiStepConfig {
    /// Checks `gamma`.
    pub fn validate(&self) -> Result<()> {
        if !(self.gamma.is_finite() && self.gamma > 0.0) {
            return Err(MetricError::config(
                "schedule.gamma",
                self.gamma,
                "must be > 0",
            ));
        }
        Ok(())
    }

    /// Learning rate of epoch `epoch` (0-based) for a base rate `lr`.
    pub fn lr_at(&self, lr: f64, epoch: usize) -> f64 {
        let k = self.milestones.iter().filter(|&&m| m <= epoch).count();
        lr * self.gamma.powi(k as i32)
    }
}

/// Moments of one parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamMoments {
    /// Parameter name.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// First moment.
    pub m: Vec<f32>,
    /// Second moment.
    pub v: Vec<f32>,
}

/// Optimiser state: step count and moments (in parameter order).
#[derive(Debug, Clone, PartialEq)]
pub struct AdamState {
    /// Steps taken.
    pub step: u64,
    /// Moments of every parameter.
    pub moments: Vec<ParamMoments>,
}

/// PyTorch-style Adam over named f32 variables.
#[derive(Debug)]
pub struct Adam {
    config: AdamConfig,
    lr: f64,
    params: Vec<(String, Var)>,
    state: AdamState,
}

impl Adam {
    /// An optimiser over `params` (sorted by name for a stable order). Only f32 variables
    /// are supported.
    pub fn new(mut params: Vec<(String, Var)>, config: AdamConfig) -> Result<Self> {
        config.validate()?;
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let mut moments = Vec::with_capacity(params.len());
        for (name, var) in &params {
            if var.dtype() != DType::F32 {
                return Err(MetricError::Input {
                    what: "optimiser parameter",
                    reason: format!(
                        "`{name}` is {:?}; only f32 parameters are supported",
                        var.dtype()
                    ),
                });
            }
            let n = var.elem_count();
            moments.push(ParamMoments {
                name: name.clone(),
                shape: var.dims().to_vec(),
                m: vec![0.0; n],
                v: vec![0.0; n],
            });
        }
        Ok(Self {
            config,
            lr: config.lr,
            params,
            state: AdamState { step: 0, moments },
        })
    }

    /// Current learning rate.
    pub fn lr(&self) -> f64 {
        self.lr
    }

    /// Sets the learning rate (the schedule).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Parameter names, in update order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.params.iter().map(|(n, _)| n.as_str())
    }

    /// Current state (for checkpoints).
    pub fn state(&self) -> &AdamState {
        &self.state
    }

    /// Replaces the state; it must name the same parameters with the same shapes.
    pub fn load_state(&mut self, state: AdamState) -> Result<()> {
        if state.moments.len() != self.params.len() {
            return Err(MetricError::Checkpoint(format!(
                "optimiser state has {} parameters, the model {}",
                state.moments.len(),
                self.params.len()
            )));
        }
        for (mom, (name, var)) in state.moments.iter().zip(&self.params) {
            let n = var.elem_count();
            if &mom.name != name || mom.shape != var.dims() || mom.m.len() != n || mom.v.len() != n
            {
                return Err(MetricError::Checkpoint(format!(
                    "optimiser state entry `{}` {:?} does not match parameter `{name}` {:?}",
                    mom.name,
                    mom.shape,
                    var.dims()
                )));
            }
        }
        self.state = state;
        Ok(())
    }

    /// One update from `grads`. Parameters without a gradient are left alone (as PyTorch
    /// skips `p.grad is None`), moments included.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.state.step += 1;
        let t = self.state.step as i32;
        let c = self.config;
        let (b1, b2) = (c.beta1 as f32, c.beta2 as f32);
        // 1 − β in f64, then f32 (as PyTorch passes `1 - beta2` from Python): 1 − (β2 as
        // f32) would be off by 1e-5 relative.
        let (one_b1, one_b2) = ((1.0 - c.beta1) as f32, (1.0 - c.beta2) as f32);
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2_sqrt = (1.0 - c.beta2.powi(t)).sqrt() as f32;
        let step_size = (self.lr / bc1) as f32;
        let wd = c.weight_decay as f32;
        let eps = c.eps as f32;
        for ((name, var), mom) in self.params.iter().zip(&mut self.state.moments) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.flatten_all()?.to_vec1::<f32>()?;
            let mut p = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            if let Some(i) = g.iter().position(|v| !v.is_finite()) {
                return Err(MetricError::Input {
                    what: "gradient",
                    reason: format!("`{name}`[{i}] is {}", g[i]),
                });
            }
            for i in 0..p.len() {
                let gi = if wd != 0.0 { g[i] + wd * p[i] } else { g[i] };
                mom.m[i] = b1 * mom.m[i] + one_b1 * gi;
                mom.v[i] = b2 * mom.v[i] + one_b2 * gi * gi;
                let denom = mom.v[i].sqrt() / bc2_sqrt + eps;
                p[i] -= step_size * (mom.m[i] / denom);
            }
            let new = Tensor::from_vec(p, var.dims(), var.device())?;
            var.set(&new)?;
        }
        Ok(())
    }
}
