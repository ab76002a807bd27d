//! Numerical parity with PyTorch on `torch/` of the fixture folder (random published-model
//! weights, four real/rolled/random scans; see `radarloc-fixtures`): descriptors, running
//! statistics, loss and gradients, for the stock-candle reference path and for the custom
//! kernels, in f32 and f64.

mod common;

use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarBuilder;
use common::{assert_close, l2, leading_block, pair_loss, TORCH_FILES};
use radarloc_radar_net::weights::{load_radarloc, load_state_dict};
use radarloc_radar_net::{ConvKernels, RadarLoc, RadarLocConfig};
use std::collections::HashMap;
use std::path::Path;

#[test]
fn fixtures_present() {
    radarloc_fixtures::assert_present(&TORCH_FILES);
}

const GRAD_KEYS: [&str; 5] = [
    "fe_net.conv0.1.weight",
    "fe_net.blocks.4.0.conv2.1.weight",
    "fe_net.tconv.4.weight",
    "fe_net.tconv.4.bias",
    "pooling.p",
];

fn cfg(kernels: ConvKernels) -> RadarLocConfig {
    RadarLocConfig {
        kernels,
        ..RadarLocConfig::default()
    }
}

fn load(dir: &Path, file: &str, dtype: DType) -> Result<HashMap<String, Tensor>> {
    let path = dir.join(file);
    let map = candle_core::safetensors::load(&path, &Device::Cpu)
        .with_context(|| path.display().to_string())?;
    map.into_iter()
        .map(|(k, v)| {
            Ok((
                k,
                if v.dtype().is_float() {
                    v.to_dtype(dtype)?
                } else {
                    v
                },
            ))
        })
        .collect()
}

fn get<'a>(m: &'a HashMap<String, Tensor>, k: &str) -> Result<&'a Tensor> {
    m.get(k)
        .with_context(|| format!("reference tensor {k} missing"))
}

fn eval_parity(kernels: ConvKernels, weights: &str) -> Result<()> {
    let Some(dir) = radarloc_fixtures::require("torch") else {
        return Ok(());
    };
    let x = get(&load(&dir, "inputs.safetensors", DType::F32)?, "x")?.clone();
    let out = load(&dir, "outputs.safetensors", DType::F32)?;
    let net = load_radarloc(&dir.join(weights), &cfg(kernels), DType::F32, &Device::Cpu)?;
    let s = net.stages_t(&x, false)?;
    let named = [
        ("conv0", &s.conv0),
        ("block1", &s.blocks[0]),
        ("block2", &s.blocks[1]),
        ("block3", &s.blocks[2]),
        ("block4", &s.blocks[3]),
        ("fpn", &s.fpn),
    ];
    for (name, t) in named {
        let want = get(&out, &format!("debug.eval_stage_mean.{name}"))?;
        assert_close(
            &format!("{kernels:?} stage mean {name}"),
            &t.mean((2, 3))?,
            want,
            1e-5,
        )?;
    }
    let desc = net.forward_t(&x, false)?;
    assert_close(
        &format!("{kernels:?} {weights} desc_eval"),
        &desc,
        get(&out, "desc_eval")?,
        1e-5,
    )?;
    Ok(())
}

#[test]
fn eval_parity_stock_safetensors() -> Result<()> {
    eval_parity(ConvKernels::Stock, "radarloc_random.safetensors")
}

#[test]
fn eval_parity_custom_safetensors() -> Result<()> {
    eval_parity(ConvKernels::Custom, "radarloc_random.safetensors")
}

#[test]
fn eval_parity_custom_pth() -> Result<()> {
    eval_parity(ConvKernels::Custom, "radarloc_random.pth")
}

/// Train-mode forward, running statistics, loss and gradients in `dtype` against `ref_file`.
fn train_parity(kernels: ConvKernels, dtype: DType) -> Result<()> {
    let Some(dir) = radarloc_fixtures::require("torch") else {
        return Ok(());
    };
    let f64_run = dtype == DType::F64;
    let (ref_file, tol_fwd, tol_grad) = if f64_run {
        ("outputs_f64.safetensors", 1e-12, 1e-12)
    } else {
        ("outputs.safetensors", 1e-5, 1e-4)
    };
    let x = get(&load(&dir, "inputs.safetensors", dtype)?, "x")?.clone();
    let out = load(&dir, ref_file, dtype)?;
    let sd = load_state_dict(
        &dir.join("radarloc_random.safetensors"),
        dtype,
        &Device::Cpu,
    )?;
    let vars: HashMap<String, Var> = sd
        .iter()
        .map(|(k, t)| Ok((k.clone(), Var::from_tensor(t)?)))
        .collect::<Result<_>>()?;
    let tensors = vars
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let net = RadarLoc::new(
        &cfg(kernels),
        VarBuilder::from_tensors(tensors, dtype, &Device::Cpu),
    )?;
    let xv = Var::from_tensor(&x)?;
    let desc = net.forward_t(xv.as_tensor(), true)?;
    let tag = format!("{kernels:?} {dtype:?}");
    assert_close(
        &format!("{tag} desc_train"),
        &desc,
        get(&out, "desc_train")?,
        tol_fwd,
    )?;
    let (_, bn0) = &net.batch_norms()[0];
    assert_close(
        &format!("{tag} bn0 running_mean"),
        bn0.running_mean(),
        get(&out, "running_mean_after_train_bn0")?,
        tol_fwd,
    )?;
    assert_close(
        &format!("{tag} bn0 running_var"),
        bn0.running_var(),
        get(&out, "running_var_after_train_bn0")?,
        tol_fwd,
    )?;
    // eval on the same network now uses the updated statistics: it must differ from
    // desc_eval (which used the initial ones), proving the update reached the model
    let desc_eval_after = net.forward_t(&x, false)?;
    let moved = common::rel_to_max(&desc_eval_after, get(&out, "desc_eval")?)?;
    anyhow::ensure!(
        moved > 1e-4,
        "running statistics were not updated (eval desc moved {moved:.2e})"
    );

    let loss = pair_loss(&desc)?;
    assert_close(&format!("{tag} loss"), &loss, get(&out, "loss")?, tol_fwd)?;
    let grads = loss.backward()?;
    let mut keys: Vec<(String, &Tensor)> = GRAD_KEYS
        .iter()
        .map(|k| (k.to_string(), vars[*k].as_tensor()))
        .collect();
    keys.push(("x".to_string(), xv.as_tensor()));
    for (key, t) in keys {
        let g = grads
            .get(t)
            .with_context(|| format!("no gradient for {key}"))?;
        let Some(want) = out.get(&format!("grad.{key}")) else {
            anyhow::ensure!(f64_run, "f32 reference lacks grad.{key}");
            continue;
        };
        assert_close(
            &format!("{tag} grad.{key}"),
            &leading_block(g, want)?,
            want,
            tol_grad,
        )?;
        if let Some(norm) = out.get(&format!("grad_norm.{key}")) {
            let want = norm.to_dtype(DType::F64)?.to_scalar::<f64>()?;
            let got = l2(g)?;
            let rel = (got - want).abs() / want;
            eprintln!("{tag} grad_norm.{key}: {got:.9e} vs {want:.9e} (rel {rel:.2e})");
            anyhow::ensure!(rel <= 1e-5, "grad_norm.{key}: {got} vs {want}");
        }
    }
    Ok(())
}

#[test]
fn train_parity_stock_f32() -> Result<()> {
    train_parity(ConvKernels::Stock, DType::F32)
}

#[test]
fn train_parity_custom_f32() -> Result<()> {
    train_parity(ConvKernels::Custom, DType::F32)
}

#[test]
fn train_parity_custom_f64() -> Result<()> {
    train_parity(ConvKernels::Custom, DType::F64)
}
