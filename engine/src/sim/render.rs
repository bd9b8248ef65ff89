//! Radiometry of one acquisition: exact ray casting of every detector ray into the height
//! field (occlusions), sun visibility by ray marching towards the sun (cast shadows, also
//! through partly transparent canopy), Lambertian shading of roofs, ground and facades,
//! seasonal vegetation, then the sensor: MTF blur, shot and read noise, 11–12-bit DNs.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::city::{class_code, HeightField};
use super::noise::{lattice_unit, mix64};
use super::sensor::SensorModel;
use crate::image::Image;

/// Seed of the fixed pattern of gaps between leaves (quarter-metre cells).
const CANOPY_GAP_SEED: u64 = 0x1eaf_6a95;

/// Sun azimuth (clockwise from north) and elevation in degrees, NOAA's solar position
/// equations (accurate to a fraction of a degree, plenty for shading).
pub fn sun_position_deg(lat_deg: f64, lon_deg: f64, day_of_year: u32, hour_utc: f64) -> (f64, f64) {
    use std::f64::consts::PI;
    let gamma = 2.0 * PI / 365.0 * (f64::from(day_of_year) - 1.0 + (hour_utc - 12.0) / 24.0);
    let eqtime = 229.18
        * (0.000075 + 0.001868 * gamma.cos()
            - 0.032077 * gamma.sin()
            - 0.014615 * (2.0 * gamma).cos()
            - 0.040849 * (2.0 * gamma).sin());
    let decl = 0.006918 - 0.399912 * gamma.cos() + 0.070257 * gamma.sin()
        - 0.006758 * (2.0 * gamma).cos()
        + 0.000907 * (2.0 * gamma).sin()
        - 0.002697 * (3.0 * gamma).cos()
        + 0.00148 * (3.0 * gamma).sin();
    let true_solar_min = hour_utc * 60.0 + eqtime + 4.0 * lon_deg;
    let hour_angle = (true_solar_min / 4.0 - 180.0).to_radians();
    let lat = lat_deg.to_radians();
    let cos_zenith =
        (lat.sin() * decl.sin() + lat.cos() * decl.cos() * hour_angle.cos()).clamp(-1.0, 1.0);
    let elevation = 90.0 - cos_zenith.acos().to_degrees();
    let azimuth_from_south = hour_angle
        .sin()
        .atan2(hour_angle.cos() * lat.sin() - decl.tan() * lat.cos());
    let azimuth = (azimuth_from_south.to_degrees() + 180.0).rem_euclid(360.0);
    (azimuth, elevation)
}

/// Leaf-on factor in [0, 1] (1 = midsummer) for a day of the year and hemisphere.
pub fn leaf_on(day_of_year: u32, lat_deg: f64) -> f64 {
    let peak = if lat_deg >= 0.0 { 196.0 } else { 15.0 };
    0.5 + 0.5 * ((f64::from(day_of_year) - peak) / 365.0 * std::f64::consts::TAU).cos()
}

/// The sensor and illumination parameters of the rendering.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Rays per pixel along each axis (2 → 4 rays per pixel).
    pub supersample: usize,
    /// Gaussian σ of the system MTF in pixels (0 = no blur).
    pub mtf_sigma_px: f64,
    /// Shot and read noise on/off.
    pub noise: bool,
    pub cast_shadows: bool,
    /// DN for a white Lambertian surface facing the sun.
    pub gain_dn: f64,
    pub dark_dn: f64,
    pub read_noise_dn: f64,
    /// Photo-electrons per DN (shot noise).
    pub electrons_per_dn: f64,
    /// Bits of the DN range (11 or 12).
    pub bits: u32,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            supersample: 2,
            mtf_sigma_px: 0.55,
            noise: true,
            cast_shadows: true,
            gain_dn: 2400.0,
            dark_dn: 40.0,
            read_noise_dn: 2.5,
            electrons_per_dn: 6.0,
            bits: 12,
        }
    }
}

/// The illumination of one date.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Illumination {
    pub sun_azimuth_deg: f64,
    pub sun_elevation_deg: f64,
    pub leaf_on: f64,
}

impl Illumination {
    fn sun_dir(&self) -> [f64; 3] {
        let (az, el) = (
            self.sun_azimuth_deg.to_radians(),
            self.sun_elevation_deg.to_radians(),
        );
        [az.sin() * el.cos(), az.cos() * el.cos(), el.sin()]
    }

    fn sky(&self) -> f64 {
        0.2 + 0.12 * (1.0 - self.sun_elevation_deg.to_radians().sin())
    }

    /// Canopy opacity scale: bare branches in winter let more through.
    fn canopy_opacity(&self) -> f32 {
        (0.45 + 0.55 * self.leaf_on) as f32
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Surface {
    Top,
    /// A vertical face; world normal (east, north).
    Wall([f64; 2]),
    Outside,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Hit {
    t: f64,
    i: usize,
    j: usize,
    surface: Surface,
}

/// A ray in grid coordinates: x, y in cells (y down, i.e. southwards), z in metres.
#[derive(Debug, Clone, Copy)]
struct GridRay {
    o: [f64; 3],
    d: [f64; 3],
}

impl GridRay {
    fn from_local(field: &HeightField, o: [f64; 3], d: [f64; 3]) -> Self {
        let spec = field.spec;
        let (gx, gy) = spec.to_grid(o[0], o[1]);
        GridRay {
            o: [gx, gy, o[2]],
            d: [d[0] / spec.gsd_m, -d[1] / spec.gsd_m, d[2]],
        }
    }

    fn at(&self, t: f64) -> [f64; 3] {
        [
            self.o[0] + t * self.d[0],
            self.o[1] + t * self.d[1],
            self.o[2] + t * self.d[2],
        ]
    }

    /// Parameter where the ray leaves the axis-aligned box [x0, x1] × [y0, y1], and the axis.
    fn exit(&self, x0: f64, x1: f64, y0: f64, y1: f64) -> (f64, usize) {
        let tx = if self.d[0] > 0.0 {
            (x1 - self.o[0]) / self.d[0]
        } else if self.d[0] < 0.0 {
            (x0 - self.o[0]) / self.d[0]
        } else {
            f64::INFINITY
        };
        let ty = if self.d[1] > 0.0 {
            (y1 - self.o[1]) / self.d[1]
        } else if self.d[1] < 0.0 {
            (y0 - self.o[1]) / self.d[1]
        } else {
            f64::INFINITY
        };
        if tx <= ty {
            (tx, 0)
        } else {
            (ty, 1)
        }
    }

    /// Parameter interval inside the grid's x–y rectangle.
    fn clip(&self, w: f64, h: f64) -> Option<(f64, f64)> {
        let mut t0 = f64::NEG_INFINITY;
        let mut t1 = f64::INFINITY;
        for (axis, size) in [(0, w), (1, h)] {
            if self.d[axis] == 0.0 {
                if self.o[axis] < 0.0 || self.o[axis] >= size {
                    return None;
                }
            } else {
                let a = (0.0 - self.o[axis]) / self.d[axis];
                let b = (size - self.o[axis]) / self.d[axis];
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        (t0 < t1).then_some((t0, t1))
    }
}

/// The cell containing the ray at `t`, kept inside the tile that the ray is leaving through
/// `axis` (avoids rounding putting it back into the tile it just left).
fn cell_after_step(
    ray: &GridRay,
    t: f64,
    axis: usize,
    next_on_axis: isize,
    lo: [isize; 2],
    hi: [isize; 2],
) -> (isize, isize) {
    let p = ray.at(t);
    if axis == 0 {
        (next_on_axis, (p[1].floor() as isize).clamp(lo[1], hi[1]))
    } else {
        ((p[0].floor() as isize).clamp(lo[0], hi[0]), next_on_axis)
    }
}

/// Skips the coarsest tile around cell (i, j) that the ray crosses entirely above the
/// tile's maximum height: for a descending ray its height where it leaves the tile, for an
/// ascending one its height now. Returns the new parameter, cell and the axis crossed.
fn try_skip(
    field: &HeightField,
    ray: &GridRay,
    t: f64,
    i: isize,
    j: isize,
    step: [isize; 2],
    descending: bool,
) -> Option<(f64, isize, isize, usize)> {
    let (w, h) = (field.spec.width as isize, field.spec.height as isize);
    for level in &field.tiles {
        let size = level.cells as isize;
        let (ti, tj) = (i / size, j / size);
        let max = level.max_m[tj as usize * level.tiles_x + ti as usize] as f64;
        let (x0, y0) = (ti * size, tj * size);
        let (x1, y1) = ((x0 + size).min(w), (y0 + size).min(h));
        let (t_exit, axis) = ray.exit(x0 as f64, x1 as f64, y0 as f64, y1 as f64);
        let z_low = ray.o[2] + if descending { t_exit } else { t } * ray.d[2];
        if z_low > max + 1e-4 {
            let next = if axis == 0 {
                if step[0] > 0 {
                    x1
                } else {
                    x0 - 1
                }
            } else if step[1] > 0 {
                y1
            } else {
                y0 - 1
            };
            let (ni, nj) = cell_after_step(ray, t_exit, axis, next, [x0, y0], [x1 - 1, y1 - 1]);
            return Some((t_exit, ni, nj, axis));
        }
    }
    None
}

struct CastResult {
    solid: Hit,
    canopy: Option<(Hit, f32)>,
}

fn wall_normal(axis: usize, step: [isize; 2]) -> [f64; 2] {
    if axis == 0 {
        [-(step[0] as f64), 0.0]
    } else {
        [0.0, step[1] as f64]
    }
}

/// Casts a descending ray; returns the first solid hit and the first canopy hit before it.
fn cast_down(field: &HeightField, ray: &GridRay) -> CastResult {
    let spec = field.spec;
    let (w, h) = (spec.width as isize, spec.height as isize);
    let outside = |t: f64| CastResult {
        solid: Hit {
            t,
            i: 0,
            j: 0,
            surface: Surface::Outside,
        },
        canopy: None,
    };
    let t_plane = |z: f64| (z - ray.o[2]) / ray.d[2];
    let Some((t_in, t_out)) = ray.clip(w as f64, h as f64) else {
        return outside(t_plane(field.min_m as f64));
    };
    let mut t = t_in.max(t_plane(field.max_m as f64 + 0.5));
    if t >= t_out {
        return outside(t_plane(field.min_m as f64));
    }
    let step = [
        if ray.d[0] > 0.0 { 1 } else { -1 },
        if ray.d[1] > 0.0 { 1 } else { -1 },
    ];
    let p = ray.at(t + 1e-9);
    let mut i = (p[0].floor() as isize).clamp(0, w - 1);
    let mut j = (p[1].floor() as isize).clamp(0, h - 1);
    let mut entered: Option<usize> = None;
    let mut canopy: Option<(Hit, f32)> = None;
    loop {
        if i < 0 || j < 0 || i >= w || j >= h {
            return CastResult {
                solid: Hit {
                    t: t_plane(field.min_m as f64).max(t),
                    i: 0,
                    j: 0,
                    surface: Surface::Outside,
                },
                canopy,
            };
        }
        if let Some((t_next, ni, nj, axis)) = try_skip(field, ray, t, i, j, step, true) {
            (t, i, j) = (t_next, ni, nj);
            entered = Some(axis);
            continue;
        }
        let (t_cell, axis_cell) = ray.exit(i as f64, i as f64 + 1.0, j as f64, j as f64 + 1.0);
        let z_in = ray.o[2] + t * ray.d[2];
        let z_out = ray.o[2] + t_cell * ray.d[2];
        let k = j as usize * spec.width + i as usize;
        let top_or_wall = |t_hit: f64, z_top: f64| -> Hit {
            match entered {
                Some(axis) if z_in <= z_top => Hit {
                    t,
                    i: i as usize,
                    j: j as usize,
                    surface: Surface::Wall(wall_normal(axis, step)),
                },
                _ => Hit {
                    t: t_hit.max(t),
                    i: i as usize,
                    j: j as usize,
                    surface: Surface::Top,
                },
            }
        };
        let c = field.canopy_m[k] as f64;
        if canopy.is_none() && c >= z_out {
            canopy = Some((top_or_wall(t_plane(c), c), field.canopy_alpha[k]));
        }
        let s = field.solid_m[k] as f64;
        if s >= z_out {
            return CastResult {
                solid: top_or_wall(t_plane(s), s),
                canopy,
            };
        }
        t = t_cell;
        if axis_cell == 0 {
            i += step[0];
        } else {
            j += step[1];
        }
        entered = Some(axis_cell);
    }
}

/// The first surface (solid or canopy top, as in the truth DSM) that the ray through pixel
/// (col, row) of `sensor` meets, in local coordinates; `None` when the ray leaves the grid.
/// This is the exact correspondence a pair's ground-truth disparity is built from.
pub fn first_surface_point(
    field: &HeightField,
    sensor: &SensorModel,
    col: f64,
    row: f64,
) -> Option<[f64; 3]> {
    let (o, d) = sensor.ray(col, row);
    let ray = GridRay::from_local(field, o, d);
    let cast = cast_down(field, &ray);
    if cast.solid.surface == Surface::Outside {
        return None;
    }
    let t = cast
        .canopy
        .map_or(cast.solid.t, |(hit, _)| hit.t.min(cast.solid.t));
    Some([o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]])
}

/// Fraction of direct sun reaching a point: 0 behind a solid, reduced through canopy.
/// `skip_first` ignores the starting cell (a point on that cell's own top).
fn sun_transmittance(
    field: &HeightField,
    ray: &GridRay,
    skip_first: bool,
    opacity_scale: f32,
) -> f32 {
    let spec = field.spec;
    let (w, h) = (spec.width as isize, spec.height as isize);
    let step = [
        if ray.d[0] > 0.0 { 1 } else { -1 },
        if ray.d[1] > 0.0 { 1 } else { -1 },
    ];
    let mut t = 0.0;
    let mut i = ray.o[0].floor() as isize;
    let mut j = ray.o[1].floor() as isize;
    let mut first = skip_first;
    let mut transmit = 1.0f32;
    let max_m = field.max_m as f64;
    loop {
        if i < 0 || j < 0 || i >= w || j >= h {
            return transmit;
        }
        let z_in = ray.o[2] + t * ray.d[2];
        if z_in > max_m {
            return transmit;
        }
        if !first {
            if let Some((t_next, ni, nj, _)) = try_skip(field, ray, t, i, j, step, false) {
                (t, i, j) = (t_next, ni, nj);
                continue;
            }
        }
        if !first {
            let k = j as usize * spec.width + i as usize;
            if field.solid_m[k] as f64 > z_in {
                return 0.0;
            }
            if field.canopy_m[k] as f64 > z_in {
                transmit *= 1.0 - 0.6 * field.canopy_alpha[k] * opacity_scale;
                if transmit < 0.03 {
                    return 0.0;
                }
            }
        }
        first = false;
        let (t_cell, axis) = ray.exit(i as f64, i as f64 + 1.0, j as f64, j as f64 + 1.0);
        t = t_cell;
        if axis == 0 {
            i += step[0];
        } else {
            j += step[1];
        }
    }
}

/// Sun visibility of every cell's top surface (canopy top where there is canopy).
pub fn shadow_map(field: &HeightField, light: &Illumination) -> Vec<f32> {
    let spec = field.spec;
    let sun = light.sun_dir();
    let d = [sun[0] / spec.gsd_m, -sun[1] / spec.gsd_m, sun[2]];
    let opacity = light.canopy_opacity();
    (0..spec.height)
        .into_par_iter()
        .flat_map_iter(|j| {
            (0..spec.width).map(move |i| {
                let k = j * spec.width + i;
                let top = field.solid_m[k].max(field.canopy_m[k]) as f64;
                let [gx, gy] = field.slope[k];
                // Lift the start above the cell's own slope so pitched roofs do not shadow themselves.
                let lift = 0.05 + spec.gsd_m * (gx.abs() + gy.abs()) as f64;
                let ray = GridRay {
                    o: [i as f64 + 0.5, j as f64 + 0.5, top + lift],
                    d,
                };
                sun_transmittance(field, &ray, true, opacity)
            })
        })
        .collect()
}

struct Shader<'a> {
    field: &'a HeightField,
    light: Illumination,
    sun: [f64; 3],
    sun_grid: [f64; 3],
    shadows: Option<Vec<f32>>,
}

impl Shader<'_> {
    fn visibility(&self, k: usize) -> f32 {
        self.shadows.as_ref().map_or(1.0, |s| s[k])
    }

    fn top_radiance(&self, k: usize, light_scale: f32) -> f64 {
        let f = self.field;
        let [gx, gy] = f.slope[k];
        let n = [-(gx as f64), -(gy as f64), 1.0];
        let norm = (n[0] * n[0] + n[1] * n[1] + 1.0).sqrt();
        let cos = ((n[0] * self.sun[0] + n[1] * self.sun[1] + self.sun[2]) / norm).max(0.0);
        let mut albedo = f.albedo[k] as f64;
        if f.class[k] == class_code::GROUND && f.solid_m[k] - f.dtm_m[k] < 0.1 && albedo < 0.2 {
            // Grass and soil: greener and brighter (in the panchromatic band) in leaf-on season.
            albedo *= 0.85 + 0.3 * self.light.leaf_on;
        }
        let vis = (self.visibility(k) * light_scale) as f64;
        albedo * (cos * vis + self.light.sky())
    }

    fn wall_radiance(&self, hit: &Hit, ray: &GridRay, normal_axis: [f64; 2]) -> f64 {
        let f = self.field;
        let k = hit.j * f.spec.width + hit.i;
        // The wall normal is the building's, the one of its four closest to the cell face.
        let a = f.wall_angle_rad[k] as f64;
        let candidates = [[a.cos(), a.sin()], [-a.sin(), a.cos()]];
        let mut normal = normal_axis;
        let mut best = f64::MIN;
        for c in candidates {
            for s in [1.0, -1.0] {
                let dotp = s * (c[0] * normal_axis[0] + c[1] * normal_axis[1]);
                if dotp > best {
                    best = dotp;
                    normal = [s * c[0], s * c[1]];
                }
            }
        }
        let cos = (normal[0] * self.sun[0] + normal[1] * self.sun[1]).max(0.0);
        let p = ray.at(hit.t);
        let vis = if cos > 0.0 && self.shadows.is_some() {
            let o = [
                p[0] + 0.02 * normal_axis[0],
                p[1] - 0.02 * normal_axis[1],
                p[2],
            ];
            let shadow_ray = GridRay {
                o,
                d: self.sun_grid,
            };
            sun_transmittance(f, &shadow_ray, false, self.light.canopy_opacity()) as f64
        } else {
            1.0
        };
        let mut albedo = f.wall_albedo[k] as f64;
        if f.windows[k] {
            let gsd = f.spec.gsd_m;
            let (x_m, y_m) = (p[0] * gsd, -p[1] * gsd);
            let along = x_m * -normal[1] + y_m * normal[0];
            let floor = (p[2] - f.dtm_m[k] as f64).rem_euclid(3.2);
            if (1.0..2.4).contains(&floor) && along.rem_euclid(2.6) > 0.8 {
                albedo *= 0.4;
            }
        }
        albedo * (cos * vis + 0.5 * self.light.sky())
    }

    fn canopy_radiance(&self, hit: &Hit) -> f64 {
        let f = self.field;
        let (w, h) = (f.spec.width, f.spec.height);
        let k = hit.j * w + hit.i;
        let c = |i: usize, j: usize| {
            let v = f.canopy_m[j * w + i];
            if v.is_finite() {
                v as f64
            } else {
                f.canopy_m[k] as f64 - 2.0
            }
        };
        let (i0, i1) = (hit.i.saturating_sub(1), (hit.i + 1).min(w - 1));
        let (j0, j1) = (hit.j.saturating_sub(1), (hit.j + 1).min(h - 1));
        let gsd = f.spec.gsd_m;
        let gx = (c(i1, hit.j) - c(i0, hit.j)) / ((i1 - i0).max(1) as f64 * gsd);
        let gy = -(c(hit.i, j1) - c(hit.i, j0)) / ((j1 - j0).max(1) as f64 * gsd);
        let norm = (gx * gx + gy * gy + 1.0).sqrt();
        let cos = ((-gx * self.sun[0] - gy * self.sun[1] + self.sun[2]) / norm).max(0.0);
        let albedo = f.canopy_albedo[k] as f64 * (0.8 + 0.5 * self.light.leaf_on);
        albedo * (cos * self.visibility(k) as f64 + 0.8 * self.light.sky())
    }

    fn solid_radiance(&self, hit: &Hit, ray: &GridRay) -> f64 {
        let f = self.field;
        match hit.surface {
            Surface::Top => {
                let k = hit.j * f.spec.width + hit.i;
                // The ground under a canopy is shaded by it.
                let under_canopy = f.canopy_m[k].is_finite();
                let scale = if under_canopy {
                    1.0 - f.canopy_alpha[k] * self.light.canopy_opacity()
                } else {
                    1.0
                };
                self.top_radiance(k, scale)
            }
            Surface::Wall(n) => self.wall_radiance(hit, ray, n),
            Surface::Outside => 0.15 * (self.sun[2] + self.light.sky()),
        }
    }

    fn radiance(&self, ray: &GridRay) -> f64 {
        let cast = cast_down(self.field, ray);
        if let Some((hit, alpha)) = cast.canopy {
            // Leaves stop a ray or let it through a gap: each ray sees crown or what is below,
            // never a translucent blend of both (which would carry the ground's texture, and
            // parallax, into every crown pixel). The gaps are fixed in space, so two views see
            // the same ones.
            let p = ray.at(hit.t);
            let gap = lattice_unit(
                CANOPY_GAP_SEED,
                (p[0] * 2.0).floor() as i64,
                (p[1] * 2.0).floor() as i64,
            );
            if gap < f64::from(alpha * self.light.canopy_opacity()) {
                return self.canopy_radiance(&hit);
            }
        }
        self.solid_radiance(&cast.solid, ray)
    }
}

/// Renders one view: at-sensor radiance of each pixel (white sunlit Lambertian = 1).
pub fn render_radiance(
    field: &HeightField,
    sensor: &SensorModel,
    light: &Illumination,
    config: &RenderConfig,
) -> Image<f32> {
    let sun = light.sun_dir();
    let gsd = field.spec.gsd_m;
    let shader = Shader {
        field,
        light: *light,
        sun,
        sun_grid: [sun[0] / gsd, -sun[1] / gsd, sun[2]],
        shadows: config.cast_shadows.then(|| shadow_map(field, light)),
    };
    let (w, h) = (sensor.width_px, sensor.height_px);
    let n = config.supersample.max(1);
    let data: Vec<f32> = (0..h)
        .into_par_iter()
        .flat_map_iter(|row| {
            let shader = &shader;
            (0..w).map(move |col| {
                let mut sum = 0.0;
                for a in 0..n {
                    for b in 0..n {
                        let c = col as f64 + (b as f64 + 0.5) / n as f64;
                        let r = row as f64 + (a as f64 + 0.5) / n as f64;
                        let (o, d) = sensor.ray(c, r);
                        sum += shader.radiance(&GridRay::from_local(field, o, d));
                    }
                }
                (sum / (n * n) as f64) as f32
            })
        })
        .collect();
    Image {
        width: w,
        height: h,
        data,
    }
}

/// Separable Gaussian blur, edges clamped.
pub fn gaussian_blur(image: &Image<f32>, sigma_px: f64) -> Image<f32> {
    if sigma_px <= 0.0 {
        return image.clone();
    }
    let radius = (3.0 * sigma_px).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|x| (-(x * x) as f64 / (2.0 * sigma_px * sigma_px)).exp() as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
    let (w, h) = (image.width as isize, image.height as isize);
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        (0..h)
            .into_par_iter()
            .flat_map_iter(|y| {
                let kernel = &kernel;
                (0..w).map(move |x| {
                    kernel
                        .iter()
                        .enumerate()
                        .map(|(o, k)| {
                            let o = o as isize - radius;
                            let (sx, sy) = if horizontal {
                                ((x + o).clamp(0, w - 1), y)
                            } else {
                                (x, (y + o).clamp(0, h - 1))
                            };
                            k * src[(sy * w + sx) as usize]
                        })
                        .sum::<f32>()
                })
            })
            .collect()
    };
    let horizontal = pass(&image.data, true);
    Image {
        width: image.width,
        height: image.height,
        data: pass(&horizontal, false),
    }
}

/// A standard normal deviate from a hash of (seed, index): the same at any thread count.
fn gaussian(seed: u64, index: u64) -> f64 {
    let a = mix64(seed ^ mix64(index));
    let b = mix64(a ^ 0x5851_F42D_4C95_7F2D);
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Radiance → digital numbers: blur, gain, dark level, shot and read noise, quantisation.
pub fn to_digital_numbers(
    radiance: &Image<f32>,
    config: &RenderConfig,
    noise_seed: u64,
) -> Image<u16> {
    let blurred = gaussian_blur(radiance, config.mtf_sigma_px);
    let max_dn = ((1u32 << config.bits.clamp(8, 16)) - 1) as f64;
    let data = blurred
        .data
        .par_iter()
        .enumerate()
        .map(|(k, &l)| {
            let signal = config.gain_dn * l as f64;
            let mut dn = config.dark_dn + signal;
            if config.noise {
                let sigma = (config.read_noise_dn.powi(2)
                    + signal.max(0.0) / config.electrons_per_dn)
                    .sqrt();
                dn += sigma * gaussian(noise_seed, k as u64);
            }
            dn.round().clamp(0.0, max_dn) as u16
        })
        .collect();
    Image {
        width: radiance.width,
        height: radiance.height,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sun_position_matches_known_values() {
        // Greenwich, 21 June 12:00 UTC: sun due south, elevation 90 − 51.48 + 23.44 ≈ 61.9°.
        let (az, el) = sun_position_deg(51.48, 0.0, 172, 12.0);
        assert!((el - 61.9).abs() < 0.5, "elevation {el}");
        assert!((az - 180.0).abs() < 3.0, "azimuth {az}");
        // Southern hemisphere morning: sun to the north-east.
        let (az, el) = sun_position_deg(-21.0, 55.45, 172, 6.5);
        assert!(
            az > 20.0 && az < 70.0 && el > 30.0 && el < 50.0,
            "az {az} el {el}"
        );
    }

    #[test]
    fn vegetation_season_follows_the_hemisphere() {
        // Mid-January is southern midsummer and northern midwinter.
        assert!(leaf_on(15, -21.0) > 0.99 && leaf_on(15, 48.0) < 0.05);
        assert!(leaf_on(196, -21.0) < 0.05 && leaf_on(196, 48.0) > 0.99);
        let summer = Illumination {
            sun_azimuth_deg: 0.0,
            sun_elevation_deg: 60.0,
            leaf_on: 1.0,
        };
        let winter = Illumination {
            leaf_on: 0.0,
            ..summer
        };
        assert!(winter.canopy_opacity() < 0.5 * summer.canopy_opacity() + 0.01);
    }

    #[test]
    fn blur_preserves_mean_and_noise_is_deterministic() {
        let mut img = Image::filled(32, 32, 0.2f32);
        img.data[16 * 32 + 16] = 1.0;
        let blurred = gaussian_blur(&img, 0.8);
        let mean = |d: &[f32]| d.iter().sum::<f32>() / d.len() as f32;
        assert!((mean(&img.data) - mean(&blurred.data)).abs() < 1e-5);
        assert!(blurred.data[16 * 32 + 16] < 0.6);
        let config = RenderConfig::default();
        let a = to_digital_numbers(&img, &config, 9);
        assert_eq!(a, to_digital_numbers(&img, &config, 9));
        assert_ne!(a, to_digital_numbers(&img, &config, 10));
        assert!(a.data.iter().all(|&v| v < 4096));
    }

    fn scene() -> crate::sim::Scene {
        crate::sim::Scene::new(crate::sim::SceneConfig {
            size_px: 256,
            gsd_m: 1.0,
            ..Default::default()
        })
        .expect("scene")
    }

    #[test]
    fn the_tower_shadows_the_ground_away_from_the_sun_but_not_its_roof() {
        let scene = scene();
        let helipad = scene.city.marker("helipad").expect("helipad");
        let ground = scene.city.terrain_m(helipad.x_m, helipad.y_m);
        for k in 0..scene.views.len() {
            let field = scene.view_field(k);
            let light = scene.views[k].acquisition.illumination();
            let vis = shadow_map(&field, &light);
            let sun = light.sun_dir();
            let horizontal = sun[0].hypot(sun[1]);
            let (ux, uy) = (sun[0] / horizontal, sun[1] / horizontal);
            let shadow_length = (helipad.h_m - ground) / light.sun_elevation_deg.to_radians().tan();
            let at = |x: f64, y: f64| {
                let (gx, gy) = field.spec.to_grid(x, y);
                assert!(
                    gx >= 0.0
                        && gy >= 0.0
                        && (gx as usize) < field.spec.width
                        && (gy as usize) < field.spec.height
                );
                vis[field.idx(gx as usize, gy as usize)]
            };
            // Half-way along the shadow the sun ray passes the tower at half its height.
            let half = 0.5 * shadow_length;
            assert_eq!(
                at(helipad.x_m - ux * half, helipad.y_m - uy * half),
                0.0,
                "view {k}: no shadow"
            );
            assert_eq!(
                at(helipad.x_m, helipad.y_m),
                1.0,
                "view {k}: the tower top is shadowed"
            );
        }
    }

    #[test]
    fn rays_stop_at_the_first_surface_exactly() {
        let scene = scene();
        let helipad = scene.city.marker("helipad").expect("helipad");
        let target = scene.city.marker("calibration_target").expect("target");
        for k in 0..scene.views.len() {
            let field = scene.view_field(k);
            let sensor = &scene.views[k].sensor;
            let hit_height = |p: [f64; 3]| {
                let (col, row) = sensor.project_local(p);
                let (o, d) = sensor.ray(col, row);
                let ray = GridRay::from_local(&field, o, d);
                let cast = cast_down(&field, &ray);
                ray.at(cast.solid.t)[2]
            };
            // The rendered helipad and the painted target are hit at their own heights.
            let top = hit_height([helipad.x_m, helipad.y_m, helipad.h_m]);
            // Heights are stored as f32.
            assert!(
                (top - helipad.h_m).abs() < 1e-4,
                "view {k}: helipad hit at {top} m, is at {} m",
                helipad.h_m
            );
            assert!((hit_height([target.x_m, target.y_m, target.h_m]) - target.h_m).abs() < 0.05);
            let (col, row) = sensor.project_local([helipad.x_m, helipad.y_m, helipad.h_m]);
            let p = first_surface_point(&field, sensor, col, row).expect("inside");
            assert!(
                (p[0] - helipad.x_m).hypot(p[1] - helipad.y_m) < 1e-3
                    && (p[2] - helipad.h_m).abs() < 1e-4,
                "{p:?}"
            );
            // Ground right behind the tower (away from the satellite) is hidden by the tower.
            if sensor.off_nadir_deg > 10.0 {
                let away = [-sensor.look_from[0], -sensor.look_from[1]];
                let norm = away[0].hypot(away[1]);
                let ground = scene.city.terrain_m(helipad.x_m, helipad.y_m);
                let reach = 0.5 * (helipad.h_m - ground)
                    / sensor.satellite_elevation_deg.to_radians().tan();
                let (x, y) = (
                    helipad.x_m + away[0] / norm * reach,
                    helipad.y_m + away[1] / norm * reach,
                );
                let (gx, gy) = field.spec.to_grid(x, y);
                let z = field.dtm_m[field.idx(gx as usize, gy as usize)] as f64;
                let seen = hit_height([x, y, z]);
                assert!(
                    seen > z + 30.0,
                    "view {k}: ground behind the tower seen at {seen} m (ground {z} m)"
                );
            }
        }
    }
}
