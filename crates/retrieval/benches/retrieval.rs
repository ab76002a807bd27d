//! Retrieval benchmarks (numbers in BENCHMARKS.md, peers in `benches/peers/`):
//!
//! - `knn/6000x6000x256_k25`: index 6 000 random 256-d map descriptors and find the 25
//!   nearest of 6 000 queries (the faiss `IndexFlatL2` add + search peer), with the
//!   kernel `KnnKernel::Auto` picks on this CPU; `knn/6000x6000x256_k25_f32` the same with
//!   the f32 AVX-512 kernel forced (`KnnKernel::Avx512`), the code before the bf16 kernels,
//!   measured in the same run;
//! - `scancontext/2000x2000`: prepare 2 000 map scans (40 × 120) and rank 2 000 queries by
//!   ring key + ScanContext re-ranking of 50 candidates (the NumPy peer).
//!
//! `cargo bench -p radarloc-retrieval --bench retrieval`; `bash benches/peers/run_retrieval_peers.sh`
//! runs these and the peers in one go and prints the ratios.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use radarloc_retrieval::{
    DescriptorIndex, Descriptors, KnnConfig, KnnKernel, PolarGrid, ScanContextConfig,
    ScanContextIndex, RINGS, SECTORS,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr_like::standard_normal;

/// Box–Muller normals (rand_distr is not a dependency of this crate).
mod rand_distr_like {
    use rand::Rng;
    pub fn standard_normal(rng: &mut impl Rng) -> f32 {
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random();
        ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
    }
}

fn normal_descriptors(set: &'static str, n: usize, dim: usize, seed: u64) -> Descriptors {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Descriptors::new(
        set,
        (0..n * dim).map(|_| standard_normal(&mut rng)).collect(),
        dim,
    )
    .expect("finite random descriptors")
}

/// Random scans with ~15 % empty azimuth columns and heavy-tailed intensities, the same
/// distribution as `benches/peers/retrieval_peers.py`.
fn random_grids(n: usize, seed: u64) -> Vec<PolarGrid> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let empty: Vec<bool> = (0..SECTORS).map(|_| rng.random_bool(0.15)).collect();
            let data = (0..RINGS * SECTORS)
                .map(|p| {
                    if empty[p % SECTORS] {
                        0.0
                    } else {
                        rng.random::<f32>().powi(3)
                    }
                })
                .collect();
            PolarGrid::new("bench scans", i, data, RINGS, SECTORS).expect("valid grid")
        })
        .collect()
}

fn knn(c: &mut Criterion) {
    let (n, dim, k) = (6000, 256, 25);
    let map = normal_descriptors("map descriptors", n, dim, 0);
    let queries = normal_descriptors("query descriptors", n, dim, 1);
    let mut group = c.benchmark_group("knn");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("6000x6000x256_k25", |b| {
        b.iter(|| {
            let index = DescriptorIndex::new(map.clone()).expect("index");
            index.search(&queries, k).expect("search")
        })
    });
    let f32_kernel = KnnConfig {
        kernel: KnnKernel::Avx512,
        ..KnnConfig::default()
    };
    group.bench_function("6000x6000x256_k25_f32", |b| {
        b.iter(|| {
            let index =
                DescriptorIndex::with_config(map.clone(), f32_kernel.clone()).expect("index");
            index.search(&queries, k).expect("search")
        })
    });
    group.finish();
}

fn scancontext(c: &mut Criterion) {
    let n = 2000;
    let map = random_grids(n, 2);
    let queries = random_grids(n, 3);
    let mut group = c.benchmark_group("scancontext");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10));
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("2000x2000", |b| {
        b.iter(|| {
            let index = ScanContextIndex::new(&map, ScanContextConfig::default()).expect("index");
            index.rankings(&queries, 25).expect("rankings")
        })
    });
    group.finish();
}

criterion_group!(benches, knn, scancontext);
criterion_main!(benches);
