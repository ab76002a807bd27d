//! Localise radar (or LiDAR) scan files against a map folder with the run that built it.
//!
//! ```sh
//! cargo xtask build-map --run RUN --data-root D --dataset mulran --sequence KAIST01 --out MAP
//! cargo run --release --example localize -- RUN MAP D/KAIST02/polar/<t>.png [...]
//! ```

use anyhow::Context;
use radarloc::{Localizer, Map};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: localize RUN_DIR MAP_DIR SCAN...";
    let run = args.next().context(usage)?;
    let map_dir = args.next().context(usage)?;
    let scans: Vec<String> = args.collect();
    anyhow::ensure!(!scans.is_empty(), "{usage}");

    let localizer = Localizer::from_run(&run)?;
    let map = Map::load(&map_dir)?;
    map.check_localizer(&localizer)?;
    for path in &scans {
        let descriptor = localizer.describe(&localizer.read_scan(path)?)?;
        println!("{path}");
        for m in map.nearest(&descriptor, 5)? {
            println!(
                "  {}. map scan {} at ({:.1}, {:.1}) m, descriptor distance {:.4}",
                m.rank, m.pose.timestamp, m.pose.x, m.pose.y, m.distance
            );
        }
    }
    Ok(())
}
