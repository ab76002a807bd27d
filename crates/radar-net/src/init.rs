//! Seeded initialisers of the radar networks (candle's CPU RNG cannot be seeded): the
//! weights of a fresh RadarLoc or VGG-16/NetVLAD, and NetVLAD's data-driven centroids.

use candle_core::{Device, ModuleT, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use crate::netvlad::l2_normalize;
use crate::{is_buffer, NetVlad, RadarNetError, Result, Vgg16NetVlad};

fn find<'a>(vars: &'a [(String, Var)], name: &'static str) -> Result<&'a Var> {
    vars.iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v)
        .ok_or_else(|| RadarNetError::Config {
            field: name,
            reason: "the network has no such variable".into(),
        })
}

fn set(var: &Var, values: Vec<f32>) -> Result<()> {
    let t = Tensor::from_vec(values, var.dims(), &Device::Cpu)?;
    Ok(var.set(&t)?)
}

/// Redraws the variables of a fresh RadarLoc or VGG-16/NetVLAD (`vars` sorted by name, as
/// a `VarMap` lists them) from a seeded RNG: conv weights ~ N(0, 2 / fan_out) as the
/// networks' own initialiser, ECA weights ~ U(±1/√k), the VGG projection ~ U(±1/√fan_in)
/// (PyTorch's `Linear`) with a zero bias, NetVLAD centroids random non-negative unit
/// vectors (the statistics of ReLU'd, L2-normalised local descriptors) with the soft
/// assignment derived from them at sharpness `assignment_alpha`. Constants (BN, GeM p) keep
/// their built values.
pub fn seeded_init(vars: &[(String, Var)], seed: u64, assignment_alpha: f64) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(99);
    let normal = |std: f64| {
        Normal::new(0.0, std).map_err(|e| RadarNetError::Config {
            field: "init std",
            reason: e.to_string(),
        })
    };
    let mut centroids = None;
    for (name, var) in vars {
        let dims = var.dims().to_vec();
        let n = var.elem_count();
        let values: Option<Vec<f32>> = match dims.as_slice() {
            [co, _, kh, kw] if name.ends_with("weight") => {
                let d = normal((2.0 / (co * kh * kw) as f64).sqrt())?;
                Some((0..n).map(|_| d.sample(&mut rng) as f32).collect())
            }
            [1, 1, k] if name.ends_with("weight") => {
                let b = 1.0 / (*k as f64).sqrt();
                Some((0..n).map(|_| rng.random_range(-b..b) as f32).collect())
            }
            [k, d] if name == "netvlad.centroids" => {
                let unit = normal(1.0)?;
                let mut v = Vec::with_capacity(n);
                for _ in 0..*k {
                    let row: Vec<f64> = (0..*d).map(|_| unit.sample(&mut rng).abs()).collect();
                    let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
                    v.extend(row.iter().map(|x| (x / norm) as f32));
                }
                centroids = Some(var.clone());
                Some(v)
            }
            [_, fan_in] if name == "projection.weight" => {
                let b = 1.0 / (*fan_in as f64).sqrt();
                Some((0..n).map(|_| rng.random_range(-b..b) as f32).collect())
            }
            // A zero bias: a random one would dominate the tiny initial variation of the
            // projected NetVLAD vectors and collapse every descriptor onto it.
            [_] if name == "projection.bias" => Some(vec![0.0; n]),
            _ => None,
        };
        if let Some(v) = values {
            set(var, v)?;
        }
    }
    if let Some(c) = centroids {
        let (w, b) = NetVlad::assignment_from_centroids(c.as_tensor(), assignment_alpha)?;
        find(vars, "netvlad.conv.weight")?.set(&w)?;
        find(vars, "netvlad.conv.bias")?.set(&b)?;
    }
    Ok(())
}

/// k-means centres of `rows` vectors of dimension `dim` (`data` row-major): 10 Lloyd
/// iterations from `k` distinct random rows. Returns the centres (row-major) and the mean
/// over rows of d²₂ − d²₁, the squared-distance gap between each row's two nearest centres.
pub fn kmeans(data: &[f32], dim: usize, k: usize, seed: u64) -> Result<(Vec<f32>, f64)> {
    let rows = data.len() / dim.max(1);
    if dim == 0 || k == 0 || rows < k || data.len() != rows * dim {
        return Err(RadarNetError::Config {
            field: "kmeans",
            reason: format!("{rows} rows of dimension {dim} for {k} clusters"),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(98);
    let row = |i: usize| &data[i * dim..(i + 1) * dim];
    let mut picked: Vec<usize> = Vec::with_capacity(k);
    while picked.len() < k {
        let i = rng.random_range(0..rows);
        if !picked.contains(&i) {
            picked.push(i);
        }
    }
    let mut c: Vec<f32> = picked.iter().flat_map(|&i| row(i).to_vec()).collect();
    let d2 = |a: &[f32], b: &[f32]| -> f64 {
        a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum()
    };
    let nearest_two = |c: &[f32], x: &[f32]| -> (usize, f64, f64) {
        let (mut best, mut d1, mut dd2) = (0, f64::INFINITY, f64::INFINITY);
        for j in 0..k {
            let dist = d2(&c[j * dim..(j + 1) * dim], x);
            if dist < d1 {
                dd2 = d1;
                d1 = dist;
                best = j;
            } else if dist < dd2 {
                dd2 = dist;
            }
        }
        (best, d1, dd2)
    };
    for _ in 0..10 {
        let assign: Vec<usize> = (0..rows)
            .into_par_iter()
            .map(|i| nearest_two(&c, row(i)).0)
            .collect();
        let mut sum = vec![0.0f64; k * dim];
        let mut cnt = vec![0usize; k];
        for (i, &j) in assign.iter().enumerate() {
            cnt[j] += 1;
            for (s, v) in sum[j * dim..(j + 1) * dim].iter_mut().zip(row(i)) {
                *s += f64::from(*v);
            }
        }
        for j in 0..k {
            if cnt[j] > 0 {
                for (cv, s) in c[j * dim..(j + 1) * dim]
                    .iter_mut()
                    .zip(&sum[j * dim..(j + 1) * dim])
                {
                    *cv = (*s / cnt[j] as f64) as f32;
                }
            }
        }
    }
    let gap: f64 = (0..rows)
        .into_par_iter()
        .map(|i| {
            let (_, a, b) = nearest_two(&c, row(i));
            b - a
        })
        .sum();
    Ok((c, gap / rows as f64))
}

/// NetVLAD's data-driven initialisation of a VGG-16/NetVLAD: the centroids are k-means
/// centres ([`kmeans`]) of the trunk's local descriptors of the image batch `x` (batch
/// statistics; the BN running statistics are restored afterwards), the assignment
/// sharpness α is NetVLAD's rule `−ln(0.01) / mean(d²₂ − d²₁)`, and the assignment is
/// derived from both. Returns the number of local descriptors and α, or `None` (random
/// centroids kept) when the batch has fewer local descriptors than clusters.
pub fn init_netvlad_from_images(
    net: &Vgg16NetVlad,
    vars: &[(String, Var)],
    x: &Tensor,
    seed: u64,
) -> Result<Option<(usize, f64)>> {
    let mut saved = Vec::new();
    for (name, v) in vars {
        if is_buffer(name) {
            saved.push((v.clone(), v.as_tensor().copy()?));
        }
    }
    let f = net.trunk().forward_t(x, true)?;
    for (v, t) in &saved {
        v.set(t)?;
    }
    let (b, d, h, w) = f.dims4()?;
    let mut xs = f
        .reshape((b, d, h * w))?
        .transpose(1, 2)?
        .contiguous()?
        .reshape((b * h * w, d))?;
    if net.config().normalize_input {
        xs = l2_normalize(&xs, 1)?;
    }
    let data: Vec<f32> = xs.flatten_all()?.to_vec1()?;
    let k = net.config().clusters;
    let rows = b * h * w;
    if rows < k {
        return Ok(None);
    }
    let (c, mean_gap) = kmeans(&data, d, k, seed)?;
    let alpha = if mean_gap > 1e-12 && k > 1 {
        -(0.01f64).ln() / mean_gap
    } else {
        net.config().assignment_alpha
    };
    let ct = Tensor::from_vec(c, (k, d), &Device::Cpu)?;
    let (wt, bt) = NetVlad::assignment_from_centroids(&ct, alpha)?;
    find(vars, "netvlad.centroids")?.set(&ct)?;
    find(vars, "netvlad.conv.weight")?.set(&wt)?;
    find(vars, "netvlad.conv.bias")?.set(&bt)?;
    Ok(Some((rows, alpha)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kmeans_finds_separated_clusters() {
        // Two tight clusters in 2-D, 40 points each: Lloyd's iterations find both from any
        // two distinct starting rows.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let centres = [[0.0f32, 0.0], [10.0, 0.0]];
        let mut data = Vec::new();
        for i in 0..80 {
            let c = centres[i % 2];
            data.push(c[0] + rng.random_range(-0.1..0.1));
            data.push(c[1] + rng.random_range(-0.1..0.1));
        }
        for seed in 0..8 {
            let (c, gap) = kmeans(&data, 2, 2, seed).unwrap();
            for want in centres {
                let best = (0..2)
                    .map(|j| (c[2 * j] - want[0]).abs() + (c[2 * j + 1] - want[1]).abs())
                    .fold(f32::INFINITY, f32::min);
                assert!(best < 0.1, "seed {seed}: {want:?} not found in {c:?}");
            }
            // The other centre is 10 m away: a gap of ≈ 100 in squared distance.
            assert!(gap > 90.0, "seed {seed}: {gap}");
        }
        assert!(kmeans(&data, 2, 100, 7).is_err());
    }
}
