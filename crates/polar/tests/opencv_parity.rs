//! OpenCV `INTER_AREA` parity on the real fixture scans (`opencv/` of the fixture folder,
//! see `radarloc-fixtures`).

mod common;

use radarloc_polar::{
    decode_mulran_polar, decode_robotcar, read_downsampled, AreaResizer, DecodeConfig, PolarImage,
};

/// Compares our downsampling of `source` with OpenCV's image `name`; returns (max diff,
/// differing pixels, our sum).
fn compare(
    fx: &std::path::Path,
    source: &PolarImage<u8>,
    name: &str,
    width: usize,
    height: usize,
) -> anyhow::Result<(u8, usize, u64)> {
    let reference = read_downsampled(&fx.join("opencv").join(name), width, height)?;
    let resizer = AreaResizer::new(source.width(), source.height(), width, height)?;
    let ours = resizer.resize(source)?;
    let mut max_diff = 0u8;
    let mut differing = 0usize;
    for (&a, &b) in ours.data().iter().zip(reference.data()) {
        let d = a.abs_diff(b);
        max_diff = max_diff.max(d);
        differing += usize::from(d > 0);
    }
    let sum: u64 = ours.data().iter().map(|&v| u64::from(v)).sum();
    eprintln!(
        "{name}: max |ours - opencv| = {max_diff}, differing pixels = {differing} of {}, \
         sum ours = {sum}",
        width * height
    );
    Ok((max_diff, differing, sum))
}

fn golden_sum(fx: &std::path::Path, name: &str) -> anyhow::Result<u64> {
    let text = std::fs::read_to_string(fx.join("opencv/golden.json"))?;
    let json: serde_json::Value = serde_json::from_str(&text)?;
    json["images"][name]["sum_u8"]
        .as_u64()
        .ok_or_else(|| anyhow::anyhow!("golden.json has no sum_u8 for {name}"))
}

#[test]
fn area_downsampling_matches_opencv_on_all_fixture_images() -> anyhow::Result<()> {
    let Some(fx) = radarloc_fixtures::root() else {
        return Ok(());
    };
    let cfg = DecodeConfig::default();
    let mulran = decode_mulran_polar(&common::mulran_polar(&fx), &cfg)?.image;
    let robotcar = decode_robotcar(&common::robotcar_scan(&fx), &cfg)?.image;
    assert_eq!((mulran.width(), mulran.height()), (400, 3360));
    assert_eq!((robotcar.width(), robotcar.height()), (400, 3768));
    for (kind, stamp, w, h) in common::OPENCV_IMAGES {
        let source = if kind == "mulran" { &mulran } else { &robotcar };
        let name = common::opencv_name(kind, stamp, w, h);
        let (max_diff, differing, sum) = compare(&fx, source, &name, w, h)?;
        let golden = golden_sum(&fx, &name)?;
        assert!(max_diff <= 1, "{name}: max diff {max_diff} > 1 grey level");
        // Each differing pixel moves the sum by at most one.
        assert!(
            sum.abs_diff(golden) <= differing as u64,
            "{name}: sum {sum} vs golden {golden} with {differing} differing pixels"
        );
    }
    Ok(())
}
