//! WebMercatorQuad tile arithmetic for the dataset layout (EPSG:3857, 256 px tiles).
//!
//! Kept here rather than taken from the engine so the plugin, which GDAL loads into every
//! process, links neither libtorch nor the engine's other native dependencies.

use std::f64::consts::PI;

pub const TILE_SIZE_PX: usize = 256;
/// Half the width of the WebMercator square, metres.
pub const ORIGIN_SHIFT_M: f64 = 20_037_508.342_789_244;
/// The coarsest overview is the first zoom where the layer spans at most this many tiles
/// each way (a small layer straddling a tile corner needs 2 at every zoom).
const COARSEST_OVERVIEW_TILES: u32 = 2;

/// Inclusive range of tile columns and rows at one zoom.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileRange {
    pub zoom: u32,
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl TileRange {
    pub fn tiles_x(&self) -> u32 {
        self.x1 - self.x0 + 1
    }

    pub fn tiles_y(&self) -> u32 {
        self.y1 - self.y0 + 1
    }

    /// The same area one zoom finer.
    fn child(&self) -> TileRange {
        TileRange {
            zoom: self.zoom + 1,
            x0: self.x0 * 2,
            y0: self.y0 * 2,
            x1: self.x1 * 2 + 1,
            y1: self.y1 * 2 + 1,
        }
    }
}

/// Tile column/row containing a lon/lat at a zoom.
pub fn tile_of(lon_deg: f64, lat_deg: f64, zoom: u32) -> (u32, u32) {
    let n = f64::from(1u32 << zoom);
    let lat = lat_deg.clamp(-85.051_128_78, 85.051_128_78).to_radians();
    let x = ((lon_deg + 180.0) / 360.0 * n).floor();
    let y = ((1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / PI) / 2.0 * n).floor();
    let max = n - 1.0;
    (x.clamp(0.0, max) as u32, y.clamp(0.0, max) as u32)
}

/// Tiles covering a lon/lat bounding box `[west, south, east, north]` at a zoom.
pub fn covering_range(bounds: [f64; 4], zoom: u32) -> TileRange {
    let (x0, y0) = tile_of(bounds[0], bounds[3], zoom);
    let (x1, y1) = tile_of(bounds[2], bounds[1], zoom);
    TileRange {
        zoom,
        x0,
        y0,
        x1,
        y1,
    }
}

/// Metres per pixel (EPSG:3857 units) at a zoom.
pub fn resolution_m(zoom: u32) -> f64 {
    2.0 * ORIGIN_SHIFT_M / (TILE_SIZE_PX as f64 * f64::from(1u32 << zoom))
}

/// How the dataset maps onto tiles: the full-resolution level and its overviews.
///
/// Every level covers exactly the same area, aligned to the tiles of the coarsest one, so
/// GDAL's overview arithmetic (a plain size ratio) is exact.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetLayout {
    /// Finest first: `levels[0]` is the max zoom, the last is the coarsest overview.
    pub levels: Vec<TileRange>,
}

impl DatasetLayout {
    /// Overviews go down from `max_zoom` until the layer spans at most 2×2 tiles, but not
    /// below `min_zoom`.
    pub fn new(bounds: [f64; 4], min_zoom: u32, max_zoom: u32) -> Self {
        let mut coarsest = min_zoom.min(max_zoom);
        for zoom in (min_zoom..=max_zoom).rev() {
            let range = covering_range(bounds, zoom);
            coarsest = zoom;
            if range.tiles_x() <= COARSEST_OVERVIEW_TILES
                && range.tiles_y() <= COARSEST_OVERVIEW_TILES
            {
                break;
            }
        }
        let mut levels = vec![covering_range(bounds, coarsest)];
        while levels.last().is_some_and(|l| l.zoom < max_zoom) {
            let finer = levels.last().map(TileRange::child).unwrap_or(levels[0]);
            levels.push(finer);
        }
        levels.reverse();
        Self { levels }
    }

    pub fn full(&self) -> &TileRange {
        &self.levels[0]
    }

    /// Raster size in pixels of a level.
    pub fn size_px(&self, level: usize) -> (usize, usize) {
        let range = &self.levels[level];
        (
            range.tiles_x() as usize * TILE_SIZE_PX,
            range.tiles_y() as usize * TILE_SIZE_PX,
        )
    }

    /// GDAL geotransform of the full-resolution level.
    pub fn geotransform(&self) -> [f64; 6] {
        let full = self.full();
        let res = resolution_m(full.zoom);
        let tile_m = res * TILE_SIZE_PX as f64;
        let west = -ORIGIN_SHIFT_M + f64::from(full.x0) * tile_m;
        let north = ORIGIN_SHIFT_M - f64::from(full.y0) * tile_m;
        [west, res, 0.0, north, 0.0, -res]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tile_of_known_points() {
        assert_eq!(tile_of(0.0, 0.0, 1), (1, 1));
        assert_eq!(tile_of(-180.0, 85.0, 3), (0, 0));
        // Paris, zoom 10 (standard XYZ reference: 518/352).
        assert_eq!(tile_of(2.3522, 48.8566, 10), (518, 352));
    }

    #[test]
    fn layout_levels_cover_the_same_area() {
        let bounds = [55.44, -21.01, 55.46, -20.99];
        let layout = DatasetLayout::new(bounds, 0, 18);
        assert_eq!(layout.full().zoom, 18);
        let coarsest = layout.levels.last().unwrap();
        assert!(
            coarsest.tiles_x() <= 2 && coarsest.tiles_y() <= 2,
            "{coarsest:?}"
        );
        let (w0, h0) = layout.size_px(0);
        for (i, level) in layout.levels.iter().enumerate() {
            let (w, h) = layout.size_px(i);
            let scale = 1usize << (18 - level.zoom);
            assert_eq!((w * scale, h * scale), (w0, h0), "level {i} misaligned");
        }
        // The bounds lie inside the full-resolution extent.
        let full = covering_range(bounds, 18);
        let f = layout.full();
        assert!(f.x0 <= full.x0 && f.y0 <= full.y0 && f.x1 >= full.x1 && f.y1 >= full.y1);
    }

    #[test]
    fn geotransform_matches_tile_origin() {
        let layout = DatasetLayout::new([0.0, 0.0, 0.0, 0.0], 1, 1);
        let gt = layout.geotransform();
        assert!((gt[1] - resolution_m(1)).abs() < 1e-9);
        let full = layout.full();
        assert_eq!((full.x0, full.y0), (1, 1));
        assert!(gt[0].abs() < 1e-6 && gt[3].abs() < 1e-6, "{gt:?}");
    }
}
