//! Ground filtering: a Digital Terrain Model (the bare ground) from a DSM, and the heights
//! of buildings and trees above it (the normalised DSM, nDSM = DSM − DTM).
//!
//! The filter is SMRF (Pingel, Clarke & McBride 2013, the `filters.smrf` of PDAL), on the
//! DSM's grid:
//! 1. the DSM's voids are filled from their surroundings ([`fill_voids`]);
//! 2. a progressive morphological opening with square windows of radius 1, 2, … cells up to
//!    `window_m`: a cell whose height drops by more than `slope × radius` between two
//!    successive openings stands on something narrower than the window: an object;
//! 3. the remaining ground cells are interpolated into a provisional terrain;
//! 4. every cell within `threshold_m + scalar × terrain slope` above or below that terrain
//!    is ground; the DTM interpolates the DSM's ground cells under everything else.
//!
//! Objects wider than twice `window_m` (a large flat roof) stay ground: the window must
//! exceed half the widest building, and steep terrain needs a larger `slope` so that
//! ridges are not taken for objects.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::image::Image;

/// The most window radii one filtering goes through: its time grows with them.
pub const MAX_WINDOWS: usize = 400;

/// SMRF's parameters, with PDAL's defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundFilter {
    /// Largest window radius (m): above half the width of the widest object to remove.
    pub window_m: f64,
    /// Terrain slope tolerated by the opening (rise over run, 0.15 = 8.5°).
    pub slope: f64,
    /// Height above or below the provisional terrain that is still ground (m).
    pub threshold_m: f64,
    /// How much the provisional terrain's slope widens that tolerance (m per unit slope).
    pub scalar: f64,
}

impl Default for GroundFilter {
    fn default() -> Self {
        Self {
            window_m: 18.0,
            slope: 0.15,
            threshold_m: 0.5,
            scalar: 1.25,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum DtmError {
    #[error("the DSM has no height at all: nothing to find the ground in")]
    NoHeights,
    #[error("cell size {0} m: must be a positive number of metres")]
    BadCellSize(f64),
    #[error(
        "a {window_m} m window is {windows} cells at {cell_m} m cells: at most {MAX_WINDOWS} \
         (a smaller window or larger cells)"
    )]
    TooManyWindows {
        window_m: f64,
        cell_m: f64,
        windows: f64,
    },
    #[error("{name} {value}: {why}")]
    BadParameter {
        name: &'static str,
        value: f64,
        why: &'static str,
    },
}

impl DtmError {
    /// The message, a bad parameter spelled as the caller's users know it (`spell("slope")`:
    /// a command-line flag, a JSON field).
    pub fn with_parameter_named(&self, spell: impl Fn(&str) -> String) -> String {
        match self {
            DtmError::BadParameter { name, value, why } => {
                format!("{} {value}: {why}", spell(name))
            }
            other => other.to_string(),
        }
    }
}

/// The terrain of a DSM and which cells are ground.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    /// Ground heights, NaN only beyond `window_m` of every DSM height (outside the data).
    pub dtm_m: Image<f32>,
    /// `true` where the DSM's cell is ground (false on objects and voids).
    pub ground: Image<bool>,
}

impl Terrain {
    /// Heights above the ground (NaN where the DSM has none).
    pub fn normalised(&self, dsm_m: &Image<f32>) -> Image<f32> {
        let data = dsm_m
            .data
            .iter()
            .zip(&self.dtm_m.data)
            .map(|(&z, &g)| z - g)
            .collect();
        Image {
            width: dsm_m.width,
            height: dsm_m.height,
            data,
        }
    }
}

impl GroundFilter {
    pub fn check(&self) -> Result<(), DtmError> {
        let within = |name, value: f64, max: f64, why| {
            if value.is_finite() && value > 0.0 && value <= max {
                Ok(())
            } else {
                Err(DtmError::BadParameter { name, value, why })
            }
        };
        within(
            "window_m",
            self.window_m,
            1000.0,
            "must be a positive number of metres up to 1000",
        )?;
        within(
            "slope",
            self.slope,
            10.0,
            "must be a positive rise over run up to 10",
        )?;
        within(
            "threshold_m",
            self.threshold_m,
            100.0,
            "must be a positive number of metres up to 100",
        )?;
        if !(self.scalar.is_finite() && (0.0..=100.0).contains(&self.scalar)) {
            return Err(DtmError::BadParameter {
                name: "scalar",
                value: self.scalar,
                why: "must be a number of metres from 0 to 100",
            });
        }
        Ok(())
    }

    /// How many window radii the opening goes through on `cell_m` cells.
    pub fn windows(&self, cell_m: f64) -> Result<usize, DtmError> {
        self.check()?;
        if !(cell_m.is_finite() && cell_m > 0.0) {
            return Err(DtmError::BadCellSize(cell_m));
        }
        let windows = (self.window_m / cell_m).round().max(1.0);
        if windows > MAX_WINDOWS as f64 {
            return Err(DtmError::TooManyWindows {
                window_m: self.window_m,
                cell_m,
                windows,
            });
        }
        Ok(windows as usize)
    }

    /// The terrain under `dsm_m`, a north-up grid of `cell_m` square cells (NaN: no data).
    pub fn terrain(&self, dsm_m: &Image<f32>, cell_m: f64) -> Result<Terrain, DtmError> {
        self.terrain_with_progress(dsm_m, cell_m, &|_, _| {})
    }

    /// [`Self::terrain`], calling `on_window(done, of)` as each window radius is opened.
    pub fn terrain_with_progress(
        &self,
        dsm_m: &Image<f32>,
        cell_m: f64,
        on_window: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Terrain, DtmError> {
        let radius_cells = self.windows(cell_m)?;
        if !dsm_m.data.iter().any(|v| v.is_finite()) {
            return Err(DtmError::NoHeights);
        }
        // Voids beside buildings are mostly ground hidden from one view: filled from their
        // lowest neighbours, they keep the buildings' edges steep for the opening.
        let surface = fill_voids_from_below(dsm_m);
        let objects = progressive_opening(&surface, radius_cells, self.slope * cell_m, on_window);
        let provisional = fill_voids(&only_where(dsm_m, |i| !objects.data[i]));
        let gradient = slope_magnitude(&provisional, cell_m);
        let ground_data: Vec<bool> = dsm_m
            .data
            .iter()
            .zip(&provisional.data)
            .zip(&gradient.data)
            .map(|((&z, &t), &s)| {
                z.is_finite() && ((z - t).abs() as f64) <= self.threshold_m + self.scalar * s
            })
            .collect();
        let ground = Image {
            width: dsm_m.width,
            height: dsm_m.height,
            data: ground_data,
        };
        let dtm_everywhere = fill_voids(&only_where(dsm_m, |i| ground.data[i]));
        let near_data = dilate_mask(dsm_m, radius_cells);
        let dtm_m = only_where(&dtm_everywhere, |i| near_data.data[i]);
        Ok(Terrain { dtm_m, ground })
    }
}

/// `img` where `keep(index)`, NaN elsewhere.
fn only_where(img: &Image<f32>, keep: impl Fn(usize) -> bool) -> Image<f32> {
    let data = img
        .data
        .iter()
        .enumerate()
        .map(|(i, &z)| if keep(i) { z } else { f32::NAN })
        .collect();
    Image {
        width: img.width,
        height: img.height,
        data,
    }
}

/// Flags cells removed by successive openings of growing square windows: the height lost
/// between the openings of radius r − 1 and r exceeds `slope_m_per_cell × r`.
fn progressive_opening(
    surface: &Image<f32>,
    max_radius_cells: usize,
    slope_m_per_cell: f64,
    on_window: &(dyn Fn(usize, usize) + Sync),
) -> Image<bool> {
    let mut objects = Image::filled(surface.width, surface.height, false);
    let mut last = surface.clone();
    for radius in 1..=max_radius_cells {
        let opened = dilate(&erode(&last, radius), radius);
        let tolerance = (slope_m_per_cell * radius as f64) as f32;
        for ((flag, &before), &after) in objects.data.iter_mut().zip(&last.data).zip(&opened.data) {
            if before - after > tolerance {
                *flag = true;
            }
        }
        last = opened;
        on_window(radius, max_radius_cells);
    }
    objects
}

fn erode(img: &Image<f32>, radius: usize) -> Image<f32> {
    square_filter(img, radius, f32::min, f32::INFINITY)
}

fn dilate(img: &Image<f32>, radius: usize) -> Image<f32> {
    square_filter(img, radius, f32::max, f32::NEG_INFINITY)
}

/// Min or max over a (2r + 1)² square, as two passes of a 1-D running filter.
fn square_filter(
    img: &Image<f32>,
    radius: usize,
    pick: fn(f32, f32) -> f32,
    identity: f32,
) -> Image<f32> {
    let (w, h) = (img.width, img.height);
    let mut rows = Image::filled(w, h, identity);
    rows.data
        .par_chunks_mut(w.max(1))
        .zip(img.data.par_chunks(w.max(1)))
        .for_each_init(Vec::new, |line, (out, input)| {
            running_extreme(input, radius, pick, identity, line);
            out.copy_from_slice(line);
        });
    let columns: Vec<Vec<f32>> = (0..w)
        .into_par_iter()
        .map_init(Vec::new, |line, x| {
            let column: Vec<f32> = (0..h).map(|y| rows.data[y * w + x]).collect();
            running_extreme(&column, radius, pick, identity, line);
            line.clone()
        })
        .collect();
    let mut out = rows;
    for (x, column) in columns.iter().enumerate() {
        for (y, &v) in column.iter().enumerate() {
            out.data[y * w + x] = v;
        }
    }
    out
}

/// `out[i]` = extreme of `values[i − r ..= i + r]` (clipped at the ends), by van Herk /
/// Gil–Werman: prefix and suffix extremes over blocks of 2r + 1, three operations a value
/// whatever the radius.
fn running_extreme(
    values: &[f32],
    radius: usize,
    pick: fn(f32, f32) -> f32,
    identity: f32,
    out: &mut Vec<f32>,
) {
    let n = values.len();
    let block = 2 * radius + 1;
    let padded = n + 2 * radius;
    let at = |i: usize| {
        if i < radius || i >= radius + n {
            identity
        } else {
            values[i - radius]
        }
    };
    let mut prefix = vec![identity; padded];
    let mut suffix = vec![identity; padded];
    for i in 0..padded {
        prefix[i] = if i % block == 0 {
            at(i)
        } else {
            pick(prefix[i - 1], at(i))
        };
    }
    for i in (0..padded).rev() {
        suffix[i] = if i % block == block - 1 || i == padded - 1 {
            at(i)
        } else {
            pick(suffix[i + 1], at(i))
        };
    }
    out.clear();
    // Window of output i covers padded indices i ..= i + 2r.
    out.extend((0..n).map(|i| pick(suffix[i], prefix[i + 2 * radius])));
}

/// Fills NaN cells from the void's edge inwards, each with the lowest of its 8 neighbours
/// already known (a breadth-first sweep, one visit a cell).
pub fn fill_voids_from_below(img: &Image<f32>) -> Image<f32> {
    let (w, h) = (img.width, img.height);
    let mut out = img.clone();
    let mut queued: Vec<bool> = img.data.iter().map(|v| v.is_finite()).collect();
    let neighbours = |i: usize| {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        [
            (-1, -1),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ]
        .into_iter()
        .map(move |(dx, dy)| (x + dx, y + dy))
        .filter(move |&(nx, ny)| nx >= 0 && ny >= 0 && nx < w as i64 && ny < h as i64)
        .map(move |(nx, ny)| ny as usize * w + nx as usize)
    };
    let mut queue = std::collections::VecDeque::new();
    for (i, known) in queued.iter_mut().enumerate() {
        if !*known && neighbours(i).any(|n| img.data[n].is_finite()) {
            *known = true;
            queue.push_back(i);
        }
    }
    while let Some(i) = queue.pop_front() {
        out.data[i] = neighbours(i)
            .map(|n| out.data[n])
            .filter(|v| v.is_finite())
            .fold(f32::INFINITY, f32::min);
        for n in neighbours(i) {
            if !queued[n] {
                queued[n] = true;
                queue.push_back(n);
            }
        }
    }
    out
}

/// Fills NaN cells smoothly from the valid ones: a pyramid of valid-weighted means
/// ("push"), then each level's gaps from the coarser level, bilinearly ("pull").
pub fn fill_voids(img: &Image<f32>) -> Image<f32> {
    let weights = img
        .data
        .iter()
        .map(|v| if v.is_finite() { 1.0 } else { 0.0 })
        .collect();
    let values = img
        .data
        .iter()
        .map(|&v| if v.is_finite() { v } else { 0.0 })
        .collect();
    let level = Level {
        width: img.width,
        height: img.height,
        sum: values,
        weight: weights,
    };
    let filled = push_pull(level);
    Image {
        width: img.width,
        height: img.height,
        data: filled,
    }
}

/// Weighted sums of one pyramid level: the value of a cell is `sum / weight`.
struct Level {
    width: usize,
    height: usize,
    sum: Vec<f32>,
    weight: Vec<f32>,
}

fn push_pull(level: Level) -> Vec<f32> {
    let (w, h) = (level.width, level.height);
    let mean = |i: usize| level.sum[i] / level.weight[i];
    if level.weight.iter().all(|&k| k > 0.0) {
        return (0..w * h).map(mean).collect();
    }
    if w == 1 && h == 1 {
        return vec![f32::NAN];
    }
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let mut coarse = Level {
        width: cw,
        height: ch,
        sum: vec![0.0; cw * ch],
        weight: vec![0.0; cw * ch],
    };
    for y in 0..h {
        for x in 0..w {
            let (i, j) = (y * w + x, (y / 2) * cw + x / 2);
            coarse.sum[j] += level.sum[i];
            coarse.weight[j] += level.weight[i];
        }
    }
    // Normalise so that a coarse cell weighs as a cell, not as four.
    for (s, k) in coarse.sum.iter_mut().zip(coarse.weight.iter_mut()) {
        if *k > 0.0 {
            *s /= *k;
            *k = 1.0;
        }
    }
    let coarse_filled = push_pull(coarse);
    (0..w * h)
        .map(|i| {
            if level.weight[i] > 0.0 {
                return mean(i);
            }
            let (x, y) = (i % w, i / w);
            // This cell's centre in the coarse grid's cell coordinates.
            let cx = ((x as f64 + 0.5) / 2.0 - 0.5).clamp(0.0, (cw - 1) as f64);
            let cy = ((y as f64 + 0.5) / 2.0 - 0.5).clamp(0.0, (ch - 1) as f64);
            bilinear(&coarse_filled, cw, ch, cx, cy)
        })
        .collect()
}

fn bilinear(values: &[f32], w: usize, h: usize, x: f64, y: f64) -> f32 {
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let v = |xx: usize, yy: usize| values[yy * w + xx];
    let top = v(x0, y0) * (1.0 - fx) + v(x1, y0) * fx;
    let bottom = v(x0, y1) * (1.0 - fx) + v(x1, y1) * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Gradient magnitude (rise over run) by central differences, one-sided at the edges.
fn slope_magnitude(img: &Image<f32>, cell_m: f64) -> Image<f64> {
    let (w, h) = (img.width, img.height);
    let z = |x: usize, y: usize| *img.get(x, y) as f64;
    let derivative = |a: f64, b: f64, span: usize| (b - a) / (span as f64 * cell_m);
    let mut out = Image::filled(w, h, 0.0);
    for y in 0..h {
        for x in 0..w {
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let dx = if xr > xl {
                derivative(z(xl, y), z(xr, y), xr - xl)
            } else {
                0.0
            };
            let dy = if yd > yu {
                derivative(z(x, yu), z(x, yd), yd - yu)
            } else {
                0.0
            };
            let s = dx.hypot(dy);
            *out.get_mut(x, y) = if s.is_finite() { s } else { 0.0 };
        }
    }
    out
}

/// `true` within `radius` cells (square) of a finite height.
fn dilate_mask(img: &Image<f32>, radius: usize) -> Image<bool> {
    let indicator = Image {
        width: img.width,
        height: img.height,
        data: img
            .data
            .iter()
            .map(|v| if v.is_finite() { 1.0 } else { 0.0 })
            .collect(),
    };
    let grown = dilate(&indicator, radius);
    Image {
        width: img.width,
        height: img.height,
        data: grown.data.iter().map(|&v| v > 0.5).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tilted plane (2 % slope) of 0.5 m cells with a 20 × 30 m building 12 m tall and a
    /// 4 m wide tree 8 m tall.
    fn scene() -> (Image<f32>, Image<f32>, Image<bool>) {
        let (w, h) = (200, 160);
        let mut dsm = Image::filled(w, h, 0.0f32);
        let mut dtm = Image::filled(w, h, 0.0f32);
        let mut object = Image::filled(w, h, false);
        for y in 0..h {
            for x in 0..w {
                let ground = 100.0 + 0.02 * 0.5 * x as f32 + 0.01 * 0.5 * y as f32;
                let building = (40..80).contains(&x) && (50..110).contains(&y);
                let tree = (x as f32 - 150.0).hypot(y as f32 - 60.0) < 4.0;
                let above = if building {
                    12.0
                } else if tree {
                    8.0
                } else {
                    0.0
                };
                *dsm.get_mut(x, y) = ground + above;
                *dtm.get_mut(x, y) = ground;
                *object.get_mut(x, y) = building || tree;
            }
        }
        (dsm, dtm, object)
    }

    #[test]
    fn buildings_and_trees_are_lifted_off_a_sloping_ground() {
        let (dsm, truth, object) = scene();
        let terrain = GroundFilter::default().terrain(&dsm, 0.5).unwrap();
        let worst = terrain
            .dtm_m
            .data
            .iter()
            .zip(&truth.data)
            .map(|(d, t)| (d - t).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 0.3, "DTM off the true ground by up to {worst} m");
        for (i, (&g, &o)) in terrain.ground.data.iter().zip(&object.data).enumerate() {
            assert_eq!(g, !o, "cell {i}: ground {g}, object {o}");
        }
        let ndsm = terrain.normalised(&dsm);
        let roof = *ndsm.get(60, 80);
        assert!((roof - 12.0).abs() < 0.3, "building height {roof}");
    }

    #[test]
    fn a_window_narrower_than_the_building_keeps_its_roof() {
        let (dsm, _, _) = scene();
        let filter = GroundFilter {
            window_m: 5.0,
            ..Default::default()
        };
        let terrain = filter.terrain(&dsm, 0.5).unwrap();
        // The roof's middle is 10 m from its nearest edge: a 5 m window cannot remove it.
        assert!(*terrain.ground.get(60, 80));
        // The 4 m tree fits in the window.
        assert!(!*terrain.ground.get(150, 60));
    }

    #[test]
    fn voids_under_objects_are_filled_and_far_from_data_stay_empty() {
        let (mut dsm, truth, _) = scene();
        for y in 0..dsm.height {
            for x in 0..dsm.width {
                // A void beside the building (the ground hidden from one view) and a band
                // without any data on the right.
                if (80..90).contains(&x) && (50..110).contains(&y) || x >= 140 {
                    *dsm.get_mut(x, y) = f32::NAN;
                }
            }
        }
        let terrain = GroundFilter::default().terrain(&dsm, 0.5).unwrap();
        assert!(!*terrain.ground.get(85, 80), "a void is not ground");
        let filled = *terrain.dtm_m.get(85, 80);
        let error = (filled - truth.get(85, 80)).abs();
        assert!(error < 0.3, "void filled at {filled}, {error} m off");
        // 18 m = 36 cells: column 175 is 36 cells from the last height, 176 beyond.
        assert!(terrain.dtm_m.get(175, 80).is_finite());
        assert!(terrain.dtm_m.get(176, 80).is_nan());
    }

    #[test]
    fn bad_parameters_and_empty_dsms_are_named() {
        let empty = Image::filled(4, 4, f32::NAN);
        let filter = GroundFilter::default();
        assert_eq!(filter.terrain(&empty, 0.5), Err(DtmError::NoHeights));
        let dsm = Image::filled(4, 4, 1.0f32);
        assert_eq!(filter.terrain(&dsm, 0.0), Err(DtmError::BadCellSize(0.0)));
        let bad = GroundFilter {
            slope: -1.0,
            ..Default::default()
        };
        let e = bad.terrain(&dsm, 0.5).unwrap_err().to_string();
        assert!(e.contains("slope -1"), "{e}");
    }

    #[test]
    fn running_extremes_match_a_direct_window_scan() {
        let values: Vec<f32> = (0..37).map(|i| ((i * 7919) % 23) as f32).collect();
        for radius in [1, 2, 5, 20, 40] {
            let mut out = Vec::new();
            running_extreme(&values, radius, f32::min, f32::INFINITY, &mut out);
            for (i, &v) in out.iter().enumerate() {
                let lo = i.saturating_sub(radius);
                let hi = (i + radius).min(values.len() - 1);
                let direct = values[lo..=hi]
                    .iter()
                    .copied()
                    .fold(f32::INFINITY, f32::min);
                assert_eq!(v, direct, "radius {radius}, index {i}");
            }
        }
    }

    #[test]
    fn voids_filled_from_below_take_their_lowest_neighbours() {
        let mut img = Image::filled(7, 3, 10.0f32);
        for y in 0..3 {
            *img.get_mut(0, y) = 2.0;
            for x in 2..6 {
                *img.get_mut(x, y) = f32::NAN;
            }
        }
        let filled = fill_voids_from_below(&img);
        // Columns 2–5 are filled from column 1 (10) and column 6 (10): never from column 0.
        assert!(filled.data.iter().all(|v| v.is_finite()));
        assert_eq!(*filled.get(0, 1), 2.0);
        assert_eq!(*filled.get(3, 1), 10.0);
        let mut low_side = img.clone();
        *low_side.get_mut(1, 1) = 4.0;
        let filled = fill_voids_from_below(&low_side);
        assert_eq!(*filled.get(2, 1), 4.0);
        assert_eq!(*filled.get(2, 0), 4.0, "diagonal neighbours count");
    }

    #[test]
    fn filling_keeps_valid_cells_and_interpolates_gaps() {
        let mut img = Image::filled(9, 1, 0.0f32);
        for x in 0..9 {
            img.data[x] = if (3..6).contains(&x) {
                f32::NAN
            } else {
                x as f32
            };
        }
        let filled = fill_voids(&img);
        for x in [0, 1, 2, 6, 7, 8] {
            assert_eq!(filled.data[x], x as f32);
        }
        for x in 3..6 {
            assert!((2.0..=6.0).contains(&filled.data[x]), "{:?}", filled.data);
        }
    }
}
