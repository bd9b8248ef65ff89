//! A procedural city: terrain with a gentle slope, a river, a rotated street grid, blocks of
//! flat- and pitched-roof buildings, courtyard blocks, towers, roof details, trees, parking
//! lots with cars, and a few objects that change between dates.
//!
//! The city is a list of objects in a local metric frame (x east, y north, metres from the
//! scene centre; z metres above the WGS84 ellipsoid). [`City::rasterize`] paints it onto a
//! [`HeightField`] for one acquisition state; the truth is the state of the first date
//! without transient objects (cars).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::noise::{fbm, lattice_unit};

/// Class codes of `truth_class.tif`: the ASPRS LAS classification codes.
pub mod class_code {
    pub const GROUND: u8 = 2;
    pub const TREE: u8 = 5;
    pub const BUILDING: u8 = 6;
    pub const WATER: u8 = 9;
    /// Code → name, as written to scene.json.
    pub const TABLE: [(u8, &str); 4] = [
        (GROUND, "ground"),
        (TREE, "tree"),
        (BUILDING, "building"),
        (WATER, "water"),
    ];
}

/// The difficulties of the scene, each controllable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CityConfig {
    /// Terrain height at the scene centre, metres above the WGS84 ellipsoid.
    pub ground_height_m: f64,
    /// Mean terrain slope in percent (a tilted plane plus low-frequency undulation).
    pub terrain_slope_pct: f64,
    /// Terrain undulation amplitude in metres.
    pub terrain_undulation_m: f64,
    pub river: bool,
    /// Height of the landmark tower near the centre (the scene's highest point).
    pub max_tower_height_m: f64,
    /// Further towers per km² (heights 50 m … 85 % of the landmark).
    pub towers_per_km2: f64,
    /// Fraction of low-rise buildings with gable or hip roofs.
    pub pitched_roof_fraction: f64,
    /// Fraction of blocks built as perimeter blocks around a courtyard.
    pub courtyard_fraction: f64,
    /// Ventilation boxes, stair housings, parapets on flat roofs.
    pub roof_details: bool,
    /// Multiplier on the number of trees (0 = none).
    pub tree_density: f64,
    /// Probability that a parking slot or kerb slot holds a car on a given date.
    pub car_probability: f64,
    /// One building demolished and one built between the first and the last date.
    pub changed_buildings: bool,
}

impl Default for CityConfig {
    fn default() -> Self {
        Self {
            ground_height_m: 60.0,
            terrain_slope_pct: 2.0,
            terrain_undulation_m: 4.0,
            river: true,
            max_tower_height_m: 165.0,
            towers_per_km2: 5.0,
            pitched_roof_fraction: 0.35,
            courtyard_fraction: 0.15,
            roof_details: true,
            tree_density: 1.0,
            car_probability: 0.45,
            changed_buildings: true,
        }
    }
}

/// Which objects exist: the truth (`view: None`) or the acquisition of one view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SceneState {
    /// `Some(k)` for view k (transient objects drawn for it), `None` for the truth.
    pub view: Option<usize>,
    /// Whether the buildings that change are in their "after" state.
    pub after_change: bool,
}

impl SceneState {
    pub const TRUTH: SceneState = SceneState {
        view: None,
        after_change: false,
    };
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Presence {
    Always,
    BeforeChange,
    AfterChange,
    /// Present in view k when `lattice_unit(id, k) < probability`; never in the truth.
    Transient {
        id: u64,
        probability: f64,
    },
}

impl Presence {
    fn in_state(self, state: SceneState) -> bool {
        match self {
            Presence::Always => true,
            Presence::BeforeChange => !state.after_change,
            Presence::AfterChange => state.after_change,
            Presence::Transient { id, probability } => state
                .view
                .is_some_and(|k| lattice_unit(id, k as i64, 17) < probability),
        }
    }
}

/// A rectangle rotated by `angle_rad` (its u axis), centred at (cx, cy).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub cx_m: f64,
    pub cy_m: f64,
    pub angle_rad: f64,
    pub half_u_m: f64,
    pub half_v_m: f64,
}

impl Rect {
    fn uv(&self, x: f64, y: f64) -> (f64, f64) {
        let (s, c) = self.angle_rad.sin_cos();
        let (dx, dy) = (x - self.cx_m, y - self.cy_m);
        (dx * c + dy * s, -dx * s + dy * c)
    }

    fn point(&self, u: f64, v: f64) -> (f64, f64) {
        let (s, c) = self.angle_rad.sin_cos();
        (self.cx_m + u * c - v * s, self.cy_m + u * s + v * c)
    }

    fn contains(&self, x: f64, y: f64) -> bool {
        let (u, v) = self.uv(x, y);
        u.abs() <= self.half_u_m && v.abs() <= self.half_v_m
    }

    fn bbox(&self) -> (f64, f64, f64, f64) {
        let corners = [
            self.point(-self.half_u_m, -self.half_v_m),
            self.point(self.half_u_m, -self.half_v_m),
            self.point(self.half_u_m, self.half_v_m),
            self.point(-self.half_u_m, self.half_v_m),
        ];
        let xs = corners.iter().map(|c| c.0);
        let ys = corners.iter().map(|c| c.1);
        (
            xs.clone().fold(f64::MAX, f64::min),
            ys.clone().fold(f64::MAX, f64::min),
            xs.fold(f64::MIN, f64::max),
            ys.fold(f64::MIN, f64::max),
        )
    }

    /// A rectangle in this one's (u, v) frame.
    fn sub(&self, u_m: f64, v_m: f64, half_u_m: f64, half_v_m: f64) -> Rect {
        let (cx_m, cy_m) = self.point(u_m, v_m);
        Rect {
            cx_m,
            cy_m,
            angle_rad: self.angle_rad,
            half_u_m,
            half_v_m,
        }
    }

    /// Derivatives in (u, v) → derivatives in (x, y).
    fn slope_xy(&self, dh_du: f64, dh_dv: f64) -> [f32; 2] {
        let (s, c) = self.angle_rad.sin_cos();
        [
            (dh_du * c - dh_dv * s) as f32,
            (dh_du * s + dh_dv * c) as f32,
        ]
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Roof {
    Flat {
        parapet_m: f64,
    },
    /// Ridge along the rectangle's u axis.
    Gable {
        ridge_m: f64,
    },
    Hip {
        ridge_m: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
struct Building {
    rect: Rect,
    /// Eave (flat roof) height, absolute.
    eave_m: f64,
    roof: Roof,
    /// Half sizes of an open courtyard in the middle.
    courtyard: Option<(f64, f64)>,
    roof_albedo: f64,
    wall_albedo: f64,
    /// Facade with rows of windows.
    windows: bool,
}

impl Building {
    /// Roof height and its (u, v) derivatives at (u, v), `None` outside the footprint.
    fn roof_at(&self, u: f64, v: f64) -> Option<(f64, f64, f64)> {
        let (hu, hv) = (self.rect.half_u_m, self.rect.half_v_m);
        if u.abs() > hu || v.abs() > hv {
            return None;
        }
        if let Some((cu, cv)) = self.courtyard {
            if u.abs() < cu && v.abs() < cv {
                return None;
            }
        }
        Some(match self.roof {
            Roof::Flat { parapet_m } => {
                let edge = (hu - u.abs()).min(hv - v.abs());
                let inner_edge = self
                    .courtyard
                    .map_or(f64::MAX, |(cu, cv)| (u.abs() - cu).max(v.abs() - cv));
                let on_rim = parapet_m > 0.0 && (edge < 0.6 || inner_edge < 0.6);
                (self.eave_m + if on_rim { parapet_m } else { 0.0 }, 0.0, 0.0)
            }
            Roof::Gable { ridge_m } => {
                let h = self.eave_m + ridge_m * (1.0 - v.abs() / hv);
                (h, 0.0, -ridge_m / hv * v.signum())
            }
            Roof::Hip { ridge_m } => {
                let across = ridge_m * (1.0 - v.abs() / hv);
                let along = ridge_m * (hu - u.abs()) / hv;
                if across <= along {
                    (self.eave_m + across, 0.0, -ridge_m / hv * v.signum())
                } else {
                    (self.eave_m + along, -ridge_m / hv * u.signum(), 0.0)
                }
            }
        })
    }
}

/// A solid box on top of whatever is there: roof details, cars.
#[derive(Debug, Clone, PartialEq)]
struct BoxItem {
    rect: Rect,
    top_m: f64,
    albedo: f64,
    class: Option<u8>,
}

/// A change of surface reflectance only: markings, parking lots, calibration targets.
#[derive(Debug, Clone, PartialEq)]
struct Paint {
    rect: Rect,
    albedo: f64,
    /// Whether the surface keeps its fine grain (paving, stains) under the paint; false for
    /// markers, which must stay crisp.
    grain: bool,
}

#[derive(Debug, Clone, PartialEq)]
struct Tree {
    cx_m: f64,
    cy_m: f64,
    radius_m: f64,
    /// Crown top height above the ground.
    height_m: f64,
    albedo: f64,
    seed: u64,
}

#[derive(Debug, Clone, PartialEq)]
enum Item {
    Building(Building),
    Box(BoxItem),
    Paint(Paint),
    Tree(Tree),
}

#[derive(Debug, Clone, PartialEq)]
struct Placed {
    item: Item,
    presence: Presence,
}

/// A feature of known position for checking geometry: a painted target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    pub name: String,
    /// Centre in the local frame (metres east/north of the scene centre).
    pub x_m: f64,
    pub y_m: f64,
    /// Height of the painted surface, metres above the ellipsoid.
    pub h_m: f64,
    /// Side of the bright square.
    pub size_m: f64,
}

/// The extent of the local frame the city fills: x in [x_min, x_max], y likewise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Extent {
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
}

#[derive(Debug, Clone, PartialEq)]
struct River {
    angle_rad: f64,
    offset_m: f64,
    amplitude_m: f64,
    wavelength_m: f64,
    phase_rad: f64,
    width_m: f64,
}

impl River {
    /// Signed distance from the centre line, and the centre-line point nearest (approx.).
    fn distance(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let (s, c) = self.angle_rad.sin_cos();
        let along = x * c + y * s;
        let across = -x * s + y * c;
        let k = std::f64::consts::TAU / self.wavelength_m;
        let centre = self.offset_m + self.amplitude_m * (k * along + self.phase_rad).sin();
        let slope = self.amplitude_m * k * (k * along + self.phase_rad).cos();
        let d = (across - centre) / (1.0 + slope * slope).sqrt();
        let (px, py) = (along * c - centre * s, along * s + centre * c);
        (d, px, py)
    }
}

/// One set of parallel streets: centre positions and widths along one axis.
#[derive(Debug, Clone, PartialEq)]
struct Streets {
    centres_m: Vec<f64>,
    widths_m: Vec<f64>,
}

impl Streets {
    /// Signed offset from the nearest street centre and that street's width.
    fn nearest(&self, p: f64) -> (f64, f64) {
        let i = self.centres_m.partition_point(|&c| c < p);
        let mut best = (f64::MAX, 0.0);
        for j in [i.saturating_sub(1), i.min(self.centres_m.len() - 1)] {
            let d = p - self.centres_m[j];
            if d.abs() < best.0.abs() {
                best = (d, self.widths_m[j]);
            }
        }
        best
    }

    fn generate(rng: &mut ChaCha8Rng, reach_m: f64) -> Self {
        let mut centres_m = Vec::new();
        let mut widths_m = Vec::new();
        let mut p = -reach_m - rng.gen_range(0.0..60.0);
        while p < reach_m + 120.0 {
            let avenue = rng.gen_bool(0.2);
            let width = if avenue {
                rng.gen_range(18.0..24.0)
            } else {
                rng.gen_range(10.0..15.0)
            };
            centres_m.push(p);
            widths_m.push(width);
            p += width / 2.0 + rng.gen_range(48.0..105.0) + 7.0;
        }
        Streets {
            centres_m,
            widths_m,
        }
    }
}

const SIDEWALK_M: f64 = 2.5;

/// The procedural city: objects in the local frame plus the terrain and street functions.
#[derive(Debug, Clone, PartialEq)]
pub struct City {
    pub seed: u64,
    pub config: CityConfig,
    pub extent: Extent,
    terrain_dir_rad: f64,
    grid_angle_rad: f64,
    streets_u: Streets,
    streets_v: Streets,
    river: Option<River>,
    items: Vec<Placed>,
    pub markers: Vec<Marker>,
}

/// A raster grid in the local frame: `width × height` cells of `gsd_m`, top-left corner at
/// (x0_m, y0_m); cell (i, j) has its centre at (x0 + (i + ½)·gsd, y0 − (j + ½)·gsd).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    pub width: usize,
    pub height: usize,
    pub gsd_m: f64,
    pub x0_m: f64,
    pub y0_m: f64,
}

impl GridSpec {
    pub fn cell_centre(&self, i: usize, j: usize) -> (f64, f64) {
        (
            self.x0_m + (i as f64 + 0.5) * self.gsd_m,
            self.y0_m - (j as f64 + 0.5) * self.gsd_m,
        )
    }

    /// Continuous grid coordinates (cells, origin top-left corner) of a local point.
    pub fn to_grid(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        (
            (x_m - self.x0_m) / self.gsd_m,
            (self.y0_m - y_m) / self.gsd_m,
        )
    }

    fn cell_range(
        &self,
        (x_min, y_min, x_max, y_max): (f64, f64, f64, f64),
    ) -> Option<(usize, usize, usize, usize)> {
        let (gx0, gy0) = self.to_grid(x_min, y_max);
        let (gx1, gy1) = self.to_grid(x_max, y_min);
        let i0 = gx0.floor().max(0.0) as usize;
        let j0 = gy0.floor().max(0.0) as usize;
        let i1 = (gx1.ceil().max(0.0) as usize).min(self.width);
        let j1 = (gy1.ceil().max(0.0) as usize).min(self.height);
        (i0 < i1 && j0 < j1).then_some((i0, j0, i1, j1))
    }
}

/// Sides of the tiles holding the maximum height, coarse to fine, for skipping empty space.
pub const TILE_LEVELS_CELLS: [usize; 2] = [64, 8];

/// The maximum surface height over each `cells × cells` tile.
#[derive(Debug, Clone)]
pub struct TileLevel {
    pub cells: usize,
    pub tiles_x: usize,
    pub max_m: Vec<f32>,
}

/// The rasterised surface for one state: solid surface (ground, buildings, cars), tree
/// canopy with its opacity, bare ground, classes and the reflectance the renderer needs.
#[derive(Debug, Clone)]
pub struct HeightField {
    pub spec: GridSpec,
    pub solid_m: Vec<f32>,
    /// Canopy top, `f32::NEG_INFINITY` where there is none.
    pub canopy_m: Vec<f32>,
    pub canopy_alpha: Vec<f32>,
    pub canopy_albedo: Vec<f32>,
    pub dtm_m: Vec<f32>,
    pub class: Vec<u8>,
    pub albedo: Vec<f32>,
    /// (∂z/∂x, ∂z/∂y) of the solid surface.
    pub slope: Vec<[f32; 2]>,
    pub wall_albedo: Vec<f32>,
    /// Orientation of the building a cell belongs to (its walls' u axis).
    pub wall_angle_rad: Vec<f32>,
    pub windows: Vec<bool>,
    /// Max of solid and canopy over tiles, coarse to fine ([`TILE_LEVELS_CELLS`]).
    pub tiles: Vec<TileLevel>,
    pub max_m: f32,
    pub min_m: f32,
}

impl HeightField {
    #[inline]
    pub fn idx(&self, i: usize, j: usize) -> usize {
        j * self.spec.width + i
    }

    /// The first-return surface: max of solid and canopy.
    pub fn surface_m(&self) -> Vec<f32> {
        self.solid_m
            .iter()
            .zip(&self.canopy_m)
            .map(|(&s, &c)| s.max(c))
            .collect()
    }

    fn finish(&mut self) {
        let w = self.spec.width;
        let h = self.spec.height;
        let top: Vec<f32> = self.surface_m();
        self.max_m = top.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        self.min_m = self.solid_m.iter().cloned().fold(f32::INFINITY, f32::min);
        self.tiles = TILE_LEVELS_CELLS
            .iter()
            .map(|&cells| {
                let tiles_x = w.div_ceil(cells);
                let mut max_m = vec![f32::NEG_INFINITY; tiles_x * h.div_ceil(cells)];
                for j in 0..h {
                    for i in 0..w {
                        let t = (j / cells) * tiles_x + i / cells;
                        max_m[t] = max_m[t].max(top[j * w + i]);
                    }
                }
                TileLevel {
                    cells,
                    tiles_x,
                    max_m,
                }
            })
            .collect();
    }
}

impl City {
    /// The named calibration marker (`helipad`, `calibration_target`), if the city has it.
    pub fn marker(&self, name: &str) -> Option<&Marker> {
        self.markers.iter().find(|m| m.name == name)
    }

    /// Generates the city for `seed` filling `extent` (plus a margin).
    pub fn generate(seed: u64, config: &CityConfig, extent: Extent) -> City {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let half_diag =
            ((extent.x_max_m - extent.x_min_m).hypot(extent.y_max_m - extent.y_min_m)) / 2.0;
        let reach = half_diag + 60.0;
        let grid_angle_rad = rng.gen_range(-25f64..25.0).to_radians();
        let streets_u = Streets::generate(&mut rng, reach);
        let streets_v = Streets::generate(&mut rng, reach);
        let terrain_dir_rad = rng.gen_range(0.0..std::f64::consts::TAU);
        let span = (extent.x_max_m - extent.x_min_m).min(extent.y_max_m - extent.y_min_m);
        let river = config.river.then(|| River {
            angle_rad: rng.gen_range(-0.6..0.6) + grid_angle_rad + std::f64::consts::FRAC_PI_4,
            offset_m: rng.gen_range(0.18..0.32) * span * if rng.gen_bool(0.5) { 1.0 } else { -1.0 },
            amplitude_m: rng.gen_range(8.0..30.0),
            wavelength_m: rng.gen_range(250.0..500.0),
            phase_rad: rng.gen_range(0.0..std::f64::consts::TAU),
            width_m: rng.gen_range(22.0..36.0),
        });
        let mut city = City {
            seed,
            config: config.clone(),
            extent,
            terrain_dir_rad,
            grid_angle_rad,
            streets_u,
            streets_v,
            river,
            items: Vec::new(),
            markers: Vec::new(),
        };
        city.build_blocks(&mut rng);
        city
    }

    /// Bare-earth height at a local point, before the river is carved.
    pub fn terrain_m(&self, x: f64, y: f64) -> f64 {
        let (s, c) = self.terrain_dir_rad.sin_cos();
        let tilt = self.config.terrain_slope_pct / 100.0 * (x * c + y * s);
        let undulation = self.config.terrain_undulation_m
            * 2.0
            * (fbm(self.seed ^ 0x7e77, x, y, 450.0, 3) - 0.5);
        self.config.ground_height_m + tilt + undulation
    }

    /// Bare ground including the river bed (the water surface where there is water), and
    /// whether the point is water.
    pub fn dtm_m(&self, x: f64, y: f64) -> (f64, bool) {
        let terrain = self.terrain_m(x, y);
        let Some(river) = &self.river else {
            return (terrain, false);
        };
        let (d, px, py) = river.distance(x, y);
        let half = river.width_m / 2.0;
        let bank = 9.0;
        if d.abs() >= half + bank || self.on_street(x, y).is_some() {
            return (terrain, false);
        }
        let water_m = self.terrain_m(px, py) - 3.0;
        if d.abs() < half {
            (water_m, true)
        } else {
            let t = (d.abs() - half) / bank;
            let t = t * t * (3.0 - 2.0 * t);
            (water_m + 0.6 + (terrain - water_m - 0.6) * t, false)
        }
    }

    fn grid_uv(&self, x: f64, y: f64) -> (f64, f64) {
        let (s, c) = self.grid_angle_rad.sin_cos();
        (x * c + y * s, -x * s + y * c)
    }

    /// Offset across the street (signed, metres from its centre line), the street's width
    /// and the position along it, when (x, y) is on a street.
    fn on_street(&self, x: f64, y: f64) -> Option<(f64, f64, f64)> {
        let (u, v) = self.grid_uv(x, y);
        let (du, wu) = self.streets_u.nearest(u);
        let (dv, wv) = self.streets_v.nearest(v);
        if du.abs() < wu / 2.0 {
            Some((du, wu, v))
        } else if dv.abs() < wv / 2.0 {
            Some((dv, wv, u))
        } else {
            None
        }
    }

    fn is_water_or_bank(&self, x: f64, y: f64) -> bool {
        self.river
            .as_ref()
            .is_some_and(|r| r.distance(x, y).0.abs() < r.width_m / 2.0 + 6.0)
    }

    /// Ground cover before any object: asphalt with markings, sidewalks, grass/soil, water.
    fn ground_albedo(&self, x: f64, y: f64, water: bool) -> f64 {
        let n = fbm(self.seed ^ 0x9a55, x, y, 6.0, 3);
        if water {
            return 0.045 + 0.02 * fbm(self.seed ^ 0x3a7e, x, y, 3.0, 2);
        }
        if let Some((across, width, along)) = self.on_street(x, y) {
            let dashed = across.abs() < 0.12 && along.rem_euclid(9.0) < 4.5;
            let kerb_line = (width / 2.0 - across.abs() - 0.5).abs() < 0.1;
            let crossing_noise = fbm(self.seed ^ 0x0a5f, x, y, 25.0, 2);
            return if dashed || kerb_line {
                0.55
            } else {
                0.065 + 0.04 * n + 0.03 * crossing_noise
            };
        }
        let (u, v) = self.grid_uv(x, y);
        let (du, wu) = self.streets_u.nearest(u);
        let (dv, wv) = self.streets_v.nearest(v);
        let grain = self.grain(x, y);
        if du.abs() < wu / 2.0 + SIDEWALK_M || dv.abs() < wv / 2.0 + SIDEWALK_M {
            return (0.24 + 0.05 * n) * grain;
        }
        let patch = fbm(self.seed ^ 0x51d, x, y, 40.0, 3);
        if patch > 0.62 {
            (0.2 + 0.06 * n) * grain // bare soil
        } else {
            (0.12 + 0.05 * n) * grain // grass
        }
    }

    /// Fine grain of a surface at the scale of a few pixels (grass clumps, paving, gravel,
    /// stains), a reflectance factor around 1 with a standard deviation of about 8 %: what
    /// real 0.5 m imagery shows on lawns and plazas, and what a matcher needs there.
    fn grain(&self, x: f64, y: f64) -> f64 {
        0.7 + 0.6 * fbm(self.seed ^ 0x96a1, x, y, 1.5, 3)
    }

    /// Blocks between streets, as rectangles inside the sidewalks.
    fn blocks(&self) -> Vec<Rect> {
        let mut blocks = Vec::new();
        let su = &self.streets_u;
        let sv = &self.streets_v;
        for a in 0..su.centres_m.len().saturating_sub(1) {
            let u0 = su.centres_m[a] + su.widths_m[a] / 2.0 + SIDEWALK_M;
            let u1 = su.centres_m[a + 1] - su.widths_m[a + 1] / 2.0 - SIDEWALK_M;
            for b in 0..sv.centres_m.len().saturating_sub(1) {
                let v0 = sv.centres_m[b] + sv.widths_m[b] / 2.0 + SIDEWALK_M;
                let v1 = sv.centres_m[b + 1] - sv.widths_m[b + 1] / 2.0 - SIDEWALK_M;
                let (uc, vc) = ((u0 + u1) / 2.0, (v0 + v1) / 2.0);
                let (s, c) = self.grid_angle_rad.sin_cos();
                let rect = Rect {
                    cx_m: uc * c - vc * s,
                    cy_m: uc * s + vc * c,
                    angle_rad: self.grid_angle_rad,
                    half_u_m: (u1 - u0) / 2.0,
                    half_v_m: (v1 - v0) / 2.0,
                };
                let (x0, y0, x1, y1) = rect.bbox();
                let e = &self.extent;
                if x1 > e.x_min_m - 40.0
                    && x0 < e.x_max_m + 40.0
                    && y1 > e.y_min_m - 40.0
                    && y0 < e.y_max_m + 40.0
                {
                    blocks.push(rect);
                }
            }
        }
        blocks
    }

    fn min_terrain_under(&self, rect: &Rect) -> f64 {
        let mut lowest = f64::MAX;
        for (u, v) in [
            (-1.0, -1.0),
            (1.0, -1.0),
            (1.0, 1.0),
            (-1.0, 1.0),
            (0.0, 0.0),
        ] {
            let (x, y) = rect.point(u * rect.half_u_m, v * rect.half_v_m);
            lowest = lowest.min(self.terrain_m(x, y));
        }
        lowest
    }

    fn push(&mut self, item: Item, presence: Presence) {
        self.items.push(Placed { item, presence });
    }

    fn build_blocks(&mut self, rng: &mut ChaCha8Rng) {
        let mut blocks = self.blocks();
        // The landmark tower takes the block nearest the centre, the calibration plaza the next.
        blocks.sort_by(|a, b| a.cx_m.hypot(a.cy_m).total_cmp(&b.cx_m.hypot(b.cy_m)));
        let e = self.extent;
        let area_km2 = (e.x_max_m - e.x_min_m) * (e.y_max_m - e.y_min_m) / 1e6;
        let tower_probability =
            (self.config.towers_per_km2 * area_km2 / blocks.len().max(1) as f64).min(0.5);
        let mut changed_done = !self.config.changed_buildings;
        let mut added_done = !self.config.changed_buildings;
        let mut car_id = self.seed.wrapping_mul(0x2545_F491_4F6C_DD1D);
        let mut landmark_done = false;
        let mut plaza_done = false;
        for (index, block) in blocks.iter().enumerate() {
            let riverside = self.block_touches_river(block);
            if !landmark_done && !riverside {
                landmark_done = true;
                self.landmark_tower(rng, block);
            } else if !plaza_done && !riverside {
                plaza_done = true;
                self.calibration_plaza(rng, block);
            } else if riverside {
                self.park(rng, block, 1.2);
            } else {
                let r: f64 = rng.gen();
                let tower_max_m = 0.85 * self.config.max_tower_height_m;
                if r < tower_probability && tower_max_m > 55.0 {
                    let h = rng.gen_range(50.0..tower_max_m);
                    self.tower(rng, block, h, false);
                } else if r < tower_probability + 0.1 {
                    self.park(rng, block, 1.0);
                } else if r < tower_probability + 0.18 {
                    let change = if added_done {
                        None
                    } else {
                        Some(Presence::AfterChange)
                    };
                    added_done = true;
                    self.parking(rng, block, &mut car_id, change);
                } else if r < tower_probability + 0.18 + self.config.courtyard_fraction {
                    self.courtyard_block(rng, block);
                } else {
                    let demolish = !changed_done && index > 3;
                    changed_done |= demolish;
                    self.parcels(rng, block, demolish);
                }
            }
        }
        self.street_trees_and_cars(rng, &mut car_id);
    }

    fn block_touches_river(&self, block: &Rect) -> bool {
        let steps = 5;
        (0..=steps).any(|a| {
            (0..=steps).any(|b| {
                let u = (a as f64 / steps as f64 * 2.0 - 1.0) * block.half_u_m;
                let v = (b as f64 / steps as f64 * 2.0 - 1.0) * block.half_v_m;
                let (x, y) = block.point(u, v);
                self.is_water_or_bank(x, y)
            })
        })
    }

    fn random_building(
        &self,
        rng: &mut ChaCha8Rng,
        rect: Rect,
        height_m: f64,
        allow_pitched: bool,
    ) -> Building {
        let base = self.min_terrain_under(&rect);
        let pitched =
            allow_pitched && rng.gen_bool(self.config.pitched_roof_fraction.clamp(0.0, 1.0));
        let roof = if pitched {
            let ridge_m = rect.half_v_m * rng.gen_range(0.45..0.8);
            if rng.gen_bool(0.5) {
                Roof::Gable { ridge_m }
            } else {
                Roof::Hip { ridge_m }
            }
        } else {
            Roof::Flat {
                parapet_m: if self.config.roof_details && rng.gen_bool(0.6) {
                    rng.gen_range(0.5..1.2)
                } else {
                    0.0
                },
            }
        };
        let roof_albedo = if pitched {
            // Tiles (reddish, darker in panchromatic) or slate/metal.
            *[0.16, 0.2, 0.13, 0.3]
                .get(rng.gen_range(0..4))
                .unwrap_or(&0.2)
        } else {
            rng.gen_range(0.12..0.42)
        };
        Building {
            rect,
            eave_m: base + height_m,
            roof,
            courtyard: None,
            roof_albedo,
            wall_albedo: rng.gen_range(0.2..0.45),
            windows: height_m > 6.0,
        }
    }

    fn roof_details(&mut self, rng: &mut ChaCha8Rng, building: &Building, presence: Presence) {
        if !self.config.roof_details || !matches!(building.roof, Roof::Flat { .. }) {
            return;
        }
        let r = building.rect;
        let count = ((r.half_u_m * r.half_v_m) / 60.0).round().clamp(1.0, 12.0) as usize;
        for _ in 0..count {
            let (hu, hv) = (rng.gen_range(0.5..1.8), rng.gen_range(0.5..1.6));
            let margin_u = r.half_u_m - hu - 1.0;
            let margin_v = r.half_v_m - hv - 1.0;
            if margin_u <= 0.0 || margin_v <= 0.0 {
                continue;
            }
            let (u, v) = (
                rng.gen_range(-margin_u..margin_u),
                rng.gen_range(-margin_v..margin_v),
            );
            if let Some((cu, cv)) = building.courtyard {
                if u.abs() < cu + hu + 0.5 && v.abs() < cv + hv + 0.5 {
                    continue;
                }
            }
            let rect = r.sub(u, v, hu, hv);
            self.push(
                Item::Box(BoxItem {
                    rect,
                    top_m: building.eave_m + rng.gen_range(0.8..2.5),
                    albedo: rng.gen_range(0.3..0.6),
                    class: Some(super::city::class_code::BUILDING),
                }),
                presence,
            );
        }
        // A stair/lift housing on larger roofs.
        if r.half_u_m > 8.0 && r.half_v_m > 6.0 && building.courtyard.is_none() {
            let rect = r.sub(rng.gen_range(-3.0..3.0), rng.gen_range(-2.0..2.0), 2.5, 2.0);
            self.push(
                Item::Box(BoxItem {
                    rect,
                    top_m: building.eave_m + 3.0,
                    albedo: building.roof_albedo * 1.1,
                    class: Some(class_code::BUILDING),
                }),
                presence,
            );
        }
    }

    fn push_building(&mut self, rng: &mut ChaCha8Rng, building: Building, presence: Presence) {
        let b = building.clone();
        self.push(Item::Building(building), presence);
        self.roof_details(rng, &b, presence);
    }

    fn landmark_tower(&mut self, rng: &mut ChaCha8Rng, block: &Rect) {
        let h = self.config.max_tower_height_m;
        if h < 3.0 {
            // No landmark tower asked for: an ordinary block.
            return self.parcels(rng, block, false);
        }
        self.tower(rng, block, h, true);
    }

    fn tower(&mut self, rng: &mut ChaCha8Rng, block: &Rect, height_m: f64, landmark: bool) {
        let half = rng
            .gen_range(10.0..17.0f64)
            .min(block.half_u_m.min(block.half_v_m) - 1.0)
            .max(4.0);
        let base = self.min_terrain_under(block);
        // Podium over most of the block, lower than the tower.
        let podium = Building {
            rect: block.sub(0.0, 0.0, block.half_u_m - 2.0, block.half_v_m - 2.0),
            eave_m: base + rng.gen_range(6.0..14.0f64).min(0.5 * height_m),
            roof: Roof::Flat { parapet_m: 0.8 },
            courtyard: None,
            roof_albedo: rng.gen_range(0.2..0.35),
            wall_albedo: rng.gen_range(0.25..0.4),
            windows: true,
        };
        if height_m >= 20.0 {
            self.push_building(rng, podium, Presence::Always);
        }
        let rect = block.sub(
            rng.gen_range(-3.0..3.0),
            rng.gen_range(-3.0..3.0),
            half,
            half * rng.gen_range(0.8..1.0),
        );
        let tower = Building {
            rect,
            eave_m: base + height_m,
            roof: Roof::Flat { parapet_m: 1.0 },
            courtyard: None,
            roof_albedo: if landmark {
                0.07
            } else {
                rng.gen_range(0.1..0.3)
            },
            wall_albedo: rng.gen_range(0.15..0.5),
            windows: true,
        };
        if landmark {
            // A helipad: a bright square on a dark roof, the top of the scene.
            self.push(Item::Building(tower.clone()), Presence::Always);
            let size_m = (half * 0.7).min(7.0);
            let pad = rect.sub(0.0, 0.0, size_m / 2.0, size_m / 2.0);
            self.push(
                Item::Paint(Paint {
                    rect: pad,
                    albedo: 0.85,
                    grain: false,
                }),
                Presence::Always,
            );
            self.markers.push(Marker {
                name: "helipad".into(),
                x_m: rect.cx_m,
                y_m: rect.cy_m,
                h_m: tower.eave_m,
                size_m,
            });
        } else {
            self.push_building(rng, tower, Presence::Always);
        }
    }

    /// A paved plaza with a calibration target (dark square with a bright centre) and trees.
    fn calibration_plaza(&mut self, rng: &mut ChaCha8Rng, block: &Rect) {
        self.push(
            Item::Paint(Paint {
                rect: block.sub(0.0, 0.0, block.half_u_m, block.half_v_m),
                albedo: 0.2,
                grain: true,
            }),
            Presence::Always,
        );
        let size_m = 6.0;
        let (u, v) = (
            rng.gen_range(-0.3..0.3) * block.half_u_m,
            rng.gen_range(-0.3..0.3) * block.half_v_m,
        );
        let dark = block.sub(u, v, size_m, size_m);
        let bright = block.sub(u, v, size_m / 2.0, size_m / 2.0);
        self.push(
            Item::Paint(Paint {
                rect: dark,
                albedo: 0.04,
                grain: false,
            }),
            Presence::Always,
        );
        self.push(
            Item::Paint(Paint {
                rect: bright,
                albedo: 0.9,
                grain: false,
            }),
            Presence::Always,
        );
        let (x, y) = block.point(u, v);
        // The plaza is flat ground: the marker height is the terrain there.
        self.markers.push(Marker {
            name: "calibration_target".into(),
            x_m: x,
            y_m: y,
            h_m: self.terrain_m(x, y),
            size_m,
        });
        // Trees around the plaza edge.
        let n = (8.0 * self.config.tree_density).round() as usize;
        for k in 0..n {
            let t = k as f64 / n.max(1) as f64 * std::f64::consts::TAU;
            let (u, v) = (
                (block.half_u_m - 4.0) * t.cos(),
                (block.half_v_m - 4.0) * t.sin(),
            );
            let (x, y) = block.point(u, v);
            self.push_tree(rng, (x, y), (2.5, 4.0), (7.0, 12.0));
        }
    }

    /// A tree at (x, y) with crown radius and height drawn from the given ranges (metres).
    fn push_tree(
        &mut self,
        rng: &mut ChaCha8Rng,
        (x, y): (f64, f64),
        radius_m: (f64, f64),
        height_m: (f64, f64),
    ) {
        let tree = Tree {
            cx_m: x,
            cy_m: y,
            radius_m: rng.gen_range(radius_m.0..radius_m.1),
            height_m: rng.gen_range(height_m.0..height_m.1),
            albedo: rng.gen_range(0.08..0.13),
            seed: rng.gen(),
        };
        self.push(Item::Tree(tree), Presence::Always);
    }

    fn park(&mut self, rng: &mut ChaCha8Rng, block: &Rect, density: f64) {
        let area = 4.0 * block.half_u_m * block.half_v_m;
        let n = (area / 90.0 * density * self.config.tree_density).round() as usize;
        // Trees in clumps.
        let clumps = (n / 8).max(1);
        let centres: Vec<(f64, f64)> = (0..clumps)
            .map(|_| {
                (
                    rng.gen_range(-0.8..0.8) * block.half_u_m,
                    rng.gen_range(-0.8..0.8) * block.half_v_m,
                )
            })
            .collect();
        for k in 0..n {
            let (cu, cv) = centres[k % clumps];
            let u = (cu + rng.gen_range(-14.0..14.0))
                .clamp(-block.half_u_m + 2.0, block.half_u_m - 2.0);
            let v = (cv + rng.gen_range(-14.0..14.0))
                .clamp(-block.half_v_m + 2.0, block.half_v_m - 2.0);
            let (x, y) = block.point(u, v);
            if self.dtm_m(x, y).1 {
                continue;
            }
            self.push_tree(rng, (x, y), (2.5, 6.0), (6.0, 18.0));
        }
    }

    fn parking(
        &mut self,
        rng: &mut ChaCha8Rng,
        block: &Rect,
        car_id: &mut u64,
        new_building: Option<Presence>,
    ) {
        let lot = block.sub(0.0, 0.0, block.half_u_m - 1.0, block.half_v_m - 1.0);
        self.push(
            Item::Paint(Paint {
                rect: lot,
                albedo: 0.09,
                grain: true,
            }),
            Presence::Always,
        );
        // Rows of 2.5 m × 5 m slots along u.
        let base = self.min_terrain_under(&lot);
        let mut v = -lot.half_v_m + 3.0;
        while v + 3.0 < lot.half_v_m {
            let mut u = -lot.half_u_m + 2.0;
            while u + 2.0 < lot.half_u_m {
                let (x, y) = lot.point(u, v);
                *car_id = car_id.wrapping_add(1);
                let presence = match new_building {
                    Some(_) => Presence::Transient {
                        id: *car_id,
                        probability: self.config.car_probability * 0.5,
                    },
                    None => Presence::Transient {
                        id: *car_id,
                        probability: self.config.car_probability,
                    },
                };
                let ground = self.terrain_m(x, y).max(base);
                self.push_car(rng, lot.sub(u, v, 0.95, 2.25), ground, presence);
                self.push(
                    Item::Paint(Paint {
                        rect: lot.sub(u - 1.3, v, 0.06, 2.5),
                        albedo: 0.5,
                        grain: false,
                    }),
                    Presence::Always,
                );
                u += 2.6;
            }
            v += 6.5;
        }
        if let Some(presence) = new_building {
            // Built between the dates over part of the lot.
            let rect = lot.sub(0.0, 0.0, lot.half_u_m * 0.6, lot.half_v_m * 0.6);
            let height = rng.gen_range(9.0..20.0);
            let mut building = self.random_building(rng, rect, height, false);
            building.eave_m = building.eave_m.max(base + 9.0);
            self.push_building(rng, building, presence);
        }
    }

    fn push_car(&mut self, rng: &mut ChaCha8Rng, rect: Rect, ground_m: f64, presence: Presence) {
        let albedo = *[0.05, 0.08, 0.35, 0.6, 0.7, 0.2]
            .get(rng.gen_range(0..6))
            .unwrap_or(&0.3);
        self.push(
            Item::Box(BoxItem {
                rect,
                top_m: ground_m + rng.gen_range(1.4..1.7),
                albedo,
                class: None,
            }),
            presence,
        );
    }

    fn courtyard_block(&mut self, rng: &mut ChaCha8Rng, block: &Rect) {
        let depth = rng.gen_range(10.0..15.0);
        let rect = block.sub(
            0.0,
            0.0,
            block.half_u_m - rng.gen_range(0.0..2.0),
            block.half_v_m - rng.gen_range(0.0..2.0),
        );
        if rect.half_u_m < depth + 6.0 || rect.half_v_m < depth + 6.0 {
            return self.parcels(rng, block, false);
        }
        let height = rng.gen_range(12.0..28.0);
        let mut building = self.random_building(rng, rect, height, false);
        building.courtyard = Some((rect.half_u_m - depth, rect.half_v_m - depth));
        self.push_building(rng, building, Presence::Always);
        for _ in 0..(2.0 * self.config.tree_density).round() as usize {
            let (x, y) = rect.point(
                rng.gen_range(-0.4..0.4) * (rect.half_u_m - depth),
                rng.gen_range(-0.4..0.4) * (rect.half_v_m - depth),
            );
            self.push_tree(rng, (x, y), (2.0, 4.0), (6.0, 10.0));
        }
    }

    /// A row of parcels along the block's longer side, each with its own building.
    fn parcels(&mut self, rng: &mut ChaCha8Rng, block: &Rect, demolish_one: bool) {
        let along_u = block.half_u_m >= block.half_v_m;
        let (len, depth) = if along_u {
            (block.half_u_m, block.half_v_m)
        } else {
            (block.half_v_m, block.half_u_m)
        };
        // Two rows back to back when the block is deep.
        let rows: Vec<f64> = if depth > 22.0 {
            vec![-depth / 2.0, depth / 2.0]
        } else {
            vec![0.0]
        };
        let row_half = depth / rows.len() as f64;
        let mut demolish_pending = demolish_one;
        for &row_c in &rows {
            let mut s = -len;
            while s < len - 6.0 {
                let width = rng.gen_range(12.0..30.0f64).min(len - s);
                let setback = rng.gen_range(0.0..3.5);
                let (pu, pv) = (s + width / 2.0, row_c);
                let (hu, hv) = ((width / 2.0 - 1.0).max(3.0), (row_half - setback).max(3.0));
                let rect = if along_u {
                    block.sub(pu, pv, hu, hv)
                } else {
                    block.sub(pv, pu, hv, hu)
                };
                let rect = if along_u {
                    rect
                } else {
                    Rect {
                        angle_rad: rect.angle_rad + std::f64::consts::FRAC_PI_2,
                        half_u_m: rect.half_v_m,
                        half_v_m: rect.half_u_m,
                        ..rect
                    }
                };
                s += width;
                if rng.gen_bool(0.12) {
                    // A garden with a tree.
                    self.push_tree(rng, (rect.cx_m, rect.cy_m), (2.5, 4.5), (6.0, 12.0));
                    continue;
                }
                let height = if rng.gen_bool(0.25) {
                    rng.gen_range(14.0..40.0)
                } else {
                    rng.gen_range(3.0..13.0)
                };
                let building = self.random_building(rng, rect, height, height < 14.0);
                let presence = if demolish_pending && height < 20.0 {
                    demolish_pending = false;
                    Presence::BeforeChange
                } else {
                    Presence::Always
                };
                self.push_building(rng, building, presence);
            }
        }
    }

    fn street_trees_and_cars(&mut self, rng: &mut ChaCha8Rng, car_id: &mut u64) {
        let e = self.extent;
        let reach = (e.x_max_m - e.x_min_m).hypot(e.y_max_m - e.y_min_m) / 2.0 + 30.0;
        let (s, c) = self.grid_angle_rad.sin_cos();
        let to_xy = |u: f64, v: f64| (u * c - v * s, u * s + v * c);
        let streets: Vec<(bool, f64, f64)> = self
            .streets_u
            .centres_m
            .iter()
            .zip(&self.streets_u.widths_m)
            .map(|(&p, &w)| (true, p, w))
            .chain(
                self.streets_v
                    .centres_m
                    .iter()
                    .zip(&self.streets_v.widths_m)
                    .map(|(&p, &w)| (false, p, w)),
            )
            .collect();
        for (is_u, centre, width) in streets {
            let tree_lined = rng.gen_bool((0.5 * self.config.tree_density).clamp(0.0, 1.0));
            let spacing = rng.gen_range(8.0..12.0);
            let mut t = -reach;
            while t < reach {
                for side in [-1.0, 1.0] {
                    let off = centre + side * (width / 2.0 + 1.2);
                    let (x, y) = if is_u { to_xy(off, t) } else { to_xy(t, off) };
                    let inside = x > e.x_min_m - 20.0
                        && x < e.x_max_m + 20.0
                        && y > e.y_min_m - 20.0
                        && y < e.y_max_m + 20.0;
                    if tree_lined
                        && inside
                        && self.on_street(x, y).is_none()
                        && !self.is_water_or_bank(x, y)
                        && rng.gen_bool(0.85)
                    {
                        self.push_tree(rng, (x, y), (2.0, 3.5), (6.0, 11.0));
                    }
                    // Kerbside parking, cars along the street.
                    let car_off = centre + side * (width / 2.0 - 1.4);
                    let (cx, cy) = if is_u {
                        to_xy(car_off, t)
                    } else {
                        to_xy(t, car_off)
                    };
                    if inside && !self.is_water_or_bank(cx, cy) && rng.gen_bool(0.5) {
                        *car_id = car_id.wrapping_add(1);
                        let angle = self.grid_angle_rad
                            + if is_u {
                                std::f64::consts::FRAC_PI_2
                            } else {
                                0.0
                            };
                        let rect = Rect {
                            cx_m: cx,
                            cy_m: cy,
                            angle_rad: angle,
                            half_u_m: 2.25,
                            half_v_m: 0.95,
                        };
                        let ground = self.terrain_m(cx, cy);
                        self.push_car(
                            rng,
                            rect,
                            ground,
                            Presence::Transient {
                                id: *car_id,
                                probability: self.config.car_probability,
                            },
                        );
                    }
                }
                t += spacing;
            }
        }
    }

    /// Paints the city in `state` onto `spec`.
    pub fn rasterize(&self, spec: GridSpec, state: SceneState) -> HeightField {
        self.rasterize_on(self.ground(spec), state)
    }

    /// Paints the objects present in `state` onto a copy of a bare-ground field from
    /// [`City::ground`] (which is the same for every state, so it can be computed once).
    pub fn rasterize_on(&self, mut field: HeightField, state: SceneState) -> HeightField {
        for placed in &self.items {
            if placed.presence.in_state(state) {
                self.paint_item(&mut field, &placed.item);
            }
        }
        field.finish();
        field
    }

    /// The bare ground on `spec`: terrain, river, streets, sidewalks, grass and soil.
    pub fn ground(&self, spec: GridSpec) -> HeightField {
        let n = spec.width * spec.height;
        let w = spec.width;
        let cells: Vec<(f32, u8, f32)> = (0..spec.height)
            .into_par_iter()
            .flat_map_iter(|j| {
                (0..w).map(move |i| {
                    let (x, y) = spec.cell_centre(i, j);
                    let (h, water) = self.dtm_m(x, y);
                    let class = if water {
                        class_code::WATER
                    } else {
                        class_code::GROUND
                    };
                    (h as f32, class, self.ground_albedo(x, y, water) as f32)
                })
            })
            .collect();
        let dtm_m: Vec<f32> = cells.iter().map(|c| c.0).collect();
        // Central differences on the grid (one-sided at the border).
        let slope: Vec<[f32; 2]> = (0..n)
            .into_par_iter()
            .map(|k| {
                let (i, j) = (k % w, k / w);
                let (i0, i1) = (i.saturating_sub(1), (i + 1).min(w - 1));
                let (j0, j1) = (j.saturating_sub(1), (j + 1).min(spec.height - 1));
                let g = spec.gsd_m as f32;
                let gx = (dtm_m[j * w + i1] - dtm_m[j * w + i0]) / (g * (i1 - i0).max(1) as f32);
                let gy = -(dtm_m[j1 * w + i] - dtm_m[j0 * w + i]) / (g * (j1 - j0).max(1) as f32);
                [gx, gy]
            })
            .collect();
        HeightField {
            spec,
            solid_m: dtm_m.clone(),
            canopy_m: vec![f32::NEG_INFINITY; n],
            canopy_alpha: vec![0.0; n],
            canopy_albedo: vec![0.0; n],
            dtm_m,
            class: cells.iter().map(|c| c.1).collect(),
            albedo: cells.iter().map(|c| c.2).collect(),
            slope,
            wall_albedo: vec![0.3; n],
            wall_angle_rad: vec![0.0; n],
            windows: vec![false; n],
            tiles: Vec::new(),
            max_m: 0.0,
            min_m: 0.0,
        }
    }

    fn paint_item(&self, field: &mut HeightField, item: &Item) {
        let spec = field.spec;
        let (rect, margin) = match item {
            Item::Building(b) => (b.rect, 0.0),
            Item::Box(b) => (b.rect, 0.0),
            Item::Paint(p) => (p.rect, 0.0),
            Item::Tree(t) => (
                Rect {
                    cx_m: t.cx_m,
                    cy_m: t.cy_m,
                    angle_rad: 0.0,
                    half_u_m: t.radius_m,
                    half_v_m: t.radius_m,
                },
                0.0,
            ),
        };
        let (x0, y0, x1, y1) = rect.bbox();
        let Some((i0, j0, i1, j1)) =
            spec.cell_range((x0 - margin, y0 - margin, x1 + margin, y1 + margin))
        else {
            return;
        };
        for j in j0..j1 {
            for i in i0..i1 {
                let (x, y) = spec.cell_centre(i, j);
                let k = j * spec.width + i;
                match item {
                    Item::Building(b) => {
                        let (u, v) = b.rect.uv(x, y);
                        if let Some((h, dh_du, dh_dv)) = b.roof_at(u, v) {
                            let texture = fbm(self.seed ^ 0x600f, x, y, 3.0, 2);
                            field.solid_m[k] = h as f32;
                            field.class[k] = class_code::BUILDING;
                            field.albedo[k] =
                                (b.roof_albedo * (0.85 + 0.3 * texture) * self.grain(x, y)) as f32;
                            field.slope[k] = b.rect.slope_xy(dh_du, dh_dv);
                            field.wall_albedo[k] = b.wall_albedo as f32;
                            field.wall_angle_rad[k] = b.rect.angle_rad as f32;
                            field.windows[k] = b.windows;
                            field.canopy_m[k] = f32::NEG_INFINITY;
                        }
                    }
                    Item::Box(b) => {
                        if b.rect.contains(x, y) {
                            field.solid_m[k] = field.solid_m[k].max(b.top_m as f32);
                            if let Some(class) = b.class {
                                field.class[k] = class;
                            }
                            field.albedo[k] = b.albedo as f32;
                            field.slope[k] = [0.0, 0.0];
                            field.wall_albedo[k] = (b.albedo * 0.8) as f32;
                            field.wall_angle_rad[k] = b.rect.angle_rad as f32;
                            field.windows[k] = false;
                        }
                    }
                    Item::Paint(p) => {
                        if p.rect.contains(x, y) {
                            let grain = if p.grain { self.grain(x, y) } else { 1.0 };
                            field.albedo[k] = (p.albedo * grain) as f32;
                        }
                    }
                    Item::Tree(t) => self.paint_tree_cell(field, t, k, x, y),
                }
            }
        }
    }

    fn paint_tree_cell(&self, field: &mut HeightField, tree: &Tree, k: usize, x: f64, y: f64) {
        let r = (x - tree.cx_m).hypot(y - tree.cy_m) / tree.radius_m;
        if r > 1.0 || field.class[k] == class_code::WATER {
            return;
        }
        let ground = field.dtm_m[k] as f64;
        let rough = fbm(tree.seed, x, y, 1.2, 2) - 0.5;
        let depth = tree.radius_m.min(tree.height_m * 0.6);
        let crown = ground + tree.height_m - depth * r * r + 1.4 * rough;
        // Gaps in the crown: leaves are partly transparent, more so at the rim.
        let leaf = fbm(tree.seed ^ 0x1eaf, x, y, 0.9, 2);
        let alpha = (1.0 - 0.45 * r * r - 0.5 * (leaf - 0.3).max(0.0)).clamp(0.25, 0.97);
        if crown > field.solid_m[k] as f64 + 1.0 && crown as f32 > field.canopy_m[k] {
            field.canopy_m[k] = crown as f32;
            field.canopy_alpha[k] = alpha as f32;
            // Sunlit and shaded leaf clumps: the strong fine texture of real crowns.
            let clumps = fbm(tree.seed ^ 0xc1a9, x, y, 0.8, 3);
            field.canopy_albedo[k] =
                (tree.albedo * (0.6 + 0.4 * leaf) * (0.4 + 1.2 * clumps)) as f32;
            field.class[k] = class_code::TREE;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_city(seed: u64) -> (City, GridSpec) {
        let extent = Extent {
            x_min_m: -150.0,
            x_max_m: 150.0,
            y_min_m: -150.0,
            y_max_m: 150.0,
        };
        let city = City::generate(seed, &CityConfig::default(), extent);
        let spec = GridSpec {
            width: 300,
            height: 300,
            gsd_m: 1.0,
            x0_m: -150.0,
            y0_m: 150.0,
        };
        (city, spec)
    }

    #[test]
    fn city_has_every_class_a_landmark_tower_and_sane_heights() {
        let (city, spec) = small_city(3);
        let field = city.rasterize(spec, SceneState::TRUTH);
        let count = |c: u8| field.class.iter().filter(|&&x| x == c).count();
        for (code, name) in class_code::TABLE {
            assert!(
                count(code) > 50,
                "class {name} has only {} cells",
                count(code)
            );
        }
        let ground = city.config.ground_height_m;
        let max = field.surface_m().iter().cloned().fold(f32::MIN, f32::max) as f64;
        assert!(
            max > ground + 150.0 && max < ground + 200.0,
            "max height {max}"
        );
        assert!(field.dtm_m.iter().zip(&field.solid_m).all(|(d, s)| s >= d));
        let helipad = city.marker("helipad").expect("helipad");
        let (gx, gy) = spec.to_grid(helipad.x_m, helipad.y_m);
        let k = field.idx(gx as usize, gy as usize);
        assert!((field.solid_m[k] as f64 - helipad.h_m).abs() < 1e-3);
    }

    #[test]
    fn cars_are_transient_and_the_changed_building_changes() {
        let (city, spec) = small_city(5);
        let truth = city.rasterize(spec, SceneState::TRUTH);
        let v0 = city.rasterize(
            spec,
            SceneState {
                view: Some(0),
                after_change: false,
            },
        );
        let v1 = city.rasterize(
            spec,
            SceneState {
                view: Some(1),
                after_change: true,
            },
        );
        let differing = |a: &HeightField, b: &HeightField, above_m: f32| {
            a.solid_m
                .iter()
                .zip(&b.solid_m)
                .filter(|(x, y)| (*x - *y).abs() > above_m)
                .count()
        };
        // Cars (≤ 1.7 m) are in the views, not in the truth, and differ between dates.
        assert!(differing(&truth, &v0, 1.0) > 100, "no cars in view 0");
        assert_eq!(differing(&truth, &v0, 3.0), 0, "more than cars differ");
        let v0_again = city.rasterize(
            spec,
            SceneState {
                view: Some(0),
                after_change: true,
            },
        );
        let v1_before = city.rasterize(
            spec,
            SceneState {
                view: Some(1),
                after_change: false,
            },
        );
        assert!(
            differing(&v0, &v1_before, 1.0) > 100,
            "the same cars on both dates"
        );
        // Buildings (≥ 3 m) change only with the change state.
        assert_eq!(differing(&v0, &v1_before, 3.0), 0);
        assert!(differing(&v0, &v0_again, 3.0) > 200, "no building changed");
        assert!(differing(&v1, &v0_again, 3.0) == 0);
        assert_eq!(
            truth.solid_m,
            city.rasterize(spec, SceneState::TRUTH).solid_m
        );
    }
}
