//! Seeded mutation fuzzing of the workspace's public readers, on stable Rust.
//!
//! For each [`Target`] (a reader's in-memory twin: PNG scan decoders, point-cloud,
//! timestamp, pose and derived-JSON parsers), [`run`] feeds inputs made by the seeded
//! [`Mutator`] from the target's seeds (the real fixture files when present, plus inputs
//! built in each real layout): bit flips, truncation, insertions, deletions, splices, PNG
//! header-field and chunk overwrites with and without a recomputed CRC, text field and line
//! edits, implausible float values. Every call is wrapped in `catch_unwind` and measured
//! by the peak-allocation guard ([`alloc`]): a panic, or a call holding more than the
//! budget at once, is a failure whose input is written to a file. The [`Report`] counts
//! Ok / Err / panics / over-budget calls and names the slowest input.
//!
//! The binary `radarloc-fuzz` (`cargo xtask fuzz --target <name> --seconds N`) runs it
//! with the counting allocator installed; `tests/smoke.rs` runs a few thousand iterations
//! per target in `cargo test`. Iteration `i` of seed `s` is regenerated exactly by
//! `--seed s --replay i`.

pub mod alloc;
pub mod mutate;
pub mod targets;

use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde::Serialize;

pub use alloc::{measure, CountingAlloc};
pub use mutate::{Format, Mutant, Mutator, Seed};
pub use targets::{all_fixture_files, Outcome, Target};

/// What can go wrong around the fuzzing (never inside a target call: those are counted).
#[derive(Debug, thiserror::Error)]
pub enum FuzzError {
    /// A seed or output file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A built seed could not be encoded.
    #[error("building a seed: {0}")]
    Seed(#[source] radarloc_polar::PolarError),
    /// A built JSON seed could not be made.
    #[error("building a seed: {0}")]
    SeedData(#[source] radarloc_datasets::DatasetError),
    /// A target without any seed.
    #[error("target {0} has no seed")]
    NoSeeds(&'static str),
    /// A `--target` name no reader has.
    #[error("unknown target {name:?}: expected all or one of {expected}")]
    UnknownTarget { name: String, expected: String },
    /// A fixture folder without every seed file.
    #[error("fixture folder {}: missing {missing}", dir.display())]
    MissingFixtures { dir: PathBuf, missing: String },
    /// A report that could not be written as JSON.
    #[error("writing the report as JSON: {0}")]
    Json(#[source] serde_json::Error),
    /// A run in which a reader panicked or held more than the budget.
    #[error("a reader panicked or went over the allocation budget (inputs in {})", out.display())]
    Unclean { out: PathBuf },
}

/// Options of [`run`].
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Mutator seed.
    pub seed: u64,
    /// Stop after this many iterations (`None`: only the time limit).
    pub iterations: Option<u64>,
    /// Stop after this long (`None`: only the iteration limit).
    pub duration: Option<Duration>,
    /// Threads (each measures its own calls).
    pub jobs: usize,
    /// Largest number of bytes a call may hold at once.
    pub budget_bytes: usize,
    /// Folder for failing inputs and the slowest one (`None`: nothing written).
    pub out_dir: Option<PathBuf>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            seed: 0,
            iterations: Some(10_000),
            duration: None,
            jobs: 1,
            budget_bytes: 64 << 20,
            out_dir: None,
        }
    }
}

/// One failing call: a panic or a call over the allocation budget.
#[derive(Debug, Clone, Serialize)]
pub struct Failure {
    /// Iteration (replay with the run's seed).
    pub iteration: u64,
    /// `panic: <message>` or `over budget: <bytes> bytes`.
    pub what: String,
    /// The seed the input came from and the mutations applied.
    pub input: String,
    /// Where the input was written, if it was.
    pub file: Option<PathBuf>,
}

/// The slowest call of a run.
#[derive(Debug, Clone, Serialize)]
pub struct Slowest {
    /// Iteration.
    pub iteration: u64,
    /// Duration of the call, µs.
    pub micros: u128,
    /// Input size, bytes.
    pub bytes: usize,
    /// The seed and the mutations.
    pub input: String,
    /// Where the input was written, if it was.
    pub file: Option<PathBuf>,
}

/// What a run found.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Target name.
    pub target: &'static str,
    /// Mutator seed.
    pub seed: u64,
    /// Seed inputs used.
    pub seeds: Vec<String>,
    /// Calls made.
    pub iterations: u64,
    /// Calls that returned `Ok`.
    pub ok: u64,
    /// Calls that returned an error.
    pub err: u64,
    /// Calls that panicked.
    pub panics: u64,
    /// Calls that held more than the budget at once.
    pub over_budget: u64,
    /// Largest number of bytes one call held at once.
    pub max_peak_bytes: usize,
    /// Wall time, s.
    pub seconds: f64,
    /// The slowest call.
    pub slowest: Option<Slowest>,
    /// Panics and over-budget calls (at most the first 20).
    pub failures: Vec<Failure>,
}

impl Report {
    /// Whether the run found no panic and no over-budget call.
    pub fn clean(&self) -> bool {
        self.panics == 0 && self.over_budget == 0
    }
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}: {} iterations in {:.1} s (seed {}, {} seed inputs): {} Ok, {} Err, {} panics, \
             {} over budget; peak {} KiB",
            self.target,
            self.iterations,
            self.seconds,
            self.seed,
            self.seeds.len(),
            self.ok,
            self.err,
            self.panics,
            self.over_budget,
            self.max_peak_bytes.div_ceil(1024)
        )?;
        if let Some(s) = &self.slowest {
            writeln!(
                f,
                "  slowest: iteration {} took {} µs on {} bytes: {}",
                s.iteration, s.micros, s.bytes, s.input
            )?;
        }
        for x in &self.failures {
            writeln!(
                f,
                "  FAILED iteration {}: {} on {}{}",
                x.iteration,
                x.what,
                x.input,
                x.file
                    .as_ref()
                    .map(|p| format!(" -> {}", p.display()))
                    .unwrap_or_default()
            )?;
        }
        Ok(())
    }
}

/// Per-thread tallies merged at the end.
#[derive(Default)]
struct Tally {
    iterations: u64,
    ok: u64,
    err: u64,
    panics: u64,
    over_budget: u64,
    max_peak: usize,
    slowest: Option<(Duration, u64)>,
    failures: Vec<(u64, String)>,
}

fn describe(seeds: &[Seed], m: &Mutant) -> String {
    let name = seeds.get(m.seed).map_or("?", |s| s.name.as_str());
    if m.steps.is_empty() {
        format!("{name} (unmutated)")
    } else {
        format!("{name}: {}", m.steps.join(", "))
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".into())
}

/// Fuzzes `target` from `seeds` (see the crate docs). Panics of the target are caught and
/// counted; the default panic hook still prints them.
pub fn run(target: Target, seeds: &[Seed], options: &RunOptions) -> Result<Report, FuzzError> {
    run_with(target.name(), seeds, options, |bytes| target.call(bytes))
}

/// [`run`] with any reader: `call` is the function under test, `name` labels the report,
/// the saved files and the guard's messages.
pub fn run_with(
    name: &'static str,
    seeds: &[Seed],
    options: &RunOptions,
    call: impl Fn(&[u8]) -> Outcome + Sync,
) -> Result<Report, FuzzError> {
    if seeds.is_empty() {
        return Err(FuzzError::NoSeeds(name));
    }
    let mutator = Mutator::new(options.seed);
    let next = AtomicU64::new(0);
    let stop = AtomicBool::new(false);
    let start = Instant::now();
    let tallies = Mutex::new(Vec::new());
    let limit = options.iterations.unwrap_or(u64::MAX);
    std::thread::scope(|scope| {
        for _ in 0..options.jobs.max(1) {
            scope.spawn(|| {
                let mut t = Tally::default();
                loop {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= limit || options.duration.is_some_and(|d| start.elapsed() >= d) {
                        stop.store(true, Ordering::Relaxed);
                        break;
                    }
                    let m = mutator.mutant(seeds, i);
                    let began = Instant::now();
                    let (result, peak) = measure(options.budget_bytes, name, i, || {
                        std::panic::catch_unwind(AssertUnwindSafe(|| call(&m.bytes)))
                    });
                    let took = began.elapsed();
                    t.iterations += 1;
                    t.max_peak = t.max_peak.max(peak);
                    if t.slowest.is_none_or(|(d, _)| took > d) {
                        t.slowest = Some((took, i));
                    }
                    match result {
                        Ok(Outcome::Ok) => t.ok += 1,
                        Ok(Outcome::Err) => t.err += 1,
                        Err(payload) => {
                            t.panics += 1;
                            t.failures
                                .push((i, format!("panic: {}", panic_message(&*payload))));
                        }
                    }
                    if peak > options.budget_bytes {
                        t.over_budget += 1;
                        t.failures.push((i, format!("over budget: {peak} bytes")));
                    }
                }
                tallies.lock().unwrap_or_else(|e| e.into_inner()).push(t);
            });
        }
    });
    let seconds = start.elapsed().as_secs_f64();
    let tallies = tallies.into_inner().unwrap_or_else(|e| e.into_inner());
    let mut report = Report {
        target: name,
        seed: options.seed,
        seeds: seeds.iter().map(|s| s.name.clone()).collect(),
        iterations: 0,
        ok: 0,
        err: 0,
        panics: 0,
        over_budget: 0,
        max_peak_bytes: 0,
        seconds,
        slowest: None,
        failures: Vec::new(),
    };
    let mut slowest: Option<(Duration, u64)> = None;
    let mut failures = Vec::new();
    for t in tallies {
        report.iterations += t.iterations;
        report.ok += t.ok;
        report.err += t.err;
        report.panics += t.panics;
        report.over_budget += t.over_budget;
        report.max_peak_bytes = report.max_peak_bytes.max(t.max_peak);
        if let Some(s) = t.slowest {
            if slowest.is_none_or(|(d, _)| s.0 > d) {
                slowest = Some(s);
            }
        }
        failures.extend(t.failures);
    }
    failures.sort_by_key(|(i, _)| *i);
    for (iteration, what) in failures.into_iter().take(20) {
        let m = mutator.mutant(seeds, iteration);
        let file = save(options, name, "crash", iteration, &m.bytes)?;
        report.failures.push(Failure {
            iteration,
            what,
            input: describe(seeds, &m),
            file,
        });
    }
    if let Some((took, iteration)) = slowest {
        let m = mutator.mutant(seeds, iteration);
        let file = save(options, name, "slowest", iteration, &m.bytes)?;
        report.slowest = Some(Slowest {
            iteration,
            micros: took.as_micros(),
            bytes: m.bytes.len(),
            input: describe(seeds, &m),
            file,
        });
    }
    Ok(report)
}

/// Regenerates the input of `iteration` (as [`run`] made it with `seed`) and writes it to
/// `out_dir`; returns the file and how the input was made.
pub fn replay(
    target: Target,
    seeds: &[Seed],
    seed: u64,
    iteration: u64,
    out_dir: &Path,
) -> Result<(PathBuf, String), FuzzError> {
    let m = Mutator::new(seed).mutant(seeds, iteration);
    let options = RunOptions {
        out_dir: Some(out_dir.to_path_buf()),
        ..RunOptions::default()
    };
    let file = save(&options, target.name(), "replay", iteration, &m.bytes)?.unwrap_or_default();
    Ok((file, describe(seeds, &m)))
}

fn save(
    options: &RunOptions,
    name: &str,
    kind: &str,
    iteration: u64,
    bytes: &[u8],
) -> Result<Option<PathBuf>, FuzzError> {
    let Some(dir) = &options.out_dir else {
        return Ok(None);
    };
    std::fs::create_dir_all(dir).map_err(|source| FuzzError::Io {
        path: dir.clone(),
        source,
    })?;
    let path = dir.join(format!(
        "{kind}-{name}-seed{}-iter{iteration}.bin",
        options.seed
    ));
    std::fs::write(&path, bytes).map_err(|source| FuzzError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(Some(path))
}
