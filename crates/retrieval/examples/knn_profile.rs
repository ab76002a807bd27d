//! `cargo run --release -p radarloc-retrieval --example knn_profile -- [ROUNDS [QUERY_BLOCK
//! MAP_BLOCK [KERNEL [EXTRA_CANDIDATES]]]]`: the kNN benchmark's workload (6 000 queries × 6 000 × 256-d
//! N(0, 1), k = 25, index build included) in a loop, for `perf record`, block-size and
//! kernel trials (`KERNEL` = `auto` | `avx512` | `portable`, or `ab` to alternate
//! `avx512` and `auto` round by round); prints the wall and process CPU time (all threads, from
//! `/proc/self/task/*/schedstat`, Linux only) of every round.

use radarloc_retrieval::{DescriptorIndex, Descriptors, KnnConfig, KnnKernel};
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

/// CPU seconds run so far by all threads of this process (NaN where unavailable).
fn process_cpu_s() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return f64::NAN;
    };
    let mut ns = 0u64;
    for task in tasks.flatten() {
        if let Ok(stat) = std::fs::read_to_string(task.path().join("schedstat")) {
            ns += stat
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
        }
    }
    ns as f64 * 1e-9
}

fn main() -> anyhow::Result<()> {
    let arg = |i: usize, default: usize| -> anyhow::Result<usize> {
        Ok(std::env::args().nth(i).map_or(Ok(default), |s| s.parse())?)
    };
    let rounds = arg(1, 5)?;
    let defaults = KnnConfig::default();
    let kernels: Vec<KnnKernel> = match std::env::args().nth(4).as_deref() {
        None | Some("auto") => vec![KnnKernel::Auto],
        Some("avx512") => vec![KnnKernel::Avx512],
        Some("bf16") => vec![KnnKernel::Bf16],
        Some("portable") => vec![KnnKernel::Portable],
        Some("ab") => vec![KnnKernel::Avx512, KnnKernel::Auto],
        Some(other) => {
            anyhow::bail!("unknown kernel {other:?} (auto | avx512 | bf16 | portable | ab)")
        }
    };
    let (n, dim, k) = (6000, 256, 25);
    let map = Descriptors::new("map", normal(n, dim, 0), dim)?;
    let queries = Descriptors::new("queries", normal(n, dim, 1), dim)?;
    for r in 0..rounds {
        for &kernel in &kernels {
            let config = KnnConfig {
                query_block: arg(2, defaults.query_block)?,
                map_block: arg(3, defaults.map_block)?,
                extra_candidates: arg(5, defaults.extra_candidates)?,
                kernel,
            };
            let (t, cpu) = (std::time::Instant::now(), process_cpu_s());
            let index = DescriptorIndex::with_config(map.clone(), config)?;
            let build_cpu = process_cpu_s() - cpu;
            let nn = index.search(&queries, k)?;
            println!(
                "round {r} {kernel:?}: {:.3} s wall, {:.3} s cpu, of which index build {:.3} s (first neighbour of query 0: {})",
                t.elapsed().as_secs_f64(),
                process_cpu_s() - cpu,
                build_cpu,
                nn.indices(0)[0]
            );
        }
    }
    Ok(())
}
