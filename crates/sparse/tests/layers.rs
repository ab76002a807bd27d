//! Layers built from a VarBuilder, batch norm, pooling and broadcast multiply against
//! hand-computed values.

use anyhow::Result;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use radarloc_fixtures::seeded;
use radarloc_sparse::{
    broadcast_mul, gem_pool, global_avg_pool, global_max_pool, CoordinateSet, SparseBatchNorm,
    SparseConv3d, SparseConvTranspose3d, SparseError, SparseTensor,
};
use std::sync::Arc;

fn tensor(coords: &Arc<CoordinateSet>, f: &[f32], c: usize) -> Result<SparseTensor> {
    Ok(SparseTensor::new(
        coords.clone(),
        Tensor::from_slice(f, (coords.len(), c), &Device::Cpu)?,
    )?)
}

fn small_set() -> Result<Arc<CoordinateSet>> {
    // sample 0: 3 voxels, sample 1: 2 voxels
    Ok(CoordinateSet::from_samples(&[
        vec![[0, 0, 0], [0, 0, 1], [1, 1, 1]],
        vec![[5, 5, 5], [4, 5, 5]],
    ])?)
}

#[test]
fn layer_names_shapes_and_trunk_wiring() -> Result<()> {
    let vm = VarMap::new();
    let vb = seeded::var_builder(&vm, 1, DType::F32, &Device::Cpu);
    let set = small_set()?;
    let conv0 = SparseConv3d::new(2, 4, 3, 1, true, vb.pp("conv0"))?;
    let down = SparseConv3d::new(4, 6, 2, 2, false, vb.pp("down"))?;
    let up = SparseConvTranspose3d::new(6, 4, 2, 2, false, vb.pp("up"))?;
    let x = tensor(&set, &[0.5; 10], 2)?;
    let a = conv0.forward(&x)?;
    assert!(Arc::ptr_eq(a.coords(), &set));
    let b = down.forward(&a)?;
    assert_eq!(b.tensor_stride(), 2);
    assert_eq!(b.len(), 2); // each sample collapses onto one stride-2 voxel
    let c = up.forward(&b, &set)?;
    assert!(Arc::ptr_eq(c.coords(), &set));
    assert_eq!(c.feats().dims(), &[5, 4]);
    // the transposed conv reused the strided conv's map: one cached map per (k, s, output)
    assert_eq!(set.cached_kernel_maps(), 2);
    let res = c.add(&a)?.relu()?;
    assert_eq!(res.feats().dims(), &[5, 4]);
    let mut names: Vec<String> = vm.data().lock().unwrap().keys().cloned().collect();
    names.sort();
    assert_eq!(
        names,
        ["conv0.bias", "conv0.weight", "down.weight", "up.weight"]
    );
    assert_eq!(conv0.weight().dims(), &[27, 2, 4]);
    assert_eq!(up.weight().dims(), &[8, 6, 4]);
    // wrong target stride and wrong channels are typed errors
    assert!(matches!(
        up.forward(&b, b.coords()),
        Err(SparseError::StrideMismatch { .. })
    ));
    assert!(matches!(down.forward(&x), Err(SparseError::Shape { .. })));
    assert!(matches!(
        res.add(&b.with_feats(Tensor::zeros((2, 4), DType::F32, &Device::Cpu)?)?),
        Err(SparseError::CoordinateMismatch { .. })
    ));
    Ok(())
}

#[test]
fn batch_norm_train_eval_and_running_stats() -> Result<()> {
    let vm = VarMap::new();
    let vb = seeded::var_builder(&vm, 2, DType::F32, &Device::Cpu);
    let bn = SparseBatchNorm::new(2, vb.pp("bn"))?;
    let set = small_set()?;
    let f = [1.0, 10.0, 2.0, 20.0, 3.0, 30.0, 4.0, 40.0, 5.0, 50.0];
    let x = tensor(&set, &f, 2)?;
    let y = bn.forward_t(&x, true)?.feats().to_vec2::<f32>()?;
    // channel 0: mean 3, biased var 2
    let expect0 = (1.0f32 - 3.0) / (2.0f32 + 1e-5).sqrt();
    assert!((y[0][0] - expect0).abs() < 1e-5, "{:?}", y[0]);
    assert!((y[0][1] - expect0).abs() < 1e-4, "{:?}", y[0]);
    let data = vm.data().lock().unwrap();
    let rm = data["bn.running_mean"].as_tensor().to_vec1::<f32>()?;
    let rv = data["bn.running_var"].as_tensor().to_vec1::<f32>()?;
    drop(data);
    assert!(
        (rm[0] - 0.3).abs() < 1e-6 && (rm[1] - 3.0).abs() < 1e-5,
        "{rm:?}"
    );
    // unbiased var 2.5 / 250: 0.9 + 0.1 * v
    assert!(
        (rv[0] - 1.15).abs() < 1e-5 && (rv[1] - 25.9).abs() < 1e-3,
        "{rv:?}"
    );
    let e = bn.forward_t(&x, false)?.feats().to_vec2::<f32>()?;
    assert!((e[0][0] - (1.0 - 0.3) / (1.15f32 + 1e-5).sqrt()).abs() < 1e-5);
    let one = CoordinateSet::from_samples(&[vec![[0, 0, 0]]])?;
    let x1 = tensor(&one, &[1.0, 2.0], 2)?;
    assert!(matches!(
        bn.forward_t(&x1, true),
        Err(SparseError::TooFewVoxels { got: 1, .. })
    ));
    assert_eq!(bn.forward_t(&x1, false)?.len(), 1);
    let empty = CoordinateSet::new(vec![], 1)?;
    let x0 = SparseTensor::new(empty, Tensor::zeros((0, 2), DType::F32, &Device::Cpu)?)?;
    assert!(bn.forward_t(&x0, false)?.is_empty());
    Ok(())
}

#[test]
fn pooling_per_sample_with_gradients() -> Result<()> {
    let set = small_set()?;
    let f = [1.0f32, -1.0, 3.0, 0.5, 2.0, 2.0, 4.0, 1.0, 6.0, 3.0];
    let xv = Var::from_tensor(&Tensor::from_slice(&f, (5, 2), &Device::Cpu)?)?;
    let x = SparseTensor::new(set.clone(), xv.as_tensor().clone())?;
    let avg = global_avg_pool(&x)?.to_vec2::<f32>()?;
    assert_eq!(avg, vec![vec![2.0, 0.5], vec![5.0, 2.0]]);
    let mx = global_max_pool(&x)?;
    assert_eq!(mx.to_vec2::<f32>()?, vec![vec![3.0, 2.0], vec![6.0, 3.0]]);
    let g = mx.sum_all()?.backward()?;
    let dx = g.get(xv.as_tensor()).unwrap().to_vec2::<f32>()?;
    assert_eq!(
        dx,
        vec![
            vec![0.0, 0.0],
            vec![1.0, 0.0],
            vec![0.0, 1.0],
            vec![0.0, 0.0],
            vec![1.0, 1.0]
        ]
    );
    // GeM with p = 3 on positive features, gradient w.r.t. p
    let pos = [1.0, 2.0, 2.0, 2.0, 3.0, 2.0, 1.0, 1.0, 1.0, 1.0];
    let x = tensor(&set, &pos, 2)?;
    let p = Var::from_tensor(&Tensor::new(&[3.0f32], &Device::Cpu)?)?;
    let gem = gem_pool(&x, p.as_tensor(), 1e-6)?;
    let v = gem.to_vec2::<f32>()?;
    let expect = ((1.0f32 + 8.0 + 27.0) / 3.0).powf(1.0 / 3.0);
    assert!(
        (v[0][0] - expect).abs() < 1e-5 && (v[0][1] - 2.0).abs() < 1e-5,
        "{v:?}"
    );
    assert!((v[1][0] - 1.0).abs() < 1e-5);
    let gp = gem.sum_all()?.backward()?;
    let dp = gp.get(p.as_tensor()).unwrap().to_vec1::<f32>()?[0];
    assert!(dp.is_finite() && dp > 0.0, "{dp}"); // power means grow with p
                                                 // broadcast multiply by per-sample factors
    let s = Tensor::new(&[[2.0f32, 0.0], [1.0, -1.0]], &Device::Cpu)?;
    let y = broadcast_mul(&x, &s)?.feats().to_vec2::<f32>()?;
    assert_eq!(y[0], vec![2.0, 0.0]);
    assert_eq!(y[4], vec![1.0, -1.0]);
    // an empty sample is a typed error for pooling
    let holes = CoordinateSet::from_samples(&[vec![[0, 0, 0]], vec![]])?;
    let xh = tensor(&holes, &[1.0], 1)?;
    assert!(matches!(
        global_avg_pool(&xh),
        Err(SparseError::EmptySample { batch: 1, .. })
    ));
    Ok(())
}

/// Gradients of the fused batch norm (+ ReLU), add + ReLU and ReLU ops against the same maths
/// written with candle's differentiable tensor ops.
#[test]
fn fused_ops_gradients_match_candle_autograd() -> Result<()> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let dev = Device::Cpu;
    let (n, c) = (700, 5);
    let coords: Vec<[i32; 3]> = (0..n as i32).map(|i| [i % 13, i / 13, 0]).collect();
    let set = CoordinateSet::from_samples(&[coords])?;
    let mut rnd =
        |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.5f32..2.0)).collect() };
    let (xd, gd, bd, yd, gg) = (rnd(n * c), rnd(c), rnd(c), rnd(n * c), rnd(n * c));
    let g_out = Tensor::from_slice(&gg, (n, c), &dev)?;
    for (train, relu) in [(true, false), (true, true), (false, true)] {
        let vm = VarMap::new();
        let vb = seeded::var_builder(&vm, 3, DType::F32, &dev);
        let bn = SparseBatchNorm::new(c, vb.pp("bn"))?;
        {
            let data = vm.data().lock().unwrap();
            data["bn.weight"].set(&Tensor::from_slice(&gd, c, &dev)?)?;
            data["bn.bias"].set(&Tensor::from_slice(&bd, c, &dev)?)?;
            data["bn.running_mean"].set(&Tensor::from_slice(&bd, c, &dev)?)?;
            data["bn.running_var"].set(&Tensor::from_slice(&gd, c, &dev)?.abs()?)?;
        }
        let (w, b, rm, rv) = {
            let d = vm.data().lock().unwrap();
            (
                d["bn.weight"].clone(),
                d["bn.bias"].clone(),
                d["bn.running_mean"].as_tensor().copy()?,
                d["bn.running_var"].as_tensor().copy()?,
            )
        };
        let xv = Var::from_slice(&xd, (n, c), &dev)?;
        let x = SparseTensor::new(set.clone(), xv.as_tensor().clone())?;
        let y = if relu {
            bn.forward_relu_t(&x, train)?
        } else {
            bn.forward_t(&x, train)?
        };
        let gr = (y.feats() * &g_out)?.sum_all()?.backward()?;
        // reference with candle ops
        let xr = Var::from_slice(&xd, (n, c), &dev)?;
        let (mean, var) = if train {
            let m = xr.as_tensor().mean_keepdim(0)?;
            let v = xr.as_tensor().broadcast_sub(&m)?.sqr()?.mean_keepdim(0)?;
            (m, v)
        } else {
            (rm.reshape((1, c))?, rv.reshape((1, c))?)
        };
        let norm = xr
            .as_tensor()
            .broadcast_sub(&mean)?
            .broadcast_div(&(var + 1e-5)?.sqrt()?)?
            .broadcast_mul(w.as_tensor())?
            .broadcast_add(b.as_tensor())?;
        let norm = if relu { norm.relu()? } else { norm };
        let yerr = (y.feats() - &norm)?.abs()?.max_all()?.to_scalar::<f32>()?;
        let grr = (&norm * &g_out)?.sum_all()?.backward()?;
        let err = |a: &Tensor, b: &Tensor| -> Result<f32> {
            Ok((gr.get(a).unwrap() - grr.get(b).unwrap())?
                .abs()?
                .max_all()?
                .to_scalar::<f32>()?)
        };
        let (ex, ew, eb) = (
            err(xv.as_tensor(), xr.as_tensor())?,
            err(w.as_tensor(), w.as_tensor())?,
            err(b.as_tensor(), b.as_tensor())?,
        );
        assert!(
            yerr < 1e-4 && ex < 1e-4 && ew < 2e-3 && eb < 2e-3,
            "train {train} relu {relu}: y {yerr} dx {ex} dw {ew} db {eb}"
        );
    }
    // add_relu and relu
    let av = Var::from_slice(&xd, (n, c), &dev)?;
    let bv = Var::from_slice(&yd, (n, c), &dev)?;
    let a = SparseTensor::new(set.clone(), av.as_tensor().clone())?;
    let b = SparseTensor::new(set.clone(), bv.as_tensor().clone())?;
    let y = a.add_relu(&b)?.relu()?;
    let r = (av.as_tensor() + bv.as_tensor())?.relu()?;
    assert_eq!(y.feats().to_vec2::<f32>()?, r.to_vec2::<f32>()?);
    let g1 = (y.feats() * &g_out)?.sum_all()?.backward()?;
    let mask: Vec<f32> = r
        .flatten_all()?
        .to_vec1::<f32>()?
        .iter()
        .zip(&gg)
        .map(|(v, g)| if *v > 0.0 { *g } else { 0.0 })
        .collect();
    assert_eq!(
        g1.get(av.as_tensor())
            .unwrap()
            .flatten_all()?
            .to_vec1::<f32>()?,
        mask
    );
    assert_eq!(
        g1.get(bv.as_tensor())
            .unwrap()
            .flatten_all()?
            .to_vec1::<f32>()?,
        mask
    );
    Ok(())
}

#[test]
fn zero_channel_tensors_do_not_panic() -> Result<()> {
    let set = small_set()?;
    let vm = VarMap::new();
    let vb = seeded::var_builder(&vm, 4, DType::F32, &Device::Cpu);
    let x = SparseTensor::new(set, Tensor::zeros((5, 0), DType::F32, &Device::Cpu)?)?;
    for (k, s, cout) in [(3, 1, 4), (2, 2, 3), (1, 1, 0), (3, 1, 16)] {
        let conv = SparseConv3d::new(0, cout, k, s, false, vb.pp(format!("c{k}{s}{cout}")))?;
        let y = conv.forward(&x)?;
        assert_eq!(y.channels(), cout);
        assert!(y
            .feats()
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .all(|&v| v == 0.0));
    }
    let bn = SparseBatchNorm::new(0, vb.pp("bn"))?;
    assert_eq!(bn.forward_t(&x, true)?.channels(), 0);
    Ok(())
}

/// The fused conv + batch norm (+ ReLU) node gives the values, gradients (input, conv weight,
/// γ, β) and running statistics of the two-node chain, in training and eval mode, for a
/// submanifold 3×3×3 conv with `C_out % 16 == 0` (register-tiled kernels) and a strided
/// 2×2×2 conv with an odd `C_out` (gather-GEMM-scatter path).
#[test]
fn fused_conv_batch_norm_matches_the_chain() -> Result<()> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut coords = std::collections::BTreeSet::new();
    while coords.len() < 300 {
        coords.insert([
            rng.random_range(0..2),
            rng.random_range(-6..6),
            rng.random_range(-6..6),
            rng.random_range(-4..4),
        ]);
    }
    let coords: Vec<[i32; 4]> = coords.into_iter().collect();
    // channel counts of 16s take the one-pass input + weight gradient kernel (both nodes)
    for (k, s, cin, cout) in [
        (3usize, 1usize, 8usize, 16usize),
        (2, 2, 5, 7),
        (3, 1, 16, 32),
        (2, 2, 32, 64),
    ] {
        for (train, relu) in [(true, true), (true, false), (false, true)] {
            // the same parameters in two VarMaps (fused / chain): both update running stats
            let vms = [VarMap::new(), VarMap::new()];
            let mut layers = Vec::new();
            for vm in &vms {
                let vb = seeded::var_builder(vm, 5, DType::F32, &Device::Cpu);
                let conv = SparseConv3d::new(cin, cout, k, s, false, vb.pp("c"))?;
                let bn = SparseBatchNorm::new(cout, vb.pp("bn"))?;
                layers.push((conv, bn));
            }
            for (name, var) in vms[1].data().lock().unwrap().iter() {
                let src = vms[0].data().lock().unwrap()[name].as_tensor().clone();
                let src = if name == "bn.weight" || name == "bn.bias" {
                    // non-trivial γ, β
                    (src + Tensor::arange(0f32, cout as f32, &Device::Cpu)?.affine(0.1, 0.3)?)?
                } else {
                    src
                };
                // a fresh tensor (a Var cannot be set to a value derived from itself)
                let src = Tensor::from_vec(
                    src.flatten_all()?.to_vec1::<f32>()?,
                    src.shape(),
                    &Device::Cpu,
                )?;
                var.set(&src)?;
                vms[0].data().lock().unwrap()[name].set(&src)?;
            }
            let feats: Vec<f32> = (0..coords.len() * cin)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let xv = Var::from_slice(&feats, (coords.len(), cin), &Device::Cpu)?;
            let set = CoordinateSet::new(coords.clone(), 2)?;
            let x = SparseTensor::new(set, xv.as_tensor().clone())?;
            let (conv, bn) = &layers[0];
            let fused = if relu {
                conv.forward_bn_relu_t(&x, bn, train)?
            } else {
                conv.forward_bn_t(&x, bn, train)?
            };
            let (conv, bn) = &layers[1];
            let z = conv.forward(&x)?;
            let chain = if relu {
                bn.forward_relu_t(&z, train)?
            } else {
                bn.forward_t(&z, train)?
            };
            assert!(Arc::ptr_eq(fused.coords(), chain.coords()));
            let n_out = chain.len();
            let g: Vec<f32> = (0..n_out * cout)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let g = Tensor::from_slice(&g, (n_out, cout), &Device::Cpu)?;
            let close = |a: &Tensor, b: &Tensor, what: &str| -> Result<()> {
                let (a, b) = (
                    a.flatten_all()?.to_vec1::<f32>()?,
                    b.flatten_all()?.to_vec1::<f32>()?,
                );
                assert_eq!(a.len(), b.len());
                let scale = b.iter().fold(1f32, |m, v| m.max(v.abs()));
                let err = a
                    .iter()
                    .zip(&b)
                    .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
                assert!(
                    err <= 1e-5 * scale,
                    "{what} (k {k}, train {train}, relu {relu}): max error {err}, scale {scale}"
                );
                Ok(())
            };
            close(fused.feats(), chain.feats(), "output")?;
            let gf = (fused.feats() * &g)?.sum_all()?.backward()?;
            let gc = (chain.feats() * &g)?.sum_all()?.backward()?;
            let grad = |gs: &candle_core::backprop::GradStore, t: &Tensor| {
                gs.get(t)
                    .cloned()
                    .ok_or_else(|| anyhow::anyhow!("no gradient"))
            };
            close(
                &grad(&gf, xv.as_tensor())?,
                &grad(&gc, xv.as_tensor())?,
                "input gradient",
            )?;
            close(
                &grad(&gf, layers[0].0.weight())?,
                &grad(&gc, layers[1].0.weight())?,
                "weight gradient",
            )?;
            for name in ["bn.weight", "bn.bias"] {
                let a = vms[0].data().lock().unwrap()[name].as_tensor().clone();
                let b = vms[1].data().lock().unwrap()[name].as_tensor().clone();
                close(&grad(&gf, &a)?, &grad(&gc, &b)?, name)?;
            }
            for name in ["bn.running_mean", "bn.running_var"] {
                let a = vms[0].data().lock().unwrap()[name].as_tensor().clone();
                let b = vms[1].data().lock().unwrap()[name].as_tensor().clone();
                close(&a, &b, name)?;
                if train {
                    // moved off the initial (0, 1)
                    let init = if name.ends_with("mean") { 0.0 } else { 1.0 };
                    assert!(a.to_vec1::<f32>()?.iter().any(|v| (v - init).abs() > 1e-3));
                }
            }
        }
    }
    Ok(())
}
