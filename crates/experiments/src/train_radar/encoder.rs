//! The learned radar models (RadarLoc, VGG-16/NetVLAD) behind the trainer's encoder
//! trait: built from a config with seeded weights, or loaded from a run folder.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rayon::prelude::*;

use radarloc_metric::Encoder;
use radarloc_polar::PolarImage;
use radarloc_radar_net::weights::load_state_dict;
use radarloc_radar_net::{init, is_buffer, RadarLoc, Vgg16NetVlad};

use super::config::{RadarModelKind, TrainRadarConfig};
use super::input::{to_batch, InputSpec, RadarImages};
use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::progress::Progress;
use crate::run_dir::{CONFIG_FILE, WEIGHTS_FILE};

/// Training images whose local descriptors initialise the NetVLAD centroids.
const NETVLAD_INIT_IMAGES: usize = 64;

/// The network behind a [`RadarEncoder`].
enum RadarNet {
    RadarLoc(Box<RadarLoc>),
    Vgg(Box<Vgg16NetVlad>),
}

/// A learned radar model behind the trainer's encoder trait.
pub struct RadarEncoder {
    varmap: VarMap,
    net: RadarNet,
    spec: InputSpec,
}

fn build(cfg: &TrainRadarConfig, vb: VarBuilder) -> Result<RadarNet> {
    Ok(match cfg.network {
        RadarModelKind::Radarloc => RadarNet::RadarLoc(Box::new(
            RadarLoc::new(&cfg.model, vb).map_err(|e| ExperimentError::model("RadarLoc", e))?,
        )),
        RadarModelKind::Vgg16Netvlad => RadarNet::Vgg(Box::new(
            Vgg16NetVlad::new(&cfg.vgg, vb)
                .map_err(|e| ExperimentError::model("VGG-16/NetVLAD", e))?,
        )),
    })
}

impl RadarEncoder {
    /// A fresh network of `cfg.network` with weights drawn from a seeded RNG
    /// ([`radarloc_radar_net::init::seeded_init`]).
    pub fn new(cfg: &TrainRadarConfig, seed: u64) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let enc = Self {
            net: build(cfg, vb)?,
            varmap,
            spec: InputSpec::of(cfg),
        };
        init::seeded_init(&enc.variables(), seed, cfg.vgg.assignment_alpha)
            .map_err(|e| ExperimentError::model(cfg.network.method_name(), e))?;
        Ok(enc)
    }

    /// NetVLAD's data-driven initialisation (VGG only; RadarLoc: nothing) from
    /// [`NETVLAD_INIT_IMAGES`] training images spread along `source`
    /// ([`radarloc_radar_net::init::init_netvlad_from_images`]).
    pub(crate) fn init_netvlad_from_data(&self, source: &RadarImages, seed: u64) -> Result<()> {
        let RadarNet::Vgg(vgg) = &self.net else {
            return Ok(());
        };
        let n = source.len();
        let count = NETVLAD_INIT_IMAGES.min(n);
        if count == 0 {
            return Ok(());
        }
        let idx: Vec<usize> = (0..count).map(|i| i * n / count).collect();
        let x = source.load_batch(&idx, None)?;
        match init::init_netvlad_from_images(vgg, &self.variables(), &x, seed)
            .map_err(|e| ExperimentError::model("VGG-16/NetVLAD", e))?
        {
            Some((rows, alpha)) => log::info!(
                "VGG-16/NetVLAD: {} centroids from {rows} local descriptors of {count} training images, α = {alpha:.1}",
                vgg.config().clusters
            ),
            None => log::warn!(
                "VGG-16/NetVLAD: fewer local descriptors than {} clusters, keeping the random centroids",
                vgg.config().clusters
            ),
        }
        Ok(())
    }

    /// The trained model of a run folder: its resolved `config.toml` and its
    /// `weights.safetensors` (every tensor of the file must be a variable of the network
    /// and vice versa).
    pub fn load_run(dir: &Path) -> Result<(Self, TrainRadarConfig)> {
        let cfg = TrainRadarConfig::from_toml(&dir.join(CONFIG_FILE))?;
        cfg.validate()?;
        let path = dir.join(WEIGHTS_FILE);
        if !path.is_file() {
            return Err(ExperimentError::bad_run(
                &path,
                "no trained weights (the run has not completed an epoch)",
            ));
        }
        let sd = load_state_dict(&path, DType::F32, &Device::Cpu)?;
        let n_file = sd.len();
        let varmap = VarMap::new();
        {
            let mut data = match varmap.data().lock() {
                Ok(d) => d,
                Err(poisoned) => poisoned.into_inner(),
            };
            for (name, t) in sd {
                let var = Var::from_tensor(&t).map_err(|e| ExperimentError::bad_run(&path, e))?;
                data.insert(name, var);
            }
        }
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let net = build(&cfg, vb).map_err(|e| ExperimentError::bad_run(&path, e))?;
        let enc = Self {
            varmap,
            net,
            spec: InputSpec::of(&cfg),
        };
        // A missing tensor would have been created fresh by the VarMap.
        let check = RadarEncoder::new(&cfg, 0)?;
        if check.variables().len() != n_file || enc.variables().len() != n_file {
            return Err(ExperimentError::bad_run(
                &path,
                format!(
                    "{n_file} tensors, the {} network of {} has {}",
                    cfg.network.name(),
                    dir.join(CONFIG_FILE).display(),
                    check.variables().len()
                ),
            ));
        }
        Ok((enc, cfg))
    }

    /// Descriptor dimension.
    pub fn descriptor_dim(&self) -> usize {
        match &self.net {
            RadarNet::RadarLoc(m) => m.descriptor_dim(),
            RadarNet::Vgg(m) => m.descriptor_dim(),
        }
    }

    /// Descriptors (eval mode, row-major) of normalised network inputs.
    pub fn describe(&self, inputs: &[PolarImage<f32>]) -> Result<Vec<f32>> {
        let x = to_batch(inputs, self.spec.input)?;
        let d = self.embed(&x, false)?;
        Ok(d.flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(radarloc_metric::MetricError::from)?)
    }

    /// Descriptors (eval mode, row-major) of prepared 384 × 128 images, as the evaluation
    /// embeds them (the model's input size, normalisation and canonical phase), in batches.
    pub fn describe_prepared(
        &self,
        images: &[PolarImage<u8>],
        batch_size: usize,
    ) -> Result<Vec<f32>> {
        self.describe_prepared_with(images, batch_size, None)
    }

    /// [`RadarEncoder::describe_prepared`], counting the images done on `progress`.
    pub fn describe_prepared_with(
        &self,
        images: &[PolarImage<u8>],
        batch_size: usize,
        mut progress: Option<&mut Progress>,
    ) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(images.len() * self.descriptor_dim());
        for chunk in images.chunks(batch_size.max(1)) {
            let inputs = chunk
                .par_iter()
                .map(|img| self.spec.eval_input(img))
                .collect::<Result<Vec<_>>>()?;
            out.extend(self.describe(&inputs)?);
            if let Some(p) = progress.as_deref_mut() {
                p.inc(chunk.len());
            }
        }
        Ok(out)
    }
}

impl Encoder for RadarEncoder {
    type Batch = Tensor;
    fn embed(&self, batch: &Tensor, train: bool) -> radarloc_metric::Result<Tensor> {
        let wrap = |e| radarloc_metric::MetricError::Candle(candle_core::Error::wrap(e));
        match &self.net {
            RadarNet::RadarLoc(m) => m.forward_t(batch, train).map_err(wrap),
            RadarNet::Vgg(m) => m.forward_t(batch, train).map_err(wrap),
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train_radar::input::{input_image, InputTransform};
    use crate::train_radar::InputConfig;
    use radarloc_polar::{normalize, NETWORK_SIZE};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Descriptors (eval mode, freshly initialised network) of a random prepared image
    /// rolled by `rolls` prepared-image columns, through the evaluation's input path.
    fn rolled_descriptors(cfg: &TrainRadarConfig, rolls: &[isize]) -> Vec<Vec<f32>> {
        cfg.validate().unwrap();
        let enc = RadarEncoder::new(cfg, 3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (w, h) = (NETWORK_SIZE.width, NETWORK_SIZE.height);
        let data: Vec<u8> = (0..w * h).map(|_| rng.random::<u8>()).collect();
        let img = PolarImage::from_vec(h, w, data).unwrap();
        let images: Vec<PolarImage<f32>> = rolls
            .iter()
            .map(|&roll| {
                let t = InputTransform {
                    roll,
                    fraction: 0.0,
                    flip: false,
                    canonical_period: cfg.canonical_period(),
                };
                let x = input_image(img.clone(), cfg.input, t).unwrap();
                normalize(&x, &cfg.normalize).unwrap()
            })
            .collect();
        let d = enc.describe(&images).unwrap();
        d.chunks(enc.descriptor_dim())
            .map(<[f32]>::to_vec)
            .collect()
    }

    /// ‖a − b‖ / ‖a‖.
    fn relative_diff(a: &[f32], b: &[f32]) -> f32 {
        let d: f32 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
        let n: f32 = a.iter().map(|x| x * x).sum();
        (d / n).sqrt()
    }

    #[test]
    fn canonical_phase_makes_descriptors_invariant_to_every_column_roll() {
        // RadarLoc at 384 × 64 (stride 32; rolls in input columns = prepared columns) and
        // VGG-16/NetVLAD at 96 × 32 (stride 16; rolls of 4 prepared columns = 1 input
        // column, applied after the resize).
        let radarloc = TrainRadarConfig {
            input: InputConfig {
                width: 384,
                height: 64,
                ..InputConfig::default()
            },
            ..TrainRadarConfig::default()
        };
        let vgg = TrainRadarConfig {
            network: RadarModelKind::Vgg16Netvlad,
            input: InputConfig {
                width: 96,
                height: 32,
                roll_before_resize: false,
                canonical_phase: false,
            },
            ..TrainRadarConfig::default()
        };
        for (base, scale) in [(radarloc, 1isize), (vgg, 4)] {
            let rolls: Vec<isize> = [0, 1, 7, 31, 100].iter().map(|r| r * scale).collect();
            let mut on = base.clone();
            on.input.canonical_phase = true;
            let d_on = rolled_descriptors(&on, &rolls);
            let d_off = rolled_descriptors(&base, &rolls);
            let name = base.network.name();
            for k in 1..rolls.len() {
                let on_diff = relative_diff(&d_on[0], &d_on[k]);
                let off_diff = relative_diff(&d_off[0], &d_off[k]);
                assert!(on_diff < 1e-5, "{name} roll {}: on {on_diff}", rolls[k]);
                assert!(off_diff > 1e-3, "{name} roll {}: off {off_diff}", rolls[k]);
            }
        }
    }
}
