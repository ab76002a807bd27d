//! Pair batch sampler and Adam / schedule tests.

use candle_core::{Device, Tensor, Var};
use radarloc_metric::{
    Adam, AdamConfig, BatchSamplerConfig, MultiStepConfig, PairBatchSampler, PlaceTuples,
    SamplerState,
};

/// `n` readings every 2 m along a line: positives within 5 m, non-negatives within 20 m.
fn line(n: usize) -> PlaceTuples {
    let x: Vec<f64> = (0..n).map(|i| i as f64 * 2.0).collect();
    let mut pos = vec![Vec::new(); n];
    let mut nn = vec![Vec::new(); n];
    for i in 0..n {
        for j in 0..n {
            let d = (x[i] - x[j]).abs();
            if i != j && d <= 5.0 {
                pos[i].push(j as u32);
            }
            if d <= 20.0 {
                nn[i].push(j as u32);
            }
        }
    }
    PlaceTuples::new(pos, nn).unwrap()
}

#[test]
fn batches_are_pairs_with_no_cross_pair_non_negatives() {
    let tuples = line(600);
    let cfg = BatchSamplerConfig {
        batch_size: 16,
        ..BatchSamplerConfig::default()
    };
    let mut s = PairBatchSampler::new(cfg, 3).unwrap();
    let batches = s.epoch_batches(&tuples).unwrap();
    assert!(batches.len() >= 10, "{} batches", batches.len());
    let mut firsts = std::collections::HashSet::new();
    let mut covered = 0;
    for b in &batches {
        assert!(
            b.len() >= 4 && b.len() <= 16 && b.len() % 2 == 0,
            "size {}",
            b.len()
        );
        for pair in b.chunks(2) {
            assert!(
                tuples.is_positive(pair[0], pair[1]),
                "{pair:?} not positives"
            );
            assert!(
                firsts.insert(pair[0]),
                "{} used twice as an anchor",
                pair[0]
            );
        }
        for (i, &x) in b.iter().enumerate() {
            for (j, &y) in b.iter().enumerate() {
                if i / 2 != j / 2 {
                    assert!(
                        !tuples.is_non_negative(x, y),
                        "{x} and {y} in one batch, different pairs"
                    );
                }
            }
        }
        covered += b.len();
    }
    // Most of the set is used in an epoch.
    assert!(
        covered as f64 > 0.7 * 600.0,
        "only {covered} elements in the batches"
    );
    // The masks of such a batch: exactly one positive per element.
    let m = tuples.batch_masks(&batches[0]).unwrap();
    for a in 0..m.len() {
        assert_eq!((0..m.len()).filter(|&b| m.positive(a, b)).count(), 1);
        assert_eq!(
            (0..m.len()).filter(|&b| m.negative(a, b)).count(),
            m.len() - 2
        );
    }
}

#[test]
fn sampler_is_seeded_and_resumes_exactly() {
    let tuples = line(300);
    let cfg = BatchSamplerConfig {
        batch_size: 8,
        ..BatchSamplerConfig::default()
    };
    let mut a = PairBatchSampler::new(cfg, 11).unwrap();
    let mut b = PairBatchSampler::new(cfg, 11).unwrap();
    let mut c = PairBatchSampler::new(cfg, 12).unwrap();
    let ea = a.epoch_batches(&tuples).unwrap();
    assert_eq!(ea, b.epoch_batches(&tuples).unwrap());
    assert_ne!(ea, c.epoch_batches(&tuples).unwrap());
    a.end_epoch(0.1);
    let json = serde_json::to_string(&a.state()).unwrap();
    let state: SamplerState = serde_json::from_str(&json).unwrap();
    let mut resumed = PairBatchSampler::from_state(cfg, &state).unwrap();
    assert_eq!(resumed.batch_size(), a.batch_size());
    let next = a.epoch_batches(&tuples).unwrap();
    assert_eq!(next, resumed.epoch_batches(&tuples).unwrap());
    assert_ne!(next, ea);
}

#[test]
fn batch_grows_by_1_4_below_threshold_up_to_the_limit() {
    let mut s = PairBatchSampler::new(BatchSamplerConfig::default(), 0).unwrap();
    assert_eq!(s.batch_size(), 32);
    assert!(!s.end_epoch(0.7)); // not below the threshold
    assert_eq!(s.batch_size(), 32);
    let mut sizes = vec![];
    while s.end_epoch(0.5) {
        sizes.push(s.batch_size());
    }
    // ⌊32·1.4⌋ = 44, ⌊44·1.4⌋ = 61 → 60 (even), 84, 117 → 116, 162, 226, 316 → 256
    assert_eq!(sizes, vec![44, 60, 84, 116, 162, 226, 256]);
    assert_eq!(s.batch_size(), 256);
    let bad = BatchSamplerConfig {
        batch_size: 7,
        ..BatchSamplerConfig::default()
    };
    assert!(PairBatchSampler::new(bad, 0).is_err());
    let bad = BatchSamplerConfig {
        batch_size_limit: 16,
        ..BatchSamplerConfig::default()
    };
    assert!(PairBatchSampler::new(bad, 0)
        .unwrap_err()
        .to_string()
        .contains("batch_size_limit"));
    let none = PlaceTuples::new(vec![vec![], vec![]], vec![vec![0], vec![1]]).unwrap();
    assert!(s.epoch_batches(&none).is_err());
}

/// Adam on `p` with the loss `0.5 · p` (gradient 0.5), lr 0.1, wd 0.1, β (0.9, 0.999).
/// Reference values computed by hand from PyTorch's formulas (see `optim.rs`):
/// step 1: g = 0.5 + 0.1·1 = 0.6, m = 0.06, v = 0.00036, p = 1 − (0.1/0.1)·0.06/0.6 = 0.9
/// step 2: g = 0.59, m = 0.113, v = 0.00070774, p = 0.80004734
/// step 3: g = 0.580005, m = 0.1597005, v = 0.00104344, p = 0.70017457
#[test]
fn adam_matches_hand_computed_pytorch_steps() {
    let p = Var::new(&[1.0f32, -2.0], &Device::Cpu).unwrap();
    let cfg = AdamConfig {
        lr: 0.1,
        weight_decay: 0.1,
        ..AdamConfig::default()
    };
    let mut adam = Adam::new(vec![("p".into(), p.clone())], cfg).unwrap();
    let c = Tensor::new(&[0.5f32, 0.5], &Device::Cpu).unwrap();
    let want = [0.9f32, 0.800_047_3, 0.700_174_6];
    for w in want {
        let loss = (p.as_tensor() * &c).unwrap().sum_all().unwrap();
        adam.step(&loss.backward().unwrap()).unwrap();
        let v = p.as_tensor().to_vec1::<f32>().unwrap();
        assert!((v[0] - w).abs() < 3e-7, "{} vs {w}", v[0]);
    }
    // AdamW would have given 1 − 0.1·0.1·1 − 0.1 = 0.89 at step 1; second element:
    // step 1 g = 0.5 − 0.2 = 0.3 → p = −2 − 0.1·sign = −2.1.
    let v = p.as_tensor().to_vec1::<f32>().unwrap();
    assert!(v[1] < -2.0);
    assert_eq!(adam.state().step, 3);
    let m = &adam.state().moments[0];
    assert!((m.m[0] - 0.159_700_47).abs() < 1e-6, "{}", m.m[0]);
    assert!((m.v[0] - 0.001_043_437_8).abs() < 1e-8, "{}", m.v[0]);
}

#[test]
fn adam_state_round_trip_continues_identically() {
    let dev = Device::Cpu;
    let run = |resume_after: Option<usize>| {
        let p = Var::new(&[0.3f32, -0.7, 1.1], &dev).unwrap();
        let mut adam = Adam::new(vec![("w".into(), p.clone())], AdamConfig::default()).unwrap();
        let target = Tensor::new(&[1.0f32, 2.0, -3.0], &dev).unwrap();
        for i in 0..6 {
            if Some(i) == resume_after {
                let state = adam.state().clone();
                let values = p.as_tensor().copy().unwrap();
                let p2 = Var::from_tensor(&values).unwrap();
                let mut fresh =
                    Adam::new(vec![("w".into(), p2.clone())], AdamConfig::default()).unwrap();
                fresh.load_state(state).unwrap();
                for _ in i..6 {
                    let loss = (p2.as_tensor() - &target)
                        .unwrap()
                        .sqr()
                        .unwrap()
                        .sum_all()
                        .unwrap();
                    fresh.step(&loss.backward().unwrap()).unwrap();
                }
                return p2.as_tensor().to_vec1::<f32>().unwrap();
            }
            let loss = (p.as_tensor() - &target)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            adam.step(&loss.backward().unwrap()).unwrap();
        }
        p.as_tensor().to_vec1::<f32>().unwrap()
    };
    let straight = run(None);
    assert_eq!(straight, run(Some(3)));
    assert_ne!(straight, vec![0.3f32, -0.7, 1.1]);
}

#[test]
fn multistep_schedule_and_config_checks() {
    let s = MultiStepConfig::default();
    assert_eq!(s.lr_at(1e-3, 0), 1e-3);
    assert_eq!(s.lr_at(1e-3, 79), 1e-3);
    assert!((s.lr_at(1e-3, 80) - 1e-4).abs() < 1e-18);
    let two = MultiStepConfig {
        milestones: vec![2, 4],
        gamma: 0.5,
    };
    assert_eq!(two.lr_at(1.0, 5), 0.25);
    assert!(AdamConfig {
        lr: -1.0,
        ..AdamConfig::default()
    }
    .validate()
    .is_err());
    let p = Var::new(&[1.0f64], &Device::Cpu).unwrap();
    let err = Adam::new(vec![("p64".into(), p)], AdamConfig::default()).unwrap_err();
    assert!(err.to_string().contains("p64"), "{err}");
}
