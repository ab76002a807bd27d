//! Coordinate sets with a circular x axis (cylindrical padding of a polar quantisation's
//! sector axis): kernel maps wrap x modulo the period, checked against a direct reference
//! with values and gradients, plus rotation equivariance and the error / period rules.

mod conv_check;

use anyhow::Result;
use conv_check::{max_abs, randn, run_op, Got};
use radarloc_sparse::{CoordinateSet, SparseError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::sync::Arc;

fn random_ring(rng: &mut ChaCha8Rng, b: usize, period: i32, density: f64) -> Vec<[i32; 4]> {
    let mut out = Vec::new();
    for bi in 0..b as i32 {
        for x in 0..period {
            for y in 0..4 {
                for z in -1..2 {
                    if rng.random_bool(density) {
                        out.push([bi, x, y, z]);
                    }
                }
            }
        }
    }
    out
}

/// Direct reference of `y[o] = Σ_k W_kᵀ x[s·o + d_k]` with the x of `s·o + d_k` taken modulo
/// `period`, and its gradients for the loss `Σ y ⊙ g`.
#[allow(clippy::too_many_arguments)]
fn reference(
    fine: &[[i32; 4]],
    coarse: &[[i32; 4]],
    x: &[f32],
    g: &[f32],
    w: &[f32],
    (cin, cout, k, s): (usize, usize, usize, i32),
    period: i32,
) -> Got {
    let row: HashMap<[i32; 4], usize> = fine.iter().enumerate().map(|(r, c)| (*c, r)).collect();
    let c = ((k - 1) / 2) as i32;
    let mut y = vec![0f64; coarse.len() * cout];
    let mut dx = vec![0f64; fine.len() * cin];
    let mut dw = vec![0f64; k * k * k * cin * cout];
    for (o, oc) in coarse.iter().enumerate() {
        for kx in 0..k as i32 {
            for ky in 0..k as i32 {
                for kz in 0..k as i32 {
                    let kk = ((kx * k as i32 + ky) * k as i32 + kz) as usize;
                    let i = [
                        oc[0],
                        (s * oc[1] + kx - c).rem_euclid(period),
                        s * oc[2] + ky - c,
                        s * oc[3] + kz - c,
                    ];
                    let Some(&i) = row.get(&i) else { continue };
                    for ci in 0..cin {
                        for co in 0..cout {
                            let wv = f64::from(w[(kk * cin + ci) * cout + co]);
                            let xv = f64::from(x[i * cin + ci]);
                            let gv = f64::from(g[o * cout + co]);
                            y[o * cout + co] += wv * xv;
                            dx[i * cin + ci] += wv * gv;
                            dw[(kk * cin + ci) * cout + co] += xv * gv;
                        }
                    }
                }
            }
        }
    }
    let f = |v: Vec<f64>| v.into_iter().map(|v| v as f32).collect();
    Got {
        y: f(y),
        dx: f(dx),
        dw: f(dw),
    }
}

fn run(
    x: &[f32],
    w: &[f32],
    g: &[f32],
    (n_in, cin, kvol, cout): (usize, usize, usize, usize),
    map: &Arc<radarloc_sparse::KernelMap>,
) -> Result<Got> {
    run_op(false, x, n_in, cin, w, kvol, cout, g, map)
}

fn check(period: i32, k: usize, s: usize, cin: usize, cout: usize, seed: u64) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let coords = random_ring(&mut rng, 2, period, 0.35);
    let fine = CoordinateSet::new_periodic_x(coords.clone(), 2, period as u32)?;
    let coarse = fine.downsample(s)?;
    assert_eq!(
        coarse.x_period(),
        Some((period as u32).div_ceil(s as u32)),
        "period of the stride-{s} set"
    );
    let map = fine.kernel_map(&coarse, k, s)?;
    let kvol = k * k * k;
    let x = randn(&mut rng, coords.len() * cin);
    let w = randn(&mut rng, kvol * cin * cout);
    let g = randn(&mut rng, coarse.len() * cout);
    let got = run(&x, &w, &g, (coords.len(), cin, kvol, cout), &map)?;
    let want = reference(
        &coords,
        coarse.coords(),
        &x,
        &g,
        &w,
        (cin, cout, k, s as i32),
        period,
    );
    let e = [
        max_abs(&got.y, &want.y),
        max_abs(&got.dx, &want.dx),
        max_abs(&got.dw, &want.dw),
    ];
    assert!(
        e.iter().all(|&e| e < 2e-4),
        "period {period} k{k} s{s}: fwd / dx / dW errors {e:?}"
    );
    Ok(())
}

#[test]
fn submanifold_maps_wrap_the_circular_axis() -> Result<()> {
    // kernel 3 and 5 on rings of 12 and 7; a ring of 2 and of 1 (a 3-kernel's two side taps
    // meet the same cell); channels 16 take the fused backward, 5 / 3 the generic one
    for (period, k, cin, cout) in [
        (12, 3, 16, 16),
        (12, 5, 3, 4),
        (7, 3, 5, 3),
        (2, 3, 2, 2),
        (1, 3, 2, 2),
    ] {
        check(period, k, 1, cin, cout, 100 + period as u64 + k as u64)?;
    }
    Ok(())
}

#[test]
fn strided_maps_wrap_an_odd_ring() -> Result<()> {
    // 2×2×2 stride 2 on a ring of 11: the last coarse cell also reads fine cell 0
    check(11, 2, 2, 4, 5, 7)?;
    check(12, 2, 2, 16, 16, 8)?;
    check(12, 3, 2, 3, 2, 9)?;
    Ok(())
}

/// Output rows by coordinate.
type ByCoord = HashMap<[i32; 4], Vec<f32>>;

/// A submanifold conv on a circular axis commutes with rotating the ring; without the period
/// it does not (the cells next to the seam lose their neighbours).
#[test]
fn circular_axis_makes_convs_rotation_equivariant() -> Result<()> {
    let (period, shift, cin, cout, k) = (10, 4, 3, 2, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let coords = random_ring(&mut rng, 1, period, 0.5);
    let rotated: Vec<[i32; 4]> = coords
        .iter()
        .map(|c| [c[0], (c[1] + shift) % period, c[2], c[3]])
        .collect();
    let x = randn(&mut rng, coords.len() * cin);
    let w = randn(&mut rng, k * k * k * cin * cout);
    let g = vec![0f32; coords.len() * cout];
    let dims = (coords.len(), cin, k * k * k, cout);
    let outputs = |periodic: bool| -> Result<(ByCoord, Vec<f32>)> {
        let make = |c: Vec<[i32; 4]>| {
            if periodic {
                CoordinateSet::new_periodic_x(c, 1, period as u32)
            } else {
                CoordinateSet::new(c, 1)
            }
        };
        let (a, b) = (make(coords.clone())?, make(rotated.clone())?);
        let ya = run(&x, &w, &g, dims, &a.kernel_map(&a, k, 1)?)?.y;
        let yb = run(&x, &w, &g, dims, &b.kernel_map(&b, k, 1)?)?.y;
        // row r of `b` is row r of `a` rotated: compare by coordinate
        let by_coord = coords
            .iter()
            .enumerate()
            .map(|(r, c)| (*c, ya[r * cout..(r + 1) * cout].to_vec()))
            .collect();
        Ok((by_coord, yb))
    };
    let worst = |(by_coord, yb): (ByCoord, Vec<f32>)| {
        coords
            .iter()
            .enumerate()
            .map(|(r, c)| max_abs(&by_coord[c], &yb[r * cout..(r + 1) * cout]))
            .fold(0.0, f32::max)
    };
    let circular = worst(outputs(true)?);
    assert!(
        circular < 1e-5,
        "circular axis: rotation changes the output by {circular}"
    );
    let open = worst(outputs(false)?);
    assert!(open > 1e-2, "open axis unexpectedly equivariant ({open})");
    Ok(())
}

#[test]
fn periods_and_errors() -> Result<()> {
    let e = CoordinateSet::new_periodic_x(vec![[0, 0, 0, 0], [0, 12, 0, 0]], 1, 12);
    assert!(matches!(
        e,
        Err(SparseError::OutsidePeriod {
            row: 1,
            x: 12,
            period: 12
        })
    ));
    let e = CoordinateSet::new_periodic_x(vec![[0, -1, 0, 0]], 1, 12);
    assert!(matches!(e, Err(SparseError::OutsidePeriod { row: 0, .. })));
    assert!(matches!(
        CoordinateSet::new_periodic_x(vec![], 1, 0),
        Err(SparseError::BadConfig {
            field: "x_period",
            ..
        })
    ));
    // 360 sectors down seven stride-2 levels: 180, 90, 45, 23, 12, 6, 3
    let mut set = CoordinateSet::from_samples_periodic_x(&[vec![[0, 0, 0], [359, 5, 1]]], 360)?;
    let mut periods = Vec::new();
    for _ in 0..7 {
        set = set.downsample(2)?;
        periods.push(set.x_period().unwrap_or(0));
    }
    assert_eq!(periods, [180, 90, 45, 23, 12, 6, 3]);
    assert_eq!(CoordinateSet::new(vec![[0, 5, 0, 0]], 1)?.x_period(), None);
    Ok(())
}
