//! The custom kernels against stock candle ops and against direct loops, forward and
//! backward, on random shapes (batch 1 included, odd sizes included), in f32 and f64.

mod common;

use anyhow::Result;
use candle_core::{DType, Device, Tensor, Var};
use common::rel_to_max;
use radarloc_radar_net::kernels::ConvAlgo;
use radarloc_radar_net::{kernels, stock};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn randn(rng: &mut ChaCha8Rng, dims: &[usize], dtype: DType) -> Result<Tensor> {
    let n: usize = dims.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    Ok(Tensor::from_vec(v, dims, &Device::Cpu)?.to_dtype(dtype)?)
}

fn vec4(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?)
}

/// Direct-loop cylindrical convolution: forward, backward-input, backward-weight (f64).
struct Naive {
    dims: [usize; 4],
    co: usize,
    k: usize,
    s: usize,
    p: usize,
}

impl Naive {
    fn out_hw(&self) -> (usize, usize) {
        let [_, _, h, w] = self.dims;
        (
            (h + 2 * self.p - self.k) / self.s + 1,
            (w + 2 * self.p - self.k) / self.s + 1,
        )
    }
    /// Calls `f(x_index, w_index, y_index)` for every multiply-add of the convolution.
    fn taps(&self, mut f: impl FnMut(usize, usize, usize)) {
        let [b, ci, h, w] = self.dims;
        let (ho, wo) = self.out_hw();
        let k = self.k;
        for bi in 0..b {
            for o in 0..self.co {
                for oh in 0..ho {
                    for ow in 0..wo {
                        let yi = ((bi * self.co + o) * ho + oh) * wo + ow;
                        for c in 0..ci {
                            for kh in 0..k {
                                let ih = (oh * self.s + kh) as isize - self.p as isize;
                                if ih < 0 || ih >= h as isize {
                                    continue;
                                }
                                for kw in 0..k {
                                    let iw = (ow * self.s + kw + w - self.p) % w;
                                    let xi = ((bi * ci + c) * h + ih as usize) * w + iw;
                                    let wi = ((o * ci + c) * k + kh) * k + kw;
                                    f(xi, wi, yi);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

fn check_conv(
    rng: &mut ChaCha8Rng,
    dims: [usize; 4],
    co: usize,
    k: usize,
    s: usize,
    dtype: DType,
) -> Result<()> {
    check_conv_with(rng, dims, co, k, s, dtype, ConvAlgo::Auto)
}

fn check_conv_with(
    rng: &mut ChaCha8Rng,
    dims: [usize; 4],
    co: usize,
    k: usize,
    s: usize,
    dtype: DType,
    algo: ConvAlgo,
) -> Result<()> {
    let p = k / 2;
    // f32: the backward-weight reduces over all images of a GEMM group at once (with one
    // rayon thread the whole batch: 3 × 99 terms here, 2.2e-6 measured), so 2e-6 failed at
    // RAYON_NUM_THREADS=1; real indexing bugs give 1e-1 and more
    let tol = if dtype == DType::F64 { 1e-12 } else { 5e-6 };
    let x = Var::from_tensor(&randn(rng, &dims, dtype)?)?;
    let w = Var::from_tensor(&randn(rng, &[co, dims[1], k, k], dtype)?)?;
    let y = kernels::cyl_conv2d_with(x.as_tensor(), w.as_tensor(), s, p, algo)?;
    let g = randn(rng, y.dims(), dtype)?;
    let grads = (&y * &g)?.sum_all()?.backward()?;
    let dx = grads.get(x.as_tensor()).expect("dx");
    let dw = grads.get(w.as_tensor()).expect("dw");

    // direct loops
    let naive = Naive { dims, co, k, s, p };
    let (xv, wv, gv) = (vec4(x.as_tensor())?, vec4(w.as_tensor())?, vec4(&g)?);
    let (ho, wo) = naive.out_hw();
    let mut yn = vec![0.0; dims[0] * co * ho * wo];
    let mut dxn = vec![0.0; xv.len()];
    let mut dwn = vec![0.0; wv.len()];
    naive.taps(|xi, wi, yi| {
        yn[yi] += xv[xi] * wv[wi];
        dxn[xi] += gv[yi] * wv[wi];
        dwn[wi] += gv[yi] * xv[xi];
    });
    let tag = format!("conv {dims:?} co={co} k={k} s={s} {dtype:?} {algo:?}");
    let cpu = &Device::Cpu;
    for (name, got, want) in [
        ("fwd", &y, Tensor::from_vec(yn, y.dims(), cpu)?),
        ("bwd-input", dx, Tensor::from_vec(dxn, dx.dims(), cpu)?),
        ("bwd-weight", dw, Tensor::from_vec(dwn, dw.dims(), cpu)?),
    ] {
        let r = rel_to_max(got, &want)?;
        anyhow::ensure!(r <= tol, "{tag} {name} vs loops: {r:.2e}");
    }

    // stock candle: forward always; backward where candle 0.11.1 supports the shape
    let ys = stock::cyl_conv2d(x.as_tensor(), w.as_tensor(), s, p)?;
    anyhow::ensure!(rel_to_max(&y, &ys)? <= tol, "{tag} fwd vs stock");
    match (&ys * &g)?.sum_all()?.backward() {
        Ok(gs) => {
            let r1 = rel_to_max(dx, gs.get(x.as_tensor()).expect("stock dx"))?;
            let r2 = rel_to_max(dw, gs.get(w.as_tensor()).expect("stock dw"))?;
            anyhow::ensure!(
                r1 <= tol && r2 <= tol,
                "{tag} bwd vs stock: {r1:.2e} {r2:.2e}"
            );
        }
        Err(e) => eprintln!("{tag}: stock candle backward fails ({e}), checked against loops only"),
    }
    Ok(())
}

#[test]
fn cyl_conv_matches_stock_and_loops() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for dtype in [DType::F32, DType::F64] {
        for &(k, s) in &[(1, 1), (1, 2), (3, 1), (3, 2), (5, 1), (5, 2)] {
            for &dims in &[
                [1, 3, 7, 8],
                [2, 4, 8, 7],
                [3, 2, 9, 11],
                [1, 5, 6, 6],
                [2, 3, 5, 13],
            ] {
                let co = rng.random_range(1..6);
                check_conv(&mut rng, dims, co, k, s, dtype)?;
            }
        }
    }
    Ok(())
}

#[test]
fn direct_and_gemm_kernels_match_stock_and_loops_on_every_shape_class() -> Result<()> {
    if !std::arch::is_x86_feature_detected!("avx512f") {
        eprintln!("no AVX-512F on this CPU: ConvAlgo::Direct falls back to GEMM (checked anyway)");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for algo in [ConvAlgo::Direct, ConvAlgo::Gemm] {
        for &(k, s) in &[(1, 1), (1, 2), (3, 1), (3, 2), (5, 1), (5, 2)] {
            // batch 1, odd sizes, channel counts that are not multiples of the 6-channel
            // tile, images wider than one 64-output tile
            for &(dims, co) in &[
                ([1, 3, 7, 8], 5),
                ([2, 4, 8, 7], 7),
                ([1, 2, 9, 11], 13),
                ([3, 5, 12, 70], 6),
                ([1, 1, 16, 48], 32),
            ] {
                check_conv_with(&mut rng, dims, co, k, s, DType::F32, algo)?;
            }
        }
    }
    Ok(())
}

#[test]
fn grouped_gemm_over_several_image_groups_matches_loops() -> Result<()> {
    // 72 x 6144 im2col values per image: the GEMM path groups at most two images, so a
    // batch of 5 runs several groups (and, with two threads, groups in parallel)
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    check_conv_with(
        &mut rng,
        [5, 8, 64, 96],
        4,
        3,
        1,
        DType::F64,
        ConvAlgo::Gemm,
    )?;
    check_conv_with(
        &mut rng,
        [5, 8, 64, 96],
        4,
        3,
        2,
        DType::F32,
        ConvAlgo::Gemm,
    )
}

#[test]
fn cyl_conv_stride2_odd_size_where_stock_backward_fails() -> Result<()> {
    // candle 0.11.1's conv2d backward: "shape mismatch in add, lhs: [1, 2, 7, 8], rhs: [1, 2, 7, 7]"
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let x = Var::from_tensor(&randn(&mut rng, &[1, 2, 7, 8], DType::F32)?)?;
    let w = randn(&mut rng, &[3, 2, 3, 3], DType::F32)?;
    let stock_bwd = x.as_tensor().conv2d(&w, 1, 2, 1, 1)?.sum_all()?.backward();
    eprintln!(
        "stock candle conv2d backward, stride 2, 7x8: {:?}",
        stock_bwd.as_ref().err().map(|e| e.to_string())
    );
    check_conv(&mut rng, [1, 2, 7, 8], 3, 3, 2, DType::F32)?;
    check_conv(&mut rng, [2, 2, 7, 8], 3, 3, 2, DType::F64)
}

#[test]
fn cyl_conv_is_equivariant_to_azimuth_roll() -> Result<()> {
    // rolling the input by `s·r` columns rolls a stride-s output by r columns
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let x = randn(&mut rng, &[2, 3, 8, 16], DType::F64)?;
    let w = randn(&mut rng, &[4, 3, 3, 3], DType::F64)?;
    let roll = |t: &Tensor, r: usize| -> Result<Tensor> {
        let w = t.dim(3)?;
        Ok(Tensor::cat(
            &[t.narrow(3, w - r, r)?, t.narrow(3, 0, w - r)?],
            3,
        )?)
    };
    let y = kernels::cyl_conv2d(&x, &w, 2, 1)?;
    let y_rolled_in = kernels::cyl_conv2d(&roll(&x, 6)?, &w, 2, 1)?;
    let r = rel_to_max(&y_rolled_in, &roll(&y, 3)?)?;
    anyhow::ensure!(r < 1e-13, "roll equivariance broken: {r:.2e}");
    Ok(())
}

#[test]
fn cyl_conv_rejects_bad_shapes() -> Result<()> {
    let x = Tensor::zeros((1, 3, 8, 8), DType::F32, &Device::Cpu)?;
    let w = Tensor::zeros((4, 2, 3, 3), DType::F32, &Device::Cpu)?;
    let e = kernels::cyl_conv2d(&x, &w, 1, 1).unwrap_err().to_string();
    anyhow::ensure!(e.contains("3 channels"), "{e}");
    let w = Tensor::zeros((4, 3, 3, 3), DType::F32, &Device::Cpu)?;
    let e = kernels::cyl_conv2d(&x, &w, 0, 1).unwrap_err().to_string();
    anyhow::ensure!(e.contains("stride"), "{e}");
    let e = kernels::cyl_conv2d(&x, &w.to_dtype(DType::F64)?, 1, 1)
        .unwrap_err()
        .to_string();
    anyhow::ensure!(e.contains("f32 and f64"), "{e}");
    let tiny = Tensor::zeros((1, 3, 1, 1), DType::F32, &Device::Cpu)?;
    let w5 = Tensor::zeros((4, 3, 5, 5), DType::F32, &Device::Cpu)?;
    let e = kernels::cyl_conv2d(&tiny, &w5, 1, 2)
        .unwrap_err()
        .to_string();
    anyhow::ensure!(e.contains("exceeds the input width"), "{e}");
    Ok(())
}

#[test]
fn tconv_matches_stock() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for dtype in [DType::F32, DType::F64] {
        let tol = if dtype == DType::F64 { 1e-12 } else { 2e-6 };
        for &(dims, co, s) in &[
            ([1, 3, 4, 5], 2, 2),
            ([3, 4, 3, 7], 5, 2),
            ([2, 2, 5, 3], 3, 3),
            ([1, 6, 1, 1], 4, 2),
        ] {
            let x = Var::from_tensor(&randn(&mut rng, &dims, dtype)?)?;
            let w = Var::from_tensor(&randn(&mut rng, &[dims[1], co, s, s], dtype)?)?;
            let y = kernels::conv_transpose_k_eq_s(x.as_tensor(), w.as_tensor())?;
            let ys = stock::conv_transpose_k_eq_s(x.as_tensor(), w.as_tensor())?;
            let g = randn(&mut rng, y.dims(), dtype)?;
            let gc = (&y * &g)?.sum_all()?.backward()?;
            let gs = (&ys * &g)?.sum_all()?.backward()?;
            let tag = format!("tconv {dims:?} co={co} s={s} {dtype:?}");
            anyhow::ensure!(rel_to_max(&y, &ys)? <= tol, "{tag} fwd");
            for (name, v) in [("dx", &x), ("dw", &w)] {
                let r = rel_to_max(
                    gc.get(v.as_tensor()).expect("custom"),
                    gs.get(v.as_tensor()).expect("stock"),
                )?;
                anyhow::ensure!(r <= tol, "{tag} {name}: {r:.2e}");
            }
        }
    }
    Ok(())
}

#[test]
fn standalone_backward_ops_match_autograd() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let dims = [4, 6, 10, 12];
    let x = Var::from_tensor(&randn(&mut rng, &dims, DType::F64)?)?;
    let w = Var::from_tensor(&randn(&mut rng, &[5, 6, 3, 3], DType::F64)?)?;
    let y = kernels::cyl_conv2d(x.as_tensor(), w.as_tensor(), 1, 1)?;
    let g = randn(&mut rng, y.dims(), DType::F64)?;
    let grads = (&y * &g)?.sum_all()?.backward()?;
    let dx = kernels::cyl_conv2d_bwd_input(&g, w.as_tensor(), &dims, 1, 1)?;
    let dw = kernels::cyl_conv2d_bwd_weight(
        x.as_tensor(),
        &g,
        &[5, 6, 3, 3],
        1,
        1,
        kernels::ConvAlgo::Auto,
    )?;
    anyhow::ensure!(rel_to_max(&dx, grads.get(x.as_tensor()).expect("dx"))? < 1e-14);
    anyhow::ensure!(rel_to_max(&dw, grads.get(w.as_tensor()).expect("dw"))? < 1e-14);
    Ok(())
}

#[test]
fn fused_block_backward_input_matches_loops() -> Result<()> {
    // dx of a block's first convolution plus that of its 1 x 1 downsample branch, as the
    // fused training chain computes it (ConvAlgo::Direct: one direct stride-2 pass on
    // AVX-512 for 3 x 3 on an even width at any size; odd widths, k = 1 and 5 take the
    // two-pass fallback; Auto picks by size; Gemm never fuses), against the
    // sum of the direct loops. Batch 1, odd heights, a one-row image, channel counts that
    // are not multiples of the 6-channel tile, widths beyond one 64-output tile.
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for &(dims, co, cd, k) in &[
        ([1, 3, 7, 8], 5, 4, 3),
        ([2, 4, 9, 12], 7, 13, 3),
        ([1, 2, 1, 6], 3, 2, 3),
        ([3, 5, 12, 70], 6, 8, 3),
        ([1, 1, 16, 48], 32, 32, 3),
        ([2, 3, 8, 7], 4, 5, 3),
        ([1, 3, 9, 10], 4, 3, 5),
        ([2, 3, 6, 8], 4, 3, 1),
    ] {
        let w = randn(&mut rng, &[co, dims[1], k, k], DType::F32)?;
        let wd = randn(&mut rng, &[cd, dims[1], 1, 1], DType::F32)?;
        let main = Naive {
            dims,
            co,
            k,
            s: 2,
            p: k / 2,
        };
        let dsn = Naive {
            dims,
            co: cd,
            k: 1,
            s: 2,
            p: 0,
        };
        let (ho, wo) = main.out_hw();
        anyhow::ensure!(dsn.out_hw() == (ho, wo), "test shapes must share the grid");
        let g = randn(&mut rng, &[dims[0], co, ho, wo], DType::F32)?;
        let gd = randn(&mut rng, &[dims[0], cd, ho, wo], DType::F32)?;
        let (wv, wdv, gv, gdv) = (vec4(&w)?, vec4(&wd)?, vec4(&g)?, vec4(&gd)?);
        let mut want = vec![0.0; dims.iter().product()];
        main.taps(|xi, wi, yi| want[xi] += gv[yi] * wv[wi]);
        dsn.taps(|xi, wi, yi| want[xi] += gdv[yi] * wdv[wi]);
        let want = Tensor::from_vec(want, &dims[..], &Device::Cpu)?;
        for algo in [ConvAlgo::Direct, ConvAlgo::Auto, ConvAlgo::Gemm] {
            let got = kernels::cyl_conv2d_bwd_input_pair(&g, &w, &gd, &wd, &dims, 2, algo)?;
            let r = rel_to_max(&got, &want)?;
            anyhow::ensure!(
                r <= 2e-6,
                "pair {dims:?} co={co} cd={cd} k={k} {algo:?}: {r:.2e}"
            );
        }
    }
    Ok(())
}

#[test]
fn gem_pool_matches_candle_ops_forward_and_backward() -> Result<()> {
    // the fused GeM node against candle's maximum / pow / mean graph: descriptors and the
    // gradients of x (half the values below eps, which get none) and of the exponent
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 1e-5)] {
        for &(dims, p0) in &[([1usize, 3usize, 1usize, 5usize], 3.0), ([2, 4, 3, 7], 2.4)] {
            let x = Var::from_tensor(&randn(&mut rng, &dims, dtype)?)?;
            let p = Var::from_tensor(&Tensor::new(&[p0], &Device::Cpu)?.to_dtype(dtype)?)?;
            let eps = 1e-6;
            let y = kernels::gem_pool(x.as_tensor(), p.as_tensor(), eps)?;
            let pr = p.as_tensor().reshape((1, 1, 1, 1))?;
            let ys = x
                .as_tensor()
                .maximum(eps)?
                .broadcast_pow(&pr)?
                .mean((2, 3))?
                .broadcast_pow(&p.as_tensor().reshape((1, 1))?.recip()?)?;
            let g = randn(&mut rng, y.dims(), dtype)?;
            let ga = (&y * &g)?.sum_all()?.backward()?;
            let gs = (&ys * &g)?.sum_all()?.backward()?;
            let tag = format!("gem {dims:?} p={p0} {dtype:?}");
            anyhow::ensure!(rel_to_max(&y, &ys)? <= tol, "{tag}: forward");
            for (name, v) in [("dx", x.as_tensor()), ("dp", p.as_tensor())] {
                let r = rel_to_max(
                    ga.get(v).expect("fused gradient"),
                    gs.get(v).expect("graph gradient"),
                )?;
                anyhow::ensure!(r <= tol, "{tag}: {name} {r:.2e}");
            }
        }
    }
    Ok(())
}

#[test]
fn add_bias_add_matches_candle_ops_forward_and_backward() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    for dims in [[1usize, 3usize, 1usize, 5usize], [2, 4, 3, 7]] {
        let a = Var::from_tensor(&randn(&mut rng, &dims, DType::F64)?)?;
        let b = Var::from_tensor(&randn(&mut rng, &dims, DType::F64)?)?;
        let bias = Var::from_tensor(&randn(&mut rng, &[dims[1]], DType::F64)?)?;
        let y = kernels::add_bias_add(a.as_tensor(), bias.as_tensor(), b.as_tensor())?;
        let ys = (a
            .as_tensor()
            .broadcast_add(&bias.as_tensor().reshape((1, (), 1, 1))?)?
            + b.as_tensor())?;
        anyhow::ensure!(
            rel_to_max(&y, &ys)? <= 1e-15,
            "add-bias-add {dims:?}: forward"
        );
        let g = randn(&mut rng, &dims, DType::F64)?;
        let ga = (&y * &g)?.sum_all()?.backward()?;
        let gs = (&ys * &g)?.sum_all()?.backward()?;
        for (name, v) in [("a", &a), ("bias", &bias), ("b", &b)] {
            let r = rel_to_max(
                ga.get(v.as_tensor()).expect("fused gradient"),
                gs.get(v.as_tensor()).expect("graph gradient"),
            )?;
            anyhow::ensure!(r <= 1e-14, "add-bias-add {dims:?}: d{name} {r:.2e}");
        }
    }
    Ok(())
}

/// Batch norm (+ ReLU) with stock candle ops, PyTorch semantics.
fn bn_stock(
    x: &Tensor,
    g: &Tensor,
    b: &Tensor,
    rm: &Tensor,
    rv: &Tensor,
    train: bool,
    relu: bool,
) -> Result<Tensor> {
    let pc = |t: &Tensor| t.reshape((1, (), 1, 1));
    let (mean, var) = if train {
        let mean = x.mean_keepdim((0, 2, 3))?;
        let var = x.broadcast_sub(&mean)?.sqr()?.mean_keepdim((0, 2, 3))?;
        (mean, var)
    } else {
        (pc(rm)?, pc(rv)?)
    };
    let y = x
        .broadcast_sub(&mean)?
        .broadcast_div(&(var + 1e-5)?.sqrt()?)?
        .broadcast_mul(&pc(g)?)?
        .broadcast_add(&pc(b)?)?;
    Ok(if relu { y.relu()? } else { y })
}

#[test]
fn batch_norm_matches_stock_forward_and_backward() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for dtype in [DType::F32, DType::F64] {
        let tol = if dtype == DType::F64 { 1e-12 } else { 1e-5 };
        for &dims in &[[1usize, 3, 5, 7], [4, 6, 3, 4], [2, 2, 8, 9]] {
            for (train, relu) in [(true, true), (true, false), (false, true), (false, false)] {
                let c = dims[1];
                let x = Var::from_tensor(&randn(&mut rng, &dims, dtype)?.affine(2.0, 0.5)?)?;
                let g = Var::from_tensor(&(randn(&mut rng, &[c], dtype)? + 1.5)?)?;
                let b = Var::from_tensor(&randn(&mut rng, &[c], dtype)?)?;
                let rm = randn(&mut rng, &[c], dtype)?;
                let rv = (randn(&mut rng, &[c], dtype)? + 1.5)?;
                let y = if train {
                    let (y, mean, var) = kernels::batch_norm_train(
                        x.as_tensor(),
                        g.as_tensor(),
                        b.as_tensor(),
                        1e-5,
                        relu,
                    )?;
                    let want_mean = x.as_tensor().mean((0, 2, 3))?;
                    let want_var = x
                        .as_tensor()
                        .broadcast_sub(&want_mean.reshape((1, c, 1, 1))?)?
                        .sqr()?
                        .mean((0, 2, 3))?;
                    anyhow::ensure!(
                        rel_to_max(&mean, &want_mean)? <= tol
                            && rel_to_max(&var, &want_var)? <= tol,
                        "stats"
                    );
                    y
                } else {
                    kernels::batch_norm_eval(
                        x.as_tensor(),
                        g.as_tensor(),
                        b.as_tensor(),
                        &rm,
                        &rv,
                        1e-5,
                        relu,
                    )?
                };
                let ys = bn_stock(
                    x.as_tensor(),
                    g.as_tensor(),
                    b.as_tensor(),
                    &rm,
                    &rv,
                    train,
                    relu,
                )?;
                let tag = format!("bn {dims:?} train={train} relu={relu} {dtype:?}");
                anyhow::ensure!(
                    rel_to_max(&y, &ys)? <= tol,
                    "{tag} fwd {:.2e}",
                    rel_to_max(&y, &ys)?
                );
                let up = randn(&mut rng, &dims, dtype)?;
                let gc = (&y * &up)?.sum_all()?.backward()?;
                let gs = (&ys * &up)?.sum_all()?.backward()?;
                for (name, v) in [("dx", &x), ("dgamma", &g), ("dbeta", &b)] {
                    let r = rel_to_max(
                        gc.get(v.as_tensor()).expect("custom"),
                        gs.get(v.as_tensor()).expect("stock"),
                    )?;
                    anyhow::ensure!(r <= tol, "{tag} {name}: {r:.2e}");
                }
            }
        }
    }
    Ok(())
}

#[test]
fn add_relu_matches_stock() -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    for dtype in [DType::F32, DType::F64] {
        let a = Var::from_tensor(&randn(&mut rng, &[3, 4, 33, 65], dtype)?)?;
        let b = Var::from_tensor(&randn(&mut rng, &[3, 4, 33, 65], dtype)?)?;
        let up = randn(&mut rng, &[3, 4, 33, 65], dtype)?;
        let y = kernels::add_relu_fused(a.as_tensor(), b.as_tensor())?;
        let ys = (a.as_tensor() + b.as_tensor())?.relu()?;
        anyhow::ensure!(rel_to_max(&y, &ys)? == 0.0, "fwd");
        let gc = (&y * &up)?.sum_all()?.backward()?;
        let gs = (&ys * &up)?.sum_all()?.backward()?;
        for v in [&a, &b] {
            anyhow::ensure!(
                rel_to_max(
                    gc.get(v.as_tensor()).expect("c"),
                    gs.get(v.as_tensor()).expect("s")
                )? == 0.0,
                "bwd"
            );
        }
    }
    Ok(())
}
