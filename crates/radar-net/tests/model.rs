//! Network construction, variants, input checks and weight-file errors (no fixtures needed,
//! except where stated).

mod common;

use anyhow::Result;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use radarloc_radar_net::weights::load_radarloc;
use radarloc_radar_net::{
    ConvKernels, Eca, RadarLoc, RadarLocConfig, RadarLocVariant, RadarNetError,
};
use std::collections::HashMap;

fn fresh(cfg: &RadarLocConfig, dtype: DType) -> Result<(RadarLoc, VarMap)> {
    let vm = VarMap::new();
    let net = RadarLoc::new(cfg, VarBuilder::from_varmap(&vm, dtype, &Device::Cpu))?;
    Ok((net, vm))
}

#[test]
fn published_variant_has_the_pytorch_parameter_count_and_keys() -> Result<()> {
    let (_, vm) = fresh(&RadarLocConfig::default(), DType::F32)?;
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
    let (net, vm) = fresh(&cfg, DType::F32)?;
    let data = vm.data().lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    for (level, k) in [(1, 3), (2, 3), (3, 5), (4, 5)] {
        let t = data
            .get(&format!("fe_net.blocks.{level}.0.eca.conv.weight"))
            .expect("eca weight");
        assert_eq!(t.as_tensor().dims(), [1, 1, k], "level {level}");
    }
    drop(data);
    let x = Tensor::randn(0f32, 1f32, (2, 1, 64, 96), &Device::Cpu)?;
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
    let x = Tensor::randn(0f64, 1f64, (2, c, 3, 4), &Device::Cpu)?;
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
    let (a, vm) = fresh(&RadarLocConfig::default(), DType::F64)?;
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
    let x = Tensor::randn(0f64, 1f64, (3, 1, 64, 64), &Device::Cpu)?;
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
    let (net, _vm) = fresh(&RadarLocConfig::default(), DType::F32)?;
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
        fresh(&bad, DType::F32)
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
    if let Some(dir) = common::torch_fixture("weight_file_errors_name_the_file") {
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
        let (net, _vm) = fresh(&RadarLocConfig::default(), dtype)?;
        // non-trivial running statistics and BN affine parameters
        let xt = Tensor::randn(0f64, 1f64, (4, 1, 64, 96), &Device::Cpu)?.to_dtype(dtype)?;
        for _ in 0..3 {
            net.forward_t(&xt, true)?;
        }
        for b in [1usize, 3] {
            let x = (Tensor::randn(0f64, 1f64, (b, 1, 64, 96), &Device::Cpu)? * 2.0)?
                .to_dtype(dtype)?;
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
    )?;
    let x = Tensor::randn(0f32, 1f32, (1, 1, 64, 64), &Device::Cpu)?;
    assert!(paper.forward_inference(&x).is_err());
    assert_eq!(paper.forward_t(&x, false)?.dims(), [1, 256]);
    Ok(())
}

#[test]
fn fused_training_path_matches_the_per_layer_graph() -> Result<()> {
    // forward_t(train) runs the trunk as two fused nodes; forward_graph_t(train) one op per
    // layer. Same weights: descriptors, every gradient (incl. the input's) and the
    // running statistics must agree. Batch 1 and 3, a non-square image.
    for (dtype, tol) in [(DType::F64, 1e-10), (DType::F32, 2e-4)] {
        for (b, h, w) in [(1usize, 64usize, 96usize), (3, 32, 64)] {
            let (fused, vm) = fresh(&RadarLocConfig::default(), dtype)?;
            let snapshot = || -> Result<HashMap<String, Tensor>> {
                vm.data()
                    .lock()
                    .map_err(|_| anyhow::anyhow!("poisoned"))?
                    .iter()
                    .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?)))
                    .collect::<Result<_>>()
            };
            // non-trivial BN affine parameters
            for (k, v) in vm
                .data()
                .lock()
                .map_err(|_| anyhow::anyhow!("poisoned"))?
                .iter()
            {
                if (k.contains("bn") || k.contains("downsample.1"))
                    && !radarloc_radar_net::is_buffer(k)
                {
                    let r = (Tensor::randn(0f64, 0.3, v.dims(), &Device::Cpu)?.to_dtype(dtype)?
                        + v.as_tensor())?;
                    v.set(&r)?;
                }
            }
            let vm2: HashMap<String, candle_core::Var> = snapshot()?
                .into_iter()
                .map(|(k, t)| Ok((k, candle_core::Var::from_tensor(&t)?)))
                .collect::<Result<_>>()?;
            let graph = RadarLoc::new(
                &RadarLocConfig::default(),
                VarBuilder::from_tensors(
                    vm2.iter()
                        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
                        .collect(),
                    dtype,
                    &Device::Cpu,
                ),
            )?;
            let x = candle_core::Var::from_tensor(
                &Tensor::randn(0f64, 1f64, (b, 1, h, w), &Device::Cpu)?.to_dtype(dtype)?,
            )?;
            let da = fused.forward_t(x.as_tensor(), true)?;
            let db = graph.forward_graph_t(x.as_tensor(), true)?;
            let tag = format!("{dtype:?} batch {b} {h}x{w}");
            let r = common::rel_to_max(&da, &db)?;
            assert!(r < tol, "{tag} descriptors: {r:.2e}");
            // a loss that mixes the descriptors of the batch
            let loss = |d: &Tensor| -> Result<Tensor> {
                let wts = Tensor::arange(1u32, (d.elem_count() + 1) as u32, &Device::Cpu)?
                    .to_dtype(dtype)?
                    .reshape(d.dims())?
                    .sin()?;
                Ok(((d * wts)?.sum_all()? + d.sqr()?.sum_all()?)?)
            };
            let ga = loss(&da)?.backward()?;
            let gb = loss(&db)?.backward()?;
            let (gx, gy) = (ga.get(x.as_tensor()), gb.get(x.as_tensor()));
            let (Some(gx), Some(gy)) = (gx, gy) else {
                anyhow::bail!("{tag}: no input gradient")
            };
            let r = common::rel_to_max(gx, gy)?;
            assert!(r < tol, "{tag} input gradient: {r:.2e}");
            let data = vm.data().lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
            let mut checked = 0;
            for (k, v) in data.iter() {
                let other = vm2[k].as_tensor();
                if radarloc_radar_net::is_buffer(k) {
                    if !k.ends_with("num_batches_tracked") {
                        let r = common::rel_to_max(v.as_tensor(), other)?;
                        assert!(r < tol, "{tag} {k}: {r:.2e}");
                    }
                    continue;
                }
                let (Some(p), Some(q)) = (ga.get(v.as_tensor()), gb.get(other)) else {
                    anyhow::bail!("{tag}: no gradient for {k}")
                };
                let r = common::rel_to_max(p, q)?;
                assert!(r < tol, "{tag} grad {k}: {r:.2e}");
                checked += 1;
            }
            assert_eq!(checked, 44, "{tag}");
        }
    }
    Ok(())
}
