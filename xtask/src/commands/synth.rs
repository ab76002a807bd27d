//! `cargo xtask synth`: generate the synthetic world in the real MulRan / RobotCar formats.

use std::path::PathBuf;

use radarloc_experiments::synth::{Preset, Scale, Sensors, SynthConfig};

/// Arguments of `synth`.
#[derive(clap::Args)]
pub struct Args {
    /// Preset: sejong, kaist, riverside, robotcar, a comma-separated list, or all.
    #[arg(long)]
    preset: String,
    /// Output folder (sequence / traversal folders and synth.json are written into it).
    #[arg(long)]
    out: PathBuf,
    /// Amount of data: tiny (seconds, tests), small (the main job's default), paper.
    #[arg(long, default_value = "small")]
    scale: String,
    /// Master seed of the world, trajectories and sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sensors to write: radar, oxford (MulRan polar_oxford_form), lidar (Ouster), velodyne
    /// (RobotCar), all. Default: radar,lidar.
    #[arg(long, default_value = "radar,lidar")]
    sensors: String,
    /// Also write preview PNGs (Cartesian radar, LiDAR top view, trajectory map) to OUT/preview/.
    #[arg(long)]
    preview: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = SynthConfig {
        presets: Preset::parse_list(&args.preset)?,
        scale: Scale::parse(&args.scale)?,
        seed: args.seed,
        sensors: Sensors::parse(&args.sensors)?,
        preview: args.preview,
        ..SynthConfig::default()
    };
    radarloc_experiments::synth::run(&cfg, &args.out)?;
    Ok(())
}
