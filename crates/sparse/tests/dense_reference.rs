//! The hand-written sparse convolutions against a brute-force dense 3-D convolution over the
//! bounding box of small random grids: forward, input gradient and weight gradient, several
//! kernels and strides, submanifold / strided / transposed / 1×1, empty and single-voxel
//! inputs, batch > 1, shuffled rows, and several rayon thread counts.

mod conv_check;

use anyhow::Result;
use candle_core::{Device, Tensor};
use conv_check::{max_abs, randn, run_op};
use radarloc_sparse::{sparse_conv, CoordinateSet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

/// A dense f64 grid over `lo..lo + dims` per axis, `b` samples, `c` channels.
struct Grid {
    b: usize,
    lo: [i32; 3],
    dims: [usize; 3],
    c: usize,
    v: Vec<f64>,
}

impl Grid {
    fn new(b: usize, lo: [i32; 3], hi: [i32; 3], c: usize) -> Self {
        let dims = [0, 1, 2].map(|a| (hi[a] - lo[a] + 1).max(0) as usize);
        Grid {
            b,
            lo,
            dims,
            c,
            v: vec![0.0; b * dims[0] * dims[1] * dims[2] * c],
        }
    }
    fn idx(&self, p: [i32; 4]) -> Option<usize> {
        if p[0] < 0 || p[0] as usize >= self.b {
            return None;
        }
        let mut i = p[0] as usize;
        for a in 0..3 {
            let q = p[a + 1] - self.lo[a];
            if q < 0 || q as usize >= self.dims[a] {
                return None;
            }
            i = i * self.dims[a] + q as usize;
        }
        Some(i * self.c)
    }
    fn points(&self) -> Vec<[i32; 4]> {
        let mut out = Vec::new();
        for b in 0..self.b {
            for x in 0..self.dims[0] {
                for y in 0..self.dims[1] {
                    for z in 0..self.dims[2] {
                        out.push([
                            b as i32,
                            self.lo[0] + x as i32,
                            self.lo[1] + y as i32,
                            self.lo[2] + z as i32,
                        ]);
                    }
                }
            }
        }
        out
    }
}

fn bbox(coords: &[[i32; 4]], pad: i32) -> ([i32; 3], [i32; 3]) {
    let mut lo = [i32::MAX; 3];
    let mut hi = [i32::MIN; 3];
    for c in coords {
        for a in 0..3 {
            lo[a] = lo[a].min(c[a + 1] - pad);
            hi[a] = hi[a].max(c[a + 1] + pad);
        }
    }
    if coords.is_empty() {
        ([0; 3], [-1; 3])
    } else {
        (lo, hi)
    }
}

fn scatter(grid: &mut Grid, coords: &[[i32; 4]], f: &[f32]) {
    let c = grid.c;
    for (r, p) in coords.iter().enumerate() {
        let i = grid.idx(*p).unwrap();
        for ch in 0..c {
            grid.v[i + ch] = f64::from(f[r * c + ch]);
        }
    }
}

fn offsets(k: usize) -> Vec<[i32; 3]> {
    let c = ((k - 1) / 2) as i32;
    let mut v = Vec::new();
    for kx in 0..k as i32 {
        for ky in 0..k as i32 {
            for kz in 0..k as i32 {
                v.push([kx - c, ky - c, kz - c]);
            }
        }
    }
    v
}

/// Dense reference of `y[o] = Σ_k W_kᵀ x[s·o + d_k]` (conv from `fine` to `coarse`), and of its
/// adjoints for the loss `Σ y ⊙ g`: `dx[i] = Σ W_k g[o]`, `dW_k = Σ x[s·o + d_k] g[o]ᵀ`.
/// Evaluated over every grid position of the output bounding box, then sampled.
struct DenseConv {
    y: Vec<f32>,
    dx: Vec<f32>,
    dw: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
fn dense_conv(
    b: usize,
    fine: &[[i32; 4]],
    coarse: &[[i32; 4]],
    x: &[f32],
    g: &[f32],
    w: &[f32],
    cin: usize,
    cout: usize,
    k: usize,
    s: i32,
) -> DenseConv {
    let offs = offsets(k);
    let pad = k as i32;
    let (flo, fhi) = bbox(fine, pad);
    let (clo, chi) = bbox(coarse, pad);
    let mut xg = Grid::new(b, flo, fhi, cin);
    scatter(&mut xg, fine, x);
    let mut gg = Grid::new(b, clo, chi, cout);
    scatter(&mut gg, coarse, g);
    let mut yg = Grid::new(b, clo, chi, cout);
    let mut dxg = Grid::new(b, flo, fhi, cin);
    let mut dw = vec![0f64; offs.len() * cin * cout];
    for o in yg.points() {
        let oi = yg.idx(o).unwrap();
        for (kk, d) in offs.iter().enumerate() {
            let i = [o[0], s * o[1] + d[0], s * o[2] + d[1], s * o[3] + d[2]];
            let Some(ii) = xg.idx(i) else { continue };
            for ci in 0..cin {
                let xv = xg.v[ii + ci];
                for co in 0..cout {
                    let wv = f64::from(w[(kk * cin + ci) * cout + co]);
                    let gv = gg.v[oi + co];
                    yg.v[oi + co] += wv * xv;
                    dxg.v[ii + ci] += wv * gv;
                    dw[(kk * cin + ci) * cout + co] += xv * gv;
                }
            }
        }
    }
    let sample = |grid: &Grid, pts: &[[i32; 4]]| -> Vec<f32> {
        let mut out = Vec::new();
        for p in pts {
            let i = grid.idx(*p).unwrap();
            out.extend(grid.v[i..i + grid.c].iter().map(|&v| v as f32));
        }
        out
    };
    DenseConv {
        y: sample(&yg, coarse),
        dx: sample(&dxg, fine),
        dw: dw.iter().map(|&v| v as f32).collect(),
    }
}

fn random_coords(rng: &mut ChaCha8Rng, b: usize, extent: i32, density: f64) -> Vec<[i32; 4]> {
    let mut out = Vec::new();
    for bi in 0..b {
        for x in -extent..extent {
            for y in -extent / 2..extent {
                for z in -2..extent / 2 {
                    if rng.random_bool(density) {
                        out.push([bi as i32, x, y, z]);
                    }
                }
            }
        }
    }
    out
}

fn downsampled(coords: &[[i32; 4]], s: i32) -> Vec<[i32; 4]> {
    let set: BTreeSet<[i32; 4]> = coords
        .iter()
        .map(|c| {
            [
                c[0],
                c[1].div_euclid(s),
                c[2].div_euclid(s),
                c[3].div_euclid(s),
            ]
        })
        .collect();
    set.into_iter().collect()
}

const TOL: f32 = 2e-4;

/// Conv from `fine` onto its stride-`s` set (or submanifold for `s = 1`), checked against the
/// dense reference; returns the number of pairs.
fn check_conv(
    coords: Vec<[i32; 4]>,
    b: usize,
    k: usize,
    s: usize,
    cin: usize,
    cout: usize,
    seed: u64,
) -> Result<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let fine = CoordinateSet::new(coords.clone(), b)?;
    let coarse = fine.downsample(s)?;
    let expect_coarse = if s == 1 {
        coords.clone()
    } else {
        downsampled(&coords, s as i32)
    };
    assert_eq!(
        coarse.coords(),
        expect_coarse.as_slice(),
        "output coordinates k{k} s{s}"
    );
    let map = fine.kernel_map(&coarse, k, s)?;
    let kvol = k * k * k;
    let x = randn(&mut rng, coords.len() * cin);
    let w = randn(&mut rng, kvol * cin * cout);
    let g = randn(&mut rng, coarse.len() * cout);
    let got = run_op(false, &x, coords.len(), cin, &w, kvol, cout, &g, &map)?;
    let r = dense_conv(
        b,
        &coords,
        coarse.coords(),
        &x,
        &g,
        &w,
        cin,
        cout,
        k,
        s as i32,
    );
    let (ey, edx, edw) = (
        max_abs(&got.y, &r.y),
        max_abs(&got.dx, &r.dx),
        max_abs(&got.dw, &r.dw),
    );
    assert!(
        ey < TOL && edx < TOL && edw < TOL,
        "k{k} s{s}: fwd {ey}, dx {edx}, dw {edw}"
    );
    Ok(map.pairs())
}

#[test]
fn submanifold_matches_dense_for_several_kernels() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let coords = random_coords(&mut rng, 2, 5, 0.3);
    assert!(coords.len() > 100);
    for (k, cin, cout) in [(1, 5, 7), (2, 3, 4), (3, 4, 6), (4, 2, 3), (5, 3, 2)] {
        check_conv(coords.clone(), 2, k, 1, cin, cout, 10 + k as u64)?;
    }
    Ok(())
}

#[test]
fn strided_matches_dense_for_several_kernels_and_strides() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let coords = random_coords(&mut rng, 3, 6, 0.25);
    for (k, s) in [(2, 2), (3, 2), (2, 3), (3, 3), (1, 2), (4, 2)] {
        let pairs = check_conv(coords.clone(), 3, k, s, 4, 5, 20 + (k * 10 + s) as u64)?;
        if k == 2 && s == 2 {
            assert_eq!(pairs, coords.len(), "k2 s2 pairs = one per input voxel");
        }
    }
    Ok(())
}

#[test]
fn transposed_matches_dense_onto_known_fine_set() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let coords = random_coords(&mut rng, 2, 6, 0.3);
    for (k, s, via_downsample) in [(2, 2, true), (2, 2, false), (3, 2, true), (3, 1, true)] {
        let fine = CoordinateSet::new(coords.clone(), 2)?;
        // the coarse set either comes from the fine set's cache or is built independently
        let coarse = if via_downsample {
            fine.downsample(s)?
        } else {
            CoordinateSet::with_stride(downsampled(&coords, s as i32), 2, s as u32)?
        };
        let map = fine.kernel_map(&coarse, k, s)?;
        let (cin, cout, kvol) = (5, 3, k * k * k);
        let x = randn(&mut rng, coarse.len() * cin);
        let w = randn(&mut rng, kvol * cin * cout);
        let g = randn(&mut rng, coords.len() * cout);
        let got = run_op(true, &x, coarse.len(), cin, &w, kvol, cout, &g, &map)?;
        // transposed conv = adjoint of the conv fine -> coarse with W_kᵀ: y_fine = dx of that
        // conv for "g" = x_coarse, with the weight (kvol, cout, cin)
        let wt: Vec<f32> = (0..kvol)
            .flat_map(|kk| {
                let w = &w;
                (0..cout).flat_map(move |co| (0..cin).map(move |ci| w[(kk * cin + ci) * cout + co]))
            })
            .collect();
        let r = dense_conv(
            2,
            &coords,
            coarse.coords(),
            &g,
            &x,
            &wt,
            cout,
            cin,
            k,
            s as i32,
        );
        // y_fine = r.dx; dx_coarse = r.y (conv of g); dW = r.dw transposed back
        let dw_ref: Vec<f32> = (0..kvol)
            .flat_map(|kk| {
                let d = &r.dw;
                (0..cin).flat_map(move |ci| (0..cout).map(move |co| d[(kk * cout + co) * cin + ci]))
            })
            .collect();
        let (ey, edx, edw) = (
            max_abs(&got.y, &r.dx),
            max_abs(&got.dx, &r.y),
            max_abs(&got.dw, &dw_ref),
        );
        assert!(
            ey < TOL && edx < TOL && edw < TOL,
            "tconv k{k} s{s}: fwd {ey}, dx {edx}, dw {edw}"
        );
    }
    Ok(())
}

#[test]
fn vectorised_paths_match_dense() -> Result<()> {
    // channel counts that take the register-tiled kernels (C_out % 16 == 0 forward,
    // C_in % 16 == 0 input gradient, C_out % 16 == 0 weight gradient with 4-channel and
    // single-channel tiles) and their tails
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let coords = random_coords(&mut rng, 2, 5, 0.3);
    for (k, s, cin, cout) in [
        (3, 1, 16, 32),
        (2, 2, 32, 16),
        (3, 1, 8, 80),
        (3, 2, 48, 64),
        (1, 1, 16, 16),
        (5, 1, 1, 32),
        (3, 1, 6, 16),
        // 8-channel weight-gradient tiles with a 4-channel tail; 64 + 32 output columns
        (3, 1, 12, 32),
        (2, 2, 32, 96),
    ] {
        check_conv(
            coords.clone(),
            2,
            k,
            s,
            cin,
            cout,
            90 + (k * s + cin) as u64,
        )?;
    }
    Ok(())
}

#[test]
fn empty_and_single_voxel_inputs() -> Result<()> {
    // empty set: empty outputs and zero weight gradient
    for (k, s) in [(3, 1), (2, 2), (1, 1)] {
        let set = CoordinateSet::new(vec![], 2)?;
        let coarse = set.downsample(s)?;
        assert!(coarse.is_empty());
        let map = set.kernel_map(&coarse, k, s)?;
        let kvol = k * k * k;
        let w = vec![0.5f32; kvol * 3 * 2];
        let got = run_op(false, &[], 0, 3, &w, kvol, 2, &[], &map)?;
        assert!(got.y.is_empty() && got.dx.is_empty());
        assert_eq!(got.dw, vec![0.0; kvol * 6]);
    }
    // a single voxel: submanifold = centre tap only; k2 s2 = the tap of its parity
    for (coord, k, s) in [
        ([0, 3, -2, 5], 3, 1),
        ([0, 3, -2, 5], 2, 2),
        ([1, -1, 0, 7], 5, 1),
    ] {
        let b = coord[0] as usize + 1;
        check_conv(vec![coord], b, k, s, 3, 4, 77)?;
    }
    Ok(())
}

#[test]
fn batch_samples_do_not_leak() -> Result<()> {
    // the same spatial voxels in two samples: changing sample 0's features must leave
    // sample 1's outputs bit-identical, and equal to a batch-1 run of sample 1 alone
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let one = random_coords(&mut rng, 1, 5, 0.4);
    let two: Vec<[i32; 4]> = one
        .iter()
        .chain(one.iter())
        .enumerate()
        .map(|(r, c)| [if r < one.len() { 0 } else { 1 }, c[1], c[2], c[3]])
        .collect();
    let n = one.len();
    let (cin, cout) = (3, 4);
    let w = randn(&mut rng, 27 * cin * cout);
    let x1 = randn(&mut rng, n * cin);
    let dev = Device::Cpu;
    let wt = Tensor::from_slice(&w, (27, cin, cout), &dev)?;
    let alone = {
        let set = CoordinateSet::new(one.clone(), 1)?;
        let map = set.kernel_map(&set, 3, 1)?;
        sparse_conv(&Tensor::from_slice(&x1, (n, cin), &dev)?, &wt, &map)?
            .flatten_all()?
            .to_vec1::<f32>()?
    };
    let set = CoordinateSet::new(two, 2)?;
    let map = set.kernel_map(&set, 3, 1)?;
    for trial in 0..2 {
        let x0 = if trial == 0 {
            vec![0.0; n * cin]
        } else {
            randn(&mut rng, n * cin)
        };
        let x: Vec<f32> = x0.iter().chain(&x1).copied().collect();
        let y = sparse_conv(&Tensor::from_slice(&x, (2 * n, cin), &dev)?, &wt, &map)?;
        let y1 = y.narrow(0, n, n)?.flatten_all()?.to_vec1::<f32>()?;
        assert_eq!(y1, alone, "trial {trial}: sample 1 depends on sample 0");
    }
    Ok(())
}

#[test]
fn shuffled_rows_give_permuted_results() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut coords = random_coords(&mut rng, 2, 5, 0.3);
    // reverse + swap halves: rows no longer in key order
    coords.reverse();
    let h = coords.len() / 2;
    coords.rotate_left(h);
    check_conv(coords.clone(), 2, 3, 1, 3, 5, 50)?;
    check_conv(coords.clone(), 2, 2, 2, 3, 5, 51)?;
    check_conv(coords, 2, 3, 2, 3, 5, 52)?;
    Ok(())
}

#[test]
fn parallel_scatter_is_race_free_at_several_thread_counts() -> Result<()> {
    // enough voxels for many row blocks per thread; every thread count must match the dense
    // reference, forward and both gradients
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let coords = random_coords(&mut rng, 2, 12, 0.35);
    assert!(coords.len() > 2000, "{}", coords.len());
    let mut results: HashMap<usize, Vec<f32>> = HashMap::new();
    for threads in [1, 2, 3, 4, 7] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        pool.install(|| -> Result<()> {
            check_conv(coords.clone(), 2, 3, 1, 8, 8, 60)?;
            check_conv(coords.clone(), 2, 2, 2, 8, 8, 61)?;
            check_conv(coords.clone(), 2, 3, 1, 16, 16, 62)?;
            // the fused input + weight gradient pass (channels multiples of 16), at the
            // benchmark's 2×2×2 stride-2 32 → 64 shape and a submanifold one
            check_conv(coords.clone(), 2, 2, 2, 32, 64, 63)?;
            check_conv(coords.clone(), 2, 3, 1, 32, 16, 64)?;
            Ok(())
        })?;
        // and the forward outputs agree between thread counts to rounding
        let set = CoordinateSet::new(coords.clone(), 2)?;
        let y = pool.install(|| -> Result<Vec<f32>> {
            let map = set.kernel_map(&set, 3, 1)?;
            let mut r = ChaCha8Rng::seed_from_u64(9);
            let x = Tensor::from_vec(
                randn(&mut r, coords.len() * 8),
                (coords.len(), 8),
                &Device::Cpu,
            )?;
            let w = Tensor::from_vec(randn(&mut r, 27 * 64), (27, 8, 8), &Device::Cpu)?;
            Ok(sparse_conv(&x, &w, &map)?.flatten_all()?.to_vec1()?)
        })?;
        results.insert(threads, y);
    }
    for t in [2, 3, 4, 7] {
        assert!(
            max_abs(&results[&1], &results[&t]) < 1e-5,
            "{t} threads differ"
        );
    }
    Ok(())
}

#[test]
fn kernel_maps_are_cached_and_shared() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let set = CoordinateSet::new(random_coords(&mut rng, 1, 4, 0.4), 1)?;
    let a = set.kernel_map(&set, 3, 1)?;
    let b = set.kernel_map(&set, 3, 1)?;
    assert!(Arc::ptr_eq(&a, &b));
    let coarse = set.downsample(2)?;
    let c = set.kernel_map(&coarse, 2, 2)?;
    let d = set.kernel_map(&set.downsample(2)?, 2, 2)?;
    assert!(Arc::ptr_eq(&c, &d));
    assert_eq!(set.cached_kernel_maps(), 2);
    // an equal but distinct output set gets its own map
    let other = CoordinateSet::with_stride(coarse.coords().to_vec(), 1, 2)?;
    let e = set.kernel_map(&other, 2, 2)?;
    assert!(!Arc::ptr_eq(&c, &e));
    assert_eq!(e.pairs(), c.pairs());
    Ok(())
}
