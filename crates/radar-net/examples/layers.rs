//! Per-layer timing of the cylindrical convolutions of RadarLoc at one batch size:
//! forward, backward-input and backward-weight of every conv geometry of the network,
//! process CPU time per call (for a loaded machine) and wall time.
//!
//! `cargo run --release -p radarloc-radar-net --example layers -- [batch] [reps] [auto|gemm|direct] [name filter]`
//!
//! GF/s are per CPU second (the wall time suffers from other processes on a loaded machine).

use anyhow::{Context, Result};
use candle_core::{Device, Tensor};
use radarloc_radar_net::kernels;
use std::time::Instant;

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

fn time(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<(f64, f64)> {
    f()?;
    let (t, c) = (Instant::now(), cpu_ms()?);
    for _ in 0..reps {
        f()?;
    }
    Ok((
        t.elapsed().as_secs_f64() * 1e3 / reps as f64,
        (cpu_ms()? - c) / reps as f64,
    ))
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let b: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(16);
    let reps: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(20);
    let algo = match args.get(3).map(String::as_str) {
        Some("gemm") => kernels::ConvAlgo::Gemm,
        Some("direct") => kernels::ConvAlgo::Direct,
        _ => kernels::ConvAlgo::Auto,
    };
    let filter = args.get(4).cloned().unwrap_or_default();
    println!(
        "batch {b}, {algo:?}, {} threads",
        rayon::current_num_threads()
    );
    // (name, ci, h, w, co, k, stride)
    let layers = [
        ("conv0", 1, 128, 384, 32, 5, 2),
        ("b1.conv1", 32, 64, 192, 32, 3, 2),
        ("b1.conv2", 32, 32, 96, 32, 3, 1),
        ("b1.ds", 32, 64, 192, 32, 1, 2),
        ("b2.conv1", 32, 32, 96, 64, 3, 2),
        ("b2.conv2", 64, 16, 48, 64, 3, 1),
        ("b2.ds", 32, 32, 96, 64, 1, 2),
        ("b3.conv1", 64, 16, 48, 128, 3, 2),
        ("b3.conv2", 128, 8, 24, 128, 3, 1),
        ("b3.ds", 64, 16, 48, 128, 1, 2),
        ("b4.conv1", 128, 8, 24, 256, 3, 2),
        ("b4.conv2", 256, 4, 12, 256, 3, 1),
        ("b4.ds", 128, 8, 24, 256, 1, 2),
        ("lat3", 128, 8, 24, 256, 1, 1),
        ("lat4", 256, 4, 12, 256, 1, 1),
    ];
    let dev = &Device::Cpu;
    let mut tot = [0.0f64; 6];
    for (name, ci, h, w, co, k, s) in layers {
        if !name.contains(filter.as_str()) {
            continue;
        }
        let dims = [b, ci, h, w];
        let x = Tensor::randn(0f32, 1f32, &dims[..], dev)?;
        let wt = Tensor::randn(0f32, 0.1f32, (co, ci, k, k), dev)?;
        let y = kernels::cyl_conv2d_with(&x, &wt, s, k / 2, algo)?;
        let gy = Tensor::randn(0f32, 1f32, y.dims(), dev)?;
        let geom = kernels::CylConvGeom::new(&dims, wt.dims(), s, k / 2)?;
        let gf = geom.flops() / 1e9;
        let f = time(reps, || {
            kernels::cyl_conv2d_with(&x, &wt, s, k / 2, algo)?;
            Ok(())
        })?;
        let bi = time(reps, || {
            kernels::cyl_conv2d_bwd_input_with(&gy, &wt, &dims, s, k / 2, algo)?;
            Ok(())
        })?;
        let bw = time(reps, || {
            kernels::cyl_conv2d_bwd_weight(&x, &gy, wt.dims(), s, k / 2, algo)?;
            Ok(())
        })?;
        for (i, v) in [f.0, f.1, bi.0, bi.1, bw.0, bw.1].iter().enumerate() {
            tot[i] += v;
        }
        println!(
            "{name:9} {gf:6.3} GFLOP  fwd {:7.2} ms ({:5.1} cpu, {:5.1} GF/s)  bwd-in {:7.2} ms ({:5.1} cpu, {:5.1} GF/s)  bwd-w {:7.2} ms ({:5.1} cpu, {:5.1} GF/s)",
            f.0, f.1, gf / f.1 * 1e3, bi.0, bi.1, gf / bi.1 * 1e3, bw.0, bw.1, gf / bw.1 * 1e3
        );
    }
    println!(
        "total     fwd {:.1} ms ({:.1} cpu)  bwd-in {:.1} ms ({:.1} cpu)  bwd-w {:.1} ms ({:.1} cpu)",
        tot[0], tot[1], tot[2], tot[3], tot[4], tot[5]
    );
    Ok(())
}
