//! Orientation conventions of the Cartesian rendering.

use std::f64::consts::TAU;

use radarloc_polar::{
    render_cartesian, AzimuthDirection, AzimuthZero, CartesianConfig, PolarError, PolarGeometry,
    PolarImage,
};

/// 100 range bins × 40 azimuths, one bright azimuth column.
fn spoke(column: usize) -> PolarImage<u8> {
    let mut img = PolarImage::filled(100, 40, 0u8);
    let w = img.width();
    for r in 0..100 {
        img.data_mut()[r * w + column] = 200;
    }
    img
}

fn geometry(direction: AzimuthDirection) -> PolarGeometry {
    PolarGeometry {
        range_resolution_m: 1.0,
        direction,
        first_azimuth_rad: 0.0,
    }
}

/// Centre of mass of the bright pixels relative to the image centre, +y up.
fn centroid(img: &PolarImage<u8>) -> (f64, f64) {
    let n = img.width();
    let c = (n as f64 - 1.0) / 2.0;
    let (mut sx, mut sy, mut m) = (0.0, 0.0, 0.0);
    for py in 0..n {
        for px in 0..n {
            let v = f64::from(img.get(py, px).unwrap());
            sx += v * (px as f64 - c);
            sy += v * (c - py as f64);
            m += v;
        }
    }
    (sx / m, sy / m)
}

fn cfg(zero: AzimuthZero) -> CartesianConfig {
    CartesianConfig {
        size_px: 201,
        max_range_m: None,
        azimuth_zero: zero,
        gain: 1.0,
    }
}

#[test]
fn azimuth_zero_points_up_or_along_plus_x() {
    let ccw = geometry(AzimuthDirection::CounterClockwise);
    let (x, y) = centroid(&render_cartesian(&spoke(0), &ccw, &cfg(AzimuthZero::Up)).unwrap());
    assert!(y > 40.0 && x.abs() < 2.0, "azimuth 0 up: ({x}, {y})");
    let (x, y) = centroid(&render_cartesian(&spoke(0), &ccw, &cfg(AzimuthZero::PlusX)).unwrap());
    assert!(x > 40.0 && y.abs() < 2.0, "azimuth 0 along +x: ({x}, {y})");
}

#[test]
fn azimuth_direction_decides_the_side_of_a_quarter_turn() {
    // Column 10 of 40 = 90°.
    let up = cfg(AzimuthZero::Up);
    let ccw = geometry(AzimuthDirection::CounterClockwise);
    let (x, y) = centroid(&render_cartesian(&spoke(10), &ccw, &up).unwrap());
    assert!(
        x < -40.0 && y.abs() < 2.0,
        "counter-clockwise 90° from up is left: ({x}, {y})"
    );
    let cw = geometry(AzimuthDirection::Clockwise);
    let (x, y) = centroid(&render_cartesian(&spoke(10), &cw, &up).unwrap());
    assert!(
        x > 40.0 && y.abs() < 2.0,
        "clockwise 90° from up is right: ({x}, {y})"
    );
    // An azimuth offset of a quarter turn moves the spoke back up.
    let shifted = PolarGeometry {
        first_azimuth_rad: -TAU / 4.0,
        ..ccw
    };
    let (x, y) = centroid(&render_cartesian(&spoke(10), &shifted, &up).unwrap());
    assert!(y > 40.0 && x.abs() < 2.0, "({x}, {y})");
}

#[test]
fn range_maps_to_distance_from_the_centre() {
    // A ring at range bin 49 (centre 49.5 m) with 1 m bins and max range 100 m over
    // 201 pixels: radius 49.5 / (200 / 201) ≈ 49.7 px.
    let mut img = PolarImage::filled(100, 40, 0u8);
    let w = img.width();
    img.data_mut()[49 * w..50 * w].fill(255);
    let out = render_cartesian(
        &img,
        &geometry(AzimuthDirection::Clockwise),
        &cfg(AzimuthZero::Up),
    )
    .unwrap();
    let c = 100usize;
    let column: Vec<u8> = (0..201).map(|py| out.get(py, c).unwrap()).collect();
    let brightest = (0..c).max_by_key(|&py| column[py]).unwrap();
    assert!(
        (c - brightest).abs_diff(50) <= 1,
        "ring at {} px above the centre",
        c - brightest
    );
    // Corners lie beyond the maximum range.
    assert_eq!(out.get(0, 0), Some(0));
    // Zooming in to 40 m leaves the ring out of the picture.
    let zoom = CartesianConfig {
        max_range_m: Some(40.0),
        ..cfg(AzimuthZero::Up)
    };
    let out = render_cartesian(&img, &geometry(AzimuthDirection::Clockwise), &zoom).unwrap();
    assert!(out.data().iter().all(|&v| v == 0));
}

#[test]
fn invalid_render_settings_are_errors() {
    let g = geometry(AzimuthDirection::Clockwise);
    let bad = [
        CartesianConfig {
            size_px: 0,
            ..CartesianConfig::default()
        },
        CartesianConfig {
            max_range_m: Some(-3.0),
            ..CartesianConfig::default()
        },
        CartesianConfig {
            gain: f32::NAN,
            ..CartesianConfig::default()
        },
    ];
    for c in bad {
        assert!(matches!(
            render_cartesian(&spoke(0), &g, &c),
            Err(PolarError::InvalidConfig { .. })
        ));
    }
    let zero_res = PolarGeometry {
        range_resolution_m: 0.0,
        ..g
    };
    assert!(render_cartesian(&spoke(0), &zero_res, &CartesianConfig::default()).is_err());
}
