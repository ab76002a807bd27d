//! Parity with spconv 2.3.8 (CPU) on two real-sized sparse convolutions: the fixture in
//! `spconv/` of the fixture folder (coordinates, weights, outputs; see `radarloc-fixtures`).
//! Output coordinates are compared as sets, features row by row: max abs error <= 1e-4.

use anyhow::{ensure, Context, Result};
use candle_core::{Device, Tensor};
use ndarray::{Array2, Array5};
use ndarray_npy::read_npy;
use radarloc_sparse::{CoordinateSet, SparseConv3d, SparseTensor};
use std::collections::HashMap;
use std::path::Path;

/// The spconv files these tests read, and the peer data of `peer_counts`.
#[test]
fn fixtures_present() {
    let mut files = vec![
        "spconv/in_coords.npy".to_string(),
        "spconv/in_feats.npy".into(),
    ];
    for prefix in ["subm_k3", "conv_k2s2"] {
        for part in ["weight", "out_coords", "out_feats"] {
            files.push(format!("spconv/{prefix}_{part}.npy"));
        }
    }
    radarloc_fixtures::assert_present(&files.iter().map(String::as_str).collect::<Vec<_>>());
    radarloc_fixtures::assert_peers_present(&["data/coords_b8.npy", "data/expected_counts.json"]);
}

fn coords4(a: &Array2<i32>) -> Result<Vec<[i32; 4]>> {
    ensure!(
        a.ncols() == 4,
        "coordinates must be [N, 4], got {:?}",
        a.shape()
    );
    Ok(a.rows()
        .into_iter()
        .map(|r| [r[0], r[1], r[2], r[3]])
        .collect())
}

/// spconv's `[C_out, kx, ky, kz, C_in]` → ours `(k³, C_in, C_out)`.
fn weight(w: &Array5<f32>) -> Result<(Tensor, usize)> {
    let s = w.shape();
    let (co, k, ci) = (s[0], s[1], s[4]);
    ensure!(s[2] == k && s[3] == k, "cubic kernels only: {s:?}");
    let mut v = vec![0f32; k * k * k * ci * co];
    for o in 0..co {
        for kx in 0..k {
            for ky in 0..k {
                for kz in 0..k {
                    for i in 0..ci {
                        v[((((kx * k + ky) * k + kz) * ci) + i) * co + o] = w[[o, kx, ky, kz, i]];
                    }
                }
            }
        }
    }
    Ok((Tensor::from_vec(v, (k * k * k, ci, co), &Device::Cpu)?, k))
}

fn check(dir: &Path, prefix: &str, stride: usize) -> Result<f32> {
    let in_c: Array2<i32> = read_npy(dir.join("in_coords.npy")).context("in_coords.npy")?;
    let in_f: Array2<f32> = read_npy(dir.join("in_feats.npy")).context("in_feats.npy")?;
    let w: Array5<f32> = read_npy(dir.join(format!("{prefix}_weight.npy")))?;
    let out_c: Array2<i32> = read_npy(dir.join(format!("{prefix}_out_coords.npy")))?;
    let out_f: Array2<f32> = read_npy(dir.join(format!("{prefix}_out_feats.npy")))?;
    let coords = coords4(&in_c)?;
    let batch = coords.iter().map(|c| c[0] + 1).max().unwrap_or(0) as usize;
    let set = CoordinateSet::new(coords, batch)?;
    let (wt, k) = weight(&w)?;
    let conv = SparseConv3d::from_weights(wt, None, k, stride)?;
    let feats = Tensor::from_slice(
        in_f.as_slice().context("contiguous features")?,
        in_f.dim(),
        &Device::Cpu,
    )?;
    let y = conv.forward(&SparseTensor::new(set, feats)?)?;
    let got = y.feats().to_vec2::<f32>()?;
    let ours: HashMap<[i32; 4], usize> = y
        .coords()
        .coords()
        .iter()
        .enumerate()
        .map(|(r, c)| (*c, r))
        .collect();
    let theirs = coords4(&out_c)?;
    ensure!(
        ours.len() == theirs.len(),
        "{prefix}: {} output voxels, spconv has {}",
        ours.len(),
        theirs.len()
    );
    let mut max_err = 0f32;
    for (j, c) in theirs.iter().enumerate() {
        let r = *ours
            .get(c)
            .with_context(|| format!("{prefix}: spconv output {c:?} missing"))?;
        for (a, b) in got[r].iter().zip(out_f.row(j)) {
            max_err = max_err.max((a - b).abs());
        }
    }
    eprintln!(
        "{prefix}: {} outputs, max abs error {max_err:e}; row 0 ours {:?} spconv {:?}",
        theirs.len(),
        &got[ours[&theirs[0]]][..3],
        out_f.row(0).iter().take(3).collect::<Vec<_>>()
    );
    Ok(max_err)
}

#[test]
fn submanifold_k3_matches_spconv() -> Result<()> {
    let Some(dir) = radarloc_fixtures::require("spconv") else {
        return Ok(());
    };
    let e = check(&dir, "subm_k3", 1)?;
    assert!(e <= 1e-4, "max abs error {e}");
    Ok(())
}

#[test]
fn strided_k2s2_matches_spconv() -> Result<()> {
    let Some(dir) = radarloc_fixtures::require("spconv") else {
        return Ok(());
    };
    let e = check(&dir, "conv_k2s2", 2)?;
    assert!(e <= 1e-4, "max abs error {e}");
    Ok(())
}
