//! The opt-in bf16 inference path (`InferencePrecision::Bf16`): on CPUs with AVX512_BF16
//! the descriptors differ from f32 by bf16 rounding only; elsewhere the f32 fallback gives
//! the f32 descriptors bit for bit. Training is unaffected by the setting.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use radarloc_radar_net::{InferencePrecision, RadarLoc, RadarLocConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` values uniform in [lo, hi) from a ChaCha8 RNG seeded with `seed`.
fn uniform(n: usize, lo: f32, hi: f32, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

fn has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Two networks sharing one set of seeded random weights, f32 and bf16 inference.
fn networks() -> (RadarLoc, RadarLoc) {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let f32_net = RadarLoc::new(
        &RadarLocConfig::default(),
        VarBuilder::from_varmap(&varmap, DType::F32, &dev),
    )
    .unwrap();
    let bf16_net = RadarLoc::new(
        &RadarLocConfig {
            inference_precision: InferencePrecision::Bf16,
            ..RadarLocConfig::default()
        },
        VarBuilder::from_varmap(&varmap, DType::F32, &dev),
    )
    .unwrap();
    // Seeded convolution weights (their initialisers draw from candle's unseeded RNG; every
    // other parameter starts at a constant): fan-in scaled uniforms.
    let mut vars: Vec<_> = varmap.data().lock().unwrap().clone().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    for (i, (_, var)) in vars.iter().enumerate().filter(|(_, (_, v))| v.rank() == 4) {
        let shape = var.shape().clone();
        let n = shape.elem_count();
        let b = (3.0 / (n / shape.dims()[0]) as f32).sqrt();
        let v = uniform(n, -b, b, 100 + i as u64);
        var.set(&Tensor::from_vec(v, shape, &dev).unwrap()).unwrap();
    }
    (f32_net, bf16_net)
}

fn input(batch: usize) -> Tensor {
    // non-negative like normalised radar intensities
    let v = uniform(batch * 64 * 192, 0.0, 1.0, 11 + batch as u64);
    Tensor::from_vec(v, (batch, 1, 64, 192), &Device::Cpu).unwrap()
}

#[test]
fn bf16_descriptors_are_close_to_f32_and_differ_only_where_supported() {
    let (f32_net, bf16_net) = networks();
    for batch in [1, 3] {
        let x = input(batch);
        let a: Vec<Vec<f32>> = f32_net.forward_t(&x, false).unwrap().to_vec2().unwrap();
        let b: Vec<Vec<f32>> = bf16_net.forward_t(&x, false).unwrap().to_vec2().unwrap();
        assert_eq!(a.len(), batch);
        for (da, db) in a.iter().zip(&b) {
            let dot: f64 = da
                .iter()
                .zip(db)
                .map(|(&p, &q)| f64::from(p) * f64::from(q))
                .sum();
            let na: f64 = da.iter().map(|&p| f64::from(p).powi(2)).sum::<f64>().sqrt();
            let nb: f64 = db.iter().map(|&q| f64::from(q).powi(2)).sum::<f64>().sqrt();
            let cos = dot / (na * nb);
            assert!(
                cos > 0.999,
                "batch {batch}: cosine of bf16 vs f32 descriptors {cos}"
            );
        }
        if has_bf16() {
            assert_ne!(a, b, "batch {batch}: the bf16 path did not run");
        } else {
            assert_eq!(a, b, "batch {batch}: the fallback must be the f32 path");
        }
    }
}

#[test]
fn training_forward_ignores_the_inference_precision() {
    let (f32_net, bf16_net) = networks();
    let x = input(2);
    let a: Vec<Vec<f32>> = f32_net.forward_t(&x, true).unwrap().to_vec2().unwrap();
    let b: Vec<Vec<f32>> = bf16_net.forward_t(&x, true).unwrap().to_vec2().unwrap();
    assert_eq!(a, b);
}
