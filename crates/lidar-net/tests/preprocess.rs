//! Preprocessing and augmentation on hand-made clouds and on the real KITTI scan.

use radarloc_lidar_net::augment::{
    erase_block, jitter, random_flip, random_rotation, remove_random_points, shift_xy, translate,
};
use radarloc_lidar_net::{
    augment, preprocess, quantize, remove_ground, LidarNetError, PointAugmentConfig,
    PreprocessConfig, QuantizerConfig,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn grid(n: usize, z: f32) -> Vec<[f32; 3]> {
    let mut v = Vec::new();
    for i in 0..n {
        for j in 0..n {
            v.push([i as f32 - n as f32 / 2.0, j as f32 - n as f32 / 2.0, z]);
        }
    }
    v
}

#[test]
fn ground_removal_keeps_points_at_and_above_the_level() {
    let pts = vec![
        [1.0, 0.0, -1.5],
        [1.0, 0.0, -0.9],
        [2.0, 0.0, 0.3],
        [3.0, 0.0, -0.91],
    ];
    let kept = remove_ground(&pts, -0.9).unwrap();
    assert_eq!(kept, vec![[1.0, 0.0, -0.9], [2.0, 0.0, 0.3]]);
}

#[test]
fn bad_clouds_get_typed_errors() {
    let cfg = PreprocessConfig::default();
    assert!(matches!(
        preprocess(&[], &cfg),
        Err(LidarNetError::EmptyCloud)
    ));
    let all_ground = vec![[1.0, 1.0, -2.0]; 10];
    match preprocess(&all_ground, &cfg) {
        Err(LidarNetError::AllGround { points, ground_z }) => {
            assert_eq!(points, 10);
            assert_eq!(ground_z, -0.9);
        }
        other => panic!("expected AllGround, got {other:?}"),
    }
    let nan = vec![[1.0, 1.0, 0.0], [f32::NAN, 0.0, 0.0]];
    match preprocess(&nan, &cfg) {
        Err(LidarNetError::NonFinitePoint { index, .. }) => assert_eq!(index, 1),
        other => panic!("expected NonFinitePoint, got {other:?}"),
    }
    let inf = vec![[f32::INFINITY, 1.0, 0.0]];
    assert!(matches!(
        preprocess(&inf, &cfg),
        Err(LidarNetError::NonFinitePoint { index: 0, .. })
    ));
    let far = vec![[500.0, 0.0, 0.0], [1.0e30, 1.0e30, 0.0], [1.0, 0.0, 1.0e6]];
    let err = preprocess(&far, &cfg).unwrap_err();
    assert!(
        matches!(err, LidarNetError::OutOfRange { points: 3, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("120"), "{err}");
    // Partly beyond range: the far points and the no-return (0, 0, 0) points are dropped
    // and counted.
    let mixed = vec![
        [500.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [2.0, 0.0, 0.0],
    ];
    let v = preprocess(&mixed, &cfg).unwrap();
    assert_eq!(v.dropped_out_of_range, 2);
    assert_eq!(v.len(), 2);
    let zeros = vec![[0.0, 0.0, 0.0]; 5];
    assert!(matches!(
        preprocess(&zeros, &cfg),
        Err(LidarNetError::OutOfRange { points: 5, .. })
    ));
}

#[test]
fn polar_quantisation_merges_points_in_one_voxel() {
    let cfg = PreprocessConfig::default();
    // Three points in one polar voxel (sector 180, ring 33, z 0), one in another ring.
    let pts = vec![
        [10.0, 0.0, 0.05],
        [10.05, 0.01, 0.1],
        [10.1, -0.01, 0.15],
        [10.5, 0.0, 0.1],
    ];
    let v = quantize(&pts, &cfg).unwrap();
    assert_eq!(v.coords, vec![[179, 33, 0], [180, 33, 0], [180, 35, 0]]);
    assert_eq!(v.features(), vec![1.0; 3]);
}

#[test]
fn cartesian_quantisation_counts_unique_cells() {
    let cfg = PreprocessConfig {
        quantizer: QuantizerConfig::Cartesian {
            step_m: [1.0, 1.0, 1.0],
        },
        ..PreprocessConfig::default()
    };
    // A 10 × 10 grid at 1 m spacing over x, y = 0.5 … 9.5: exactly 100 cells of 1 m,
    // 25 of 2 m.
    let pts: Vec<[f32; 3]> = grid(10, 0.5)
        .iter()
        .map(|p| [p[0] + 5.5, p[1] + 5.5, p[2]])
        .collect();
    assert_eq!(quantize(&pts, &cfg).unwrap().len(), 100);
    let coarse = PreprocessConfig {
        quantizer: QuantizerConfig::Cartesian {
            step_m: [2.0, 2.0, 2.0],
        },
        ..cfg
    };
    assert_eq!(quantize(&pts, &coarse).unwrap().len(), 25);
}

#[test]
fn configs_reject_bad_values() {
    let mut c = PreprocessConfig::default();
    c.validate().unwrap();
    c.quantizer = QuantizerConfig::Polar {
        sector_deg: 0.0,
        ring_m: 0.3,
        z_m: 0.2,
        circular: false,
    };
    assert!(c.validate().unwrap_err().to_string().contains("sector_deg"));
    // a circular sector axis needs a whole number of sectors
    c.quantizer = QuantizerConfig::Polar {
        sector_deg: 0.7,
        ring_m: 0.3,
        z_m: 0.2,
        circular: true,
    };
    assert!(c
        .validate()
        .unwrap_err()
        .to_string()
        .contains("whole number"));
    assert_eq!(c.quantizer.circular_sectors(), None);
    c.quantizer = QuantizerConfig::Polar {
        sector_deg: 0.75,
        ring_m: 0.3,
        z_m: 0.2,
        circular: true,
    };
    c.validate().unwrap();
    assert_eq!(c.quantizer.circular_sectors(), Some(480));
    assert_eq!(QuantizerConfig::default().circular_sectors(), None);
    let c = PreprocessConfig {
        max_range_m: f32::NAN,
        ..PreprocessConfig::default()
    };
    assert!(c
        .validate()
        .unwrap_err()
        .to_string()
        .contains("max_range_m"));
    let c = PreprocessConfig {
        quantizer: QuantizerConfig::Cartesian {
            step_m: [1e-7, 1.0, 1.0],
        },
        ..PreprocessConfig::default()
    };
    assert!(c.validate().is_err());
    let a = PointAugmentConfig {
        remove_max_fraction: 1.0,
        ..PointAugmentConfig::default()
    };
    assert!(a
        .validate()
        .unwrap_err()
        .to_string()
        .contains("remove_max_fraction"));
    PointAugmentConfig::default().validate().unwrap();
    let t: PreprocessConfig = toml::from_str(
        "ground_z = -1.2\n[quantizer]\nkind = \"cartesian\"\nstep_m = [0.5, 0.5, 0.5]\n",
    )
    .unwrap();
    assert_eq!(t.ground_z, -1.2);
    assert!(toml::from_str::<PreprocessConfig>("bogus = 1").is_err());
}

#[test]
fn jitter_is_clipped_and_seeded() {
    let base = grid(20, 0.0);
    let mut a = base.clone();
    jitter(&mut a, 0.1, 0.2, &mut ChaCha8Rng::seed_from_u64(3));
    let mut b = base.clone();
    jitter(&mut b, 0.1, 0.2, &mut ChaCha8Rng::seed_from_u64(3));
    assert_eq!(a, b);
    let d: Vec<f32> = a
        .iter()
        .zip(&base)
        .flat_map(|(p, q)| (0..3).map(move |k| p[k] - q[k]))
        .collect();
    assert!(d.iter().all(|v| v.abs() <= 0.2 + 1e-6));
    let std = (d.iter().map(|v| v * v).sum::<f32>() / d.len() as f32).sqrt();
    // σ 0.1 clipped at 2σ: the std of a 2σ-truncated-by-clipping normal is ≈ 0.094.
    assert!((0.085..0.10).contains(&std), "jitter std {std}");
}

#[test]
fn point_removal_drops_at_most_the_fraction() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut total_removed = 0;
    for _ in 0..50 {
        let mut p = grid(10, 0.0);
        remove_random_points(&mut p, 0.1, &mut rng);
        assert!(p.len() >= 90 && p.len() <= 100, "{}", p.len());
        total_removed += 100 - p.len();
    }
    // Mean of U(0, 0.1) × 100 ≈ 5 (floor ⇒ ≈ 4.5).
    let mean = total_removed as f64 / 50.0;
    assert!((3.0..6.5).contains(&mean), "mean removed {mean}");
    let mut one = vec![[1.0, 2.0, 3.0]];
    remove_random_points(&mut one, 0.9, &mut rng);
    assert_eq!(one.len(), 1);
}

#[test]
fn translation_moves_every_point_by_one_offset() {
    let base = grid(5, 0.0);
    let mut p = base.clone();
    translate(&mut p, 0.3, &mut ChaCha8Rng::seed_from_u64(9));
    let t = [
        p[0][0] - base[0][0],
        p[0][1] - base[0][1],
        p[0][2] - base[0][2],
    ];
    assert!(t.iter().any(|v| v.abs() > 1e-4));
    for (a, b) in p.iter().zip(&base) {
        for k in 0..3 {
            assert!((a[k] - b[k] - t[k]).abs() < 1e-5);
        }
    }
}

#[test]
fn horizontal_shift_stays_in_its_disc_and_is_off_by_default() {
    let base = grid(5, 0.5);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut longest = 0.0f32;
    for _ in 0..200 {
        let mut p = base.clone();
        let t = shift_xy(&mut p, 5.0, &mut rng);
        let r = (t[0] * t[0] + t[1] * t[1]).sqrt();
        assert!(r <= 5.0 + 1e-4, "{t:?}");
        longest = longest.max(r);
        for (a, b) in p.iter().zip(&base) {
            assert!((a[0] - b[0] - t[0]).abs() < 1e-4 && (a[1] - b[1] - t[1]).abs() < 1e-4);
            assert_eq!(a[2], b[2], "z is not shifted");
        }
    }
    // Uniform in the disc: some shifts reach the outer ring.
    assert!(longest > 4.5, "{longest}");
    // Off (the paper default): nothing moves and no random number is drawn.
    assert_eq!(PointAugmentConfig::default().shift_xy_max_m, 0.0);
    let mut a = ChaCha8Rng::seed_from_u64(5);
    let mut p = base.clone();
    assert_eq!(shift_xy(&mut p, 0.0, &mut a), [0.0, 0.0]);
    assert_eq!(p, base);
    let mut b = ChaCha8Rng::seed_from_u64(5);
    assert_eq!(
        rand::Rng::random::<u64>(&mut a),
        rand::Rng::random::<u64>(&mut b)
    );
    let bad = PointAugmentConfig {
        shift_xy_max_m: -1.0,
        ..PointAugmentConfig::default()
    };
    assert!(bad.validate().is_err());
}

#[test]
fn block_erasing_removes_a_bounded_area() {
    let cfg = PointAugmentConfig {
        block_probability: 1.0,
        ..PointAugmentConfig::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..20 {
        let mut p = grid(40, 0.0);
        erase_block(&mut p, &cfg, &mut rng);
        let removed = 1600 - p.len();
        // 2–33 % of the extent's area (39 × 39 m): at most ~ 0.33 · 1600 (+ edge cells).
        assert!(removed <= 600, "removed {removed}");
    }
    let never = PointAugmentConfig {
        block_probability: 0.0,
        ..PointAugmentConfig::default()
    };
    let mut p = grid(10, 0.0);
    erase_block(&mut p, &never, &mut rng);
    assert_eq!(p.len(), 100);
}

#[test]
fn rotation_and_flip_preserve_distances() {
    let base = vec![[3.0, 4.0, 1.0], [-1.0, 2.0, 0.5]];
    let mut p = base.clone();
    let a = random_rotation(&mut p, 180.0, &mut ChaCha8Rng::seed_from_u64(2));
    assert!(a.abs() <= std::f32::consts::PI);
    for (q, b) in p.iter().zip(&base) {
        let r0 = (b[0] * b[0] + b[1] * b[1]).sqrt();
        let r1 = (q[0] * q[0] + q[1] * q[1]).sqrt();
        assert!((r0 - r1).abs() < 1e-5);
        assert_eq!(q[2], b[2]);
    }
    let mut f = base.clone();
    let flipped = random_flip(&mut f, [1.0, 0.0, 0.0], &mut ChaCha8Rng::seed_from_u64(2));
    assert_eq!(flipped, [true, false, false]);
    assert_eq!(f[0], [-3.0, 4.0, 1.0]);
}

#[test]
fn augment_is_deterministic_per_seed() {
    let cfg = PointAugmentConfig::default();
    let run = |seed| {
        let mut p = grid(30, 0.0);
        augment(&mut p, &cfg, &mut ChaCha8Rng::seed_from_u64(seed));
        p
    };
    assert_eq!(run(4), run(4));
    assert_ne!(run(4), run(5));
}

/// The real LiDAR scan of the fixture folder (see `radarloc-fixtures`).
const KITTI: &str = "real/lidar/kitti00_000094.bin";

#[test]
fn fixtures_present() {
    radarloc_fixtures::assert_present(&[KITTI]);
}

fn read_interleaved(path: &std::path::Path) -> Vec<[f32; 3]> {
    let bytes = std::fs::read(path).unwrap();
    bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
            [f(0), f(4), f(8)]
        })
        .collect()
}

#[test]
fn real_kitti_scan_quantises() {
    let Some(scan) = radarloc_fixtures::require(KITTI) else {
        return;
    };
    let pts = read_interleaved(&scan);
    assert_eq!(pts.len(), 121_618);
    let cfg = PreprocessConfig {
        // KITTI's HDL-64E is mounted at 1.73 m: its ground lies near z = -1.73.
        ground_z: -1.5,
        ..PreprocessConfig::default()
    };
    let above = remove_ground(&pts, cfg.ground_z).unwrap();
    let ground = pts.len() - above.len();
    // A street scene: a substantial share of the returns is road.
    assert!(
        ground > 20_000 && above.len() > 30_000,
        "ground {ground}, above {}",
        above.len()
    );
    let v = quantize(&above, &cfg).unwrap();
    assert!(
        v.len() > 5_000 && v.len() < above.len(),
        "{} voxels",
        v.len()
    );
    assert!(v.coords.windows(2).all(|w| w[0] < w[1]));
    assert!(v
        .coords
        .iter()
        .all(|c| (0..360).contains(&c[0]) && c[1] >= 0 && c[1] <= 400));
    eprintln!(
        "kitti00_000094: {} points, {} ground, {} polar voxels, {} beyond range",
        pts.len(),
        ground,
        v.len(),
        v.dropped_out_of_range
    );
}
