//! Satellite camera geometry: RPC models (read, project, localise, fit), affine
//! approximations, acquisition metadata and view geometry.
//!
//! # Pixel convention
//!
//! Every public image coordinate in dsmtiles follows GDAL's convention: `col` runs along a
//! row (x, to the right), `row` down the image (y), and the **centre of the top-left pixel
//! is (0.5, 0.5)**; its top-left corner is (0, 0). `gdaltransform -rpc` agrees with us.
//! The RPC polynomials themselves use the vendor/NITF convention where the centre of the
//! top-left pixel is (0, 0): [`Rpc::project`] adds 0.5 to the polynomial result and
//! [`Rpc::localize`] subtracts it. Pléiades/SPOT DIMAP files give 1-based image offsets;
//! they are shifted by −1 on reading so that a DIMAP RPC and the GDAL view of the same
//! product agree.
//!
//! Ground coordinates are WGS84 longitude and latitude in degrees and ellipsoidal height
//! in metres, always in (lon, lat, h) order.

pub mod acquisition;
pub mod affine;
pub mod fit;
pub mod io;
pub mod rpc;
pub mod view;

use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use acquisition::Acquisition;
pub use affine::{approximate_affine, AffineCamera};
pub use fit::{fit_rpc, FitReport};
pub use io::{read_camera, CameraFile};
pub use rpc::Rpc;

/// A lon/lat/height box (degrees, metres), e.g. an RPC's validity domain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundBox {
    pub lon_min_deg: f64,
    pub lon_max_deg: f64,
    pub lat_min_deg: f64,
    pub lat_max_deg: f64,
    pub h_min_m: f64,
    pub h_max_m: f64,
}

impl GroundBox {
    /// The box centred on (lon, lat, h) with the given half sizes in metres on the ground
    /// (east-west, north-south) and the height range `[h + h_below_m, h + h_above_m]`
    /// (`h_below_m` is usually negative).
    pub fn around(
        lon_deg: f64,
        lat_deg: f64,
        h_m: f64,
        half_width_m: f64,
        half_height_m: f64,
        h_below_m: f64,
        h_above_m: f64,
    ) -> Self {
        let (m_per_deg_lon, m_per_deg_lat) = crate::geodesy::metres_per_degree(lat_deg);
        let dlon = half_width_m / m_per_deg_lon;
        let dlat = half_height_m / m_per_deg_lat;
        Self {
            lon_min_deg: lon_deg - dlon,
            lon_max_deg: lon_deg + dlon,
            lat_min_deg: lat_deg - dlat,
            lat_max_deg: lat_deg + dlat,
            h_min_m: h_m + h_below_m,
            h_max_m: h_m + h_above_m,
        }
    }

    pub fn centre(&self) -> (f64, f64, f64) {
        (
            0.5 * (self.lon_min_deg + self.lon_max_deg),
            0.5 * (self.lat_min_deg + self.lat_max_deg),
            0.5 * (self.h_min_m + self.h_max_m),
        )
    }

    pub fn contains(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> bool {
        (self.lon_min_deg..=self.lon_max_deg).contains(&lon_deg)
            && (self.lat_min_deg..=self.lat_max_deg).contains(&lat_deg)
            && (self.h_min_m..=self.h_max_m).contains(&h_m)
    }

    /// Checks that every bound is finite and every extent positive.
    pub fn validate(&self) -> Result<(), CameraError> {
        let finite = [
            self.lon_min_deg,
            self.lon_max_deg,
            self.lat_min_deg,
            self.lat_max_deg,
            self.h_min_m,
            self.h_max_m,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite
            || self.lon_max_deg <= self.lon_min_deg
            || self.lat_max_deg <= self.lat_min_deg
            || self.h_max_m <= self.h_min_m
        {
            return Err(CameraError::BadBox(format!(
                "lon [{}, {}]°, lat [{}, {}]°, h [{}, {}] m: every bound must be finite and every extent positive",
                self.lon_min_deg,
                self.lon_max_deg,
                self.lat_min_deg,
                self.lat_max_deg,
                self.h_min_m,
                self.h_max_m
            )));
        }
        Ok(())
    }
}

#[derive(Debug, Error)]
pub enum CameraError {
    /// Any problem met while reading one file: names the file, then the problem. (The
    /// problem is part of the message, not a separate `source`, so that error chains do not
    /// print it twice.)
    #[error("'{path}': {problem}")]
    File {
        path: String,
        problem: Box<CameraError>,
    },
    #[error("cannot read: {0}")]
    Io(std::io::Error),
    #[cfg(feature = "gis")]
    #[error("{0}")]
    Gis(crate::gis::GisError),
    #[error("no RPC camera found ({0})")]
    NoRpc(String),
    #[error("RPC field {field} is missing")]
    MissingField { field: String },
    #[error("RPC field {field} = '{value}': {reason}")]
    BadField {
        field: String,
        value: String,
        reason: String,
    },
    #[error("malformed XML: {0}")]
    Xml(String),
    #[error("unrecognised camera file format: {0}")]
    UnknownFormat(String),
    #[error(
        "point ({}, {}, {} m) is far outside the RPC validity box \
         (normalised coordinates ({}, {}, {}); at most ±{limit} allowed)",
        short(*.lon_deg, 7), short(*.lat_deg, 7), short(*.h_m, 2),
        short(*.x, 3), short(*.y, 3), short(*.z, 3)
    )]
    OutsideValidity {
        lon_deg: f64,
        lat_deg: f64,
        h_m: f64,
        x: f64,
        y: f64,
        z: f64,
        limit: f64,
    },
    #[error("height {h_m} m is far outside the RPC height range [{h_min_m}, {h_max_m}] m")]
    HeightOutsideValidity {
        h_m: f64,
        h_min_m: f64,
        h_max_m: f64,
    },
    #[error(
        "localisation of pixel ({col_px}, {row_px}) at height {h_m} m did not converge \
         after {iterations} Newton iterations (residual {residual_px:.3e} px)"
    )]
    NoConvergence {
        col_px: f64,
        row_px: f64,
        h_m: f64,
        iterations: usize,
        residual_px: f64,
    },
    #[error("invalid ground box: {0}")]
    BadBox(String),
    #[error("RPC fit failed: {0}")]
    Fit(String),
    #[error("invalid input: {0}")]
    Invalid(String),
}

/// `value` with `decimals` decimals, or in scientific notation where it is huge (a typo in
/// an input line) so that a message stays one readable line.
fn short(value: f64, decimals: usize) -> String {
    if value.is_finite() && value.abs() < 1e7 {
        format!("{value:.decimals$}")
    } else {
        format!("{value:.3e}")
    }
}

impl From<std::io::Error> for CameraError {
    fn from(e: std::io::Error) -> Self {
        CameraError::Io(e)
    }
}

#[cfg(feature = "gis")]
impl From<crate::gis::GisError> for CameraError {
    fn from(e: crate::gis::GisError) -> Self {
        CameraError::Gis(e)
    }
}

impl CameraError {
    /// Wraps this error so that its message names `path`.
    pub fn in_file(self, path: &Path) -> CameraError {
        match self {
            e @ CameraError::File { .. } => e,
            e => CameraError::File {
                path: path.display().to_string(),
                problem: Box::new(e),
            },
        }
    }
}

/// The RPC of an image: any GDAL-readable raster with an `RPC` metadata domain
/// (GeoTIFF RPC tag, NITF RPC00A/B, `.RPB` and `_RPC.TXT` sidecars), a vendor XML file
/// (Pléiades/SPOT DIMAP `RPC_*.XML` or its `DIM_*.XML`, Maxar/DigitalGlobe `.XML`), or an
/// `.RPB` / `_RPC.TXT` sidecar itself. See [`read_camera`] for the size and acquisition too.
pub fn read_rpc(path: &Path) -> Result<Rpc, CameraError> {
    io::read_camera(path).map(|camera| camera.rpc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outside_validity_messages_stay_one_readable_line() {
        let e = CameraError::OutsideValidity {
            lon_deg: 1e308,
            lat_deg: -20.123456789,
            h_m: 100.0,
            x: f64::INFINITY,
            y: 2.0,
            z: 1e306,
            limit: 1.5,
        }
        .to_string();
        assert!(
            e.starts_with("point (1.000e308, -20.1234568, 100.00 m)"),
            "{e}"
        );
        assert!(e.contains("(inf, 2.000, 1.000e306)"), "{e}");
        assert!(e.len() < 160, "{} characters: {e}", e.len());
    }
}
