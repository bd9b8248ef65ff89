//! Stage 2: affine epipolar rectification of a pair over a 3-D ground box (s2p's approach).
//!
//! 1. Virtual matches: a grid over the box at several heights, projected into both cameras.
//! 2. The affine fundamental matrix `a·x₂ + b·y₂ + c·x₁ + d·y₁ + e = 0` fitted to them by total
//!    least squares; two similarities (shared scale √(r/s), opposite vertical offsets) turn the
//!    epipolar lines horizontal with equal rows in both images.
//! 3. The target's x is then re-mapped `x ← α·x + s·y + b` (scale, shear, shift, rows untouched),
//!    fitted so that the box's mid-height plane has zero disparity: the least horizontal
//!    distortion between the two rectified images and the smallest disparity range.
//! 4. Pointing correction: sparse normalised-cross-correlation matches between the rectified
//!    images measure the vertical parallax left by RPC errors; its median is removed.
//!
//! Rectified coordinates put pixel centres at integers (array indices); source coordinates
//! are GDAL's (centre of the top-left pixel at (0.5, 0.5)). Disparity: `d = x_ref − x_tgt`,
//! so `reference(x, y) ≈ target(x − d, y)`.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ground_camera::{GroundBox, GroundCamera};
use crate::image::{GrayImage, Image, Mask};
use crate::matching::{DisparityRange, RectifiedPair};

/// A 2-D affine map `x' = m0·x + m1·y + m2`, `y' = m3·x + m4·y + m5`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Affine2 {
    pub m: [f64; 6],
}

impl Affine2 {
    pub const IDENTITY: Affine2 = Affine2 {
        m: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    };

    pub fn translation(tx: f64, ty: f64) -> Self {
        Self {
            m: [1.0, 0.0, tx, 0.0, 1.0, ty],
        }
    }

    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.m;
        (m[0] * x + m[1] * y + m[2], m[3] * x + m[4] * y + m[5])
    }

    /// `self` after `first`: `p ↦ self(first(p))`.
    pub fn after(&self, first: &Affine2) -> Affine2 {
        let (a, b) = (&self.m, &first.m);
        Affine2 {
            m: [
                a[0] * b[0] + a[1] * b[3],
                a[0] * b[1] + a[1] * b[4],
                a[0] * b[2] + a[1] * b[5] + a[2],
                a[3] * b[0] + a[4] * b[3],
                a[3] * b[1] + a[4] * b[4],
                a[3] * b[2] + a[4] * b[5] + a[5],
            ],
        }
    }

    pub fn determinant(&self) -> f64 {
        self.m[0] * self.m[4] - self.m[1] * self.m[3]
    }

    pub fn inverse(&self) -> Option<Affine2> {
        let det = self.determinant();
        if !det.is_normal() {
            return None;
        }
        let m = &self.m;
        let (i0, i1, i3, i4) = (m[4] / det, -m[1] / det, -m[3] / det, m[0] / det);
        Some(Affine2 {
            m: [
                i0,
                i1,
                -(i0 * m[2] + i1 * m[5]),
                i3,
                i4,
                -(i3 * m[2] + i4 * m[5]),
            ],
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RectifyConfig {
    /// Virtual matches per axis of the box, at each of `height_samples` heights.
    pub grid_points: usize,
    pub height_samples: usize,
    /// Added on both sides of the disparity range computed from the box (pixels).
    pub disparity_margin_px: i32,
    /// Whether to estimate and remove the residual vertical parallax from image content.
    pub pointing_correction: bool,
    /// Vertical search of the sparse matches, ± pixels.
    pub vertical_search_px: i32,
    /// Sparse matches below this normalised cross-correlation are discarded.
    pub min_ncc: f64,
    /// Half size of the correlation patches (pixels).
    pub patch_half_px: usize,
    /// Sparse match candidates per image axis (the most textured pixel of each cell).
    pub sparse_grid: usize,
}

impl Default for RectifyConfig {
    fn default() -> Self {
        Self {
            grid_points: 11,
            height_samples: 5,
            disparity_margin_px: 6,
            pointing_correction: true,
            vertical_search_px: 6,
            min_ncc: 0.8,
            patch_half_px: 7,
            sparse_grid: 24,
        }
    }
}

/// The two rectifying maps (source GDAL pixels → rectified pixels) and the rectified grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RectifyingTransforms {
    pub reference: Affine2,
    pub target: Affine2,
    pub width: usize,
    pub height: usize,
    /// Disparities of the box's heights, with margins.
    pub disparity: DisparityRange,
    /// Largest |row difference| of the virtual matches after rectification (pixels): how far
    /// the cameras are from affine over the box.
    pub epipolar_residual_px: f64,
}

impl RectifyingTransforms {
    /// The maps the two cameras predict, with the pointing correction's shift of the target
    /// (made by [`rectify_with`] so that the images' rows agree) taken back out.
    ///
    /// Triangulating through these attributes the measured vertical parallax to the target's
    /// RPC, as s2p does: a match's two rays then meet on the reference pixel's ray, and the
    /// DSM keeps the reference image's geolocation. Through the corrected maps the rays miss
    /// each other by the parallax, and each point would lie halfway between them, shifted by
    /// half the target's pointing error (0.35 m on the Pléiades pair).
    pub fn without_pointing(&self, pointing: Option<PointingCorrection>) -> RectifyingTransforms {
        let Some(p) = pointing else {
            return *self;
        };
        RectifyingTransforms {
            target: Affine2::translation(0.0, p.vertical_shift_px).after(&self.target),
            ..*self
        }
    }
}

#[derive(Debug, Error)]
pub enum RectifyError {
    #[error("ground box {0:?} is degenerate: need positive extents in lon, lat and height")]
    BadBox(Box<GroundBox>),
    #[error("a camera could not project the ground box (non-finite pixels)")]
    Projection,
    #[error("the two views have no epipolar geometry over the box (same viewpoint, or degenerate cameras)")]
    NoEpipolarGeometry,
    #[error("rectified grid {width}×{height} is too large (limit {limit} pixels a side): use smaller tiles")]
    TooLarge {
        width: usize,
        height: usize,
        limit: usize,
    },
    #[error("source crop is empty: the box does not fall inside the image")]
    EmptySource,
}

/// Largest rectified side accepted (a tile, not a scene).
pub const MAX_RECTIFIED_SIDE_PX: usize = 12_000;

struct VirtualMatch {
    p1: (f64, f64),
    p2: (f64, f64),
    level: usize,
}

fn virtual_matches(
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    gbox: &GroundBox,
    cfg: &RectifyConfig,
) -> Result<Vec<VirtualMatch>, RectifyError> {
    let n = cfg.grid_points.max(3);
    let nh = cfg.height_samples.max(3) | 1; // odd, so the middle level is the mid height
    let mut out = Vec::with_capacity(n * n * nh);
    for k in 0..nh {
        let h = gbox.h_min_m + (gbox.h_max_m - gbox.h_min_m) * k as f64 / (nh - 1) as f64;
        for i in 0..n {
            let lat = gbox.lat_min_deg
                + (gbox.lat_max_deg - gbox.lat_min_deg) * i as f64 / (n - 1) as f64;
            for j in 0..n {
                let lon = gbox.lon_min_deg
                    + (gbox.lon_max_deg - gbox.lon_min_deg) * j as f64 / (n - 1) as f64;
                let p1 = cam_ref.project(lon, lat, h);
                let p2 = cam_tgt.project(lon, lat, h);
                if !(p1.0.is_finite() && p1.1.is_finite() && p2.0.is_finite() && p2.1.is_finite()) {
                    return Err(RectifyError::Projection);
                }
                out.push(VirtualMatch { p1, p2, level: k });
            }
        }
    }
    Ok(out)
}

/// Computes the rectifying transforms of a pair over a ground box.
pub fn rectifying_transforms(
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    gbox: &GroundBox,
    cfg: &RectifyConfig,
) -> Result<RectifyingTransforms, RectifyError> {
    let box_ok = [
        gbox.lon_max_deg - gbox.lon_min_deg,
        gbox.lat_max_deg - gbox.lat_min_deg,
        gbox.h_max_m - gbox.h_min_m,
    ]
    .iter()
    .all(|e| e.is_finite() && *e > 0.0);
    if !box_ok {
        return Err(RectifyError::BadBox(Box::new(*gbox)));
    }
    let matches = virtual_matches(cam_ref, cam_tgt, gbox, cfg)?;
    let (s1, s2) = rectifying_similarities(&matches)?;
    let mid = (cfg.height_samples.max(3) | 1) / 2;
    let shear = horizontal_registration(&matches, &s1, &s2, mid)?;
    let mut h1 = s1;
    let mut h2 = shear.after(&s2);

    // Grid: the reference image's view of the box, widened so that every reference pixel's
    // match (x − d) is inside the target grid too.
    let mut disparities = Vec::with_capacity(matches.len());
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut residual: f64 = 0.0;
    for m in &matches {
        let q1 = h1.apply(m.p1.0, m.p1.1);
        let q2 = h2.apply(m.p2.0, m.p2.1);
        disparities.push(q1.0 - q2.0);
        residual = residual.max((q1.1 - q2.1).abs());
        xmin = xmin.min(q1.0);
        xmax = xmax.max(q1.0);
        ymin = ymin.min(q1.1);
        ymax = ymax.max(q1.1);
    }
    let dmin = disparities.iter().copied().fold(f64::MAX, f64::min);
    let dmax = disparities.iter().copied().fold(f64::MIN, f64::max);
    let range = DisparityRange {
        min_px: dmin.floor() as i32 - cfg.disparity_margin_px,
        max_px: dmax.ceil() as i32 + cfg.disparity_margin_px,
    };
    let pad = range.min_px.unsigned_abs().max(range.max_px.unsigned_abs()) as f64 + 2.0;
    let x0 = (xmin - pad).floor();
    let y0 = (ymin - 2.0).floor();
    let width = ((xmax + pad).ceil() - x0) as usize + 1;
    let height = ((ymax + 2.0).ceil() - y0) as usize + 1;
    if width > MAX_RECTIFIED_SIDE_PX || height > MAX_RECTIFIED_SIDE_PX {
        return Err(RectifyError::TooLarge {
            width,
            height,
            limit: MAX_RECTIFIED_SIDE_PX,
        });
    }
    let shift = Affine2::translation(-x0, -y0);
    h1 = shift.after(&h1);
    h2 = shift.after(&h2);
    Ok(RectifyingTransforms {
        reference: h1,
        target: h2,
        width,
        height,
        disparity: range,
        epipolar_residual_px: residual,
    })
}

/// s2p's `rectifying_similarities_from_affine_fundamental_matrix`.
fn rectifying_similarities(matches: &[VirtualMatch]) -> Result<(Affine2, Affine2), RectifyError> {
    // Total least squares: the normal of the centred 4-D points (x1, y1, x2, y2).
    let n = matches.len() as f64;
    let mut mean = [0.0; 4];
    for m in matches {
        let v = [m.p1.0, m.p1.1, m.p2.0, m.p2.1];
        for k in 0..4 {
            mean[k] += v[k] / n;
        }
    }
    let mut cov = [[0.0; 4]; 4];
    for m in matches {
        let v = [
            m.p1.0 - mean[0],
            m.p1.1 - mean[1],
            m.p2.0 - mean[2],
            m.p2.1 - mean[3],
        ];
        for i in 0..4 {
            for j in 0..4 {
                cov[i][j] += v[i] * v[j];
            }
        }
    }
    let normal = smallest_eigenvector(cov);
    let (c, d, a, b) = (normal[0], normal[1], normal[2], normal[3]);
    let e = -(c * mean[0] + d * mean[1] + a * mean[2] + b * mean[3]);
    let r = c.hypot(d);
    let s = a.hypot(b);
    if !(r > 1e-12 && s > 1e-12) {
        return Err(RectifyError::NoEpipolarGeometry);
    }
    let z = (r / s).sqrt();
    let t = 0.5 * e / (r * s).sqrt();
    let s1 = Affine2 {
        m: [z * d / r, -z * c / r, 0.0, z * c / r, z * d / r, t],
    };
    let s2 = Affine2 {
        m: [-b / s / z, a / s / z, 0.0, -a / s / z, -b / s / z, -t],
    };
    Ok((s1, s2))
}

/// Fits `x1' = α·x2' + s·y2' + b` on the mid-height virtual matches.
fn horizontal_registration(
    matches: &[VirtualMatch],
    s1: &Affine2,
    s2: &Affine2,
    mid_level: usize,
) -> Result<Affine2, RectifyError> {
    // (x1', x2', y2') of each mid-height match.
    let samples: Vec<[f64; 3]> = matches
        .iter()
        .filter(|m| m.level == mid_level)
        .map(|m| {
            let q1 = s1.apply(m.p1.0, m.p1.1);
            let q2 = s2.apply(m.p2.0, m.p2.1);
            [q1.0, q2.0, q2.1]
        })
        .collect();
    // Centred: a small tile thousands of pixels from the image origin would otherwise make
    // the normal equations look singular (their determinant ~1e-14 of their scale³).
    let n = samples.len().max(1) as f64;
    let [mx1, mx2, my2] = [0, 1, 2].map(|k| samples.iter().map(|s| s[k]).sum::<f64>() / n);
    let mut ata = [[0.0; 3]; 3];
    let mut atb = [0.0; 3];
    for [x1, x2, y2] in &samples {
        let row = [x2 - mx2, y2 - my2, 1.0];
        for i in 0..3 {
            for j in 0..3 {
                ata[i][j] += row[i] * row[j];
            }
            atb[i] += row[i] * (x1 - mx1);
        }
    }
    let [alpha, shear, offset] = solve3(ata, atb).ok_or(RectifyError::NoEpipolarGeometry)?;
    if alpha.is_nan() || alpha.abs() <= 1e-6 {
        return Err(RectifyError::NoEpipolarGeometry);
    }
    let shift = mx1 + offset - alpha * mx2 - shear * my2;
    Ok(Affine2 {
        m: [alpha, shear, shift, 0.0, 1.0, 0.0],
    })
}

/// Solves a 3×3 linear system (Cramer); `None` when singular.
pub(crate) fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(&a);
    let scale = a.iter().flatten().fold(0.0f64, |acc, v| acc.max(v.abs()));
    if det.is_nan() || det.abs() <= 1e-14 * scale.powi(3) {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = a;
        for i in 0..3 {
            m[i][k] = b[i];
        }
        *xk = det3(&m) / det;
    }
    Some(x)
}

/// The unit eigenvector of the smallest eigenvalue of a symmetric 4×4 matrix (Jacobi).
fn smallest_eigenvector(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..4 {
            for q in (p + 1)..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                for k in 0..4 {
                    a[p][k] = c * rp[k] - s * rq[k];
                    a[q][k] = s * rp[k] + c * rq[k];
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let k = (0..4)
        .min_by(|&i, &j| a[i][i].total_cmp(&a[j][j]))
        .unwrap_or(0);
    [v[0][k], v[1][k], v[2][k], v[3][k]]
}

/// A crop of a source image: `pixels` holds the window starting at array pixel
/// `(col0_px, row0_px)` of an image of `full_width × full_height`.
#[derive(Debug, Clone)]
pub struct SourceImage {
    pub pixels: GrayImage,
    pub col0_px: usize,
    pub row0_px: usize,
    pub full_width: usize,
    pub full_height: usize,
}

impl SourceImage {
    pub fn whole(pixels: GrayImage) -> Self {
        let (full_width, full_height) = (pixels.width, pixels.height);
        Self {
            pixels,
            col0_px: 0,
            row0_px: 0,
            full_width,
            full_height,
        }
    }
}

/// The array window `(col0, row0, width, height)` of a `image_w × image_h` image that the
/// rectified grid maps into (with a bicubic border), clipped to the image; `None` if empty.
pub fn source_window(
    to_rect: &Affine2,
    width: usize,
    height: usize,
    image_w: usize,
    image_h: usize,
) -> Option<(usize, usize, usize, usize)> {
    let inv = to_rect.inverse()?;
    let corners = [
        (0.0, 0.0),
        (width as f64, 0.0),
        (0.0, height as f64),
        (width as f64, height as f64),
    ];
    let (mut cmin, mut cmax, mut rmin, mut rmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in corners {
        let (c, r) = inv.apply(x, y);
        cmin = cmin.min(c);
        cmax = cmax.max(c);
        rmin = rmin.min(r);
        rmax = rmax.max(r);
    }
    let c0 = (cmin - 3.0).floor().max(0.0) as usize;
    let r0 = (rmin - 3.0).floor().max(0.0) as usize;
    let c1 = ((cmax + 3.0).ceil().max(0.0) as usize).min(image_w);
    let r1 = ((rmax + 3.0).ceil().max(0.0) as usize).min(image_h);
    (c1 > c0 && r1 > r0).then_some((c0, r0, c1 - c0, r1 - r0))
}

/// Keys' cubic convolution kernel (a = −0.5) weights for fractional offset `t` in [0, 1).
#[inline]
fn cubic_weights(t: f32) -> [f32; 4] {
    let a = -0.5f32;
    let w = |x: f32| {
        let x = x.abs();
        if x <= 1.0 {
            ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
        } else if x < 2.0 {
            ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
        } else {
            0.0
        }
    };
    [w(1.0 + t), w(t), w(1.0 - t), w(2.0 - t)]
}

/// Resamples `src` onto the rectified grid with bicubic interpolation. The mask is false
/// where the source point falls outside the source image.
pub fn resample(
    src: &SourceImage,
    to_rect: &Affine2,
    width: usize,
    height: usize,
) -> (GrayImage, Mask) {
    let mut out = GrayImage::filled(width, height, 0.0);
    let mut mask = Mask::filled(width, height, false);
    let Some(inv) = to_rect.inverse() else {
        return (out, mask);
    };
    let img = &src.pixels;
    let (w, h) = (img.width as i64, img.height as i64);
    let (fw, fh) = (src.full_width as f64, src.full_height as f64);
    out.data
        .par_chunks_mut(width.max(1))
        .zip(mask.data.par_chunks_mut(width.max(1)))
        .enumerate()
        .for_each(|(y, (row_out, row_mask))| {
            for x in 0..width {
                let (c, r) = inv.apply(x as f64, y as f64);
                // GDAL pixel coordinates: inside the image is [0, W) × [0, H).
                if !(c >= 0.0 && r >= 0.0 && c < fw && r < fh) {
                    continue;
                }
                let u = c - 0.5 - src.col0_px as f64;
                let v = r - 0.5 - src.row0_px as f64;
                let (iu, iv) = (u.floor() as i64, v.floor() as i64);
                if iu < -1 || iv < -1 || iu > w - 1 || iv > h - 1 {
                    continue;
                }
                let wx = cubic_weights((u - iu as f64) as f32);
                let wy = cubic_weights((v - iv as f64) as f32);
                let mut acc = 0.0f32;
                for (j, wyj) in wy.iter().enumerate() {
                    let yy = (iv - 1 + j as i64).clamp(0, h - 1) as usize;
                    let line = img.row(yy);
                    let mut acc_row = 0.0f32;
                    for (i, wxi) in wx.iter().enumerate() {
                        let xx = (iu - 1 + i as i64).clamp(0, w - 1) as usize;
                        acc_row += wxi * line[xx];
                    }
                    acc += wyj * acc_row;
                }
                row_out[x] = acc;
                row_mask[x] = true;
            }
        });
    (out, mask)
}

/// A sparse correspondence between the rectified images.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SparseMatch {
    pub x_ref: f64,
    pub y_ref: f64,
    pub x_tgt: f64,
    pub y_tgt: f64,
    pub ncc: f64,
}

impl SparseMatch {
    pub fn disparity_px(&self) -> f64 {
        self.x_ref - self.x_tgt
    }
}

/// Integral images of values and squares, for patch means and variances in O(1).
struct Integral {
    w: usize,
    sum: Vec<f64>,
    sum2: Vec<f64>,
}

impl Integral {
    fn new(img: &GrayImage) -> Self {
        let w = img.width + 1;
        let mut sum = vec![0.0; w * (img.height + 1)];
        let mut sum2 = vec![0.0; w * (img.height + 1)];
        for y in 0..img.height {
            let (mut rs, mut rs2) = (0.0, 0.0);
            for x in 0..img.width {
                let v = img.data[y * img.width + x] as f64;
                rs += v;
                rs2 += v * v;
                sum[(y + 1) * w + x + 1] = sum[y * w + x + 1] + rs;
                sum2[(y + 1) * w + x + 1] = sum2[y * w + x + 1] + rs2;
            }
        }
        Self { w, sum, sum2 }
    }

    /// Sum and sum of squares over [x0, x1) × [y0, y1).
    fn rect(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> (f64, f64) {
        let g = |t: &Vec<f64>| {
            t[y1 * self.w + x1] - t[y0 * self.w + x1] - t[y1 * self.w + x0] + t[y0 * self.w + x0]
        };
        (g(&self.sum), g(&self.sum2))
    }
}

/// Mean of each `f`×`f` block of `img`.
pub(crate) fn box_downsample(img: &GrayImage, f: usize) -> GrayImage {
    let (w, h) = (img.width / f, img.height / f);
    let mut out = GrayImage::filled(w.max(1), h.max(1), 0.0);
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for yy in 0..f {
                for xx in 0..f {
                    s += img.get(x * f + xx, y * f + yy);
                }
            }
            out.data[y * w + x] = s / (f * f) as f32;
        }
    }
    out
}

/// Best NCC of the reference patch at (x, y) over target positions `x + dx, y + dy` for
/// `dx in dx_range`, `dy in dy_range`; returns (dx, dy, ncc) at the integer optimum plus a
/// parabolic sub-pixel refinement.
#[allow(clippy::too_many_arguments)]
fn ncc_search(
    reference: &GrayImage,
    target: &GrayImage,
    target_integral: &Integral,
    x: usize,
    y: usize,
    half: usize,
    dx_range: (i64, i64),
    dy_range: (i64, i64),
) -> Option<(f64, f64, f64)> {
    let n = (2 * half + 1) as f64;
    let n2 = n * n;
    let mut patch = Vec::with_capacity((2 * half + 1) * (2 * half + 1));
    for yy in (y - half)..=(y + half) {
        patch.extend_from_slice(&reference.row(yy)[(x - half)..=(x + half)]);
    }
    let mean = patch.iter().map(|&v| v as f64).sum::<f64>() / n2;
    let var = patch
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>();
    if var < 1e-9 {
        return None;
    }
    let patch: Vec<f32> = patch.iter().map(|&v| v - mean as f32).collect();
    let (tw, th) = (target.width as i64, target.height as i64);
    let ncols = (dx_range.1 - dx_range.0 + 1) as usize;
    let nrows = (dy_range.1 - dy_range.0 + 1) as usize;
    let mut scores = vec![f64::NEG_INFINITY; ncols * nrows];
    for (iy, dy) in (dy_range.0..=dy_range.1).enumerate() {
        let ty = y as i64 + dy;
        if ty - (half as i64) < 0 || ty + half as i64 >= th {
            continue;
        }
        for (ix, dx) in (dx_range.0..=dx_range.1).enumerate() {
            let tx = x as i64 + dx;
            if tx - (half as i64) < 0 || tx + half as i64 >= tw {
                continue;
            }
            let (tx0, ty0) = ((tx - half as i64) as usize, (ty - half as i64) as usize);
            let (s, s2) = target_integral.rect(tx0, ty0, tx0 + 2 * half + 1, ty0 + 2 * half + 1);
            let tvar = s2 - s * s / n2;
            if tvar < 1e-9 {
                continue;
            }
            let mut dot = 0.0f32;
            let side = 2 * half + 1;
            for k in 0..side {
                let trow = &target.row(ty0 + k)[tx0..tx0 + side];
                let prow = &patch[k * side..(k + 1) * side];
                dot += prow.iter().zip(trow).map(|(a, b)| a * b).sum::<f32>();
            }
            scores[iy * ncols + ix] = dot as f64 / (var * tvar).sqrt();
        }
    }
    let (best, &score) = scores
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    if !score.is_finite() {
        return None;
    }
    let (bx, by) = (best % ncols, best / ncols);
    // Distinctiveness: a repetitive pattern with a second, almost as good, peak is ambiguous.
    let second = scores
        .iter()
        .enumerate()
        .filter(|(i, _)| (i % ncols).abs_diff(bx) > 3 || (i / ncols).abs_diff(by) > 3)
        .map(|(_, &v)| v)
        .fold(f64::NEG_INFINITY, f64::max);
    if second > score - 0.02 {
        return None;
    }
    let refine = |lo: f64, mid: f64, hi: f64| {
        let den = lo - 2.0 * mid + hi;
        if lo.is_finite() && hi.is_finite() && den < 0.0 {
            (0.5 * (lo - hi) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    let at = |ix: usize, iy: usize| scores[iy * ncols + ix];
    let sx = if bx > 0 && bx + 1 < ncols {
        refine(at(bx - 1, by), score, at(bx + 1, by))
    } else {
        0.0
    };
    let sy = if by > 0 && by + 1 < nrows {
        refine(at(bx, by - 1), score, at(bx, by + 1))
    } else {
        0.0
    };
    Some((
        (dx_range.0 + bx as i64) as f64 + sx,
        (dy_range.0 + by as i64) as f64 + sy,
        score,
    ))
}

/// Sparse NCC matches between the rectified images: the most textured pixel of each cell of a
/// `sparse_grid × sparse_grid` grid, searched over disparities `range` and rows ± the vertical
/// search. Wide ranges are searched coarse-to-fine (box-filtered by up to 8, then refined).
pub fn sparse_matches(
    pair: &RectifiedPair,
    range: DisparityRange,
    cfg: &RectifyConfig,
) -> Vec<SparseMatch> {
    let (reference, target) = (&pair.reference, &pair.target);
    let (w, h) = (reference.width, reference.height);
    let half = cfg.patch_half_px.max(2);
    if w < 4 * half || h < 4 * half {
        return Vec::new();
    }
    let factor = ((range.levels() as f64 / 48.0).ceil() as usize).clamp(1, 8);
    let coarse = (factor > 1).then(|| {
        let r = box_downsample(reference, factor);
        let t = box_downsample(target, factor);
        let ti = Integral::new(&t);
        (r, t, ti)
    });
    let target_integral = Integral::new(target);
    let candidates = textured_candidates(pair, half, cfg.sparse_grid.max(2));
    candidates
        .par_iter()
        .filter_map(|&(x, y)| {
            let (dx_range, dy_range) = match &coarse {
                Some((r, t, ti)) => {
                    let (cx, cy) = (x / factor, y / factor);
                    let ch = (half / factor).max(3);
                    if cx < ch || cy < ch || cx + ch >= r.width || cy + ch >= r.height {
                        return None;
                    }
                    let lo = (-(range.max_px as f64) / factor as f64).floor() as i64 - 1;
                    let hi = (-(range.min_px as f64) / factor as f64).ceil() as i64 + 1;
                    let vs = (cfg.vertical_search_px as f64 / factor as f64).ceil() as i64 + 1;
                    let (dx, dy, _) = ncc_search(r, t, ti, cx, cy, ch, (lo, hi), (-vs, vs))?;
                    let (fx, fy) = (
                        (dx * factor as f64).round() as i64,
                        (dy * factor as f64).round() as i64,
                    );
                    let m = factor as i64 + 1;
                    ((fx - m, fx + m), (fy - m, fy + m))
                }
                None => (
                    (-(range.max_px as i64), -(range.min_px as i64)),
                    (
                        -(cfg.vertical_search_px as i64),
                        cfg.vertical_search_px as i64,
                    ),
                ),
            };
            let (dx, dy, ncc) = ncc_search(
                reference,
                target,
                &target_integral,
                x,
                y,
                half,
                dx_range,
                dy_range,
            )?;
            let interior = dx > dx_range.0 as f64 && dx < dx_range.1 as f64;
            (ncc >= cfg.min_ncc && interior).then_some(SparseMatch {
                x_ref: x as f64,
                y_ref: y as f64,
                x_tgt: x as f64 + dx,
                y_tgt: y as f64 + dy,
                ncc,
            })
        })
        .collect()
}

/// The most textured (largest gradient energy) valid pixel of each grid cell.
fn textured_candidates(pair: &RectifiedPair, half: usize, grid: usize) -> Vec<(usize, usize)> {
    let (reference, mask) = (&pair.reference, &pair.reference_mask);
    let (w, h) = (reference.width, reference.height);
    let margin = half + 1;
    let (cw, ch) = ((w - 2 * margin) / grid, (h - 2 * margin) / grid);
    if cw == 0 || ch == 0 {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(grid * grid);
    for gy in 0..grid {
        for gx in 0..grid {
            let mut best: Option<(f32, usize, usize)> = None;
            for y in (margin + gy * ch..margin + (gy + 1) * ch).step_by(2) {
                for x in (margin + gx * cw..margin + (gx + 1) * cw).step_by(2) {
                    if !(mask.get(x, y)
                        & mask.get(x - half, y - half)
                        & mask.get(x + half, y + half))
                    {
                        continue;
                    }
                    let gxv = reference.get(x + 1, y) - reference.get(x - 1, y);
                    let gyv = reference.get(x, y + 1) - reference.get(x, y - 1);
                    let e = gxv * gxv + gyv * gyv;
                    if best.is_none_or(|b| e > b.0) {
                        best = Some((e, x, y));
                    }
                }
            }
            if let Some((e, x, y)) = best {
                if e > 0.0 {
                    out.push((x, y));
                }
            }
        }
    }
    out
}

/// The vertical parallax measured by the sparse matches.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointingCorrection {
    /// Median of `y_tgt − y_ref` (pixels), removed from the target.
    pub vertical_shift_px: f64,
    /// Median absolute deviation of the vertical offsets around it (pixels).
    pub mad_px: f64,
    pub matches: usize,
}

/// Minimum number of sparse matches for a pointing correction to be trusted.
pub const MIN_POINTING_MATCHES: usize = 10;

/// Median vertical offset of the matches; `None` with fewer than [`MIN_POINTING_MATCHES`].
pub fn pointing_correction(matches: &[SparseMatch]) -> Option<PointingCorrection> {
    if matches.len() < MIN_POINTING_MATCHES {
        return None;
    }
    let mut dy: Vec<f64> = matches.iter().map(|m| m.y_tgt - m.y_ref).collect();
    let med = median(&mut dy);
    let mut dev: Vec<f64> = dy.iter().map(|v| (v - med).abs()).collect();
    let mad = median(&mut dev);
    // Refine on the inliers (within 3 MAD, at least 0.5 px).
    let tol = (3.0 * mad).max(0.5);
    let mut inliers: Vec<f64> = dy
        .iter()
        .copied()
        .filter(|v| (v - med).abs() <= tol)
        .collect();
    let refined = median(&mut inliers);
    Some(PointingCorrection {
        vertical_shift_px: refined,
        mad_px: mad,
        matches: matches.len(),
    })
}

pub(crate) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// A rectified pair with everything triangulation and reporting need.
#[derive(Debug, Clone)]
pub struct Rectified {
    pub pair: RectifiedPair,
    /// Final maps (pointing correction included) from source GDAL pixels to rectified pixels:
    /// the images were resampled with these. Triangulate through
    /// [`RectifyingTransforms::without_pointing`].
    pub transforms: RectifyingTransforms,
    pub pointing: Option<PointingCorrection>,
    pub sparse: Vec<SparseMatch>,
}

/// Rectifies `reference`/`target` crops over `gbox`: transforms, bicubic resampling, masks,
/// sparse matches and (if configured) the pointing correction.
pub fn rectify(
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    reference: &SourceImage,
    target: &SourceImage,
    gbox: &GroundBox,
    cfg: &RectifyConfig,
) -> Result<Rectified, RectifyError> {
    let mut transforms = rectifying_transforms(cam_ref, cam_tgt, gbox, cfg)?;
    rectify_with(reference, target, &mut transforms, cfg).map(|(pair, pointing, sparse)| {
        Rectified {
            pair,
            transforms,
            pointing,
            sparse,
        }
    })
}

type RectifiedParts = (RectifiedPair, Option<PointingCorrection>, Vec<SparseMatch>);

/// Resamples with given transforms; updates `transforms.target` with the pointing correction.
pub fn rectify_with(
    reference: &SourceImage,
    target: &SourceImage,
    transforms: &mut RectifyingTransforms,
    cfg: &RectifyConfig,
) -> Result<RectifiedParts, RectifyError> {
    let (w, h) = (transforms.width, transforms.height);
    let (ref_img, ref_mask) = resample(reference, &transforms.reference, w, h);
    if !ref_mask.data.iter().any(|&v| v) {
        return Err(RectifyError::EmptySource);
    }
    let (tgt_img, tgt_mask) = resample(target, &transforms.target, w, h);
    let mut pair = RectifiedPair {
        reference: ref_img,
        target: tgt_img,
        reference_mask: ref_mask,
        target_mask: tgt_mask,
    };
    let mut sparse = sparse_matches(&pair, transforms.disparity, cfg);
    let mut pointing = None;
    if cfg.pointing_correction {
        pointing = pointing_correction(&sparse);
        if let Some(p) = pointing {
            transforms.target =
                Affine2::translation(0.0, -p.vertical_shift_px).after(&transforms.target);
            let (tgt_img, tgt_mask) = resample(target, &transforms.target, w, h);
            pair.target = tgt_img;
            pair.target_mask = tgt_mask;
            for m in &mut sparse {
                m.y_tgt -= p.vertical_shift_px;
            }
        }
    }
    Ok((pair, pointing, sparse))
}

/// Disparities in `transforms`' rectified grid of ground points at heights, used to check a
/// rectification and to predict the range of a height interval.
pub fn predicted_disparity(
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    transforms: &RectifyingTransforms,
    lon_deg: f64,
    lat_deg: f64,
    h_m: f64,
) -> ((f64, f64), (f64, f64)) {
    let p1 = cam_ref.project(lon_deg, lat_deg, h_m);
    let p2 = cam_tgt.project(lon_deg, lat_deg, h_m);
    (
        transforms.reference.apply(p1.0, p1.1),
        transforms.target.apply(p2.0, p2.1),
    )
}

/// A rectified image of `img` values, useful for debugging: the mask as 0/1.
pub fn mask_to_image(mask: &Mask) -> Image<f32> {
    Image {
        width: mask.width,
        height: mask.height,
        data: mask.data.iter().map(|&v| v as u8 as f32).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ground_camera::testing::{synthetic_box, synthetic_pair};

    /// The k-th of a low-discrepancy sequence of points inside the box (independent of the
    /// virtual-match grid).
    fn point_in_box(gbox: &GroundBox, k: usize) -> (f64, f64, f64) {
        let f = |s: f64| (s * 0.618_033_988_7 * (k as f64 + 1.0)).fract();
        (
            gbox.lon_min_deg + f(1.0) * (gbox.lon_max_deg - gbox.lon_min_deg),
            gbox.lat_min_deg + f(1.3) * (gbox.lat_max_deg - gbox.lat_min_deg),
            gbox.h_min_m + f(1.7) * (gbox.h_max_m - gbox.h_min_m),
        )
    }

    #[test]
    fn affine_inverse_and_composition() {
        let a = Affine2 {
            m: [1.2, 0.3, -5.0, -0.2, 0.9, 7.0],
        };
        let inv = a.inverse().unwrap();
        let id = inv.after(&a);
        for (x, y) in [(0.0, 0.0), (10.0, -3.0), (123.4, 56.7)] {
            let (u, v) = id.apply(x, y);
            assert!((u - x).abs() < 1e-9 && (v - y).abs() < 1e-9);
        }
    }

    #[test]
    fn synthetic_pair_rectifies_to_equal_rows() {
        let (a, b) = synthetic_pair();
        let gbox = synthetic_box(150.0);
        let t = rectifying_transforms(&a, &b, &gbox, &RectifyConfig::default()).unwrap();
        // Independent points (not the virtual-match grid) inside the box.
        let mut worst: f64 = 0.0;
        let mut disparities = Vec::new();
        for k in 0..200 {
            let (lon, lat, hgt) = point_in_box(&gbox, k);
            let (q1, q2) = predicted_disparity(&a, &b, &t, lon, lat, hgt);
            worst = worst.max((q1.1 - q2.1).abs());
            let d = q1.0 - q2.0;
            disparities.push((hgt, d));
            assert!(d >= t.disparity.min_px as f64 && d <= t.disparity.max_px as f64);
            assert!(q1.0 >= 0.0 && q1.0 < t.width as f64 && q1.1 >= 0.0 && q1.1 < t.height as f64);
        }
        assert!(worst < 0.05, "row difference {worst} px");
        // Disparity grows (or falls) monotonically with height: heights are recoverable.
        let (h0, d0) = disparities[0];
        let (h1, d1) = disparities
            .iter()
            .copied()
            .max_by(|x, y| (x.0 - h0).abs().total_cmp(&(y.0 - h0).abs()))
            .unwrap();
        assert!((d1 - d0).abs() > 0.05 * (h1 - h0).abs(), "{d0} {d1}");
        // The reference is barely distorted: its rectifying map is close to a rotation.
        let det = t.reference.determinant();
        assert!((det.abs() - 1.0).abs() < 0.2, "reference scale {det}");
    }

    /// A textured synthetic scene rendered through a camera: every pixel localised on the
    /// plane h = `h_m`, radiometry a smooth function of ground position.
    pub(super) fn render(cam: &dyn GroundCamera, size: usize, h_m: f64) -> GrayImage {
        let mut img = GrayImage::filled(size, size, 0.0);
        for r in 0..size {
            for c in 0..size {
                let (lon, lat) = cam.localize(c as f64 + 0.5, r as f64 + 0.5, h_m).unwrap();
                let (x, y) = (lon * 1e5, lat * 1e5);
                // Band-limited (periods ≥ 10 px), as an optical system's MTF makes real images.
                img.data[r * size + c] = (100.0
                    + 40.0 * (x * 0.45).sin() * (y * 0.6).cos()
                    + 25.0 * (x * 0.9 + y * 0.35).sin()
                    + 15.0 * (y * 1.4 - x * 0.5).cos())
                    as f32;
            }
        }
        img
    }

    #[test]
    fn a_small_tile_far_from_the_image_origin_rectifies() {
        // A 60 m tile tens of thousands of pixels into a large image: the registration's
        // normal equations are badly scaled unless centred (a 4 096² scene with 256-cell
        // tiles failed here with "no epipolar geometry").
        let (mut a, mut b) = synthetic_pair();
        for (camera, offset_px) in [(&mut a, 40_000.0), (&mut b, 39_000.0)] {
            camera.col0_px += offset_px;
            camera.row0_px += 0.6 * offset_px;
        }
        let gbox = GroundBox {
            h_min_m: 30.0,
            h_max_m: 125.0,
            ..synthetic_box(30.0)
        };
        let t = rectifying_transforms(&a, &b, &gbox, &RectifyConfig::default()).unwrap();
        let mut worst: f64 = 0.0;
        for k in 0..50 {
            let (lon, lat, hgt) = point_in_box(&gbox, k);
            let (q1, q2) = predicted_disparity(&a, &b, &t, lon, lat, hgt);
            worst = worst.max((q1.1 - q2.1).abs());
            assert!(q1.0 >= 0.0 && q1.0 < t.width as f64 && q1.1 >= 0.0 && q1.1 < t.height as f64);
        }
        assert!(worst < 0.05, "row difference {worst} px");
    }

    #[test]
    fn pointing_correction_recovers_an_injected_vertical_shift() {
        let (a, b) = synthetic_pair();
        // Camera b with a 2.3 px row error, as an RPC bias would leave.
        let b_biased = crate::ground_camera::SyntheticCamera {
            row0_px: b.row0_px + 2.3,
            ..b.clone()
        };
        let gbox = synthetic_box(60.0);
        let gbox = GroundBox {
            h_min_m: 10.0,
            h_max_m: 30.0,
            ..gbox
        };
        let src_a = SourceImage::whole(render(&a, 1000, 20.0));
        // The image is rendered with the *true* geometry b shifted: what the biased RPC sees.
        let src_b = SourceImage::whole(render(&b_biased, 1000, 20.0));
        let cfg = RectifyConfig::default();
        // Rectify with the unbiased model: the image content disagrees by the bias.
        let out = rectify(&a, &b, &src_a, &src_b, &gbox, &cfg).unwrap();
        let p = out.pointing.expect("enough sparse matches");
        // Rows in the rectified target move by the bias times the rows' scale.
        let scale = out.transforms.target.m[4];
        let expected = 2.3 * scale;
        assert!(
            (p.vertical_shift_px - expected).abs() < 0.1,
            "measured {} px, injected {expected} px",
            p.vertical_shift_px
        );
        // After correction the matches are on equal rows.
        let mut dy: Vec<f64> = out.sparse.iter().map(|m| m.y_tgt - m.y_ref).collect();
        assert!(median(&mut dy).abs() < 0.1);
        assert!(out.pair.reference_mask.data.iter().filter(|&&v| v).count() > 1000);
    }

    #[test]
    fn triangulation_without_the_pointing_shift_keeps_the_reference_geolocation() {
        use crate::matching::DisparityMap;
        use crate::triangulate::{triangulate, TriangulateConfig};
        // As in the test above: camera b's RPC is 2.3 rows off what its image shows.
        let (a, b) = synthetic_pair();
        let b_seen = crate::ground_camera::SyntheticCamera {
            row0_px: b.row0_px + 2.3,
            ..b.clone()
        };
        let h_m = 20.0;
        let gbox = GroundBox {
            h_min_m: 10.0,
            h_max_m: 30.0,
            ..synthetic_box(60.0)
        };
        let src_a = SourceImage::whole(render(&a, 1000, h_m));
        let src_b = SourceImage::whole(render(&b_seen, 1000, h_m));
        let out = rectify(&a, &b, &src_a, &src_b, &gbox, &RectifyConfig::default()).unwrap();
        let t = out.transforms;
        // A perfect matcher: each reference pixel's ground point, where image b shows it.
        let inv_ref = t.reference.inverse().unwrap();
        let mut disparity = Image::filled(t.width, t.height, f32::NAN);
        let mut truth = Vec::new();
        for y in (0..t.height).step_by(9) {
            for x in (0..t.width).step_by(9) {
                let (c, r) = inv_ref.apply(x as f64, y as f64);
                let Some((lon, lat)) = a.localize(c, r, h_m) else {
                    continue;
                };
                if !gbox.contains(lon, lat, h_m) {
                    continue;
                }
                let (cb, rb) = b_seen.project(lon, lat, h_m);
                let (xt, yt) = t.target.apply(cb, rb);
                assert!(
                    (yt - y as f64).abs() < 0.2,
                    "rows differ by {} px",
                    yt - y as f64
                );
                disparity.data[y * t.width + x] = (x as f64 - xt) as f32;
                truth.push((c, r));
            }
        }
        assert!(truth.len() > 100);
        let map = DisparityMap {
            confidence: Image::filled(t.width, t.height, 1.0),
            disparity_px: disparity,
        };
        let cfg = TriangulateConfig {
            start_height_m: h_m,
            max_error_m: 10.0,
            ..Default::default()
        };
        let worst = |transforms: &RectifyingTransforms| {
            let (points, _) = triangulate(&a, &b, transforms, &map, &cfg).unwrap();
            assert_eq!(points.len(), truth.len());
            let mut worst = (0.0f64, 0.0f32);
            for (p, &(c, r)) in points.iter().zip(&truth) {
                // Where the reference pixel's ray is at the point's height.
                let (lon, lat) = a.localize(c, r, p.h_m).unwrap();
                let (mx, my) = crate::ground_camera::metres_per_degree(lat);
                let off_ray = ((p.lon_deg - lon) * mx).hypot((p.lat_deg - lat) * my);
                worst.0 = worst.0.max(off_ray);
                worst.1 = worst.1.max(p.error_m);
            }
            worst
        };
        // (The bias's component along the epipolar lines cannot be told from a height
        // difference by two views: it moves the heights, here by 0.75 m, in both cases.)
        let (off_ray_m, error_m) = worst(&t.without_pointing(out.pointing));
        assert!(off_ray_m < 0.01, "{off_ray_m} m off the reference's ray");
        assert!(error_m < 0.01, "intersection error {error_m} m");
        // Through the resampling maps the rays miss by the parallax: points lie between them.
        let (off_ray_m, error_m) = worst(&t);
        assert!(
            off_ray_m > 0.2 && error_m > 0.2,
            "{off_ray_m} m, {error_m} m"
        );
    }

    #[test]
    fn resampling_reproduces_a_smooth_image_and_masks_outside() {
        let mut img = GrayImage::filled(64, 64, 0.0);
        for r in 0..64 {
            for c in 0..64 {
                img.data[r * 64 + c] = (c as f32 * 0.3).sin() * 10.0 + r as f32 * 0.5;
            }
        }
        let src = SourceImage::whole(img);
        // Rectified pixel (x, y) <- source GDAL point (x + 0.5 + 10.25, y + 0.5 + 3.5).
        let to_rect = Affine2::translation(-10.75, -4.0);
        let (out, mask) = resample(&src, &to_rect, 64, 64);
        let (x, y) = (20usize, 30usize);
        let (u, v) = (x as f32 + 10.25, y as f32 + 3.5);
        let expected = (u * 0.3).sin() * 10.0 + v * 0.5;
        assert!(
            (out.get(x, y) - expected).abs() < 0.05,
            "{} vs {expected}",
            out.get(x, y)
        );
        assert!(!mask.get(60, 10), "outside the source on the right");
        assert!(*mask.get(0, 0));
    }
}
