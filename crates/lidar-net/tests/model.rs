//! MinkLoc forward / backward on small synthetic clouds.

use candle_core::{DType, Device, Var};
use candle_nn::{Optimizer, VarMap};
use radarloc_lidar_net::{
    is_buffer, preprocess, seeded_init, LidarNetError, MinkLoc, MinkLocBatch, MinkLocConfig,
    PreprocessConfig, VoxelCloud,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A "street": two walls and a few poles, shifted by `dx` along the street.
fn street(seed: u64, dx: f32, n: usize) -> Vec<[f32; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pts = Vec::with_capacity(n);
    for _ in 0..n {
        let kind = rng.random_range(0..3);
        let x: f32 = rng.random_range(-40.0..40.0);
        let z: f32 = rng.random_range(-0.8..4.0);
        let p = match kind {
            0 => [x, 8.0 + rng.random_range(-0.1..0.1), z],
            1 => [x, -6.0 + rng.random_range(-0.1..0.1), z],
            _ => {
                let pole = (rng.random_range(0..5) as f32) * 12.0 - 24.0 - dx;
                [
                    pole + rng.random_range(-0.2..0.2),
                    3.0 + rng.random_range(-0.2..0.2),
                    z,
                ]
            }
        };
        pts.push([p[0] - dx, p[1], p[2]]);
    }
    pts
}

fn clouds(n: usize) -> Vec<VoxelCloud> {
    let cfg = PreprocessConfig::default();
    (0..n)
        .map(|i| preprocess(&street(i as u64, i as f32 * 3.0, 3000), &cfg).unwrap())
        .collect()
}

fn model(cfg: &MinkLocConfig, seed: u64) -> (VarMap, MinkLoc) {
    let varmap = VarMap::new();
    let vb = radarloc_fixtures::seeded::var_builder(&varmap, seed, DType::F32, &Device::Cpu);
    let m = MinkLoc::new(cfg, vb).unwrap();
    let vars = vars(&varmap);
    seeded_init(&vars, seed).unwrap();
    (varmap, m)
}

fn vars(varmap: &VarMap) -> Vec<(String, Var)> {
    let data = varmap.data().lock().unwrap();
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn paper_network_has_the_published_parameters() {
    let cfg = MinkLocConfig::default();
    assert_eq!(cfg.head_stride(), 32);
    let (varmap, m) = model(&cfg, 0);
    assert_eq!(m.descriptor_dim(), 256);
    let v = vars(&varmap);
    let shape = |name: &str| {
        v.iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| t.dims().to_vec())
            .unwrap_or_else(|| panic!("no {name}"))
    };
    assert_eq!(shape("backbone.conv0.kernel"), vec![125, 1, 32]);
    assert_eq!(shape("backbone.convs.0.kernel"), vec![8, 32, 32]);
    assert_eq!(shape("backbone.blocks.1.0.conv1.kernel"), vec![27, 32, 64]);
    assert_eq!(
        shape("backbone.blocks.1.0.downsample.0.kernel"),
        vec![1, 32, 64]
    );
    assert_eq!(
        shape("backbone.blocks.6.0.conv2.kernel"),
        vec![27, 128, 128]
    );
    assert_eq!(shape("backbone.blocks.0.0.eca.conv.weight"), vec![1, 1, 3]);
    assert_eq!(shape("backbone.blocks.6.0.eca.conv.weight"), vec![1, 1, 5]);
    assert_eq!(shape("backbone.conv1x1.0.kernel"), vec![1, 128, 256]);
    assert_eq!(shape("backbone.conv1x1.2.kernel"), vec![1, 128, 256]);
    assert_eq!(shape("backbone.tconvs.1.weight"), vec![8, 256, 256]);
    assert_eq!(shape("backbone.bn0.bn.running_var"), vec![32]);
    assert_eq!(shape("pooling.pooling.p"), vec![1]);
    // No downsample where the width does not change (level 3: 64 → 64).
    assert!(!v
        .iter()
        .any(|(n, _)| n.starts_with("backbone.blocks.2.0.downsample")));
    let trainable: usize = v
        .iter()
        .filter(|(n, _)| !is_buffer(n))
        .map(|(_, t)| t.elem_count())
        .sum();
    // conv0 125·32 = 4 000; level convs 8·(2·32² + 2·64² + 3·128²) = 475 136; blocks
    // 55 296 + 167 936 + 221 184 + 671 744 + 3 · 884 736 = 3 770 368; lateral 3 · 128 · 256
    // = 98 304; tconvs 2 · 8 · 256² = 1 048 576; ECA kernels 3, 3, 3, 5, 5, 5, 5 = 29;
    // plus the BN affine parameters and GeM's p.
    assert_eq!(trainable, 5_396_384 + 29 + bn_params(&v) + 1, "{trainable}");
}

fn bn_params(v: &[(String, Var)]) -> usize {
    v.iter()
        .filter(|(n, _)| n.ends_with(".bn.weight") || n.ends_with(".bn.bias"))
        .map(|(_, t)| t.elem_count())
        .sum()
}

#[test]
fn forward_gives_finite_distinct_descriptors_and_is_seeded() {
    let cfg = MinkLocConfig::default();
    let cl = clouds(3);
    let batch = MinkLocBatch::new(&cl).unwrap();
    assert_eq!(batch.len(), 3);
    let (_, a) = model(&cfg, 7);
    let (_, b) = model(&cfg, 7);
    let da = a.forward_t(&batch, false).unwrap();
    assert_eq!(da.dims(), &[3, 256]);
    let va: Vec<Vec<f32>> = da.to_vec2().unwrap();
    let vb: Vec<Vec<f32>> = b.forward_t(&batch, false).unwrap().to_vec2().unwrap();
    assert_eq!(va, vb, "same seed, same weights, same output");
    assert!(va.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
    let dist = |x: &[f32], y: &[f32]| -> f32 {
        x.iter()
            .zip(y)
            .map(|(p, q)| (p - q) * (p - q))
            .sum::<f32>()
            .sqrt()
    };
    assert!(dist(&va[0], &va[1]) > 1e-4);
    // A cloud's descriptor does not depend on the other clouds of the batch (eval mode).
    let alone = a
        .forward_t(&MinkLocBatch::new(&cl[1..2]).unwrap(), false)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    assert!(
        dist(&alone[0], &va[1]) < 1e-4 * (1.0 + va[1].iter().map(|v| v * v).sum::<f32>().sqrt())
    );
    let (_, c) = model(&cfg, 8);
    let vc: Vec<Vec<f32>> = c.forward_t(&batch, false).unwrap().to_vec2().unwrap();
    assert_ne!(va, vc);
}

#[test]
fn training_steps_reduce_a_pair_distance() {
    let cfg = MinkLocConfig {
        planes: vec![8, 16, 16],
        conv0_planes: 8,
        top_down: 1,
        output_dim: 16,
        ..MinkLocConfig::default()
    };
    let (varmap, m) = model(&cfg, 1);
    let cl = clouds(4);
    let batch = MinkLocBatch::new(&cl).unwrap();
    let params: Vec<Var> = vars(&varmap)
        .into_iter()
        .filter(|(n, _)| !is_buffer(n))
        .map(|(_, v)| v)
        .collect();
    let mut opt = candle_nn::AdamW::new_lr(params, 1e-2).unwrap();
    let loss_of = |train: bool| {
        let d = m.forward_t(&batch, train).unwrap();
        let a = d.narrow(0, 0, 1).unwrap();
        let b = d.narrow(0, 1, 1).unwrap();
        (a - b).unwrap().sqr().unwrap().sum_all().unwrap()
    };
    let first = loss_of(true).to_scalar::<f32>().unwrap();
    let running0 = vars(&varmap)
        .into_iter()
        .find(|(n, _)| n == "backbone.bn0.bn.running_mean")
        .unwrap()
        .1
        .to_vec1::<f32>()
        .unwrap();
    for _ in 0..10 {
        let l = loss_of(true);
        opt.backward_step(&l).unwrap();
    }
    let last = loss_of(true).to_scalar::<f32>().unwrap();
    assert!(last < 0.5 * first, "pair loss {first} → {last}");
    let running1 = vars(&varmap)
        .into_iter()
        .find(|(n, _)| n == "backbone.bn0.bn.running_mean")
        .unwrap()
        .1
        .to_vec1::<f32>()
        .unwrap();
    assert_ne!(
        running0, running1,
        "train mode updates the running statistics"
    );
}

#[test]
fn bad_batches_are_typed_errors() {
    assert!(matches!(
        MinkLocBatch::new(&[]),
        Err(LidarNetError::Batch(_))
    ));
    let empty = VoxelCloud {
        coords: vec![],
        dropped_out_of_range: 0,
        x_period: None,
    };
    assert!(matches!(
        MinkLocBatch::new(&[empty]),
        Err(LidarNetError::Batch(_))
    ));
    // One voxel: eval works, train-mode batch norm needs ≥ 2 voxels (typed error).
    let one = VoxelCloud {
        coords: vec![[10, 10, 0]],
        dropped_out_of_range: 0,
        x_period: None,
    };
    let mut ring = one.clone();
    ring.x_period = Some(360);
    assert!(
        matches!(MinkLocBatch::new(&[one.clone(), ring]), Err(LidarNetError::Batch(m)) if m.contains("period")),
        "clouds of different sector periods in one batch"
    );
    let batch = MinkLocBatch::new(&[one]).unwrap();
    let (_, m) = model(&MinkLocConfig::default(), 0);
    assert_eq!(m.forward_t(&batch, false).unwrap().dims(), &[1, 256]);
    assert!(matches!(
        m.forward_t(&batch, true),
        Err(LidarNetError::Sparse(_))
    ));
    let bad = MinkLocConfig {
        top_down: 7,
        ..MinkLocConfig::default()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("top_down"));
}

/// The paper's polar quantiser with a circular sector axis.
fn circular_polar() -> PreprocessConfig {
    let mut pre = PreprocessConfig::default();
    let radarloc_lidar_net::QuantizerConfig::Polar { circular, .. } = &mut pre.quantizer else {
        unreachable!("polar by default")
    };
    *circular = true;
    pre
}

/// A street plus clutter all around (the street alone leaves the sector seam empty).
fn cluttered_street(seed: u64, dx: f32, clutter_seed: u64) -> Vec<[f32; 3]> {
    let mut pts = street(seed, dx, 3000);
    let mut rng = ChaCha8Rng::seed_from_u64(clutter_seed);
    pts.extend((0..1500).map(|_| {
        [
            rng.random_range(-30.0..30.0),
            rng.random_range(-30.0..30.0),
            rng.random_range(-0.5..3.0),
        ]
    }));
    pts
}

/// Relative L2 difference `|a − b| / |a|`.
fn rel_l2(a: &[f32], b: &[f32]) -> f32 {
    let d: f32 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    let n: f32 = a.iter().map(|x| x * x).sum();
    (d / n).sqrt()
}

/// With a circular sector axis, a three-level MinkLoc (strides 2, 4, 8: 360 sectors stay a
/// whole ring of 180, 90 and 45 cells) is exactly invariant to rotating the cloud by a
/// multiple of 8 sectors; with the sector axis open it is not.
#[test]
fn circular_sectors_make_a_small_minkloc_rotation_invariant() {
    let cfg = MinkLocConfig {
        planes: vec![8, 8, 8],
        conv0_planes: 8,
        top_down: 1,
        output_dim: 16,
        ..MinkLocConfig::default()
    };
    let (_, m) = model(&cfg, 5);
    let base = preprocess(&cluttered_street(9, 0.0, 10), &circular_polar()).unwrap();
    assert_eq!(base.x_period, Some(360));
    assert!(base.coords.iter().all(|c| (0..360).contains(&c[0])));
    let shifted = |c: &VoxelCloud, k: i32| {
        let mut v: Vec<[i32; 3]> = c
            .coords
            .iter()
            .map(|p| [(p[0] + k).rem_euclid(360), p[1], p[2]])
            .collect();
        v.sort_unstable();
        VoxelCloud {
            coords: v,
            ..c.clone()
        }
    };
    let describe = |c: &VoxelCloud| -> Vec<f32> {
        let b = MinkLocBatch::new(std::slice::from_ref(c)).unwrap();
        m.forward_t(&b, false)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    let d0 = describe(&base);
    let mut worst = 0f32;
    for k in [8, 176, 184] {
        let e = rel_l2(&d0, &describe(&shifted(&base, k)));
        eprintln!("circular, {k} sectors: relative change {e:e}");
        worst = worst.max(e);
    }
    assert!(
        worst < 2e-6,
        "circular: rotation changes the descriptor by {worst}"
    );
    let open = VoxelCloud {
        x_period: None,
        ..base.clone()
    };
    // the seam is a small part of the cloud: a small but clear change
    let e = rel_l2(&describe(&open), &describe(&shifted(&open, 184)));
    eprintln!("open, 184 sectors: relative change {e:e}");
    assert!(e > 1e-4, "open sector axis unexpectedly invariant ({e})");
}

/// Half-turn pooling: a cloud and its copy turned by 180° get the same descriptor from the
/// full-size network (without the pooling they do not); mismatched batches are typed errors.
#[test]
fn half_turn_pooling_is_exactly_invariant_to_a_half_turn() {
    let cfg = MinkLocConfig {
        half_turn_pooling: true,
        ..MinkLocConfig::default()
    };
    let (varmap, pooled) = model(&cfg, 3);
    // the same weights without the pooling
    let plain_cfg = MinkLocConfig::default();
    let vb = radarloc_fixtures::seeded::var_builder(&varmap, 3, DType::F32, &Device::Cpu);
    let plain = MinkLoc::new(&plain_cfg, vb).unwrap();
    let pre = circular_polar();
    let a = preprocess(&cluttered_street(4, 1.0, 11), &pre).unwrap();
    let mut turned: Vec<[i32; 3]> = a
        .coords
        .iter()
        .map(|c| [(c[0] + 180) % 360, c[1], c[2]])
        .collect();
    turned.sort_unstable();
    let b = VoxelCloud {
        coords: turned,
        ..a.clone()
    };
    let other = preprocess(&street(5, 20.0, 3000), &pre).unwrap();
    let describe = |m: &MinkLoc, clouds: &[VoxelCloud]| -> Vec<Vec<f32>> {
        let batch = m.batch(clouds).unwrap();
        assert_eq!(batch.len(), clouds.len());
        m.forward_t(&batch, false).unwrap().to_vec2().unwrap()
    };
    let d = describe(&pooled, &[a.clone(), b.clone(), other.clone()]);
    let e = rel_l2(&d[0], &d[1]);
    assert!(
        e < 1e-5,
        "pooled: the half turn changes the descriptor by {e}"
    );
    assert!(
        rel_l2(&d[0], &d[2]) > 1e-2,
        "pooled descriptors of two places coincide"
    );
    let d = describe(&plain, &[a.clone(), b]);
    let e = rel_l2(&d[0], &d[1]);
    assert!(
        e > 1e-3,
        "plain network unexpectedly half-turn invariant ({e})"
    );
    // train mode (batch statistics over the clouds and their copies) gives gradients to p
    let batch = pooled.batch(&[a.clone(), other]).unwrap();
    assert!(batch.half_turned());
    let loss = pooled.forward_t(&batch, true).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let p = vars(&varmap)
        .into_iter()
        .find(|(n, _)| n == "pooling.pooling.p")
        .unwrap()
        .1;
    assert!(grads.get(p.as_tensor()).is_some(), "no gradient for GeM p");
    // a batch of the other kind is refused
    let plain_batch = MinkLocBatch::new(std::slice::from_ref(&a)).unwrap();
    assert!(matches!(
        pooled.forward_t(&plain_batch, false),
        Err(LidarNetError::Batch(m)) if m.contains("half-turn")
    ));
    assert!(matches!(
        plain.forward_t(&batch, false),
        Err(LidarNetError::Batch(_))
    ));
    let open = VoxelCloud {
        x_period: None,
        ..a
    };
    assert!(matches!(
        MinkLocBatch::with_half_turns(&[open]),
        Err(LidarNetError::Batch(m)) if m.contains("even number")
    ));
}
