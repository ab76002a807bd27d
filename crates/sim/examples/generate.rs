//! `cargo run --release -p radarloc-sim --example generate -- PRESETS SCALE OUT [SENSORS] [SEED]`:
//! the generator without the experiments crate (for quick looks; the CLI is `cargo xtask synth`).

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.to_string());
    let cfg = radarloc_sim::SynthConfig {
        presets: radarloc_sim::Preset::parse_list(&get(0, "all"))?,
        scale: radarloc_sim::Scale::parse(&get(1, "tiny"))?,
        sensors: radarloc_sim::Sensors::parse(&get(3, "radar,lidar"))?,
        seed: get(4, "0").parse()?,
        preview: true,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let m = radarloc_sim::generate(
        &cfg,
        std::path::Path::new(&get(2, "/tmp/synth")),
        &radarloc_sim::NoProgress,
    )?;
    let radar: usize = m.sequences.iter().map(|s| s.radar_scans).sum();
    let lidar: usize = m.sequences.iter().map(|s| s.lidar_scans).sum();
    println!(
        "{radar} radar + {lidar} lidar scans in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    for s in &m.sequences {
        println!(
            "{:<40} {:>6} radar {:>6} lidar {:>7.1} s {:>7.0} m",
            s.name, s.radar_scans, s.lidar_scans, s.duration_s, s.route_length_m
        );
    }
    Ok(())
}
