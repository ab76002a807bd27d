//! `cargo run --release -p radarloc-retrieval --example knn_profile -- [ROUNDS [QUERY_BLOCK
//! MAP_BLOCK]]`: the kNN benchmark's workload (6 000 queries × 6 000 × 256-d N(0, 1), k = 25,
//! index build included) in a loop, for `perf record` and block-size trials; prints the time
//! of every round.

use radarloc_retrieval::{DescriptorIndex, Descriptors, KnnConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn normal(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n * dim)
        .map(|_| {
            let u1: f64 = rng.random_range(f64::EPSILON..1.0);
            let u2: f64 = rng.random();
            ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let arg = |i: usize, default: usize| -> anyhow::Result<usize> {
        Ok(std::env::args().nth(i).map_or(Ok(default), |s| s.parse())?)
    };
    let rounds = arg(1, 5)?;
    let defaults = KnnConfig::default();
    let config = KnnConfig {
        query_block: arg(2, defaults.query_block)?,
        map_block: arg(3, defaults.map_block)?,
        ..defaults
    };
    let (n, dim, k) = (6000, 256, 25);
    let map = Descriptors::new("map", normal(n, dim, 0), dim)?;
    let queries = Descriptors::new("queries", normal(n, dim, 1), dim)?;
    for r in 0..rounds {
        let t = std::time::Instant::now();
        let index = DescriptorIndex::with_config(map.clone(), config.clone())?;
        let nn = index.search(&queries, k)?;
        println!(
            "round {r}: {:.3} s (first neighbour of query 0: {})",
            t.elapsed().as_secs_f64(),
            nn.indices(0)[0]
        );
    }
    Ok(())
}
