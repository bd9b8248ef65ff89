//! Stage 5½: the pairwise DSMs of a tile aligned in height before fusion.
//!
//! RPCs carry pointing errors of a pixel or so. Rectification's pointing correction removes
//! the parallax they leave across the epipolar lines; the part along the lines cannot be told
//! from a height by one pair and offsets its heights (metres on narrow pairs: the Pléiades
//! triplet's pairs lay 2.4 m above and below the widest one). Unaligned, pairwise DSMs never
//! meet in one cluster of the fusion. With three or more images the offsets are observable:
//! 1. every pair's points are moved as one block along its reference rays onto the first
//!    pair's DSM ([`align_on_anchor`]: what an offset of its disparities does), comparing on
//!    smooth cells where there are enough;
//! 2. all of them are then moved to the pairs' consensus, the mean of their heights weighted by
//!    (base / height)² ([`consensus_offset_m`]): the absolute height stays as uncertain as
//!    the RPCs make it (three views of one pass cannot tell an along-track error growing with
//!    the view's position from a height offset), but is that of every pair, not of one.
//!
//! Facciolo et al. (2017) likewise register pairwise DSMs before their median.

use serde::{Deserialize, Serialize};

use crate::rasterize::{MapPoint, RasterDsm};

/// Points that must fall on the anchor's smooth cells for those alone to be compared, and on
/// its valid cells for an alignment at all.
pub const MIN_ALIGNMENT_POINTS: usize = 1000;

/// How one pair's heights were aligned before fusion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairAlignment {
    /// Whether this pair's DSM was the one the others were aligned on.
    pub anchor: bool,
    /// Height of the pair's points above the pairs' consensus (m), removed from them.
    pub height_offset_m: f64,
    /// Points compared with the anchor's DSM (0 for the anchor itself).
    pub points: usize,
}

/// Largest height step (m) from a cell to its 4 neighbours for the cell to count as smooth.
const SMOOTH_STEP_M: f32 = 0.5;

/// The anchor's height at a cell whose 4 neighbours are valid and within [`SMOOTH_STEP_M`]:
/// open ground, roofs and gentle slopes, not building outlines or crowns, where pairs differ
/// by what each one sees rather than by their offset.
fn smooth_height(anchor: &RasterDsm, col: usize, row: usize) -> Option<f32> {
    let (w, h) = (anchor.grid.width, anchor.grid.height);
    if col == 0 || row == 0 || col + 1 >= w || row + 1 >= h {
        return None;
    }
    let at = |c: usize, r: usize| anchor.elevation_m.data[r * w + c];
    let centre = at(col, row);
    let neighbours = [
        at(col - 1, row),
        at(col + 1, row),
        at(col, row - 1),
        at(col, row + 1),
    ];
    let smooth = centre.is_finite()
        && neighbours
            .iter()
            .all(|v| (v - centre).abs() <= SMOOTH_STEP_M);
    smooth.then_some(centre)
}

/// Median of `point.z − anchor` over the points on the anchor's smooth cells, and how many;
/// over all its valid cells where fewer than [`MIN_ALIGNMENT_POINTS`] are smooth (a tile of
/// forest or roofs only): noisier, but a tile left unaligned beside aligned ones would show
/// its pairs' offsets as a seam.
fn median_height_above(points: &[MapPoint], anchor: &RasterDsm) -> (f64, usize) {
    let grid = &anchor.grid;
    let differences = |smooth_only: bool| -> Vec<f64> {
        points
            .iter()
            .filter_map(|p| {
                let (col, row) = grid.to_cell(p.x, p.y);
                if !(col >= 0.0 && row >= 0.0) {
                    return None;
                }
                let (col, row) = (col as usize, row as usize);
                if col >= grid.width || row >= grid.height {
                    return None;
                }
                let h = if smooth_only {
                    smooth_height(anchor, col, row)?
                } else {
                    anchor.elevation_m.data[row * grid.width + col]
                };
                h.is_finite().then_some(p.z - h as f64)
            })
            .collect()
    };
    let mut d = differences(true);
    if d.len() < MIN_ALIGNMENT_POINTS {
        d = differences(false);
    }
    let n = d.len();
    if n == 0 {
        return (f64::NAN, 0);
    }
    let (_, median, _) = d.select_nth_unstable_by(n / 2, f64::total_cmp);
    (*median, n)
}

/// Moves a pair's points as one block along its reference rays until their median height
/// above the `anchor` DSM is zero; returns that height (m) and the points compared.
/// `ray_per_m` is the horizontal move (grid CRS units) of a point of the reference ray that
/// rises 1 m. Two rounds: on slopes the first move changes the cells the points compare
/// with. `None` (points unmoved) with fewer than [`MIN_ALIGNMENT_POINTS`] points on the
/// anchor's valid cells.
pub fn align_on_anchor(
    points: &mut [MapPoint],
    anchor: &RasterDsm,
    ray_per_m: (f64, f64),
) -> Option<(f64, usize)> {
    let mut total_m = 0.0;
    let mut compared = 0;
    for _ in 0..2 {
        let (offset_m, n) = median_height_above(points, anchor);
        if n < MIN_ALIGNMENT_POINTS {
            // Undo a first round whose second one has too few points left.
            shift_along_ray(points, -total_m, ray_per_m);
            return None;
        }
        shift_along_ray(points, offset_m, ray_per_m);
        total_m += offset_m;
        compared = n;
    }
    Some((total_m, compared))
}

/// Lowers every point by `offset_m` along the ray direction.
fn shift_along_ray(points: &mut [MapPoint], offset_m: f64, ray_per_m: (f64, f64)) {
    for p in points {
        p.z -= offset_m;
        p.x -= offset_m * ray_per_m.0;
        p.y -= offset_m * ray_per_m.1;
    }
}

/// Weight of a pair's heights in the consensus: (base / height)², since the height error
/// that a pointing error causes grows as height / base.
pub fn stereo_weight(convergence_deg: f64) -> f64 {
    let base_to_height = 2.0 * (0.5 * convergence_deg.to_radians()).tan();
    base_to_height * base_to_height
}

/// The weighted mean of `(height above the anchor m, weight)` over the anchor (0) and the pairs
/// aligned on it: where all of them are put, so that the absolute height is that of every pair
/// rather than the anchor's alone.
pub fn consensus_offset_m(offsets: &[(f64, f64)]) -> f64 {
    let total: f64 = offsets.iter().map(|o| o.1).sum();
    if total > 0.0 {
        offsets.iter().map(|o| o.0 * o.1).sum::<f64>() / total
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Image;
    use crate::rasterize::GridSpec;

    fn flat_anchor(height_m: f32) -> RasterDsm {
        let grid = GridSpec {
            crs: "EPSG:32631".into(),
            origin_x: 0.0,
            origin_y: 100.0,
            pixel_size_m: 1.0,
            width: 100,
            height: 100,
        };
        // A plane rising 0.05 m per metre east, with a 10 m step (a wall) at x = 50.
        let data = (0..100 * 100)
            .map(|i| height_m + 0.05 * (i % 100) as f32 + if i % 100 >= 50 { 10.0 } else { 0.0 })
            .collect();
        RasterDsm {
            elevation_m: Image::from_vec(100, 100, data).unwrap(),
            count: Image::filled(100, 100, 1),
            spread_m: Image::filled(100, 100, 0.0),
            grid,
        }
    }

    #[test]
    fn a_pair_offset_along_its_rays_comes_back_onto_the_anchor() {
        let anchor = flat_anchor(20.0);
        let ray_per_m = (0.3, -0.1);
        let truth = |x: f64| 20.0 + 0.05 * x.floor() + if x >= 50.0 { 10.0 } else { 0.0 };
        // The anchor's surface, then moved 2.5 m up along the rays.
        let mut points: Vec<MapPoint> = (0..5000)
            .map(|k| {
                let (x, y) = (
                    2.0 + (k % 96) as f64 + 0.5,
                    2.0 + (k / 96) as f64 % 96.0 + 0.5,
                );
                MapPoint {
                    x: x + 2.5 * ray_per_m.0,
                    y: y + 2.5 * ray_per_m.1,
                    z: truth(x) + 2.5,
                    weight: 1.0,
                }
            })
            .collect();
        let (offset_m, compared) = align_on_anchor(&mut points, &anchor, ray_per_m).unwrap();
        assert!((offset_m - 2.5).abs() < 0.01, "offset {offset_m} m");
        assert!(compared > 4000, "{compared} points on smooth cells");
        for p in &points {
            assert!((p.z - truth(p.x)).abs() < 0.05, "{p:?}");
        }
        // No smooth cell at all (a checkerboard of 2 m steps): all valid cells are compared.
        let mut rough = flat_anchor(20.0);
        for (i, v) in rough.elevation_m.data.iter_mut().enumerate() {
            *v = if (i % 100 + i / 100) % 2 == 0 {
                20.0
            } else {
                22.0
            };
        }
        let mut on_rough: Vec<MapPoint> = (0..5000)
            .map(|k| {
                let (col, row) = (k % 100, k / 100);
                let h = rough.elevation_m.data[row * 100 + col] as f64;
                MapPoint {
                    x: col as f64 + 0.5,
                    y: 100.0 - (row as f64 + 0.5),
                    z: h - 1.5,
                    weight: 1.0,
                }
            })
            .collect();
        let (offset_m, compared) = align_on_anchor(&mut on_rough, &rough, (0.0, 0.0)).unwrap();
        assert!(
            (offset_m + 1.5).abs() < 1e-9 && compared == 5000,
            "{offset_m} m, {compared}"
        );
        // Too few points in common: nothing moves.
        let mut few = points[..10].to_vec();
        let before = few.clone();
        assert!(align_on_anchor(&mut few, &anchor, ray_per_m).is_none());
        assert_eq!(few, before);
    }

    #[test]
    fn the_consensus_weighs_wide_pairs_more() {
        // 12.8° and two 6.5° pairs, as the Pléiades triplet: the wide pair counts 4 times.
        let (wide, narrow) = (stereo_weight(12.8), stereo_weight(6.5));
        assert!((wide / narrow - 3.9).abs() < 0.1, "{}", wide / narrow);
        let level = consensus_offset_m(&[(0.0, wide), (-2.4, narrow), (2.5, narrow)]);
        assert!((level - 0.1 * narrow / (wide + 2.0 * narrow)).abs() < 1e-12);
        assert_eq!(consensus_offset_m(&[]), 0.0);
    }
}
