//! Data roots that move: prepared files store paths relative to the data root, so a copied
//! root reads its own images (not the original's), and `prepare` on an up-to-date root
//! rewrites nothing. On a small Sejong pair written in the real layout.

use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use radarloc_datasets::{DatasetKind, EvalSetConfig, Sensor, TrainingTuples, TupleConfig};
use radarloc_experiments::prepare::{
    load_eval_sets, prepare, prepared_dir, train_tuples_path, PrepareConfig,
};
use radarloc_polar::{read_downsampled, NETWORK_SIZE, SCAN_CONTEXT_SIZE};

mod common;
use common::{write_mulran, SEJONG_C};

/// Sejong01 and Sejong02 (1 m apart) in the RadarLoc layout: 12 scans 100 m apart across
/// the first test region's edge (4 outside it, 8 inside).
fn small_sejong(root: &Path) {
    for (name, dy) in [("Sejong01", 0.0), ("Sejong02", 1.0)] {
        write_mulran(
            &root.join(name),
            SEJONG_C.0 - 800.0,
            SEJONG_C.1 + dy,
            100.0,
            12,
        );
    }
}

/// Every file under `dir` (relative path → (inode, mtime, size)).
fn files(dir: &Path) -> BTreeMap<PathBuf, (u64, SystemTime, u64)> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            let meta = std::fs::metadata(&path).unwrap();
            if meta.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(dir).unwrap().to_path_buf();
                out.insert(rel, (meta.ino(), meta.modified().unwrap(), meta.len()));
            }
        }
    }
    out
}

fn copy_dir(from: &Path, to: &Path) {
    for rel in files(from).keys() {
        let dest = to.join(rel);
        std::fs::create_dir_all(dest.parent().unwrap()).unwrap();
        std::fs::copy(from.join(rel), dest).unwrap();
    }
}

#[test]
fn prepared_roots_stay_up_to_date_and_can_move() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("original");
    small_sejong(&root);
    up_to_date_root_is_not_rewritten(&root);
    copied_root_reads_its_own_images(&root, &tmp.path().join("elsewhere/copy"));
}

fn up_to_date_root_is_not_rewritten(root: &Path) {
    let config = PrepareConfig::default();
    let first = prepare(root, DatasetKind::Mulran, &config, None).unwrap();
    assert!(first
        .sequences
        .iter()
        .all(|s| s.images_written == s.counts.kept));
    let before = files(root);
    assert!(before
        .keys()
        .any(|p| p.starts_with("prepared/mulran/radar")));

    // As `train-radar --data-root` calls it.
    let again = prepare(root, DatasetKind::Mulran, &config, Some(&[Sensor::Radar])).unwrap();
    assert!(again
        .sequences
        .iter()
        .all(|s| s.images_written == 0 && s.images_up_to_date == s.counts.kept));
    assert_eq!(files(root), before, "an up-to-date root was rewritten");

    // Another config: the files it changes are rewritten, the others left alone.
    let mut wider = config.clone();
    wider.eval.query_map_radius_m = 25.0;
    prepare(root, DatasetKind::Mulran, &wider, None).unwrap();
    let after = files(root);
    let changed: Vec<&PathBuf> = after
        .iter()
        .filter(|(rel, meta)| before.get(*rel) != Some(meta))
        .map(|(rel, _)| rel)
        .collect();
    assert!(!changed.is_empty());
    for rel in &changed {
        let name = rel.file_name().unwrap().to_string_lossy();
        assert!(
            name.starts_with("eval_") || name == "summary.json",
            "{} rewritten",
            rel.display()
        );
    }
    // Back to the default for the copy below.
    prepare(root, DatasetKind::Mulran, &config, None).unwrap();
}

fn copied_root_reads_its_own_images(original: &Path, copy: &Path) {
    copy_dir(original, copy);

    // No prepared file names the original root.
    let prepared = prepared_dir(copy, DatasetKind::Mulran, Sensor::Radar);
    for entry in std::fs::read_dir(&prepared).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json") && !path.ends_with("summary.json") {
            let text = std::fs::read_to_string(&path).unwrap();
            assert!(
                !text.contains(&*original.to_string_lossy()),
                "{}",
                path.display()
            );
        }
    }
    // The original is gone: every image read below must be the copy's.
    std::fs::remove_dir_all(original).unwrap();

    let sets = load_eval_sets(
        copy,
        DatasetKind::Mulran,
        Sensor::Radar,
        &EvalSetConfig::default(),
    )
    .unwrap();
    assert!(!sets.is_empty());
    let mut read = 0;
    for set in &sets {
        for r in set.map.iter().chain(&set.query) {
            assert!(r.path.starts_with(copy), "{}", r.path.display());
            assert!(r.path.is_file(), "{}", r.path.display());
            for size in [NETWORK_SIZE, SCAN_CONTEXT_SIZE] {
                let img = r.derived_path(&size.folder_name());
                read_downsampled(&img, size.width, size.height).unwrap();
                read += 1;
            }
        }
    }
    assert!(read > 0);
    let tuples = train_tuples_path(copy, DatasetKind::Mulran, Sensor::Radar);
    let t = TrainingTuples::load(&tuples, &TupleConfig::default()).unwrap();
    assert!(!t.is_empty());
    assert!(t.readings.iter().all(|r| r.sequence_dir.starts_with(copy)));
    // The copy is up to date where it is: a prepare there leaves its prepared files alone.
    let before = files(&prepared);
    prepare(
        copy,
        DatasetKind::Mulran,
        &PrepareConfig::default(),
        Some(&[Sensor::Radar]),
    )
    .unwrap();
    let after = files(&prepared);
    for (rel, meta) in &after {
        if rel.extension().is_some_and(|e| e == "json") && !rel.ends_with("summary.json") {
            assert_eq!(before.get(rel), Some(meta), "{} rewritten", rel.display());
        }
    }
}
