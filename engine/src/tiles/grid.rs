//! WebMercatorQuad (OGC TMS, EPSG:3857) with XYZ addressing: tile bounds, lon/lat ↔ tile,
//! the tiles covering a bounding box, and the zoom whose resolution reaches a ground GSD.
//!
//! Tile (z, x, y): x grows east from the antimeridian, y grows south from the top
//! (≈ 85.0511° N), as in OSM/XYZ. Pixel centres lie half a pixel inside the tile bounds.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// WGS 84 semi-major axis, the sphere radius of Web Mercator (m).
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;
/// Half the width of the Web Mercator square (m): π·R.
pub const ORIGIN_SHIFT_M: f64 = std::f64::consts::PI * EARTH_RADIUS_M;
/// Web Mercator's latitude limit (degrees), where the square ends.
pub const MAX_LATITUDE_DEG: f64 = 85.051_128_779_806_59;
/// Highest zoom accepted; 2^30 tiles a side is already millimetric.
pub const MAX_ZOOM: u8 = 30;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum TileError {
    #[error("zoom {z} is out of range 0..={MAX_ZOOM}")]
    Zoom { z: u32 },
    #[error("tile column x={x} is out of range 0..{n} at zoom {z}")]
    Column { z: u8, x: u32, n: u64 },
    #[error("tile row y={y} is out of range 0..{n} at zoom {z}")]
    Row { z: u8, y: u32, n: u64 },
    #[error("tile size {size_px} px is not supported (256 or 512)")]
    Size { size_px: u32 },
    #[error("longitude {lon_deg} / latitude {lat_deg} is not a valid position (|lat| ≤ {MAX_LATITUDE_DEG:.4}°, |lon| ≤ 180°)")]
    Position { lon_deg: f64, lat_deg: f64 },
    #[error("bounding box [{west}, {south}, {east}, {north}] is empty or inverted")]
    Bbox {
        west: f64,
        south: f64,
        east: f64,
        north: f64,
    },
    #[error("ground sample distance {gsd_m} m is not a positive finite number")]
    Gsd { gsd_m: f64 },
}

/// A validated tile address in WebMercatorQuad.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TileId {
    pub z: u8,
    pub x: u32,
    pub y: u32,
}

/// Tile sizes: 256 px (standard) or 512 px (`@2x`), always covering the same ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TileSize {
    Standard,
    Retina,
}

impl TileSize {
    pub fn from_px(size_px: u32) -> Result<Self, TileError> {
        match size_px {
            256 => Ok(Self::Standard),
            512 => Ok(Self::Retina),
            _ => Err(TileError::Size { size_px }),
        }
    }

    pub fn px(self) -> usize {
        match self {
            Self::Standard => 256,
            Self::Retina => 512,
        }
    }
}

/// An axis-aligned rectangle in EPSG:3857 metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MercatorBounds {
    pub min_x_m: f64,
    pub min_y_m: f64,
    pub max_x_m: f64,
    pub max_y_m: f64,
}

/// A longitude/latitude rectangle (degrees, WGS 84): west, south, east, north.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LonLatBounds {
    pub west_deg: f64,
    pub south_deg: f64,
    pub east_deg: f64,
    pub north_deg: f64,
}

impl LonLatBounds {
    pub fn new(
        west_deg: f64,
        south_deg: f64,
        east_deg: f64,
        north_deg: f64,
    ) -> Result<Self, TileError> {
        let ok = [west_deg, south_deg, east_deg, north_deg]
            .iter()
            .all(|v| v.is_finite())
            && west_deg < east_deg
            && south_deg < north_deg;
        if !ok {
            return Err(TileError::Bbox {
                west: west_deg,
                south: south_deg,
                east: east_deg,
                north: north_deg,
            });
        }
        Ok(Self {
            west_deg,
            south_deg,
            east_deg,
            north_deg,
        })
    }

    pub fn intersects(&self, other: &LonLatBounds) -> bool {
        self.west_deg < other.east_deg
            && other.west_deg < self.east_deg
            && self.south_deg < other.north_deg
            && other.south_deg < self.north_deg
    }

    /// The common part of two boxes, None when they do not overlap.
    pub fn intersection(&self, other: &LonLatBounds) -> Option<LonLatBounds> {
        Self::new(
            self.west_deg.max(other.west_deg),
            self.south_deg.max(other.south_deg),
            self.east_deg.min(other.east_deg),
            self.north_deg.min(other.north_deg),
        )
        .ok()
    }

    pub fn contains(&self, lon_deg: f64, lat_deg: f64) -> bool {
        (self.west_deg..=self.east_deg).contains(&lon_deg)
            && (self.south_deg..=self.north_deg).contains(&lat_deg)
    }

    pub fn as_array(&self) -> [f64; 4] {
        [self.west_deg, self.south_deg, self.east_deg, self.north_deg]
    }
}

/// Number of tiles along one side at zoom `z`.
pub fn tiles_per_side(z: u8) -> u64 {
    1u64 << z
}

impl TileId {
    /// Validates z/x/y, naming the first coordinate that is out of range.
    pub fn new(z: u32, x: u32, y: u32) -> Result<Self, TileError> {
        if z > MAX_ZOOM as u32 {
            return Err(TileError::Zoom { z });
        }
        let z = z as u8;
        let n = tiles_per_side(z);
        if x as u64 >= n {
            return Err(TileError::Column { z, x, n });
        }
        if y as u64 >= n {
            return Err(TileError::Row { z, y, n });
        }
        Ok(Self { z, x, y })
    }

    /// The tile's extent in EPSG:3857 metres.
    pub fn bounds(&self) -> MercatorBounds {
        let size_m = tile_span_m(self.z);
        let min_x_m = -ORIGIN_SHIFT_M + self.x as f64 * size_m;
        let max_y_m = ORIGIN_SHIFT_M - self.y as f64 * size_m;
        MercatorBounds {
            min_x_m,
            min_y_m: max_y_m - size_m,
            max_x_m: min_x_m + size_m,
            max_y_m,
        }
    }

    /// The tile's extent in longitude/latitude.
    pub fn lonlat_bounds(&self) -> LonLatBounds {
        let b = self.bounds();
        let (west_deg, south_deg) = mercator_to_lonlat(b.min_x_m, b.min_y_m);
        let (east_deg, north_deg) = mercator_to_lonlat(b.max_x_m, b.max_y_m);
        LonLatBounds {
            west_deg,
            south_deg,
            east_deg,
            north_deg,
        }
    }

    /// The tile's pixel grid for a tile size.
    pub fn pixel_grid(&self, size: TileSize) -> PixelGrid {
        let b = self.bounds();
        let n = size.px();
        PixelGrid {
            origin_x_m: b.min_x_m,
            origin_y_m: b.max_y_m,
            pixel_size_m: (b.max_x_m - b.min_x_m) / n as f64,
            width: n,
            height: n,
        }
    }

    /// The tile containing a position at zoom `z`.
    pub fn containing(lon_deg: f64, lat_deg: f64, z: u8) -> Result<Self, TileError> {
        let (x_m, y_m) = lonlat_to_mercator(lon_deg, lat_deg)?;
        let (x, y) = mercator_to_tile_xy(x_m, y_m, z);
        TileId::new(z as u32, x, y)
    }

    /// The four children at zoom z + 1 (NW, NE, SW, SE).
    pub fn children(&self) -> Option<[TileId; 4]> {
        if self.z >= MAX_ZOOM {
            return None;
        }
        let (z, x, y) = (self.z + 1, self.x * 2, self.y * 2);
        Some([
            TileId { z, x, y },
            TileId { z, x: x + 1, y },
            TileId { z, x, y: y + 1 },
            TileId {
                z,
                x: x + 1,
                y: y + 1,
            },
        ])
    }
}

impl std::fmt::Display for TileId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}/{}", self.z, self.x, self.y)
    }
}

/// A north-up raster grid in EPSG:3857: pixel (col, row) covers
/// [origin_x + col·size, origin_x + (col+1)·size] × [origin_y − (row+1)·size, origin_y − row·size].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelGrid {
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    pub pixel_size_m: f64,
    pub width: usize,
    pub height: usize,
}

impl PixelGrid {
    /// The same grid as the rasteriser's [`crate::rasterize::GridSpec`] in EPSG:3857.
    pub fn grid_spec(&self) -> crate::rasterize::GridSpec {
        crate::rasterize::GridSpec {
            crs: "EPSG:3857".into(),
            origin_x: self.origin_x_m,
            origin_y: self.origin_y_m,
            pixel_size_m: self.pixel_size_m,
            width: self.width,
            height: self.height,
        }
    }

    /// EPSG:3857 coordinates of the centre of pixel (col, row).
    pub fn pixel_centre(&self, col: usize, row: usize) -> (f64, f64) {
        (
            self.origin_x_m + (col as f64 + 0.5) * self.pixel_size_m,
            self.origin_y_m - (row as f64 + 0.5) * self.pixel_size_m,
        )
    }

    /// GDAL geotransform of this grid.
    pub fn geo_transform(&self) -> [f64; 6] {
        [
            self.origin_x_m,
            self.pixel_size_m,
            0.0,
            self.origin_y_m,
            0.0,
            -self.pixel_size_m,
        ]
    }
}

/// Width of one tile (m, EPSG:3857) at zoom `z`.
pub fn tile_span_m(z: u8) -> f64 {
    2.0 * ORIGIN_SHIFT_M / tiles_per_side(z) as f64
}

/// EPSG:3857 metres per pixel at zoom `z` for a tile size (at the equator; the ground
/// resolution at latitude φ is this times cos φ).
pub fn resolution_m(z: u8, tile_px: usize) -> f64 {
    tile_span_m(z) / tile_px as f64
}

/// The smallest zoom whose ground resolution at `lat_deg` is at least as fine as `gsd_m`,
/// i.e. where tile pixels reach the imagery's GSD.
pub fn zoom_for_gsd(gsd_m: f64, lat_deg: f64, tile_px: usize) -> Result<u8, TileError> {
    if !(gsd_m.is_finite() && gsd_m > 0.0) {
        return Err(TileError::Gsd { gsd_m });
    }
    let scale = lat_deg.to_radians().cos().max(1e-9);
    let equator_gsd_m = gsd_m / scale;
    let z = (resolution_m(0, tile_px) / equator_gsd_m).log2().ceil();
    Ok(z.clamp(0.0, MAX_ZOOM as f64) as u8)
}

pub fn lonlat_to_mercator(lon_deg: f64, lat_deg: f64) -> Result<(f64, f64), TileError> {
    if !(lon_deg.is_finite()
        && lat_deg.is_finite()
        && lon_deg.abs() <= 180.0
        && lat_deg.abs() <= MAX_LATITUDE_DEG)
    {
        return Err(TileError::Position { lon_deg, lat_deg });
    }
    let x_m = EARTH_RADIUS_M * lon_deg.to_radians();
    let y_m = EARTH_RADIUS_M
        * (std::f64::consts::FRAC_PI_4 + lat_deg.to_radians() / 2.0)
            .tan()
            .ln();
    Ok((x_m, y_m))
}

pub fn mercator_to_lonlat(x_m: f64, y_m: f64) -> (f64, f64) {
    let lon_deg = (x_m / EARTH_RADIUS_M).to_degrees();
    let lat_deg =
        (2.0 * (y_m / EARTH_RADIUS_M).exp().atan() - std::f64::consts::FRAC_PI_2).to_degrees();
    (lon_deg, lat_deg)
}

/// The (x, y) tile indices containing a Web Mercator point, clamped to the grid.
fn mercator_to_tile_xy(x_m: f64, y_m: f64, z: u8) -> (u32, u32) {
    let n = tiles_per_side(z) as f64;
    let span = 2.0 * ORIGIN_SHIFT_M;
    let fx = ((x_m + ORIGIN_SHIFT_M) / span * n)
        .floor()
        .clamp(0.0, n - 1.0);
    let fy = ((ORIGIN_SHIFT_M - y_m) / span * n)
        .floor()
        .clamp(0.0, n - 1.0);
    (fx as u32, fy as u32)
}

/// The inclusive ranges of tile columns and rows covering a lon/lat box at zoom `z`
/// (latitudes beyond Web Mercator's limit are clamped to it).
pub fn tile_range(
    bounds: &LonLatBounds,
    z: u8,
) -> Result<(std::ops::RangeInclusive<u32>, std::ops::RangeInclusive<u32>), TileError> {
    if z > MAX_ZOOM {
        return Err(TileError::Zoom { z: z as u32 });
    }
    let clamp_lat = |v: f64| v.clamp(-MAX_LATITUDE_DEG, MAX_LATITUDE_DEG);
    let clamp_lon = |v: f64| v.clamp(-180.0, 180.0);
    let (x0, y0) = lonlat_to_mercator(clamp_lon(bounds.west_deg), clamp_lat(bounds.north_deg))?;
    let (x1, y1) = lonlat_to_mercator(clamp_lon(bounds.east_deg), clamp_lat(bounds.south_deg))?;
    let (tx0, ty0) = mercator_to_tile_xy(x0, y0, z);
    // The east/south edges are exclusive: a box ending exactly on a tile edge does not
    // reach into the next tile.
    let eps = tile_span_m(z) * 1e-9;
    let (tx1, ty1) = mercator_to_tile_xy(x1 - eps, y1 + eps, z);
    Ok((tx0..=tx1.max(tx0), ty0..=ty1.max(ty0)))
}

/// All tiles covering a lon/lat box at zoom `z`, row by row.
pub fn tiles_covering(bounds: &LonLatBounds, z: u8) -> Result<Vec<TileId>, TileError> {
    let (xs, ys) = tile_range(bounds, z)?;
    Ok(ys
        .flat_map(|y| xs.clone().map(move |x| TileId { z, x, y }))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_tile_spans_the_mercator_square() {
        let b = TileId::new(0, 0, 0).unwrap().bounds();
        assert!((b.min_x_m + 20_037_508.342_789_244).abs() < 1e-6);
        assert!((b.max_y_m - 20_037_508.342_789_244).abs() < 1e-6);
        let ll = TileId::new(0, 0, 0).unwrap().lonlat_bounds();
        assert!((ll.north_deg - MAX_LATITUDE_DEG).abs() < 1e-9);
        assert!((ll.west_deg + 180.0).abs() < 1e-9);
    }

    #[test]
    fn lonlat_round_trips_through_mercator() {
        for &(lon, lat) in &[(55.45, -20.9), (-122.4, 37.8), (0.0, 0.0), (179.9, -84.0)] {
            let (x, y) = lonlat_to_mercator(lon, lat).unwrap();
            let (lon2, lat2) = mercator_to_lonlat(x, y);
            assert!((lon - lon2).abs() < 1e-9 && (lat - lat2).abs() < 1e-9);
        }
    }

    #[test]
    fn containing_tile_holds_the_point() {
        // OSM's tile for Null Island's NE quadrant at z=1 is (1, 0).
        assert_eq!(
            TileId::containing(1.0, 1.0, 1).unwrap(),
            TileId { z: 1, x: 1, y: 0 }
        );
        let t = TileId::containing(55.45, -20.9, 15).unwrap();
        assert!(t.lonlat_bounds().contains(55.45, -20.9));
    }

    #[test]
    fn invalid_addresses_name_the_coordinate() {
        assert_eq!(TileId::new(31, 0, 0), Err(TileError::Zoom { z: 31 }));
        assert_eq!(
            TileId::new(2, 4, 0),
            Err(TileError::Column { z: 2, x: 4, n: 4 })
        );
        assert_eq!(
            TileId::new(2, 0, 4),
            Err(TileError::Row { z: 2, y: 4, n: 4 })
        );
        assert!(TileError::Row { z: 2, y: 4, n: 4 }
            .to_string()
            .contains("y=4"));
        assert!(lonlat_to_mercator(0.0, 89.0).is_err());
        assert!(TileSize::from_px(300).is_err());
    }

    #[test]
    fn covering_tiles_partition_the_box() {
        let bbox = LonLatBounds::new(55.40, -20.95, 55.50, -20.85).unwrap();
        let tiles = tiles_covering(&bbox, 14).unwrap();
        assert!(!tiles.is_empty());
        for t in &tiles {
            assert!(t.lonlat_bounds().intersects(&bbox), "{t}");
        }
        // Every corner of the box is in one of the tiles.
        for (lon, lat) in [(55.40, -20.95), (55.4999, -20.85), (55.45, -20.9)] {
            let t = TileId::containing(lon, lat, 14).unwrap();
            assert!(tiles.contains(&t), "{t}");
        }
    }

    #[test]
    fn zoom_for_gsd_is_first_zoom_at_least_as_fine() {
        let lat = -21.0_f64;
        let z = zoom_for_gsd(0.5, lat, 256).unwrap();
        let ground = |z: u8| resolution_m(z, 256) * lat.to_radians().cos();
        assert!(ground(z) <= 0.5 && ground(z - 1) > 0.5, "z={z}");
        assert!(zoom_for_gsd(0.0, 0.0, 256).is_err());
    }

    #[test]
    fn pixel_grid_centres_are_half_a_pixel_inside() {
        let t = TileId::new(3, 2, 5).unwrap();
        let g = t.pixel_grid(TileSize::Retina);
        let b = t.bounds();
        let (x, y) = g.pixel_centre(0, 0);
        assert!((x - b.min_x_m - g.pixel_size_m / 2.0).abs() < 1e-6);
        assert!((b.max_y_m - y - g.pixel_size_m / 2.0).abs() < 1e-6);
        assert_eq!(g.width, 512);
    }
}
