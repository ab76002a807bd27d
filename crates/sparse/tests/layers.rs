//! Layers built from a VarBuilder, batch norm, pooling and broadcast multiply against
//! hand-computed values.

use anyhow::Result;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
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
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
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
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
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
