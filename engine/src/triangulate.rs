//! Stage 4: disparities back to ground points through the two camera models.
//!
//! Each valid disparity gives a reference pixel and a target pixel in the rectified grid; the
//! inverse rectifying maps take them back to the source images, and the ground point is the
//! (lon, lat, h) minimising the reprojection error in both images (Gauss-Newton on local
//! metric offsets, 4 equations, 3 unknowns). Along a row each solve starts from the previous
//! pixel's solution and reuses its Jacobian, so a point costs a few projections.
//! The intersection error is the remaining reprojection error converted to metres on the
//! ground; points above the threshold are dropped.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ground_camera::{metres_per_degree, GroundCamera};
use crate::matching::DisparityMap;
use crate::rectify::{solve3, RectifyingTransforms};

/// One triangulated ground point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundPoint {
    pub lon_deg: f64,
    pub lat_deg: f64,
    pub h_m: f64,
    /// Intersection error: residual reprojection error expressed on the ground (m).
    pub error_m: f32,
    /// The matcher's confidence for this disparity.
    pub confidence: f32,
    /// `[col, row]` of the reference pixel it was triangulated from: in the rectified grid
    /// for [`triangulate`], the source pixel rounded for [`intersect`].
    pub reference_px: [u32; 2],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TriangulateConfig {
    /// Points whose intersection error exceeds this are dropped (m).
    pub max_error_m: f64,
    /// Gauss-Newton iterations at most per point.
    pub max_iterations: usize,
    /// Stop when the update is below this (m).
    pub tolerance_m: f64,
    /// Height to start the first solve of a row from (m), usually the box's mid height.
    pub start_height_m: f64,
}

impl Default for TriangulateConfig {
    fn default() -> Self {
        Self {
            max_error_m: 1.0,
            max_iterations: 8,
            tolerance_m: 1e-4,
            start_height_m: 0.0,
        }
    }
}

#[derive(Debug, Error)]
pub enum TriangulateError {
    #[error("rectifying transform is singular: cannot map rectified pixels back to the image")]
    SingularTransform,
    #[error("disparity map is {got_w}×{got_h} but the rectified grid is {want_w}×{want_h}")]
    SizeMismatch {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
}

/// Counts of a triangulation run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TriangulationStats {
    pub disparities: usize,
    pub points: usize,
    pub dropped_error: usize,
    pub failed: usize,
}

/// Local linearisation of both cameras: projections and the 4×3 Jacobian with respect to
/// (east m, north m, up m) at a ground point.
struct Linearisation {
    jacobian: [[f64; 3]; 4],
}

struct Solver<'a> {
    cam_ref: &'a dyn GroundCamera,
    cam_tgt: &'a dyn GroundCamera,
    cfg: &'a TriangulateConfig,
}

impl Solver<'_> {
    fn project(&self, p: (f64, f64, f64)) -> [f64; 4] {
        let (c1, r1) = self.cam_ref.project(p.0, p.1, p.2);
        let (c2, r2) = self.cam_tgt.project(p.0, p.1, p.2);
        [c1, r1, c2, r2]
    }

    fn linearise(&self, p: (f64, f64, f64), at: &[f64; 4]) -> Linearisation {
        let (mx, my) = metres_per_degree(p.1);
        let step = 1.0; // m
        let moved = [
            self.project((p.0 + step / mx, p.1, p.2)),
            self.project((p.0, p.1 + step / my, p.2)),
            self.project((p.0, p.1, p.2 + step)),
        ];
        let mut jacobian = [[0.0; 3]; 4];
        for (k, m) in moved.iter().enumerate() {
            for i in 0..4 {
                jacobian[i][k] = (m[i] - at[i]) / step;
            }
        }
        Linearisation { jacobian }
    }

    /// Gauss-Newton from `start`; returns the point, its residual norm (px) and the
    /// linearisation at the solution (for the next pixel).
    fn solve(
        &self,
        observed: [f64; 4],
        start: (f64, f64, f64),
        lin: Option<Linearisation>,
    ) -> Option<((f64, f64, f64), f64, Linearisation)> {
        let mut p = start;
        let mut at = self.project(p);
        let mut lin = match lin {
            Some(l) => l,
            None => self.linearise(p, &at),
        };
        let mut refreshed = false;
        for it in 0..self.cfg.max_iterations {
            let r: [f64; 4] = std::array::from_fn(|i| observed[i] - at[i]);
            let j = &lin.jacobian;
            let mut jtj = [[0.0; 3]; 3];
            let mut jtr = [0.0; 3];
            for i in 0..4 {
                for a in 0..3 {
                    jtr[a] += j[i][a] * r[i];
                    for b in 0..3 {
                        jtj[a][b] += j[i][a] * j[i][b];
                    }
                }
            }
            let delta = solve3(jtj, jtr)?;
            let (mx, my) = metres_per_degree(p.1);
            p = (p.0 + delta[0] / mx, p.1 + delta[1] / my, p.2 + delta[2]);
            at = self.project(p);
            let step = delta.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !step.is_finite() {
                return None;
            }
            if step < self.cfg.tolerance_m {
                break;
            }
            // A borrowed Jacobian that converges slowly is replaced by a fresh one.
            if it >= 2 && !refreshed {
                lin = self.linearise(p, &at);
                refreshed = true;
            }
        }
        let residual = (0..4)
            .map(|i| (observed[i] - at[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        Some((p, residual, lin))
    }
}

/// Ground sample distance of the reference camera at a linearisation (m per pixel).
fn ground_sample_m(lin: &Linearisation) -> f64 {
    let j = &lin.jacobian;
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    1.0 / det.abs().sqrt()
}

/// Intersects one correspondence given in source GDAL pixels of both images.
pub fn intersect(
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    reference_px: (f64, f64),
    target_px: (f64, f64),
    cfg: &TriangulateConfig,
) -> Option<GroundPoint> {
    let solver = Solver {
        cam_ref,
        cam_tgt,
        cfg,
    };
    let (lon, lat) = cam_ref.localize(reference_px.0, reference_px.1, cfg.start_height_m)?;
    let observed = [reference_px.0, reference_px.1, target_px.0, target_px.1];
    let (p, residual_px, lin) = solver.solve(observed, (lon, lat, cfg.start_height_m), None)?;
    Some(GroundPoint {
        lon_deg: p.0,
        lat_deg: p.1,
        h_m: p.2,
        error_m: (residual_px * ground_sample_m(&lin)) as f32,
        confidence: 1.0,
        reference_px: [
            reference_px.0.round().max(0.0) as u32,
            reference_px.1.round().max(0.0) as u32,
        ],
    })
}

/// Triangulates every finite disparity of `disparity` (on the rectified grid of `transforms`).
pub fn triangulate(
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    transforms: &RectifyingTransforms,
    disparity: &DisparityMap,
    cfg: &TriangulateConfig,
) -> Result<(Vec<GroundPoint>, TriangulationStats), TriangulateError> {
    let d = &disparity.disparity_px;
    if d.width != transforms.width || d.height != transforms.height {
        return Err(TriangulateError::SizeMismatch {
            got_w: d.width,
            got_h: d.height,
            want_w: transforms.width,
            want_h: transforms.height,
        });
    }
    let inv_ref = transforms
        .reference
        .inverse()
        .ok_or(TriangulateError::SingularTransform)?;
    let inv_tgt = transforms
        .target
        .inverse()
        .ok_or(TriangulateError::SingularTransform)?;
    let solver = Solver {
        cam_ref,
        cam_tgt,
        cfg,
    };
    let rows: Vec<(Vec<GroundPoint>, TriangulationStats)> = (0..d.height)
        .into_par_iter()
        .map(|y| {
            let mut points = Vec::new();
            let mut stats = TriangulationStats::default();
            let mut previous: Option<((f64, f64, f64), Linearisation)> = None;
            let mut since_fresh = 0usize;
            for x in 0..d.width {
                let disp = *d.get(x, y) as f64;
                if !disp.is_finite() {
                    continue;
                }
                stats.disparities += 1;
                let p1 = inv_ref.apply(x as f64, y as f64);
                let p2 = inv_tgt.apply(x as f64 - disp, y as f64);
                let observed = [p1.0, p1.1, p2.0, p2.1];
                // Restart from a localisation every 64 pixels or after a gap, so that one bad
                // solve cannot drift along the row.
                let (start, lin) = match previous.take() {
                    Some((p, lin)) if since_fresh < 64 => (Some(p), Some(lin)),
                    _ => (None, None),
                };
                let start = match start {
                    Some(p) => Some(p),
                    None => {
                        since_fresh = 0;
                        cam_ref
                            .localize(p1.0, p1.1, cfg.start_height_m)
                            .map(|(lon, lat)| (lon, lat, cfg.start_height_m))
                    }
                };
                let Some(start) = start else {
                    stats.failed += 1;
                    continue;
                };
                since_fresh += 1;
                match solver.solve(observed, start, lin) {
                    Some((p, residual_px, lin)) => {
                        let error_m = residual_px * ground_sample_m(&lin);
                        if error_m <= cfg.max_error_m {
                            points.push(GroundPoint {
                                lon_deg: p.0,
                                lat_deg: p.1,
                                h_m: p.2,
                                error_m: error_m as f32,
                                confidence: *disparity.confidence.get(x, y),
                                reference_px: [x as u32, y as u32],
                            });
                        } else {
                            stats.dropped_error += 1;
                        }
                        previous = Some((p, lin));
                    }
                    None => stats.failed += 1,
                }
            }
            (points, stats)
        })
        .collect();
    let mut all = Vec::with_capacity(rows.iter().map(|r| r.0.len()).sum());
    let mut stats = TriangulationStats::default();
    for (points, s) in rows {
        all.extend(points);
        stats.disparities += s.disparities;
        stats.dropped_error += s.dropped_error;
        stats.failed += s.failed;
    }
    stats.points = all.len();
    Ok((all, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ground_camera::testing::{synthetic_box, synthetic_pair};
    use crate::image::Image;
    use crate::rectify::{predicted_disparity, rectifying_transforms, RectifyConfig};

    #[test]
    fn round_trip_through_rectification_and_disparity_is_within_a_millimetre() {
        let (a, b) = synthetic_pair();
        let gbox = synthetic_box(100.0);
        let t = rectifying_transforms(&a, &b, &gbox, &RectifyConfig::default()).unwrap();
        let cfg = TriangulateConfig {
            start_height_m: 20.0,
            ..Default::default()
        };
        // Ground truth points → both rectified images → back through the inverse maps.
        let mut worst: f64 = 0.0;
        for k in 0..100 {
            let f = |s: f64| (s * 0.754_877_666 * (k as f64 + 1.0)).fract();
            let lon = gbox.lon_min_deg + f(1.0) * (gbox.lon_max_deg - gbox.lon_min_deg);
            let lat = gbox.lat_min_deg + f(1.9) * (gbox.lat_max_deg - gbox.lat_min_deg);
            let h = gbox.h_min_m + f(2.3) * (gbox.h_max_m - gbox.h_min_m);
            let (q1, q2) = predicted_disparity(&a, &b, &t, lon, lat, h);
            // Rectified → source through the inverse maps, then intersection.
            let p1 = t.reference.inverse().unwrap().apply(q1.0, q1.1);
            let p2 = t.target.inverse().unwrap().apply(q2.0, q2.1);
            let g = intersect(&a, &b, p1, p2, &cfg).unwrap();
            let (mx, my) = metres_per_degree(lat);
            let err = ((g.lon_deg - lon) * mx)
                .hypot((g.lat_deg - lat) * my)
                .hypot(g.h_m - h);
            worst = worst.max(err);
            assert!(g.error_m < 1e-4, "intersection error {} m", g.error_m);
        }
        assert!(worst < 1e-3, "worst 3-D error {worst} m");
    }

    #[test]
    fn dense_disparity_of_a_known_surface_triangulates_back_to_it() {
        // Affine cameras: rows are exactly equal after rectification, so a disparity alone
        // (no row information) must bring every point back.
        let (mut a, mut b) = synthetic_pair();
        a.quadratic_px = [0.0; 3];
        b.quadratic_px = [0.0; 3];
        let gbox = synthetic_box(40.0);
        let t = rectifying_transforms(&a, &b, &gbox, &RectifyConfig::default()).unwrap();
        // Surface: h(lon, lat) = 20 + 8 sin(...): for each rectified reference pixel find the
        // surface point on its line of sight, and its exact disparity.
        let surface = |lon: f64, lat: f64| {
            20.0 + 8.0 * ((lon - 55.65) * 2e4).sin() * ((lat + 21.23) * 3e4).cos()
        };
        let inv_ref = t.reference.inverse().unwrap();
        let mut disp = Image::filled(t.width, t.height, f32::NAN);
        let mut truth = Vec::new();
        for y in (0..t.height).step_by(7) {
            for x in (0..t.width).step_by(7) {
                let (c, r) = inv_ref.apply(x as f64, y as f64);
                // Fixed point along the line of sight: h ← surface(localize(c, r, h)).
                let mut h = 20.0;
                let mut ground = None;
                for _ in 0..50 {
                    let Some((lon, lat)) = a.localize(c, r, h) else {
                        break;
                    };
                    let hn = surface(lon, lat);
                    ground = Some((lon, lat, hn));
                    if (hn - h).abs() < 1e-9 {
                        break;
                    }
                    h = hn;
                }
                let Some((lon, lat, h)) = ground else {
                    continue;
                };
                if !gbox.contains(lon, lat, h) {
                    continue;
                }
                let (q1, q2) = predicted_disparity(&a, &b, &t, lon, lat, h);
                disp.data[y * t.width + x] = (q1.0 - q2.0) as f32;
                truth.push((x, y, lon, lat, h));
            }
        }
        assert!(truth.len() > 100);
        let map = DisparityMap {
            confidence: Image::filled(t.width, t.height, 0.9),
            disparity_px: disp,
        };
        let cfg = TriangulateConfig {
            start_height_m: 20.0,
            ..Default::default()
        };
        let (points, stats) = triangulate(&a, &b, &t, &map, &cfg).unwrap();
        assert_eq!(stats.points, truth.len());
        assert_eq!(stats.disparities, truth.len());
        let mut worst: f64 = 0.0;
        for (p, (_, _, lon, lat, h)) in points.iter().zip(&truth) {
            let (mx, my) = metres_per_degree(*lat);
            // f32 disparities (≈1e-5 px quantisation) bound the precision to ~mm.
            let err = ((p.lon_deg - lon) * mx)
                .hypot((p.lat_deg - lat) * my)
                .hypot(p.h_m - h);
            worst = worst.max(err);
            assert_eq!(p.confidence, 0.9);
        }
        assert!(worst < 5e-3, "worst 3-D error {worst} m");
    }

    #[test]
    fn inconsistent_correspondences_are_dropped_by_the_error_threshold() {
        let (a, b) = synthetic_pair();
        let cfg = TriangulateConfig {
            start_height_m: 20.0,
            ..Default::default()
        };
        let (lon, lat, h) = (55.65, -21.23, 15.0);
        let p1 = a.project(lon, lat, h);
        let p2 = b.project(lon, lat, h);
        let good = intersect(&a, &b, p1, p2, &cfg).unwrap();
        assert!(good.error_m < 1e-3);
        // 6 px off the epipolar line: no ground point sees both.
        let bad = intersect(&a, &b, p1, (p2.0, p2.1 + 6.0), &cfg).unwrap();
        assert!(bad.error_m > 1.0, "error {}", bad.error_m);
    }
}
