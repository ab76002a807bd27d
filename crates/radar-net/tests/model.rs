//! Network construction, variants, input checks and weight-file errors (no fixtures needed,
//! except where stated).

mod common;

use anyhow::Result;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use radarloc_fixtures::seeded;
use radarloc_radar_net::weights::load_radarloc;
use radarloc_radar_net::{
    ConvKernels, Eca, RadarLoc, RadarLocConfig, RadarLocVariant, RadarNetError,
};
use std::collections::HashMap;

/// A fresh network with its layers' own initialisers drawn from a seeded RNG.
fn fresh(cfg: &RadarLocConfig, dtype: DType, seed: u64) -> Result<(RadarLoc, VarMap)> {
    let vm = VarMap::new();
    let net = RadarLoc::new(cfg, seeded::var_builder(&vm, seed, dtype, &Device::Cpu))?;
    Ok((net, vm))
}

/// `shape` values ~ N(0, 1) from a ChaCha8 RNG seeded with `seed`.
fn randn(seed: u64, shape: impl Into<candle_core::Shape>, dtype: DType) -> Result<Tensor> {
    Ok(seeded::normal(
        &mut seeded::rng(seed),
        shape,
        0.0,
        1.0,
        dtype,
    )?)
}

#[test]
fn published_variant_has_the_pytorch_parameter_count_and_keys() -> Result<()> {
    let (_, vm) = fresh(&RadarLocConfig::default(), DType::F32, 1)?;
    let data = vm.data().lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    let params: usize = data
        .iter()
        .filter(|(k, _)| !radarloc_radar_net::is_buffer(k))
        .map(|(_, v)| v.as_tensor().elem_count())
        .sum();
    // fixture README: 1588129 parameters (plus the BatchNorm buffers)
    assert_eq!(params, 1_588_129);
    for key in [
        "fe_net.conv0.1.weight",
        "fe_net.blocks.4.0.downsample.1.running_var",
        "fe_net.tconv.4.bias",
        "pooling.p",
    ] {
        assert!(data.contains_key(key), "{key} missing");
    }
    // 83 state-dict keys less the 13 num_batches_tracked counters
    assert_eq!(data.len(), 70);
    Ok(())
}

#[test]
fn paper_variant_adds_eca_after_each_block() -> Result<()> {
    let cfg = RadarLocConfig {
        variant: RadarLocVariant::Paper,
        ..RadarLocConfig::default()
    };
    let (net, vm) = fresh(&cfg, DType::F32, 2)?;
    let data = vm.data().lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    for (level, k) in [(1, 3), (2, 3), (3, 5), (4, 5)] {
        let t = data
            .get(&format!("fe_net.blocks.{level}.0.eca.conv.weight"))
            .expect("eca weight");
        assert_eq!(t.as_tensor().dims(), [1, 1, k], "level {level}");
    }
    drop(data);
    let x = randn(3, (2, 1, 64, 96), DType::F32)?;
    assert_eq!(net.forward_t(&x, true)?.dims(), [2, 256]);
    assert_eq!(net.forward_t(&x, false)?.dims(), [2, 256]);
    Ok(())
}

#[test]
fn eca_matches_a_direct_computation() -> Result<()> {
    let c = 8;
    let k = Eca::kernel_size(c); // log2(8) = 3 -> (3 + 1) / 2 = 2 -> odd: 3
    assert_eq!(k, 3);
    let w = [0.5f64, -1.0, 2.0];
    let mut map = HashMap::new();
    map.insert(
        "conv.weight".to_string(),
        Tensor::new(&w[..], &Device::Cpu)?.reshape((1, 1, 3))?,
    );
    let eca = Eca::new(c, &VarBuilder::from_tensors(map, DType::F64, &Device::Cpu))?;
    let x = randn(4, (2, c, 3, 4), DType::F64)?;
    let y = eca.forward(&x)?;
    let mean = x.mean((2, 3))?.to_vec2::<f64>()?;
    let xv = x.flatten_all()?.to_vec1::<f64>()?;
    let yv = y.flatten_all()?.to_vec1::<f64>()?;
    for (b, mean_b) in mean.iter().enumerate() {
        for ch in 0..c {
            let at = |i: isize| {
                if i < 0 || i >= c as isize {
                    0.0
                } else {
                    mean_b[i as usize]
                }
            };
            let z: f64 = (0..3)
                .map(|t| w[t] * at(ch as isize + t as isize - 1))
                .sum();
            let a = 1.0 / (1.0 + (-z).exp());
            for p in 0..12 {
                let i = (b * c + ch) * 12 + p;
                assert!((yv[i] - xv[i] * a).abs() < 1e-12);
            }
        }
    }
    Ok(())
}

#[test]
fn custom_and_stock_networks_agree_in_f64_including_gradients() -> Result<()> {
    // one set of weights, two kernel choices
    let (a, vm) = fresh(&RadarLocConfig::default(), DType::F64, 5)?;
    let tensors: HashMap<String, Tensor> = vm
        .data()
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let stock_cfg = RadarLocConfig {
        kernels: ConvKernels::Stock,
        ..RadarLocConfig::default()
    };
    let b = RadarLoc::new(
        &stock_cfg,
        VarBuilder::from_tensors(tensors, DType::F64, &Device::Cpu),
    )?;
    let x = randn(6, (3, 1, 64, 64), DType::F64)?;
    let da = a.forward_t(&x, false)?;
    let db = b.forward_t(&x, false)?;
    assert!(common::rel_to_max(&da, &db)? < 1e-12);
    let ga = a.forward_t(&x, true)?.sqr()?.sum_all()?.backward()?;
    let gb = b.forward_t(&x, true)?.sqr()?.sum_all()?.backward()?;
    let data = vm.data().lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    let mut checked = 0;
    for (k, v) in data
        .iter()
        .filter(|(k, _)| !radarloc_radar_net::is_buffer(k))
    {
        let (Some(x), Some(y)) = (ga.get(v.as_tensor()), gb.get(v.as_tensor())) else {
            anyhow::bail!("no gradient for {k}")
        };
        let r = common::rel_to_max(x, y)?;
        assert!(r < 1e-10, "{k}: {r:.2e}");
        checked += 1;
    }
    // 18 conv / tconv / GeM tensors + 13 BatchNorm weight and bias pairs
    assert_eq!(checked, 44);
    Ok(())
}

#[test]
fn bad_inputs_are_typed_errors() -> Result<()> {
    let (net, _vm) = fresh(&RadarLocConfig::default(), DType::F32, 7)?;
    let dev = &Device::Cpu;
    let cases = [
        (Tensor::zeros((2, 128, 384), DType::F32, dev)?, "4-D"),
        (
            Tensor::zeros((2, 3, 128, 384), DType::F32, dev)?,
            "1 channel",
        ),
        (
            Tensor::zeros((2, 1, 100, 384), DType::F32, dev)?,
            "multiples of 32",
        ),
        (Tensor::zeros((2, 1, 128, 384), DType::F64, dev)?, "dtype"),
        (
            Tensor::zeros((0, 1, 128, 384), DType::F32, dev)?,
            "empty batch",
        ),
    ];
    for (x, want) in cases {
        match net.forward_t(&x, false) {
            Err(e @ RadarNetError::Input { .. }) => assert!(e.to_string().contains(want), "{e}"),
            other => anyhow::bail!("{:?}: expected an input error, got {other:?}", x.dims()),
        }
    }
    let bad = RadarLocConfig {
        conv0_kernel: 4,
        ..RadarLocConfig::default()
    };
    assert!(matches!(
        fresh(&bad, DType::F32, 8)
            .map(|_| ())
            .unwrap_err()
            .downcast::<RadarNetError>()?,
        RadarNetError::Config {
            field: "conv0_kernel",
            ..
        }
    ));
    Ok(())
}

#[test]
fn config_parses_partial_toml_and_rejects_unknown_fields() -> Result<()> {
    let cfg: RadarLocConfig = toml::from_str("variant = \"paper\"\nkernels = \"stock\"")?;
    assert_eq!(cfg.variant, RadarLocVariant::Paper);
    assert_eq!(cfg.kernels, ConvKernels::Stock);
    assert_eq!(cfg.planes, [32, 64, 128, 256]);
    assert!(toml::from_str::<RadarLocConfig>("planez = [1, 2, 3, 4]").is_err());
    Ok(())
}

#[test]
fn weight_file_errors_name_the_file() -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let cfg = RadarLocConfig::default();
    let missing = tmp.path().join("nope.pth");
    let e = load_radarloc(&missing, &cfg, DType::F32, &Device::Cpu).unwrap_err();
    assert!(
        matches!(e, RadarNetError::WeightsFile { .. }) && e.to_string().contains("nope.pth"),
        "{e}"
    );
    let txt = tmp.path().join("w.txt");
    std::fs::write(&txt, "x")?;
    let e = load_radarloc(&txt, &cfg, DType::F32, &Device::Cpu).unwrap_err();
    assert!(matches!(e, RadarNetError::WeightsExtension { .. }), "{e}");
    let trunc = tmp.path().join("w.safetensors");
    std::fs::write(&trunc, [1u8, 2, 3])?;
    let e = load_radarloc(&trunc, &cfg, DType::F32, &Device::Cpu).unwrap_err();
    assert!(e.to_string().contains("w.safetensors"), "{e}");
    // a valid file that lacks parameters
    let partial = tmp.path().join("partial.safetensors");
    let t = Tensor::zeros((32, 1, 5, 5), DType::F32, &Device::Cpu)?;
    t.save_safetensors("fe_net.conv0.1.weight", &partial)?;
    let e = load_radarloc(&partial, &cfg, DType::F32, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("partial.safetensors") && e.contains("fe_net.bn0.weight"),
        "{e}"
    );
    // the paper variant does not load published weights (no ECA) — fixture needed
    if let Some(dir) = radarloc_fixtures::require("torch") {
        let paper = RadarLocConfig {
            variant: RadarLocVariant::Paper,
            ..cfg
        };
        let e = load_radarloc(
            &dir.join("radarloc_random.pth"),
            &paper,
            DType::F32,
            &Device::Cpu,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("eca.conv.weight"), "{e}");
    }
    Ok(())
}

#[test]
fn inference_path_matches_the_autograd_graph_in_eval_mode() -> Result<()> {
    for (dtype, tol) in [(DType::F32, 2e-6), (DType::F64, 1e-12)] {
        let (net, _vm) = fresh(&RadarLocConfig::default(), dtype, 9)?;
        // non-trivial running statistics and BN affine parameters
        let xt = randn(10, (4, 1, 64, 96), dtype)?;
        for _ in 0..3 {
            net.forward_t(&xt, true)?;
        }
        for b in [1usize, 3] {
            let x = (randn(11 + b as u64, (b, 1, 64, 96), dtype)? * 2.0)?;
            let fast = net.forward_inference(&x)?;
            let graph = net.forward_graph_t(&x, false)?;
            assert_eq!(fast.dims(), [b, 256]);
            let r = common::rel_to_max(&fast, &graph)?;
            assert!(r < tol, "{dtype:?} batch {b}: {r:.2e}");
            // forward_t(eval) takes the inference path
            let via = net.forward_t(&x, false)?;
            assert!(common::rel_to_max(&via, &fast)? == 0.0);
        }
    }
    // the paper variant (ECA) and stock kernels are not covered by it: a typed error
    let (paper, _vm) = fresh(
        &RadarLocConfig {
            variant: radarloc_radar_net::RadarLocVariant::Paper,
            ..RadarLocConfig::default()
        },
        DType::F32,
        15,
    )?;
    let x = randn(16, (1, 1, 64, 64), DType::F32)?;
    assert!(paper.forward_inference(&x).is_err());
    assert_eq!(paper.forward_t(&x, false)?.dims(), [1, 256]);
    Ok(())
}

/// The unit roundoff of f32.
const F32_ROUNDOFF: f64 = f32::EPSILON as f64 / 2.0;

/// Every output of one train-mode step, by name: the descriptors, the input's and every
/// parameter's gradient of a loss that mixes the batch's descriptors, and the updated
/// running statistics.
fn train_step_outputs(
    weights: &HashMap<String, Tensor>,
    x: &Tensor,
    dtype: DType,
    fused: bool,
) -> Result<Vec<(String, Tensor)>> {
    // fresh variables: one network's running-statistics update never reaches another's
    let vars: HashMap<String, candle_core::Var> = weights
        .iter()
        .map(|(k, t)| {
            Ok((
                k.clone(),
                candle_core::Var::from_tensor(&t.to_dtype(dtype)?.copy()?)?,
            ))
        })
        .collect::<Result<_>>()?;
    let net = RadarLoc::new(
        &RadarLocConfig::default(),
        VarBuilder::from_tensors(
            vars.iter()
                .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
                .collect(),
            dtype,
            &Device::Cpu,
        ),
    )?;
    let x = candle_core::Var::from_tensor(&x.to_dtype(dtype)?)?;
    let d = if fused {
        net.forward_t(x.as_tensor(), true)?
    } else {
        net.forward_graph_t(x.as_tensor(), true)?
    };
    let wts = Tensor::arange(1u32, (d.elem_count() + 1) as u32, &Device::Cpu)?
        .to_dtype(dtype)?
        .reshape(d.dims())?
        .sin()?;
    let grads = ((&d * wts)?.sum_all()? + d.sqr()?.sum_all()?)?.backward()?;
    let grad = |what: &str, t: &Tensor| -> Result<Tensor> {
        grads
            .get(t)
            .cloned()
            .ok_or_else(|| anyhow::anyhow!("no gradient for {what}"))
    };
    let mut out = vec![
        ("descriptors".to_string(), d.clone()),
        (
            "input gradient".to_string(),
            grad("the input", x.as_tensor())?,
        ),
    ];
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    for k in names {
        let v = vars[k].as_tensor();
        if !radarloc_radar_net::is_buffer(k) {
            out.push((format!("grad {k}"), grad(k, v)?));
        } else if !k.ends_with("num_batches_tracked") {
            out.push((k.clone(), v.clone()));
        }
    }
    Ok(out)
}

#[test]
fn fused_training_path_matches_the_per_layer_graph() -> Result<()> {
    // forward_t(train) runs the trunk as two fused nodes; forward_graph_t(train) one op per
    // layer. Same weights: descriptors, every gradient (incl. the input's) and the running
    // statistics must agree. Batch 1 and 3, a non-square image; f32-representable weights
    // and inputs, so that f32 and f64 runs differ only in their arithmetic.
    //
    // f64: the two paths agree to 1e-10. f32 is compared with the f64 result, within
    // 64 · κ · u (u the f32 roundoff), κ the case's condition number measured in f64: the
    // largest relative change of any output per relative change of the input, over four
    // perturbations of relative size 1e-6 (about the reach of f32 rounding in the deep
    // layers). The network is piecewise linear (ReLU): where a unit's pre-activation lies
    // within f32 rounding of 0, the two f32 paths can disagree on its sign and the gradients
    // jump by several per cent although both are correct. Such a jump within the
    // perturbations' reach shows as κ ≫ 100, and the case is refused rather than compared
    // with a wider tolerance.
    for (b, h, w) in [(1usize, 64usize, 96usize), (3, 32, 64)] {
        let seed = 0;
        let tag = format!("batch {b} {h}x{w}");
        let vm = VarMap::new();
        RadarLoc::new(
            &RadarLocConfig::default(),
            seeded::var_builder(&vm, seed, DType::F32, &Device::Cpu),
        )?;
        let mut names: Vec<String> = vm
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned"))?
            .keys()
            .cloned()
            .collect();
        names.sort();
        let mut rng = seeded::rng(seed + 100);
        let mut weights = HashMap::new();
        for k in names {
            let v = vm.data().lock().map_err(|_| anyhow::anyhow!("poisoned"))?[&k]
                .as_tensor()
                .copy()?;
            // non-trivial BN affine parameters
            let v = if (k.contains("bn") || k.contains("downsample.1"))
                && !radarloc_radar_net::is_buffer(&k)
            {
                (seeded::normal(&mut rng, v.dims(), 0.0, 0.3, DType::F32)? + v)?
            } else {
                v
            };
            weights.insert(k, v);
        }
        let x = seeded::normal(&mut rng, (b, 1, h, w), 0.0, 1.0, DType::F32)?;

        let reference = train_step_outputs(&weights, &x, DType::F64, false)?;
        let fused = train_step_outputs(&weights, &x, DType::F64, true)?;
        assert_eq!(reference.len(), 2 + 44 + 26, "{tag}");
        for ((name, r), (_, f)) in reference.iter().zip(&fused) {
            let e = common::rel_to_max(f, r)?;
            assert!(e < 1e-10, "{tag} F64 {name}: {e:.2e}");
        }

        let eps = 1e-6;
        let mut kappa = 1f64;
        for (k, sign) in [(0u64, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)] {
            let n = seeded::normal(
                &mut seeded::rng(seed + 200 + k),
                x.dims(),
                0.0,
                1.0,
                DType::F64,
            )?;
            let x64 = x.to_dtype(DType::F64)?;
            let moved = (&x64 + (x64.abs()? * n)?.affine(sign * eps, 0.0)?)?;
            for ((name, r), (_, p)) in
                reference
                    .iter()
                    .zip(&train_step_outputs(&weights, &moved, DType::F64, false)?)
            {
                let k = common::rel_to_max(p, r)? / eps;
                assert!(
                    k <= 100.0,
                    "{tag}: {name} changes by {k:.1e} × a relative input change of {eps:e}: \
                     a ReLU at its kink, too ill-conditioned to compare f32 with (another seed)"
                );
                kappa = kappa.max(k);
            }
        }
        let tol = 64.0 * kappa * F32_ROUNDOFF;
        eprintln!("{tag}: κ {kappa:.1}, f32 tolerance {tol:.1e}");
        for fused in [true, false] {
            let path = if fused { "fused" } else { "per-layer" };
            let got = train_step_outputs(&weights, &x, DType::F32, fused)?;
            for ((name, r), (_, g)) in reference.iter().zip(&got) {
                let e = common::rel_to_max(g, r)?;
                assert!(
                    e <= tol,
                    "{tag} F32 {path} {name}: {e:.2e} from f64 > {tol:.1e} (κ {kappa:.1})"
                );
            }
        }
    }
    Ok(())
}
