//! Stage 5: 3-D points into a DSM grid.
//!
//! Points arrive already in the grid's CRS (x = easting, y = northing, z = height). Each point
//! contributes to the cell it falls in or, with a Gaussian radius, to every cell whose centre
//! lies within the radius, weighted by `exp(-d² / 2σ²)`. Per cell the weighted mean, the number
//! of contributing points and the weighted standard deviation are kept; empty cells are NaN.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::image::Image;

/// A north-up raster grid: `origin` is the top-left corner of the top-left cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    /// The grid's CRS, e.g. `EPSG:32740`.
    pub crs: String,
    pub origin_x: f64,
    pub origin_y: f64,
    /// Cell size in CRS units (the name is historical): metres on the ground for UTM; Web
    /// Mercator "metres" are ground metres × 1/cos(latitude), as web map tiles are; degrees
    /// for a geographic CRS ([`crate::gis::crs_units_per_metre`] converts a resolution).
    pub pixel_size_m: f64,
    pub width: usize,
    pub height: usize,
}

impl GridSpec {
    /// Centre of cell `(col, row)` in CRS coordinates.
    pub fn cell_center(&self, col: usize, row: usize) -> (f64, f64) {
        (
            self.origin_x + (col as f64 + 0.5) * self.pixel_size_m,
            self.origin_y - (row as f64 + 0.5) * self.pixel_size_m,
        )
    }

    /// Continuous cell coordinates of a CRS point (cell centres at integer + 0.5).
    pub fn to_cell(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (x - self.origin_x) / self.pixel_size_m,
            (self.origin_y - y) / self.pixel_size_m,
        )
    }

    /// Whether a CRS point falls in one of the grid's cells (each cell holding its west and
    /// north edges, so that a point on the line between two grids belongs to one of them).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (col, row) = self.to_cell(x, y);
        (0.0..self.width as f64).contains(&col) && (0.0..self.height as f64).contains(&row)
    }

    /// GDAL geotransform of the grid.
    pub fn geotransform(&self) -> [f64; 6] {
        [
            self.origin_x,
            self.pixel_size_m,
            0.0,
            self.origin_y,
            0.0,
            -self.pixel_size_m,
        ]
    }

    /// The smallest grid aligned on multiples of `pixel_size_m` (CRS units) covering
    /// `[x0, x1] × [y0, y1]`, checked ([`GridSpec::check`]).
    pub fn covering(
        crs: &str,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
        pixel_size_m: f64,
    ) -> Result<Self, RasterizeError> {
        check_cell_size(pixel_size_m)?;
        let grid = Self::aligned(crs, x0, y0, x1, y1, pixel_size_m);
        grid.check()?;
        Ok(grid)
    }

    /// [`GridSpec::covering`] without its checks, for callers that bound the size themselves.
    pub fn aligned(crs: &str, x0: f64, y0: f64, x1: f64, y1: f64, pixel_size_m: f64) -> Self {
        let (xmin, xmax) = (x0.min(x1), x0.max(x1));
        let (ymin, ymax) = (y0.min(y1), y0.max(y1));
        let origin_x = (xmin / pixel_size_m).floor() * pixel_size_m;
        let origin_y = (ymax / pixel_size_m).ceil() * pixel_size_m;
        Self {
            crs: crs.to_string(),
            origin_x,
            origin_y,
            pixel_size_m,
            width: ((xmax - origin_x) / pixel_size_m).ceil().max(1.0) as usize,
            height: ((origin_y - ymin) / pixel_size_m).ceil().max(1.0) as usize,
        }
    }

    /// A sub-grid of `width × height` cells starting at cell `(col0, row0)` (may extend outside).
    pub fn window(&self, col0: i64, row0: i64, width: usize, height: usize) -> Self {
        Self {
            crs: self.crs.clone(),
            origin_x: self.origin_x + col0 as f64 * self.pixel_size_m,
            origin_y: self.origin_y - row0 as f64 * self.pixel_size_m,
            pixel_size_m: self.pixel_size_m,
            width,
            height,
        }
    }

    /// Rejects grids no one could mean: empty, absurd cell size, or more than 2³¹ cells.
    pub fn check(&self) -> Result<(), RasterizeError> {
        check_cell_size(self.pixel_size_m)?;
        if self.width == 0 || self.height == 0 {
            return Err(RasterizeError::EmptyGrid {
                width: self.width,
                height: self.height,
            });
        }
        if (self.width as u64) * (self.height as u64) > (1u64 << 31) {
            return Err(RasterizeError::GridTooLarge {
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }
}

/// Rejects resolutions (ground metres) no one could mean.
pub fn check_resolution_m(resolution_m: f64) -> Result<(), RasterizeError> {
    if !(resolution_m.is_finite() && (0.01..=1000.0).contains(&resolution_m)) {
        return Err(RasterizeError::BadResolution {
            pixel_size_m: resolution_m,
        });
    }
    Ok(())
}

/// Rejects cell sizes (CRS units: metres, feet or degrees) that cannot make a grid.
fn check_cell_size(size: f64) -> Result<(), RasterizeError> {
    if !(size.is_finite() && size > 1e-9 && size <= 1e7) {
        return Err(RasterizeError::BadCellSize { size });
    }
    Ok(())
}

/// One 3-D point in the grid's CRS, with a weight (e.g. the matcher's confidence).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapPoint {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub weight: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RasterizeOptions {
    /// Cells (in cell units) around a point that receive it; 0 puts a point only in its own cell.
    pub radius_px: f64,
    /// Gaussian σ in cells for the weights within the radius; `None` weighs all equally.
    pub sigma_px: Option<f64>,
}

impl Default for RasterizeOptions {
    fn default() -> Self {
        Self {
            radius_px: 0.0,
            sigma_px: None,
        }
    }
}

/// What every DSM raster's heights are, in the words its files and tiles carry.
pub const HEIGHT_DESCRIPTION: &str = "height above the WGS 84 ellipsoid";
/// The heights' vertical reference: the RPCs' ellipsoid (not a geoid).
pub const VERTICAL_REFERENCE: &str = "WGS 84 ellipsoid";

/// A DSM on a grid: elevation (NaN nodata), number of points per cell, their spread.
#[derive(Debug, Clone)]
pub struct RasterDsm {
    pub grid: GridSpec,
    pub elevation_m: Image<f32>,
    pub count: Image<u32>,
    /// Weighted standard deviation of the cell's points (0 for a single point, NaN when empty).
    pub spread_m: Image<f32>,
}

impl RasterDsm {
    pub fn valid_cells(&self) -> usize {
        self.elevation_m
            .data
            .iter()
            .filter(|v| v.is_finite())
            .count()
    }
}

#[derive(Debug, Error)]
pub enum RasterizeError {
    #[error(
        "resolution {pixel_size_m} m is absurd: expected a cell size between 0.01 m and 1000 m"
    )]
    BadResolution { pixel_size_m: f64 },
    #[error("cell size {size} (in the CRS's units) cannot make a grid")]
    BadCellSize { size: f64 },
    #[error("empty grid {width}×{height}")]
    EmptyGrid { width: usize, height: usize },
    #[error("grid {width}×{height} has more than 2^31 cells: choose a coarser resolution or a smaller area")]
    GridTooLarge { width: usize, height: usize },
    #[error("rasterisation radius {radius_px} cells / sigma {sigma_px:?} is invalid: radius must be in [0, 50], sigma > 0")]
    BadKernel {
        radius_px: f64,
        sigma_px: Option<f64>,
    },
}

/// Accumulates points into `grid` and returns the per-cell weighted mean, count and spread.
pub fn rasterize(
    points: &[MapPoint],
    grid: &GridSpec,
    options: &RasterizeOptions,
) -> Result<RasterDsm, RasterizeError> {
    grid.check()?;
    let sigma_ok = options.sigma_px.is_none_or(|s| s.is_finite() && s > 0.0);
    if !(options.radius_px.is_finite() && (0.0..=50.0).contains(&options.radius_px) && sigma_ok) {
        return Err(RasterizeError::BadKernel {
            radius_px: options.radius_px,
            sigma_px: options.sigma_px,
        });
    }
    let n = grid.width * grid.height;
    // Weighted sums in f64: heights are ~1e3 m and variances need ~1e-4 m² resolution.
    let mut sum_w = vec![0f64; n];
    let mut sum_wz = vec![0f64; n];
    let mut sum_wzz = vec![0f64; n];
    let mut count = vec![0u32; n];
    let radius = options.radius_px;
    let reach = radius.ceil() as i64;
    for p in points {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) || p.weight <= 0.0 {
            continue;
        }
        let (u, v) = grid.to_cell(p.x, p.y);
        let (c0, r0) = (u.floor() as i64, v.floor() as i64);
        for r in (r0 - reach)..=(r0 + reach) {
            if r < 0 || r >= grid.height as i64 {
                continue;
            }
            for c in (c0 - reach)..=(c0 + reach) {
                if c < 0 || c >= grid.width as i64 {
                    continue;
                }
                let kernel = if reach == 0 {
                    1.0
                } else {
                    let (dx, dy) = (c as f64 + 0.5 - u, r as f64 + 0.5 - v);
                    let d2 = dx * dx + dy * dy;
                    if d2 > radius * radius && !(c == c0 && r == r0) {
                        continue;
                    }
                    options
                        .sigma_px
                        .map_or(1.0, |s| (-d2 / (2.0 * s * s)).exp())
                };
                let w = kernel * p.weight as f64;
                let i = r as usize * grid.width + c as usize;
                sum_w[i] += w;
                sum_wz[i] += w * p.z;
                sum_wzz[i] += w * p.z * p.z;
                count[i] += 1;
            }
        }
    }
    let mut elevation = vec![f32::NAN; n];
    let mut spread = vec![f32::NAN; n];
    for i in 0..n {
        if sum_w[i] > 0.0 {
            let mean = sum_wz[i] / sum_w[i];
            let var = (sum_wzz[i] / sum_w[i] - mean * mean).max(0.0);
            elevation[i] = mean as f32;
            spread[i] = var.sqrt() as f32;
        }
    }
    Ok(RasterDsm {
        grid: grid.clone(),
        elevation_m: Image::from_vec(grid.width, grid.height, elevation)
            .expect("grid-sized buffer"),
        count: Image::from_vec(grid.width, grid.height, count).expect("grid-sized buffer"),
        spread_m: Image::from_vec(grid.width, grid.height, spread).expect("grid-sized buffer"),
    })
}

/// A polygon in a grid's CRS: its outer ring, then its holes.
pub type MapPolygon = Vec<Vec<(f64, f64)>>;

/// Cells of `grid` whose centres lie inside any of `polygons` (even-odd rule within a
/// polygon, so holes are out), row-major. One scan line per row: O(rows × edges + cells).
pub fn cells_inside(grid: &GridSpec, polygons: &[MapPolygon]) -> Vec<bool> {
    let mut inside = vec![false; grid.width * grid.height];
    let mut crossings = Vec::new();
    for (row, cells) in inside.chunks_mut(grid.width.max(1)).enumerate() {
        let (_, y) = grid.cell_center(0, row);
        for polygon in polygons {
            crossings.clear();
            for ring in polygon {
                for (a, b) in ring.iter().zip(ring.iter().cycle().skip(1)) {
                    if (a.1 > y) != (b.1 > y) {
                        let x = a.0 + (y - a.1) * (b.0 - a.0) / (b.1 - a.1);
                        crossings.push(grid.to_cell(x, y).0);
                    }
                }
            }
            crossings.sort_by(f64::total_cmp);
            for span in crossings.chunks_exact(2) {
                // Cells whose centre (col + 0.5) lies in [span[0], span[1]).
                let first = (span[0] - 0.5).ceil().max(0.0) as usize;
                let end = ((span[1] - 0.5).ceil().max(0.0) as usize).min(grid.width);
                for cell in cells.iter_mut().take(end).skip(first) {
                    *cell = true;
                }
            }
        }
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(width: usize, height: usize) -> GridSpec {
        GridSpec {
            crs: "EPSG:32740".into(),
            origin_x: 1000.0,
            origin_y: 5000.0,
            pixel_size_m: 0.5,
            width,
            height,
        }
    }

    fn pt(x: f64, y: f64, z: f64) -> MapPoint {
        MapPoint {
            x,
            y,
            z,
            weight: 1.0,
        }
    }

    #[test]
    fn mean_count_and_spread_per_cell() {
        let g = grid(4, 3);
        // Cell (1, 2) spans x in [1000.5, 1001), y in (4998.5, 4999].
        let points = [
            pt(1000.6, 4998.9, 10.0),
            pt(1000.9, 4998.6, 14.0),
            pt(1000.1, 4999.9, 3.0),
        ];
        let dsm = rasterize(&points, &g, &RasterizeOptions::default()).unwrap();
        assert_eq!(*dsm.count.get(1, 2), 2);
        assert!((dsm.elevation_m.get(1, 2) - 12.0).abs() < 1e-5);
        assert!((dsm.spread_m.get(1, 2) - 2.0).abs() < 1e-5);
        assert_eq!(*dsm.count.get(0, 0), 1);
        assert_eq!(*dsm.elevation_m.get(0, 0), 3.0);
        assert_eq!(*dsm.spread_m.get(0, 0), 0.0);
        assert_eq!(dsm.valid_cells(), 2);
        assert!(dsm.elevation_m.get(3, 0).is_nan());
    }

    #[test]
    fn points_outside_the_grid_and_nan_points_are_ignored() {
        let g = grid(2, 2);
        let points = [pt(999.0, 4999.9, 1.0), pt(1000.2, 4999.9, f64::NAN)];
        let dsm = rasterize(&points, &g, &RasterizeOptions::default()).unwrap();
        assert_eq!(dsm.valid_cells(), 0);
    }

    #[test]
    fn gaussian_radius_reaches_neighbours_with_decreasing_weight() {
        let g = grid(5, 5);
        let (cx, cy) = g.cell_center(2, 2);
        let (nx, ny) = g.cell_center(3, 2);
        let points = [pt(cx, cy, 10.0), pt(nx, ny, 20.0)];
        let opts = RasterizeOptions {
            radius_px: 1.0,
            sigma_px: Some(1.0),
        };
        let dsm = rasterize(&points, &g, &opts).unwrap();
        // Cell (2,2): own point weight 1, neighbour at distance 1 weight e^-0.5.
        let w = (-0.5f64).exp();
        let expected = (10.0 + 20.0 * w) / (1.0 + w);
        assert!((*dsm.elevation_m.get(2, 2) as f64 - expected).abs() < 1e-4);
        assert_eq!(*dsm.count.get(2, 2), 2);
        // Cell (4,2) is 1 cell from the second point only.
        assert_eq!(*dsm.elevation_m.get(4, 2), 20.0);
        // Cell (0,0) is out of reach.
        assert!(dsm.elevation_m.get(0, 0).is_nan());
    }

    #[test]
    fn covering_grid_is_aligned_and_contains_the_extent() {
        let g = GridSpec::covering("EPSG:32740", 359746.3, 7651553.2, 360106.1, 7651922.9, 0.5)
            .unwrap();
        assert_eq!(g.origin_x, 359746.0);
        assert_eq!(g.origin_y, 7651923.0);
        assert!(g.origin_x + g.width as f64 * 0.5 >= 360106.1);
        assert!(g.origin_y - g.height as f64 * 0.5 <= 7651553.2);
    }

    #[test]
    fn cells_inside_a_polygon_with_a_hole_and_a_second_polygon() {
        // 10×10 cells of 1 m from (0, 10) down to (10, 0).
        let grid = GridSpec {
            crs: "EPSG:32740".into(),
            origin_x: 0.0,
            origin_y: 10.0,
            pixel_size_m: 1.0,
            width: 10,
            height: 10,
        };
        let square = |x0: f64, y0: f64, x1: f64, y1: f64| {
            vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        };
        let with_hole = vec![square(0.0, 0.0, 6.0, 6.0), square(2.0, 2.0, 4.0, 4.0)];
        let triangle = vec![vec![(7.0, 10.0), (10.0, 10.0), (10.0, 7.0), (7.0, 10.0)]];
        let inside = cells_inside(&grid, &[with_hole, triangle]);
        let at = |col: usize, row_from_bottom: usize| inside[(9 - row_from_bottom) * 10 + col];
        assert!(at(0, 0) && at(5, 5) && at(1, 4), "the square");
        assert!(!at(2, 2) && !at(3, 3), "its hole");
        assert!(!at(6, 0) && !at(0, 6), "outside it");
        assert!(at(9, 9) && at(8, 9) && !at(7, 7), "the triangle");
        assert_eq!(inside.iter().filter(|&&v| v).count(), 36 - 4 + 6);
    }

    #[test]
    fn absurd_resolutions_are_rejected() {
        for r in [0.0, -1.0, f64::NAN, 1e6, 0.001] {
            let e = check_resolution_m(r).unwrap_err();
            assert!(e.to_string().contains("absurd"), "{e}");
        }
        check_resolution_m(0.5).unwrap();
        for size in [0.0, -1.0, f64::NAN, 1e8] {
            let e = GridSpec::covering("EPSG:32740", 0.0, 0.0, 10.0, 10.0, size).unwrap_err();
            assert!(e.to_string().contains("cannot make a grid"), "{e}");
        }
        // Half a metre in degrees is a usable cell size.
        GridSpec::covering("EPSG:4326", 55.0, -21.0, 55.01, -20.99, 4.5e-6).unwrap();
        let e = GridSpec::covering("EPSG:32740", 0.0, 0.0, 1e6, 1e6, 0.01).unwrap_err();
        assert!(e.to_string().contains("2^31"), "{e}");
    }
}
