//! Tiles on demand: an in-memory cache of encoded tiles (moka, weighted by bytes) over a
//! disk cache, over the layer's source computing on the compute pool. Concurrent requests
//! for the same missing tile share one computation (moka runs one initialiser per key and
//! the others wait for it); heights are cached apart from encodings so a `.png` and a `.tif`
//! of the same tile cost one computation.

use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use engine::gis::{Geoid, HeightReference};
use engine::tiles::geotiff::{encode_geotiff, TiffCompression, TileBand};
use engine::tiles::hillshade::{encode_hillshade_png, hillshade_lit, Lighting};
use engine::tiles::slope::{aspect_deg, encode_slope_png, slope_deg};
use engine::tiles::terrain_rgb::{encode_png, RgbEncoding};
use engine::tiles::{TileId, TileSize};
use moka::future::Cache;
use thiserror::Error;

use crate::compute::{ComputeError, ComputePool, Priority};
use crate::layer::Layer;
use crate::metrics::{Metrics, TileOutcome};
use crate::source::TileData;

/// Encodings a tile is served in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TileFormat {
    GeoTiff,
    TerrainRgb,
    Terrarium,
    /// Grey hillshade for display, not heights.
    Hillshade,
    /// Slope coloured for display.
    Slope,
    /// Slope in degrees, Float32 GeoTIFF.
    SlopeTiff,
    /// Aspect in degrees from north, Float32 GeoTIFF.
    AspectTiff,
    /// The heights' confidence (0–1), Float32 GeoTIFF.
    ConfidenceTiff,
    /// The layer's images laid on the tile's heights: a grey true orthophoto, for display.
    Ortho,
}

impl TileFormat {
    /// File suffix in URLs and the disk cache.
    pub fn suffix(self) -> &'static str {
        match self {
            Self::GeoTiff => "tif",
            Self::TerrainRgb => "png",
            Self::Terrarium => "terrarium.png",
            Self::Hillshade => "hillshade.png",
            Self::Slope => "slope.png",
            Self::SlopeTiff => "slope.tif",
            Self::AspectTiff => "aspect.tif",
            Self::ConfidenceTiff => "confidence.tif",
            Self::Ortho => "ortho.png",
        }
    }

    pub fn content_type(self) -> &'static str {
        match self {
            Self::GeoTiff | Self::SlopeTiff | Self::AspectTiff | Self::ConfidenceTiff => {
                "image/tiff; application=geotiff"
            }
            Self::TerrainRgb | Self::Terrarium | Self::Hillshade | Self::Slope | Self::Ortho => {
                "image/png"
            }
        }
    }

    /// Whether the encoding shows the surface's shape from its 3×3 gradients, computed with
    /// a ring of the neighbouring tiles' heights.
    fn is_relief(self) -> bool {
        matches!(
            self,
            Self::Hillshade | Self::Slope | Self::SlopeTiff | Self::AspectTiff
        )
    }

    /// The height reference the encoding depends on: a hillshade, a slope or a confidence
    /// is the same from either (the geoid is flat over a tile), so it is computed and cached
    /// once.
    fn encoded_reference(self, heights: HeightReference) -> HeightReference {
        if self.is_relief() || matches!(self, Self::ConfidenceTiff | Self::Ortho) {
            HeightReference::Ellipsoid
        } else {
            heights
        }
    }

    /// Splits the last URL segment, e.g. `"12@2x.terrarium.png"` → (`"12"`, Retina, Terrarium).
    pub fn parse_segment(segment: &str) -> Option<(&str, TileSize, TileFormat)> {
        let (stem, format) = if let Some(s) = segment.strip_suffix(".terrarium.png") {
            (s, Self::Terrarium)
        } else if let Some(s) = segment.strip_suffix(".hillshade.png") {
            (s, Self::Hillshade)
        } else if let Some(s) = segment.strip_suffix(".slope.png") {
            (s, Self::Slope)
        } else if let Some(s) = segment.strip_suffix(".slope.tif") {
            (s, Self::SlopeTiff)
        } else if let Some(s) = segment.strip_suffix(".aspect.tif") {
            (s, Self::AspectTiff)
        } else if let Some(s) = segment.strip_suffix(".confidence.tif") {
            (s, Self::ConfidenceTiff)
        } else if let Some(s) = segment.strip_suffix(".ortho.png") {
            (s, Self::Ortho)
        } else if let Some(s) = segment.strip_suffix(".png") {
            (s, Self::TerrainRgb)
        } else if let Some(s) = segment.strip_suffix(".tif") {
            (s, Self::GeoTiff)
        } else {
            return None;
        };
        match stem.strip_suffix("@2x") {
            Some(y) => Some((y, TileSize::Retina, format)),
            None => Some((stem, TileSize::Standard, format)),
        }
    }
}

/// How a tile is to be encoded: the format, the heights' reference and (hillshades) the
/// lighting.
#[derive(Debug, Clone, Copy)]
pub struct TileEncoding {
    pub format: TileFormat,
    pub heights: HeightReference,
    pub lighting: LightingKey,
}

/// A hillshade's lighting as a cache key: sun azimuth and altitude in hundredths of a
/// degree, the z factor in thousandths (what a tile is computed with, so equal keys give
/// equal tiles).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LightingKey {
    azimuth_centideg: u32,
    altitude_centideg: u32,
    z_factor_milli: u32,
}

impl Default for LightingKey {
    fn default() -> Self {
        Self::new(None, None, None).expect("the default lighting is valid")
    }
}

impl LightingKey {
    /// Largest vertical exaggeration accepted.
    pub const MAX_Z_FACTOR: f64 = 10_000.0;

    /// From a request's values (the defaults where absent), or what is wrong with them.
    pub fn new(
        azimuth_deg: Option<f64>,
        altitude_deg: Option<f64>,
        z_factor: Option<f64>,
    ) -> Result<Self, String> {
        let default = Lighting::default();
        let azimuth = azimuth_deg.unwrap_or(default.azimuth_deg);
        let altitude = altitude_deg.unwrap_or(default.altitude_deg);
        let z = z_factor.unwrap_or(default.z_factor);
        if !(0.0..=360.0).contains(&azimuth) {
            return Err(format!("azimuth_deg {azimuth} is not within 0 to 360"));
        }
        if !(0.0..=90.0).contains(&altitude) {
            return Err(format!("altitude_deg {altitude} is not within 0 to 90"));
        }
        if !(0.001..=Self::MAX_Z_FACTOR).contains(&z) {
            return Err(format!(
                "z_factor {z} is not within 0.001 to {}",
                Self::MAX_Z_FACTOR
            ));
        }
        Ok(Self {
            azimuth_centideg: (azimuth * 100.0).round() as u32,
            altitude_centideg: (altitude * 100.0).round() as u32,
            z_factor_milli: (z * 1000.0).round() as u32,
        })
    }

    pub fn lighting(self) -> Lighting {
        Lighting {
            azimuth_deg: f64::from(self.azimuth_centideg) / 100.0,
            altitude_deg: f64::from(self.altitude_centideg) / 100.0,
            z_factor: f64::from(self.z_factor_milli) / 1000.0,
        }
    }

    /// In entity tags and disk-cache names: "" for the default lighting.
    fn suffix(self) -> String {
        if self == Self::default() {
            return String::new();
        }
        format!(
            ".az{}.alt{}.z{}",
            self.azimuth_centideg, self.altitude_centideg, self.z_factor_milli
        )
    }
}

#[derive(Debug, Clone, Error)]
pub enum TileServiceError {
    #[error("the server is busy: {0}")]
    Busy(String),
    #[error("{0}")]
    Failed(String),
}

impl From<ComputeError> for TileServiceError {
    fn from(e: ComputeError) -> Self {
        match e {
            ComputeError::QueueFull { .. } | ComputeError::ShuttingDown => {
                Self::Busy(e.to_string())
            }
            ComputeError::Panicked(_) => Self::Failed(e.to_string()),
        }
    }
}

fn unwrap_shared(e: Arc<TileServiceError>) -> TileServiceError {
    Arc::try_unwrap(e).unwrap_or_else(|shared| (*shared).clone())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct DataKey {
    layer: usize,
    tile: TileId,
    size: TileSize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct TileKey {
    data: DataKey,
    format: TileFormat,
    /// The data are ellipsoidal; geoid heights are converted when encoding.
    heights: HeightReference,
    /// A hillshade's lighting (the default for other encodings).
    lighting: LightingKey,
}

/// An encoded tile (None: no data there) and its entity tag.
#[derive(Debug)]
pub struct TileBody {
    pub bytes: Option<Bytes>,
    pub etag: String,
    /// `etag` as a header value, built once.
    pub etag_header: Option<axum::http::HeaderValue>,
}

impl TileBody {
    fn new(bytes: Option<Bytes>, etag: String) -> Self {
        let etag_header = axum::http::HeaderValue::from_str(&etag).ok();
        Self {
            bytes,
            etag,
            etag_header,
        }
    }
}

pub struct CacheSettings {
    pub memory_bytes: u64,
    pub disk_dir: Option<PathBuf>,
}

pub struct TileService {
    pub layers: Vec<Arc<Layer>>,
    pub pool: ComputePool,
    pub metrics: Arc<Metrics>,
    encoded: Cache<TileKey, Arc<TileBody>>,
    data: Cache<DataKey, Arc<Option<TileData>>>,
    disk_dir: Option<PathBuf>,
}

impl TileService {
    pub fn new(
        layers: Vec<Layer>,
        pool: ComputePool,
        metrics: Arc<Metrics>,
        settings: CacheSettings,
    ) -> Self {
        // Encoded tiles are what most requests need; heights are kept for re-encoding.
        let encoded_bytes = settings.memory_bytes / 4 * 3;
        let data_bytes = settings.memory_bytes - encoded_bytes;
        let encoded = Cache::builder()
            .max_capacity(encoded_bytes.max(1))
            .weigher(|_k, v: &Arc<TileBody>| {
                (v.bytes.as_ref().map_or(0, |b| b.len()) + v.etag.len() + 96).min(u32::MAX as usize)
                    as u32
            })
            .build();
        let data = Cache::builder()
            .max_capacity(data_bytes.max(1))
            .weigher(|_k, v: &Arc<Option<TileData>>| {
                (v.as_ref().as_ref().map_or(0, TileData::size_bytes) + 96).min(u32::MAX as usize)
                    as u32
            })
            .build();
        Self {
            layers: layers.into_iter().map(Arc::new).collect(),
            pool,
            metrics,
            encoded,
            data,
            disk_dir: settings.disk_dir,
        }
    }

    pub fn layer_index(&self, name: &str) -> Option<usize> {
        self.layers.iter().position(|l| l.name == name)
    }

    /// Bytes held by both in-memory caches.
    pub fn memory_bytes(&self) -> u64 {
        self.encoded.weighted_size() + self.data.weighted_size()
    }

    fn etag(layer: &Layer, key: &TileKey) -> String {
        let t = key.data.tile;
        format!(
            "\"{}-{}-{}-{}-{}-{}{}{}\"",
            layer.cache_version,
            t.z,
            t.x,
            t.y,
            key.data.size.px(),
            key.format.suffix(),
            heights_suffix(key.heights),
            key.lighting.suffix()
        )
    }

    fn disk_path(&self, layer: &Layer, key: &TileKey) -> Option<PathBuf> {
        let t = key.data.tile;
        let retina = if key.data.size == TileSize::Retina {
            "@2x"
        } else {
            ""
        };
        self.disk_dir.as_ref().map(|dir| {
            dir.join(&layer.name)
                .join(&layer.cache_version)
                .join(t.z.to_string())
                .join(t.x.to_string())
                .join(format!(
                    "{}{retina}{}{}.{}",
                    t.y,
                    heights_suffix(key.heights),
                    key.lighting.suffix(),
                    key.format.suffix()
                ))
        })
    }

    /// The encoded tile, from memory, disk, or computed now.
    pub async fn tile(
        &self,
        layer_index: usize,
        tile: TileId,
        size: TileSize,
        encoding: TileEncoding,
        priority: Priority,
    ) -> Result<Arc<TileBody>, TileServiceError> {
        let TileEncoding {
            format,
            heights,
            lighting,
        } = encoding;
        let key = TileKey {
            data: DataKey {
                layer: layer_index,
                tile,
                size,
            },
            format,
            heights: format.encoded_reference(heights),
            lighting: if format == TileFormat::Hillshade {
                lighting
            } else {
                LightingKey::default()
            },
        };
        // Fast path for cached tiles: a plain lookup, no initialiser future.
        if let Some(body) = self.encoded.get(&key).await {
            self.metrics.tile(tile.z, TileOutcome::MemoryHit);
            return Ok(body);
        }
        let entry = self
            .encoded
            .entry(key)
            .or_try_insert_with(self.load_or_compute(key, priority))
            .await
            .map_err(unwrap_shared)?;
        if !entry.is_fresh() {
            self.metrics.tile(tile.z, TileOutcome::MemoryHit);
        }
        Ok(entry.into_value())
    }

    async fn load_or_compute(
        &self,
        key: TileKey,
        priority: Priority,
    ) -> Result<Arc<TileBody>, TileServiceError> {
        let layer = self.layers[key.data.layer].clone();
        let etag = Self::etag(&layer, &key);
        let path = self.disk_path(&layer, &key);
        if let Some(path) = &path {
            if let Ok(bytes) = tokio::fs::read(path).await {
                self.metrics.tile(key.data.tile.z, TileOutcome::DiskHit);
                let bytes = (!bytes.is_empty()).then(|| Bytes::from(bytes));
                return Ok(Arc::new(TileBody::new(bytes, etag)));
            }
        }
        self.metrics.tile(key.data.tile.z, TileOutcome::Miss);
        let data = self.tile_data(key.data, priority).await?;
        let bytes = match data.as_ref() {
            None => None,
            Some(centre) if key.format == TileFormat::Ortho => {
                let started = Instant::now();
                let bytes = self.encode_ortho(key.data, centre, priority).await?;
                self.metrics.encoded(started.elapsed().as_micros() as u64);
                Some(Bytes::from(bytes))
            }
            Some(centre) if key.format.is_relief() => {
                let started = Instant::now();
                let bytes = self
                    .encode_relief(key.data, centre, (key.format, key.lighting), priority)
                    .await?;
                self.metrics.encoded(started.elapsed().as_micros() as u64);
                Some(Bytes::from(bytes))
            }
            Some(_) => {
                let started = Instant::now();
                let tile = key.data.tile;
                let size = key.data.size;
                let nodata = layer.nodata_height_m;
                let format = key.format;
                let heights = key.heights;
                let data = data.clone();
                let encoded = tokio::task::spawn_blocking(move || {
                    let data = data.as_ref().as_ref();
                    let converted = match data {
                        Some(d) => in_reference(d, tile, size, heights)?,
                        None => None,
                    };
                    encode(
                        converted.as_ref().or(data),
                        tile,
                        size,
                        format,
                        heights,
                        nodata,
                    )
                })
                .await
                .map_err(|e| TileServiceError::Failed(format!("encoding tile {tile}: {e}")))??;
                self.metrics.encoded(started.elapsed().as_micros() as u64);
                Some(Bytes::from(encoded))
            }
        };
        if let Some(path) = path {
            let contents = bytes.clone().unwrap_or_default();
            let written = tokio::task::spawn_blocking(move || {
                if let Some(dir) = path.parent() {
                    std::fs::create_dir_all(dir)?;
                }
                crate::write_atomically(&path, &contents)
            })
            .await;
            if let Ok(Err(e)) | Err(e) = written.map_err(std::io::Error::other) {
                tracing::warn!("disk cache write failed: {e}");
            }
        }
        Ok(Arc::new(TileBody::new(bytes, etag)))
    }

    /// The tile's hillshade or slope, computed with a one-pixel ring of its eight
    /// neighbours' heights (through the caches) so that adjacent tiles join without a seam.
    async fn encode_relief(
        &self,
        key: DataKey,
        centre: &TileData,
        (format, lighting): (TileFormat, LightingKey),
        priority: Priority,
    ) -> Result<Vec<u8>, TileServiceError> {
        let padded = self.pad_with_ring(key, centre, priority).await?;
        let (tile, size) = (key.tile, key.size);
        tokio::task::spawn_blocking(move || {
            encode_relief_of(&padded, tile, size, (format, lighting))
        })
        .await
        .map_err(|e| TileServiceError::Failed(format!("shading tile {tile}: {e}")))?
    }

    /// The layer's images laid on the tile's heights (a true orthophoto) as a grey PNG:
    /// the rays towards the satellites are traced over the tile and its eight neighbours,
    /// so that a building in the next tile still hides the ground it hides.
    async fn encode_ortho(
        &self,
        key: DataKey,
        centre: &TileData,
        priority: Priority,
    ) -> Result<Vec<u8>, TileServiceError> {
        let source = self.layers[key.layer].source.clone();
        let around = self.neighbours(key, priority).await?;
        let centre = centre.heights.clone();
        let (tile, size) = (key.tile, key.size);
        tokio::task::spawn_blocking(move || {
            let failed =
                |e: String| TileServiceError::Failed(format!("orthophoto of tile {tile}: {e}"));
            let side = centre.width;
            let mut heights = engine::image::Image::filled(3 * side, 3 * side, f32::NAN);
            for (j, row) in around.iter().enumerate() {
                for (i, data) in row.iter().enumerate() {
                    let part = if (i, j) == (1, 1) {
                        Some(&centre)
                    } else {
                        data.as_ref().as_ref().map(|d| &d.heights)
                    };
                    let Some(part) = part.filter(|p| p.width == side && p.height == side) else {
                        continue;
                    };
                    for r in 0..side {
                        let dst = heights.index(i * side, j * side + r);
                        heights.data[dst..dst + side].copy_from_slice(part.row(r));
                    }
                }
            }
            let mut gt = tile.pixel_grid(size).geo_transform();
            gt[0] -= side as f64 * gt[1];
            gt[3] -= side as f64 * gt[5];
            let surface = engine::ortho::Surface::on_grid(heights, "EPSG:3857", &gt)
                .map_err(|e| failed(e.to_string()))?;
            let window = engine::ortho::CellWindow {
                col0: side,
                row0: side,
                width: side,
                height: side,
            };
            let mosaic = engine::ortho::true_orthophoto_in(
                source.images(),
                &surface,
                window,
                &Default::default(),
                &mut |_| {},
            )
            .map_err(|e| failed(e.to_string()))?;
            let range = source
                .image_display_range()
                .ok_or_else(|| failed("the layer has no images".into()))?;
            engine::ortho::encode_png(&mosaic.values, range).map_err(|e| failed(e.to_string()))
        })
        .await
        .map_err(|e| TileServiceError::Failed(format!("orthophoto of tile {tile}: {e}")))?
    }

    /// The heights of a 256 px tile with a one-pixel ring of its eight neighbours' (NaN
    /// where they have none): 258² cells, the tile's own from (1, 1). `None` when the tile
    /// itself has no data.
    pub async fn heights_with_ring(
        &self,
        layer: usize,
        tile: TileId,
        priority: Priority,
    ) -> Result<Option<engine::image::Image<f32>>, TileServiceError> {
        let key = DataKey {
            layer,
            tile,
            size: TileSize::Standard,
        };
        let centre = self.tile_data(key, priority).await?;
        match centre.as_ref() {
            Some(centre) => Ok(Some(self.pad_with_ring(key, centre, priority).await?)),
            None => Ok(None),
        }
    }

    async fn pad_with_ring(
        &self,
        key: DataKey,
        centre: &TileData,
        priority: Priority,
    ) -> Result<engine::image::Image<f32>, TileServiceError> {
        let ring = self.neighbours(key, priority).await?;
        let ring = ring
            .each_ref()
            .map(|r| r.each_ref().map(|d| d.as_ref().as_ref()));
        Ok(pad_with_neighbours(&centre.heights, ring))
    }

    /// The eight tiles around `key`'s, row by row from the north-west (the centre entry is
    /// no data), computed at once.
    async fn neighbours(
        &self,
        key: DataKey,
        priority: Priority,
    ) -> Result<[[Arc<Option<TileData>>; 3]; 3], TileServiceError> {
        let at = |dx: i64, dy: i64| self.neighbour_data(key, dx, dy, priority);
        let (nw, n, ne, w, e, sw, s, se) = tokio::join!(
            at(-1, -1),
            at(0, -1),
            at(1, -1),
            at(-1, 0),
            at(1, 0),
            at(-1, 1),
            at(0, 1),
            at(1, 1)
        );
        Ok([[nw?, n?, ne?], [w?, Arc::new(None), e?], [sw?, s?, se?]])
    }

    /// The tile `dx`, `dy` steps from `key`'s (no data beyond the world's edge or the layer).
    async fn neighbour_data(
        &self,
        key: DataKey,
        dx: i64,
        dy: i64,
        priority: Priority,
    ) -> TileDataResult {
        let side = engine::tiles::grid::tiles_per_side(key.tile.z) as i64;
        let (x, y) = (key.tile.x as i64 + dx, key.tile.y as i64 + dy);
        if x < 0 || y < 0 || x >= side || y >= side {
            return Ok(Arc::new(None));
        }
        let tile = TileId::new(key.tile.z as u32, x as u32, y as u32)
            .map_err(|e| TileServiceError::Failed(e.to_string()))?;
        let bounds = self.layers[key.layer].source.metadata().bounds;
        if !tile.lonlat_bounds().intersects(&bounds) {
            return Ok(Arc::new(None));
        }
        self.tile_data(DataKey { tile, ..key }, priority).await
    }

    /// Heights of a tile (None: no data), computed at most once at a time per tile.
    pub async fn data(
        &self,
        layer_index: usize,
        tile: TileId,
        size: TileSize,
        priority: Priority,
    ) -> Result<Arc<Option<TileData>>, TileServiceError> {
        self.tile_data(
            DataKey {
                layer: layer_index,
                tile,
                size,
            },
            priority,
        )
        .await
    }

    /// Heights of a tile from the data cache, computed once (single-flight) on a miss:
    /// from the source at or above its lowest computed zoom, from the four children below.
    fn tile_data(
        &self,
        key: DataKey,
        priority: Priority,
    ) -> Pin<Box<dyn Future<Output = TileDataResult> + Send + '_>> {
        Box::pin(async move {
            self.data
                .try_get_with(key, async {
                    let source = &self.layers[key.layer].source;
                    if key.tile.z < source.min_compute_zoom() {
                        self.data_from_children(key, priority).await
                    } else {
                        self.data_from_source(key, priority).await
                    }
                })
                .await
                .map_err(|e| {
                    if matches!(*e, TileServiceError::Busy(_)) {
                        self.metrics.rejected_busy();
                    }
                    unwrap_shared(e)
                })
        })
    }

    async fn data_from_source(&self, key: DataKey, priority: Priority) -> TileDataResult {
        let source = self.layers[key.layer].source.clone();
        let started = Instant::now();
        let result = self
            .pool
            .run(priority, move |device| {
                source.compute_tile_on(key.tile, key.size, device)
            })
            .await?;
        let data = result.map_err(|e| TileServiceError::Failed(e.to_string()))?;
        if let Some(d) = &data {
            self.metrics.pipeline_stages(&d.stage_timings);
        }
        self.metrics.computed(
            key.tile.z,
            started.elapsed().as_micros() as u64,
            data.is_none(),
        );
        Ok(Arc::new(data))
    }

    /// One child of `parent`: no data outside the layer's bounds without queueing a
    /// computation (a parent's fan-out of up to 4^n leaves would fill the queue otherwise).
    async fn child_data(
        &self,
        parent: DataKey,
        tile: TileId,
        priority: Priority,
    ) -> TileDataResult {
        let bounds = self.layers[parent.layer].source.metadata().bounds;
        if !tile.lonlat_bounds().intersects(&bounds) {
            return Ok(Arc::new(None));
        }
        self.tile_data(DataKey { tile, ..parent }, priority).await
    }

    /// A tile below the lowest computed zoom: its four children (through the caches,
    /// recursively), down-sampled 2×2 into its own grid.
    async fn data_from_children(&self, key: DataKey, priority: Priority) -> TileDataResult {
        let children = key.tile.children().ok_or_else(|| {
            TileServiceError::Failed(format!("tile {} has no children", key.tile))
        })?;
        let (nw, ne, sw, se) = tokio::join!(
            self.child_data(key, children[0], priority),
            self.child_data(key, children[1], priority),
            self.child_data(key, children[2], priority),
            self.child_data(key, children[3], priority),
        );
        let quadrants = [nw?, ne?, sw?, se?];
        let n = key.size.px();
        let started = Instant::now();
        let data = tokio::task::spawn_blocking(move || {
            crate::child_tiles::downsample_children(
                quadrants.each_ref().map(|q| q.as_ref().as_ref()),
                n,
            )
        })
        .await
        .map_err(|e| TileServiceError::Failed(format!("down-sampling tile {}: {e}", key.tile)))?;
        self.metrics.computed(
            key.tile.z,
            started.elapsed().as_micros() as u64,
            data.is_none(),
        );
        Ok(Arc::new(data))
    }
}

type TileDataResult = Result<Arc<Option<TileData>>, TileServiceError>;

/// Calls `each` with the data of every tile of `ids` (in no particular order), fetching as
/// many at a time as there are compute workers, so that one request does not flood the
/// queue, and holding no more tiles than that.
pub async fn for_each_tile_data<E: From<TileServiceError>>(
    tiles: &Arc<TileService>,
    layer: usize,
    mut ids: Vec<TileId>,
    priority: Priority,
    mut each: impl FnMut(TileId, &Option<TileData>) -> Result<(), E>,
) -> Result<(), E> {
    let in_flight = tiles.pool.devices().len().max(1);
    let mut running = tokio::task::JoinSet::new();
    loop {
        while running.len() < in_flight {
            let Some(tile) = ids.pop() else { break };
            let tiles = Arc::clone(tiles);
            running.spawn(async move {
                let data = tiles.data(layer, tile, TileSize::Standard, priority).await;
                (tile, data)
            });
        }
        let Some(done) = running.join_next().await else {
            return Ok(());
        };
        let (tile, data) =
            done.map_err(|e| TileServiceError::Failed(format!("fetching tile data: {e}")))?;
        each(tile, data?.as_ref())?;
    }
}

/// Ground size of a tile's pixels (m): Web Mercator's at the tile's centre latitude.
fn ground_pixel_size_m(tile: TileId, size: TileSize) -> f64 {
    let b = tile.lonlat_bounds();
    let lat = (b.south_deg + b.north_deg) / 2.0;
    tile.pixel_grid(size).pixel_size_m * lat.to_radians().cos()
}

/// The heights with a one-pixel ring around them: the facing edge pixels of the
/// neighbours (`ring[row][col]`, the centre entry unused), NaN where a neighbour has none.
fn pad_with_neighbours(
    centre: &engine::image::Image<f32>,
    ring: [[Option<&TileData>; 3]; 3],
) -> engine::image::Image<f32> {
    let n = centre.width;
    let mut padded = engine::image::Image::filled(n + 2, n + 2, f32::NAN);
    for row in 0..n + 2 {
        for col in 0..n + 2 {
            // Which tile the padded pixel falls in, and where in it.
            let (tx, cx) = match col {
                0 => (0, n - 1),
                c if c == n + 1 => (2, 0),
                c => (1, c - 1),
            };
            let (ty, cy) = match row {
                0 => (0, n - 1),
                r if r == n + 1 => (2, 0),
                r => (1, r - 1),
            };
            let value = if (tx, ty) == (1, 1) {
                Some(*centre.get(cx, cy))
            } else {
                ring[ty][tx].map(|d| *d.heights.get(cx, cy))
            };
            if let Some(v) = value {
                *padded.get_mut(col, row) = v;
            }
        }
    }
    padded
}

/// A tile with no data at all, for clients that want a body instead of 204: NaN in GeoTIFF,
/// the nodata height in PNG encodings.
pub fn encode_empty(
    tile: TileId,
    size: TileSize,
    format: TileFormat,
    heights: HeightReference,
    nodata_height_m: f32,
) -> Result<Vec<u8>, TileServiceError> {
    let n = size.px();
    let empty = TileData {
        heights: engine::image::Image::filled(n, n, f32::NAN),
        confidence: engine::image::Image::filled(n, n, f32::NAN),
        stage_timings: Vec::new(),
    };
    encode(Some(&empty), tile, size, format, heights, nodata_height_m)
}

/// Tile suffix of geoid heights in entity tags and disk-cache names ("" for the default).
fn heights_suffix(heights: HeightReference) -> &'static str {
    match heights {
        HeightReference::Ellipsoid => "",
        HeightReference::Egm96 => ".egm96",
    }
}

/// The tile's data with heights above the geoid; `None` where they stay ellipsoidal.
pub(crate) fn in_reference(
    data: &TileData,
    tile: TileId,
    size: TileSize,
    heights: HeightReference,
) -> Result<Option<TileData>, TileServiceError> {
    if heights == HeightReference::Ellipsoid {
        return Ok(None);
    }
    let failed = |e: String| TileServiceError::Failed(format!("geoid heights of tile {tile}: {e}"));
    let window = tile.pixel_grid(size).grid_spec();
    let mut converted = data.clone();
    Geoid::with_egm96(|geoid| geoid.to_geoid_heights(&mut converted.heights, &window))
        .and_then(|converted| converted)
        .map_err(|e| failed(e.to_string()))?;
    Ok(Some(converted))
}

fn encode(
    data: Option<&TileData>,
    tile: TileId,
    size: TileSize,
    format: TileFormat,
    heights: HeightReference,
    nodata_height_m: f32,
) -> Result<Vec<u8>, TileServiceError> {
    let Some(data) = data else {
        return Ok(Vec::new());
    };
    let failed = |e: String| TileServiceError::Failed(format!("encoding tile {tile}: {e}"));
    match format {
        TileFormat::GeoTiff => tile_geotiff(&data.heights, tile, size, TileBand::Heights(heights)),
        TileFormat::ConfidenceTiff => {
            tile_geotiff(&data.confidence, tile, size, TileBand::Confidence)
        }
        TileFormat::TerrainRgb => {
            encode_png(&data.heights, RgbEncoding::TerrainRgb, nodata_height_m)
                .map_err(|e| failed(e.to_string()))
        }
        TileFormat::Terrarium => encode_png(&data.heights, RgbEncoding::Terrarium, nodata_height_m)
            .map_err(|e| failed(e.to_string())),
        // Without images laid on it: transparent (used for empty tiles).
        TileFormat::Ortho => {
            let (w, h) = (data.heights.width, data.heights.height);
            let nothing = engine::image::Image::filled(w, h, f32::NAN);
            engine::ortho::encode_png(&nothing, (0.0, 1.0)).map_err(|e| failed(e.to_string()))
        }
        // Without neighbours: the edge pixels stay nodata (used for empty tiles).
        TileFormat::Hillshade
        | TileFormat::Slope
        | TileFormat::SlopeTiff
        | TileFormat::AspectTiff => {
            let padded = pad_with_neighbours(&data.heights, [[None; 3]; 3]);
            encode_relief_of(&padded, tile, size, (format, LightingKey::default()))
        }
    }
}

/// A Float32 GeoTIFF of a tile's values, saying what its band holds.
fn tile_geotiff(
    values: &engine::image::Image<f32>,
    tile: TileId,
    size: TileSize,
    band: TileBand,
) -> Result<Vec<u8>, TileServiceError> {
    encode_geotiff(
        values,
        &tile.pixel_grid(size),
        band,
        TiffCompression::Deflate,
    )
    .map_err(|e| TileServiceError::Failed(format!("encoding tile {tile}: {e}")))
}

/// A relief encoding (hillshade, slope, aspect) of heights padded with a one-pixel ring.
fn encode_relief_of(
    padded: &engine::image::Image<f32>,
    tile: TileId,
    size: TileSize,
    (format, lighting): (TileFormat, LightingKey),
) -> Result<Vec<u8>, TileServiceError> {
    let failed = |e: String| TileServiceError::Failed(format!("encoding tile {tile}: {e}"));
    let pixel_size_m = ground_pixel_size_m(tile, size);
    match format {
        TileFormat::Hillshade => {
            encode_hillshade_png(&hillshade_lit(padded, pixel_size_m, &lighting.lighting()))
                .map_err(|e| failed(e.to_string()))
        }
        TileFormat::Slope => {
            encode_slope_png(&slope_deg(padded, pixel_size_m)).map_err(|e| failed(e.to_string()))
        }
        TileFormat::SlopeTiff => tile_geotiff(
            &slope_deg(padded, pixel_size_m),
            tile,
            size,
            TileBand::SlopeDeg,
        ),
        TileFormat::AspectTiff => tile_geotiff(
            &aspect_deg(padded, pixel_size_m),
            tile,
            size,
            TileBand::AspectDeg,
        ),
        other => Err(failed(format!(
            "{} is not a relief encoding",
            other.suffix()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn url_segments_parse_into_row_size_and_format() {
        assert_eq!(
            TileFormat::parse_segment("12.tif"),
            Some(("12", TileSize::Standard, TileFormat::GeoTiff))
        );
        assert_eq!(
            TileFormat::parse_segment("12@2x.png"),
            Some(("12", TileSize::Retina, TileFormat::TerrainRgb))
        );
        assert_eq!(
            TileFormat::parse_segment("7@2x.terrarium.png"),
            Some(("7", TileSize::Retina, TileFormat::Terrarium))
        );
        assert_eq!(
            TileFormat::parse_segment("7.hillshade.png"),
            Some(("7", TileSize::Standard, TileFormat::Hillshade))
        );
        assert_eq!(
            TileFormat::parse_segment("7@2x.slope.png"),
            Some(("7", TileSize::Retina, TileFormat::Slope))
        );
        assert_eq!(
            TileFormat::parse_segment("7.slope.tif"),
            Some(("7", TileSize::Standard, TileFormat::SlopeTiff))
        );
        assert_eq!(
            TileFormat::parse_segment("7.aspect.tif"),
            Some(("7", TileSize::Standard, TileFormat::AspectTiff))
        );
        assert_eq!(
            TileFormat::parse_segment("7@2x.confidence.tif"),
            Some(("7", TileSize::Retina, TileFormat::ConfidenceTiff))
        );
        assert_eq!(TileFormat::parse_segment("7.jpg"), None);
    }
}
