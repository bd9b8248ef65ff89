//! Affine camera approximation of an RPC over a 3-D ground box, as the paper does before
//! rectification and for projecting LiDAR ground truth.
//!
//! The model works in a local normalised frame: `x = (lon − lon0)/lon_scale`,
//! `y = (lat − lat0)/lat_scale`, `z = (h − h0)/h_scale` (the box centre and half extents),
//! `col = a·(x, y, z, 1)`, `row = b·(x, y, z, 1)` (GDAL pixel convention).

use serde::{Deserialize, Serialize};

use super::fit::least_squares;
use super::rpc::Rpc;
use super::{CameraError, GroundBox};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AffineCamera {
    pub lon0_deg: f64,
    pub lat0_deg: f64,
    pub h0_m: f64,
    pub lon_scale_deg: f64,
    pub lat_scale_deg: f64,
    pub h_scale_m: f64,
    /// col = col_coeffs · (x, y, z, 1)
    pub col_coeffs: [f64; 4],
    /// row = row_coeffs · (x, y, z, 1)
    pub row_coeffs: [f64; 4],
}

/// Grid used for the approximation: points per axis (lon, lat, height).
const GRID: [usize; 3] = [11, 11, 6];

impl AffineCamera {
    pub fn project(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64) {
        let x = (lon_deg - self.lon0_deg) / self.lon_scale_deg;
        let y = (lat_deg - self.lat0_deg) / self.lat_scale_deg;
        let z = (h_m - self.h0_m) / self.h_scale_m;
        let a = &self.col_coeffs;
        let b = &self.row_coeffs;
        (
            a[0] * x + a[1] * y + a[2] * z + a[3],
            b[0] * x + b[1] * y + b[2] * z + b[3],
        )
    }

    /// The same map as a 2×4 matrix on raw (lon°, lat°, h m, 1).
    pub fn matrix_lon_lat_h(&self) -> [[f64; 4]; 2] {
        let raw = |c: &[f64; 4]| {
            let (p, q, r) = (
                c[0] / self.lon_scale_deg,
                c[1] / self.lat_scale_deg,
                c[2] / self.h_scale_m,
            );
            [
                p,
                q,
                r,
                c[3] - p * self.lon0_deg - q * self.lat0_deg - r * self.h0_m,
            ]
        };
        [raw(&self.col_coeffs), raw(&self.row_coeffs)]
    }
}

/// Least-squares affine approximation of `rpc` over `ground`; returns the camera and its
/// max residual in pixels on the grid, so callers can refuse a box too large for an
/// affine model.
pub fn approximate_affine(
    rpc: &Rpc,
    ground: &GroundBox,
) -> Result<(AffineCamera, f64), CameraError> {
    ground.validate()?;
    let (lon0, lat0, h0) = ground.centre();
    let mut camera = AffineCamera {
        lon0_deg: lon0,
        lat0_deg: lat0,
        h0_m: h0,
        lon_scale_deg: 0.5 * (ground.lon_max_deg - ground.lon_min_deg),
        lat_scale_deg: 0.5 * (ground.lat_max_deg - ground.lat_min_deg),
        h_scale_m: 0.5 * (ground.h_max_m - ground.h_min_m),
        col_coeffs: [0.0; 4],
        row_coeffs: [0.0; 4],
    };
    let mut xyz = Vec::new();
    let mut pixels = Vec::new();
    for k in 0..GRID[2] {
        for j in 0..GRID[1] {
            for i in 0..GRID[0] {
                let t = |i: usize, n: usize| 2.0 * i as f64 / (n - 1) as f64 - 1.0;
                let (x, y, z) = (t(i, GRID[0]), t(j, GRID[1]), t(k, GRID[2]));
                let lon = lon0 + x * camera.lon_scale_deg;
                let lat = lat0 + y * camera.lat_scale_deg;
                let h = h0 + z * camera.h_scale_m;
                pixels.push(rpc.project_checked(lon, lat, h)?);
                xyz.push([x, y, z]);
            }
        }
    }
    let (col_coeffs, row_coeffs, max_residual_px) = fit_affine(&xyz, &pixels)?;
    camera.col_coeffs = col_coeffs;
    camera.row_coeffs = row_coeffs;
    Ok((camera, max_residual_px))
}

/// Least-squares affine map from any 3-D coordinates to pixels:
/// `(col_coeffs, row_coeffs, max residual px)` with `col = col_coeffs · (p, 1)`.
pub fn fit_affine(
    points: &[[f64; 3]],
    pixels: &[(f64, f64)],
) -> Result<([f64; 4], [f64; 4], f64), CameraError> {
    if points.len() != pixels.len() || points.len() < 4 {
        return Err(CameraError::Invalid(format!(
            "affine fit needs at least 4 matching points, got {} points and {} pixels",
            points.len(),
            pixels.len()
        )));
    }
    let design: Vec<f64> = points
        .iter()
        .flat_map(|p| [p[0], p[1], p[2], 1.0])
        .collect();
    let solve = |target: Vec<f64>| -> Result<[f64; 4], CameraError> {
        let mut a = design.clone();
        let mut b = target;
        let x = least_squares(&mut a, &mut b, points.len(), 4).ok_or_else(|| {
            CameraError::Invalid("affine fit: the points do not span three dimensions".into())
        })?;
        Ok([x[0], x[1], x[2], x[3]])
    };
    let col = solve(pixels.iter().map(|p| p.0).collect())?;
    let row = solve(pixels.iter().map(|p| p.1).collect())?;
    let eval = |c: &[f64; 4], p: &[f64; 3]| c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3];
    let max = points
        .iter()
        .zip(pixels)
        .map(|(p, px)| (eval(&col, p) - px.0).hypot(eval(&row, p) - px.1))
        .fold(0.0, f64::max);
    Ok((col, row, max))
}

/// The largest square tile (side in metres, at most `max_side_m`) centred on a ground point
/// over which the affine approximation of `rpc`, with heights `[h + h_below_m, h + h_above_m]`,
/// stays below `max_residual_px`; with the residual reached there. Found by bisection
/// (the residual grows with the tile), to 1 % of the side.
pub fn largest_affine_tile_m(
    rpc: &Rpc,
    (lon_deg, lat_deg, h_m): (f64, f64, f64),
    (h_below_m, h_above_m): (f64, f64),
    max_residual_px: f64,
    max_side_m: f64,
) -> Result<(f64, f64), CameraError> {
    let residual = |side: f64| -> Result<f64, CameraError> {
        let b = GroundBox::around(
            lon_deg,
            lat_deg,
            h_m,
            side / 2.0,
            side / 2.0,
            h_below_m,
            h_above_m,
        );
        approximate_affine(rpc, &b).map(|(_, r)| r)
    };
    let at_max = residual(max_side_m)?;
    if at_max < max_residual_px {
        return Ok((max_side_m, at_max));
    }
    let (mut lo, mut hi) = (0.0, max_side_m);
    let mut lo_residual = 0.0;
    while hi - lo > 0.01 * max_side_m {
        let mid = 0.5 * (lo + hi);
        let r = residual(mid)?;
        if r < max_residual_px {
            lo = mid;
            lo_residual = r;
        } else {
            hi = mid;
        }
    }
    if lo == 0.0 {
        return Err(CameraError::Invalid(format!(
            "no tile of at least {:.1} m keeps the affine residual below {max_residual_px} px \
             for heights [h{h_below_m:+}, h{h_above_m:+}] m",
            0.01 * max_side_m
        )));
    }
    Ok((lo, lo_residual))
}

/// An affine camera in any local frame, e.g. UTM metres or ENU: samples the same grid as
/// [`approximate_affine`] over `ground`, maps each point through `to_local`
/// (lon°, lat°, h m) → (x, y, z) and fits `col = col_coeffs · (x, y, z, 1)`,
/// `row = row_coeffs · (x, y, z, 1)`. Returns `(col_coeffs, row_coeffs, max residual px)`.
pub fn approximate_affine_in_frame(
    rpc: &Rpc,
    ground: &GroundBox,
    to_local: &dyn Fn(f64, f64, f64) -> [f64; 3],
) -> Result<([f64; 4], [f64; 4], f64), CameraError> {
    ground.validate()?;
    let mut local = Vec::new();
    let mut pixels = Vec::new();
    for k in 0..GRID[2] {
        for j in 0..GRID[1] {
            for i in 0..GRID[0] {
                let t = |i: usize, n: usize| i as f64 / (n - 1) as f64;
                let lon =
                    ground.lon_min_deg + t(i, GRID[0]) * (ground.lon_max_deg - ground.lon_min_deg);
                let lat =
                    ground.lat_min_deg + t(j, GRID[1]) * (ground.lat_max_deg - ground.lat_min_deg);
                let h = ground.h_min_m + t(k, GRID[2]) * (ground.h_max_m - ground.h_min_m);
                pixels.push(rpc.project_checked(lon, lat, h)?);
                let p = to_local(lon, lat, h);
                if !p.iter().all(|v| v.is_finite()) {
                    return Err(CameraError::Invalid(format!(
                        "the local frame maps ({lon}, {lat}, {h}) to a non-finite point"
                    )));
                }
                local.push(p);
            }
        }
    }
    // centre the coordinates so that the least squares is well conditioned (UTM values
    // are ~1e6), then move the constant back
    let n = local.len() as f64;
    let mean = [0, 1, 2].map(|a| local.iter().map(|p| p[a]).sum::<f64>() / n);
    let centred: Vec<[f64; 3]> = local
        .iter()
        .map(|p| [p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]])
        .collect();
    let (mut col, mut row, max) = fit_affine(&centred, &pixels)?;
    for c in [&mut col, &mut row] {
        c[3] -= c[0] * mean[0] + c[1] * mean[1] + c[2] * mean[2];
    }
    Ok((col, row, max))
}
