//! Orthorectification: an image's pixels laid on a DSM's map grid.
//!
//! Each cell's centre, at its height, is projected into the image through the RPC and the
//! image sampled there, as `gdalwarp -rpc -to RPC_DEM=…` does. A cell the satellite could
//! not see (behind a building, a tree or a ridge, seen from where it looked) would take the
//! pixel of what hid it: a "ghost" of the building laid on the ground beside it. Tracing each
//! cell's ray towards the satellite over the DSM finds those cells, so that a true
//! orthophoto leaves them empty, or takes them from another image that sees them.

use rayon::prelude::*;
use serde::Serialize;
use thiserror::Error;

use crate::camera::rpc::VALIDITY_LIMIT;
use crate::camera::view::view_angles;
use crate::camera::Rpc;
use crate::dsm::{read_window_scaled, DsmError, InputImage};
use crate::gis::GisError;
use crate::image::Image;
use crate::tiles::resample::{copy_as_cog, mem_raster, with_transform};

/// A cell is hidden when the surface rises above its ray by more than this (m): the DSM's
/// noise on flat roofs and streets stays below it.
pub const HIDDEN_TOLERANCE_M: f32 = 0.5;

/// Rows of cells sampled from one window read of the image.
const STRIP_ROWS: usize = 256;

/// Cells per side of the blocks sharing one ray direction (it changes by hundredths of a
/// degree over such a block).
const DIRECTION_BLOCK: usize = 32;

#[derive(Debug, Error)]
pub enum OrthoError {
    #[error("the surface is {width}×{height} cells: at least 2×2 are needed")]
    TooSmall { width: usize, height: usize },
    #[error("the surface's positions ({positions}) do not match its {cells} cells")]
    Mismatch { positions: usize, cells: usize },
    #[error("the window {0:?} is not inside the surface, or smaller than 2×2 cells")]
    Window(CellWindow),
    #[error("no cell of the grid in {0} could be located in longitude and latitude")]
    Unlocated(String),
    #[error(transparent)]
    Read(#[from] DsmError),
    #[error(transparent)]
    Gis(#[from] GisError),
    #[error("writing '{path}': {message}")]
    Write { path: String, message: String },
}

/// The surface an image is laid on: one height per map cell, with its centre's position.
#[derive(Debug, Clone)]
pub struct Surface {
    /// Heights above the WGS 84 ellipsoid (m) at the cell centres; NaN without a height.
    pub heights_m: Image<f32>,
    /// Longitude (°) of each cell centre, row-major like `heights_m`.
    pub lon_deg: Vec<f64>,
    /// Latitude (°) of each cell centre.
    pub lat_deg: Vec<f64>,
}

impl Surface {
    /// The surface of `heights_m` (above the ellipsoid) on a north-up grid of `crs`, its
    /// cell centres located in longitude and latitude.
    pub fn on_grid(
        heights_m: Image<f32>,
        crs: &str,
        geo_transform: &[f64; 6],
    ) -> Result<Self, OrthoError> {
        let (w, h) = (heights_m.width, heights_m.height);
        let gt = *geo_transform;
        let rows: Vec<Result<Vec<(f64, f64)>, GisError>> = (0..h)
            .into_par_iter()
            .map(|row| {
                with_transform(crs, "EPSG:4326", |t| {
                    Ok((0..w)
                        .map(|col| {
                            let x = gt[0] + (col as f64 + 0.5) * gt[1];
                            let y = gt[3] + (row as f64 + 0.5) * gt[5];
                            t.apply(x, y).unwrap_or((f64::NAN, f64::NAN))
                        })
                        .collect())
                })
            })
            .collect();
        let mut lon_deg = Vec::with_capacity(w * h);
        let mut lat_deg = Vec::with_capacity(w * h);
        for row in rows {
            for (lon, lat) in row? {
                lon_deg.push(lon);
                lat_deg.push(lat);
            }
        }
        if lon_deg.iter().all(|v| v.is_nan()) {
            return Err(OrthoError::Unlocated(crs.to_string()));
        }
        Ok(Self {
            heights_m,
            lon_deg,
            lat_deg,
        })
    }

    pub fn check(&self) -> Result<(), OrthoError> {
        let (width, height) = (self.heights_m.width, self.heights_m.height);
        if width < 2 || height < 2 {
            return Err(OrthoError::TooSmall { width, height });
        }
        let cells = self.heights_m.len();
        for positions in [self.lon_deg.len(), self.lat_deg.len()] {
            if positions != cells {
                return Err(OrthoError::Mismatch { positions, cells });
            }
        }
        Ok(())
    }

    /// The cells of `window`, as a surface of their own.
    fn cut(&self, window: CellWindow) -> Surface {
        let w = self.heights_m.width;
        let indices = || {
            (window.row0..window.row0 + window.height).flat_map(move |r| {
                (window.col0..window.col0 + window.width).map(move |c| r * w + c)
            })
        };
        let heights = indices().map(|i| self.heights_m.data[i]).collect();
        Surface {
            heights_m: Image::from_vec(window.width, window.height, heights)
                .expect("one height per cell"),
            lon_deg: indices().map(|i| self.lon_deg[i]).collect(),
            lat_deg: indices().map(|i| self.lat_deg[i]).collect(),
        }
    }

    fn highest_m(&self) -> Option<f32> {
        self.heights_m
            .data
            .iter()
            .copied()
            .filter(|h| h.is_finite())
            .reduce(f32::max)
    }

    /// The middle cell with a height nearest the grid's centre, for the view's angles.
    fn central_point(&self) -> Option<(f64, f64, f64)> {
        let (w, h) = (self.heights_m.width, self.heights_m.height);
        let centre = (w / 2, h / 2);
        let distance = |i: usize| {
            let (c, r) = (i % w, i / w);
            c.abs_diff(centre.0).max(r.abs_diff(centre.1))
        };
        (0..self.heights_m.len())
            .filter(|&i| self.heights_m.data[i].is_finite())
            .min_by_key(|&i| distance(i))
            .map(|i| {
                (
                    self.lon_deg[i],
                    self.lat_deg[i],
                    self.heights_m.data[i] as f64,
                )
            })
    }
}

/// A rectangle of a surface's cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellWindow {
    pub col0: usize,
    pub row0: usize,
    pub width: usize,
    pub height: usize,
}

impl CellWindow {
    pub fn all(surface: &Surface) -> Self {
        Self {
            col0: 0,
            row0: 0,
            width: surface.heights_m.width,
            height: surface.heights_m.height,
        }
    }

    fn check(&self, surface: &Surface) -> Result<(), OrthoError> {
        let fits = self.col0 + self.width <= surface.heights_m.width
            && self.row0 + self.height <= surface.heights_m.height;
        if !fits || self.width < 2 || self.height < 2 {
            return Err(OrthoError::Window(*self));
        }
        Ok(())
    }
}

/// How image values are interpolated at a cell's position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Resampling {
    Nearest,
    #[default]
    Bilinear,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct OrthoOptions {
    pub resampling: Resampling,
    /// Give the cells the image cannot see the pixel of what hides them, as a plain
    /// orthorectification does, instead of leaving them empty (a true orthophoto).
    pub keep_hidden: bool,
}

/// What became of a surface's cells in one image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct CellCounts {
    /// Cells with a value from the image.
    pub seen: usize,
    /// Cells the image cannot see (masked unless `keep_hidden`).
    pub hidden: usize,
    /// Cells that project outside the image.
    pub outside: usize,
    /// Cells without a height.
    pub no_height: usize,
}

/// One image laid on the surface.
#[derive(Debug, Clone)]
pub struct ViewOrtho {
    /// The image's values on the surface's grid; NaN where it gives none.
    pub values: Image<f32>,
    pub counts: CellCounts,
}

/// The image's incidence angle (degrees off the local vertical) at the surface's centre:
/// the lower, the less the image hides and the less its buildings lean.
pub fn incidence_deg(rpc: &Rpc, surface: &Surface) -> Option<f64> {
    let (lon, lat, h) = surface.central_point()?;
    view_angles(rpc, lon, lat, h).ok().map(|v| v.incidence_deg)
}

/// Lays `image` on `surface`.
pub fn orthorectify(
    image: &InputImage,
    surface: &Surface,
    options: &OrthoOptions,
) -> Result<ViewOrtho, OrthoError> {
    orthorectify_in(image, surface, CellWindow::all(surface), options)
}

/// [`orthorectify`] of the cells of `window` only, their rays traced over the whole
/// surface (a map tile with its neighbours around it, for instance).
pub fn orthorectify_in(
    image: &InputImage,
    surface: &Surface,
    window: CellWindow,
    options: &OrthoOptions,
) -> Result<ViewOrtho, OrthoError> {
    surface.check()?;
    window.check(surface)?;
    let part = surface.cut(window);
    let heights = &part.heights_m;
    let (cols, rows) = image_positions(&image.rpc, &part);
    // Traced with `keep_hidden` too, to count the cells that show a ghost.
    let hidden = hidden_cells_in(&image.rpc, surface, window);
    let is_inside = |i: usize| {
        (0.0..image.width as f64).contains(&cols[i])
            && (0.0..image.height as f64).contains(&rows[i])
    };
    let mut counts = CellCounts::default();
    let mut wanted = vec![false; heights.len()];
    for (i, want) in wanted.iter_mut().enumerate() {
        if !heights.data[i].is_finite() {
            counts.no_height += 1;
        } else if !is_inside(i) {
            counts.outside += 1;
        } else {
            if hidden[i] {
                counts.hidden += 1;
            }
            *want = !hidden[i] || options.keep_hidden;
        }
    }
    let scale = level_scale(&cols, &rows, &wanted, heights.width);
    let mut values = Image::filled(heights.width, heights.height, f32::NAN);
    for row0 in (0..heights.height).step_by(STRIP_ROWS) {
        let cells = row0 * heights.width..((row0 + STRIP_ROWS).min(heights.height)) * heights.width;
        let strip = StripCells {
            range: cells,
            cols: &cols,
            rows: &rows,
            wanted: &wanted,
        };
        sample_strip(image, &strip, scale, options.resampling, &mut values.data)?;
    }
    counts.seen = values.data.iter().filter(|v| v.is_finite()).count();
    Ok(ViewOrtho { values, counts })
}

/// Where each cell centre falls in the image (GDAL pixel convention); NaN without a height.
fn image_positions(rpc: &Rpc, surface: &Surface) -> (Vec<f64>, Vec<f64>) {
    let n = surface.heights_m.len();
    let h: Vec<f64> = surface.heights_m.data.iter().map(|&v| v as f64).collect();
    let (mut cols, mut rows) = (vec![f64::NAN; n], vec![f64::NAN; n]);
    const CHUNK: usize = 4096;
    cols.par_chunks_mut(CHUNK)
        .zip(rows.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(k, (c, r))| {
            let span = k * CHUNK..k * CHUNK + c.len();
            rpc.project_many(
                &surface.lon_deg[span.clone()],
                &surface.lat_deg[span.clone()],
                &h[span],
                c,
                r,
            );
        });
    (cols, rows)
}

/// The image's pyramid level that has about one pixel per cell: box-averaging the image to
/// the cells' size before interpolating keeps a coarse orthophoto from aliasing.
fn level_scale(cols: &[f64], rows: &[f64], wanted: &[bool], width: usize) -> usize {
    let mut spacing: Vec<f64> = (0..cols.len().saturating_sub(width))
        .step_by(97)
        .filter(|&i| i % width + 1 < width && wanted[i] && wanted[i + 1] && wanted[i + width])
        .map(|i| {
            let along = (cols[i + 1] - cols[i]).hypot(rows[i + 1] - rows[i]);
            let down = (cols[i + width] - cols[i]).hypot(rows[i + width] - rows[i]);
            along.min(down)
        })
        .collect();
    if spacing.is_empty() {
        return 1;
    }
    let mid = spacing.len() / 2;
    let px_per_cell = *spacing.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1;
    (px_per_cell.floor() as usize).clamp(1, 64)
}

struct StripCells<'a> {
    range: std::ops::Range<usize>,
    cols: &'a [f64],
    rows: &'a [f64],
    wanted: &'a [bool],
}

/// Samples the strip's wanted cells from one window of the image's level `scale`.
fn sample_strip(
    image: &InputImage,
    strip: &StripCells,
    scale: usize,
    resampling: Resampling,
    out: &mut [f32],
) -> Result<(), OrthoError> {
    let s = scale as f64;
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for i in strip.range.clone().filter(|&i| strip.wanted[i]) {
        let (x, y) = (strip.cols[i] / s, strip.rows[i] / s);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    if !x0.is_finite() {
        return Ok(());
    }
    let (level_w, level_h) = (image.width / scale, image.height / scale);
    if level_w == 0 || level_h == 0 {
        return Ok(());
    }
    let c0 = ((x0 - 1.0).floor().max(0.0) as usize).min(level_w - 1);
    let r0 = ((y0 - 1.0).floor().max(0.0) as usize).min(level_h - 1);
    let c1 = ((x1 + 2.0).ceil() as usize).clamp(c0 + 1, level_w);
    let r1 = ((y1 + 2.0).ceil() as usize).clamp(r0 + 1, level_h);
    let pixels = read_window_scaled(
        &image.path,
        (c0, r0, c1 - c0, r1 - r0),
        scale * image.pyramid_scale,
    )?;
    let (dc, dr) = (c0 as f64, r0 as f64);
    out[strip.range.clone()]
        .par_iter_mut()
        .enumerate()
        .for_each(|(k, value)| {
            let i = strip.range.start + k;
            if !strip.wanted[i] {
                return;
            }
            let (x, y) = (strip.cols[i] / s - dc, strip.rows[i] / s - dr);
            *value = match resampling {
                Resampling::Bilinear => bilinear(&pixels, x, y),
                Resampling::Nearest => nearest(&pixels, x, y),
            }
            .unwrap_or(f32::NAN);
        });
    Ok(())
}

/// Bilinear value at continuous position `(x, y)` (pixel centres at +0.5), as
/// [`Image::bilinear`] interpolates.
fn bilinear(image: &Image<f32>, x: f64, y: f64) -> Option<f32> {
    image.bilinear(x - 0.5, y - 0.5)
}

fn nearest(image: &Image<f32>, x: f64, y: f64) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0) {
        return None;
    }
    let (c, r) = (x as usize, y as usize);
    (c < image.width && r < image.height)
        .then(|| *image.get(c, r))
        .filter(|v| v.is_finite())
}

/// Which cells the image cannot see: the ray from the cell towards the satellite passes
/// under the surface somewhere (by more than [`HIDDEN_TOLERANCE_M`]). Row-major like the
/// surface; cells without a height are not hidden.
pub fn hidden_cells(rpc: &Rpc, surface: &Surface) -> Vec<bool> {
    hidden_cells_in(rpc, surface, CellWindow::all(surface))
}

/// [`hidden_cells`] of the cells of `window` (row-major within it), their rays traced over
/// the whole surface.
pub fn hidden_cells_in(rpc: &Rpc, surface: &Surface, window: CellWindow) -> Vec<bool> {
    let heights = &surface.heights_m;
    let w = heights.width;
    let mut hidden = vec![false; window.width * window.height];
    let Some(top_m) = surface.highest_m() else {
        return hidden;
    };
    let directions = ray_directions(rpc, surface);
    let blocks_per_row = w.div_ceil(DIRECTION_BLOCK);
    let maxima = BlockMaxima::of(heights);
    hidden
        .par_chunks_mut(window.width)
        .enumerate()
        .for_each(|(r, out)| {
            let row = window.row0 + r;
            for (c, hidden) in out.iter_mut().enumerate() {
                let col = window.col0 + c;
                let block = (row / DIRECTION_BLOCK) * blocks_per_row + col / DIRECTION_BLOCK;
                if let Some(direction) = directions[block] {
                    *hidden = ray_is_blocked(heights, &maxima, (col, row), direction, top_m);
                }
            }
        });
    hidden
}

/// The highest height that bilinear interpolation can give anywhere in each block of
/// `SIDE`² cells (the block's cells and the ring around it): a ray above it crosses the
/// whole block unblocked, so it skips to the block's edge instead of sampling across it.
struct BlockMaxima {
    maxima: Vec<f32>,
    per_row: usize,
}

impl BlockMaxima {
    const SIDE: usize = 8;

    fn of(heights: &Image<f32>) -> Self {
        let (w, h) = (heights.width, heights.height);
        let (per_row, rows) = (w.div_ceil(Self::SIDE), h.div_ceil(Self::SIDE));
        let maxima = (0..per_row * rows)
            .into_par_iter()
            .map(|b| {
                let (bx, by) = (b % per_row, b / per_row);
                let cols = (bx * Self::SIDE).saturating_sub(1)..((bx + 1) * Self::SIDE + 1).min(w);
                let rows = (by * Self::SIDE).saturating_sub(1)..((by + 1) * Self::SIDE + 1).min(h);
                rows.flat_map(|r| heights.row(r)[cols.clone()].iter().copied())
                    .filter(|v| v.is_finite())
                    .fold(f32::NEG_INFINITY, f32::max)
            })
            .collect();
        Self { maxima, per_row }
    }

    /// The block holding continuous position `(x, y)`, its maximum, and the distance (in
    /// units of `direction`) from the position to where a ray along it leaves the block.
    fn exit(&self, x: f64, y: f64, direction: (f64, f64)) -> (f32, f64) {
        let side = Self::SIDE as f64;
        let (bx, by) = ((x / side) as usize, (y / side) as usize);
        let to_edge = |p: f64, d: f64, b: usize| {
            if d > 0.0 {
                ((b + 1) as f64 * side - p) / d
            } else if d < 0.0 {
                (p - b as f64 * side) / -d
            } else {
                f64::INFINITY
            }
        };
        let t = to_edge(x, direction.0, bx).min(to_edge(y, direction.1, by));
        (self.maxima[by * self.per_row + bx], t)
    }
}

/// Whether the surface rises above the ray from cell `(col, row)`'s top, stepping half a
/// cell at a time towards the satellite until the ray is higher than the highest cell.
fn ray_is_blocked(
    heights: &Image<f32>,
    maxima: &BlockMaxima,
    (col, row): (usize, usize),
    cells_per_m: (f64, f64),
    top_m: f32,
) -> bool {
    let start_m = *heights.get(col, row);
    let per_m = cells_per_m.0.hypot(cells_per_m.1);
    if !start_m.is_finite() || per_m < 1e-6 {
        return false;
    }
    let step_m = 0.5 / per_m;
    let tolerance_m = HIDDEN_TOLERANCE_M as f64;
    let highest_rise_m = top_m as f64 - start_m as f64 - tolerance_m;
    // The first step is a whole cell out: the cell's own slope does not hide it.
    let mut rise_m = 1.0 / per_m;
    let (x0, y0) = (col as f64 + 0.5, row as f64 + 0.5);
    let (w, h) = (heights.width as f64, heights.height as f64);
    while rise_m < highest_rise_m {
        let (x, y) = (x0 + cells_per_m.0 * rise_m, y0 + cells_per_m.1 * rise_m);
        if !(0.0..w).contains(&x) || !(0.0..h).contains(&y) {
            return false;
        }
        let (block_max_m, to_exit_m) = maxima.exit(x, y, cells_per_m);
        if (block_max_m as f64 - start_m as f64) <= rise_m + tolerance_m {
            // A small step past the edge, so that the next position is in the next block.
            rise_m += to_exit_m + 1e-3 / per_m;
            continue;
        }
        if let Some(surface_m) = bilinear(heights, x, y) {
            if (surface_m - start_m) as f64 > rise_m + tolerance_m {
                return true;
            }
        }
        rise_m += step_m;
    }
    false
}

/// Per block of [`DIRECTION_BLOCK`]² cells, row-major: how far (cells along columns and
/// rows) the ray from a ground point towards the satellite moves per metre it rises;
/// `None` for a block without heights.
fn ray_directions(rpc: &Rpc, surface: &Surface) -> Vec<Option<(f64, f64)>> {
    let heights = &surface.heights_m;
    let (w, h) = (heights.width, heights.height);
    let mut out = Vec::new();
    for block_row in (0..h).step_by(DIRECTION_BLOCK) {
        for block_col in (0..w).step_by(DIRECTION_BLOCK) {
            let rows = block_row..(block_row + DIRECTION_BLOCK).min(h);
            let cols = block_col..(block_col + DIRECTION_BLOCK).min(w);
            let mut block_heights: Vec<f32> = rows
                .clone()
                .flat_map(|r| cols.clone().map(move |c| (c, r)))
                .map(|(c, r)| *heights.get(c, r))
                .filter(|v| v.is_finite())
                .collect();
            if block_heights.is_empty() {
                out.push(None);
                continue;
            }
            let mid = block_heights.len() / 2;
            let h_m = *block_heights.select_nth_unstable_by(mid, f32::total_cmp).1;
            let centre = ((cols.start + cols.end) / 2, (rows.start + rows.end) / 2);
            out.push(ray_cells_per_m(rpc, surface, centre, h_m as f64));
        }
    }
    out
}

/// The ray direction at cell `(col, row)` and height `h_m`: the image ray's ground points at
/// two heights, turned into cells through the grid's local lon/lat Jacobian.
fn ray_cells_per_m(
    rpc: &Rpc,
    surface: &Surface,
    (col, row): (usize, usize),
    h_m: f64,
) -> Option<(f64, f64)> {
    let w = surface.heights_m.width;
    let at = |c: usize, r: usize| (surface.lon_deg[r * w + c], surface.lat_deg[r * w + c]);
    let (lon, lat) = at(col, row);
    let step = 50.0f64.min(rpc.height_scale.abs()).max(1.0);
    let up_ok = ((h_m + step - rpc.height_off) / rpc.height_scale).abs() <= VALIDITY_LIMIT;
    let step = if up_ok { step } else { -step };
    let (c, r) = rpc.project(lon, lat, h_m);
    let (lon1, lat1) = rpc.localize(c, r, h_m).ok()?;
    let (lon2, lat2) = rpc.localize(c, r, h_m + step).ok()?;
    let (dlon, dlat) = ((lon2 - lon1) / step, (lat2 - lat1) / step);

    let (c0, c1) = (col.saturating_sub(1), (col + 1).min(w - 1));
    let (r0, r1) = (
        row.saturating_sub(1),
        (row + 1).min(surface.heights_m.height - 1),
    );
    let (east, west) = (at(c1, row), at(c0, row));
    let (south, north) = (at(col, r1), at(col, r0));
    let (dc, dr) = ((c1 - c0) as f64, (r1 - r0) as f64);
    let (a, b) = ((east.0 - west.0) / dc, (south.0 - north.0) / dr);
    let (cc, d) = ((east.1 - west.1) / dc, (south.1 - north.1) / dr);
    let det = a * d - b * cc;
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    Some(((d * dlon - b * dlat) / det, (a * dlat - cc * dlon) / det))
}

/// What one image of a [`true_orthophoto`] gave.
#[derive(Debug, Clone, Serialize)]
pub struct ImageReport {
    pub name: String,
    /// Off the local vertical at the surface's centre (degrees); the images are used in
    /// increasing order of it.
    pub incidence_deg: Option<f64>,
    pub counts: CellCounts,
    /// Cells this image gave (those the images before it did not).
    pub filled: usize,
}

/// The images laid on the surface and mosaicked, the most nadir first, each cell from the
/// first image that sees it; `on_image` hears of each image once it is laid. Sources are
/// labelled by the images' positions in `images` (1 = the first).
pub fn true_orthophoto(
    images: &[InputImage],
    surface: &Surface,
    options: &OrthoOptions,
    on_image: &mut dyn FnMut(&ImageReport),
) -> Result<Mosaic, OrthoError> {
    true_orthophoto_in(images, surface, CellWindow::all(surface), options, on_image)
}

/// [`true_orthophoto`] of the cells of `window`, their rays traced over the whole surface.
pub fn true_orthophoto_in(
    images: &[InputImage],
    surface: &Surface,
    window: CellWindow,
    options: &OrthoOptions,
    on_image: &mut dyn FnMut(&ImageReport),
) -> Result<Mosaic, OrthoError> {
    surface.check()?;
    window.check(surface)?;
    let mut order: Vec<(usize, Option<f64>)> = images
        .iter()
        .enumerate()
        .map(|(k, image)| (k, incidence_deg(&image.rpc, surface)))
        .collect();
    order.sort_by(|a, b| a.1.unwrap_or(90.0).total_cmp(&b.1.unwrap_or(90.0)));
    let mut mosaic = Mosaic::new(window.width, window.height);
    for (k, incidence_deg) in order {
        let view = orthorectify_in(&images[k], surface, window, options)?;
        let label = (k + 1).min(u8::MAX as usize) as u8;
        let filled = mosaic.add(label, &view);
        on_image(&ImageReport {
            name: images[k].name.clone(),
            incidence_deg,
            counts: view.counts,
            filled,
        });
    }
    Ok(mosaic)
}

/// Writes an orthophoto as a Cloud Optimized GeoTIFF: Float32, NaN nodata, the images it
/// came from named in `DSMTILES_IMAGES`.
pub fn write_cog(
    path: &std::path::Path,
    crs: &str,
    geo_transform: &[f64; 6],
    values: &Image<f32>,
    image_names: &[&str],
) -> Result<(), OrthoError> {
    use gdal::Metadata;
    let fail = |message: String| OrthoError::Write {
        path: path.display().to_string(),
        message,
    };
    let gdal_fail = |e: gdal::errors::GdalError| fail(crate::gis::gdal_message(&e));
    let srs = gdal::spatial_ref::SpatialRef::from_definition(crs).map_err(gdal_fail)?;
    let mut ds = mem_raster(values, &srs, geo_transform, f64::NAN).map_err(gdal_fail)?;
    ds.set_metadata_item("DSMTILES_IMAGES", &image_names.join(","), "")
        .map_err(gdal_fail)?;
    ds.rasterband(1)
        .and_then(|mut band| band.set_description("image value, orthorectified onto the DSM"))
        .map_err(gdal_fail)?;
    copy_as_cog(&ds, path).map_err(|e| fail(e.to_string()))
}

/// The image values an orthophoto shows black and white: the 1st and 99th percentiles of
/// the images' values, read at a pyramid level of at most 512 px a side.
pub fn display_range(images: &[InputImage]) -> Result<(f32, f32), OrthoError> {
    let mut values = Vec::new();
    for image in images {
        let scale = image.width.max(image.height).div_ceil(512).max(1);
        let (w, h) = ((image.width / scale).max(1), (image.height / scale).max(1));
        let pixels = read_window_scaled(&image.path, (0, 0, w, h), scale * image.pyramid_scale)?;
        values.extend(pixels.data.into_iter().filter(|v| v.is_finite()));
    }
    if values.is_empty() {
        return Ok((0.0, 1.0));
    }
    let mut at = |q: f64| {
        let k = ((values.len() - 1) as f64 * q).round() as usize;
        *values.select_nth_unstable_by(k, f32::total_cmp).1
    };
    let (low, high) = (at(0.01), at(0.99));
    Ok(if high > low {
        (low, high)
    } else {
        (low, low + 1.0)
    })
}

/// A grey + alpha PNG of orthophoto values: `range` stretched over levels 1–255, cells
/// without a value transparent.
pub fn encode_png(
    values: &Image<f32>,
    range: (f32, f32),
) -> Result<Vec<u8>, crate::tiles::terrain_rgb::PngError> {
    let span = (range.1 - range.0).max(f32::EPSILON);
    let pixels: Vec<u8> = values
        .data
        .iter()
        .flat_map(|&v| {
            if v.is_finite() {
                let level = 1.0 + 254.0 * ((v - range.0) / span).clamp(0.0, 1.0);
                [level.round() as u8, 255]
            } else {
                [0, 0]
            }
        })
        .collect();
    crate::tiles::terrain_rgb::write_png(
        values.width,
        values.height,
        png::ColorType::GrayscaleAlpha,
        &pixels,
    )
}

/// Several images laid on one surface: each cell from the first image, in the order they
/// are added, that gives it a value.
#[derive(Debug, Clone)]
pub struct Mosaic {
    pub values: Image<f32>,
    /// Which image each cell came from: the label it was added with, 0 for none.
    pub source: Image<u8>,
}

impl Mosaic {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            values: Image::filled(width, height, f32::NAN),
            source: Image::filled(width, height, 0),
        }
    }

    /// Fills the cells still empty from `view`, marking them `label`; returns how many.
    pub fn add(&mut self, label: u8, view: &ViewOrtho) -> usize {
        let mut filled = 0;
        for ((out, source), &v) in self
            .values
            .data
            .iter_mut()
            .zip(self.source.data.iter_mut())
            .zip(&view.values.data)
        {
            if out.is_nan() && v.is_finite() {
                *out = v;
                *source = label;
                filled += 1;
            }
        }
        filled
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::fit::fit_rpc;
    use crate::camera::GroundBox;

    const LON0: f64 = 55.45;
    const LAT0: f64 = -20.9;
    const CELL_M: f64 = 0.5;

    /// A camera looking down from the east at `incidence_deg`: a point `h` metres up
    /// appears where the ground `h · tan` further west does.
    fn camera_from_east(incidence_deg: f64) -> Rpc {
        let (m_lon, m_lat) = crate::geodesy::metres_per_degree(LAT0);
        let tan = incidence_deg.to_radians().tan();
        let camera = move |lon: f64, lat: f64, h: f64| {
            let (x, y) = ((lon - LON0) * m_lon, (lat - LAT0) * m_lat);
            (256.0 + (x - h * tan) / CELL_M, 256.0 - y / CELL_M)
        };
        let ground = GroundBox::around(LON0, LAT0, 0.0, 200.0, 200.0, -10.0, 60.0);
        fit_rpc(&camera, &ground, 512, 512).unwrap().0
    }

    /// `w × h` cells of `CELL_M` centred on (LON0, LAT0), heights from `height(col, row)`.
    fn surface(w: usize, h: usize, height: impl Fn(usize, usize) -> f32) -> Surface {
        let (m_lon, m_lat) = crate::geodesy::metres_per_degree(LAT0);
        let mut s = Surface {
            heights_m: Image::filled(w, h, 0.0),
            lon_deg: vec![0.0; w * h],
            lat_deg: vec![0.0; w * h],
        };
        for r in 0..h {
            for c in 0..w {
                let i = r * w + c;
                s.heights_m.data[i] = height(c, r);
                s.lon_deg[i] = LON0 + (c as f64 + 0.5 - w as f64 / 2.0) * CELL_M / m_lon;
                s.lat_deg[i] = LAT0 - (r as f64 + 0.5 - h as f64 / 2.0) * CELL_M / m_lat;
            }
        }
        s
    }

    #[test]
    fn the_ground_behind_a_block_is_hidden_for_its_shadow_length() {
        // A 10 m block over columns 60..80, seen from the east at 30°: the ground west of it
        // is hidden over 10 · tan 30° = 5.77 m, 11.5 cells.
        let rpc = camera_from_east(30.0);
        let s = surface(
            128,
            64,
            |c, _| if (60..80).contains(&c) { 10.0 } else { 0.0 },
        );
        let hidden = hidden_cells(&rpc, &s);
        let hidden_cols: Vec<usize> = (0..128).filter(|&c| hidden[32 * 128 + c]).collect();
        // The tolerance shortens the shadow a little: (10 − 0.5) · tan 30°.
        let shadow_cells = (10.0 - HIDDEN_TOLERANCE_M as f64) * 30f64.to_radians().tan() / CELL_M;
        assert!(!hidden_cols.is_empty());
        assert_eq!(*hidden_cols.last().unwrap(), 59, "{hidden_cols:?}");
        let first = *hidden_cols.first().unwrap() as f64;
        assert!(
            (60.0 - first - shadow_cells).abs() <= 1.0,
            "hidden from column {first}, expected {shadow_cells:.1} cells west of 60: {hidden_cols:?}"
        );
        assert_eq!(hidden_cols.len(), 60 - first as usize, "{hidden_cols:?}");
        // Nothing east of the block, on its roof, or in another row's pattern.
        for r in 0..64 {
            for c in 0..128 {
                assert_eq!(hidden[r * 128 + c], hidden[32 * 128 + c], "row {r} col {c}");
            }
        }
    }

    #[test]
    fn a_window_traces_its_rays_over_the_whole_surface() {
        let rpc = camera_from_east(30.0);
        let s = surface(
            128,
            64,
            |c, _| if (60..80).contains(&c) { 10.0 } else { 0.0 },
        );
        let all = hidden_cells(&rpc, &s);
        // A window ending west of the block still sees the block's shadow in it.
        let window = CellWindow {
            col0: 20,
            row0: 10,
            width: 40,
            height: 20,
        };
        let part = hidden_cells_in(&rpc, &s, window);
        assert!(part.contains(&true));
        for r in 0..20 {
            for c in 0..40 {
                assert_eq!(part[r * 40 + c], all[(r + 10) * 128 + c + 20], "{c},{r}");
            }
        }
        let outside = CellWindow {
            col0: 120,
            ..window
        };
        assert!(matches!(outside.check(&s), Err(OrthoError::Window(_))));
    }

    #[test]
    fn a_near_nadir_view_hides_almost_nothing_and_flat_ground_nothing() {
        let flat = surface(64, 64, |_, _| 3.0);
        assert!(!hidden_cells(&camera_from_east(25.0), &flat).contains(&true));
        let s = surface(
            128,
            32,
            |c, _| if (60..80).contains(&c) { 10.0 } else { 0.0 },
        );
        let hidden = hidden_cells(&camera_from_east(2.0), &s);
        assert!(
            hidden.iter().filter(|&&h| h).count() <= 32,
            "one column at most"
        );
    }

    #[test]
    fn voids_are_not_hidden_and_rays_pass_over_them() {
        let rpc = camera_from_east(30.0);
        let s = surface(96, 16, |c, _| match c {
            20..30 | 45..50 => f32::NAN,
            50..60 => 10.0,
            _ => 0.0,
        });
        let hidden = hidden_cells(&rpc, &s);
        let hidden_cols: Vec<usize> = (0..96).filter(|&c| hidden[8 * 96 + c]).collect();
        // The block's ray shadow (about 11 cells) reaches over the void to the ground
        // before it; the other void hides nothing.
        assert!(
            hidden_cols.len() >= 4 && hidden_cols.iter().all(|c| (38..45).contains(c)),
            "{hidden_cols:?}"
        );
    }

    #[test]
    fn the_mosaic_takes_each_cell_from_the_first_image_that_has_it() {
        let view = |values: Vec<f32>| ViewOrtho {
            values: Image::from_vec(2, 2, values).unwrap(),
            counts: CellCounts::default(),
        };
        let mut mosaic = Mosaic::new(2, 2);
        assert_eq!(mosaic.add(3, &view(vec![1.0, f32::NAN, f32::NAN, 4.0])), 2);
        assert_eq!(mosaic.add(1, &view(vec![9.0, 2.0, f32::NAN, 9.0])), 1);
        assert_eq!(mosaic.values.data[..2], [1.0, 2.0]);
        assert!(mosaic.values.data[2].is_nan());
        assert_eq!(mosaic.source.data, vec![3, 1, 0, 3]);
    }

    #[test]
    fn bilinear_interpolates_between_pixel_centres_and_skips_nans() {
        let image = Image::from_vec(2, 2, vec![0.0, 10.0, 20.0, f32::NAN]).unwrap();
        assert_eq!(bilinear(&image, 0.5, 0.5), Some(0.0));
        assert_eq!(bilinear(&image, 1.0, 0.5), Some(5.0));
        assert_eq!(bilinear(&image, 0.5, 1.0), Some(10.0));
        assert_eq!(nearest(&image, 1.9, 0.1), Some(10.0));
        assert_eq!(nearest(&image, 1.9, 1.1), None);
        assert_eq!(nearest(&image, -0.1, 0.5), None);
    }
}
