//! `embed`: RadarLoc descriptors (eval mode) for a folder of downsampled scans or for a
//! tensor of already-normalised inputs, written as `.npy` or `.safetensors`.
//!
//! Images: every `*.png` in the folder (sorted by file name), each 128 range rows × 384
//! azimuth columns, 8-bit; normalised as `(v / 255 − mean) / std` (mean 0.031, std 0.048).
//! The row order of the output is written beside it, one file name per line, to
//! `<OUT>.names.txt`.
//!
//! Tensor: the tensor named `x` (or the only tensor) of a safetensors file, shape
//! `(B, 1, 128, 384)`, any float dtype (computed in f32).
//!
//! A `train-radar` run ([`EmbedOptions::from_run`], `embed-radar --run DIR`) is embedded
//! exactly as its evaluation did: its `weights.safetensors`, and from its `config.toml` the
//! network, the normalisation, the input size (the 384 × 128 images area-downsampled to
//! it; a tensor must already have it) and the azimuth phase canonicalisation
//! (`[input] canonical_phase`, images only, since it needs the u8 column sums).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use radarloc_polar::NormalizeConfig;
use radarloc_polar::{
    canonicalize_azimuth_phase_in_place, normalize, read_downsampled, resize_area,
};
use radarloc_radar_net::candle_core::{DType, Device, Tensor};
use radarloc_radar_net::weights::load_radarloc;
use radarloc_radar_net::RadarLoc;
pub use radarloc_radar_net::{RadarLocConfig, RadarLocVariant};

use crate::error::{ExperimentError, Result};

/// Input height (range rows) the network is run at.
pub const INPUT_HEIGHT: usize = 128;
/// Input width (azimuth columns).
pub const INPUT_WIDTH: usize = 384;

/// What to embed.
#[derive(Debug, Clone, PartialEq)]
pub enum EmbedInput {
    /// A folder of downsampled 384 × 128 PNG scans.
    Images(PathBuf),
    /// A safetensors file holding `x` (or a single tensor) of shape (B, 1, 128, 384).
    Tensor(PathBuf),
}

/// Options of [`embed_radar`].
#[derive(Debug, Clone, PartialEq)]
pub struct EmbedOptions {
    /// Weights: PyTorch `.pth`/`.pt` state dict or `.safetensors`.
    pub weights: PathBuf,
    /// Images or tensor.
    pub input: EmbedInput,
    /// Output `.npy` or `.safetensors` (tensor `descriptors`, shape (N, 256), f32).
    pub out: PathBuf,
    /// Scans per forward pass.
    pub batch_size: usize,
    /// Network architecture.
    pub network: RadarLocConfig,
    /// Image normalisation (images only).
    pub normalize: NormalizeConfig,
    /// Network input size and phase canonicalisation.
    pub preprocess: EmbedPreprocess,
}

/// How images become network inputs (the published weights: [`EmbedPreprocess::default`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EmbedPreprocess {
    /// Input azimuth columns (≤ 384; images are area-downsampled to it).
    pub width: usize,
    /// Input range rows (≤ 128).
    pub height: usize,
    /// Roll every image by its canonical azimuth phase modulo this period (input columns)
    /// after the downsampling, as a run trained with `[input] canonical_phase` did.
    pub canonical_period: Option<usize>,
}

impl Default for EmbedPreprocess {
    /// 384 × 128, no canonicalisation.
    fn default() -> Self {
        Self {
            width: INPUT_WIDTH,
            height: INPUT_HEIGHT,
            canonical_period: None,
        }
    }
}

impl EmbedOptions {
    /// Options that embed with a `train-radar` run's trained RadarLoc exactly as its
    /// evaluation did: `run/weights.safetensors`, and the network, normalisation, input
    /// size and phase canonicalisation of `run/config.toml`.
    pub fn from_run(
        run: &Path,
        input: EmbedInput,
        out: PathBuf,
        batch_size: usize,
    ) -> Result<Self> {
        let config = run.join(crate::train_radar::CONFIG_FILE);
        if !config.is_file() {
            return Err(ExperimentError::bad_run(
                &config,
                "no such file (not a train-radar run folder)",
            ));
        }
        let cfg =
            <crate::train_radar::TrainRadarConfig as crate::config::ExperimentConfig>::from_toml(
                &config,
            )?;
        if cfg.network != crate::train_radar::RadarModelKind::Radarloc {
            return Err(ExperimentError::bad_run(
                &config,
                format!(
                    "the run trained {}, embed-radar embeds RadarLoc",
                    cfg.network.name()
                ),
            ));
        }
        cfg.validate()?;
        Ok(Self {
            weights: run.join(crate::train_radar::WEIGHTS_FILE),
            input,
            out,
            batch_size,
            network: cfg.model.clone(),
            normalize: cfg.normalize,
            preprocess: EmbedPreprocess {
                width: cfg.input.width,
                height: cfg.input.height,
                canonical_period: cfg.canonical_period(),
            },
        })
    }
}

/// What [`embed_radar`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct EmbedSummary {
    /// Descriptors computed.
    pub count: usize,
    /// Descriptor length.
    pub dim: usize,
    /// Descriptor file.
    pub out: PathBuf,
    /// Row-order file (images only).
    pub names: Option<PathBuf>,
}

fn candle_err(
    what: &Path,
) -> impl Fn(radarloc_radar_net::candle_core::Error) -> ExperimentError + '_ {
    move |e| ExperimentError::input(what, e)
}

/// Output format from the extension.
enum OutFormat {
    Npy,
    Safetensors,
}

fn out_format(out: &Path) -> Result<OutFormat> {
    match out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("npy") => Ok(OutFormat::Npy),
        Some("safetensors") => Ok(OutFormat::Safetensors),
        _ => Err(ExperimentError::input(
            out,
            "output must end in .npy or .safetensors",
        )),
    }
}

/// Sorted `*.png` files of `dir`.
fn list_pngs(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| ExperimentError::io(dir, e))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| ExperimentError::io(dir, e))?.path();
        if path.is_file()
            && path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("png"))
        {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(ExperimentError::input(dir, "no .png scans found"));
    }
    Ok(files)
}

/// Reads, downsamples, canonicalises and normalises one batch of 384 × 128 scans into a
/// (B, 1, height, width) f32 tensor.
fn image_batch(files: &[PathBuf], norm: &NormalizeConfig, pre: &EmbedPreprocess) -> Result<Tensor> {
    let mut data = Vec::with_capacity(files.len() * pre.height * pre.width);
    for f in files {
        let mut img = read_downsampled(f, INPUT_WIDTH, INPUT_HEIGHT)?;
        if (pre.width, pre.height) != (INPUT_WIDTH, INPUT_HEIGHT) {
            img = resize_area(&img, pre.width, pre.height)?;
        }
        if let Some(p) = pre.canonical_period {
            canonicalize_azimuth_phase_in_place(&mut img, p)?;
        }
        data.extend_from_slice(normalize(&img, norm)?.data());
    }
    let shape = (files.len(), 1, pre.height, pre.width);
    Tensor::from_vec(data, shape, &Device::Cpu).map_err(candle_err(Path::new("image batch")))
}

/// The input tensor of a safetensors file: `x`, or the only tensor; checked for shape
/// (B, 1, 128, 384) and finite values, converted to f32.
pub fn read_input_tensor(path: &Path) -> Result<Tensor> {
    read_input_tensor_of_size(path, INPUT_HEIGHT, INPUT_WIDTH)
}

/// [`read_input_tensor`] for an input of `height` × `width`.
fn read_input_tensor_of_size(path: &Path, height: usize, width: usize) -> Result<Tensor> {
    let mut map = radarloc_radar_net::candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(candle_err(path))?;
    let x = match map.remove("x") {
        Some(x) => x,
        None if map.len() == 1 => map
            .into_values()
            .next()
            .ok_or_else(|| ExperimentError::input(path, "no tensor"))?,
        None => {
            let mut names: Vec<_> = map.keys().cloned().collect();
            names.sort();
            return Err(ExperimentError::input(
                path,
                format!("no tensor named `x` and not exactly one tensor (found {names:?})"),
            ));
        }
    };
    let dims = x.dims().to_vec();
    if !matches!(dims.as_slice(), &[b, 1, h, w] if b > 0 && h == height && w == width) {
        return Err(ExperimentError::input(
            path,
            format!(
                "input tensor has shape {dims:?}, expected (B, 1, {height}, {width}) with B > 0"
            ),
        ));
    }
    if !x.dtype().is_float() {
        return Err(ExperimentError::input(
            path,
            format!("input tensor has dtype {:?}, expected a float", x.dtype()),
        ));
    }
    let x = x.to_dtype(DType::F32).map_err(candle_err(path))?;
    let flat = x
        .flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(candle_err(path))?;
    if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
        let per = height * width;
        return Err(ExperimentError::input(
            path,
            format!(
                "input tensor holds a non-finite value ({}) at batch {}, row {}, column {}",
                flat[i],
                i / per,
                (i % per) / width,
                i % width
            ),
        ));
    }
    Ok(x)
}

fn write_descriptors(out: &Path, desc: &Tensor) -> Result<()> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    }
    match out_format(out)? {
        OutFormat::Npy => desc.write_npy(out).map_err(candle_err(out)),
        OutFormat::Safetensors => {
            let map = HashMap::from([("descriptors".to_string(), desc.clone())]);
            radarloc_radar_net::candle_core::safetensors::save(&map, out).map_err(candle_err(out))
        }
    }
}

fn descriptors(net: &RadarLoc, x: &Tensor) -> Result<Tensor> {
    Ok(net.forward_t(x, false)?)
}

/// Computes RadarLoc descriptors in eval mode and writes them to `options.out`.
pub fn embed_radar(options: &EmbedOptions) -> Result<EmbedSummary> {
    out_format(&options.out)?;
    if options.batch_size == 0 {
        return Err(ExperimentError::Shape(
            "batch size must be at least 1".into(),
        ));
    }
    options.normalize.validate()?;
    let pre = &options.preprocess;
    if pre.width == 0 || pre.height == 0 || pre.width > INPUT_WIDTH || pre.height > INPUT_HEIGHT {
        return Err(ExperimentError::Shape(format!(
            "input size {} × {} must be positive and at most {INPUT_WIDTH} × {INPUT_HEIGHT}",
            pre.width, pre.height
        )));
    }
    if let (EmbedInput::Tensor(path), Some(_)) = (&options.input, pre.canonical_period) {
        return Err(ExperimentError::input(
            path,
            "the model canonicalises the azimuth phase of its u8 input images, so it \
             embeds image folders (--images), not normalised tensors",
        ));
    }
    let net = load_radarloc(&options.weights, &options.network, DType::F32, &Device::Cpu)?;
    let (desc, names) = match &options.input {
        EmbedInput::Tensor(path) => {
            let x = read_input_tensor_of_size(path, pre.height, pre.width)?;
            let b = x.dim(0).map_err(candle_err(path))?;
            let mut parts = Vec::new();
            for start in (0..b).step_by(options.batch_size) {
                let n = options.batch_size.min(b - start);
                let xb = x.narrow(0, start, n).map_err(candle_err(path))?;
                parts.push(descriptors(&net, &xb)?);
            }
            (Tensor::cat(&parts, 0).map_err(candle_err(path))?, None)
        }
        EmbedInput::Images(dir) => {
            let files = list_pngs(dir)?;
            let mut parts = Vec::new();
            for chunk in files.chunks(options.batch_size) {
                parts.push(descriptors(
                    &net,
                    &image_batch(chunk, &options.normalize, pre)?,
                )?);
                log::debug!(
                    "embedded {} / {} scans",
                    parts.len() * options.batch_size,
                    files.len()
                );
            }
            (
                Tensor::cat(&parts, 0).map_err(candle_err(dir))?,
                Some(files),
            )
        }
    };
    write_descriptors(&options.out, &desc)?;
    let names_path = match names {
        Some(files) => {
            let mut p = options.out.clone().into_os_string();
            p.push(".names.txt");
            let p = PathBuf::from(p);
            let text: String = files
                .iter()
                .map(|f| {
                    format!(
                        "{}\n",
                        f.file_name()
                            .map(|n| n.to_string_lossy())
                            .unwrap_or_default()
                    )
                })
                .collect();
            std::fs::write(&p, text).map_err(|e| ExperimentError::io(&p, e))?;
            Some(p)
        }
        None => None,
    };
    let (count, dim) = desc.dims2().map_err(candle_err(&options.out))?;
    Ok(EmbedSummary {
        count,
        dim,
        out: options.out.clone(),
        names: names_path,
    })
}
