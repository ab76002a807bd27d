//! Losses against direct loop implementations and finite differences.

use candle_core::{DType, Device, Tensor, Var};
use radarloc_metric::{
    batch_hard_triplet_loss, mine_batch_hard, truncated_smooth_ap_loss, BatchMasks, LossConfig,
    LossKind, MetricError, PlaceTuples,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Places on a line, 2 readings per place 1 m apart, places 30 m apart; place 3 has a
/// third reading 12 m away (non-negative but not positive of its place).
fn line_tuples() -> (PlaceTuples, Vec<f64>) {
    let mut x = Vec::new();
    for p in 0..5 {
        x.push(p as f64 * 30.0);
        x.push(p as f64 * 30.0 + 1.0);
    }
    x.push(3.0 * 30.0 + 12.0);
    let n = x.len();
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
    (PlaceTuples::new(pos, nn).unwrap(), x)
}

fn random_rows(n: usize, d: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| (0..d).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// The loss written as plainly as possible.
fn reference_triplet(
    rows: &[Vec<f64>],
    m: &BatchMasks,
    margin: f64,
    swap: bool,
) -> (f64, usize, usize) {
    let n = rows.len();
    let mut terms = Vec::new();
    for a in 0..n {
        let mut best_p = None;
        let mut best_n = None;
        for b in 0..n {
            let d = dist(&rows[a], &rows[b]);
            if m.positive(a, b) && best_p.is_none_or(|(_, dp)| d > dp) {
                best_p = Some((b, d));
            }
            if m.negative(a, b) && best_n.is_none_or(|(_, dn)| d < dn) {
                best_n = Some((b, d));
            }
        }
        if let (Some((p, dp)), Some((q, dn))) = (best_p, best_n) {
            let dneg = if swap {
                dn.min(dist(&rows[p], &rows[q]))
            } else {
                dn
            };
            terms.push((dp - dneg + margin).max(0.0));
        }
    }
    let active = terms.iter().filter(|&&t| t > 0.0).count();
    let loss = if active == 0 {
        0.0
    } else {
        terms.iter().sum::<f64>() / active as f64
    };
    (loss, active, terms.len())
}

fn tensor(rows: &[Vec<f64>]) -> Tensor {
    Tensor::new(rows.to_vec(), &Device::Cpu).unwrap()
}

#[test]
fn triplet_matches_direct_loop_with_and_without_swap() {
    let (tuples, _) = line_tuples();
    let batch: Vec<usize> = (0..tuples.len()).collect();
    let masks = tuples.batch_masks(&batch).unwrap();
    let mut saw_swap_difference = false;
    for seed in 0..20 {
        let rows = random_rows(batch.len(), 6, seed);
        for swap in [false, true] {
            let (loss, stats) = batch_hard_triplet_loss(&tensor(&rows), &masks, 0.2, swap).unwrap();
            let (want, active, all) = reference_triplet(&rows, &masks, 0.2, swap);
            let got = loss.to_scalar::<f64>().unwrap();
            assert!(
                (got - want).abs() < 1e-9,
                "seed {seed} swap {swap}: {got} vs {want}"
            );
            assert_eq!(stats.active_triplets, active);
            assert_eq!(stats.triplets, all);
            // every reading but the lone one (index 10, no positive) is mined
            assert_eq!(all, batch.len() - 1);
            assert!((stats.loss - want).abs() < 1e-9);
        }
        let a = reference_triplet(&rows, &masks, 0.2, false).0;
        let b = reference_triplet(&rows, &masks, 0.2, true).0;
        saw_swap_difference |= (a - b).abs() > 1e-6;
    }
    assert!(
        saw_swap_difference,
        "the swap never changed the loss: test data too easy"
    );
}

#[test]
fn triplet_statistics_are_the_mined_distances() {
    // 4 points: pairs (0, 1) and (2, 3) are positives, others negatives.
    let pos = vec![vec![1], vec![0], vec![3], vec![2]];
    let nn = vec![vec![0, 1], vec![0, 1], vec![2, 3], vec![2, 3]];
    let tuples = PlaceTuples::new(pos, nn).unwrap();
    let masks = tuples.batch_masks(&[0, 1, 2, 3]).unwrap();
    let rows = vec![
        vec![0.0, 0.0],
        vec![0.3, 0.0],
        vec![0.0, 0.45],
        vec![3.0, 4.0],
    ];
    let (loss, s) = batch_hard_triplet_loss(&tensor(&rows), &masks, 0.2, false).unwrap();
    // anchor 0: dp 0.3, dn d(0,2) = 0.45 → 0.05; anchor 1: dp 0.3, dn d(1,2) = 0.541 → 0
    // anchor 2: dp d(2,3) = 4.648, dn d(2,0) = 0.45; anchor 3: dp 4.648, dn d(3,1) = 4.826
    let d12 = (0.09f64 + 0.45 * 0.45).sqrt();
    let d23 = (9.0f64 + 3.55 * 3.55).sqrt();
    let d31 = (2.7f64 * 2.7 + 16.0).sqrt();
    let terms = [
        0.05,
        (0.3 - d12 + 0.2).max(0.0),
        d23 - 0.45 + 0.2,
        d23 - d31 + 0.2,
    ];
    assert_eq!(terms[1], 0.0);
    assert!(terms[3] > 0.01);
    let want = (terms[0] + terms[2] + terms[3]) / 3.0;
    let got = loss.to_scalar::<f64>().unwrap();
    assert!((got - want).abs() < 1e-9, "{got} vs {want} {s:?}");
    assert_eq!((s.active_triplets, s.triplets), (3, 4));
    assert!((s.active_fraction() - 0.75).abs() < 1e-12);
    assert!((s.positive_distance.min - 0.3).abs() < 1e-9);
    assert!((s.positive_distance.max - d23).abs() < 1e-9);
    assert!((s.negative_distance.min - 0.45).abs() < 1e-9);
    assert!((s.negative_distance.max - d31).abs() < 1e-9);
    assert!((s.negative_distance.mean - (0.45 + d12 + 0.45 + d31) / 4.0).abs() < 1e-9);
    let norms = [0.0, 0.3, 0.45, 5.0];
    assert!((s.mean_embedding_norm - norms.iter().sum::<f64>() / 4.0).abs() < 1e-9);
    let t = mine_batch_hard(&tensor(&rows), &masks, false).unwrap();
    assert_eq!((t[0].positive, t[0].negative), (1, 2));
    assert_eq!((t[3].positive, t[3].negative), (2, 1));
}

#[test]
fn triplet_gradient_matches_finite_differences() {
    let (tuples, _) = line_tuples();
    let batch: Vec<usize> = (0..tuples.len()).collect();
    let masks = tuples.batch_masks(&batch).unwrap();
    for swap in [false, true] {
        let rows = random_rows(batch.len(), 5, 42 + swap as u64);
        let var = Var::new(rows.clone(), &Device::Cpu).unwrap();
        let (loss, stats) = batch_hard_triplet_loss(var.as_tensor(), &masks, 0.2, swap).unwrap();
        assert!(stats.active_triplets > 0);
        let grads = loss.backward().unwrap();
        let g = grads
            .get(var.as_tensor())
            .unwrap()
            .to_vec2::<f64>()
            .unwrap();
        let h = 1e-6;
        let mut max_abs = 0.0f64;
        for i in 0..rows.len() {
            for j in 0..rows[0].len() {
                let mut plus = rows.clone();
                plus[i][j] += h;
                let mut minus = rows.clone();
                minus[i][j] -= h;
                let lp = reference_triplet(&plus, &masks, 0.2, swap).0;
                let lm = reference_triplet(&minus, &masks, 0.2, swap).0;
                let fd = (lp - lm) / (2.0 * h);
                assert!(
                    (fd - g[i][j]).abs() < 1e-5,
                    "swap {swap} [{i}][{j}]: fd {fd} vs {}",
                    g[i][j]
                );
                max_abs = max_abs.max(g[i][j].abs());
            }
        }
        assert!(max_abs > 1e-3, "gradient is all zero");
    }
}

#[test]
fn no_active_triplet_gives_zero_loss_and_zero_gradient() {
    let pos = vec![vec![1], vec![0], vec![3], vec![2]];
    let nn = vec![vec![0, 1], vec![0, 1], vec![2, 3], vec![2, 3]];
    let tuples = PlaceTuples::new(pos, nn).unwrap();
    let masks = tuples.batch_masks(&[0, 1, 2, 3]).unwrap();
    let var = Var::new(
        vec![
            vec![0.0f32, 0.0],
            vec![0.01, 0.0],
            vec![10.0, 0.0],
            vec![10.0, 0.01],
        ],
        &Device::Cpu,
    )
    .unwrap();
    let (loss, s) = batch_hard_triplet_loss(var.as_tensor(), &masks, 0.2, true).unwrap();
    assert_eq!(loss.to_scalar::<f32>().unwrap(), 0.0);
    assert_eq!((s.active_triplets, s.triplets), (0, 4));
    let g = loss.backward().unwrap();
    let g = g
        .get(var.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!(g.iter().all(|v| *v == 0.0));
}

#[test]
fn bad_embeddings_are_typed_errors() {
    let (tuples, _) = line_tuples();
    let masks = tuples.batch_masks(&[0, 1, 2, 3]).unwrap();
    let nan = Tensor::new(
        vec![
            vec![0.0f32, f32::NAN],
            vec![0.0, 1.0],
            vec![1.0, 1.0],
            vec![2.0, 0.0],
        ],
        &Device::Cpu,
    )
    .unwrap();
    let err = batch_hard_triplet_loss(&nan, &masks, 0.2, true).unwrap_err();
    assert!(
        matches!(
            err,
            MetricError::Input {
                what: "embeddings",
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("row 0"), "{err}");
    let wrong = Tensor::zeros((3, 2), DType::F32, &Device::Cpu).unwrap();
    let err = batch_hard_triplet_loss(&wrong, &masks, 0.2, true).unwrap_err();
    assert!(err.to_string().contains("3 rows"), "{err}");
    let flat = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
    assert!(batch_hard_triplet_loss(&flat, &masks, 0.2, true).is_err());
    let err = tuples.batch_masks(&[0, 99]).unwrap_err();
    assert!(err.to_string().contains("99"), "{err}");
    let err = PlaceTuples::new(vec![vec![0]], vec![vec![0]]).unwrap_err();
    assert!(err.to_string().contains("own positive"), "{err}");
    let bad = LossConfig {
        margin: f64::NAN,
        ..LossConfig::default()
    };
    assert!(bad.validate().is_err());
}

/// MinkLoc3Dv2's truncated Smooth-AP written with loops.
fn reference_smooth_ap(rows: &[Vec<f64>], m: &BatchMasks, tau: f64, k: usize) -> f64 {
    let n = rows.len();
    let s = |a: usize, b: usize| -dist(&rows[a], &rows[b]);
    let sig = |x: f64| 1.0 / (1.0 + (-x / tau).clamp(-50.0, 50.0).exp());
    let mut aps = Vec::new();
    for q in 0..n {
        let mut pos: Vec<usize> = (0..n).filter(|&z| m.positive(q, z)).collect();
        pos.sort_by(|&a, &b| s(q, b).total_cmp(&s(q, a)));
        pos.truncate(k);
        if pos.is_empty() {
            continue;
        }
        let mut sum = 0.0;
        for &p in &pos {
            let mut r_p = 1.0;
            let mut r_all = 0.0;
            for z in 0..n {
                let v = sig(s(q, z) - s(q, p));
                if m.positive(q, z) && z != p {
                    r_p += v;
                }
                if m.negative(q, z) {
                    r_all += v;
                }
            }
            sum += r_p / (r_p + r_all);
        }
        aps.push(sum / pos.len() as f64);
    }
    1.0 - aps.iter().sum::<f64>() / aps.len() as f64
}

#[test]
fn smooth_ap_matches_loop_and_finite_differences() {
    let (tuples, _) = line_tuples();
    let batch: Vec<usize> = (0..tuples.len()).collect();
    let masks = tuples.batch_masks(&batch).unwrap();
    for (seed, tau, k) in [(1u64, 0.01, 4usize), (2, 0.5, 1), (3, 0.1, 2)] {
        let rows = random_rows(batch.len(), 4, seed);
        let var = Var::new(rows.clone(), &Device::Cpu).unwrap();
        let (loss, stats) = truncated_smooth_ap_loss(var.as_tensor(), &masks, tau, k).unwrap();
        let want = reference_smooth_ap(&rows, &masks, tau, k);
        let got = loss.to_scalar::<f64>().unwrap();
        // (the 1e-12 under the square roots, amplified by 1/tau)
        assert!((got - want).abs() < 1e-7, "tau {tau}: {got} vs {want}");
        assert!(got > 0.0 && got < 1.0);
        assert_eq!(stats.triplets, batch.len() - 1); // index 10 has no positive
        if tau < 0.5 {
            continue; // steep sigmoids: finite differences are unreliable
        }
        let g = loss
            .backward()
            .unwrap()
            .get(var.as_tensor())
            .unwrap()
            .to_vec2::<f64>()
            .unwrap();
        let h = 1e-6;
        for i in 0..rows.len() {
            for j in 0..rows[0].len() {
                let mut p = rows.clone();
                p[i][j] += h;
                let mut mi = rows.clone();
                mi[i][j] -= h;
                let fd = (reference_smooth_ap(&p, &masks, tau, k)
                    - reference_smooth_ap(&mi, &masks, tau, k))
                    / (2.0 * h);
                assert!(
                    (fd - g[i][j]).abs() < 1e-6,
                    "[{i}][{j}] fd {fd} vs {}",
                    g[i][j]
                );
            }
        }
    }
    // Through the config switch.
    let cfg = LossConfig {
        kind: LossKind::TruncatedSmoothAp,
        tau: 0.5,
        positives_per_query: 1,
        ..LossConfig::default()
    };
    let rows = random_rows(batch.len(), 4, 2);
    let (l, _) = cfg.compute(&tensor(&rows), &masks).unwrap();
    assert!(
        (l.to_scalar::<f64>().unwrap() - reference_smooth_ap(&rows, &masks, 0.5, 1)).abs() < 1e-7
    );
}
