//! `cargo run --release -p radarloc-retrieval --example knn_profile -- [ROUNDS]`: the kNN
//! benchmark's workload (6 000 queries × 6 000 × 256-d N(0, 1), k = 25, index build
//! included) in a loop, for `perf record`; prints the time of every round.

use radarloc_retrieval::{DescriptorIndex, Descriptors};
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
    let rounds: usize = std::env::args().nth(1).map_or(Ok(5), |s| s.parse())?;
    let (n, dim, k) = (6000, 256, 25);
    let map = Descriptors::new("map", normal(n, dim, 0), dim)?;
    let queries = Descriptors::new("queries", normal(n, dim, 1), dim)?;
    for r in 0..rounds {
        let t = std::time::Instant::now();
        let index = DescriptorIndex::new(map.clone())?;
        let nn = index.search(&queries, k)?;
        println!(
            "round {r}: {:.3} s (first neighbour of query 0: {})",
            t.elapsed().as_secs_f64(),
            nn.indices(0)[0]
        );
    }
    Ok(())
}
