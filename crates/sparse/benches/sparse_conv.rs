//! Speed against spconv 2.3.8 CPU on the same voxelised scans (`../shared/peers/data/`):
//! a submanifold 3×3×3 conv 32→32, a 2×2×2 stride-2 conv 32→64 (map build, forward with the
//! map prebuilt, forward + backward), and the whole MinkLoc-style trunk, inference forward and
//! training forward + backward with kernel maps rebuilt per call, at batch 1 and 8.
//!
//! Criterion measures every case; a summary then times them again in interleaved rounds and
//! prints medians, GFLOP/s from our kernel-map pair counts, and the ratio to spconv's figures
//! (ratio < 1 = faster than spconv). With `SPARSE_BENCH_SPCONV_PYTHON=<python of a venv with
//! spconv 2.3.8>` the benchmark runs spconv's script (`../shared/peers/scripts/bench_spconv.py`,
//! same data, same thread count) just before and just after its own rounds and divides by the
//! mean of the two runs (both printed, with the CPU model and the load average): a same-run
//! ratio. Without it the ratios are against the figures stored in
//! `../shared/peers/spconv-cpu.md`, measured on another host, and the summary says so.
//! `SPARSE_BENCH_SUMMARY_ONLY=1` skips criterion; `SPARSE_BENCH_ROUNDS` sets the rounds;
//! `SPARSE_BENCH_CHAIN=1` adds the training trunk with conv and batch norm as separate
//! autograd nodes (the fused node's baseline); `SPARSE_BENCH_FILTER=<substring>` keeps the matching cases; `SPARSE_BENCH_MIN=1` prints the
//! minimum of the rounds instead of the median (less sensitive to other processes' load).
//! Each timed run follows an untimed run of the same case, as spconv's script times a case
//! after warm-up runs of it (`SPARSE_BENCH_COLD=1` drops that run: each case then starts
//! with the previous case's data in cache, e.g. a single conv right after the batch-8 trunk).
//! `SPARSE_BENCH_SEED=g` seeds the single convs' backward with the random `g` through a seed
//! node instead of candle's own root gradient of ones (same FLOPs, one more candle
//! `zeros_like` + `add` the size of the output).
//! `SPARSE_BENCH_BLOCKS=1` times the cases in spconv's script's order instead (each case on
//! its own: two warm-up runs, then its `SPARSE_BENCH_ROUNDS` timed runs back to back; spconv's
//! figures are medians of 9 such repeats after 2 warm-ups): after the batch-8 trunk of the
//! previous round, one warm-up run does not bring a single conv back to its steady speed
//! (the b8 stride-2 forward took ≈ 1.9 ms interleaved vs ≈ 1.4 ms in blocks, same binary).
//! `SPARSE_BENCH_WARM=n` puts n untimed runs (default 1) before each timed run of the
//! interleaved rounds: after another case the first few runs of a conv are slower (b8
//! stride-2 forward ≈ 1.9 ms after one untimed run, 1.4–1.6 ms after four, ≈ 2.5 ms after a
//! 20 ms sleep — a warm-up of the CPU, not of the data).
//! The last column is the process's minor page faults per timed run (0 once glibc keeps freed
//! memory: the case's buffers are reused, not faulted in again).
//! Like the project's CLI (`cargo xtask`), the benchmark sets `CANDLE_NUM_THREADS=1` (candle's
//! element-wise pool off) unless it is set, and keeps freed memory in glibc's heap unless
//! malloc is tuned through the environment (any `GLIBC_TUNABLES`, e.g. the no-op
//! `GLIBC_TUNABLES=glibc.malloc.check=0`, keeps glibc's defaults); the summary line prints both.

mod trunk;

use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use criterion::Criterion;
use ndarray::Array2;
use radarloc_sparse::{sparse_conv, CoordinateSet, KernelMap, SparseTensor};
use std::collections::HashMap;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn peers_dir() -> PathBuf {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/peers"
    ))
    .to_path_buf()
}

fn load(b: usize) -> Result<Vec<[i32; 4]>> {
    let a: Array2<i32> = ndarray_npy::read_npy(peers_dir().join("data/coords_b8.npy"))?;
    Ok(a.rows()
        .into_iter()
        .filter(|r| (r[0] as usize) < b)
        .map(|r| [r[0], r[1], r[2], r[3]])
        .collect())
}

/// spconv figures (ms) by key: `"{batch} subm map|fwd|fb"`, `"{batch} s2 ..."`,
/// `"{batch} trunk inf|train"`.
fn spconv_figures() -> Result<HashMap<String, f64>> {
    let md = std::fs::read_to_string(peers_dir().join("spconv-cpu.md"))?;
    let mut out = HashMap::new();
    let ms = |s: &str| -> Option<f64> { s.split_whitespace().next()?.parse().ok() };
    for line in md.lines() {
        let cells: Vec<&str> = line
            .trim()
            .trim_matches('|')
            .split('|')
            .map(str::trim)
            .collect();
        let Some(b) = cells.first().and_then(|c| c.parse::<usize>().ok()) else {
            continue;
        };
        if cells.len() == 8 {
            let op = if cells[1].starts_with("submanifold") {
                "subm"
            } else {
                "s2"
            };
            for (i, what) in [(3, "map"), (4, "fwd"), (6, "fb")] {
                if let Some(v) = ms(cells[i]) {
                    out.insert(format!("{b} {op} {what}"), v);
                }
            }
        } else if cells.len() == 4 {
            if let (Some(i), Some(t)) = (ms(cells[2]), ms(cells[3])) {
                out.insert(format!("{b} trunk inf"), i);
                out.insert(format!("{b} trunk train"), t);
            }
        }
    }
    spconv_one_thread(&md, &mut out);
    Ok(out)
}

/// spconv's 1-thread trunk figures from the line
/// `1 thread: inference 58.6 / 416 ms, training 122 / 517 ms (batch 1 / 8).`
fn spconv_one_thread(md: &str, out: &mut HashMap<String, f64>) {
    let Some(line) = md.lines().find(|l| l.starts_with("1 thread:")) else {
        return;
    };
    let nums: Vec<f64> = line
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|t| t.parse().ok())
        .collect();
    // [1, inf b1, inf b8, train b1, train b8, 1, 8]
    if let [_, i1, i8, t1, t8, ..] = nums.as_slice() {
        out.insert("1 trunk inf 1t".into(), *i1);
        out.insert("8 trunk inf 1t".into(), *i8);
        out.insert("1 trunk train 1t".into(), *t1);
        out.insert("8 trunk train 1t".into(), *t8);
    }
}

/// Runs spconv's benchmark script with `python` at `threads` threads (no waiting for a quiet
/// machine: the load is the same one ours runs under) and returns its figures (ms) under the
/// keys of [`spconv_figures`]; with one thread also under the `… 1t` keys.
fn spconv_same_run(python: &str, threads: usize) -> Result<HashMap<String, f64>> {
    let out = std::env::temp_dir().join(format!("sparse-bench-spconv-{}.json", std::process::id()));
    let status = std::process::Command::new(python)
        .arg(peers_dir().join("scripts/bench_spconv.py"))
        .arg("--coords")
        .arg(peers_dir().join("data/coords_b8.npy"))
        .arg("--out")
        .arg(&out)
        .args(["--threads", &threads.to_string()])
        .args(["--quiet-thresh", "1.0", "--tries", "1", "--max-wait", "0"])
        .stdout(std::process::Stdio::null())
        .status()
        .with_context(|| format!("running {python} bench_spconv.py"))?;
    anyhow::ensure!(status.success(), "bench_spconv.py failed: {status}");
    let text = std::fs::read_to_string(&out)?;
    std::fs::remove_file(&out).ok();
    let json: serde_json::Value = serde_json::from_str(&text)?;
    let mut figures = HashMap::new();
    let runs = json["runs"]
        .as_object()
        .context("no `runs` in spconv's results")?;
    for (b, run) in runs {
        let ms = |op: &str, what: &str| run[op][what]["median_s"].as_f64().map(|s| s * 1e3);
        for (op, key) in [("subm_k3_32_32", "subm"), ("conv_k2s2_32_64", "s2")] {
            for (what, k) in [
                ("map_build", "map"),
                ("fwd_cached_map", "fwd"),
                ("fwd_bwd_cached_map", "fb"),
            ] {
                if let Some(v) = ms(op, what) {
                    figures.insert(format!("{b} {key} {k}"), v);
                }
            }
        }
        for (what, k) in [("fwd_eval", "inf"), ("fwd_bwd_train", "train")] {
            if let Some(v) = ms("trunk", what) {
                figures.insert(format!("{b} trunk {k}"), v);
            }
        }
    }
    if threads == 1 {
        let one: Vec<(String, f64)> = figures
            .iter()
            .filter(|(k, _)| k.contains("trunk"))
            .map(|(k, v)| (format!("{k} 1t"), *v))
            .collect();
        figures.extend(one);
    }
    Ok(figures)
}

/// `Model name` of `lscpu`-style `/proc/cpuinfo`, and the 1-minute load average.
fn cpu_and_load() -> (String, String) {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into());
    (cpu, load)
}

/// CPU time of all threads of this process (ns), from `/proc/self/task/*/schedstat`: with
/// one worker thread it approximates the undisturbed wall time on a busy machine.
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

/// Minor page faults of this process so far (`/proc/self/stat`, field 10).
fn minflt() -> u64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            s.rsplit_once(')')
                .and_then(|(_, r)| r.split_whitespace().nth(7)?.parse().ok())
        })
        .unwrap_or(0)
}

fn randn(n: usize, seed: u64) -> Vec<f32> {
    use rand::{Rng, SeedableRng};
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect()
}

/// One timed case: a closure and the FLOPs it performs.
struct Case {
    key: String,
    label: String,
    flops: f64,
    run: Box<dyn Fn() -> Result<()>>,
}

struct ConvCase {
    coords: Vec<[i32; 4]>,
    b: usize,
    map: Arc<KernelMap>,
    x: Var,
    w: Var,
    g: Tensor,
    k: usize,
    s: usize,
}

fn conv_case(
    coords: &[[i32; 4]],
    b: usize,
    k: usize,
    s: usize,
    cin: usize,
    cout: usize,
) -> Result<ConvCase> {
    let set = CoordinateSet::new(coords.to_vec(), b)?;
    let out = set.downsample(s)?;
    let map = set.kernel_map(&out, k, s)?;
    let dev = Device::Cpu;
    let x = Var::from_vec(randn(coords.len() * cin, 1), (coords.len(), cin), &dev)?;
    let w = Var::from_vec(
        randn(k * k * k * cin * cout, 2),
        (k * k * k, cin, cout),
        &dev,
    )?;
    let g = Tensor::from_vec(randn(out.len() * cout, 3), (out.len(), cout), &dev)?;
    Ok(ConvCase {
        coords: coords.to_vec(),
        b,
        map,
        x,
        w,
        g,
        k,
        s,
    })
}

fn cases() -> Result<Vec<Case>> {
    let mut v = Vec::new();
    let seed_g = std::env::var("SPARSE_BENCH_SEED").is_ok_and(|s| s == "g");
    for b in [1usize, 8] {
        let coords = load(b)?;
        for (op, k, s, cin, cout) in [("subm", 3, 1, 32, 32), ("s2", 2, 2, 32, 64)] {
            let c = Arc::new(conv_case(&coords, b, k, s, cin, cout)?);
            let f = 2.0 * (c.map.pairs() * cin * cout) as f64;
            let name = if op == "subm" {
                "subm 3x3x3 32->32"
            } else {
                "2x2x2 s2 32->64"
            };
            let cc = c.clone();
            v.push(Case {
                key: format!("{b} {op} map"),
                label: format!("b{b} {name} map build"),
                flops: 0.0,
                run: Box::new(move || {
                    let set = CoordinateSet::new(cc.coords.clone(), cc.b)?;
                    let out = set.downsample(cc.s)?;
                    black_box(set.kernel_map(&out, cc.k, cc.s)?);
                    Ok(())
                }),
            });
            let cc = c.clone();
            v.push(Case {
                key: format!("{b} {op} fwd"),
                label: format!("b{b} {name} fwd (map prebuilt)"),
                flops: f,
                run: Box::new(move || {
                    black_box(sparse_conv(cc.x.as_tensor(), cc.w.as_tensor(), &cc.map)?);
                    Ok(())
                }),
            });
            let cc = c.clone();
            v.push(Case {
                key: format!("{b} {op} fb"),
                label: format!("b{b} {name} fwd+bwd (map prebuilt)"),
                flops: 3.0 * f,
                run: Box::new(move || {
                    // candle seeds the root `y` itself (a gradient of ones): the cheapest
                    // seed candle has. PyTorch's `y.backward(g)` (spconv's figures) seeds for
                    // free; a seed node handing `g` to `y` (`GradSeed`, SPARSE_BENCH_SEED=g)
                    // adds candle's `zeros_like` + `add` of a gradient the size of `y`.
                    let y = sparse_conv(cc.x.as_tensor(), cc.w.as_tensor(), &cc.map)?;
                    let grads = if seed_g {
                        y.apply_op1(GradSeed { g: cc.g.clone() })?.backward()?
                    } else {
                        y.backward()?
                    };
                    black_box(grads);
                    Ok(())
                }),
            });
        }
        // the trunk, maps rebuilt on every call (a fresh coordinate set per call)
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let mut chain = trunk::Trunk::new(&vb)?;
        chain.set_fused(false);
        let chain = Arc::new(chain);
        let net = Arc::new(trunk::Trunk::new(&vb)?);
        let n = coords.len();
        let ones = Tensor::ones((n, 1), DType::F32, &Device::Cpu)?;
        let mut stats = Vec::new();
        net.forward(
            &SparseTensor::new(CoordinateSet::new(coords.clone(), b)?, ones.clone())?,
            false,
            Some(&mut stats),
        )?;
        let f: f64 = stats.iter().map(|s| s.flops() as f64).sum();
        let gd = Tensor::from_vec(randn(b * 256, 4), (b, 256), &Device::Cpu)?;
        let gd_chain = gd.clone();
        let coords = Arc::new(coords);
        let (nc, cc, oc) = (net.clone(), coords.clone(), ones.clone());
        v.push(Case {
            key: format!("{b} trunk inf"),
            label: format!("b{b} trunk inference fwd (maps rebuilt)"),
            flops: f,
            run: Box::new(move || {
                let x = SparseTensor::new(CoordinateSet::new(cc.to_vec(), b)?, oc.clone())?;
                black_box(nc.forward(&x, false, None)?);
                Ok(())
            }),
        });
        let (nc, cc, oc) = (net.clone(), coords.clone(), ones.clone());
        v.push(Case {
            key: format!("{b} trunk train"),
            label: format!("b{b} trunk training fwd+bwd (maps rebuilt)"),
            flops: 3.0 * f,
            run: Box::new(move || {
                let x = SparseTensor::new(CoordinateSet::new(cc.to_vec(), b)?, oc.clone())?;
                let d = nc.forward(&x, true, None)?;
                black_box(d.apply_op1(GradSeed { g: gd.clone() })?.backward()?);
                Ok(())
            }),
        });
        if std::env::var_os("SPARSE_BENCH_CHAIN").is_some() {
            // the same trunk with every conv + batch norm as two autograd nodes
            let (nc, cc, oc, gd) = (chain.clone(), coords.clone(), ones.clone(), gd_chain);
            v.push(Case {
                key: format!("{b} trunk train"),
                label: format!("b{b} trunk training, conv/BN unfused"),
                flops: 3.0 * f,
                run: Box::new(move || {
                    let x = SparseTensor::new(CoordinateSet::new(cc.to_vec(), b)?, oc.clone())?;
                    let d = nc.forward(&x, true, None)?;
                    black_box(d.apply_op1(GradSeed { g: gd.clone() })?.backward()?);
                    Ok(())
                }),
            });
        }
        // keep the VarMap alive with the net
        std::mem::forget(vm);
    }
    Ok(v)
}

/// A scalar node on `y` whose backward hands `g` to `y` directly: `seed.backward()` then
/// equals PyTorch's `y.backward(g)` (what the spconv figures time) up to candle's own
/// accumulation of `g` into `y`'s gradient (`zeros_like` + `add`, as for any node). Its forward value is a placeholder 0 (no loss is computed, as in
/// `y.backward(g)`; a dot product `Σ y ⊙ g` cost ≈ 1 ms of the batch-8 cases).
struct GradSeed {
    g: Tensor,
}

impl candle_core::CustomOp1 for GradSeed {
    fn name(&self) -> &'static str {
        "grad-seed"
    }

    fn cpu_fwd(
        &self,
        s: &candle_core::CpuStorage,
        l: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        if !matches!(s, candle_core::CpuStorage::F32(_)) {
            candle_core::bail!("grad-seed: f32 only")
        }
        if l.shape() != self.g.shape() {
            candle_core::bail!("grad-seed: y {:?} vs seed {:?}", l.shape(), self.g.shape())
        }
        // the value is never used: the node exists only to hand `g` to `y` in the backward
        // pass, as PyTorch's `y.backward(g)` (what spconv's figures time) computes no loss
        Ok((
            candle_core::CpuStorage::F32(vec![0.0]),
            candle_core::Shape::from(()),
        ))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let s = grad.to_scalar::<f32>()?;
        Ok(Some(if s == 1.0 {
            self.g.clone()
        } else {
            (&self.g * f64::from(s))?
        }))
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<()> {
    // The process settings of the project's CLI (candle's element-wise pool off, freed memory
    // kept; the `radarloc-process` crate docs), so this measures what the commands run.
    // SAFETY: first thing in `main`: no other thread exists yet (no rayon or candle pool, no
    // criterion).
    let radarloc_process::Applied {
        candle_threads,
        malloc,
    } = unsafe { radarloc_process::apply_defaults() };
    if !peers_dir().join("data/coords_b8.npy").is_file() {
        eprintln!("skipping: {} not found", peers_dir().display());
        return Ok(());
    }
    let mut cases = cases().context("building the benchmark cases")?;
    if let Ok(f) = std::env::var("SPARSE_BENCH_FILTER") {
        cases.retain(|c| c.label.contains(&f));
    }
    if std::env::var_os("SPARSE_BENCH_SUMMARY_ONLY").is_none() {
        let mut c = Criterion::default()
            .sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(2))
            .configure_from_args();
        let mut g = c.benchmark_group("sparse");
        for case in &cases {
            g.bench_function(&case.label, |bch| bch.iter(|| (case.run)().unwrap()));
        }
        g.finish();
    }
    let threads = rayon::current_num_threads();
    let spconv_python = std::env::var("SPARSE_BENCH_SPCONV_PYTHON").ok();
    let mut same_run: Vec<HashMap<String, f64>> = Vec::new();
    if let Some(py) = &spconv_python {
        let (cpu, load) = cpu_and_load();
        eprintln!("spconv (same run, before ours): {cpu}, load average {load}");
        same_run.push(spconv_same_run(py, threads)?);
    }
    let rounds: usize = std::env::var("SPARSE_BENCH_ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(11);
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); cases.len()];
    let mut cpu: Vec<Vec<f64>> = vec![Vec::new(); cases.len()];
    let mut faults: Vec<Vec<f64>> = vec![Vec::new(); cases.len()];
    for case in &cases {
        (case.run)()?; // warm-up
    }
    // spconv's script times each case after warm-up runs of the same case (its caches hold
    // that case's data); the rounds here interleave the cases (so load changes hit all of
    // them alike), and each timed run follows one untimed run of the same case for the same
    // cache state (`SPARSE_BENCH_COLD=1`: no such run, the previous case's data in cache)
    // `SPARSE_BENCH_BLOCKS=1`: spconv's script's order instead — each case on its own, two
    // warm-up runs and then all its timed runs back to back, case after case (no other case
    // between two timed runs of a case; load changes then hit the cases unevenly)
    let cold = std::env::var_os("SPARSE_BENCH_COLD").is_some();
    let blocks = std::env::var_os("SPARSE_BENCH_BLOCKS").is_some();
    // `SPARSE_BENCH_WARM=n`: n untimed runs before each timed run of the interleaved rounds
    // (default 1; `SPARSE_BENCH_COLD=1` means 0)
    let warm: usize = if cold {
        0
    } else {
        std::env::var("SPARSE_BENCH_WARM")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1)
    };
    let mut time_one = |i: usize, case: &Case| -> Result<()> {
        let (f0, t, c) = (minflt(), Instant::now(), cpu_ns());
        (case.run)()?;
        times[i].push(t.elapsed().as_secs_f64() * 1e3);
        cpu[i].push((cpu_ns() - c) as f64 / 1e6);
        faults[i].push((minflt() - f0) as f64);
        Ok(())
    };
    if blocks {
        for (i, case) in cases.iter().enumerate() {
            (case.run)()?;
            (case.run)()?;
            for _ in 0..rounds {
                time_one(i, case)?;
            }
        }
    } else {
        for _ in 0..rounds {
            for (i, case) in cases.iter().enumerate() {
                for _ in 0..warm {
                    (case.run)()?;
                }
                time_one(i, case)?;
            }
        }
    }
    let (cpu_model, load_after) = cpu_and_load();
    if let Some(py) = &spconv_python {
        eprintln!("spconv (same run, after ours): {cpu_model}, load average {load_after}");
        same_run.push(spconv_same_run(py, threads)?);
    }
    // Same run: the mean of spconv's two runs (each printed beside it); else stored figures.
    let spconv: HashMap<String, f64> = if same_run.is_empty() {
        spconv_figures()?
    } else {
        same_run[0]
            .iter()
            .filter_map(|(k, a)| same_run[1].get(k).map(|b| (k.clone(), (a + b) / 2.0)))
            .collect()
    };
    let spread = |key: &str| -> String {
        match same_run.as_slice() {
            [a, b] => match (a.get(key), b.get(key)) {
                (Some(a), Some(b)) => format!(" ({a:.2} / {b:.2})"),
                _ => String::new(),
            },
            _ => String::new(),
        }
    };
    let use_min = std::env::var_os("SPARSE_BENCH_MIN").is_some();
    let stat_name = format!(
        "{}{}",
        if use_min { "minima" } else { "medians" },
        if cold {
            " (cold: no warm-up run before each timed run)"
        } else {
            ""
        }
    );
    let order = if blocks {
        "consecutive runs per case after 2 warm-ups (spconv's order)".to_string()
    } else if warm == 1 || cold {
        "interleaved rounds".to_string()
    } else {
        format!("interleaved rounds, {warm} untimed runs before each timed run")
    };
    let against = if same_run.is_empty() {
        "ratio = ours / spconv 2.3.8 CPU figures STORED FROM ANOTHER HOST (../shared/peers/spconv-cpu.md: \
         2 threads; trunk also 1 thread), not measured in this run"
            .to_string()
    } else {
        format!(
            "ratio = ours / spconv 2.3.8 CPU measured in this run at {threads} thread(s) (mean of its runs \
             before / after ours, shown in brackets)"
        )
    };
    println!(
        "\nsummary: {cpu_model}, load average {load_after}; {stat_name} of {rounds} {order}, {threads} rayon thread(s), \
         CANDLE_NUM_THREADS={candle_threads}, {malloc}; wall = elapsed, cpu = CPU time of all threads; {against}"
    );
    let (col, col1) = if same_run.is_empty() {
        ("spconv 2 thr (stored)", "spconv 1 thr (stored)")
    } else {
        ("spconv this run", "spconv this run, 1 thr")
    };
    println!("| case | ours wall | ours cpu | GFLOP/s (wall) | {col} | ratio (wall) | {col1} | ratio (cpu vs 1 thr) | page faults |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (((case, t), c), pf) in cases.iter().zip(times).zip(cpu).zip(faults) {
        let stat = |v: Vec<f64>| {
            if use_min {
                v.into_iter().fold(f64::INFINITY, f64::min)
            } else {
                median(v)
            }
        };
        let (m, mc) = (stat(t), stat(c));
        let gf = if case.flops > 0.0 {
            format!("{:.1}", case.flops / m / 1e6)
        } else {
            "–".into()
        };
        let cell = |key: &str, ours: f64| match spconv.get(key) {
            Some(s) => (
                format!("{s:.2} ms{}", spread(key)),
                format!("{:.2}", ours / s),
            ),
            None => ("–".into(), "–".into()),
        };
        let (sp, ratio) = cell(&case.key, m);
        let (sp1, ratio1) = cell(&format!("{} 1t", case.key), mc);
        println!(
            "| {} | {m:.2} ms | {mc:.2} ms | {gf} | {sp} | {ratio} | {sp1} | {ratio1} | {:.0} |",
            case.label,
            stat(pf)
        );
    }
    Ok(())
}
