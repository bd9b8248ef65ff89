//! View geometry: the satellite's viewing direction at a ground point (from the image
//! ray's points at two heights), incidence (off-nadir at the ground) and azimuth angles,
//! the convergence angle of two images, image footprints and their overlap with an AOI.

use serde::{Deserialize, Serialize};

use super::rpc::{Rpc, VALIDITY_LIMIT};
use super::CameraError;
use crate::geodesy::{dot3, geodetic_to_ecef, metres_per_degree, norm3, sub, EnuFrame};

/// Height step between the two points of a viewing ray (metres).
const RAY_STEP_M: f64 = 500.0;

/// The viewing geometry at one ground point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewAngles {
    /// Angle between the local vertical and the direction to the satellite (degrees).
    pub incidence_deg: f64,
    /// Satellite elevation above the local horizon, 90° − incidence.
    pub elevation_deg: f64,
    /// Azimuth of the satellite seen from the ground, degrees clockwise from north.
    pub azimuth_deg: f64,
    /// Unit vector ground → satellite in local East-North-Up.
    pub direction_enu: [f64; 3],
}

/// Unit vector (ECEF) from the ground point towards the satellite, from the points of the
/// image ray through the point's pixel at `h` and at a second height.
pub fn view_direction_ecef(
    rpc: &Rpc,
    lon_deg: f64,
    lat_deg: f64,
    h_m: f64,
) -> Result<[f64; 3], CameraError> {
    let (col, row) = rpc.project_checked(lon_deg, lat_deg, h_m)?;
    // Step upwards unless that leaves the RPC's height range; never more than that range's
    // half-width (a synthetic scene's RPC spans ±95 m, a Pléiades one ±500 m or more).
    let ray_step_m = RAY_STEP_M.min(rpc.height_scale.abs()).max(1.0);
    let up_ok = ((h_m + ray_step_m - rpc.height_off) / rpc.height_scale).abs() <= VALIDITY_LIMIT;
    let step = if up_ok { ray_step_m } else { -ray_step_m };
    let (lon2, lat2) = rpc.localize(col, row, h_m + step)?;
    let (lon1, lat1) = rpc.localize(col, row, h_m)?;
    let d = sub(
        geodetic_to_ecef(lon2, lat2, h_m + step),
        geodetic_to_ecef(lon1, lat1, h_m),
    );
    let n = norm3(d) * step.signum();
    Ok(d.map(|v| v / n))
}

pub fn view_angles(
    rpc: &Rpc,
    lon_deg: f64,
    lat_deg: f64,
    h_m: f64,
) -> Result<ViewAngles, CameraError> {
    let d = view_direction_ecef(rpc, lon_deg, lat_deg, h_m)?;
    let enu = EnuFrame::new(lon_deg, lat_deg, h_m).ecef_direction_to_enu(d);
    let incidence_deg = enu[2].clamp(-1.0, 1.0).acos().to_degrees();
    Ok(ViewAngles {
        incidence_deg,
        elevation_deg: 90.0 - incidence_deg,
        azimuth_deg: enu[0].atan2(enu[1]).to_degrees().rem_euclid(360.0),
        direction_enu: enu,
    })
}

/// The angle (degrees) between the viewing directions of two images at a ground point.
pub fn convergence_angle_deg(
    a: &Rpc,
    b: &Rpc,
    lon_deg: f64,
    lat_deg: f64,
    h_m: f64,
) -> Result<f64, CameraError> {
    let da = view_direction_ecef(a, lon_deg, lat_deg, h_m)?;
    let db = view_direction_ecef(b, lon_deg, lat_deg, h_m)?;
    Ok(dot3(da, db).clamp(-1.0, 1.0).acos().to_degrees())
}

/// The ground footprint of a `width × height` image between two heights: the convex hull
/// (counter-clockwise, lon/lat degrees, not closed) of its border localised at both.
pub fn footprint(
    rpc: &Rpc,
    width_px: usize,
    height_px: usize,
    h_min_m: f64,
    h_max_m: f64,
) -> Result<Vec<(f64, f64)>, CameraError> {
    const PER_SIDE: usize = 8;
    let (w, h) = (width_px as f64, height_px as f64);
    let mut border = Vec::with_capacity(4 * PER_SIDE);
    for i in 0..PER_SIDE {
        let t = i as f64 / PER_SIDE as f64;
        border.push((t * w, 0.0));
        border.push((w, t * h));
        border.push((w - t * w, h));
        border.push((0.0, h - t * h));
    }
    let mut points = Vec::with_capacity(2 * border.len());
    for height in [h_min_m, h_max_m] {
        for &(c, r) in &border {
            points.push(rpc.localize(c, r, height)?);
        }
    }
    Ok(convex_hull(points))
}

/// Andrew's monotone chain; counter-clockwise, without repeating the first point.
pub fn convex_hull(mut points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    points.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * points.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Area (m²) of a lon/lat polygon, in a local equirectangular projection at its centroid
/// (accurate for the few-kilometre polygons of satellite scenes).
pub fn polygon_area_m2(ring: &[(f64, f64)]) -> f64 {
    if ring.len() < 3 {
        return 0.0;
    }
    let lat0 = ring.iter().map(|p| p.1).sum::<f64>() / ring.len() as f64;
    let (mx, my) = metres_per_degree(lat0);
    let mut twice = 0.0;
    for i in 0..ring.len() {
        let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
        twice += (a.0 * mx) * (b.1 * my) - (b.0 * mx) * (a.1 * my);
    }
    0.5 * twice.abs()
}

/// How much of an area of interest a footprint covers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Overlap {
    pub intersection_m2: f64,
    pub aoi_m2: f64,
    /// intersection / AOI area, in [0, 1].
    pub fraction_of_aoi: f64,
}

/// Overlap of a convex footprint (as from [`footprint`]) with any simple AOI polygon
/// (lon/lat degrees), by Sutherland–Hodgman clipping of the AOI by the footprint.
pub fn overlap(footprint_ccw: &[(f64, f64)], aoi: &[(f64, f64)]) -> Overlap {
    let mut clipped = aoi.to_vec();
    let n = footprint_ccw.len();
    for i in 0..n {
        if clipped.is_empty() {
            break;
        }
        let (a, b) = (footprint_ccw[i], footprint_ccw[(i + 1) % n]);
        let side = |p: (f64, f64)| (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0);
        let input = std::mem::take(&mut clipped);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            let (sp, sq) = (side(p), side(q));
            if sp >= 0.0 {
                clipped.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                clipped.push((p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1)));
            }
        }
    }
    let intersection_m2 = if n >= 3 {
        polygon_area_m2(&clipped)
    } else {
        0.0
    };
    let aoi_m2 = polygon_area_m2(aoi);
    Overlap {
        intersection_m2,
        aoi_m2,
        fraction_of_aoi: if aoi_m2 > 0.0 {
            (intersection_m2 / aoi_m2).clamp(0.0, 1.0)
        } else {
            0.0
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_square_with_inner_points() {
        let pts = vec![
            (0.0, 0.0),
            (1.0, 0.0),
            (1.0, 1.0),
            (0.0, 1.0),
            (0.5, 0.5),
            (0.2, 0.7),
        ];
        let hull = convex_hull(pts);
        assert_eq!(hull, vec![(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]);
    }

    #[test]
    fn overlap_of_half_covered_square() {
        let fp = vec![(0.0, 0.0), (0.01, 0.0), (0.01, 0.01), (0.0, 0.01)];
        let aoi = vec![(0.005, 0.0), (0.015, 0.0), (0.015, 0.01), (0.005, 0.01)];
        let o = overlap(&fp, &aoi);
        assert!((o.fraction_of_aoi - 0.5).abs() < 1e-9, "{o:?}");
        let far = vec![(1.0, 1.0), (1.01, 1.0), (1.01, 1.01)];
        assert_eq!(overlap(&fp, &far).fraction_of_aoi, 0.0);
    }
}
