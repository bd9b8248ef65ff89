//! The camera interface the stereo stages need: ground → image projection and image +
//! height → ground localisation, in GDAL pixel convention (centre of the top-left pixel at
//! (0.5, 0.5)) and WGS84 (lon°, lat°, ellipsoidal h m).
//!
//! RPC cameras implement it; so does [`SyntheticCamera`], a smooth, deliberately non-affine
//! analytic camera whose geometry is known exactly, used to test rectification and
//! triangulation independently of any RPC file.

use serde::{Deserialize, Serialize};

pub use crate::camera::GroundBox;

/// Mean Earth radius used for local metric offsets (m).
pub const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// What rectification and triangulation need from a camera model.
pub trait GroundCamera: Send + Sync {
    /// (lon°, lat°, h m) → (col, row) pixels.
    fn project(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64);
    /// (col, row) pixels at height `h_m` → (lon°, lat°); `None` when it does not converge.
    fn localize(&self, col_px: f64, row_px: f64, h_m: f64) -> Option<(f64, f64)>;
}

impl GroundCamera for crate::camera::Rpc {
    fn project(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64) {
        crate::camera::Rpc::project(self, lon_deg, lat_deg, h_m)
    }

    fn localize(&self, col_px: f64, row_px: f64, h_m: f64) -> Option<(f64, f64)> {
        crate::camera::Rpc::localize(self, col_px, row_px, h_m).ok()
    }
}

/// Metres per degree of longitude and latitude at `lat_deg` (spherical, for local offsets).
pub fn metres_per_degree(lat_deg: f64) -> (f64, f64) {
    let m_per_deg_lat = EARTH_RADIUS_M * std::f64::consts::PI / 180.0;
    (m_per_deg_lat * lat_deg.to_radians().cos(), m_per_deg_lat)
}

/// Direction of the line of sight through `(col, row)` at about `h_m`, seen from the ground:
/// (satellite azimuth ° clockwise from north, zenith ° from vertical).
pub fn view_direction(
    camera: &dyn GroundCamera,
    col_px: f64,
    row_px: f64,
    h_m: f64,
) -> Option<(f64, f64)> {
    let dh = 500.0;
    let (lon0, lat0) = camera.localize(col_px, row_px, h_m)?;
    let (lon1, lat1) = camera.localize(col_px, row_px, h_m + dh)?;
    let (mx, my) = metres_per_degree(lat0);
    let (de, dn) = ((lon1 - lon0) * mx, (lat1 - lat0) * my);
    let azimuth = de.atan2(dn).to_degrees().rem_euclid(360.0);
    let zenith = (de.hypot(dn)).atan2(dh).to_degrees();
    Some((azimuth, zenith))
}

/// A parallel-projection camera looking along (azimuth, zenith), with an image rotation,
/// a ground sample distance and small quadratic terms that make it non-affine.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SyntheticCamera {
    pub lon0_deg: f64,
    pub lat0_deg: f64,
    /// Pixel where the ground point (lon0, lat0, h = 0) appears.
    pub col0_px: f64,
    pub row0_px: f64,
    pub gsd_m: f64,
    pub view_azimuth_deg: f64,
    pub view_zenith_deg: f64,
    /// Rotation of the image axes relative to east/south, degrees.
    pub rotation_deg: f64,
    /// Quadratic distortion, pixels per (1000 px)² of the affine image coordinates.
    pub quadratic_px: [f64; 3],
}

impl SyntheticCamera {
    fn affine_image(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64) {
        let (mx, my) = metres_per_degree(self.lat0_deg);
        let e = (lon_deg - self.lon0_deg) * mx;
        let n = (lat_deg - self.lat0_deg) * my;
        let (az, zen) = (
            self.view_azimuth_deg.to_radians(),
            self.view_zenith_deg.to_radians(),
        );
        // The ground point where the line of sight through (e, n, h) meets h = 0.
        let (e0, n0) = (
            e - h_m * zen.tan() * az.sin(),
            n - h_m * zen.tan() * az.cos(),
        );
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        let u = (c * e0 + s * n0) / self.gsd_m;
        let v = (s * e0 - c * n0) / self.gsd_m;
        (u, v)
    }
}

impl GroundCamera for SyntheticCamera {
    fn project(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64) {
        let (u, v) = self.affine_image(lon_deg, lat_deg, h_m);
        let [a, b, c] = self.quadratic_px;
        let (uk, vk) = (u / 1000.0, v / 1000.0);
        (
            self.col0_px + u + a * uk * uk + b * uk * vk,
            self.row0_px + v + c * vk * vk,
        )
    }

    fn localize(&self, col_px: f64, row_px: f64, h_m: f64) -> Option<(f64, f64)> {
        let (mx, my) = metres_per_degree(self.lat0_deg);
        let (mut lon, mut lat) = (self.lon0_deg, self.lat0_deg);
        let step_lon = 1.0 / mx;
        let step_lat = 1.0 / my;
        for _ in 0..30 {
            let (c, r) = self.project(lon, lat, h_m);
            let (ec, er) = (col_px - c, row_px - r);
            if ec.hypot(er) < 1e-10 {
                return Some((lon, lat));
            }
            let (c1, r1) = self.project(lon + step_lon, lat, h_m);
            let (c2, r2) = self.project(lon, lat + step_lat, h_m);
            let (j00, j10, j01, j11) = (c1 - c, r1 - r, c2 - c, r2 - r);
            let det = j00 * j11 - j01 * j10;
            if det.abs() < 1e-300 {
                return None;
            }
            let dx = (j11 * ec - j01 * er) / det;
            let dy = (-j10 * ec + j00 * er) / det;
            lon += dx * step_lon;
            lat += dy * step_lat;
        }
        let (c, r) = self.project(lon, lat, h_m);
        ((col_px - c).hypot(row_px - r) < 1e-6).then_some((lon, lat))
    }
}

#[cfg(test)]
pub(crate) mod testing {
    use super::*;

    /// Two synthetic views of one area, 0.5 m GSD, about 20° apart, non-affine.
    pub fn synthetic_pair() -> (SyntheticCamera, SyntheticCamera) {
        let a = SyntheticCamera {
            lon0_deg: 55.65,
            lat0_deg: -21.23,
            col0_px: 500.0,
            row0_px: 500.0,
            gsd_m: 0.5,
            view_azimuth_deg: 100.0,
            view_zenith_deg: 8.0,
            rotation_deg: 3.0,
            quadratic_px: [0.3, -0.2, 0.25],
        };
        let b = SyntheticCamera {
            col0_px: 520.0,
            row0_px: 480.0,
            gsd_m: 0.55,
            view_azimuth_deg: 290.0,
            view_zenith_deg: 12.0,
            rotation_deg: -4.0,
            quadratic_px: [-0.25, 0.2, -0.3],
            ..a.clone()
        };
        (a, b)
    }

    /// The ground box around the synthetic pair's centre, `half_m` on a side, heights [0, 40] m.
    pub fn synthetic_box(half_m: f64) -> GroundBox {
        let (mx, my) = metres_per_degree(-21.23);
        GroundBox {
            lon_min_deg: 55.65 - half_m / mx,
            lon_max_deg: 55.65 + half_m / mx,
            lat_min_deg: -21.23 - half_m / my,
            lat_max_deg: -21.23 + half_m / my,
            h_min_m: 0.0,
            h_max_m: 40.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::synthetic_pair;
    use super::*;

    #[test]
    fn synthetic_camera_localize_inverts_project() {
        let (a, _) = synthetic_pair();
        for (col, row, h) in [
            (10.0, 20.0, 0.0),
            (900.0, 300.0, 35.0),
            (480.0, 990.0, -10.0),
        ] {
            let (lon, lat) = a.localize(col, row, h).unwrap();
            let (c, r) = a.project(lon, lat, h);
            assert!((c - col).abs() < 1e-7 && (r - row).abs() < 1e-7);
        }
    }

    #[test]
    fn view_direction_recovers_the_synthetic_angles() {
        let (a, b) = synthetic_pair();
        let (az, zen) = view_direction(&a, 500.0, 500.0, 0.0).unwrap();
        assert!(
            (az - 100.0).abs() < 0.5 && (zen - 8.0).abs() < 0.2,
            "{az} {zen}"
        );
        let (az, zen) = view_direction(&b, 500.0, 500.0, 0.0).unwrap();
        assert!(
            (az - 290.0).abs() < 0.5 && (zen - 12.0).abs() < 0.2,
            "{az} {zen}"
        );
    }
}
