//! Voxel and kernel-map pair counts of every conv of the MinkLoc-style trunk on the peers'
//! voxelised scans (`data/` of the peer data folder, see `radarloc-fixtures`) against the
//! independent numpy counts in `expected_counts.json` (cross-checked there against spconv's
//! maps).

#[path = "../benches/trunk.rs"]
mod trunk;

use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use ndarray::Array2;
use radarloc_sparse::{CoordinateSet, SparseTensor};

#[test]
fn trunk_pair_counts_match_the_peers_numpy_counts() -> Result<()> {
    let Some(dir) = radarloc_fixtures::require_peer("data") else {
        return Ok(());
    };
    let coords: Array2<i32> = ndarray_npy::read_npy(dir.join("coords_b8.npy"))?;
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected_counts.json"))?)?;
    let vm = VarMap::new();
    let vb = radarloc_fixtures::seeded::var_builder(&vm, 0, DType::F32, &Device::Cpu);
    let net = trunk::Trunk::new(&vb)?;
    for b in [1usize, 8] {
        let rows: Vec<[i32; 4]> = coords
            .rows()
            .into_iter()
            .filter(|r| (r[0] as usize) < b)
            .map(|r| [r[0], r[1], r[2], r[3]])
            .collect();
        let n = rows.len();
        let set = CoordinateSet::new(rows, b)?;
        let x = SparseTensor::new(set, Tensor::ones((n, 1), DType::F32, &Device::Cpu)?)?;
        let mut stats = Vec::new();
        let d = net.forward(&x, false, Some(&mut stats))?;
        assert_eq!(d.dims(), &[b, 256]);
        let e = &expected[b.to_string()];
        let layers = e["trunk_layers"].as_array().context("trunk_layers")?;
        assert_eq!(stats.len(), layers.len());
        for (s, l) in stats.iter().zip(layers) {
            assert_eq!(s.name, l["name"].as_str().unwrap_or_default());
            for (got, key) in [
                (s.pairs, "pairs"),
                (s.n_in, "n_in"),
                (s.n_out, "n_out"),
                (s.cin, "cin"),
                (s.cout, "cout"),
            ] {
                assert_eq!(
                    Some(got as u64),
                    l[key].as_u64(),
                    "batch {b} {} {key}",
                    s.name
                );
            }
        }
        let flops: u64 = stats.iter().map(|s| s.flops()).sum();
        assert_eq!(Some(flops), e["trunk_flops_fwd"].as_u64());
    }
    Ok(())
}
