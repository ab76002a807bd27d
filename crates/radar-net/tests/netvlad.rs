//! NetVLAD and the VGG-16/NetVLAD baseline: forward against direct loops, gradients
//! against central finite differences (f64), max pooling on odd sizes, trunk shapes, roll
//! equivariance of the cylindrical trunk, custom kernels against stock candle ops.

use std::collections::HashMap;

use anyhow::Result;
use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use radarloc_radar_net::vgg::{max_pool2x2, VGG16_CONVS};
use radarloc_radar_net::{ConvKernels, NetVlad, RadarNetError, Vgg16NetVlad, Vgg16NetVladConfig};

fn randn(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f64> {
    (0..n)
        .map(|_| rng.random_range(-1.0..1.0) * scale)
        .collect()
}

fn t(v: Vec<f64>, shape: &[usize]) -> Tensor {
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// NetVLAD written as loops, straight from the definition.
fn netvlad_loops(
    x: &[f64],
    (b, d, n): (usize, usize, usize),
    c: &[f64],
    w: &[f64],
    bias: &[f64],
    k: usize,
    normalize_input: bool,
) -> Vec<f64> {
    let mut out = vec![0.0; b * k * d];
    for bi in 0..b {
        // local descriptors x_n (D values each)
        let mut xs = vec![vec![0.0; d]; n];
        for (ni, xn) in xs.iter_mut().enumerate() {
            for (di, v) in xn.iter_mut().enumerate() {
                *v = x[bi * d * n + di * n + ni];
            }
            if normalize_input {
                let norm = xn.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
                xn.iter_mut().for_each(|v| *v /= norm);
            }
        }
        let mut vlad = vec![0.0; k * d];
        for xn in &xs {
            let logits: Vec<f64> = (0..k)
                .map(|ki| bias[ki] + (0..d).map(|di| w[ki * d + di] * xn[di]).sum::<f64>())
                .collect();
            let m = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
            let s: f64 = e.iter().sum();
            for ki in 0..k {
                let a = e[ki] / s;
                for di in 0..d {
                    vlad[ki * d + di] += a * (xn[di] - c[ki * d + di]);
                }
            }
        }
        for ki in 0..k {
            let row = &mut vlad[ki * d..(ki + 1) * d];
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
            row.iter_mut().for_each(|v| *v /= norm);
        }
        let norm = vlad.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
        for (o, v) in out[bi * k * d..(bi + 1) * k * d].iter_mut().zip(&vlad) {
            *o = v / norm;
        }
    }
    out
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

struct VladCase {
    x: Vec<f64>,
    c: Vec<f64>,
    w: Vec<f64>,
    bias: Vec<f64>,
}

const B: usize = 2;
const K: usize = 3;
const DIM: usize = 5;
const H: usize = 2;
const W: usize = 3;

fn vlad_case(seed: u64) -> VladCase {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    VladCase {
        x: randn(&mut rng, B * DIM * H * W, 1.0),
        c: randn(&mut rng, K * DIM, 0.5),
        w: randn(&mut rng, K * DIM, 1.0),
        bias: randn(&mut rng, K, 0.5),
    }
}

fn vlad_from(case: &VladCase, normalize_input: bool) -> Result<NetVlad> {
    let mut m = HashMap::new();
    m.insert("centroids".to_string(), t(case.c.clone(), &[K, DIM]));
    m.insert("conv.weight".to_string(), t(case.w.clone(), &[K, DIM]));
    m.insert("conv.bias".to_string(), t(case.bias.clone(), &[K]));
    let vb = VarBuilder::from_tensors(m, DType::F64, &Device::Cpu);
    Ok(NetVlad::new(K, DIM, normalize_input, &vb)?)
}

#[test]
fn netvlad_forward_matches_direct_loops() -> Result<()> {
    for (seed, normalize_input) in [(1, true), (2, false)] {
        let case = vlad_case(seed);
        let nv = vlad_from(&case, normalize_input)?;
        let got = nv
            .forward(&t(case.x.clone(), &[B, DIM, H, W]))?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let want = netvlad_loops(
            &case.x,
            (B, DIM, H * W),
            &case.c,
            &case.w,
            &case.bias,
            K,
            normalize_input,
        );
        let diff = max_abs_diff(&got, &want);
        assert!(diff < 1e-12, "normalize_input {normalize_input}: {diff}");
        // Every output row is a unit vector of K · D values.
        assert_eq!(nv.output_dim(), K * DIM);
        for row in got.chunks(K * DIM) {
            let n: f64 = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!((n - 1.0).abs() < 1e-12, "{n}");
        }
    }
    Ok(())
}

/// Central differences of `f` at `x0` along every coordinate.
fn numeric_grad(x0: &[f64], mut f: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
    let h = 1e-6;
    let mut x = x0.to_vec();
    (0..x0.len())
        .map(|i| {
            x[i] = x0[i] + h;
            let up = f(&x);
            x[i] = x0[i] - h;
            let down = f(&x);
            x[i] = x0[i];
            (up - down) / (2.0 * h)
        })
        .collect()
}

fn rel_err(got: &[f64], want: &[f64]) -> f64 {
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-12);
    max_abs_diff(got, want) / scale
}

#[test]
fn netvlad_gradient_matches_finite_differences() -> Result<()> {
    let case = vlad_case(3);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let r = randn(&mut rng, B * K * DIM, 1.0);
    let probe = t(r.clone(), &[B, K * DIM]);
    // Loss = Σ r ⊙ NetVLAD(x), differentiated w.r.t. the input and every parameter.
    let x = Var::from_tensor(&t(case.x.clone(), &[B, DIM, H, W]))?;
    let c = Var::from_tensor(&t(case.c.clone(), &[K, DIM]))?;
    let w = Var::from_tensor(&t(case.w.clone(), &[K, DIM]))?;
    let bias = Var::from_tensor(&t(case.bias.clone(), &[K]))?;
    let mut m = HashMap::new();
    m.insert("centroids".to_string(), c.as_tensor().clone());
    m.insert("conv.weight".to_string(), w.as_tensor().clone());
    m.insert("conv.bias".to_string(), bias.as_tensor().clone());
    let nv = NetVlad::new(
        K,
        DIM,
        true,
        &VarBuilder::from_tensors(m, DType::F64, &Device::Cpu),
    )?;
    let loss = (nv.forward(x.as_tensor())? * &probe)?.sum_all()?;
    let grads = loss.backward()?;
    let analytic = |v: &Var| -> Result<Vec<f64>> {
        Ok(grads
            .get(v.as_tensor())
            .ok_or_else(|| anyhow::anyhow!("no gradient"))?
            .flatten_all()?
            .to_vec1::<f64>()?)
    };
    let loss_of = |case: &VladCase| -> f64 {
        let out = netvlad_loops(
            &case.x,
            (B, DIM, H * W),
            &case.c,
            &case.w,
            &case.bias,
            K,
            true,
        );
        out.iter().zip(&r).map(|(a, b)| a * b).sum()
    };
    type Field = fn(&mut VladCase) -> &mut Vec<f64>;
    let fields: [(&str, &Var, Field); 4] = [
        ("input", &x, |c| &mut c.x),
        ("centroids", &c, |c| &mut c.c),
        ("assignment weight", &w, |c| &mut c.w),
        ("assignment bias", &bias, |c| &mut c.bias),
    ];
    for (name, var, field) in fields {
        let mut probe_case = vlad_case(3);
        let x0 = field(&mut probe_case).clone();
        let numeric = numeric_grad(&x0, |v| {
            *field(&mut probe_case) = v.to_vec();
            loss_of(&probe_case)
        });
        let got = analytic(var)?;
        let e = rel_err(&got, &numeric);
        assert!(e < 1e-6, "{name}: relative error {e}");
        assert!(numeric.iter().any(|v| v.abs() > 1e-3), "{name}: flat loss");
    }
    Ok(())
}

#[test]
fn max_pool_matches_loops_on_odd_sizes_and_its_gradient_finite_differences() -> Result<()> {
    let (b, c, h, w) = (2, 3, 5, 7);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let xv = randn(&mut rng, b * c * h * w, 1.0);
    let x = Var::from_tensor(&t(xv.clone(), &[b, c, h, w]))?;
    let y = max_pool2x2(x.as_tensor())?;
    assert_eq!(y.dims(), &[b, c, 2, 3]);
    let pool_loops = |xv: &[f64]| -> Vec<f64> {
        let mut out = Vec::new();
        for p in 0..b * c {
            for i in 0..h / 2 {
                for j in 0..w / 2 {
                    let at = |di: usize, dj: usize| xv[p * h * w + (2 * i + di) * w + 2 * j + dj];
                    out.push(at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1)));
                }
            }
        }
        out
    };
    assert_eq!(y.flatten_all()?.to_vec1::<f64>()?, pool_loops(&xv));
    let r = randn(&mut rng, b * c * 2 * 3, 1.0);
    let loss = (y * t(r.clone(), &[b, c, 2, 3]))?.sum_all()?;
    let g = loss.backward()?;
    let got = g
        .get(x.as_tensor())
        .ok_or_else(|| anyhow::anyhow!("no gradient"))?
        .flatten_all()?
        .to_vec1::<f64>()?;
    let numeric = numeric_grad(&xv, |v| {
        pool_loops(v).iter().zip(&r).map(|(a, b)| a * b).sum()
    });
    assert!(max_abs_diff(&got, &numeric) < 1e-8);
    // Exactly one input per window receives its gradient; the dropped row / column none.
    assert_eq!(got.iter().filter(|v| **v != 0.0).count(), r.len());
    // f32 too, and a clear error for a too-small input.
    let y32 = max_pool2x2(&x.as_tensor().to_dtype(DType::F32)?)?;
    assert_eq!(y32.dims(), &[b, c, 2, 3]);
    let e = max_pool2x2(&Tensor::zeros((1, 1, 1, 4), DType::F32, &Device::Cpu)?)
        .unwrap_err()
        .to_string();
    assert!(e.contains("smaller than the 2 × 2 window"), "{e}");
    Ok(())
}

fn tiny_cfg(kernels: ConvKernels) -> Vgg16NetVladConfig {
    Vgg16NetVladConfig {
        channels: [4, 6, 6, 8, 8],
        clusters: 4,
        output_dim: 5,
        kernels,
        ..Vgg16NetVladConfig::default()
    }
}

fn seeded_net(cfg: &Vgg16NetVladConfig, dtype: DType, seed: u64) -> Result<(VarMap, Vgg16NetVlad)> {
    let vm = VarMap::new();
    let net = Vgg16NetVlad::new(cfg, VarBuilder::from_varmap(&vm, dtype, &Device::Cpu))?;
    // Deterministic values for every variable (candle's CPU RNG is not seedable).
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = vm.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let n = var.elem_count();
        let v: Vec<f64> = if name.ends_with("running_var") || name.ends_with("bn.weight") {
            (0..n).map(|_| rng.random_range(0.5..1.5)).collect()
        } else if name.starts_with("vgg") && name.ends_with("bias") {
            // Positive biases (conv without BN, BN shift) keep the ReLUs alive.
            (0..n).map(|_| rng.random_range(0.2..0.6)).collect()
        } else if let [_, ci, kh, kw] = var.dims() {
            // Kaiming-uniform convolutions: activations neither vanish nor blow up.
            randn(&mut rng, n, (6.0 / (ci * kh * kw) as f64).sqrt())
        } else {
            randn(&mut rng, n, 0.5)
        };
        var.set(&t(v, var.dims()).to_dtype(dtype)?)?;
    }
    drop(data);
    Ok((vm, net))
}

#[test]
fn vgg_shapes_on_odd_sizes_and_bad_input() -> Result<()> {
    let cfg = tiny_cfg(ConvKernels::Custom);
    let (_vm, net) = seeded_net(&cfg, DType::F32, 1)?;
    for (h, w, ho, wo) in [(37, 53, 2, 3), (16, 16, 1, 1), (64, 192, 4, 12)] {
        let x = t(
            randn(&mut ChaCha8Rng::seed_from_u64(h as u64), 2 * h * w, 1.0),
            &[2, 1, h, w],
        )
        .to_dtype(DType::F32)?;
        let stages = net.trunk().stages_t(&x, false)?;
        assert_eq!(stages.len(), VGG16_CONVS.len());
        assert_eq!(stages[0].dims(), &[2, 4, h / 2, w / 2]);
        assert_eq!(stages[4].dims(), &[2, 8, ho, wo], "{h} × {w}");
        for train in [false, true] {
            let d = net.forward_t(&x, train)?;
            assert_eq!(d.dims(), &[2, 5]);
            for n in d.sqr()?.sum(1)?.sqrt()?.to_vec1::<f32>()? {
                assert!((n - 1.0).abs() < 1e-5, "{n}");
            }
        }
    }
    for (shape, what) in [
        (vec![1, 1, 15, 64], "at least 16"),
        (vec![1, 2, 32, 32], "channel"),
        (vec![1, 32, 32], "4-D"),
    ] {
        let x = Tensor::zeros(shape.as_slice(), DType::F32, &Device::Cpu)?;
        match net.forward_t(&x, false) {
            Err(RadarNetError::Input { reason, .. }) => assert!(reason.contains(what), "{reason}"),
            other => panic!("{shape:?}: {other:?}"),
        }
    }
    let x64 = Tensor::zeros((1, 1, 32, 32), DType::F64, &Device::Cpu)?;
    assert!(matches!(
        net.forward_t(&x64, false),
        Err(RadarNetError::Input { .. })
    ));
    // The full-size trunk: 13 convolutions, ~15 GMAC per 384 × 128 image.
    let full = Vgg16NetVladConfig::default();
    assert_eq!(VGG16_CONVS.iter().sum::<usize>(), 13);
    let g = full.trunk_macs(128, 384) / 1e9;
    assert!((14.0..16.0).contains(&g), "{g} GMAC");
    Ok(())
}

#[test]
fn vgg_config_is_validated() {
    for (cfg, field) in [
        (
            Vgg16NetVladConfig {
                clusters: 0,
                ..Vgg16NetVladConfig::default()
            },
            "clusters",
        ),
        (
            Vgg16NetVladConfig {
                channels: [64, 0, 256, 512, 512],
                ..Vgg16NetVladConfig::default()
            },
            "channels",
        ),
        (
            Vgg16NetVladConfig {
                assignment_alpha: f64::NAN,
                ..Vgg16NetVladConfig::default()
            },
            "assignment_alpha",
        ),
    ] {
        match cfg.validate() {
            Err(RadarNetError::Config { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn vgg_trunk_is_roll_equivariant_for_multiples_of_its_stride() -> Result<()> {
    let cfg = tiny_cfg(ConvKernels::Custom);
    let (_vm, net) = seeded_net(&cfg, DType::F64, 2)?;
    let x = t(
        randn(&mut ChaCha8Rng::seed_from_u64(5), 32 * 64, 1.0),
        &[1, 1, 32, 64],
    );
    let roll = |t: &Tensor, s: usize| -> Result<Tensor> {
        let w = t.dim(3)?;
        Ok(Tensor::cat(
            &[t.narrow(3, w - s, s)?, t.narrow(3, 0, w - s)?],
            3,
        )?)
    };
    let f = net.trunk().stages_t(&x, false)?.pop().unwrap();
    let fr = net.trunk().stages_t(&roll(&x, 16)?, false)?.pop().unwrap();
    let diff = (fr - roll(&f, 1)?)?.abs()?.max_all()?.to_scalar::<f64>()?;
    assert!(diff < 1e-10, "{diff}");
    // NetVLAD is permutation invariant: the descriptor does not change at all.
    let d = net.forward_t(&x, false)?;
    let dr = net.forward_t(&roll(&x, 32)?, false)?;
    let diff = (d - dr)?.abs()?.max_all()?.to_scalar::<f64>()?;
    assert!(diff < 1e-10, "{diff}");
    Ok(())
}

#[test]
fn vgg_custom_kernels_match_stock_ops_and_gradient_matches_finite_differences() -> Result<()> {
    for batch_norm in [true, false] {
        let mk = |k| Vgg16NetVladConfig {
            batch_norm,
            ..tiny_cfg(k)
        };
        let (vm, net) = seeded_net(&mk(ConvKernels::Custom), DType::F64, 3)?;
        let (_vm2, stock) = seeded_net(&mk(ConvKernels::Stock), DType::F64, 3)?;
        let x0 = {
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            randn(&mut rng, 2 * 17 * 33, 1.0)
        };
        let x = t(x0.clone(), &[2, 1, 17, 33]);
        let a = net.forward_t(&x, false)?;
        let b = stock.forward_t(&x, false)?;
        let diff = (&a - &b)?.abs()?.max_all()?.to_scalar::<f64>()?;
        assert!(diff < 1e-10, "bn {batch_norm}: custom vs stock {diff}");

        // d(Σ r ⊙ desc)/d(input) and d/d(first conv weight) against central differences
        // (eval mode, so the loss is a smooth function of one image at a time).
        let r = t(
            vec![0.3, -0.7, 0.2, 0.9, -0.4, 0.1, 0.5, -0.2, 0.8, -0.6],
            &[2, 5],
        );
        let xv = Var::from_tensor(&x)?;
        let loss = (net.forward_t(xv.as_tensor(), false)? * &r)?.sum_all()?;
        let grads = loss.backward()?;
        let gx = grads
            .get(xv.as_tensor())
            .unwrap()
            .flatten_all()?
            .to_vec1::<f64>()?;
        let f = |v: &[f64]| -> f64 {
            let d = net
                .forward_t(&t(v.to_vec(), &[2, 1, 17, 33]), false)
                .unwrap();
            (d * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        };
        // A sample of input coordinates (the full gradient would take 2 · 1122 passes):
        // every 37th and the 16 with the largest analytic gradient.
        let mut idx: Vec<usize> = (0..x0.len()).step_by(37).collect();
        let mut by_size: Vec<usize> = (0..x0.len()).collect();
        by_size.sort_by(|&a, &b| gx[b].abs().total_cmp(&gx[a].abs()));
        idx.extend(&by_size[..16]);
        let h = 1e-6;
        let mut worst = 0.0f64;
        let mut scale = 0.0f64;
        for &i in &idx {
            let mut v = x0.clone();
            v[i] += h;
            let up = f(&v);
            v[i] -= 2.0 * h;
            let num = (up - f(&v)) / (2.0 * h);
            worst = worst.max((num - gx[i]).abs());
            scale = scale.max(num.abs());
        }
        assert!(scale > 1e-4, "bn {batch_norm}: flat loss {scale}");
        assert!(
            worst / scale < 1e-5,
            "bn {batch_norm}: input gradient {worst} / {scale}"
        );

        let data = vm.data().lock().unwrap();
        let wvar = data.get("vgg.stages.0.0.conv.weight").unwrap().clone();
        let cvar = data.get("netvlad.centroids").unwrap().clone();
        drop(data);
        for (name, var) in [("conv weight", wvar), ("centroids", cvar)] {
            let g = grads
                .get(var.as_tensor())
                .unwrap()
                .flatten_all()?
                .to_vec1::<f64>()?;
            let w0 = var.flatten_all()?.to_vec1::<f64>()?;
            let dims = var.dims().to_vec();
            let mut worst = 0.0f64;
            let mut scale = 0.0f64;
            for i in (0..w0.len()).step_by(3) {
                let mut v = w0.clone();
                v[i] += h;
                var.set(&t(v.clone(), &dims))?;
                let up = f(&x0);
                v[i] -= 2.0 * h;
                var.set(&t(v, &dims))?;
                let num = (up - f(&x0)) / (2.0 * h);
                worst = worst.max((num - g[i]).abs());
                scale = scale.max(num.abs());
            }
            var.set(&t(w0, &dims))?;
            assert!(
                scale > 1e-5,
                "bn {batch_norm} {name}: flat loss {scale} {worst}"
            );
            assert!(
                worst / scale < 1e-5,
                "bn {batch_norm} {name}: {worst} / {scale}"
            );
        }
    }
    Ok(())
}
