//! Stage 6: pairwise DSMs on one grid into one DSM.
//!
//! Per cell the pairwise heights are sorted and the largest cluster of values within
//! `cluster_tolerance_m` of each other wins (ties: the cluster with the smallest range); the
//! cell's height is that cluster's median. A lone outlier pair therefore cannot pull the result,
//! and with two agreeing pairs out of three the third is ignored. The confidence band is the
//! cluster's size, the number of pairwise values and the cluster's spread (half its range).
//! Optional hole filling closes only holes of at most `max_hole_cells` cells.
//! The pairs are aligned in height before (module [`crate::align`]).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::image::Image;
use crate::rasterize::{GridSpec, RasterDsm};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FusionOptions {
    /// Pairwise heights within this distance of each other form one cluster.
    pub cluster_tolerance_m: f64,
    /// Cells whose winning cluster has fewer values than this stay nodata.
    pub min_support: usize,
    /// Fill nodata holes of at most this many cells (4-connected) from their rim; 0 = off.
    pub max_hole_cells: usize,
    /// Align the pairs' heights before fusing them ([`crate::align`]).
    #[serde(default = "align_pairs_default")]
    pub align_pairs: bool,
}

fn align_pairs_default() -> bool {
    true
}

impl Default for FusionOptions {
    fn default() -> Self {
        Self {
            cluster_tolerance_m: 1.0,
            min_support: 1,
            max_hole_cells: 0,
            align_pairs: true,
        }
    }
}

/// The fused DSM with its confidence band.
#[derive(Debug, Clone)]
pub struct FusedDsm {
    pub grid: GridSpec,
    /// NaN nodata.
    pub elevation_m: Image<f32>,
    /// Pairwise values in the winning cluster (0 for nodata or filled cells).
    pub support: Image<u16>,
    /// Pairwise values available in the cell.
    pub observations: Image<u16>,
    /// Half the range of the winning cluster, m (NaN for nodata; NaN for filled cells).
    pub spread_m: Image<f32>,
    /// True where the height was interpolated by hole filling.
    pub filled: Image<bool>,
}

impl FusedDsm {
    /// Per-cell confidence in [0, 1]: share of pairwise values supporting the height,
    /// lowered by spread. 0 for nodata and filled cells.
    pub fn confidence(&self, pairs: usize) -> Image<f32> {
        let pairs = pairs.max(1) as f32;
        let data = (0..self.elevation_m.len())
            .map(|i| {
                let s = self.support.data[i] as f32;
                let spread = self.spread_m.data[i];
                if s == 0.0 || !spread.is_finite() {
                    0.0
                } else {
                    (s / pairs).min(1.0) / (1.0 + spread)
                }
            })
            .collect();
        Image::from_vec(self.grid.width, self.grid.height, data).expect("grid-sized buffer")
    }

    pub fn valid_cells(&self) -> usize {
        self.elevation_m
            .data
            .iter()
            .filter(|v| v.is_finite())
            .count()
    }
}

#[derive(Debug, Error)]
pub enum FusionError {
    #[error("nothing to fuse: no pairwise DSM")]
    NoInput,
    #[error("pairwise DSM {index} is on grid {found:?}, expected {expected:?}: all DSMs must share one grid")]
    GridMismatch {
        index: usize,
        expected: Box<GridSpec>,
        found: Box<GridSpec>,
    },
    #[error("cluster tolerance {0} m must be positive and finite")]
    BadTolerance(f64),
}

/// Fuses pairwise DSMs (all on one grid) into one.
pub fn fuse(dsms: &[RasterDsm], options: &FusionOptions) -> Result<FusedDsm, FusionError> {
    let first = dsms.first().ok_or(FusionError::NoInput)?;
    if !(options.cluster_tolerance_m.is_finite() && options.cluster_tolerance_m > 0.0) {
        return Err(FusionError::BadTolerance(options.cluster_tolerance_m));
    }
    for (index, d) in dsms.iter().enumerate() {
        if d.grid != first.grid {
            return Err(FusionError::GridMismatch {
                index,
                expected: Box::new(first.grid.clone()),
                found: Box::new(d.grid.clone()),
            });
        }
    }
    let grid = first.grid.clone();
    let n = grid.width * grid.height;
    let mut elevation = vec![f32::NAN; n];
    let mut support = vec![0u16; n];
    let mut observations = vec![0u16; n];
    let mut spread = vec![f32::NAN; n];
    let mut values = Vec::with_capacity(dsms.len());
    for i in 0..n {
        values.clear();
        values.extend(
            dsms.iter()
                .map(|d| d.elevation_m.data[i])
                .filter(|v| v.is_finite()),
        );
        observations[i] = values.len() as u16;
        if let Some(cluster) = best_cluster(&mut values, options.cluster_tolerance_m as f32) {
            if cluster.len() >= options.min_support.max(1) {
                elevation[i] = median_of_sorted(cluster);
                support[i] = cluster.len() as u16;
                spread[i] = 0.5 * (cluster[cluster.len() - 1] - cluster[0]);
            }
        }
    }
    let mut fused = FusedDsm {
        elevation_m: Image::from_vec(grid.width, grid.height, elevation).expect("grid-sized"),
        support: Image::from_vec(grid.width, grid.height, support).expect("grid-sized"),
        observations: Image::from_vec(grid.width, grid.height, observations).expect("grid-sized"),
        spread_m: Image::from_vec(grid.width, grid.height, spread).expect("grid-sized"),
        filled: Image::filled(grid.width, grid.height, false),
        grid,
    };
    if options.max_hole_cells > 0 {
        fill_small_holes(&mut fused, options.max_hole_cells);
    }
    Ok(fused)
}

/// Sorts `values` and returns the largest run whose range is ≤ `tolerance`.
fn best_cluster(values: &mut [f32], tolerance: f32) -> Option<&[f32]> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f32::total_cmp);
    let (mut best_start, mut best_len, mut best_range) = (0, 0, f32::INFINITY);
    let mut start = 0;
    for end in 0..values.len() {
        while values[end] - values[start] > tolerance {
            start += 1;
        }
        let len = end - start + 1;
        let range = values[end] - values[start];
        if len > best_len || (len == best_len && range < best_range) {
            (best_start, best_len, best_range) = (start, len, range);
        }
    }
    Some(&values[best_start..best_start + best_len])
}

fn median_of_sorted(v: &[f32]) -> f32 {
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// Fills 4-connected nodata components of at most `max_cells` cells that do not touch the grid
/// border, with the mean of their rim cells weighted by inverse distance.
fn fill_small_holes(dsm: &mut FusedDsm, max_cells: usize) {
    let (w, h) = (dsm.grid.width, dsm.grid.height);
    let mut seen = vec![false; w * h];
    let mut component = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if seen[start] || dsm.elevation_m.data[start].is_finite() {
            continue;
        }
        component.clear();
        stack.push(start);
        seen[start] = true;
        let mut touches_border = false;
        let mut too_large = false;
        while let Some(i) = stack.pop() {
            component.push(i);
            too_large |= component.len() > max_cells;
            let (c, r) = (i % w, i / w);
            touches_border |= c == 0 || r == 0 || c == w - 1 || r == h - 1;
            for j in neighbours4(c, r, w, h) {
                if !seen[j] && !dsm.elevation_m.data[j].is_finite() {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        if touches_border || too_large {
            continue;
        }
        let rim: Vec<usize> = component
            .iter()
            .flat_map(|&i| neighbours4(i % w, i / w, w, h))
            .filter(|&j| dsm.elevation_m.data[j].is_finite())
            .collect();
        let mut fills = Vec::with_capacity(component.len());
        for &i in &component {
            let (c, r) = ((i % w) as f64, (i / w) as f64);
            let (mut sw, mut swz) = (0.0, 0.0);
            for &j in &rim {
                let (dc, dr) = ((j % w) as f64 - c, (j / w) as f64 - r);
                let wgt = 1.0 / (dc * dc + dr * dr);
                sw += wgt;
                swz += wgt * dsm.elevation_m.data[j] as f64;
            }
            fills.push((i, (swz / sw) as f32));
        }
        for (i, z) in fills {
            dsm.elevation_m.data[i] = z;
            dsm.filled.data[i] = true;
        }
    }
}

fn neighbours4(c: usize, r: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let mut out = [usize::MAX; 4];
    if c > 0 {
        out[0] = r * w + c - 1;
    }
    if c + 1 < w {
        out[1] = r * w + c + 1;
    }
    if r > 0 {
        out[2] = (r - 1) * w + c;
    }
    if r + 1 < h {
        out[3] = (r + 1) * w + c;
    }
    out.into_iter().filter(|&i| i != usize::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rasterize::{rasterize, MapPoint, RasterizeOptions};

    fn grid(width: usize, height: usize) -> GridSpec {
        GridSpec {
            crs: "EPSG:32631".into(),
            origin_x: 0.0,
            origin_y: 100.0,
            pixel_size_m: 1.0,
            width,
            height,
        }
    }

    /// A pairwise DSM built by rasterising one point per cell of `heights` (NaN = no point).
    fn dsm_from(g: &GridSpec, heights: &[f32]) -> RasterDsm {
        let points: Vec<MapPoint> = heights
            .iter()
            .enumerate()
            .filter(|(_, z)| z.is_finite())
            .map(|(i, &z)| {
                let (x, y) = g.cell_center(i % g.width, i / g.width);
                MapPoint {
                    x,
                    y,
                    z: z as f64,
                    weight: 1.0,
                }
            })
            .collect();
        rasterize(&points, g, &RasterizeOptions::default()).unwrap()
    }

    #[test]
    fn the_best_supported_cluster_wins_over_an_outlier() {
        let g = grid(3, 1);
        let a = dsm_from(&g, &[10.0, 5.0, f32::NAN]);
        let b = dsm_from(&g, &[10.4, 5.2, f32::NAN]);
        let c = dsm_from(&g, &[30.0, f32::NAN, 7.0]);
        let fused = fuse(&[a, b, c], &FusionOptions::default()).unwrap();
        assert!((fused.elevation_m.data[0] - 10.2).abs() < 1e-4);
        assert_eq!(fused.support.data[0], 2);
        assert_eq!(fused.observations.data[0], 3);
        assert!((fused.spread_m.data[0] - 0.2).abs() < 1e-4);
        assert!((fused.elevation_m.data[1] - 5.1).abs() < 1e-4);
        assert_eq!(fused.elevation_m.data[2], 7.0);
        assert_eq!(fused.support.data[2], 1);
        let conf = fused.confidence(3);
        assert!(conf.data[0] > conf.data[2]);
    }

    #[test]
    fn min_support_leaves_unsupported_cells_empty() {
        let g = grid(2, 1);
        let a = dsm_from(&g, &[1.0, 1.0]);
        let b = dsm_from(&g, &[1.1, 9.0]);
        let opts = FusionOptions {
            min_support: 2,
            ..Default::default()
        };
        let fused = fuse(&[a, b], &opts).unwrap();
        assert!(fused.elevation_m.data[0].is_finite());
        assert!(fused.elevation_m.data[1].is_nan());
    }

    #[test]
    fn hole_filling_closes_small_holes_only() {
        let g = grid(12, 8);
        let mut heights = vec![100.0f32; 12 * 8];
        heights[2 * 12 + 2] = f32::NAN; // one-cell hole
        for r in 3..7 {
            for c in 5..10 {
                heights[r * 12 + c] = f32::NAN; // 20-cell void
            }
        }
        let a = dsm_from(&g, &heights);
        let off = fuse(std::slice::from_ref(&a), &FusionOptions::default()).unwrap();
        assert!(
            off.elevation_m.data[2 * 12 + 2].is_nan(),
            "filling is off by default"
        );
        let opts = FusionOptions {
            max_hole_cells: 4,
            ..Default::default()
        };
        let on = fuse(&[a], &opts).unwrap();
        assert_eq!(on.elevation_m.data[2 * 12 + 2], 100.0);
        assert!(on.filled.data[2 * 12 + 2]);
        assert!(on.elevation_m.data[4 * 12 + 7].is_nan(), "large void stays");
        assert_eq!(on.confidence(1).data[2 * 12 + 2], 0.0);
    }

    #[test]
    fn mismatched_grids_and_empty_input_are_errors() {
        assert!(matches!(
            fuse(&[], &FusionOptions::default()),
            Err(FusionError::NoInput)
        ));
        let a = dsm_from(&grid(2, 2), &[1.0; 4]);
        let b = dsm_from(&grid(3, 2), &[1.0; 6]);
        let e = fuse(&[a, b], &FusionOptions::default()).unwrap_err();
        assert!(e.to_string().contains("share one grid"), "{e}");
    }
}
