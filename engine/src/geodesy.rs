//! WGS84 geodesy: geodetic (lon°, lat°, h m) ↔ ECEF ↔ local East-North-Up, UTM zone and
//! EPSG choice, and CRS transforms through PROJ (`engine::gis`).

/// WGS84 semi-major axis (m).
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// WGS84 first eccentricity squared.
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);

/// Geodetic WGS84 (lon°, lat°, ellipsoidal h m) → ECEF (m).
pub fn geodetic_to_ecef(lon_deg: f64, lat_deg: f64, h_m: f64) -> [f64; 3] {
    let (lon, lat) = (lon_deg.to_radians(), lat_deg.to_radians());
    let (sin_lat, cos_lat) = lat.sin_cos();
    let n = WGS84_A_M / (1.0 - WGS84_E2 * sin_lat * sin_lat).sqrt();
    [
        (n + h_m) * cos_lat * lon.cos(),
        (n + h_m) * cos_lat * lon.sin(),
        (n * (1.0 - WGS84_E2) + h_m) * sin_lat,
    ]
}

/// ECEF (m) → geodetic WGS84 (lon°, lat°, h m), by fixed-point iteration on the latitude
/// (converges to 1e-12° within a few iterations for any point above the Earth's centre
/// region), with a height formula that stays exact near the poles.
pub fn ecef_to_geodetic(p: [f64; 3]) -> (f64, f64, f64) {
    let [x, y, z] = p;
    let lon = y.atan2(x);
    let r = x.hypot(y);
    let mut lat = z.atan2(r * (1.0 - WGS84_E2));
    for _ in 0..20 {
        let sin_lat = lat.sin();
        let n = WGS84_A_M / (1.0 - WGS84_E2 * sin_lat * sin_lat).sqrt();
        let next = (z + WGS84_E2 * n * sin_lat).atan2(r);
        let converged = (next - lat).abs() < 1e-15;
        lat = next;
        if converged {
            break;
        }
    }
    let (sin_lat, cos_lat) = lat.sin_cos();
    let h = r * cos_lat + z * sin_lat - WGS84_A_M * (1.0 - WGS84_E2 * sin_lat * sin_lat).sqrt();
    (lon.to_degrees(), lat.to_degrees(), h)
}

/// Rows: the East, North and Up unit vectors (ECEF) at (lon°, lat°).
pub fn enu_basis(lon_deg: f64, lat_deg: f64) -> [[f64; 3]; 3] {
    let (sin_lon, cos_lon) = lon_deg.to_radians().sin_cos();
    let (sin_lat, cos_lat) = lat_deg.to_radians().sin_cos();
    [
        [-sin_lon, cos_lon, 0.0],
        [-sin_lat * cos_lon, -sin_lat * sin_lon, cos_lat],
        [cos_lat * cos_lon, cos_lat * sin_lon, sin_lat],
    ]
}

/// A local East-North-Up frame with its origin on a geodetic point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnuFrame {
    pub origin_ecef: [f64; 3],
    pub basis: [[f64; 3]; 3],
}

impl EnuFrame {
    pub fn new(lon_deg: f64, lat_deg: f64, h_m: f64) -> Self {
        Self {
            origin_ecef: geodetic_to_ecef(lon_deg, lat_deg, h_m),
            basis: enu_basis(lon_deg, lat_deg),
        }
    }

    pub fn ecef_to_enu(&self, p: [f64; 3]) -> [f64; 3] {
        let d = sub(p, self.origin_ecef);
        self.basis.map(|axis| dot3(axis, d))
    }

    /// Rotates an ECEF direction into ENU (no translation).
    pub fn ecef_direction_to_enu(&self, v: [f64; 3]) -> [f64; 3] {
        self.basis.map(|axis| dot3(axis, v))
    }

    pub fn enu_to_ecef(&self, enu: [f64; 3]) -> [f64; 3] {
        let b = &self.basis;
        let mut out = self.origin_ecef;
        for (i, o) in out.iter_mut().enumerate() {
            *o += b[0][i] * enu[0] + b[1][i] * enu[1] + b[2][i] * enu[2];
        }
        out
    }

    pub fn geodetic_to_enu(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> [f64; 3] {
        self.ecef_to_enu(geodetic_to_ecef(lon_deg, lat_deg, h_m))
    }

    pub fn enu_to_geodetic(&self, enu: [f64; 3]) -> (f64, f64, f64) {
        ecef_to_geodetic(self.enu_to_ecef(enu))
    }
}

pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn norm3(a: [f64; 3]) -> f64 {
    dot3(a, a).sqrt()
}

/// Metres per degree of longitude and of latitude on the WGS84 ellipsoid at `lat_deg`.
pub fn metres_per_degree(lat_deg: f64) -> (f64, f64) {
    let (sin_lat, cos_lat) = lat_deg.to_radians().sin_cos();
    let w2 = 1.0 - WGS84_E2 * sin_lat * sin_lat;
    let n = WGS84_A_M / w2.sqrt(); // prime vertical radius
    let m = WGS84_A_M * (1.0 - WGS84_E2) / (w2 * w2.sqrt()); // meridional radius
    let rad = std::f64::consts::PI / 180.0;
    (n * cos_lat * rad, m * rad)
}

/// The UTM zone (1–60) of a point, with the Norway (32V) and Svalbard (31X–37X) exceptions.
pub fn utm_zone(lon_deg: f64, lat_deg: f64) -> u8 {
    let lon = (lon_deg + 180.0).rem_euclid(360.0) - 180.0;
    if (56.0..64.0).contains(&lat_deg) && (3.0..12.0).contains(&lon) {
        return 32;
    }
    if (72.0..84.0).contains(&lat_deg) && (0.0..42.0).contains(&lon) {
        return match lon {
            l if l < 9.0 => 31,
            l if l < 21.0 => 33,
            l if l < 33.0 => 35,
            _ => 37,
        };
    }
    (((lon + 180.0) / 6.0).floor() as i64).clamp(0, 59) as u8 + 1
}

/// EPSG code of the WGS84 UTM zone of a point: 326zz north, 327zz south.
pub fn utm_epsg(lon_deg: f64, lat_deg: f64) -> u32 {
    let zone = u32::from(utm_zone(lon_deg, lat_deg));
    if lat_deg >= 0.0 {
        32600 + zone
    } else {
        32700 + zone
    }
}

/// EPSG:4326 longitude/latitude (WGS84 geographic).
pub const EPSG_WGS84: u32 = 4326;
/// Web Mercator, the CRS of web map tiles.
pub const EPSG_WEB_MERCATOR: u32 = 3857;

/// A PROJ transform between two EPSG codes, in (x = easting/lon, y = northing/lat) order.
#[cfg(feature = "gis")]
pub fn epsg_transform(
    from_epsg: u32,
    to_epsg: u32,
) -> Result<crate::gis::CrsTransform, crate::gis::GisError> {
    crate::gis::CrsTransform::new(&format!("EPSG:{from_epsg}"), &format!("EPSG:{to_epsg}"))
}

/// (lon°, lat°) → (EPSG code of its UTM zone, easting m, northing m), through PROJ.
#[cfg(feature = "gis")]
pub fn lonlat_to_utm(lon_deg: f64, lat_deg: f64) -> Result<(u32, f64, f64), crate::gis::GisError> {
    let epsg = utm_epsg(lon_deg, lat_deg);
    let (e, n) = epsg_transform(EPSG_WGS84, epsg)?.apply(lon_deg, lat_deg)?;
    Ok((epsg, e, n))
}

/// (lon°, lat°) → Web Mercator (EPSG:3857) metres, through PROJ.
#[cfg(feature = "gis")]
pub fn lonlat_to_web_mercator(
    lon_deg: f64,
    lat_deg: f64,
) -> Result<(f64, f64), crate::gis::GisError> {
    epsg_transform(EPSG_WGS84, EPSG_WEB_MERCATOR)?.apply(lon_deg, lat_deg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ecef_round_trip_is_exact_to_the_micrometre() {
        for &(lon, lat, h) in &[
            (55.7, -21.2, 1300.0),
            (5.37, 43.3, 80.0),
            (-179.9, 89.9, -50.0),
            (0.0, 0.0, 0.0),
            (120.0, -60.0, 8000.0),
        ] {
            let (lon2, lat2, h2) = ecef_to_geodetic(geodetic_to_ecef(lon, lat, h));
            assert!((lon2 - lon).abs() < 1e-11, "{lon} {lon2}");
            assert!((lat2 - lat).abs() < 1e-11, "{lat} {lat2}");
            assert!((h2 - h).abs() < 1e-6, "{h} {h2}");
        }
    }

    #[test]
    fn ecef_matches_known_values() {
        // Equator/prime meridian lies on the semi-major axis; the pole on the semi-minor.
        let p = geodetic_to_ecef(0.0, 0.0, 0.0);
        assert!((p[0] - WGS84_A_M).abs() < 1e-9 && p[1].abs() < 1e-9 && p[2].abs() < 1e-9);
        let b = WGS84_A_M * (1.0 - WGS84_F);
        let q = geodetic_to_ecef(0.0, 90.0, 0.0);
        assert!((q[2] - b).abs() < 1e-6, "{}", q[2]);
    }

    #[test]
    fn enu_axes_point_east_north_up() {
        let frame = EnuFrame::new(55.7, -21.2, 1000.0);
        let east = frame.geodetic_to_enu(55.7 + 1e-4, -21.2, 1000.0);
        let north = frame.geodetic_to_enu(55.7, -21.2 + 1e-4, 1000.0);
        let up = frame.geodetic_to_enu(55.7, -21.2, 1010.0);
        assert!(east[0] > 10.0 && east[1].abs() < 1e-3 && east[2].abs() < 1e-2);
        assert!(north[1] > 10.0 && north[0].abs() < 1e-6);
        assert!((up[2] - 10.0).abs() < 1e-9 && up[0].abs() < 1e-9);
        let back = frame.enu_to_geodetic(east);
        assert!((back.0 - (55.7 + 1e-4)).abs() < 1e-12 && (back.2 - 1000.0).abs() < 1e-6);
    }

    #[test]
    fn utm_zones_including_exceptions() {
        assert_eq!(utm_epsg(55.7, -21.2), 32740);
        assert_eq!(utm_epsg(5.37, 43.3), 32631);
        assert_eq!(utm_zone(-180.0, 0.0), 1);
        assert_eq!(utm_zone(179.99, 0.0), 60);
        assert_eq!(utm_zone(5.0, 60.0), 32); // Norway
        assert_eq!(utm_zone(10.0, 78.0), 33); // Svalbard
    }

    #[test]
    fn metres_per_degree_at_equator() {
        let (lon_m, lat_m) = metres_per_degree(0.0);
        assert!((lon_m - 111_319.49).abs() < 0.01, "{lon_m}");
        assert!((lat_m - 110_574.28).abs() < 0.01, "{lat_m}");
    }

    #[cfg(feature = "gis")]
    #[test]
    fn utm_through_proj_agrees_with_local_scale() {
        let (epsg, e0, n0) = lonlat_to_utm(55.7, -21.2).expect("PROJ");
        assert_eq!(epsg, 32740);
        let (_, e1, _) = lonlat_to_utm(55.7 + 1e-3, -21.2).expect("PROJ");
        let (_, _, n2) = lonlat_to_utm(55.7, -21.2 + 1e-3).expect("PROJ");
        let (lon_m, lat_m) = metres_per_degree(-21.2);
        // UTM scale factor within 0.1 % of 1 near the central meridian (57°E); the grid is
        // rotated from true north by < 0.5° here (cos > 0.9999).
        assert!(
            ((e1 - e0) / (lon_m * 1e-3) - 1.0).abs() < 1e-3,
            "{}",
            e1 - e0
        );
        assert!(
            ((n2 - n0) / (lat_m * 1e-3) - 1.0).abs() < 1e-3,
            "{}",
            n2 - n0
        );
        let (x, y) = lonlat_to_web_mercator(0.0, 0.0).expect("PROJ");
        assert!(x.abs() < 1e-6 && y.abs() < 1e-6);
    }
}
