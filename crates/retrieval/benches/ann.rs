//! Exact against approximate (HNSW) search on synthetic place descriptors, at map sizes
//! where exact search stops serving well. Prints, per map size: build time and resident
//! memory of each index, query latency (one query at a time, and per query of a batch),
//! and the approximate index's recall@1 against exact search. With the CPU model and load.
//!
//! ```sh
//! cargo bench -p radarloc-retrieval --bench ann -- [--sizes 100000,1000000] [--dim 256]
//!     [--queries 1000] [--ef-search 32] [--ef-construction 40] [--exact-latency-max 1000000]
//! ```
//!
//! The descriptors are unit vectors near a random 16-d subspace of R^dim (a place
//! descriptor set has a low intrinsic dimension: drives are curves through it), plus
//! ambient noise; each query is a noisy copy of a map descriptor (a revisit). Uniform
//! random vectors, where every neighbour is nearly equidistant, would be a harder and less
//! realistic test of any graph index.

use std::time::Instant;

use radarloc_retrieval::{AnnConfig, ApproximateIndex, DescriptorIndex, Descriptors};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

const LATENT: usize = 16;

struct Args {
    sizes: Vec<usize>,
    dim: usize,
    queries: usize,
    config: AnnConfig,
    exact_latency_max: usize,
}

fn parse_args() -> anyhow::Result<Args> {
    let mut a = Args {
        sizes: vec![100_000, 1_000_000],
        dim: 256,
        queries: 1000,
        config: AnnConfig::default(),
        exact_latency_max: 1_000_000,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        if flag == "--bench" {
            continue;
        }
        let mut value = || {
            it.next()
                .ok_or_else(|| anyhow::anyhow!("{flag} needs a value"))
        };
        match flag.as_str() {
            "--sizes" => {
                a.sizes = value()?
                    .split(',')
                    .map(str::parse)
                    .collect::<Result<_, _>>()?
            }
            "--dim" => a.dim = value()?.parse()?,
            "--queries" => a.queries = value()?.parse()?,
            "--ef-search" => a.config.ef_search = value()?.parse()?,
            "--ef-construction" => a.config.ef_construction = value()?.parse()?,
            "--exact-latency-max" => a.exact_latency_max = value()?.parse()?,
            other => anyhow::bail!("unknown option {other}"),
        }
    }
    Ok(a)
}

fn gauss(rng: &mut ChaCha8Rng) -> f32 {
    let (u, v): (f64, f64) = (rng.random(), rng.random());
    ((-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
}

/// Row `i` of a seeded set: `normalise(B z + noise)`, `z` from stream `i` (queries: the
/// latent of map row `of` moved a little).
fn row(basis: &[f32], dim: usize, seed: u64, i: u64, of: Option<u64>) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(of.unwrap_or(i));
    let mut z: Vec<f32> = (0..LATENT).map(|_| gauss(&mut rng)).collect();
    if of.is_some() {
        let mut moved = ChaCha8Rng::seed_from_u64(seed ^ 0x9E37);
        moved.set_stream(i);
        z.iter_mut().for_each(|v| *v += 0.05 * gauss(&mut moved));
        rng = moved;
    }
    let mut out: Vec<f32> = (0..dim)
        .map(|d| {
            let v: f32 = (0..LATENT).map(|j| basis[d * LATENT + j] * z[j]).sum();
            v + 0.05 * gauss(&mut rng)
        })
        .collect();
    let norm = out.iter().map(|v| v * v).sum::<f32>().sqrt();
    out.iter_mut().for_each(|v| *v /= norm);
    out
}

fn synthetic(n: usize, nq: usize, dim: usize) -> anyhow::Result<(Descriptors, Descriptors)> {
    let seed = 11;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let basis: Vec<f32> = (0..dim * LATENT).map(|_| gauss(&mut rng)).collect();
    let map: Vec<f32> = (0..n as u64)
        .into_par_iter()
        .flat_map_iter(|i| row(&basis, dim, seed, i, None))
        .collect();
    let queries: Vec<f32> = (0..nq as u64)
        .into_par_iter()
        .flat_map_iter(|q| row(&basis, dim, seed, q, Some(q * 7919 % n as u64)))
        .collect();
    Ok((
        Descriptors::new("map descriptors", map, dim)?,
        Descriptors::new("query descriptors", queries, dim)?,
    ))
}

/// (resident, peak resident) memory of this process in MiB, from /proc.
fn memory_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn command_line(cmd: &str, args: &[&str]) -> String {
    std::process::Command::new(cmd)
        .args(args)
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default()
}

/// Median and 99th percentile of `ms`, sorted in place.
fn quantiles(ms: &mut [f64]) -> (f64, f64) {
    ms.sort_by(f64::total_cmp);
    let at = |p: f64| ms[((ms.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99))
}

/// Per-query latency (one query per search call): median and p99, ms.
fn single_latency(
    queries: &Descriptors,
    count: usize,
    mut search: impl FnMut(&Descriptors) -> anyhow::Result<()>,
) -> anyhow::Result<(f64, f64)> {
    let mut ms = Vec::with_capacity(count);
    for q in 0..count.min(queries.len()) {
        let one = Descriptors::new("query descriptors", queries.row(q).to_vec(), queries.dim())?;
        let t = Instant::now();
        search(&one)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(quantiles(&mut ms))
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    let cpu = command_line("sh", &["-c", "lscpu | grep 'Model name'"]);
    println!("CPU: {}", cpu.trim_start_matches("Model name:").trim());
    println!(
        "threads: {}, load average at start: {}",
        rayon::current_num_threads(),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    println!(
        "ANN: instant-distance HNSW, M = 32 (64 on layer 0), ef_construction {}, ef_search {}",
        args.config.ef_construction, args.config.ef_search
    );
    for &n in &args.sizes {
        let nq = args.queries;
        let t = Instant::now();
        let (map, queries) = synthetic(n, nq, args.dim)?;
        println!(
            "\n== {n} map descriptors × {} d, {nq} queries (generated in {:.1} s)",
            args.dim,
            t.elapsed().as_secs_f64()
        );
        let (rss0, _) = memory_mib();

        let t = Instant::now();
        let exact = DescriptorIndex::new(map.clone())?;
        let exact_build = t.elapsed().as_secs_f64();
        let (rss1, _) = memory_mib();
        let t = Instant::now();
        let truth = exact.search(&queries, 1)?;
        let exact_batch_ms = t.elapsed().as_secs_f64() * 1e3 / nq as f64;
        let exact_single = if n <= args.exact_latency_max {
            Some(single_latency(&queries, 200, |q| {
                exact.search(q, 5)?;
                Ok(())
            })?)
        } else {
            None
        };
        println!(
            "exact:  build {exact_build:.2} s, +{:.0} MiB; per query: {exact_batch_ms:.3} ms in a batch of {nq}{}",
            rss1 - rss0,
            exact_single.map_or(String::new(), |(m, p)| format!(
                ", alone {m:.3} ms median, {p:.3} ms p99 (k = 5)"
            ))
        );
        drop(exact);

        let (rss2, _) = memory_mib();
        let t = Instant::now();
        let ann = ApproximateIndex::new(map, args.config)?;
        let ann_build = t.elapsed().as_secs_f64();
        let (rss3, peak) = memory_mib();
        let t = Instant::now();
        let hits = ann.search(&queries, 1)?;
        let ann_batch_ms = t.elapsed().as_secs_f64() * 1e3 / nq as f64;
        let (med, p99) = single_latency(&queries, 1000, |q| {
            ann.search(q, 5)?;
            Ok(())
        })?;
        let same = hits
            .iter()
            .enumerate()
            .filter(|(q, h)| {
                h.first().is_some_and(|h| {
                    h.index == truth.indices(*q)[0] || h.distance == truth.distances(*q)[0]
                })
            })
            .count();
        println!(
            "approx: build {ann_build:.1} s, +{:.0} MiB over the descriptors' own (peak RSS {peak:.0} MiB); \
             per query: {ann_batch_ms:.3} ms in a batch of {nq}, alone {med:.3} ms median, {p99:.3} ms p99 (k = 5)",
            rss3 - rss2,
        );
        println!(
            "approx recall@1 against exact: {same}/{nq} = {:.4}",
            same as f64 / nq as f64
        );
    }
    println!(
        "\nload average at end: {}",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    Ok(())
}
