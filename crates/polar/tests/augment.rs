//! Properties of the augmentations (seeded RNGs).

use radarloc_polar::{
    augment_image, flip_azimuth_in_place, flip_batch_azimuth, random_erase, random_flip_batch,
    random_roll, resize_area, roll_azimuth, shift_azimuth, speckle_noise, train_transform,
    NormalizeConfig, PolarError, PolarImage, RadarAugmentConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn indexed(h: usize, w: usize) -> PolarImage<f32> {
    PolarImage::from_vec(h, w, (0..h * w).map(|i| i as f32).collect()).unwrap()
}

#[test]
fn roll_is_a_permutation_and_the_inverse_roll_restores() {
    let img = indexed(4, 384);
    for shift in [0isize, 1, -1, 17, -200, 383, 384, 1000, -1000] {
        let rolled = roll_azimuth(&img, shift);
        let w = 384isize;
        for r in 0..4 {
            for a in 0..384usize {
                let to = (a as isize + shift).rem_euclid(w) as usize;
                assert_eq!(
                    rolled.get(r, to),
                    img.get(r, a),
                    "shift {shift}, ({r}, {a})"
                );
            }
        }
        let mut sorted: Vec<f32> = rolled.data().to_vec();
        sorted.sort_by(f32::total_cmp);
        assert_eq!(sorted, img.data(), "shift {shift} is a permutation");
        assert_eq!(roll_azimuth(&rolled, -shift), img);
    }
}

#[test]
fn random_roll_stays_within_half_a_turn_both_ways() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (mut min, mut max) = (isize::MAX, isize::MIN);
    for _ in 0..2000 {
        let mut img = indexed(1, 384);
        let s = random_roll(&mut img, 180.0, &mut rng);
        assert!((-192..=192).contains(&s));
        assert_eq!(img, roll_azimuth(&indexed(1, 384), s));
        min = min.min(s);
        max = max.max(s);
    }
    assert!(
        min < -150 && max > 150,
        "shifts span both directions: {min}..{max}"
    );
    let mut img = indexed(1, 384);
    assert_eq!(random_roll(&mut img, 0.0, &mut rng), 0);
}

#[test]
fn erased_strip_width_is_within_the_configured_fraction() {
    let cfg = RadarAugmentConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let w = 384;
    let (lo, hi) = ((w as f32 * 0.02) as usize, (w as f32 * 0.33) as usize);
    let mut erased_count = 0;
    let trials = 4000;
    let (mut narrowest, mut widest) = (usize::MAX, 0);
    for _ in 0..trials {
        let mut img = PolarImage::filled(8, w, 0.5f32);
        match random_erase(&mut img, &cfg, &mut rng) {
            None => assert!(img.data().iter().all(|&v| v == 0.5)),
            Some(cols) => {
                erased_count += 1;
                assert!(cols.end <= w);
                let width = cols.len();
                assert!((lo..=hi).contains(&width), "strip width {width}");
                narrowest = narrowest.min(width);
                widest = widest.max(width);
                for r in 0..8 {
                    for a in 0..w {
                        let expect = if cols.contains(&a) { 0.0 } else { 0.5 };
                        assert_eq!(img.get(r, a), Some(expect));
                    }
                }
            }
        }
    }
    let p = erased_count as f64 / trials as f64;
    assert!((0.46..0.54).contains(&p), "erase probability {p}");
    assert!(
        narrowest <= lo + 3 && widest >= hi - 3,
        "{narrowest}..{widest}"
    );
}

#[test]
fn speckle_is_multiplicative_with_sigma_0_2() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut img = PolarImage::filled(128, 384, 0.25f32);
    speckle_noise(&mut img, 0.2, &mut rng);
    let n = img.data().len() as f64;
    let ratios: Vec<f64> = img
        .data()
        .iter()
        .map(|&v| f64::from(v) / 0.25 - 1.0)
        .collect();
    let mean = ratios.iter().sum::<f64>() / n;
    let std = (ratios.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 0.005, "mean {mean}");
    assert!((std - 0.2).abs() < 0.005, "std {std}");
    let mut zeros = PolarImage::filled(4, 4, 0.0f32);
    speckle_noise(&mut zeros, 0.2, &mut rng);
    assert!(
        zeros.data().iter().all(|&v| v == 0.0),
        "noise is multiplicative"
    );
}

#[test]
fn flip_twice_is_identity_and_batches_flip_together() {
    let img = indexed(3, 120);
    let mut f = img.clone();
    flip_azimuth_in_place(&mut f);
    assert_eq!(f.get(2, 0), img.get(2, 119));
    assert_eq!(f.get(1, 119), img.get(1, 0));
    flip_azimuth_in_place(&mut f);
    assert_eq!(f, img);

    let originals = vec![indexed(2, 10), indexed(2, 10).map(|v| v * 2.0)];
    let mut batch = originals.clone();
    flip_batch_azimuth(&mut batch);
    flip_batch_azimuth(&mut batch);
    assert_eq!(batch, originals);

    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut flips = 0;
    for _ in 0..1000 {
        let mut batch = originals.clone();
        let flipped = random_flip_batch(&mut batch, 0.5, &mut rng);
        let changed: Vec<bool> = batch.iter().zip(&originals).map(|(a, b)| a != b).collect();
        assert!(
            changed.iter().all(|&c| c == flipped),
            "the whole batch or nothing"
        );
        flips += usize::from(flipped);
    }
    assert!((440..560).contains(&flips), "{flips} flips of 1000");
}

#[test]
fn same_seed_gives_the_same_augmentation() {
    let img =
        PolarImage::from_vec(128, 384, (0..128 * 384).map(|i| (i % 97) as u8).collect()).unwrap();
    let aug = RadarAugmentConfig::default();
    let norm = NormalizeConfig::default();
    let run = |seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..8)
            .map(|_| train_transform(&img, &aug, &norm, &mut rng).unwrap())
            .collect::<Vec<_>>()
    };
    let a = run(42);
    assert_eq!(a, run(42));
    assert_ne!(a, run(43));
    // The output is normalised: an erased pixel becomes (0 − mean) / std.
    let erased = a
        .iter()
        .find_map(|(im, rec)| rec.erased.clone().map(|c| (im, c)));
    let (im, cols) = erased.expect("at least one of 8 images has an erased strip");
    assert_eq!(im.get(5, cols.start), Some(-0.031 / 0.048));
}

#[test]
fn invalid_augmentation_configs_are_rejected() {
    let mut img = indexed(2, 8);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cases = [
        (
            RadarAugmentConfig {
                erase_probability: 1.5,
                ..Default::default()
            },
            "erase_probability",
        ),
        (
            RadarAugmentConfig {
                erase_min_fraction: 0.5,
                erase_max_fraction: 0.2,
                ..Default::default()
            },
            "erase_min_fraction",
        ),
        (
            RadarAugmentConfig {
                speckle_sigma: f32::NAN,
                ..Default::default()
            },
            "speckle_sigma",
        ),
        (
            RadarAugmentConfig {
                max_roll_deg: -1.0,
                ..Default::default()
            },
            "max_roll_deg",
        ),
        (
            RadarAugmentConfig {
                subcolumn_roll: true,
                raw_rotation: true,
                ..Default::default()
            },
            "raw_rotation",
        ),
    ];
    for (cfg, field) in cases {
        match augment_image(&mut img, &cfg, &mut rng) {
            Err(PolarError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected InvalidConfig, got {other:?}"),
        }
    }
    let cfg: RadarAugmentConfig = toml::from_str("speckle_sigma = 0.1").unwrap();
    assert_eq!(cfg.speckle_sigma, 0.1);
    assert_eq!(cfg.erase_probability, 0.5);
    assert!(toml::from_str::<RadarAugmentConfig>("sigma = 0.1").is_err());
}

fn random_u8(h: usize, w: usize, seed: u64) -> PolarImage<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    PolarImage::from_vec(h, w, (0..h * w).map(|_| rng.random::<u8>()).collect()).unwrap()
}

#[test]
fn a_whole_shift_is_the_roll_and_half_a_column_averages_neighbours() {
    let img = random_u8(3, 384, 2);
    for k in [0isize, 1, -5, 200, 383, 1000] {
        assert_eq!(
            shift_azimuth(&img, k as f64).unwrap(),
            roll_azimuth(&img, k)
        );
    }
    let half = shift_azimuth(&img, 10.5).unwrap();
    for r in 0..3 {
        for a in 0..384usize {
            // Output column a covers input [a − 10.5, a − 9.5): halves of a − 11 and a − 10.
            let x = f32::from(img.get(r, (a + 384 - 11) % 384).unwrap());
            let y = f32::from(img.get(r, (a + 384 - 10) % 384).unwrap());
            assert_eq!(
                half.get(r, a),
                Some((0.5 * x + 0.5 * y).round() as u8),
                "({r}, {a})"
            );
        }
    }
    // A negative fractional shift: output column 0 covers input [0.25, 1.25).
    let q = shift_azimuth(&img, -0.25).unwrap();
    let x = f32::from(img.get(0, 0).unwrap());
    let y = f32::from(img.get(0, 1).unwrap());
    assert_eq!(q.get(0, 0), Some((0.75 * x + 0.25 * y).round() as u8));
    assert!(matches!(
        shift_azimuth(&img, f64::NAN),
        Err(PolarError::InvalidConfig { field: "shift", .. })
    ));
}

#[test]
fn a_subcolumn_shift_of_the_downsampled_image_follows_a_rotation_of_the_raw_scan() {
    // A raw 400-azimuth scan rotated by k azimuths and area-downsampled to 384 columns is
    // the downsampled scan shifted by 0.96 k columns. The fractional shift must follow
    // it far more closely than the nearest whole-column roll does.
    let raw = random_u8(8, 400, 3);
    let small = resize_area(&raw, 384, 8).unwrap();
    let mean_abs = |a: &PolarImage<u8>, b: &PolarImage<u8>| {
        a.data()
            .iter()
            .zip(b.data())
            .map(|(&x, &y)| (f64::from(x) - f64::from(y)).abs())
            .sum::<f64>()
            / a.data().len() as f64
    };
    for k in [13isize, 37, 212] {
        let rotated = resize_area(&roll_azimuth(&raw, k), 384, 8).unwrap();
        let s = k as f64 * 384.0 / 400.0;
        let shifted = mean_abs(&shift_azimuth(&small, s).unwrap(), &rotated);
        let rolled = mean_abs(&roll_azimuth(&small, s.round() as isize), &rotated);
        assert!(
            shifted < 0.6 * rolled,
            "k = {k}: fractional shift off by {shifted:.2}, whole roll by {rolled:.2}"
        );
    }
}
