//! The RPC00B rational polynomial camera: projection (ground → image) and Newton
//! localisation (image + height → ground).
//!
//! Term order (RPC00B, as GDAL and NITF), with `x` = normalised longitude,
//! `y` = normalised latitude and `z` = normalised height:
//! `1 x y z xy xz yz x² y² z² xyz x³ xy² xz² x²y y³ yz² x²z y²z z³`.

use serde::{Deserialize, Serialize};

use super::{CameraError, GroundBox};

/// How far outside the validity box a checked call accepts a point, in normalised units
/// (the box is [−1, 1] on each axis): beyond ±`VALIDITY_LIMIT` the polynomials are
/// extrapolating wildly and the point is refused as "far outside".
pub const VALIDITY_LIMIT: f64 = 1.5;

/// Localisation stops when the reprojection error of the estimate is below this (pixels).
pub const LOCALIZE_TOLERANCE_PX: f64 = 1e-9;
/// Newton iterations allowed before a localisation is reported as not converging.
pub const LOCALIZE_MAX_ITERATIONS: usize = 30;

/// GDAL's public coordinates put the centre of the top-left pixel at (0.5, 0.5); RPC
/// polynomials put it at (0, 0).
const GDAL_PIXEL_SHIFT: f64 = 0.5;

/// An RPC00B camera. Image offsets follow the RPC (NITF) convention where the centre of
/// the top-left pixel is (0, 0); the public methods take and return GDAL-convention pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rpc {
    pub line_num: [f64; 20],
    pub line_den: [f64; 20],
    pub samp_num: [f64; 20],
    pub samp_den: [f64; 20],
    pub line_off: f64,
    pub line_scale: f64,
    pub samp_off: f64,
    pub samp_scale: f64,
    pub lat_off: f64,
    pub lat_scale: f64,
    pub lon_off: f64,
    pub lon_scale: f64,
    pub height_off: f64,
    pub height_scale: f64,
}

/// The 20 RPC00B monomials of (x, y, z).
#[inline(always)]
pub fn terms(x: f64, y: f64, z: f64) -> [f64; 20] {
    let (xx, yy, zz) = (x * x, y * y, z * z);
    [
        1.0,
        x,
        y,
        z,
        x * y,
        x * z,
        y * z,
        xx,
        yy,
        zz,
        x * y * z,
        xx * x,
        x * yy,
        x * zz,
        xx * y,
        yy * y,
        y * zz,
        xx * z,
        yy * z,
        zz * z,
    ]
}

/// ∂terms/∂x and ∂terms/∂y.
#[inline]
fn term_gradients(x: f64, y: f64, z: f64) -> ([f64; 20], [f64; 20]) {
    let dx = [
        0.0,
        1.0,
        0.0,
        0.0,
        y,
        z,
        0.0,
        2.0 * x,
        0.0,
        0.0,
        y * z,
        3.0 * x * x,
        y * y,
        z * z,
        2.0 * x * y,
        0.0,
        0.0,
        2.0 * x * z,
        0.0,
        0.0,
    ];
    let dy = [
        0.0,
        0.0,
        1.0,
        0.0,
        x,
        0.0,
        z,
        0.0,
        2.0 * y,
        0.0,
        x * z,
        0.0,
        2.0 * x * y,
        0.0,
        x * x,
        3.0 * y * y,
        z * z,
        0.0,
        2.0 * y * z,
        0.0,
    ];
    (dx, dy)
}

#[inline(always)]
fn dot(a: &[f64; 20], t: &[f64; 20]) -> f64 {
    let mut s = 0.0;
    for k in 0..20 {
        s += a[k] * t[k];
    }
    s
}

/// RPC00A order → RPC00B order: `b[RPC00A_TO_B[i]] = a[i]`. RPC00A puts `xyz` at index 7,
/// before the squares; RPC00B after them, at index 10.
pub const RPC00A_TO_B: [usize; 20] = [
    0, 1, 2, 3, 4, 5, 6, 10, 7, 8, 9, 11, 12, 13, 14, 15, 16, 17, 18, 19,
];

/// Reorders 20 RPC00A coefficients into RPC00B order.
pub fn rpc00a_to_b(a: &[f64; 20]) -> [f64; 20] {
    let mut b = [0.0; 20];
    for (i, &v) in a.iter().enumerate() {
        b[RPC00A_TO_B[i]] = v;
    }
    b
}

const LANES: usize = 8;

impl Rpc {
    /// Normalised (x, y, z) of a ground point.
    #[inline]
    pub fn normalise(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64, f64) {
        (
            (lon_deg - self.lon_off) / self.lon_scale,
            (lat_deg - self.lat_off) / self.lat_scale,
            (h_m - self.height_off) / self.height_scale,
        )
    }

    /// (lon°, lat°, h m) → (col, row) in GDAL pixel convention. No validity check: see
    /// [`Rpc::project_checked`].
    #[inline]
    pub fn project(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64) {
        let (x, y, z) = self.normalise(lon_deg, lat_deg, h_m);
        self.project_normalised(x, y, z)
    }

    #[inline(always)]
    fn project_normalised(&self, x: f64, y: f64, z: f64) -> (f64, f64) {
        let t = terms(x, y, z);
        let col = dot(&self.samp_num, &t) / dot(&self.samp_den, &t) * self.samp_scale
            + self.samp_off
            + GDAL_PIXEL_SHIFT;
        let row = dot(&self.line_num, &t) / dot(&self.line_den, &t) * self.line_scale
            + self.line_off
            + GDAL_PIXEL_SHIFT;
        (col, row)
    }

    /// [`Rpc::project`] that refuses points far outside the validity box and non-finite
    /// input or output.
    pub fn project_checked(
        &self,
        lon_deg: f64,
        lat_deg: f64,
        h_m: f64,
    ) -> Result<(f64, f64), CameraError> {
        let (x, y, z) = self.normalise(lon_deg, lat_deg, h_m);
        self.check_normalised(lon_deg, lat_deg, h_m, x, y, z)?;
        let (col, row) = self.project_normalised(x, y, z);
        if !(col.is_finite() && row.is_finite()) {
            return Err(CameraError::Invalid(format!(
                "projection of ({lon_deg}, {lat_deg}, {h_m}) is not finite (RPC denominator vanishes)"
            )));
        }
        Ok((col, row))
    }

    fn check_normalised(
        &self,
        lon_deg: f64,
        lat_deg: f64,
        h_m: f64,
        x: f64,
        y: f64,
        z: f64,
    ) -> Result<(), CameraError> {
        let inside = |v: f64| v.abs() <= VALIDITY_LIMIT; // false for NaN
        if inside(x) && inside(y) && inside(z) {
            Ok(())
        } else {
            Err(CameraError::OutsideValidity {
                lon_deg,
                lat_deg,
                h_m,
                x,
                y,
                z,
                limit: VALIDITY_LIMIT,
            })
        }
    }

    /// Projects many points at once (the hot loop of rectification and rasterisation).
    ///
    /// # Panics
    /// When the five slices do not all have the same length (a programming error).
    pub fn project_many(
        &self,
        lon: &[f64],
        lat: &[f64],
        h: &[f64],
        col_out: &mut [f64],
        row_out: &mut [f64],
    ) {
        let n = lon.len();
        assert!(
            lat.len() == n && h.len() == n && col_out.len() == n && row_out.len() == n,
            "project_many: slices of different lengths"
        );
        let inv = [
            1.0 / self.lon_scale,
            1.0 / self.lat_scale,
            1.0 / self.height_scale,
        ];
        let whole = n - n % LANES;
        for start in (0..whole).step_by(LANES) {
            let end = start + LANES;
            self.project_lanes(
                inv,
                lon[start..end].try_into().expect("LANES-long chunk"),
                lat[start..end].try_into().expect("LANES-long chunk"),
                h[start..end].try_into().expect("LANES-long chunk"),
                (&mut col_out[start..end])
                    .try_into()
                    .expect("LANES-long chunk"),
                (&mut row_out[start..end])
                    .try_into()
                    .expect("LANES-long chunk"),
            );
        }
        for i in whole..n {
            let (c, r) = self.project(lon[i], lat[i], h[i]);
            col_out[i] = c;
            row_out[i] = r;
        }
    }

    /// One chunk of `LANES` points, written so that the compiler vectorises across lanes
    /// (plain index loops over fixed-size arrays are what LLVM vectorises best here).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn project_lanes(
        &self,
        inv: [f64; 3],
        lon: &[f64; LANES],
        lat: &[f64; LANES],
        h: &[f64; LANES],
        col: &mut [f64; LANES],
        row: &mut [f64; LANES],
    ) {
        let mut sn = [0.0; LANES];
        let mut sd = [0.0; LANES];
        let mut ln = [0.0; LANES];
        let mut ld = [0.0; LANES];
        let mut x = [0.0; LANES];
        let mut y = [0.0; LANES];
        let mut z = [0.0; LANES];
        for l in 0..LANES {
            x[l] = (lon[l] - self.lon_off) * inv[0];
            y[l] = (lat[l] - self.lat_off) * inv[1];
            z[l] = (h[l] - self.height_off) * inv[2];
        }
        let mut t = [[0.0; LANES]; 20];
        for l in 0..LANES {
            let v = terms(x[l], y[l], z[l]);
            for k in 0..20 {
                t[k][l] = v[k];
            }
        }
        for k in 0..20 {
            let (a, b, c, d) = (
                self.samp_num[k],
                self.samp_den[k],
                self.line_num[k],
                self.line_den[k],
            );
            for l in 0..LANES {
                sn[l] += a * t[k][l];
                sd[l] += b * t[k][l];
                ln[l] += c * t[k][l];
                ld[l] += d * t[k][l];
            }
        }
        for l in 0..LANES {
            col[l] = sn[l] / sd[l] * self.samp_scale + (self.samp_off + GDAL_PIXEL_SHIFT);
            row[l] = ln[l] / ld[l] * self.line_scale + (self.line_off + GDAL_PIXEL_SHIFT);
        }
    }

    /// (col, row) in GDAL pixel convention at height `h_m` → (lon°, lat°), by Newton
    /// iteration on the projection with its exact 2×2 Jacobian. Converged when the
    /// reprojection error is below [`LOCALIZE_TOLERANCE_PX`]; an error otherwise, and for
    /// answers far outside the validity box.
    pub fn localize(&self, col_px: f64, row_px: f64, h_m: f64) -> Result<(f64, f64), CameraError> {
        if !(col_px.is_finite() && row_px.is_finite() && h_m.is_finite()) {
            return Err(CameraError::Invalid(format!(
                "cannot localise non-finite pixel ({col_px}, {row_px}) at height {h_m} m"
            )));
        }
        let z = (h_m - self.height_off) / self.height_scale;
        if z.abs() > VALIDITY_LIMIT {
            let reach = VALIDITY_LIMIT * self.height_scale.abs();
            return Err(CameraError::HeightOutsideValidity {
                h_m,
                h_min_m: self.height_off - reach,
                h_max_m: self.height_off + reach,
            });
        }
        let target_c = (col_px - GDAL_PIXEL_SHIFT - self.samp_off) / self.samp_scale;
        let target_r = (row_px - GDAL_PIXEL_SHIFT - self.line_off) / self.line_scale;
        let (mut x, mut y) = (0.0, 0.0);
        let mut residual_px = f64::INFINITY;
        for _ in 0..LOCALIZE_MAX_ITERATIONS {
            let t = terms(x, y, z);
            let (dtx, dty) = term_gradients(x, y, z);
            let (sn, sd, ln, ld) = (
                dot(&self.samp_num, &t),
                dot(&self.samp_den, &t),
                dot(&self.line_num, &t),
                dot(&self.line_den, &t),
            );
            let fc = sn / sd - target_c;
            let fr = ln / ld - target_r;
            residual_px = (fc * self.samp_scale).hypot(fr * self.line_scale);
            if residual_px <= LOCALIZE_TOLERANCE_PX {
                let (lon, lat) = (
                    x * self.lon_scale + self.lon_off,
                    y * self.lat_scale + self.lat_off,
                );
                self.check_normalised(lon, lat, h_m, x, y, z)?;
                return Ok((lon, lat));
            }
            // d(n/d) = (n' d − n d') / d²
            let jcx = (dot(&self.samp_num, &dtx) * sd - sn * dot(&self.samp_den, &dtx)) / (sd * sd);
            let jcy = (dot(&self.samp_num, &dty) * sd - sn * dot(&self.samp_den, &dty)) / (sd * sd);
            let jrx = (dot(&self.line_num, &dtx) * ld - ln * dot(&self.line_den, &dtx)) / (ld * ld);
            let jry = (dot(&self.line_num, &dty) * ld - ln * dot(&self.line_den, &dty)) / (ld * ld);
            let det = jcx * jry - jcy * jrx;
            if !det.is_finite() || det == 0.0 || !residual_px.is_finite() {
                break;
            }
            x -= (jry * fc - jcy * fr) / det;
            y -= (jcx * fr - jrx * fc) / det;
            if x.abs() > 10.0 * VALIDITY_LIMIT || y.abs() > 10.0 * VALIDITY_LIMIT {
                let (lon, lat) = (
                    x * self.lon_scale + self.lon_off,
                    y * self.lat_scale + self.lat_off,
                );
                return Err(CameraError::OutsideValidity {
                    lon_deg: lon,
                    lat_deg: lat,
                    h_m,
                    x,
                    y,
                    z,
                    limit: VALIDITY_LIMIT,
                });
            }
        }
        Err(CameraError::NoConvergence {
            col_px,
            row_px,
            h_m,
            iterations: LOCALIZE_MAX_ITERATIONS,
            residual_px,
        })
    }

    /// The lon/lat/height box of the normalisation: offsets ± scales.
    pub fn validity(&self) -> GroundBox {
        GroundBox {
            lon_min_deg: self.lon_off - self.lon_scale.abs(),
            lon_max_deg: self.lon_off + self.lon_scale.abs(),
            lat_min_deg: self.lat_off - self.lat_scale.abs(),
            lat_max_deg: self.lat_off + self.lat_scale.abs(),
            h_min_m: self.height_off - self.height_scale.abs(),
            h_max_m: self.height_off + self.height_scale.abs(),
        }
    }

    /// The exact RPC of a crop and/or rescaling of this image: a pixel (c, r) of this image
    /// becomes ((c − col0_px) / scale, (r − row0_px) / scale) of the new one (GDAL
    /// convention; `scale = 2` for a 2× downsampled image, whose pixels are twice as big).
    pub fn cropped_scaled(&self, col0_px: f64, row0_px: f64, scale: f64) -> Rpc {
        let mut out = self.clone();
        out.samp_off = (self.samp_off + GDAL_PIXEL_SHIFT - col0_px) / scale - GDAL_PIXEL_SHIFT;
        out.line_off = (self.line_off + GDAL_PIXEL_SHIFT - row0_px) / scale - GDAL_PIXEL_SHIFT;
        out.samp_scale = self.samp_scale / scale;
        out.line_scale = self.line_scale / scale;
        out
    }

    /// Parses GDAL's `RPC` metadata domain (`LINE_OFF`, …, `SAMP_DEN_COEFF`).
    pub fn from_gdal_metadata(items: &[(String, String)]) -> Result<Self, CameraError> {
        let get = |key: &str| -> Result<&str, CameraError> {
            items
                .iter()
                .find(|(k, _)| k.eq_ignore_ascii_case(key))
                .map(|(_, v)| v.as_str())
                .ok_or_else(|| CameraError::MissingField { field: key.into() })
        };
        let scalar = |key: &str| get(key).and_then(|v| parse_scalar(key, v));
        let coeffs = |key: &str| get(key).and_then(|v| parse_coefficients(key, v));
        let rpc = Rpc {
            line_num: coeffs("LINE_NUM_COEFF")?,
            line_den: coeffs("LINE_DEN_COEFF")?,
            samp_num: coeffs("SAMP_NUM_COEFF")?,
            samp_den: coeffs("SAMP_DEN_COEFF")?,
            line_off: scalar("LINE_OFF")?,
            line_scale: scalar("LINE_SCALE")?,
            samp_off: scalar("SAMP_OFF")?,
            samp_scale: scalar("SAMP_SCALE")?,
            lat_off: scalar("LAT_OFF")?,
            lat_scale: scalar("LAT_SCALE")?,
            lon_off: scalar("LONG_OFF")?,
            lon_scale: scalar("LONG_SCALE")?,
            height_off: scalar("HEIGHT_OFF")?,
            height_scale: scalar("HEIGHT_SCALE")?,
        };
        rpc.validate()?;
        Ok(rpc)
    }

    /// GDAL `RPC` domain items, writable with `set_metadata_item(key, value, "RPC")`.
    /// Numbers are written in shortest round-trip form, so reading them back is exact.
    pub fn to_gdal_metadata(&self) -> Vec<(String, String)> {
        let list = |c: &[f64; 20]| {
            c.iter()
                .map(|v| format!("{v:e}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let s = |v: f64| format!("{v}");
        vec![
            ("LINE_OFF".into(), s(self.line_off)),
            ("SAMP_OFF".into(), s(self.samp_off)),
            ("LAT_OFF".into(), s(self.lat_off)),
            ("LONG_OFF".into(), s(self.lon_off)),
            ("HEIGHT_OFF".into(), s(self.height_off)),
            ("LINE_SCALE".into(), s(self.line_scale)),
            ("SAMP_SCALE".into(), s(self.samp_scale)),
            ("LAT_SCALE".into(), s(self.lat_scale)),
            ("LONG_SCALE".into(), s(self.lon_scale)),
            ("HEIGHT_SCALE".into(), s(self.height_scale)),
            ("LINE_NUM_COEFF".into(), list(&self.line_num)),
            ("LINE_DEN_COEFF".into(), list(&self.line_den)),
            ("SAMP_NUM_COEFF".into(), list(&self.samp_num)),
            ("SAMP_DEN_COEFF".into(), list(&self.samp_den)),
        ]
    }

    /// Checks that every number is finite, every scale non-zero and both denominators
    /// non-zero at the centre of the box.
    pub fn validate(&self) -> Result<(), CameraError> {
        let lists = [
            ("LINE_NUM_COEFF", &self.line_num),
            ("LINE_DEN_COEFF", &self.line_den),
            ("SAMP_NUM_COEFF", &self.samp_num),
            ("SAMP_DEN_COEFF", &self.samp_den),
        ];
        for (name, list) in lists {
            if let Some((i, v)) = list.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(CameraError::BadField {
                    field: format!("{name}[{}]", i + 1),
                    value: v.to_string(),
                    reason: "coefficient is not a finite number".into(),
                });
            }
        }
        let scalars = [
            ("LINE_OFF", self.line_off, false),
            ("SAMP_OFF", self.samp_off, false),
            ("LAT_OFF", self.lat_off, false),
            ("LONG_OFF", self.lon_off, false),
            ("HEIGHT_OFF", self.height_off, false),
            ("LINE_SCALE", self.line_scale, true),
            ("SAMP_SCALE", self.samp_scale, true),
            ("LAT_SCALE", self.lat_scale, true),
            ("LONG_SCALE", self.lon_scale, true),
            ("HEIGHT_SCALE", self.height_scale, true),
        ];
        for (name, v, is_scale) in scalars {
            if !v.is_finite() || (is_scale && v == 0.0) {
                return Err(CameraError::BadField {
                    field: name.into(),
                    value: v.to_string(),
                    reason: if is_scale {
                        "scale must be a finite non-zero number".into()
                    } else {
                        "offset is not a finite number".into()
                    },
                });
            }
        }
        for (name, den) in [
            ("LINE_DEN_COEFF", &self.line_den),
            ("SAMP_DEN_COEFF", &self.samp_den),
        ] {
            if den[0] == 0.0 {
                return Err(CameraError::BadField {
                    field: format!("{name}[1]"),
                    value: "0".into(),
                    reason: "the denominator vanishes at the centre of the validity box".into(),
                });
            }
        }
        Ok(())
    }
}

/// A number, possibly followed by a unit (`+019403.50 pixels`, `55.7 degrees`).
pub(crate) fn parse_scalar(field: &str, value: &str) -> Result<f64, CameraError> {
    let token = value.split_whitespace().next().unwrap_or("");
    let v: f64 = token.parse().map_err(|_| CameraError::BadField {
        field: field.into(),
        value: value.into(),
        reason: "not a number".into(),
    })?;
    if !v.is_finite() {
        return Err(CameraError::BadField {
            field: field.into(),
            value: value.into(),
            reason: "not a finite number".into(),
        });
    }
    Ok(v)
}

/// 20 whitespace- or comma-separated numbers.
pub(crate) fn parse_coefficients(field: &str, value: &str) -> Result<[f64; 20], CameraError> {
    let tokens: Vec<&str> = value
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .collect();
    if tokens.len() != 20 {
        return Err(CameraError::BadField {
            field: field.into(),
            value: abbreviate(value),
            reason: format!("{} coefficients, expected 20", tokens.len()),
        });
    }
    let mut out = [0.0; 20];
    for (i, token) in tokens.iter().enumerate() {
        let v: f64 = token.parse().map_err(|_| CameraError::BadField {
            field: format!("{field}[{}]", i + 1),
            value: (*token).into(),
            reason: "not a number".into(),
        })?;
        if !v.is_finite() {
            return Err(CameraError::BadField {
                field: format!("{field}[{}]", i + 1),
                value: (*token).into(),
                reason: "coefficient is not a finite number".into(),
            });
        }
        out[i] = v;
    }
    Ok(out)
}

fn abbreviate(value: &str) -> String {
    if value.len() > 60 {
        format!(
            "{}…",
            &value[..value.char_indices().nth(60).map_or(value.len(), |(i, _)| i)]
        )
    } else {
        value.to_string()
    }
}
