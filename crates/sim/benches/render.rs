//! Generation throughput: one radar sweep (MulRan and RobotCar layouts), one Ouster
//! revolution, and a radar scan's PNG encoding, on the `kaist` world at `small` scale.
//!
//! `cargo bench -p radarloc-sim --bench render`

use criterion::{criterion_group, criterion_main, Criterion};
use radarloc_sim::lidar::{LidarDay, LidarModel};
use radarloc_sim::radar::RadarDay;
use radarloc_sim::{day_raster, plan_sequence, presets, radar_model, Preset, Scale, SynthConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn bench(c: &mut Criterion) {
    let cfg = SynthConfig {
        presets: vec![Preset::Kaist],
        scale: Scale::Small,
        ..SynthConfig::default()
    };
    let scene = presets::build_scene(presets::spec(Preset::Kaist), Scale::Small, 0);
    let plan = plan_sequence(&scene, 0, &cfg);
    let raster = day_raster(&scene, 0, 0);
    let start = plan.radar_starts[plan.radar_starts.len() / 2];
    let day = RadarDay {
        gain: 1.0,
        noise: 1.0,
    };
    let mut g = c.benchmark_group("sim");
    g.sample_size(10);
    for preset in [Preset::Kaist, Preset::Robotcar] {
        let model = radar_model(&cfg, preset);
        g.bench_function(format!("radar_scan_{}", preset.name()), |b| {
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            b.iter(|| model.render(&raster, &plan.timeline, plan.t0_ns, start, day, &mut rng))
        });
    }
    let one = SynthConfig {
        radar: radarloc_sim::RadarConfig {
            sub_rays: 1,
            ..Default::default()
        },
        ..cfg.clone()
    };
    let model1 = radar_model(&one, Preset::Kaist);
    g.bench_function("radar_scan_kaist_one_subray", |b| {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        b.iter(|| model1.render(&raster, &plan.timeline, plan.t0_ns, start, day, &mut rng))
    });
    let model = radar_model(&cfg, Preset::Kaist);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let scan = model.render(&raster, &plan.timeline, plan.t0_ns, start, day, &mut rng);
    let dir = tempfile::tempdir().unwrap();
    g.bench_function("radar_png_write", |b| {
        b.iter(|| {
            radarloc_sim::writer::write_mulran_polar(&dir.path().join("s.png"), &scan).unwrap()
        })
    });
    let lidar = LidarModel::new(&cfg.lidar);
    let lday = LidarDay {
        noise: 1.0,
        dropout: 0.02,
    };
    g.bench_function("ouster_scan", |b| {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        b.iter(|| lidar.render(&raster, &plan.timeline, plan.t0_ns, start, lday, &mut rng))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
