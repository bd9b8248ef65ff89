//! Where a layer's heights come from. The server asks a [`TileSource`] for one tile at a
//! time, on a compute worker, and caches what it returns; sources know nothing about HTTP.
//!
//! Implementations: [`crate::raster_source::RasterSource`] (an existing DSM raster) and,
//! through the same trait, [`crate::pipeline_source::PipelineSource`] (the stereo pipeline
//! over a set of images).

use engine::image::Image;
use engine::tiles::{LonLatBounds, TileId, TileSize};
use thiserror::Error;

/// Heights of one tile on its EPSG:3857 pixel grid (row-major, NaN = no data), and a
/// per-pixel confidence in [0, 1] (NaN where there is no height).
#[derive(Debug, Clone)]
pub struct TileData {
    pub heights: Image<f32>,
    pub confidence: Image<f32>,
    /// Time per pipeline stage of this tile, for `/metrics` (empty for sources without stages).
    pub stage_timings: Vec<(engine::dsm::Stage, std::time::Duration)>,
}

impl TileData {
    /// Bytes held in memory, for cache weighting.
    pub fn size_bytes(&self) -> usize {
        (self.heights.len() + self.confidence.len()) * std::mem::size_of::<f32>()
    }
}

/// What a layer covers, at which detail, and which version of its data is served.
#[derive(Debug, Clone)]
pub struct SourceMetadata {
    pub bounds: LonLatBounds,
    /// Ground sample distance of the source data (m).
    pub native_gsd_m: f64,
    /// Lowest and highest height (m), when known.
    pub height_range_m: Option<(f32, f32)>,
    /// Changes whenever the source data or its processing settings change; part of every
    /// cache key, so a change never serves stale tiles.
    pub version: String,
    /// One line for `GET /layers`, e.g. "DSM raster dsm.tif (EPSG:32740, 0.50 m)".
    pub description: String,
}

/// A height sample at one position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointSample {
    pub height_m: f32,
    pub confidence: f32,
}

#[derive(Debug, Error)]
pub enum SourceError {
    #[error("{0}")]
    Input(String),
    #[error("computing tile {tile}: {message}")]
    Compute { tile: TileId, message: String },
}

/// A layer's data. Called from compute workers (never the async runtime), possibly from
/// several threads at once.
pub trait TileSource: Send + Sync {
    fn metadata(&self) -> &SourceMetadata;

    /// Lowest zoom computed from the source directly: tiles below it are built from their
    /// four children (see [`TileSource::zooms_from_children`]), never computed.
    fn min_compute_zoom(&self) -> u8 {
        0
    }

    /// Zooms below [`TileSource::min_compute_zoom`] built by down-sampling their children,
    /// recursively (n levels: a tile costs at most 4^n computed tiles).
    fn zooms_from_children(&self) -> u8 {
        0
    }

    /// Lowest zoom served: tiles below it are refused (404 naming it) rather than built at a
    /// cost out of proportion to their size.
    fn min_served_zoom(&self) -> u8 {
        self.min_compute_zoom()
            .saturating_sub(self.zooms_from_children())
    }

    /// Heights for `tile` at `size`; `Ok(None)` when the tile holds no data at all
    /// (served as 204 No Content).
    fn compute_tile(&self, tile: TileId, size: TileSize) -> Result<Option<TileData>, SourceError>;

    /// The images the layer's heights are computed from, at full resolution; none for a
    /// layer read from a DSM raster.
    fn images(&self) -> &[engine::dsm::InputImage] {
        &[]
    }

    /// The image values orthophoto tiles show black and white; `None` without images.
    fn image_display_range(&self) -> Option<(f32, f32)> {
        None
    }

    /// CUDA devices this source computes on (the compute pool gives each one worker).
    fn cuda_ordinals(&self) -> Vec<usize> {
        Vec::new()
    }

    /// [`TileSource::compute_tile`] on a compute pool worker's device (a source with one
    /// matcher per device uses the worker's; the default ignores it).
    fn compute_tile_on(
        &self,
        tile: TileId,
        size: TileSize,
        _device: &crate::compute::Device,
    ) -> Result<Option<TileData>, SourceError> {
        self.compute_tile(tile, size)
    }

    /// The tile whose data answers a point query at a position: the 256 px tile containing
    /// it at the zoom matching the native GSD (at least the lowest computed zoom), so that
    /// the server answers from its tile cache. `Ok(None)` outside the layer's bounds, and
    /// for sources that sample themselves in [`TileSource::point`] (a DSM raster reads its
    /// own pixels).
    fn point_tile(&self, lon_deg: f64, lat_deg: f64) -> Result<Option<TileId>, SourceError> {
        let meta = self.metadata();
        if !meta.bounds.contains(lon_deg, lat_deg) {
            return Ok(None);
        }
        let z = engine::tiles::grid::zoom_for_gsd(meta.native_gsd_m, lat_deg, 256)
            .map_err(|e| SourceError::Input(e.to_string()))?
            .max(self.min_compute_zoom());
        TileId::containing(lon_deg, lat_deg, z)
            .map(Some)
            .map_err(|e| SourceError::Input(e.to_string()))
    }

    /// Height and confidence at a position where [`TileSource::point_tile`] names no tile;
    /// `Ok(None)` where there is no data. Sources answering from tiles (the default) have
    /// none there: the position is outside them.
    fn point(&self, _lon_deg: f64, _lat_deg: f64) -> Result<Option<PointSample>, SourceError> {
        Ok(None)
    }
}

/// Bilinear height and confidence at a position inside `tile` (Standard size), from its
/// data; `Ok(None)` on nodata.
pub fn sample_tile(
    data: &TileData,
    tile: TileId,
    lon_deg: f64,
    lat_deg: f64,
) -> Result<Option<PointSample>, SourceError> {
    let grid = tile.pixel_grid(TileSize::Standard);
    let (x_m, y_m) = engine::tiles::grid::lonlat_to_mercator(lon_deg, lat_deg)
        .map_err(|e| SourceError::Input(e.to_string()))?;
    let col = (x_m - grid.origin_x_m) / grid.pixel_size_m - 0.5;
    let row = (grid.origin_y_m - y_m) / grid.pixel_size_m - 0.5;
    let height_m = bilinear(&data.heights, col, row);
    let confidence = bilinear(&data.confidence, col, row);
    Ok(height_m.map(|height_m| PointSample {
        height_m,
        confidence: confidence.unwrap_or(f32::NAN),
    }))
}

/// Bilinear value at fractional pixel-centre coordinates, skipping NaN neighbours.
pub fn bilinear(image: &Image<f32>, col: f64, row: f64) -> Option<f32> {
    image.bilinear(col, row)
}
