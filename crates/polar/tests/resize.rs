//! Area downsampling properties, and agreement with an independent f64 area integral.

use radarloc_polar::{resize_area, AreaResizer, PolarError, PolarImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Exact area average in f64: each destination cell is the mean of the source over its
/// footprint `[d·s, (d+1)·s)` on both axes.
fn reference_area(src: &PolarImage<u8>, dw: usize, dh: usize) -> Vec<f64> {
    let (sw, sh) = (src.width(), src.height());
    let weights = |s: usize, d: usize| -> Vec<Vec<(usize, f64)>> {
        let scale = s as f64 / d as f64;
        (0..d)
            .map(|i| {
                let (a, b) = (i as f64 * scale, (i + 1) as f64 * scale);
                (a.floor() as usize..(b.ceil() as usize).min(s))
                    .map(|k| (k, ((k + 1) as f64).min(b) - (k as f64).max(a)))
                    .filter(|&(_, w)| w > 0.0)
                    .map(|(k, w)| (k, w / scale))
                    .collect()
            })
            .collect()
    };
    let (wx, wy) = (weights(sw, dw), weights(sh, dh));
    let mut out = vec![0f64; dw * dh];
    for (dy, ys) in wy.iter().enumerate() {
        for (dx, xs) in wx.iter().enumerate() {
            let mut acc = 0.0;
            for &(sy, by) in ys {
                for &(sx, ax) in xs {
                    acc += by * ax * f64::from(src.get(sy, sx).unwrap());
                }
            }
            out[dy * dw + dx] = acc;
        }
    }
    out
}

fn random_image(rng: &mut ChaCha8Rng, h: usize, w: usize) -> PolarImage<u8> {
    PolarImage::from_vec(h, w, (0..h * w).map(|_| rng.random::<u8>()).collect()).unwrap()
}

#[test]
fn constant_images_stay_constant() {
    for &(sw, sh, dw, dh) in &[
        (400, 3360, 384, 128),
        (400, 3360, 120, 40),
        (400, 3768, 384, 128),
        (400, 3768, 120, 40),
        (97, 61, 13, 7),
        (64, 64, 16, 16),
    ] {
        for value in [0u8, 1, 37, 128, 254, 255] {
            let img = PolarImage::filled(sh, sw, value);
            let out = resize_area(&img, dw, dh).unwrap();
            assert_eq!((out.width(), out.height()), (dw, dh));
            assert!(
                out.data().iter().all(|&v| v == value),
                "{sw}x{sh} -> {dw}x{dh} of constant {value}"
            );
        }
    }
}

#[test]
fn agrees_with_an_exact_area_integral_within_one_grey_level() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for &(sw, sh, dw, dh) in &[
        (400, 3360, 384, 128),
        (400, 3768, 120, 40),
        (50, 37, 17, 11),
        (31, 200, 30, 9),
        (64, 48, 16, 12),
    ] {
        let img = random_image(&mut rng, sh, sw);
        let ours = resize_area(&img, dw, dh).unwrap();
        let exact = reference_area(&img, dw, dh);
        let mut worst = 0f64;
        for (&o, &e) in ours.data().iter().zip(&exact) {
            worst = worst.max((f64::from(o) - e).abs());
        }
        // Rounding alone accounts for 0.5; f32 accumulation adds a little.
        assert!(worst <= 0.5 + 1e-3, "{sw}x{sh} -> {dw}x{dh}: worst {worst}");
    }
}

#[test]
fn integer_factors_give_block_means_and_equal_size_is_identity() {
    let img = PolarImage::from_vec(2, 4, vec![0u8, 2, 10, 20, 4, 6, 30, 41]).unwrap();
    let out = resize_area(&img, 2, 1).unwrap();
    // (0+2+4+6)/4 = 3; (10+20+30+41)/4 = 25.25 -> 25.
    assert_eq!(out.data(), &[3, 25]);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let img = random_image(&mut rng, 33, 21);
    assert_eq!(resize_area(&img, 21, 33).unwrap(), img);
}

#[test]
fn unsupported_resizes_are_errors() {
    assert!(matches!(
        AreaResizer::new(400, 3360, 401, 128),
        Err(PolarError::UnsupportedResize { dst_width: 401, .. })
    ));
    assert!(matches!(
        AreaResizer::new(400, 3360, 384, 0),
        Err(PolarError::UnsupportedResize { .. })
    ));
    let resizer = AreaResizer::new(400, 3360, 384, 128).unwrap();
    let wrong = PolarImage::filled(3768, 400, 0u8);
    assert!(matches!(
        resizer.resize(&wrong),
        Err(PolarError::InvalidInput { .. })
    ));
    let mut dst = vec![0u8; 10];
    assert!(matches!(
        resizer.resize_slice(&vec![0u8; 400 * 3360], &mut dst),
        Err(PolarError::ShapeMismatch {
            expected: 49152,
            found: 10,
            ..
        })
    ));
}
