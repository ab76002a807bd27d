//! The four preset worlds: where they lie, which route they drive and what stands beside it.
//!
//! Every preset is a list of waypoints in its real coordinate frame (UTM easting/northing for
//! the MulRan presets, easting/northing of the Oxford grid for RobotCar), a [`Layout`] of
//! object densities (several along the route for the mixed Sejong world) and timing data.
//! The `sejong` route starts just outside the first published Sejong test circle and drives
//! through it; `paper` scale visits all four circles. The `robotcar` route crosses three of
//! the four published RobotCar circles.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{Preset, Scale};
use crate::trajectory::Route;
use crate::world::{Material, Object, Presence, Shape};

/// Object densities and sizes of one kind of area.
#[derive(Clone, Debug)]
pub struct Layout {
    /// Half width of the main road, metres.
    pub road_half: f64,
    /// Probability that a frontage slot holds a building.
    pub building_prob: f64,
    pub setback: (f64, f64),
    pub frontage: (f64, f64),
    pub depth: (f64, f64),
    pub height: (f64, f64),
    pub gap: (f64, f64),
    /// Rows of buildings behind each other.
    pub rows: usize,
    /// Street trees: spacing range and probability per slot (exact spacing when `regular`).
    pub tree_spacing: (f64, f64),
    pub tree_prob: f64,
    pub regular: bool,
    /// Street-light spacing (0 = none).
    pub pole_spacing: f64,
    /// Probability that a 40 m stretch of the property line is fenced / walled.
    pub fence_prob: f64,
    /// Probability that a 40 m stretch of kerb is a parking lane.
    pub parking_prob: f64,
    /// Off-road blocks per km of route and their distance range from it.
    pub far_blocks_per_km: f64,
    pub far_range: (f64, f64),
    /// Tree clusters per km of route (parks, fields).
    pub groves_per_km: f64,
    /// Side streets: spacing range (0 = none).
    pub side_road_spacing: (f64, f64),
    /// Street clutter (bins, signs; some move between days) per km.
    pub clutter_per_km: f64,
    /// Objects present on one day only (containers, road works) per km.
    pub one_day_per_km: f64,
    /// Terrain reflectivity: base and random spread.
    pub terrain: (u8, u8),
    /// Reflectivity added at the strongest terrain patches (vegetation, rubble).
    pub patches: f32,
    /// Share of the patch pattern that changes from day to day (0 = all static).
    pub patch_day: f32,
}

/// A preset's world description.
#[derive(Clone, Debug)]
pub struct PresetSpec {
    pub preset: Preset,
    /// Local-frame origin in the real frame (easting, northing).
    pub origin: [f64; 2],
    /// Route waypoints in the real frame (easting, northing).
    pub waypoints: Vec<[f64; 2]>,
    /// Wiggle of the legs (amplitude, wavelength) and corner smoothing, metres.
    pub wiggle: (f64, f64),
    pub smooth_m: f64,
    /// Zones along the route: `(from arc length, layout)`; the first starts at 0.
    pub zones: Vec<(f64, Layout)>,
    /// Water beside the route: side (+1 left, -1 right), arc-length range.
    pub water: Option<(f64, f64, f64)>,
    /// Bridges across the water every this many metres (0 = none).
    pub bridge_spacing: f64,
    /// The query traversal's stretch in the opposite direction (other lane): where it
    /// starts and how long it is, as fractions of the driven route (at most 400 m), or of
    /// its first `reverse_within_m` metres when given.
    pub reverse: (f64, f64),
    /// See `reverse`.
    pub reverse_within_m: Option<f64>,
    /// Route part driven at `tiny` / `small` scale: (start, length) in metres.
    pub tiny: (f64, f64),
    pub small: (f64, f64),
    /// Route part driven at `small` scale for an evaluation-only world
    /// ([`crate::SynthConfig::evaluation_only`]; default: `small`): a preset whose `small`
    /// route also holds training road drives its evaluated part only.
    pub small_eval: Option<(f64, f64)>,
    /// Cruise speed, m/s.
    pub cruise: f64,
    /// Start of each traversal, Unix nanoseconds.
    pub start_ns: [i64; 2],
    /// Ground altitude, metres.
    pub altitude: f64,
}

fn urban() -> Layout {
    Layout {
        road_half: 7.0,
        building_prob: 0.8,
        setback: (2.0, 8.0),
        frontage: (14.0, 40.0),
        depth: (12.0, 30.0),
        height: (8.0, 45.0),
        gap: (4.0, 20.0),
        rows: 2,
        tree_spacing: (7.0, 14.0),
        tree_prob: 0.6,
        regular: false,
        pole_spacing: 32.0,
        fence_prob: 0.35,
        parking_prob: 0.4,
        far_blocks_per_km: 112.5,
        far_range: (30.0, 195.0),
        groves_per_km: 3.0,
        side_road_spacing: (90.0, 220.0),
        clutter_per_km: 25.0,
        one_day_per_km: 3.0,
        terrain: (28, 28),
        patches: 100.0,
        patch_day: 0.25,
    }
}

fn suburban() -> Layout {
    Layout {
        road_half: 7.5,
        building_prob: 0.35,
        setback: (6.0, 25.0),
        frontage: (12.0, 30.0),
        depth: (10.0, 20.0),
        height: (5.0, 15.0),
        gap: (10.0, 50.0),
        rows: 1,
        tree_spacing: (8.0, 20.0),
        tree_prob: 0.55,
        regular: false,
        pole_spacing: 40.0,
        fence_prob: 0.3,
        parking_prob: 0.15,
        far_blocks_per_km: 55.0,
        far_range: (30.0, 195.0),
        groves_per_km: 10.0,
        side_road_spacing: (150.0, 400.0),
        clutter_per_km: 10.0,
        one_day_per_km: 2.0,
        terrain: (30, 30),
        patches: 100.0,
        patch_day: 0.25,
    }
}

fn campus() -> Layout {
    Layout {
        road_half: 6.0,
        building_prob: 0.85,
        setback: (4.0, 15.0),
        frontage: (20.0, 60.0),
        depth: (15.0, 40.0),
        height: (10.0, 30.0),
        gap: (6.0, 25.0),
        rows: 2,
        tree_spacing: (6.0, 16.0),
        tree_prob: 0.4,
        regular: false,
        pole_spacing: 28.0,
        fence_prob: 0.25,
        parking_prob: 0.45,
        far_blocks_per_km: 137.5,
        far_range: (30.0, 195.0),
        groves_per_km: 8.0,
        side_road_spacing: (70.0, 160.0),
        clutter_per_km: 30.0,
        one_day_per_km: 3.0,
        terrain: (30, 30),
        patches: 100.0,
        patch_day: 0.25,
    }
}

fn river() -> Layout {
    Layout {
        road_half: 7.0,
        building_prob: 0.03,
        setback: (25.0, 40.0),
        frontage: (20.0, 20.0),
        depth: (12.0, 12.0),
        height: (9.0, 11.0),
        gap: (130.0, 130.0),
        rows: 1,
        tree_spacing: (10.0, 10.0),
        tree_prob: 1.0,
        regular: true,
        pole_spacing: 30.0,
        fence_prob: 1.0,
        parking_prob: 0.0,
        far_blocks_per_km: 3.0,
        far_range: (90.0, 190.0),
        groves_per_km: 1.0,
        side_road_spacing: (600.0, 900.0),
        clutter_per_km: 1.0,
        one_day_per_km: 2.0,
        terrain: (20, 12),
        patches: 5.0,
        patch_day: 0.6,
    }
}

/// Sejong's new-town districts: wide roads lined by apartment slabs of nearly one size at
/// nearly one spacing, regular street trees: varied but partly repetitive.
fn newtown() -> Layout {
    Layout {
        road_half: 9.0,
        building_prob: 0.85,
        setback: (10.0, 11.0),
        frontage: (30.0, 31.0),
        depth: (15.0, 16.0),
        height: (35.0, 60.0),
        gap: (23.0, 25.0),
        rows: 2,
        tree_spacing: (9.0, 9.0),
        tree_prob: 0.9,
        regular: true,
        pole_spacing: 30.0,
        fence_prob: 0.5,
        parking_prob: 0.2,
        far_blocks_per_km: 80.0,
        far_range: (40.0, 195.0),
        groves_per_km: 3.0,
        side_road_spacing: (200.0, 280.0),
        clutter_per_km: 10.0,
        one_day_per_km: 2.0,
        terrain: (28, 24),
        patches: 40.0,
        patch_day: 0.4,
    }
}

fn city() -> Layout {
    Layout {
        road_half: 5.5,
        building_prob: 0.95,
        setback: (2.5, 4.0),
        frontage: (8.0, 25.0),
        depth: (10.0, 25.0),
        height: (9.0, 22.0),
        gap: (0.5, 4.0),
        rows: 2,
        tree_spacing: (8.0, 20.0),
        tree_prob: 0.3,
        regular: false,
        pole_spacing: 30.0,
        fence_prob: 0.15,
        parking_prob: 0.5,
        far_blocks_per_km: 150.0,
        far_range: (30.0, 165.0),
        groves_per_km: 1.0,
        side_road_spacing: (60.0, 140.0),
        clutter_per_km: 35.0,
        one_day_per_km: 4.0,
        terrain: (26, 26),
        patches: 100.0,
        patch_day: 0.25,
    }
}

/// Nanoseconds of a UTC date-time (no leap seconds; enough for 2019).
const fn unix_ns(days_since_epoch: i64, h: i64, m: i64, s: i64) -> i64 {
    ((days_since_epoch * 86_400) + h * 3600 + m * 60 + s) * 1_000_000_000
}

/// The description of one preset.
pub fn spec(preset: Preset) -> PresetSpec {
    match preset {
        Preset::Sejong => {
            let mut zones = Vec::new();
            // New town, suburban and urban stretches in turn.
            let mut s = 0.0;
            let mut k = 0;
            while s < 40_000.0 {
                let (layout, length) = match k % 3 {
                    0 => (newtown(), 1400.0),
                    1 => (suburban(), 1100.0),
                    _ => (urban(), 1300.0),
                };
                zones.push((s, layout));
                s += length;
                k += 1;
            }
            PresetSpec {
                preset,
                origin: [343_000.0, 4_036_000.0],
                waypoints: vec![
                    [344_450.0, 4_037_350.0],
                    [345_600.0, 4_037_350.0],
                    [345_600.0, 4_038_400.0],
                    [347_800.0, 4_038_400.0],
                    [347_800.0, 4_041_000.0],
                    [350_552.0, 4_041_000.0],
                    [350_552.0, 4_042_400.0],
                    [349_252.0, 4_042_400.0],
                    [349_252.0, 4_044_800.0],
                    [347_000.0, 4_044_800.0],
                    [345_090.0, 4_044_700.0],
                    [344_000.0, 4_044_700.0],
                    [344_000.0, 4_039_000.0],
                    [344_450.0, 4_038_000.0],
                    [344_450.0, 4_037_450.0],
                ],
                wiggle: (12.0, 700.0),
                smooth_m: 16.0,
                zones,
                water: None,
                bridge_spacing: 0.0,
                // The reversed stretch of the query traversal lies in the first test
                // region at `small` scale (425–595 m along the driven route).
                reverse: (0.25, 0.1),
                reverse_within_m: Some(1700.0),
                tiny: (185.0, 35.0),
                // The first test region and 5.5 km of training road after it: about
                // 4 800 training scans over the two traversals, ten per Sejong test scan.
                small: (150.0, 6600.0),
                small_eval: Some((150.0, 1700.0)),
                cruise: 10.0,
                // 2019-08-20 05:43 UTC and 2019-08-22 06:11 UTC.
                start_ns: [unix_ns(18_128, 5, 43, 0), unix_ns(18_130, 6, 11, 0)],
                altitude: 32.0,
            }
        }
        Preset::Kaist => PresetSpec {
            preset,
            origin: [353_000.0, 4_025_800.0],
            waypoints: [
                [0.0, 0.0],
                [600.0, 0.0],
                [600.0, 300.0],
                [950.0, 300.0],
                [950.0, 750.0],
                [500.0, 750.0],
                [500.0, 450.0],
                [250.0, 450.0],
                [250.0, 900.0],
                [-200.0, 900.0],
                [-200.0, 300.0],
                [0.0, 300.0],
                [0.0, 0.0],
            ]
            .iter()
            .map(|p| [353_000.0 + 200.0 + p[0], 4_025_800.0 + 200.0 + p[1]])
            .collect(),
            wiggle: (6.0, 300.0),
            smooth_m: 14.0,
            zones: vec![(0.0, campus())],
            water: None,
            bridge_spacing: 0.0,
            reverse: (0.55, 0.03),
            reverse_within_m: None,
            tiny: (300.0, 35.0),
            small: (150.0, 500.0),
            small_eval: None,
            cruise: 7.0,
            // 2019-06-20 and 2019-06-22.
            start_ns: [unix_ns(18_067, 4, 10, 0), unix_ns(18_069, 5, 2, 0)],
            altitude: 45.0,
        },
        Preset::Riverside => PresetSpec {
            preset,
            origin: [352_000.0, 4_030_000.0],
            waypoints: [
                [0.0, 0.0],
                [1500.0, 80.0],
                [3000.0, 0.0],
                [3000.0, -250.0],
                [1500.0, -170.0],
                [0.0, -250.0],
                [0.0, -20.0],
            ]
            .iter()
            .map(|p| [352_000.0 + 300.0 + p[0], 4_030_000.0 + 500.0 + p[1]])
            .collect(),
            wiggle: (15.0, 900.0),
            smooth_m: 20.0,
            zones: vec![(0.0, river())],
            water: Some((1.0, 0.0, 3050.0)),
            bridge_spacing: 950.0,
            reverse: (0.55, 0.18),
            reverse_within_m: None,
            tiny: (300.0, 40.0),
            small: (150.0, 650.0),
            small_eval: None,
            cruise: 11.0,
            // 2019-08-02 and 2019-08-16.
            start_ns: [unix_ns(18_110, 3, 30, 0), unix_ns(18_124, 7, 45, 0)],
            altitude: 12.0,
        },
        Preset::Robotcar => PresetSpec {
            preset,
            origin: [619_000.0, 5_734_000.0],
            waypoints: vec![
                [619_700.0, 5_735_600.0],
                [620_540.0, 5_735_600.0],
                [620_540.0, 5_735_000.0],
                [619_700.0, 5_735_000.0],
                [619_700.0, 5_735_600.0],
                [619_700.0, 5_736_000.0],
                [621_000.0, 5_736_000.0],
                [621_000.0, 5_734_600.0],
                [619_300.0, 5_734_600.0],
                [619_300.0, 5_735_600.0],
                [619_650.0, 5_735_600.0],
            ],
            wiggle: (4.0, 250.0),
            smooth_m: 12.0,
            zones: vec![(0.0, city())],
            water: None,
            bridge_spacing: 0.0,
            reverse: (0.55, 0.08),
            reverse_within_m: None,
            tiny: (200.0, 35.0),
            small: (0.0, 500.0),
            small_eval: None,
            cruise: 6.5,
            // 2019-01-15 13:06:37 and 2019-01-18 14:14:42 UTC (the traversal names).
            start_ns: [unix_ns(17_911, 13, 6, 37), unix_ns(17_914, 14, 14, 42)],
            altitude: 62.0,
        },
    }
}

/// A generated world: the route and every object, in local metres.
#[derive(Clone, Debug)]
pub struct Scene {
    pub spec: PresetSpec,
    /// The part of the route driven at the chosen scale.
    pub route: Route,
    pub objects: Vec<Object>,
}

impl PresetSpec {
    /// Layout in force at arc length `s` of the full route.
    pub fn layout_at(&self, s: f64) -> &Layout {
        let mut out = &self.zones[0].1;
        for (from, l) in &self.zones {
            if s >= *from {
                out = l;
            }
        }
        out
    }
}

/// Coarse occupancy (2 m cells) used while placing objects.
struct Occupancy {
    cells: std::collections::HashSet<(i32, i32)>,
}

impl Occupancy {
    const C: f64 = 2.0;
    fn key(p: [f64; 2]) -> (i32, i32) {
        (
            (p[0] / Self::C).floor() as i32,
            (p[1] / Self::C).floor() as i32,
        )
    }
    fn mark_disc(&mut self, c: [f64; 2], r: f64) {
        let k = (r / Self::C).ceil() as i32;
        let (cx, cy) = Self::key(c);
        for dy in -k..=k {
            for dx in -k..=k {
                let p = [
                    (cx + dx) as f64 * Self::C + 1.0,
                    (cy + dy) as f64 * Self::C + 1.0,
                ];
                if (p[0] - c[0]).hypot(p[1] - c[1]) <= r + 1.0 {
                    self.cells.insert((cx + dx, cy + dy));
                }
            }
        }
    }
    /// Rect (centre, half sizes, yaw) as lattice points.
    fn rect_points(c: [f64; 2], half: [f64; 2], yaw: f64, margin: f64) -> Vec<[f64; 2]> {
        let (s, co) = yaw.sin_cos();
        let mut out = Vec::new();
        let (hu, hv) = (half[0] + margin, half[1] + margin);
        let nu = (2.0 * hu / 1.5).ceil() as usize;
        let nv = (2.0 * hv / 1.5).ceil() as usize;
        for i in 0..=nu {
            for j in 0..=nv {
                let u = -hu + 2.0 * hu * i as f64 / nu.max(1) as f64;
                let v = -hv + 2.0 * hv * j as f64 / nv.max(1) as f64;
                out.push([c[0] + u * co - v * s, c[1] + u * s + v * co]);
            }
        }
        out
    }
    fn rect_free(&self, c: [f64; 2], half: [f64; 2], yaw: f64) -> bool {
        Self::rect_points(c, half, yaw, 0.0)
            .iter()
            .all(|p| !self.cells.contains(&Self::key(*p)))
    }
    fn mark_rect(&mut self, c: [f64; 2], half: [f64; 2], yaw: f64, margin: f64) {
        for p in Self::rect_points(c, half, yaw, margin) {
            self.cells.insert(Self::key(p));
        }
    }
}

fn urange(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

fn f32p(p: [f64; 2]) -> [f32; 2] {
    [p[0] as f32, p[1] as f32]
}

fn obj(shape: Shape, material: Material, bottom: f64, top: f64, presence: Presence) -> Object {
    Object {
        shape,
        material,
        bottom: bottom as f32,
        top: top as f32,
        refl_delta: 0,
        presence,
    }
}

/// A tree; `scale` < 1 plants one of a regular row: planted at one spacing with one nominal
/// size, each tree grown to that size × U(0.75, 1.25) (real rows are never identical; an
/// exactly periodic row of identical trees left no local cue to tell two places apart). The
/// factor comes from an RNG seeded by the tree's position, so that the world's other draws
/// (from `rng`) stay as they were.
fn tree(out: &mut Vec<Object>, c: [f64; 2], rng: &mut ChaCha8Rng, scale: f64) {
    let (h, r) = if scale < 1.0 {
        let mut own = ChaCha8Rng::seed_from_u64(c[0].to_bits() ^ c[1].to_bits().rotate_left(17));
        let f = own.random_range(0.75..1.25);
        (7.5 * scale * f, 2.4 * scale * f)
    } else {
        (rng.random_range(5.0..10.0), rng.random_range(1.6..3.2))
    };
    out.push(obj(
        Shape::Disc {
            c: f32p(c),
            r: 0.18,
        },
        Material::Trunk,
        0.0,
        h * 0.6,
        Presence::Static,
    ));
    out.push(obj(
        Shape::Disc {
            c: f32p(c),
            r: r as f32,
        },
        Material::Canopy,
        (h * 0.35).max(1.8),
        h,
        Presence::Static,
    ));
}

fn at_offset(route: &Route, s: f64, off: f64) -> ([f64; 2], f64) {
    let (p, h) = route.at(s);
    ([p[0] - h.sin() * off, p[1] + h.cos() * off], h)
}

/// Builds the world of `spec` at `scale`, deterministically from `seed`.
pub fn build_scene(spec: PresetSpec, scale: Scale, seed: u64) -> Scene {
    build_scene_for(spec, scale, seed, false)
}

/// [`build_scene`], of the evaluated route part only when `evaluation_only` (at `small`
/// scale: [`PresetSpec::small_eval`]).
pub fn build_scene_for(spec: PresetSpec, scale: Scale, seed: u64, evaluation_only: bool) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_0000 ^ (spec.preset as u64) << 40);
    let local: Vec<[f64; 2]> = spec
        .waypoints
        .iter()
        .map(|p| [p[0] - spec.origin[0], p[1] - spec.origin[1]])
        .collect();
    let full = Route::from_waypoints(&local, spec.wiggle, spec.smooth_m, &mut rng);
    let (s0, len) = match scale {
        Scale::Tiny => spec.tiny,
        Scale::Small if evaluation_only => spec.small_eval.unwrap_or(spec.small),
        Scale::Small => spec.small,
        Scale::Paper => (0.0, full.length()),
    };
    let len = len.min(full.length() - s0);
    // Objects are placed along the driven part plus a margin at both ends, so the sensors
    // never look at an empty world; `full` arc lengths keep zones consistent.
    let margin = 220.0;
    let (w0, w1) = (
        (s0 - margin).max(0.0),
        (s0 + len + margin).min(full.length()),
    );
    let route = full.sub(s0, len);
    let mut objects = Vec::new();
    let mut occ = Occupancy {
        cells: Default::default(),
    };
    // Roads: the route itself and side streets.
    let mut s = w0;
    while s <= w1 {
        let l = spec.layout_at(s);
        let (p, _) = full.at(s);
        occ.mark_disc(p, l.road_half + 3.0);
        s += 2.0;
    }
    let mut roads: Vec<(Vec<[f64; 2]>, f64)> = vec![(
        (0..)
            .map(|i| w0 + i as f64 * 4.0)
            .take_while(|s| *s <= w1)
            .map(|s| full.at(s).0)
            .collect(),
        spec.layout_at(w0).road_half,
    )];
    let mut s = w0 + urange(&mut rng, spec.layout_at(w0).side_road_spacing);
    while s < w1 {
        let l = spec.layout_at(s).clone();
        if l.side_road_spacing.0 <= 0.0 {
            break;
        }
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let both = rng.random_bool(0.4);
        let length = rng.random_range(60.0..260.0);
        let half = l.road_half * rng.random_range(0.6..0.9);
        for sd in [side, -side].into_iter().take(if both { 2 } else { 1 }) {
            let (p, h) = full.at(s);
            let dir = [-h.sin() * sd, h.cos() * sd];
            let pts: Vec<[f64; 2]> = (0..=(length / 4.0) as usize)
                .map(|i| {
                    let d = l.road_half + i as f64 * 4.0;
                    [p[0] + dir[0] * d, p[1] + dir[1] * d]
                })
                .collect();
            for q in &pts {
                occ.mark_disc(*q, half + 2.5);
            }
            roads.push((pts, half));
        }
        s += urange(&mut rng, l.side_road_spacing);
    }
    for (pts, half) in &roads {
        for w in pts.windows(2) {
            objects.push(obj(
                Shape::Segment {
                    a: f32p(w[0]),
                    b: f32p(w[1]),
                    half_w: *half as f32,
                },
                Material::Road,
                0.0,
                0.0,
                Presence::Static,
            ));
        }
    }
    // Kerbs along the route.
    let mut s = w0;
    while s + 4.0 <= w1 {
        let l = spec.layout_at(s);
        for sd in [1.0, -1.0] {
            let (a, _) = at_offset(&full, s, sd * l.road_half);
            let (b, _) = at_offset(&full, s + 4.0, sd * l.road_half);
            objects.push(obj(
                Shape::Segment {
                    a: f32p(a),
                    b: f32p(b),
                    half_w: 0.12,
                },
                Material::Curb,
                0.0,
                0.15,
                Presence::Static,
            ));
        }
        s += 4.0;
    }
    // Water and bridges.
    if let Some((side, from, to)) = spec.water {
        let (from, to) = (from.max(w0), to.min(w1));
        let mut s = from;
        let l = spec.layout_at(from).clone();
        let width = 240.0;
        while s + 10.0 <= to {
            let near = l.road_half + 12.0;
            let (a, _) = at_offset(&full, s, side * (near + width / 2.0));
            let (b, _) = at_offset(&full, s + 10.0, side * (near + width / 2.0));
            objects.push(obj(
                Shape::Segment {
                    a: f32p(a),
                    b: f32p(b),
                    half_w: (width / 2.0) as f32 + 1.0,
                },
                Material::Water,
                0.0,
                0.0,
                Presence::Static,
            ));
            for k in 0..((width / 8.0) as usize) {
                let (q, _) = at_offset(&full, s, side * (near + 4.0 + 8.0 * k as f64));
                occ.mark_disc(q, 6.0);
            }
            // Embankment wall between road and water.
            let (ea, _) = at_offset(&full, s, side * (near - 2.0));
            let (eb, _) = at_offset(&full, s + 10.0, side * (near - 2.0));
            objects.push(obj(
                Shape::Segment {
                    a: f32p(ea),
                    b: f32p(eb),
                    half_w: 0.2,
                },
                Material::Wall,
                0.0,
                1.2,
                Presence::Static,
            ));
            s += 10.0;
        }
        if spec.bridge_spacing > 0.0 {
            let mut s = (from / spec.bridge_spacing).floor() * spec.bridge_spacing + 400.0;
            while s < to {
                if s >= from {
                    let (_, h) = full.at(s);
                    for dk in [-7.0, 7.0] {
                        let (a, _) = at_offset(&full, s + dk, side * (l.road_half + 10.0));
                        let b = [a[0] - h.sin() * side * width, a[1] + h.cos() * side * width];
                        objects.push(obj(
                            Shape::Segment {
                                a: f32p(a),
                                b: f32p(b),
                                half_w: 0.6,
                            },
                            Material::Wall,
                            6.0,
                            9.0,
                            Presence::Static,
                        ));
                    }
                    for k in 0..8 {
                        let (q, _) =
                            at_offset(&full, s, side * (l.road_half + 20.0 + 30.0 * k as f64));
                        objects.push(obj(
                            Shape::Disc { c: f32p(q), r: 1.2 },
                            Material::Wall,
                            0.0,
                            7.0,
                            Presence::Static,
                        ));
                    }
                }
                s += spec.bridge_spacing;
            }
        }
    }
    // Street furniture, fences, parked cars, clutter along both sides.
    let water_side = spec.water.map(|w| w.0);
    for side in [1.0, -1.0] {
        let is_water = |s: f64| {
            spec.water
                .map(|(sd, a, b)| sd == side && s >= a && s <= b)
                .unwrap_or(false)
        };
        // Poles.
        let mut s = w0 + rng.random_range(0.0..10.0);
        while s < w1 {
            let l = spec.layout_at(s);
            if l.pole_spacing <= 0.0 {
                break;
            }
            let (p, _) = at_offset(&full, s, side * (l.road_half + 0.6));
            objects.push(obj(
                Shape::Disc {
                    c: f32p(p),
                    r: 0.12,
                },
                Material::Pole,
                0.0,
                8.0,
                Presence::Static,
            ));
            s += if l.regular {
                l.pole_spacing
            } else {
                l.pole_spacing * rng.random_range(0.7..1.3)
            };
        }
        // Trees.
        let mut s = w0 + rng.random_range(0.0..8.0);
        while s < w1 {
            let l = spec.layout_at(s).clone();
            let step = urange(&mut rng, l.tree_spacing);
            if rng.random_bool(l.tree_prob) && !(is_water(s) && water_side.is_some() && !l.regular)
            {
                let off = side
                    * (l.road_half
                        + if l.regular {
                            2.5
                        } else {
                            rng.random_range(1.5..3.0)
                        });
                let (p, _) = at_offset(&full, s, off);
                let sc = if l.regular { 0.8 } else { 1.0 };
                tree(&mut objects, p, &mut rng, sc);
            }
            s += step;
        }
        // Fences / walls in 40 m stretches along the property line.
        let mut s = w0;
        while s < w1 {
            let l = spec.layout_at(s).clone();
            if !is_water(s) && rng.random_bool(l.fence_prob) {
                let wall = rng.random_bool(0.4) && !l.regular;
                let off = side * (l.road_half + 3.2);
                let mut t = s;
                while t + 5.0 <= s + 40.0 {
                    let (a, _) = at_offset(&full, t, off);
                    let (b, _) = at_offset(&full, t + 5.0, off);
                    objects.push(obj(
                        Shape::Segment {
                            a: f32p(a),
                            b: f32p(b),
                            half_w: 0.1,
                        },
                        if wall {
                            Material::Wall
                        } else {
                            Material::Fence
                        },
                        0.0,
                        if wall { 2.2 } else { 1.6 },
                        Presence::Static,
                    ));
                    t += 5.0;
                }
            }
            s += 40.0;
        }
        // Parking lanes: slots every 6 m, each occupied with probability 0.6 per day.
        let mut s = w0;
        while s < w1 {
            let l = spec.layout_at(s).clone();
            if !is_water(s) && rng.random_bool(l.parking_prob) {
                let mut t = s + 3.0;
                while t < s + 40.0 {
                    let (p, h) = at_offset(&full, t, side * (l.road_half - 1.2));
                    let mut o = obj(
                        Shape::Rect {
                            c: f32p(p),
                            half: [2.2, 0.9],
                            yaw: h as f32,
                        },
                        Material::Car,
                        0.0,
                        1.5,
                        Presence::Sometimes(0.6),
                    );
                    o.refl_delta = rng.random_range(-20..10);
                    objects.push(o);
                    t += 6.0;
                }
            }
            s += 40.0;
        }
        // Clutter (bins, signs, benches): half of it moves between days.
        let mut s = w0;
        while s < w1 {
            let l = spec.layout_at(s).clone();
            let n = (l.clutter_per_km * 0.05).max(0.0);
            if rng.random_bool((n).min(1.0)) && !is_water(s) {
                let t = s + rng.random_range(0.0..50.0);
                let (p, h) = at_offset(&full, t, side * (l.road_half + rng.random_range(0.8..2.8)));
                objects.push(obj(
                    Shape::Rect {
                        c: f32p(p),
                        half: [rng.random_range(0.3..1.2), rng.random_range(0.3..0.6)],
                        yaw: h as f32,
                    },
                    Material::Clutter,
                    0.0,
                    rng.random_range(0.8..2.5),
                    Presence::Movable(2.5),
                ));
            }
            let n1 = l.one_day_per_km * 0.05;
            if rng.random_bool(n1.min(1.0)) && !is_water(s) {
                let t = s + rng.random_range(0.0..50.0);
                let (p, h) = at_offset(&full, t, side * (l.road_half + rng.random_range(1.5..5.0)));
                objects.push(obj(
                    Shape::Rect {
                        c: f32p(p),
                        half: [rng.random_range(1.5..3.5), rng.random_range(1.0..1.4)],
                        yaw: (h + rng.random_range(-0.3..0.3)) as f32,
                    },
                    Material::Clutter,
                    0.0,
                    rng.random_range(1.5..2.8),
                    Presence::OnlyDay(rng.random_range(0..2)),
                ));
            }
            s += 50.0;
        }
        // Buildings along the frontage, in rows.
        let mut s = w0 + rng.random_range(0.0..10.0);
        while s < w1 {
            let l = spec.layout_at(s).clone();
            let width = urange(&mut rng, l.frontage);
            if !is_water(s) && rng.random_bool(l.building_prob) {
                let mut off = l.road_half + 3.5 + urange(&mut rng, l.setback);
                for _row in 0..l.rows {
                    let depth = urange(&mut rng, l.depth);
                    let (c, h) = at_offset(&full, s + width / 2.0, side * (off + depth / 2.0));
                    let yaw = h + if l.regular {
                        0.0
                    } else {
                        rng.random_range(-0.08..0.08)
                    };
                    let half = [width / 2.0, depth / 2.0];
                    if occ.rect_free(c, half, yaw) {
                        occ.mark_rect(c, half, yaw, 1.0);
                        let height = urange(&mut rng, l.height);
                        let mut o = obj(
                            Shape::Rect {
                                c: f32p(c),
                                half: [half[0] as f32, half[1] as f32],
                                yaw: yaw as f32,
                            },
                            Material::Building,
                            0.0,
                            height,
                            Presence::Static,
                        );
                        o.refl_delta = if l.regular {
                            0
                        } else {
                            rng.random_range(-35..20)
                        };
                        objects.push(o);
                    }
                    off += depth + urange(&mut rng, (6.0, 25.0));
                }
            }
            s += width + urange(&mut rng, l.gap);
        }
    }
    // Off-road blocks and groves, so the far range has structure.
    let span_km = (w1 - w0) / 1000.0;
    let l0 = spec.layout_at(w0).clone();
    let nblocks = (l0
        .far_blocks_per_km
        .max(spec.layout_at(w1).far_blocks_per_km)
        * span_km
        * 1.2) as usize;
    for _ in 0..nblocks {
        let s = rng.random_range(w0..w1.max(w0 + 1.0));
        let l = spec.layout_at(s).clone();
        if rng.random::<f64>() * l0.far_blocks_per_km.max(l.far_blocks_per_km) > l.far_blocks_per_km
        {
            continue;
        }
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        if spec
            .water
            .map(|(sd, a, b)| sd == side && s >= a - 200.0 && s <= b + 200.0)
            .unwrap_or(false)
        {
            continue;
        }
        let d = urange(&mut rng, l.far_range);
        let (c, h) = at_offset(&full, s, side * d);
        let half = [rng.random_range(8.0..35.0), rng.random_range(6.0..20.0)];
        let yaw = h + if l.regular {
            0.0
        } else {
            rng.random_range(-0.6..0.6)
        };
        if occ.rect_free(c, half, yaw) {
            occ.mark_rect(c, half, yaw, 2.0);
            let mut o = obj(
                Shape::Rect {
                    c: f32p(c),
                    half: [half[0] as f32, half[1] as f32],
                    yaw: yaw as f32,
                },
                Material::Building,
                0.0,
                urange(&mut rng, l.height),
                Presence::Static,
            );
            o.refl_delta = rng.random_range(-40..15);
            objects.push(o);
        }
    }
    let ngroves = (spec
        .layout_at(w0)
        .groves_per_km
        .max(spec.layout_at(w1).groves_per_km)
        * span_km) as usize;
    for _ in 0..ngroves {
        let s = rng.random_range(w0..w1.max(w0 + 1.0));
        let l = spec.layout_at(s).clone();
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        if spec
            .water
            .map(|(sd, a, b)| sd == side && s >= a - 200.0 && s <= b + 200.0)
            .unwrap_or(false)
        {
            continue;
        }
        let d = rng.random_range(l.road_half + 12.0..150.0);
        let (c, _) = at_offset(&full, s, side * d);
        let n = rng.random_range(5..25);
        for _ in 0..n {
            let q = [
                c[0] + rng.random_range(-25.0..25.0),
                c[1] + rng.random_range(-25.0..25.0),
            ];
            if !occ.cells.contains(&Occupancy::key(q)) {
                if rng.random_bool(0.7) {
                    tree(&mut objects, q, &mut rng, 1.0);
                } else {
                    objects.push(obj(
                        Shape::Disc {
                            c: f32p(q),
                            r: rng.random_range(0.8..2.0),
                        },
                        Material::Bush,
                        0.0,
                        rng.random_range(0.8..2.0),
                        Presence::Static,
                    ));
                }
            }
        }
    }
    Scene {
        spec,
        route,
        objects,
    }
}

/// The objects present on `day` (parked cars drawn, movable objects shifted).
pub fn objects_for_day(objects: &[Object], day: usize, seed: u64) -> Vec<Object> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xDA7_0000 ^ (day as u64) << 32);
    let mut out = Vec::with_capacity(objects.len());
    for o in objects {
        match o.presence {
            Presence::Static => out.push(*o),
            Presence::Sometimes(p) => {
                if rng.random::<f32>() < p {
                    let mut c = *o;
                    // Cars park a little differently every time.
                    c.shape = o
                        .shape
                        .shifted([rng.random_range(-0.8..0.8), rng.random_range(-0.15..0.15)]);
                    out.push(c);
                }
            }
            Presence::Movable(d) => {
                let mut c = *o;
                if rng.random_bool(0.5) {
                    c.shape = o
                        .shape
                        .shifted([rng.random_range(-d..d), rng.random_range(-d..d)]);
                }
                out.push(c);
            }
            Presence::OnlyDay(k) => {
                if k == day {
                    out.push(*o);
                }
            }
        }
    }
    out
}

/// Terrain reflectivity: smooth value noise (8 m) times per-cell roughness, plus patches of
/// which a quarter changes from day to day (vegetation, puddles, snow).
pub fn terrain(layout: &Layout, seed: u64, day: usize) -> impl Fn(f32, f32) -> u8 + Sync + '_ {
    let (base, spread) = layout.terrain;
    let patches = layout.patches;
    let patch_day = layout.patch_day;
    let day_seed = seed ^ 0x5151_0000 ^ ((day as u64 + 1) << 20);
    move |x: f32, y: f32| {
        let coarse = value_noise(x / 8.0, y / 8.0, seed);
        let fine = hash01(
            (x / crate::world::CELL_M).floor() as i64,
            (y / crate::world::CELL_M).floor() as i64,
            seed ^ 0x77,
        );
        // Patches of vegetation, rubble and uneven ground return strongly.
        let patchy = (1.0 - patch_day) * value_noise(x / 5.0, y / 5.0, seed ^ 0x99)
            + patch_day * value_noise(x / 5.0, y / 5.0, day_seed);
        let patch = if patchy > 0.6 {
            (patchy - 0.6) / 0.4 * patches
        } else {
            0.0
        };
        let v = base as f32 + spread as f32 * (0.7 * coarse + 0.3 * fine - 0.5) * 2.0 + patch;
        v.clamp(0.0, 255.0) as u8
    }
}

fn hash01(x: i64, y: i64, seed: u64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed;
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

fn value_noise(x: f32, y: f32, seed: u64) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as i64, y0 as i64);
    let sm = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (sm(fx), sm(fy));
    let a = hash01(ix, iy, seed);
    let b = hash01(ix + 1, iy, seed);
    let c = hash01(ix, iy + 1, seed);
    let d = hash01(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_populated() {
        for p in Preset::ALL {
            let a = build_scene(spec(p), Scale::Tiny, 3);
            let b = build_scene(spec(p), Scale::Tiny, 3);
            assert_eq!(a.objects.len(), b.objects.len());
            assert_eq!(a.objects.first(), b.objects.first());
            let solid = a
                .objects
                .iter()
                .filter(|o| matches!(o.material, Material::Building | Material::Trunk))
                .count();
            assert!(solid > 10, "{p:?} has almost no buildings or trees");
            assert!((a.route.length() - spec(p).tiny.1).abs() < 2.0);
            let c = build_scene(spec(p), Scale::Tiny, 4);
            assert_ne!(
                a.objects.len(),
                c.objects.len(),
                "{p:?}: seed has no effect"
            );
        }
    }

    #[test]
    fn an_evaluation_only_sejong_drives_its_test_region_without_the_training_road() {
        let full = build_scene(spec(Preset::Sejong), Scale::Small, 0);
        let eval = build_scene_for(spec(Preset::Sejong), Scale::Small, 0, true);
        assert!(
            (full.route.length() - 6600.0).abs() < 1.0,
            "{}",
            full.route.length()
        );
        assert!(
            (eval.route.length() - 1700.0).abs() < 1.0,
            "{}",
            eval.route.length()
        );
        // The same start; other presets drive the same route either way.
        let (a, b) = (full.route.at(0.0).0, eval.route.at(0.0).0);
        assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        let k = build_scene_for(spec(Preset::Kaist), Scale::Small, 0, true);
        assert_eq!(
            k.route.length(),
            build_scene(spec(Preset::Kaist), Scale::Small, 0)
                .route
                .length()
        );
    }

    #[test]
    fn regular_tree_rows_vary_in_size_within_a_quarter() {
        // Riverside's `river` layout plants every tree of a row at the regular scale 0.8:
        // nominal canopy radius 2.4 · 0.8 = 1.92 m, nominal top 7.5 · 0.8 = 6 m.
        let s = build_scene(spec(Preset::Riverside), Scale::Tiny, 0);
        let canopies: Vec<(f32, f32)> = s
            .objects
            .iter()
            .filter(|o| o.material == Material::Canopy)
            .filter_map(|o| match o.shape {
                Shape::Disc { r, .. } => Some((r, o.top)),
                _ => None,
            })
            .collect();
        let regular: Vec<(f32, f32)> = canopies
            .iter()
            .copied()
            .filter(|&(r, _)| (1.92 * 0.75 - 1e-3..=1.92 * 1.25 + 1e-3).contains(&r))
            .collect();
        assert!(regular.len() > 20, "{} regular-row trees", regular.len());
        for &(r, top) in &regular {
            // one factor for radius and height
            assert!((r / 1.92 - top / 6.0).abs() < 1e-3, "r {r} top {top}");
        }
        let (lo, hi) = regular
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &(r, _)| (a.min(r), b.max(r)));
        assert!(hi - lo > 0.5, "canopy radii only span {lo}..{hi}");
        let mean = regular.iter().map(|t| t.0).sum::<f32>() / regular.len() as f32;
        assert!((mean - 1.92).abs() < 0.15, "mean canopy radius {mean}");
        // the same tree, the same size: the factor is a function of the position
        let again = build_scene(spec(Preset::Riverside), Scale::Tiny, 0);
        assert_eq!(s.objects, again.objects);
    }

    #[test]
    fn days_differ_in_parked_cars_and_moved_objects() {
        let s = build_scene(spec(Preset::Robotcar), Scale::Tiny, 1);
        let d0 = objects_for_day(&s.objects, 0, 1);
        let d1 = objects_for_day(&s.objects, 1, 1);
        let cars = |v: &[Object]| v.iter().filter(|o| o.material == Material::Car).count();
        assert!(cars(&d0) > 0 && cars(&d1) > 0);
        assert_ne!(d0, d1);
        let statics = |v: &[Object]| v.iter().filter(|o| o.presence == Presence::Static).count();
        assert_eq!(statics(&d0), statics(&d1));
    }
}
