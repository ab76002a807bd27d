//! World objects and their 2.5-D raster.
//!
//! Objects are planar shapes extruded between a bottom and a top height, with a material
//! that fixes how strongly they reflect radar, how much energy they let through and how
//! LiDAR sees them. A [`Raster`] is built once per traversal: cells of [`CELL_M`] grouped in
//! tiles of [`TILE`]² cells, allocated only near the route (the world is kilometres wide).

/// Raster cell size, metres.
pub const CELL_M: f32 = 0.25;
/// Cells per tile side.
pub const TILE: usize = 64;
/// Height quantum of [`Cell::top`] / [`Cell::bottom`], metres.
pub const HEIGHT_Q: f32 = 0.25;

/// What an object is made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Material {
    Building,
    Wall,
    Fence,
    Pole,
    Trunk,
    Canopy,
    Car,
    Bush,
    Clutter,
    /// Ground types: they replace the terrain reflectivity instead of adding an obstacle.
    Road,
    Water,
    Curb,
}

impl Material {
    /// (radar reflectivity 0..255, radar attenuation per cell 0..255).
    pub fn radar(self) -> (u8, u8) {
        match self {
            Material::Building => (205, 200),
            Material::Wall => (195, 200),
            Material::Fence => (165, 60),
            Material::Pole => (225, 250),
            Material::Trunk => (170, 200),
            Material::Canopy => (105, 10),
            Material::Car => (210, 200),
            Material::Bush => (110, 25),
            Material::Clutter => (185, 160),
            Material::Road => (20, 0),
            Material::Water => (0, 0),
            Material::Curb => (95, 0),
        }
    }

    fn is_ground(self) -> bool {
        matches!(self, Material::Road | Material::Water)
    }
}

/// A planar footprint in local metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Oriented rectangle: centre, half length / half width, yaw of the length axis.
    Rect {
        c: [f32; 2],
        half: [f32; 2],
        yaw: f32,
    },
    /// Disc.
    Disc { c: [f32; 2], r: f32 },
    /// Thick segment (walls, fences, roads).
    Segment {
        a: [f32; 2],
        b: [f32; 2],
        half_w: f32,
    },
}

impl Shape {
    /// Axis-aligned bounds (min x, min y, max x, max y).
    pub fn bounds(&self) -> [f32; 4] {
        match *self {
            Shape::Rect { c, half, yaw } => {
                let (s, co) = yaw.sin_cos();
                let ex = (half[0] * co).abs() + (half[1] * s).abs();
                let ey = (half[0] * s).abs() + (half[1] * co).abs();
                [c[0] - ex, c[1] - ey, c[0] + ex, c[1] + ey]
            }
            Shape::Disc { c, r } => [c[0] - r, c[1] - r, c[0] + r, c[1] + r],
            Shape::Segment { a, b, half_w } => [
                a[0].min(b[0]) - half_w,
                a[1].min(b[1]) - half_w,
                a[0].max(b[0]) + half_w,
                a[1].max(b[1]) + half_w,
            ],
        }
    }

    /// Whether point `p` lies inside.
    pub fn contains(&self, p: [f32; 2]) -> bool {
        match *self {
            Shape::Rect { c, half, yaw } => {
                let (s, co) = yaw.sin_cos();
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                let u = dx * co + dy * s;
                let v = -dx * s + dy * co;
                u.abs() <= half[0] && v.abs() <= half[1]
            }
            Shape::Disc { c, r } => (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) <= r * r,
            Shape::Segment { a, b, half_w } => {
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let l2 = dx * dx + dy * dy;
                let t = if l2 > 0.0 {
                    (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (qx, qy) = (a[0] + t * dx - p[0], a[1] + t * dy - p[1]);
                qx * qx + qy * qy <= half_w * half_w
            }
        }
    }

    /// The shape moved by `d`.
    pub fn shifted(&self, d: [f32; 2]) -> Shape {
        let add = |p: [f32; 2]| [p[0] + d[0], p[1] + d[1]];
        match *self {
            Shape::Rect { c, half, yaw } => Shape::Rect {
                c: add(c),
                half,
                yaw,
            },
            Shape::Disc { c, r } => Shape::Disc { c: add(c), r },
            Shape::Segment { a, b, half_w } => Shape::Segment {
                a: add(a),
                b: add(b),
                half_w,
            },
        }
    }
}

/// How an object differs between days.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Presence {
    /// Always there, never moves.
    Static,
    /// Present on a given day with this probability (parked cars).
    Sometimes(f32),
    /// Present every day but moved by up to this many metres with probability ½.
    Movable(f32),
    /// Present on this day only (skips, containers, road works).
    OnlyDay(usize),
}

/// One world object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Object {
    pub shape: Shape,
    pub material: Material,
    pub bottom: f32,
    pub top: f32,
    /// Per-object reflectivity change (e.g. facades of different materials), added to the
    /// material's value.
    pub refl_delta: i16,
    pub presence: Presence,
}

/// One raster cell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cell {
    /// Radar reflectivity (0..255, log scale: see `RadarConfig::reflectivity_span_db`).
    pub refl: u8,
    /// Radar attenuation per cell crossed (0 = transparent, 255 = opaque); also the
    /// probability (/255) that a LiDAR ray crossing the object's height is stopped.
    pub atten: u8,
    /// Obstacle top in [`HEIGHT_Q`] units (0 = no obstacle).
    pub top: u8,
    /// Obstacle bottom in [`HEIGHT_Q`] units.
    pub bottom: u8,
}

/// The world rasterised near a route.
#[derive(Clone, Debug)]
pub struct Raster {
    origin: [f32; 2],
    tiles_x: usize,
    tiles_y: usize,
    index: Vec<u32>,
    tiles: Vec<Box<[Cell]>>,
    /// Highest obstacle top, metres.
    pub max_top: f32,
}

const NO_TILE: u32 = u32::MAX;
const TILE_M: f32 = CELL_M * TILE as f32;

impl Raster {
    /// Allocates the tiles within `radius` metres of any of `path` (local metres).
    pub fn around(path: &[[f64; 2]], radius: f64) -> Raster {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in path {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        if path.is_empty() {
            (x0, y0, x1, y1) = (0.0, 0.0, 0.0, 0.0);
        }
        let tm = TILE_M as f64;
        let origin = [
            ((x0 - radius - tm) / tm).floor() * tm,
            ((y0 - radius - tm) / tm).floor() * tm,
        ];
        let tiles_x = ((x1 + radius + tm - origin[0]) / tm).ceil() as usize + 1;
        let tiles_y = ((y1 + radius + tm - origin[1]) / tm).ceil() as usize + 1;
        let mut index = vec![NO_TILE; tiles_x * tiles_y];
        let mut tiles = Vec::new();
        let rt = (radius / tm).ceil() as i64 + 1;
        let mut last: Option<[f64; 2]> = None;
        for p in path {
            if let Some(l) = last {
                if (p[0] - l[0]).hypot(p[1] - l[1]) < tm / 2.0 {
                    continue;
                }
            }
            last = Some(*p);
            let tx = ((p[0] - origin[0]) / tm).floor() as i64;
            let ty = ((p[1] - origin[1]) / tm).floor() as i64;
            for jy in (ty - rt)..=(ty + rt) {
                for jx in (tx - rt)..=(tx + rt) {
                    if jx < 0 || jy < 0 || jx >= tiles_x as i64 || jy >= tiles_y as i64 {
                        continue;
                    }
                    // Nearest point of the tile to p.
                    let cx = (p[0] - origin[0]).clamp(jx as f64 * tm, (jx + 1) as f64 * tm);
                    let cy = (p[1] - origin[1]).clamp(jy as f64 * tm, (jy + 1) as f64 * tm);
                    if (cx - (p[0] - origin[0])).hypot(cy - (p[1] - origin[1])) > radius {
                        continue;
                    }
                    let k = jy as usize * tiles_x + jx as usize;
                    if index[k] == NO_TILE {
                        index[k] = tiles.len() as u32;
                        tiles.push(vec![Cell::default(); TILE * TILE].into_boxed_slice());
                    }
                }
            }
        }
        Raster {
            origin: [origin[0] as f32, origin[1] as f32],
            tiles_x,
            tiles_y,
            index,
            tiles,
            max_top: 0.0,
        }
    }

    /// Number of allocated tiles.
    pub fn tile_count(&self) -> usize {
        self.tiles.len()
    }

    /// Bytes held by the cells.
    pub fn bytes(&self) -> usize {
        self.tiles.len() * TILE * TILE * std::mem::size_of::<Cell>()
    }

    /// The cell at integer cell coordinates (relative to the raster origin).
    #[inline]
    pub fn cell_at(&self, cx: i32, cy: i32) -> Cell {
        if cx < 0 || cy < 0 {
            return Cell::default();
        }
        let (tx, ty) = (cx as usize / TILE, cy as usize / TILE);
        if tx >= self.tiles_x || ty >= self.tiles_y {
            return Cell::default();
        }
        let t = self.index[ty * self.tiles_x + tx];
        if t == NO_TILE {
            return Cell::default();
        }
        self.tiles[t as usize][(cy as usize % TILE) * TILE + cx as usize % TILE]
    }

    /// The cells of tile `(tx, ty)` (row-major, [`TILE`]² of them), if allocated.
    #[inline]
    pub fn tile(&self, tx: i32, ty: i32) -> Option<&[Cell]> {
        if tx < 0 || ty < 0 || tx as usize >= self.tiles_x || ty as usize >= self.tiles_y {
            return None;
        }
        let t = self.index[ty as usize * self.tiles_x + tx as usize];
        if t == NO_TILE {
            None
        } else {
            Some(&self.tiles[t as usize])
        }
    }

    /// Integer cell coordinates of a local point.
    #[inline]
    pub fn cell_coords(&self, x: f32, y: f32) -> (i32, i32) {
        (
            ((x - self.origin[0]) / CELL_M).floor() as i32,
            ((y - self.origin[1]) / CELL_M).floor() as i32,
        )
    }

    /// The cell containing a local point.
    #[inline]
    pub fn cell(&self, x: f32, y: f32) -> Cell {
        let (cx, cy) = self.cell_coords(x, y);
        self.cell_at(cx, cy)
    }

    /// Local coordinates of the raster origin (corner of cell (0, 0)).
    pub fn origin(&self) -> [f32; 2] {
        self.origin
    }

    fn cell_mut(&mut self, cx: i64, cy: i64) -> Option<&mut Cell> {
        if cx < 0 || cy < 0 {
            return None;
        }
        let (tx, ty) = (cx as usize / TILE, cy as usize / TILE);
        if tx >= self.tiles_x || ty >= self.tiles_y {
            return None;
        }
        let t = self.index[ty * self.tiles_x + tx];
        if t == NO_TILE {
            return None;
        }
        Some(&mut self.tiles[t as usize][(cy as usize % TILE) * TILE + cx as usize % TILE])
    }

    /// Fills every allocated cell's ground reflectivity from `terrain(x, y)`.
    pub fn fill_terrain(&mut self, terrain: impl Fn(f32, f32) -> u8 + Sync) {
        use rayon::prelude::*;
        let (tiles_x, origin) = (self.tiles_x, self.origin);
        let mut owners = vec![usize::MAX; self.tiles.len()];
        for (k, &t) in self.index.iter().enumerate() {
            if t != NO_TILE {
                owners[t as usize] = k;
            }
        }
        self.tiles
            .par_iter_mut()
            .zip(owners.par_iter())
            .for_each(|(tile, &k)| {
                let (tx, ty) = (k % tiles_x, k / tiles_x);
                for j in 0..TILE {
                    for i in 0..TILE {
                        let x = origin[0] + ((tx * TILE + i) as f32 + 0.5) * CELL_M;
                        let y = origin[1] + ((ty * TILE + j) as f32 + 0.5) * CELL_M;
                        tile[j * TILE + i].refl = terrain(x, y);
                    }
                }
            });
    }

    /// Burns one object into the cells it covers (at least the cell of its centre).
    pub fn add(&mut self, obj: &Object) {
        let b = obj.shape.bounds();
        let (cx0, cy0) = self.cell_coords(b[0], b[1]);
        let (cx1, cy1) = self.cell_coords(b[2], b[3]);
        let (refl0, atten0) = obj.material.radar();
        // The beam's vertical spread sees tall things over low ones: low obstacles block
        // only part of it.
        let atten = if obj.material.is_ground() {
            0
        } else {
            (atten0 as f32 * (obj.top / 8.0).clamp(0.45, 1.0)) as u8
        };
        let refl = (refl0 as i16 + obj.refl_delta).clamp(0, 255) as u8;
        let top = ((obj.top / HEIGHT_Q).round() as i32).clamp(1, 255) as u8;
        let bottom = ((obj.bottom / HEIGHT_Q).floor() as i32).clamp(0, 254) as u8;
        let ground = obj.material.is_ground();
        let obstacle = !ground && obj.top > 0.01;
        if obstacle {
            self.max_top = self.max_top.max(obj.top);
        }
        let origin = self.origin;
        let mut any = false;
        let apply = |c: &mut Cell| {
            if ground {
                if c.top == 0 {
                    c.refl = refl;
                }
            } else {
                c.refl = c.refl.max(refl);
                c.atten = c.atten.max(atten);
                if obstacle {
                    if c.top == 0 {
                        c.bottom = bottom;
                    } else {
                        c.bottom = c.bottom.min(bottom);
                    }
                    c.top = c.top.max(top);
                }
            }
        };
        for cy in cy0..=cy1 {
            for cx in cx0..=cx1 {
                let p = [
                    origin[0] + (cx as f32 + 0.5) * CELL_M,
                    origin[1] + (cy as f32 + 0.5) * CELL_M,
                ];
                if obj.shape.contains(p) {
                    if let Some(c) = self.cell_mut(cx as i64, cy as i64) {
                        apply(c);
                        any = true;
                    }
                }
            }
        }
        if !any {
            // Thin objects (poles, fences) still occupy the cell of their centre.
            let c = match obj.shape {
                Shape::Rect { c, .. } | Shape::Disc { c, .. } => c,
                Shape::Segment { a, b, .. } => [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0],
            };
            let (cx, cy) = self.cell_coords(c[0], c[1]);
            if let Some(cell) = self.cell_mut(cx as i64, cy as i64) {
                apply(cell);
            }
            if let Shape::Segment { a, b, .. } = obj.shape {
                // Walk thin segments cell by cell.
                let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
                let n = (len / (CELL_M * 0.5)).ceil() as usize;
                for i in 0..=n {
                    let f = i as f32 / n.max(1) as f32;
                    let (cx, cy) =
                        self.cell_coords(a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f);
                    if let Some(cell) = self.cell_mut(cx as i64, cy as i64) {
                        apply(cell);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raster_allocates_near_path_and_burns_objects() {
        let path: Vec<[f64; 2]> = (0..100).map(|i| [i as f64, 0.0]).collect();
        let mut r = Raster::around(&path, 30.0);
        assert!(r.tile_count() > 0);
        // Far from the path: no tile, empty cell.
        assert_eq!(r.cell(0.0, 500.0), Cell::default());
        r.fill_terrain(|_, _| 7);
        assert_eq!(r.cell(50.0, 10.0).refl, 7);
        let b = Object {
            shape: Shape::Rect {
                c: [50.0, 10.0],
                half: [5.0, 2.0],
                yaw: 0.3,
            },
            material: Material::Building,
            bottom: 0.0,
            top: 12.0,
            refl_delta: 0,
            presence: Presence::Static,
        };
        r.add(&b);
        let c = r.cell(50.0, 10.0);
        assert_eq!((c.refl, c.atten, c.top), (205, 200, 48));
        // Low obstacles block only part of the beam.
        let mut car = b;
        car.top = 1.5;
        car.shape = Shape::Disc {
            c: [80.0, 10.0],
            r: 1.0,
        };
        r.add(&car);
        assert_eq!(r.cell(80.0, 10.0).atten, (200.0 * 0.45) as u8);
        assert_eq!(r.cell(50.0, 14.0).top, 0);
        // A pole thinner than a cell still occupies one.
        let pole = Object {
            shape: Shape::Disc {
                c: [20.05, -5.05],
                r: 0.05,
            },
            material: Material::Pole,
            top: 8.0,
            ..b
        };
        r.add(&pole);
        assert_eq!(r.cell(20.05, -5.05).refl, 225);
        // Roads replace terrain but not obstacles.
        let road = Object {
            shape: Shape::Segment {
                a: [0.0, 10.0],
                b: [100.0, 10.0],
                half_w: 1.0,
            },
            material: Material::Road,
            top: 0.0,
            ..b
        };
        r.add(&road);
        assert_eq!(r.cell(10.0, 10.0).refl, 20);
        assert_eq!(r.cell(50.0, 10.0).refl, 205);
        assert!((r.max_top - 12.0).abs() < 1e-6);
    }
}
