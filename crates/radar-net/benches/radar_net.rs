//! Criterion benchmarks of the RadarLoc network and its convolution kernels (CPU, f32).
//!
//! `cargo bench -p radarloc-radar-net --bench radar_net` — compare with PyTorch run at the
//! same time: `benches/torch_reference.py` (see BENCHMARKS.md).

use anyhow::Result;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use radarloc_radar_net::{kernels, stock, ConvKernels, RadarLoc, RadarLocConfig};
use std::hint::black_box;
use std::time::Duration;

fn net(kernels: ConvKernels) -> Result<(RadarLoc, VarMap)> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let cfg = RadarLocConfig {
        kernels,
        ..RadarLocConfig::default()
    };
    Ok((RadarLoc::new(&cfg, vb)?, varmap))
}

fn input(b: usize) -> Result<Tensor> {
    Ok(Tensor::randn(0f32, 1f32, (b, 1, 128, 384), &Device::Cpu)?)
}

/// The fixture's loss: Σ_k ‖d_{2k} − d_{2k+1}‖ − ‖d_0 − d_2‖.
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

fn train_step(net: &RadarLoc, x: &Tensor) -> Result<f32> {
    let loss = pair_loss(&net.forward_t(x, true)?)?;
    let grads = loss.backward()?;
    black_box(&grads);
    Ok(loss.to_scalar::<f32>()?)
}

fn bench_network(c: &mut Criterion) {
    let mut g = c.benchmark_group("radarloc");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8));
    for kn in [ConvKernels::Custom, ConvKernels::Stock] {
        let (net, _vm) = net(kn).expect("network");
        for b in [1usize, 16] {
            let x = input(b).expect("input");
            g.bench_with_input(
                BenchmarkId::new(format!("eval_forward_{kn:?}"), b),
                &x,
                |bch, x| bch.iter(|| net.forward_t(black_box(x), false).expect("forward")),
            );
        }
        let x = input(16).expect("input");
        g.bench_with_input(
            BenchmarkId::new(format!("train_step_{kn:?}"), 16),
            &x,
            |bch, x| bch.iter(|| train_step(&net, black_box(x)).expect("train step")),
        );
    }
    g.finish();
}

/// The peer shape: conv 3×3 64→64 on 16×64×48×16 (0.906 GFLOP per pass).
fn bench_ops(c: &mut Criterion) {
    let mut g = c.benchmark_group("conv3x3_64x64_16x48x16");
    g.sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    let dims = [16usize, 64, 48, 16];
    let x = Tensor::randn(0f32, 1f32, &dims, &Device::Cpu).expect("x");
    let w =
        (Tensor::randn(0f32, 1f32, (64, 64, 3, 3), &Device::Cpu).expect("w") * 0.05).expect("w");
    let gy = Tensor::randn(0f32, 1f32, &dims, &Device::Cpu).expect("g");
    let geom = kernels::CylConvGeom::new(&dims, w.dims(), 1, 1).expect("geom");
    g.throughput(Throughput::Elements(geom.flops() as u64));
    g.bench_function("fwd_custom", |b| {
        b.iter(|| kernels::cyl_conv2d(&x, &w, 1, 1).expect("fwd"))
    });
    g.bench_function("bwd_input_custom", |b| {
        b.iter(|| kernels::cyl_conv2d_bwd_input(&gy, &w, &dims, 1, 1).expect("bwd-input"))
    });
    g.bench_function("bwd_weight_custom", |b| {
        b.iter(|| {
            kernels::cyl_conv2d_bwd_weight(&x, &gy, w.dims(), 1, 1, kernels::ConvAlgo::Auto)
                .expect("bwd-weight")
        })
    });
    g.bench_function("fwd_stock_cylpad", |b| {
        b.iter(|| stock::cyl_conv2d(&x, &w, 1, 1).expect("fwd"))
    });
    g.bench_function("fwd_bwd_stock_cylpad", |b| {
        let wv = Var::from_tensor(&w).expect("var");
        b.iter(|| {
            let y = stock::cyl_conv2d(&x, wv.as_tensor(), 1, 1).expect("fwd");
            (y * &gy)
                .and_then(|t| t.sum_all())
                .and_then(|t| t.backward())
                .expect("bwd")
        })
    });
    g.finish();
}

criterion_group!(benches, bench_ops, bench_network);
criterion_main!(benches);
