//! Fitting an RPC to any camera function `(lon°, lat°, h m) → (col, row)` (GDAL pixel
//! convention): crops and pyramid levels of an RPC image, synthetic cameras.
//!
//! Method: a 3-D grid over the ground box, the rational functions linearised as
//! `N(t) − c·(D(t) − 1) = c` with `D(t) = 1 + …` and solved by Tikhonov-regularised linear
//! least squares (Householder QR), reweighted by `1/D` of the previous solution
//! (Tao & Hu 2001) so that the final residuals are the true image-space ones. The best
//! iterate on the training grid is kept; a second grid at the training cells' centres
//! measures the held-out residual.

use serde::{Deserialize, Serialize};

use super::rpc::{terms, Rpc};
use super::{CameraError, GroundBox};

/// Residuals of a fit, in pixels (Euclidean distance between the fitted RPC's and the
/// camera's projections).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub max_residual_px: f64,
    pub rms_residual_px: f64,
    /// Max residual on points between the training grid points.
    pub held_out_max_residual_px: f64,
}

/// Training grid: points per axis (lon, lat, height).
const GRID: [usize; 3] = [21, 21, 9];
/// Ridge weight relative to the squared norm of the design matrix's columns.
const RIDGE: f64 = 1e-14;
const REWEIGHTING_ITERATIONS: usize = 6;

/// Fits an RPC00B to `camera` over `ground` for an image of `width × height` pixels.
pub fn fit_rpc(
    camera: &dyn Fn(f64, f64, f64) -> (f64, f64),
    ground: &GroundBox,
    image_width_px: usize,
    image_height_px: usize,
) -> Result<(Rpc, FitReport), CameraError> {
    ground.validate()?;
    if image_width_px == 0 || image_height_px == 0 {
        return Err(CameraError::Fit(format!(
            "image size {image_width_px}×{image_height_px} px is empty"
        )));
    }
    let (lon0, lat0, h0) = ground.centre();
    let mut rpc = Rpc {
        line_num: [0.0; 20],
        line_den: [0.0; 20],
        samp_num: [0.0; 20],
        samp_den: [0.0; 20],
        samp_off: image_width_px as f64 / 2.0 - 0.5,
        samp_scale: image_width_px as f64 / 2.0,
        line_off: image_height_px as f64 / 2.0 - 0.5,
        line_scale: image_height_px as f64 / 2.0,
        lon_off: lon0,
        lon_scale: 0.5 * (ground.lon_max_deg - ground.lon_min_deg),
        lat_off: lat0,
        lat_scale: 0.5 * (ground.lat_max_deg - ground.lat_min_deg),
        height_off: h0,
        height_scale: 0.5 * (ground.h_max_m - ground.h_min_m),
    };
    let train = sample(camera, ground, GRID, false)?;
    let (samp_num, samp_den) = fit_rational(
        &train,
        |s| (s.col - 0.5 - rpc.samp_off) / rpc.samp_scale,
        &rpc,
        rpc.samp_scale,
    )?;
    let (line_num, line_den) = fit_rational(
        &train,
        |s| (s.row - 0.5 - rpc.line_off) / rpc.line_scale,
        &rpc,
        rpc.line_scale,
    )?;
    rpc.samp_num = samp_num;
    rpc.samp_den = samp_den;
    rpc.line_num = line_num;
    rpc.line_den = line_den;
    rpc.validate()?;

    let (max_residual_px, rms_residual_px) = residuals(&rpc, &train);
    let held_out = sample(camera, ground, GRID.map(|n| n - 1), true)?;
    let (held_out_max_residual_px, _) = residuals(&rpc, &held_out);
    Ok((
        rpc,
        FitReport {
            max_residual_px,
            rms_residual_px,
            held_out_max_residual_px,
        },
    ))
}

struct Sample {
    lon: f64,
    lat: f64,
    h: f64,
    col: f64,
    row: f64,
}

/// Grid points over the box (`midpoints`: at the centres of the cells of an `n + 1` grid).
fn sample(
    camera: &dyn Fn(f64, f64, f64) -> (f64, f64),
    ground: &GroundBox,
    n: [usize; 3],
    midpoints: bool,
) -> Result<Vec<Sample>, CameraError> {
    let axis = |min: f64, max: f64, n: usize| -> Vec<f64> {
        (0..n)
            .map(|i| {
                let t = if midpoints {
                    (i as f64 + 0.5) / n as f64
                } else {
                    i as f64 / (n - 1).max(1) as f64
                };
                min + t * (max - min)
            })
            .collect()
    };
    let lons = axis(ground.lon_min_deg, ground.lon_max_deg, n[0]);
    let lats = axis(ground.lat_min_deg, ground.lat_max_deg, n[1]);
    let hs = axis(ground.h_min_m, ground.h_max_m, n[2]);
    let mut out = Vec::with_capacity(n[0] * n[1] * n[2]);
    for &h in &hs {
        for &lat in &lats {
            for &lon in &lons {
                let (col, row) = camera(lon, lat, h);
                if !(col.is_finite() && row.is_finite()) {
                    return Err(CameraError::Fit(format!(
                        "the camera gives a non-finite pixel ({col}, {row}) for ({lon}, {lat}, {h})"
                    )));
                }
                out.push(Sample {
                    lon,
                    lat,
                    h,
                    col,
                    row,
                });
            }
        }
    }
    Ok(out)
}

/// Fits one rational function `num/den` (den[0] = 1) to normalised targets.
fn fit_rational(
    samples: &[Sample],
    target: impl Fn(&Sample) -> f64,
    rpc: &Rpc,
    pixel_scale: f64,
) -> Result<([f64; 20], [f64; 20]), CameraError> {
    let t: Vec<[f64; 20]> = samples
        .iter()
        .map(|s| {
            let (x, y, z) = rpc.normalise(s.lon, s.lat, s.h);
            terms(x, y, z)
        })
        .collect();
    let c: Vec<f64> = samples.iter().map(&target).collect();
    let mut weights = vec![1.0; samples.len()];
    let mut best: Option<(f64, [f64; 20], [f64; 20])> = None;
    for _ in 0..REWEIGHTING_ITERATIONS {
        let (num, den) = solve_linearised(&t, &c, &weights)?;
        let mut max_err = 0.0f64;
        for (i, ti) in t.iter().enumerate() {
            let d = dot(&den, ti);
            let err = ((dot(&num, ti) / d - c[i]) * pixel_scale).abs();
            max_err = max_err.max(if err.is_finite() { err } else { f64::INFINITY });
            weights[i] = 1.0 / d;
        }
        if best.as_ref().is_none_or(|(e, _, _)| max_err < *e) {
            best = Some((max_err, num, den));
        }
        if max_err < 1e-9 || weights.iter().any(|w| !w.is_finite()) {
            break;
        }
    }
    let (_, num, den) = best.ok_or_else(|| CameraError::Fit("no solution".into()))?;
    Ok((num, den))
}

fn dot(a: &[f64; 20], b: &[f64; 20]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Weighted, regularised least squares for the 39 unknowns (20 numerator, 19 denominator).
fn solve_linearised(
    t: &[[f64; 20]],
    c: &[f64],
    weights: &[f64],
) -> Result<([f64; 20], [f64; 20]), CameraError> {
    const UNKNOWNS: usize = 39;
    let rows = t.len();
    let mut a = vec![0.0; (rows + UNKNOWNS) * UNKNOWNS];
    let mut b = vec![0.0; rows + UNKNOWNS];
    for (i, ti) in t.iter().enumerate() {
        let w = weights[i];
        let row = &mut a[i * UNKNOWNS..(i + 1) * UNKNOWNS];
        for k in 0..20 {
            row[k] = w * ti[k];
        }
        for k in 1..20 {
            row[19 + k] = -w * c[i] * ti[k];
        }
        b[i] = w * c[i];
    }
    // Ridge rows scaled to each column's norm, so the regularisation is unit-free.
    for j in 0..UNKNOWNS {
        let norm2: f64 = (0..rows).map(|i| a[i * UNKNOWNS + j].powi(2)).sum();
        a[(rows + j) * UNKNOWNS + j] = (RIDGE * norm2.max(f64::MIN_POSITIVE)).sqrt();
    }
    let x = least_squares(&mut a, &mut b, rows + UNKNOWNS, UNKNOWNS)
        .ok_or_else(|| CameraError::Fit("singular least-squares system".into()))?;
    let mut num = [0.0; 20];
    let mut den = [0.0; 20];
    num.copy_from_slice(&x[..20]);
    den[0] = 1.0;
    den[1..].copy_from_slice(&x[20..]);
    Ok((num, den))
}

/// Solves min ‖A x − b‖ (A row-major `rows × cols`, rows ≥ cols) by Householder QR; A and b
/// are overwritten. `None` when A is rank deficient.
pub(crate) fn least_squares(
    a: &mut [f64],
    b: &mut [f64],
    rows: usize,
    cols: usize,
) -> Option<Vec<f64>> {
    for k in 0..cols {
        let norm = (k..rows)
            .map(|i| a[i * cols + k].powi(2))
            .sum::<f64>()
            .sqrt();
        if norm == 0.0 || !norm.is_finite() {
            return None;
        }
        let alpha = if a[k * cols + k] > 0.0 { -norm } else { norm };
        // v = column k below the diagonal − alpha e_k
        let mut v: Vec<f64> = (k..rows).map(|i| a[i * cols + k]).collect();
        v[0] -= alpha;
        let vnorm2: f64 = v.iter().map(|x| x * x).sum();
        if vnorm2 == 0.0 {
            continue;
        }
        for j in k..cols {
            let s: f64 = v
                .iter()
                .enumerate()
                .map(|(r, vr)| vr * a[(k + r) * cols + j])
                .sum();
            let f = 2.0 * s / vnorm2;
            for (r, vr) in v.iter().enumerate() {
                a[(k + r) * cols + j] -= f * vr;
            }
        }
        let s: f64 = v.iter().enumerate().map(|(r, vr)| vr * b[k + r]).sum();
        let f = 2.0 * s / vnorm2;
        for (r, vr) in v.iter().enumerate() {
            b[k + r] -= f * vr;
        }
    }
    let mut x = vec![0.0; cols];
    for k in (0..cols).rev() {
        let s: f64 = (k + 1..cols).map(|j| a[k * cols + j] * x[j]).sum();
        let d = a[k * cols + k];
        if d == 0.0 || !d.is_finite() {
            return None;
        }
        x[k] = (b[k] - s) / d;
    }
    Some(x)
}

fn residuals(rpc: &Rpc, samples: &[Sample]) -> (f64, f64) {
    let mut max = 0.0f64;
    let mut sum2 = 0.0;
    for s in samples {
        let (c, r) = rpc.project(s.lon, s.lat, s.h);
        let e = (c - s.col).hypot(r - s.row);
        let e = if e.is_finite() { e } else { f64::INFINITY };
        max = max.max(e);
        sum2 += e * e;
    }
    (max, (sum2 / samples.len().max(1) as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_squares_solves_an_overdetermined_system() {
        // y = 2 + 3 t sampled without noise at t = 0..5
        let rows = 6;
        let mut a: Vec<f64> = (0..rows).flat_map(|t| [1.0, t as f64]).collect();
        let mut b: Vec<f64> = (0..rows).map(|t| 2.0 + 3.0 * t as f64).collect();
        let x = least_squares(&mut a, &mut b, rows, 2).expect("full rank");
        assert!(
            (x[0] - 2.0).abs() < 1e-12 && (x[1] - 3.0).abs() < 1e-12,
            "{x:?}"
        );
    }

    #[test]
    fn fits_an_exact_rational_camera_to_machine_precision() {
        // A rational camera with a genuinely non-constant denominator.
        let camera = |lon: f64, lat: f64, h: f64| {
            let (x, y, z) = (
                (lon - 10.0) / 0.01,
                (lat - 45.0) / 0.01,
                (h - 100.0) / 100.0,
            );
            let d = 1.0 + 0.01 * x - 0.02 * y + 0.005 * z;
            (
                500.0 + (400.0 * x + 20.0 * y + 30.0 * z + 3.0 * x * x) / d,
                500.0 + (-10.0 * x - 410.0 * y + 50.0 * z + 2.0 * x * y) / d,
            )
        };
        let ground = GroundBox {
            lon_min_deg: 9.99,
            lon_max_deg: 10.01,
            lat_min_deg: 44.99,
            lat_max_deg: 45.01,
            h_min_m: 0.0,
            h_max_m: 200.0,
        };
        let (_rpc, report) = fit_rpc(&camera, &ground, 1000, 1000).expect("fit");
        assert!(report.max_residual_px < 1e-6, "{report:?}");
        assert!(report.held_out_max_residual_px < 1e-6, "{report:?}");
    }

    #[test]
    fn fits_affine_and_perspective_cameras() {
        let ground = GroundBox {
            lon_min_deg: 5.30,
            lon_max_deg: 5.35,
            lat_min_deg: 43.20,
            lat_max_deg: 43.25,
            h_min_m: 0.0,
            h_max_m: 500.0,
        };
        // affine: the denominator is constant, the linearised system nearly degenerate
        let affine = |lon: f64, lat: f64, h: f64| {
            (
                1000.0 + 8e4 * (lon - 5.3) + 2e3 * (lat - 43.2) + 0.3 * h,
                1200.0 - 1.1e5 * (lat - 43.2) + 5e2 * (lon - 5.3) - 0.1 * h,
            )
        };
        let (_, report) = fit_rpc(&affine, &ground, 4000, 5500).expect("affine fit");
        assert!(
            report.max_residual_px < 1e-6 && report.held_out_max_residual_px < 1e-6,
            "{report:?}"
        );
        // perspective camera 600 km above the scene, looking 20° off nadir, in ENU metres
        let frame = crate::geodesy::EnuFrame::new(5.325, 43.225, 0.0);
        let centre = [-2.0e5, 0.0, 6.0e5];
        let perspective = |lon: f64, lat: f64, h: f64| {
            let p = frame.geodetic_to_enu(lon, lat, h);
            let d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
            // camera axes: look towards the origin
            let f = 1.2e6; // focal length in pixels (0.5 m GSD at ~630 km)
            let (c, s) = (20f64.to_radians().cos(), 20f64.to_radians().sin());
            let z = d[0] * s - d[2] * c; // depth along the viewing axis
            let x = d[0] * c + d[2] * s;
            (2500.0 + f * x / z, 2500.0 - f * d[1] / z)
        };
        let (_, report) = fit_rpc(&perspective, &ground, 5000, 5000).expect("perspective fit");
        assert!(
            report.max_residual_px < 1e-3 && report.held_out_max_residual_px < 1e-3,
            "{report:?}"
        );
    }

    #[test]
    fn refuses_an_empty_box() {
        let camera = |lon: f64, lat: f64, _h: f64| (lon, lat);
        let ground = GroundBox {
            lon_min_deg: 1.0,
            lon_max_deg: 1.0,
            lat_min_deg: 0.0,
            lat_max_deg: 1.0,
            h_min_m: 0.0,
            h_max_m: 1.0,
        };
        assert!(matches!(
            fit_rpc(&camera, &ground, 10, 10),
            Err(CameraError::BadBox(_))
        ));
    }
}
