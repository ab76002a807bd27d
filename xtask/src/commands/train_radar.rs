//! `cargo xtask train-radar`: the paper's main experiment (train RadarLoc and, with the
//! config's `[baseline]`, the VGG-16/NetVLAD baseline; evaluate them beside Ring key and
//! ScanContext on every evaluation set, with and without rotation).

use std::path::{Path, PathBuf};

use radarloc_experiments::config::load_toml_or_default;
use radarloc_experiments::train_radar::{
    run as run_experiment, RadarModelKind, TrainRadarConfig, TrainRadarRequest, CONFIG_FILE,
};

/// Config used when neither `--config` nor `--data-root` is given (the synthetic default).
const SYNTHETIC_CONFIG: &str = "configs/radarloc-synthetic.toml";
/// The same for `--model vgg16-netvlad`.
const VGG_SYNTHETIC_CONFIG: &str = "configs/vgg16-netvlad-synthetic.toml";

/// Arguments of `train-radar`.
#[derive(clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML). Default: `configs/radarloc-synthetic.toml` on the
    /// synthetic data, the paper's values (`configs/radarloc.toml`) with `--data-root`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Dataset root (MulRan sequences, optionally RobotCar traversals); the synthetic
    /// `small` default is generated into data/synthetic-small when absent.
    #[arg(long)]
    data_root: Option<PathBuf>,
    /// Number of RadarLoc's training epochs (overrides the config; with --resume, the new
    /// total). The baseline keeps its own config's epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Resume the run in this folder (its config.toml is used).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Network to train: `radarloc` or `vgg16-netvlad` (the VGG-16/NetVLAD baseline
    /// alone; default config on the synthetic data: configs/vgg16-netvlad-synthetic.toml).
    /// Overrides the config's `network`; `vgg16-netvlad` also drops its `[baseline]`.
    #[arg(long, value_name = "MODEL")]
    model: Option<String>,
    /// Do not train the config's `[baseline]` model (the synthetic default trains the
    /// VGG-16/NetVLAD baseline after RadarLoc, configs/vgg16-netvlad-synthetic.toml).
    #[arg(long)]
    no_baseline: bool,
    /// Also evaluate the trained model of an earlier run folder (its config.toml and
    /// weights.safetensors) on the same sets and rotations, as extra rows of every table;
    /// repeatable. E.g. train the baseline first
    /// (`train-radar --model vgg16-netvlad --run-dir runs/vgg`), then
    /// `train-radar --with-run runs/vgg` for one report with Ring key, ScanContext,
    /// VGG-16/NetVLAD and RadarLoc.
    #[arg(long, value_name = "RUN_DIR")]
    with_run: Vec<PathBuf>,
    /// Run folder (default runs/<UTC time>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Seed of the weights, sampler and augmentation of both models (overrides the config;
    /// the baseline always uses the run's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let root = repo_root();
    let model = args
        .model
        .as_deref()
        .map(RadarModelKind::parse)
        .transpose()?;
    let synthetic_config = match model {
        Some(RadarModelKind::Vgg16Netvlad) => VGG_SYNTHETIC_CONFIG,
        _ => SYNTHETIC_CONFIG,
    };
    let mut config: TrainRadarConfig = match (&args.resume, &args.config, &args.data_root) {
        (Some(dir), _, _) => load_toml_or_default(Some(&dir.join(CONFIG_FILE)))?,
        (None, Some(c), _) => load_toml_or_default(Some(c))?,
        (None, None, None) => load_toml_or_default(Some(&root.join(synthetic_config)))?,
        (None, None, Some(_)) => TrainRadarConfig::default(),
    };
    if let Some(m) = model {
        if args.resume.is_some() && m != config.network {
            anyhow::bail!(
                "--model {} differs from the resumed run's network {}",
                m.name(),
                config.network.name()
            );
        }
        config.network = m;
        if m == RadarModelKind::Vgg16Netvlad {
            config.baseline.vgg16_netvlad = None;
        }
    }
    if args.no_baseline {
        config.baseline.vgg16_netvlad = None;
    }
    if let Some(e) = args.epochs {
        config.train.epochs = e;
    }
    if let Some(s) = args.seed {
        config.train.seed = s;
    }
    if args.quiet {
        config.train.progress = false;
    }
    let report = run_experiment(&TrainRadarRequest {
        config,
        data_root: args.data_root,
        repo_root: root,
        run_dir: args.run_dir,
        resume: args.resume,
        with_runs: args.with_run,
    })?;
    println!(
        "{:<12} {:<28} {:>10} {:>10}",
        "set", "method", "R@1 5 m", "R@1 10 m"
    );
    let fmt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.3}"));
    for r in &report.recall_at_1 {
        let label = match r.rotation.label() {
            "" => r.method.clone(),
            l => format!("{} ({l})", r.method),
        };
        println!(
            "{:<12} {:<28} {:>10} {:>10}",
            r.set,
            label,
            fmt(r.at_5m),
            fmt(r.at_10m)
        );
    }
    println!(
        "run folder {} (data {:.0} s, training {:.0} s, evaluation {:.0} s)",
        report.run_dir.display(),
        report.seconds_data,
        report.seconds_train,
        report.seconds_eval
    );
    if let Some(b) = &report.baseline {
        println!(
            "VGG-16/NetVLAD baseline {} ({} epochs, training {:.0} s)",
            b.run_dir.display(),
            b.epochs,
            b.seconds_train
        );
    }
    Ok(())
}
