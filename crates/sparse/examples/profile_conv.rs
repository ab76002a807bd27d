//! Times forward / input-gradient / weight-gradient of one sparse conv on the peers' scans
//! (`data/coords_b8.npy` of the peer data folder, see `radarloc-fixtures`; a profiling aid,
//! the benchmark is `benches/sparse_conv.rs`).
//! `cargo run --release -p radarloc-sparse --example profile_conv -- <batch> <k> <s> <cin> <cout> <reps>`

use anyhow::Result;
use candle_core::{Device, Tensor, Var};
use ndarray::Array2;
use radarloc_sparse::{sparse_conv, CoordinateSet};
use std::time::Instant;

/// CPU time of all threads of this process (ns), from `/proc/self/task/*/schedstat`.
fn cpu_ns() -> u64 {
    let mut t = 0;
    if let Ok(rd) = std::fs::read_dir("/proc/self/task") {
        for e in rd.flatten() {
            if let Ok(s) = std::fs::read_to_string(e.path().join("schedstat")) {
                t += s
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse::<u64>().ok())
                    .unwrap_or(0);
            }
        }
    }
    t
}

fn main() -> Result<()> {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse().unwrap_or(0))
        .collect();
    let (b, k, s, cin, cout, reps) = match a.as_slice() {
        [b, k, s, ci, co, r] => (*b, *k, *s, *ci, *co, *r),
        _ => (1, 3, 1, 32, 32, 20),
    };
    let path = radarloc_fixtures::require_peer("data/coords_b8.npy").ok_or_else(|| {
        anyhow::anyhow!(
            "the peers' voxelised scans are absent from {}",
            radarloc_fixtures::peers_dir().display()
        )
    })?;
    let arr: Array2<i32> = ndarray_npy::read_npy(path)?;
    let coords: Vec<[i32; 4]> = arr
        .rows()
        .into_iter()
        .filter(|r| (r[0] as usize) < b)
        .map(|r| [r[0], r[1], r[2], r[3]])
        .collect();
    let n = coords.len();
    let dev = Device::Cpu;
    let t = Instant::now();
    let set = CoordinateSet::new(coords, b)?;
    let out = set.downsample(s)?;
    let map = set.kernel_map(&out, k, s)?;
    let t_map = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    map.backward_rules();
    let t_tr = t.elapsed().as_secs_f64() * 1e3;
    // PROFILE_GRAD=x|w restricts the backward to one gradient, PROFILE_GRAD=none skips it
    let only = std::env::var("PROFILE_GRAD").unwrap_or_default();
    let xt = Tensor::randn(0f32, 1.0, (n, cin), &dev)?;
    let wt = Tensor::randn(0f32, 0.1, (k * k * k, cin, cout), &dev)?;
    let x = if only == "w" {
        xt.detach()
    } else {
        Var::from_tensor(&xt)?.as_tensor().clone()
    };
    let w = if only == "x" {
        wt.detach()
    } else {
        Var::from_tensor(&wt)?.as_tensor().clone()
    };
    let g = Tensor::randn(0f32, 1.0, (out.len(), cout), &dev)?;
    let mut tf = Vec::new();
    let mut tb = Vec::new();
    for _ in 0..reps {
        let (t, c) = (Instant::now(), cpu_ns());
        let y = sparse_conv(&x, &w, &map)?;
        tf.push((t.elapsed().as_secs_f64() * 1e3, (cpu_ns() - c) as f64 / 1e6));
        if only == "none" {
            continue;
        }
        let loss = (y * &g)?.sum_all()?;
        let (t, c) = (Instant::now(), cpu_ns());
        let _gr = loss.backward()?;
        tb.push((t.elapsed().as_secs_f64() * 1e3, (cpu_ns() - c) as f64 / 1e6));
    }
    if tb.is_empty() {
        tb.push((0.0, 0.0));
    }
    let med = |v: &[(f64, f64)], cpu: bool| {
        let mut v: Vec<f64> = v.iter().map(|p| if cpu { p.1 } else { p.0 }).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let fl = 2.0 * (map.pairs() * cin * cout) as f64;
    println!(
        "n {n} -> {} pairs {} | map {t_map:.2} ms, transpose {t_tr:.2} ms | fwd {:.2} ms wall, {:.2} ms cpu ({:.1} GF/s cpu) | bwd {:.2} ms wall, {:.2} ms cpu ({:.1} GF/s cpu)",
        out.len(),
        map.pairs(),
        med(&tf, false),
        med(&tf, true),
        fl / med(&tf, true) / 1e6,
        med(&tb, false),
        med(&tb, true),
        2.0 * fl / med(&tb, true) / 1e6
    );
    Ok(())
}
