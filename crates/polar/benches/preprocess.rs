//! Preprocessing throughput on the real MulRan fixture scan: PNG decode, both area
//! downsamplings (384×128 and 120×40), and the whole chain, in scans/s (one thread, and
//! two scans at once on two threads).
//!
//! `cargo bench -p radarloc-polar --bench preprocess`

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{criterion_group, Criterion, Throughput};
use radarloc_polar::{
    decode_mulran_polar, decode_robotcar, AreaResizer, DecodeConfig, NETWORK_SIZE,
    SCAN_CONTEXT_SIZE,
};

fn scan_path() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/fixtures/real/mulran/KAIST03/polar/1567410201812840928.png"
    ))
}

fn robotcar_path() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/fixtures/real/robotcar/2019-01-10-14-36-48-radar-oxford-10k-partial/\
         radar/1547131046353776.png"
    ))
}

fn preprocess(c: &mut Criterion) {
    let path = scan_path();
    let cfg = DecodeConfig::default();
    let scan = decode_mulran_polar(&path, &cfg).expect("fixture scan decodes");
    let (w, h) = (scan.image.width(), scan.image.height());
    let big = AreaResizer::new(w, h, NETWORK_SIZE.width, NETWORK_SIZE.height).expect("plan");
    let small =
        AreaResizer::new(w, h, SCAN_CONTEXT_SIZE.width, SCAN_CONTEXT_SIZE.height).expect("plan");

    let mut group = c.benchmark_group("preprocess_mulran");
    group.throughput(Throughput::Elements(1));
    group.bench_function("decode", |b| {
        b.iter(|| decode_mulran_polar(black_box(&path), &cfg).expect("decode"))
    });
    group.bench_function("area_384x128", |b| {
        b.iter(|| big.resize(black_box(&scan.image)).expect("resize"))
    });
    group.bench_function("area_120x40", |b| {
        b.iter(|| small.resize(black_box(&scan.image)).expect("resize"))
    });
    group.bench_function("decode_and_both", |b| {
        b.iter(|| full(black_box(&path), &cfg, &big, &small))
    });
    group.finish();

    // RobotCar: decode includes dropping the metadata columns and transposing 400 × 3768.
    let rc_path = robotcar_path();
    let rc = decode_robotcar(&rc_path, &cfg).expect("fixture scan decodes");
    let (rw, rh) = (rc.image.width(), rc.image.height());
    let rc_big = AreaResizer::new(rw, rh, NETWORK_SIZE.width, NETWORK_SIZE.height).expect("plan");
    let rc_small =
        AreaResizer::new(rw, rh, SCAN_CONTEXT_SIZE.width, SCAN_CONTEXT_SIZE.height).expect("plan");
    let mut group = c.benchmark_group("preprocess_robotcar");
    group.throughput(Throughput::Elements(1));
    group.bench_function("decode", |b| {
        b.iter(|| decode_robotcar(black_box(&rc_path), &cfg).expect("decode"))
    });
    group.bench_function("decode_and_both", |b| {
        b.iter(|| {
            let scan = decode_robotcar(black_box(&rc_path), &cfg).expect("decode");
            let a = rc_big.resize(&scan.image).expect("resize");
            let b = rc_small.resize(&scan.image).expect("resize");
            a.data().len() + b.data().len()
        })
    });
    group.finish();

    // Two scans at a time on a two-thread pool, as `prepare` does (OpenCV's probe runs
    // with cv2.setNumThreads(2)).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("thread pool");
    let mut group = c.benchmark_group("preprocess_mulran_2_threads");
    group.throughput(Throughput::Elements(2));
    group.bench_function("decode_and_both", |b| {
        b.iter(|| {
            pool.join(
                || full(black_box(&path), &cfg, &big, &small),
                || full(black_box(&path), &cfg, &big, &small),
            )
        })
    });
    group.finish();
}

fn full(path: &Path, cfg: &DecodeConfig, big: &AreaResizer, small: &AreaResizer) -> usize {
    let scan = decode_mulran_polar(path, cfg).expect("decode");
    let a = big.resize(&scan.image).expect("resize");
    let b = small.resize(&scan.image).expect("resize");
    a.data().len() + b.data().len()
}

fn config() -> Criterion {
    // Reports go to the workspace's target folder, not beside the crate.
    Criterion::default().output_directory(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../target/criterion"
    )))
}

criterion_group! {
    name = benches;
    config = config();
    targets = preprocess
}

fn main() {
    for path in [scan_path(), robotcar_path()] {
        if !path.is_file() {
            eprintln!(
                "SKIP preprocess bench: fixture scan {} is absent",
                path.display()
            );
            return;
        }
    }
    benches();
    config().configure_from_args().final_summary();
}
