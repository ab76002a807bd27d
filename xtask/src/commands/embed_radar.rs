//! `cargo xtask embed-radar (--weights W | --run RUN) (--images DIR | --tensor X.safetensors)
//! --out OUT`: RadarLoc descriptors in eval mode. `--run` embeds with a `train-radar` run's
//! trained weights exactly as its evaluation did (input size, normalisation, azimuth phase
//! canonicalisation from its `config.toml`).

use std::path::PathBuf;

use radarloc_experiments::embed::{embed_radar, EmbedInput, EmbedOptions, EmbedPreprocess};
use radarloc_experiments::embed::{NormalizeConfig, RadarLocConfig, RadarLocVariant};

/// Arguments of `embed-radar`.
#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["images", "tensor"])))]
#[command(group(clap::ArgGroup::new("model").required(true).args(["weights", "run"])))]
pub struct Args {
    /// Weights: a PyTorch state dict (.pth / .pt) or .safetensors with the published keys
    /// (input 384 × 128, no phase canonicalisation).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// A train-radar run folder: its weights.safetensors, embedded with its config.toml's
    /// network, input size, normalisation and `[input] canonical_phase`.
    #[arg(long, conflicts_with = "variant")]
    run: Option<PathBuf>,
    /// Folder of downsampled scans (*.png, 384 azimuths × 128 range bins, 8-bit).
    #[arg(long)]
    images: Option<PathBuf>,
    /// Safetensors file with the normalised input `x` (or its only tensor), shape (B, 1, 128, 384).
    #[arg(long)]
    tensor: Option<PathBuf>,
    /// Output descriptors, (N, 256) f32: .npy or .safetensors (tensor `descriptors`).
    #[arg(long)]
    out: PathBuf,
    /// Scans per forward pass.
    #[arg(long, default_value_t = 32)]
    batch_size: usize,
    /// Architecture (with --weights): the published code's, or the paper's (ECA after each
    /// block).
    #[arg(long, value_parser = ["published", "paper"])]
    variant: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let input = match (args.images, args.tensor) {
        (Some(dir), None) => EmbedInput::Images(dir),
        (None, Some(t)) => EmbedInput::Tensor(t),
        _ => anyhow::bail!("give exactly one of --images and --tensor"),
    };
    let options = match (args.weights, args.run) {
        (None, Some(run)) => EmbedOptions::from_run(&run, input, args.out, args.batch_size)?,
        (Some(weights), None) => {
            let variant = if args.variant.as_deref() == Some("paper") {
                RadarLocVariant::Paper
            } else {
                RadarLocVariant::Published
            };
            EmbedOptions {
                weights,
                input,
                out: args.out,
                batch_size: args.batch_size,
                network: RadarLocConfig {
                    variant,
                    ..RadarLocConfig::default()
                },
                normalize: NormalizeConfig::default(),
                preprocess: EmbedPreprocess::default(),
            }
        }
        _ => anyhow::bail!("give exactly one of --weights and --run"),
    };
    let s = embed_radar(&options)?;
    log::info!(
        "{} descriptors of length {} → {}",
        s.count,
        s.dim,
        s.out.display()
    );
    if let Some(names) = s.names {
        log::info!("row order → {}", names.display());
    }
    Ok(())
}
