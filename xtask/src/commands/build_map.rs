//! `cargo xtask build-map --run RUN_DIR --data-root D --dataset mulran|robotcar --sequence SEQ
//! --out MAP_DIR`: every kept reading of one sequence embedded with a run's model, as its
//! evaluation embeds them, written as a map folder (`descriptors.npy`, `poses.csv`,
//! `map.json`) for `localize`.

use std::path::PathBuf;

use anyhow::bail;
use radarloc_experiments::localizer::{Localizer, Sensor};
use radarloc_experiments::map::{Map, MapSource};

/// Arguments of `build-map`.
#[derive(clap::Args)]
pub struct Args {
    /// A train-radar (RadarLoc, VGG-16/NetVLAD) or train-lidar (MinkLoc) run folder.
    #[arg(long)]
    run: PathBuf,
    /// The data root holding the sequence.
    #[arg(long)]
    data_root: PathBuf,
    /// Layout of the data root: mulran or robotcar.
    #[arg(long)]
    dataset: String,
    /// The sequence (traversal) folder name, e.g. KAIST01.
    #[arg(long)]
    sequence: String,
    /// The sensor: radar (train-radar runs) or lidar (train-lidar runs); default: the run's.
    #[arg(long)]
    sensor: Option<String>,
    /// Only the readings inside the sequence's test regions (its evaluation set's map).
    #[arg(long)]
    within_test_regions: bool,
    /// The map folder to write.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let localizer = Localizer::from_run(&args.run)?;
    if let Some(s) = &args.sensor {
        let sensor: Sensor = s.parse()?;
        if sensor != localizer.sensor() {
            bail!(
                "--sensor {sensor}: the run {} is a {} model of {} scans",
                args.run.display(),
                localizer.info().method,
                localizer.sensor()
            );
        }
    }
    let source = MapSource {
        data_root: args.data_root,
        dataset: args.dataset.parse()?,
        sequence: args.sequence,
        within_test_regions: args.within_test_regions,
    };
    let map = Map::build(&localizer, &source, &args.out)?;
    println!(
        "map of {} ({} {} scans, {}-d {} descriptors) in {}",
        source.sequence,
        map.len(),
        map.sensor(),
        map.meta().dim,
        map.meta().model.method,
        args.out.display()
    );
    Ok(())
}
