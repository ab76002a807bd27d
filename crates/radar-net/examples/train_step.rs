//! Runs batch-16 RadarLoc training steps (train-mode forward + loss + backward) or eval
//! forwards and prints the wall time of each and the process's peak resident memory.
//! `vgg-train` / `vgg-eval` do the same for the VGG-16/NetVLAD baseline in the shape of the
//! synthetic default (`configs/vgg16-netvlad-synthetic.toml`: channels 32 … 256, 1 × 64 × 192
//! input), the shape of `benches/torch_vgg_reference.py`.
//!
//! `cargo run --release -p radarloc-radar-net --example train_step -- [train|eval|vgg-train|vgg-eval] [steps] [batch] [custom|stock] [f32|bf16]`
//! (`bf16`: RadarLoc's opt-in bf16 inference, `InferencePrecision::Bf16`; its result line ends in `_bf16`).

use anyhow::{Context, Result};
use candle_core::ModuleT;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use radarloc_radar_net::{
    ConvKernels, InferencePrecision, RadarLoc, RadarLocConfig, Vgg16NetVlad, Vgg16NetVladConfig,
};
use std::time::Instant;

fn pair_loss(d: &Tensor) -> Result<Tensor> {
    let dist = |i: usize, j: usize| -> Result<Tensor> {
        Ok((d.get(i)? - d.get(j)?)?.sqr()?.sum_all()?.sqrt()?)
    };
    let mut loss = dist(0, 1)?;
    for k in 1..d.dim(0)? / 2 {
        loss = (loss + dist(2 * k, 2 * k + 1)?)?;
    }
    Ok((loss - dist(0, 2)?)?)
}

/// Peak resident set size (VmHWM) of this process in MiB, from /proc/self/status.
fn peak_rss_mib() -> Result<f64> {
    let s = std::fs::read_to_string("/proc/self/status")?;
    let line = s
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .context("no VmHWM in /proc/self/status")?;
    let kib: f64 = line
        .split_whitespace()
        .nth(1)
        .context("VmHWM value")?
        .parse()?;
    Ok(kib / 1024.0)
}

/// CPU time of this process in ms: the sum over its threads of the on-CPU time in
/// /proc/self/task/*/schedstat (nanoseconds; /proc/self/stat has only 10 ms ticks).
fn cpu_ms() -> Result<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task")? {
        let path = task?.path().join("schedstat");
        // a thread may exit between the listing and the read
        let Ok(s) = std::fs::read_to_string(&path) else {
            continue;
        };
        let first = s
            .split_whitespace()
            .next()
            .with_context(|| format!("empty {}", path.display()))?;
        ns += first.parse::<u64>()?;
    }
    Ok(ns as f64 / 1e6)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map(String::as_str).unwrap_or("train");
    let steps: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let batch: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(16);
    let kernels = match args.get(4).map(String::as_str) {
        Some("stock") => ConvKernels::Stock,
        _ => ConvKernels::Custom,
    };
    let inference_precision = match args.get(5).map(String::as_str) {
        Some("bf16") => InferencePrecision::Bf16,
        _ => InferencePrecision::F32,
    };
    let suffix = match inference_precision {
        InferencePrecision::Bf16 => "_bf16",
        InferencePrecision::F32 => "",
    };
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let (net, x): (Box<dyn ModuleT>, Tensor) = if mode.starts_with("vgg-") {
        let cfg = Vgg16NetVladConfig {
            channels: [32, 64, 128, 256, 256],
            kernels,
            ..Default::default()
        };
        let net = Vgg16NetVlad::new(&cfg, vb)?;
        let x = Tensor::randn(0f32, 1f32, (batch, 1, 64, 192), &Device::Cpu)?;
        (Box::new(net), x)
    } else {
        let net = RadarLoc::new(
            &RadarLocConfig {
                kernels,
                inference_precision,
                ..Default::default()
            },
            vb,
        )?;
        let x = Tensor::randn(0f32, 1f32, (batch, 1, 128, 384), &Device::Cpu)?;
        (Box::new(net), x)
    };
    let mode = mode.replace('-', "_");
    let base = peak_rss_mib()?;
    let mut times = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..steps {
        let t = Instant::now();
        let c = cpu_ms()?;
        if mode.ends_with("eval") {
            std::hint::black_box(net.forward_t(&x, false)?);
        } else {
            let loss = pair_loss(&net.forward_t(&x, true)?)?;
            std::hint::black_box(loss.backward()?);
        }
        times.push(t.elapsed().as_secs_f64() * 1e3);
        cpu.push(cpu_ms()? - c);
    }
    // the first two are warm-ups
    let warm = if steps > 3 { 2 } else { 0 };
    let times = times.split_off(warm);
    let mut cpu = cpu.split_off(warm);
    cpu.sort_by(f64::total_cmp);
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
    let min = sorted.first().copied().unwrap_or(f64::NAN);
    let cpu_median = cpu.get(cpu.len() / 2).copied().unwrap_or(f64::NAN);
    println!(
        "RESULT {mode}_b{batch}_{kernels:?}{suffix} median {median:.1} ms min {min:.1} ms cpu {cpu_median:.1} ms threads {} (times {times:.1?})",
        rayon::current_num_threads()
    );
    println!(
        "peak RSS {:.0} MiB (after building the network and input: {base:.0} MiB)",
        peak_rss_mib()?
    );
    Ok(())
}
