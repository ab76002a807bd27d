//! `cargo run --release -p radarloc-sim --example png_levels -- SCAN.png`: size and encode
//! time of one raw polar PNG at several deflate settings (why the writer uses `Fast`).
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use std::time::Instant;
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let img = image::open(&path).unwrap().to_luma8();
    let (w, h) = img.dimensions();
    for (name, c, f) in [
        (
            "L1 adaptive",
            CompressionType::Level(1),
            FilterType::Adaptive,
        ),
        (
            "L2 adaptive",
            CompressionType::Level(2),
            FilterType::Adaptive,
        ),
        (
            "L3 adaptive",
            CompressionType::Level(3),
            FilterType::Adaptive,
        ),
        (
            "L4 adaptive",
            CompressionType::Level(4),
            FilterType::Adaptive,
        ),
        (
            "L6 adaptive",
            CompressionType::Level(6),
            FilterType::Adaptive,
        ),
        ("fast adaptive", CompressionType::Fast, FilterType::Adaptive),
        ("fast sub", CompressionType::Fast, FilterType::Sub),
        ("fast up", CompressionType::Fast, FilterType::Up),
        ("fast paeth", CompressionType::Fast, FilterType::Paeth),
        ("fast avg", CompressionType::Fast, FilterType::Avg),
        ("fast none", CompressionType::Fast, FilterType::NoFilter),
        ("L4 sub", CompressionType::Level(4), FilterType::Sub),
        ("L4 none", CompressionType::Level(4), FilterType::NoFilter),
    ] {
        let t = Instant::now();
        let mut size = 0;
        for _ in 0..5 {
            let mut buf = Vec::new();
            PngEncoder::new_with_quality(&mut buf, c, f)
                .write_image(img.as_raw(), w, h, ExtendedColorType::L8)
                .unwrap();
            size = buf.len();
        }
        println!(
            "{name}: {size} B, {:.1} ms",
            t.elapsed().as_secs_f64() * 200.0
        );
    }
}
