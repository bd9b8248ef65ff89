//! A linear pushbroom camera at orbit altitude (Gupta & Hartley's model): the satellite
//! moves along a straight horizontal flight line, one image row per `line_step_m`, with a
//! fixed attitude; a row is the fan of rays from the satellite's position at that time
//! through the detector line. Along track the projection is parallel, across track it is
//! perspective.
//!
//! Coordinates are the scene's local frame: x east and y north in metres from the scene
//! centre (UTM easting/northing minus the centre's), z metres above the WGS84 ellipsoid.
//! Pixel coordinates follow GDAL: the centre of the top-left pixel is (0.5, 0.5).

use serde::{Deserialize, Serialize};

pub const EARTH_RADIUS_M: f64 = 6_371_000.0;

type Vec3 = [f64; 3];

fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: Vec3) -> Vec3 {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

fn add_scaled(a: Vec3, b: Vec3, s: f64) -> Vec3 {
    [a[0] + b[0] * s, a[1] + b[1] * s, a[2] + b[2] * s]
}

/// Ground elevation angle of a satellite at `altitude_m` seen `off_nadir_deg` off its nadir
/// (spherical Earth).
pub fn elevation_from_off_nadir_deg(off_nadir_deg: f64, altitude_m: f64) -> f64 {
    let ratio = (EARTH_RADIUS_M + altitude_m) / EARTH_RADIUS_M;
    (off_nadir_deg.to_radians().sin() * ratio)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// Slant range from the ground to a satellite at `altitude_m` seen at `elevation_deg`.
pub fn slant_range_m(elevation_deg: f64, altitude_m: f64) -> f64 {
    let (re, e) = (EARTH_RADIUS_M, elevation_deg.to_radians());
    ((re + altitude_m).powi(2) - (re * e.cos()).powi(2)).sqrt() - re * e.sin()
}

/// Where the satellite is and looks: orbit altitude, off-nadir angle, the satellite's
/// azimuth seen from the scene, and the flight heading (all degrees clockwise from north).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pointing {
    pub altitude_m: f64,
    pub off_nadir_deg: f64,
    pub satellite_azimuth_deg: f64,
    pub flight_heading_deg: f64,
}

/// One view's camera. Build with [`SensorModel::new`]; the unit vectors are stored so that
/// scene.json documents the model completely.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorModel {
    pub width_px: usize,
    pub height_px: usize,
    pub altitude_m: f64,
    pub off_nadir_deg: f64,
    /// Direction of the satellite seen from the aim point, clockwise from north.
    pub satellite_azimuth_deg: f64,
    pub satellite_elevation_deg: f64,
    /// Direction of flight, clockwise from north.
    pub flight_heading_deg: f64,
    /// The local point imaged at the image centre.
    pub aim_m: Vec3,
    pub slant_range_m: f64,
    /// Angle between adjacent detectors.
    pub ifov_rad: f64,
    /// Flight distance per image line.
    pub line_step_m: f64,
    /// Unit vector from the aim point towards the satellite.
    pub look_from: Vec3,
    /// Unit vector of flight (rows increase along it).
    pub flight_dir: Vec3,
    /// Unit vector along the detector line (columns increase along it), ⟂ look_from.
    pub detector_dir: Vec3,
}

impl SensorModel {
    /// A camera imaging `width_px × height_px` pixels of about `gsd_m` centred on `aim_m`.
    pub fn new(
        width_px: usize,
        height_px: usize,
        gsd_m: f64,
        pointing: &Pointing,
        aim_m: Vec3,
    ) -> Self {
        let Pointing {
            altitude_m,
            off_nadir_deg,
            satellite_azimuth_deg,
            flight_heading_deg,
        } = *pointing;
        let satellite_elevation_deg = elevation_from_off_nadir_deg(off_nadir_deg, altitude_m);
        let (az, el) = (
            satellite_azimuth_deg.to_radians(),
            satellite_elevation_deg.to_radians(),
        );
        let look_from = [az.sin() * el.cos(), az.cos() * el.cos(), el.sin()];
        let heading = flight_heading_deg.to_radians();
        let flight_dir = [heading.sin(), heading.cos(), 0.0];
        let detector_dir = normalize(cross(look_from, flight_dir));
        let range = slant_range_m(satellite_elevation_deg, altitude_m);
        SensorModel {
            width_px,
            height_px,
            altitude_m,
            off_nadir_deg,
            satellite_azimuth_deg,
            satellite_elevation_deg,
            flight_heading_deg,
            aim_m,
            slant_range_m: range,
            ifov_rad: gsd_m / range,
            line_step_m: gsd_m,
            look_from,
            flight_dir,
            detector_dir,
        }
    }

    fn centre_position(&self) -> Vec3 {
        add_scaled(self.aim_m, self.look_from, self.slant_range_m)
    }

    /// Satellite position when image row coordinate `row` (continuous) is acquired.
    pub fn position(&self, row: f64) -> Vec3 {
        let offset = (row - self.height_px as f64 / 2.0) * self.line_step_m;
        add_scaled(self.centre_position(), self.flight_dir, offset)
    }

    /// The ray through pixel coordinate (col, row): origin on the orbit, unit direction.
    pub fn ray(&self, col: f64, row: f64) -> (Vec3, Vec3) {
        let x = (col - self.width_px as f64 / 2.0) * self.ifov_rad;
        let dir = normalize(add_scaled(
            [-self.look_from[0], -self.look_from[1], -self.look_from[2]],
            self.detector_dir,
            x,
        ));
        (self.position(row), dir)
    }

    /// Pixel coordinates (col, row) of a local point (exact, closed form).
    pub fn project_local(&self, p: Vec3) -> (f64, f64) {
        let normal = cross(self.look_from, self.detector_dir);
        let from_centre = [
            p[0] - self.centre_position()[0],
            p[1] - self.centre_position()[1],
            p[2] - self.centre_position()[2],
        ];
        let row_offset =
            dot(normal, from_centre) / (self.line_step_m * dot(normal, self.flight_dir));
        let row = self.height_px as f64 / 2.0 + row_offset;
        let s = self.position(row);
        let v = [p[0] - s[0], p[1] - s[1], p[2] - s[2]];
        let col = self.width_px as f64 / 2.0
            + dot(v, self.detector_dir) / (-dot(v, self.look_from) * self.ifov_rad);
        (col, row)
    }

    /// Where the ray through (col, row) meets the horizontal plane at height `z_m`.
    pub fn ground_point(&self, col: f64, row: f64, z_m: f64) -> Vec3 {
        let (o, d) = self.ray(col, row);
        let t = (z_m - o[2]) / d[2];
        add_scaled(o, d, t)
    }

    /// Local points of the image corners (and centre edges) on the plane at `z_m`.
    pub fn footprint(&self, z_m: f64) -> Vec<Vec3> {
        let (w, h) = (self.width_px as f64, self.height_px as f64);
        [
            (0.0, 0.0),
            (w, 0.0),
            (w, h),
            (0.0, h),
            (w / 2.0, 0.0),
            (w, h / 2.0),
            (w / 2.0, h),
            (0.0, h / 2.0),
        ]
        .iter()
        .map(|&(c, r)| self.ground_point(c, r, z_m))
        .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor() -> SensorModel {
        let pointing = Pointing {
            altitude_m: 694_000.0,
            off_nadir_deg: 24.0,
            satellite_azimuth_deg: 120.0,
            flight_heading_deg: 190.0,
        };
        SensorModel::new(1024, 900, 0.5, &pointing, [3.0, -4.0, 60.0])
    }

    #[test]
    fn projection_inverts_the_ray() {
        let s = sensor();
        for &(col, row) in &[(0.5, 0.5), (512.0, 450.0), (1023.5, 899.5), (100.2, 700.9)] {
            for &z in &[40.0, 60.0, 250.0] {
                let p = s.ground_point(col, row, z);
                let (c, r) = s.project_local(p);
                assert!(
                    (c - col).abs() < 1e-6 && (r - row).abs() < 1e-6,
                    "({col},{row},{z}) -> ({c},{r})"
                );
            }
        }
        let (c, r) = s.project_local(s.aim_m);
        assert!((c - 512.0).abs() < 1e-9 && (r - 450.0).abs() < 1e-9);
    }

    #[test]
    fn geometry_matches_the_requested_angles() {
        let s = sensor();
        assert!(s.satellite_elevation_deg > 62.0 && s.satellite_elevation_deg < 64.0);
        // A point raised by 100 m images where the ground point 100 m / tan(elevation)
        // further from the satellite does (to within the perspective of a 700 km range).
        let shift = 100.0 / s.satellite_elevation_deg.to_radians().tan();
        let az = s.satellite_azimuth_deg.to_radians();
        let away = [-shift * az.sin(), -shift * az.cos(), 60.0];
        let raised = s.project_local([0.0, 0.0, 160.0]);
        let ground_away = s.project_local(away);
        assert!((raised.0 - ground_away.0).hypot(raised.1 - ground_away.1) < 0.5);
        // The raised point's parallax is ~shift / gsd pixels (slightly less across the tilt).
        let ground = s.project_local([0.0, 0.0, 60.0]);
        let parallax = (raised.0 - ground.0).hypot(raised.1 - ground.1);
        assert!(
            parallax > 0.8 * shift / 0.5 && parallax < 1.05 * shift / 0.5,
            "parallax {parallax} px"
        );
    }
}
