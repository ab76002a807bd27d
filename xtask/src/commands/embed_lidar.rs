//! `cargo xtask embed-lidar --run RUN_DIR --scans DIR --out OUT.npy`: MinkLoc descriptors of
//! a folder of MulRan Ouster scans, embedded as the run's evaluation does.

use std::path::PathBuf;

use radarloc_experiments::embed_lidar::embed_lidar;

/// Arguments of `embed-lidar`.
#[derive(clap::Args)]
pub struct Args {
    /// A train-lidar run folder (its config.toml and checkpoint.safetensors).
    #[arg(long)]
    run: PathBuf,
    /// Folder of LiDAR scans (*.bin, MulRan Ouster float32 × 4 points).
    #[arg(long)]
    scans: PathBuf,
    /// Output descriptors, (N, 256) float32 .npy; the file names in row order go to
    /// the same path with .txt.
    #[arg(long)]
    out: PathBuf,
    /// Scans per forward pass.
    #[arg(long, default_value_t = 16)]
    batch_size: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let s = embed_lidar(&args.run, &args.scans, &args.out, args.batch_size)?;
    println!(
        "{} descriptors of dimension {} in {} (row order: {})",
        s.scans,
        s.dim,
        s.out.display(),
        s.names.display()
    );
    Ok(())
}
