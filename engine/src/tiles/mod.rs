//! Web map tiles of heights: the WebMercatorQuad grid, GeoTIFF and RGB-PNG encodings,
//! hillshade and slope tiles, contour lines and their vector tiles, and resampling existing DSM rasters into tile grids.

pub mod contours;
pub mod geotiff;
pub mod grid;
pub mod hillshade;
pub mod mvt;
#[cfg(feature = "gis")]
pub mod resample;
pub mod slope;
pub mod terrain_rgb;

pub use grid::{LonLatBounds, PixelGrid, TileError, TileId, TileSize};
