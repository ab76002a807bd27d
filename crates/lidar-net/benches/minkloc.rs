//! MinkLoc speed on a real LiDAR scan (the KITTI fixture, 121 618 points; synthetic streets
//! when the fixture folder is absent): preprocessing (ground removal + polar quantisation),
//! eval-mode inference of one scan, and one training step (forward + backward) on a batch
//! of 8 augmented copies.
//!
//! `cargo bench -p radarloc-lidar-net --bench minkloc`

use std::hint::black_box;
use std::path::PathBuf;

use candle_core::{DType, Device, Var};
use candle_nn::{VarBuilder, VarMap};
use criterion::{criterion_group, criterion_main, Criterion};
use radarloc_lidar_net::{
    augment, preprocess, quantize, remove_ground, seeded_init, MinkLoc, MinkLocBatch,
    MinkLocConfig, PointAugmentConfig, PreprocessConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn fixture_points() -> (Vec<[f32; 3]>, f32) {
    let path = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/fixtures/real/lidar/kitti00_000094.bin"
    ));
    match std::fs::read(&path) {
        Ok(bytes) => {
            let pts = bytes
                .chunks_exact(16)
                .map(|c| {
                    let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
                    [f(0), f(4), f(8)]
                })
                .collect();
            // KITTI's sensor is 1.73 m above the road.
            (pts, -1.5)
        }
        Err(_) => {
            eprintln!("{} not found: synthetic street instead", path.display());
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let pts = (0..65_536)
                .map(|_| {
                    let a: f32 = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
                    let r: f32 = rng.random_range(2.0..60.0);
                    [r * a.cos(), r * a.sin(), rng.random_range(-1.5..4.0)]
                })
                .collect();
            (pts, -0.9)
        }
    }
}

fn bench(c: &mut Criterion) {
    let (points, ground_z) = fixture_points();
    let cfg = PreprocessConfig {
        ground_z,
        ..PreprocessConfig::default()
    };
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = MinkLoc::new(&MinkLocConfig::default(), vb).unwrap();
    let vars: Vec<(String, Var)> = {
        let d = varmap.data().lock().unwrap();
        d.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    };
    seeded_init(&vars, 0).unwrap();

    let voxels = preprocess(&points, &cfg).unwrap();
    eprintln!("{} points → {} polar voxels", points.len(), voxels.len());
    c.bench_function("preprocess (ground removal + polar quantisation)", |b| {
        b.iter(|| black_box(preprocess(black_box(&points), &cfg).unwrap()))
    });
    let one = MinkLocBatch::new(std::slice::from_ref(&voxels)).unwrap();
    let mut g = c.benchmark_group("minkloc");
    g.sample_size(10);
    g.bench_function("inference, 1 scan (eval mode, kernel maps included)", |b| {
        b.iter(|| {
            // A fresh coordinate set each time: kernel maps are rebuilt as for a new scan.
            let batch = MinkLocBatch::new(std::slice::from_ref(&voxels)).unwrap();
            black_box(model.forward_t(&batch, false).unwrap())
        })
    });
    g.bench_function("inference, 1 scan (kernel maps cached)", |b| {
        b.iter(|| black_box(model.forward_t(&one, false).unwrap()))
    });
    let above = remove_ground(&points, ground_z).unwrap();
    let aug = PointAugmentConfig::default();
    let clouds: Vec<_> = (0..8)
        .map(|i| {
            let mut p = above.clone();
            augment(&mut p, &aug, &mut ChaCha8Rng::seed_from_u64(i));
            quantize(&p, &cfg).unwrap()
        })
        .collect();
    g.bench_function("training step, batch of 8 (forward + backward)", |b| {
        b.iter(|| {
            let batch = MinkLocBatch::new(&clouds).unwrap();
            let d = model.forward_t(&batch, true).unwrap();
            black_box(d.sqr().unwrap().sum_all().unwrap().backward().unwrap())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
