//! `cargo xtask fuzz --target <reader> --seconds N`: seeded mutation fuzzing of the public
//! readers. The fuzzer is its own binary (`radarloc-fuzz`, crate `crates/fuzz`) because it
//! installs a counting global allocator, the peak-allocation guard, which the other
//! commands must not pay for; this command builds and runs it in release mode with the
//! arguments given (`cargo xtask fuzz --help` lists them).

use std::process::Command;

use anyhow::{bail, Context};

/// Arguments of `fuzz`: passed on unchanged to `radarloc-fuzz`.
#[derive(clap::Args)]
#[command(disable_help_flag = true)]
pub struct Args {
    /// `radarloc-fuzz` arguments, e.g. `--target scan-png --seconds 60` or `--list`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    args: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(&cargo)
        .args([
            "run",
            "--release",
            "--package",
            "radarloc-fuzz",
            "--bin",
            "radarloc-fuzz",
            "--",
        ])
        .args(&args.args)
        .status()
        .with_context(|| format!("running {}", cargo.to_string_lossy()))?;
    if !status.success() {
        bail!("radarloc-fuzz failed ({status})");
    }
    Ok(())
}
