//! A short seeded fuzz run of every reader (part of `cargo test`), with the counting
//! allocator installed: no panic, no call over the allocation budget. Seeded with the real
//! fixtures when present (in CI they must be: `fixtures_present`) and always with inputs
//! built in the real layouts, so the run never skips.

use std::path::Path;

use radarloc_fuzz::{
    all_fixture_files, measure, replay, run, run_with, CountingAlloc, Outcome, RunOptions, Target,
};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// Iterations per target: the full-size PNG decoders take milliseconds a call.
fn iterations(target: Target) -> u64 {
    match target {
        Target::ScanPng | Target::PolarFilePng => 1_500,
        Target::OusterBin | Target::VelodyneBin => 2_000,
        _ => 4_000,
    }
}

#[test]
fn fixtures_present() {
    radarloc_fixtures::assert_present(&all_fixture_files());
}

#[test]
fn every_reader_survives_a_seeded_run() {
    let fixtures = radarloc_fixtures::root();
    let fixtures = fixtures
        .as_deref()
        .filter(|dir| all_fixture_files().iter().all(|f| dir.join(f).is_file()));
    let mut reports = Vec::new();
    for target in Target::ALL {
        let seeds = target.seeds(fixtures).unwrap();
        let options = RunOptions {
            seed: 0x5eed,
            iterations: Some(iterations(target)),
            budget_bytes: 64 << 20,
            ..RunOptions::default()
        };
        let report = run(target, &seeds, &options).unwrap();
        eprint!("{report}");
        assert_eq!(report.iterations, iterations(target));
        assert_eq!(
            report.ok + report.err + report.panics,
            report.iterations,
            "{report}"
        );
        assert!(report.clean(), "{report}");
        // The mutations must reach both outcomes: accepted inputs and rejected ones.
        assert!(report.ok > 0 && report.err > 0, "{report}");
        reports.push(report);
    }
    // The guard measures: decoding a raw scan holds at least its pixels.
    let scan = reports.iter().find(|r| r.target == "scan-png").unwrap();
    assert!(scan.max_peak_bytes >= 400 * 3360, "{}", scan.max_peak_bytes);
}

#[test]
fn the_guard_sees_what_a_call_holds() {
    let (v, peak) = measure(1 << 30, "test", 0, || vec![1u8; 5 << 20]);
    assert_eq!(v.len(), 5 << 20);
    assert!(peak >= 5 << 20, "{peak}");
    drop(v);
    let ((), peak) = measure(1 << 30, "test", 1, || {
        for _ in 0..10 {
            drop(std::hint::black_box(vec![0u8; 1 << 20]));
        }
    });
    assert!(
        (1 << 20..2 << 20).contains(&peak),
        "freed blocks do not add up: {peak}"
    );
}

#[test]
fn panics_and_over_budget_calls_are_failures_with_their_inputs_saved() {
    let out = tempfile::tempdir().unwrap();
    let seeds = Target::RadarTimestamps.seeds(None).unwrap();
    let options = RunOptions {
        seed: 9,
        iterations: Some(300),
        budget_bytes: 16 << 20,
        out_dir: Some(out.path().to_path_buf()),
        ..RunOptions::default()
    };
    // A reader that panics on inputs with a blank line and holds 32 MiB (in 1 MiB blocks,
    // each under the budget) on inputs with a `99`.
    let report = run_with("toy", &seeds, &options, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        assert!(!text.contains("\n\n"), "blank line");
        if text.contains("99") {
            let blocks: Vec<Vec<u8>> = (0..32).map(|_| vec![1u8; 1 << 20]).collect();
            std::hint::black_box(blocks);
        }
        if text.starts_with('1') {
            Outcome::Ok
        } else {
            Outcome::Err
        }
    })
    .unwrap();
    eprint!("{report}");
    assert!(report.panics > 0 && report.over_budget > 0, "{report}");
    assert!(!report.clean());
    assert_eq!(report.ok + report.err + report.panics, 300);
    for f in &report.failures {
        let file = f.file.as_ref().unwrap();
        assert!(file.starts_with(out.path()), "{}", file.display());
        let text = String::from_utf8_lossy(&std::fs::read(file).unwrap()).into_owned();
        match f.what.as_str() {
            w if w.starts_with("panic: blank line") => assert!(text.contains("\n\n"), "{f:?}"),
            w if w.starts_with("over budget") => assert!(text.contains("99"), "{f:?}"),
            other => panic!("{other}"),
        }
    }

    // Any iteration is regenerated from (seed, iteration).
    let slowest = report.slowest.as_ref().unwrap();
    let (again, how) = replay(
        Target::RadarTimestamps,
        &seeds,
        9,
        slowest.iteration,
        out.path(),
    )
    .unwrap();
    assert_eq!(
        std::fs::read(&again).unwrap(),
        std::fs::read(slowest.file.as_ref().unwrap()).unwrap()
    );
    assert_eq!(how, slowest.input);
    assert!(Path::new(&again).starts_with(out.path()));
}
