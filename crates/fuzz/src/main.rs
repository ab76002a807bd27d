//! `radarloc-fuzz`: seeded mutation fuzzing of the public readers (`cargo xtask fuzz`).
//!
//! ```text
//! radarloc-fuzz --target scan-png --seconds 60
//! radarloc-fuzz --target all --iterations 1000000 --jobs 2
//! radarloc-fuzz --target ouster-bin --seed 3 --replay 81234
//! ```
//!
//! Exits non-zero when any call panicked or held more than the allocation budget. The
//! counting allocator is installed here (and in the crate's test), nowhere else.

use std::path::PathBuf;
use std::time::Duration;

use std::process::ExitCode;

use clap::Parser;
use radarloc_fuzz::{all_fixture_files, replay, run, CountingAlloc, FuzzError, RunOptions, Target};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[derive(Parser)]
#[command(
    name = "radarloc-fuzz",
    about = "Seeded mutation fuzzing of the dataset and scan readers"
)]
struct Args {
    /// Reader to fuzz, or `all` (one after the other).
    #[arg(long, default_value = "all")]
    target: String,
    /// Time limit per target, seconds.
    #[arg(long)]
    seconds: Option<f64>,
    /// Iteration limit per target (default 10 000 when no time limit is given).
    #[arg(long)]
    iterations: Option<u64>,
    /// Mutator seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Threads.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Largest allocation a call may hold at once, MiB.
    #[arg(long, default_value_t = 64)]
    budget_mib: usize,
    /// Folder for crashing inputs and the slowest input of each target.
    #[arg(long, default_value = "runs/fuzz")]
    out: PathBuf,
    /// Fixture folder (default: $RADARLOC_FIXTURES, else shared/fixtures beside the
    /// repository); without it the built seeds alone are used.
    #[arg(long)]
    fixtures: Option<PathBuf>,
    /// Regenerate the input of this iteration (with `--seed`) into `--out` and exit.
    #[arg(long)]
    replay: Option<u64>,
    /// List the targets and exit.
    #[arg(long)]
    list: bool,
    /// Print the reports as JSON.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    match fuzz(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                eprintln!("  caused by: {s}");
                source = s.source();
            }
            ExitCode::FAILURE
        }
    }
}

fn fuzz(args: Args) -> Result<(), FuzzError> {
    if args.list {
        for t in Target::ALL {
            println!("{}", t.name());
        }
        return Ok(());
    }
    let targets: Vec<Target> = if args.target == "all" {
        Target::ALL.to_vec()
    } else {
        match Target::from_name(&args.target) {
            Some(t) => vec![t],
            None => {
                return Err(FuzzError::UnknownTarget {
                    name: args.target.clone(),
                    expected: Target::ALL.map(Target::name).join(", "),
                })
            }
        }
    };
    let fixtures = match args.fixtures.clone() {
        Some(dir) => Some(dir),
        None => radarloc_fixtures::root(),
    };
    match &fixtures {
        Some(dir) => {
            let absent: Vec<&str> = all_fixture_files()
                .into_iter()
                .filter(|f| !dir.join(f).is_file())
                .collect();
            if !absent.is_empty() {
                return Err(FuzzError::MissingFixtures {
                    dir: dir.clone(),
                    missing: absent.join(", "),
                });
            }
            eprintln!("seeds: fixtures in {} and built inputs", dir.display());
        }
        None => eprintln!("seeds: built inputs only (no fixture folder)"),
    }
    if let Some(iteration) = args.replay {
        for t in &targets {
            let seeds = t.seeds(fixtures.as_deref())?;
            let (file, how) = replay(*t, &seeds, args.seed, iteration, &args.out)?;
            println!(
                "{} iteration {iteration}: {how} -> {}",
                t.name(),
                file.display()
            );
        }
        return Ok(());
    }
    let options = RunOptions {
        seed: args.seed,
        iterations: args.iterations.or(if args.seconds.is_none() {
            Some(10_000)
        } else {
            None
        }),
        duration: args.seconds.map(Duration::from_secs_f64),
        jobs: args.jobs,
        budget_bytes: args.budget_mib << 20,
        out_dir: Some(args.out.clone()),
    };
    let mut clean = true;
    for t in targets {
        let seeds = t.seeds(fixtures.as_deref())?;
        let report = run(t, &seeds, &options)?;
        if args.json {
            let json = serde_json::to_string_pretty(&report).map_err(FuzzError::Json)?;
            println!("{json}");
        } else {
            print!("{report}");
        }
        clean &= report.clean();
    }
    if !clean {
        return Err(FuzzError::Unclean {
            out: args.out.clone(),
        });
    }
    Ok(())
}
