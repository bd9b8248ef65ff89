//! Contour lines of an area: `GET /layers/{layer}/contours?bbox=…` — a GeoJSON
//! FeatureCollection of LineStrings, one per line, its height in `elev_m`, which QGIS,
//! `ogr2ogr` or a web map open as a vector layer straight from the URL.
//!
//! The lines are drawn through the layer's tile pixels at one zoom (as the statistics:
//! the finest whose tiles over the box stay within [`crate::area::MAX_TILES`]), on the
//! cells whose centre lies in the box, with `gdal_contour`'s interpolation.
//!
//! The same lines tile by tile: `{y}.contours.mvt` ([`contour_tile`]), Mapbox Vector Tiles
//! for web maps and QGIS's vector tile layers, cached once encoded.

use std::sync::Arc;

use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use engine::image::Image;
use engine::tiles::contours::{contour_lines, nice_interval_m, ContourLine, Levels};
use engine::tiles::grid::{lonlat_to_mercator, mercator_to_lonlat};
use engine::tiles::{LonLatBounds, TileId, TileSize};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::api::{find_layer, SharedState};
use crate::area::AreaTiles;
use crate::compute::Priority;
use crate::heights::Heights;
use crate::problem::{ApiError, Problem};

/// The most levels one request may draw.
pub const MAX_LEVELS: u64 = 1000;
/// The most line pieces (about one vertex each) of one answer.
pub const MAX_SEGMENTS: usize = 500_000;
/// Every fifth level from the offset is an index contour (drawn thicker on maps).
const INDEX_CONTOUR_EVERY: i64 = 5;
/// About how many levels the default interval gives over the area's heights.
const DEFAULT_LEVELS: f64 = 20.0;

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ContoursQuery {
    /// The box: `west,south,east,north` (degrees, WGS 84), e.g.
    /// `55.449,-20.901,55.452,-20.898`.
    #[param(pattern = r"^-?[0-9]+(\.[0-9]+)?(,-?[0-9]+(\.[0-9]+)?){3}$")]
    pub bbox: String,
    /// Height between lines (m). Default: 1, 2, 2.5 or 5 × 10ⁿ m, about 20 levels over
    /// the box's heights.
    #[param(exclusive_minimum = 0.0)]
    pub interval_m: Option<f64>,
    /// Lines at `offset_m + k × interval_m` for every integer k (m); default 0.
    pub offset_m: Option<f64>,
    /// Heights above the ellipsoid (default, as the layer holds them) or the EGM96 geoid.
    #[param(inline)]
    pub heights: Option<Heights>,
    /// Zoom of the tiles whose pixels the lines are drawn through; default the finest with
    /// at most 64 tiles over the box.
    #[param(maximum = 30)]
    pub zoom: Option<u8>,
}

/// A GeoJSON FeatureCollection of contour lines, with what they were drawn from.
#[derive(Debug, Serialize, ToSchema)]
pub struct ContourCollection {
    /// Always `FeatureCollection`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub layer: String,
    pub heights: Heights,
    /// Zoom of the tiles used, and the ground size of their cells at the box's centre (m);
    /// null when the box and the layer do not meet.
    pub zoom: Option<u8>,
    pub cell_size_m: Option<f64>,
    pub interval_m: f64,
    pub offset_m: f64,
    pub features: Vec<ContourFeature>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ContourFeature {
    /// Always `Feature`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub properties: ContourProperties,
    pub geometry: LineStringGeometry,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ContourProperties {
    /// The line's height (m).
    pub elev_m: f64,
}

/// A line, the higher ground on its right; a closed line ends where it starts.
#[derive(Debug, Serialize, ToSchema)]
pub struct LineStringGeometry {
    /// Always `LineString`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// `[longitude, latitude]` positions (degrees, 7 decimals: about 1 cm).
    #[schema(value_type = Vec<Vec<f64>>)]
    pub coordinates: Vec<[f64; 2]>,
}

/// `west,south,east,north` in degrees.
fn parse_bbox(text: &str) -> Result<LonLatBounds, ApiError> {
    let numbers: Vec<f64> = text
        .split(',')
        .map(|n| n.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            ApiError::bad_request(format!(
                "bbox '{text}' is not four numbers west,south,east,north (degrees)"
            ))
        })?;
    let &[w, s, e, n] = numbers.as_slice() else {
        return Err(ApiError::bad_request(format!(
            "bbox has {} numbers; give 4: west,south,east,north (degrees)",
            numbers.len()
        )));
    };
    lonlat_to_mercator(w, s)
        .and_then(|_| lonlat_to_mercator(e, n))
        .map_err(|e| ApiError::unprocessable(format!("bbox: {e}")))?;
    LonLatBounds::new(w, s, e, n).map_err(|e| ApiError::unprocessable(format!("bbox: {e}")))
}

fn check_finite(name: &str, value: Option<f64>) -> Result<(), ApiError> {
    match value {
        Some(v) if !v.is_finite() => Err(ApiError::unprocessable(format!(
            "{name} must be a finite number"
        ))),
        _ => Ok(()),
    }
}

/// The heights of the cells whose centre lies in `bounds`, from the tiles of `zoom`, and
/// where the mosaic's top-left corner lies (Mercator m) with its cell size.
struct Mosaic {
    heights: Image<f32>,
    origin_x_m: f64,
    origin_y_m: f64,
    pixel_size_m: f64,
}

impl Mosaic {
    /// An empty (NaN) window over the cells of `tiles` whose centres lie in `bounds`.
    fn over(tiles: &[TileId], bounds: &LonLatBounds) -> Result<Self, ApiError> {
        let x = tiles.iter().map(|t| t.x).min().unwrap_or(0);
        let y = tiles.iter().map(|t| t.y).min().unwrap_or(0);
        let (nx, ny) = (
            tiles.iter().map(|t| t.x).max().unwrap_or(0) - x + 1,
            tiles.iter().map(|t| t.y).max().unwrap_or(0) - y + 1,
        );
        let z = tiles.first().map_or(0, |t| t.z);
        let corner = TileId::new(z.into(), x, y)
            .map_err(|e| ApiError::unprocessable(e.to_string()))?
            .pixel_grid(TileSize::Standard);
        let px = corner.pixel_size_m;
        let mercator = |lon: f64, lat: f64| {
            // Bounds derived from tiles may stray past the limits by a rounding error.
            lonlat_to_mercator(lon.clamp(-180.0, 180.0), lat.clamp(-85.0511, 85.0511))
                .map_err(|e| ApiError::unprocessable(e.to_string()))
        };
        let (west, south) = mercator(bounds.west_deg, bounds.south_deg)?;
        let (east, north) = mercator(bounds.east_deg, bounds.north_deg)?;
        // The cells whose centre c + 0.5 lies in [from, to) (in cells from the corner).
        let centres_in = |from: f64, to: f64, count: usize| {
            let first = (from - 0.5).ceil().max(0.0) as usize;
            let end = ((to - 0.5).ceil().max(0.0) as usize).min(count);
            (first.min(end), end)
        };
        let size = TileSize::Standard.px();
        let (c0, c1) = centres_in(
            (west - corner.origin_x_m) / px,
            (east - corner.origin_x_m) / px,
            nx as usize * size,
        );
        let (r0, r1) = centres_in(
            (corner.origin_y_m - north) / px,
            (corner.origin_y_m - south) / px,
            ny as usize * size,
        );
        Ok(Self {
            heights: Image::filled(c1 - c0, r1 - r0, f32::NAN),
            origin_x_m: corner.origin_x_m + c0 as f64 * px,
            origin_y_m: corner.origin_y_m - r0 as f64 * px,
            pixel_size_m: px,
        })
    }

    /// Copies the part of `tile` (heights on its own pixel grid) inside the window.
    fn paste(&mut self, tile: TileId, heights: &Image<f32>) {
        let grid = tile.pixel_grid(TileSize::Standard);
        let col0 = ((grid.origin_x_m - self.origin_x_m) / self.pixel_size_m).round() as i64;
        let row0 = ((self.origin_y_m - grid.origin_y_m) / self.pixel_size_m).round() as i64;
        for row in 0..heights.height as i64 {
            let r = row0 + row;
            if r < 0 || r >= self.heights.height as i64 {
                continue;
            }
            let cols =
                (0i64.max(-col0))..(heights.width as i64).min(self.heights.width as i64 - col0);
            for col in cols {
                *self.heights.get_mut((col0 + col) as usize, r as usize) =
                    *heights.get(col as usize, row as usize);
            }
        }
    }

    fn lonlat(&self, (x_px, y_px): (f64, f64)) -> [f64; 2] {
        let (lon, lat) = mercator_to_lonlat(
            self.origin_x_m + x_px * self.pixel_size_m,
            self.origin_y_m - y_px * self.pixel_size_m,
        );
        [round_7(lon), round_7(lat)]
    }
}

/// The lowest and highest finite heights.
fn height_range(heights: &Image<f32>) -> Option<(f64, f64)> {
    let finite = heights.data.iter().filter(|h| h.is_finite());
    let (min, max) = finite.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &h| {
        (lo.min(h), hi.max(h))
    });
    (min <= max).then_some((f64::from(min), f64::from(max)))
}

fn round_7(degrees: f64) -> f64 {
    (degrees * 1e7).round() / 1e7
}

/// The levels `offset_m + k × interval_m`, the offset brought within five intervals of 0
/// (the same levels, and the same index contours, every fifth from the offset), so that
/// any finite offset gives exact heights.
fn levels_from(
    interval_m: Option<f64>,
    offset_m: Option<f64>,
    default_interval_m: f64,
) -> Result<Levels, ApiError> {
    let interval_m = match interval_m {
        Some(i) if i > 0.0 => i,
        Some(_) => return Err(ApiError::unprocessable("interval_m must be positive")),
        None => default_interval_m,
    };
    Ok(Levels {
        interval_m,
        offset_m: offset_m
            .unwrap_or(0.0)
            .rem_euclid(INDEX_CONTOUR_EVERY as f64 * interval_m),
    })
}

/// Refuses more than [`MAX_LEVELS`] levels between `min` and `max` (named `what`).
fn check_level_count(levels: Levels, (min, max): (f64, f64), what: &str) -> Result<(), ApiError> {
    let count = match levels.count_between(min, max) {
        Some(n) if n <= MAX_LEVELS => return Ok(()),
        Some(n) => n.to_string(),
        None => "more than 10^15".to_string(),
    };
    Err(ApiError::too_large(format!(
        "interval_m {:?} gives {count} levels over {what} heights {min:.2}–{max:.2} m, over the \
         limit of {MAX_LEVELS}: use interval_m ≥ {:.3}",
        levels.interval_m,
        (max - min) / MAX_LEVELS as f64
    )))
}

/// The levels asked for, or the default; refused when they are too many for the heights.
fn levels(query: &ContoursQuery, range: Option<(f64, f64)>) -> Result<Levels, ApiError> {
    let (min, max) = range.unwrap_or((0.0, 0.0));
    let levels = levels_from(
        query.interval_m,
        query.offset_m,
        nice_interval_m(max - min, DEFAULT_LEVELS),
    )?;
    check_level_count(levels, (min, max), "the box's")?;
    Ok(levels)
}

/// The line as a feature; `None` when it shrinks to one position at 7 decimals.
fn feature(mosaic: &Mosaic, line: &ContourLine) -> Option<ContourFeature> {
    let mut coordinates: Vec<[f64; 2]> = line.points_px.iter().map(|&p| mosaic.lonlat(p)).collect();
    // Points closer than the rounding (a steep wall's levels) would repeat.
    coordinates.dedup();
    (coordinates.len() >= 2).then(|| ContourFeature {
        kind: "Feature",
        properties: ContourProperties {
            elev_m: (line.level_m * 1e6).round() / 1e6,
        },
        geometry: LineStringGeometry {
            kind: "LineString",
            coordinates,
        },
    })
}

/// Contour lines of the heights in a box, as GeoJSON.
#[utoipa::path(
    get,
    path = "/layers/{layer}/contours",
    params(("layer" = String, Path, description = "Layer name"), ContoursQuery),
    responses(
        (status = 200, description = "The lines, one feature each", body = ContourCollection, content_type = "application/geo+json"),
        (status = 400, description = "Missing or malformed bbox, or a parameter that is not a number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "The box needs too many tiles, levels or line pieces", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "A box outside Web Mercator or inverted, an interval not above 0, a zoom outside the layer's", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Compute queue full", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn contours(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
    Query(query): Query<ContoursQuery>,
) -> Result<Response, ApiError> {
    let index = find_layer(&state, &layer)?;
    let bbox = parse_bbox(&query.bbox)?;
    check_finite("interval_m", query.interval_m)?;
    check_finite("offset_m", query.offset_m)?;
    let heights = query.heights.unwrap_or_default();
    crate::heights::check_available(heights).await?;
    let mut collection = ContourCollection {
        kind: "FeatureCollection",
        layer,
        heights,
        zoom: None,
        cell_size_m: None,
        interval_m: 0.0,
        offset_m: query.offset_m.unwrap_or(0.0),
        features: Vec::new(),
    };
    let Some(area) = AreaTiles::over(&state, index, &bbox, query.zoom)? else {
        collection.interval_m = levels(&query, None)?.interval_m;
        return Ok(geojson(collection));
    };
    let mut mosaic = Mosaic::over(&area.tiles, &area.bounds)?;
    area.for_each_heights(&state, index, heights, |tile, data| {
        if let Some(data) = data {
            mosaic.paste(tile, data);
        }
    })
    .await?;
    let levels = levels(&query, height_range(&mosaic.heights))?;
    let (mosaic, lines) = tokio::task::spawn_blocking(move || {
        let lines = contour_lines(&mosaic.heights, levels, MAX_SEGMENTS);
        (mosaic, lines)
    })
    .await
    .map_err(|e| ApiError::internal(format!("drawing contours: {e}")))?;
    let lines = lines.map_err(|e| {
        ApiError::too_large(format!(
            "{e}: use a larger interval_m, a smaller box or a lower zoom"
        ))
    })?;
    collection.zoom = Some(area.zoom);
    collection.cell_size_m = Some(area.cell_size_m());
    collection.interval_m = levels.interval_m;
    collection.features = lines.iter().filter_map(|l| feature(&mosaic, l)).collect();
    Ok(geojson(collection))
}

fn geojson(collection: ContourCollection) -> Response {
    (
        [(header::CONTENT_TYPE, "application/geo+json")],
        Json(collection),
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bboxes_are_four_numbers_inside_web_mercator() {
        let b = parse_bbox("55.449, -20.901,55.452,-20.898").unwrap();
        assert_eq!(b.west_deg, 55.449);
        for (text, says) in [
            ("55.449,-20.901,55.452", "has 3 numbers"),
            ("a,b,c,d", "is not four numbers"),
            ("55.449,-89,55.452,-20.898", "bbox:"),
            ("55.452,-20.901,55.449,-20.898", "bbox:"),
        ] {
            let e = parse_bbox(text).unwrap_err();
            assert!(e.detail.contains(says), "{text}: {}", e.detail);
        }
    }

    #[test]
    fn the_mosaic_holds_the_cells_whose_centres_lie_in_the_box() {
        let tile = TileId::new(18, 170_000, 140_000).unwrap();
        let b = tile.lonlat_bounds();
        let mosaic = Mosaic::over(&[tile], &b).unwrap();
        assert_eq!((mosaic.heights.width, mosaic.heights.height), (256, 256));
        let grid = tile.pixel_grid(TileSize::Standard);
        // A box from a quarter into cell 10 to a quarter into cell 20 holds the centres
        // of cells 10–19 (rows 10–29).
        let x = |c: f64| grid.origin_x_m + c * grid.pixel_size_m;
        let y = |r: f64| grid.origin_y_m - r * grid.pixel_size_m;
        let (w, n) = mercator_to_lonlat(x(10.25), y(10.25));
        let (e, s) = mercator_to_lonlat(x(20.25), y(30.25));
        let inner = LonLatBounds::new(w, s, e, n).unwrap();
        let mut mosaic = Mosaic::over(&[tile], &inner).unwrap();
        assert_eq!((mosaic.heights.width, mosaic.heights.height), (10, 20));
        let data: Vec<f32> = (0..256 * 256).map(|i| i as f32).collect();
        mosaic.paste(tile, &Image::from_vec(256, 256, data).unwrap());
        assert_eq!(*mosaic.heights.get(0, 0), (10 * 256 + 10) as f32);
        assert_eq!(*mosaic.heights.get(9, 19), (29 * 256 + 19) as f32);
    }

    #[test]
    fn any_finite_offset_gives_the_same_levels_and_index_contours_near_zero() {
        let l = levels_from(Some(2.0), Some(1003.0), 1.0).unwrap();
        // 1003 = 100 × 10 + 3: the levels …, 1, 3, 5, … with index contours at 3, 13, 23, …
        assert_eq!((l.interval_m, l.offset_m), (2.0, 3.0));
        let huge = levels_from(Some(10.0), Some(1e300), 1.0).unwrap();
        assert!((0.0..50.0).contains(&huge.offset_m), "{huge:?}");
        assert!(huge.count_between(56.9, 224.0).unwrap() <= 18);
        let negative = levels_from(Some(0.5), Some(-1e18), 1.0).unwrap();
        assert!((0.0..2.5).contains(&negative.offset_m), "{negative:?}");
    }

    #[test]
    fn too_many_levels_are_refused_with_the_interval_that_would_do() {
        let query = ContoursQuery {
            bbox: String::new(),
            interval_m: Some(0.01),
            offset_m: None,
            heights: None,
            zoom: None,
        };
        let e = levels(&query, Some((10.0, 110.0))).unwrap_err();
        assert_eq!(e.status, axum::http::StatusCode::PAYLOAD_TOO_LARGE);
        assert!(e.detail.contains("10000 levels"), "{}", e.detail);
        assert!(e.detail.contains("interval_m ≥ 0.100"), "{}", e.detail);
        let default = ContoursQuery {
            interval_m: None,
            ..query
        };
        assert_eq!(
            levels(&default, Some((10.0, 110.0))).unwrap().interval_m,
            5.0
        );
    }
}

/// The parameters of contour vector tiles.
#[derive(Debug, Deserialize)]
pub struct ContourTileQuery {
    pub interval_m: Option<f64>,
    pub offset_m: Option<f64>,
}

/// Encoded contour tiles by layer, tile and levels (`None`: the tile has no data).
pub type ContourTileCache = moka::future::Cache<ContourTileKey, Arc<Option<Vec<u8>>>>;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ContourTileKey {
    layer: usize,
    tile: TileId,
    heights: Heights,
    interval_bits: u64,
    offset_bits: u64,
}

/// A cache of at most `mib` MiB of encoded tiles.
pub fn contour_tile_cache(mib: u64) -> ContourTileCache {
    moka::future::Cache::builder()
        .weigher(|_, v: &Arc<Option<Vec<u8>>>| {
            v.as_ref().as_ref().map_or(64, |b| b.len().max(64) as u32)
        })
        .max_capacity(mib << 20)
        .build()
}

/// The media type of contour tiles.
pub const MVT_CONTENT_TYPE: &str = "application/vnd.mapbox-vector-tile";

/// The MVT layer of contour tiles.
pub const TILE_LAYER: &str = "contours";

/// The default interval of a layer's contour tiles: the same on every tile and zoom (so
/// lines join across tiles), about 20 levels over the layer's heights.
pub fn default_tile_interval_m(height_range_m: Option<(f32, f32)>) -> f64 {
    match height_range_m {
        Some((lo, hi)) => nice_interval_m(f64::from(hi - lo), DEFAULT_LEVELS),
        None => 5.0,
    }
}

/// A tile's contour lines as a Mapbox Vector Tile: layer `contours`, one MultiLineString
/// per level with `elev_m` and `index` (every fifth level from `offset_m`), clipped to the
/// tile. The tile is contoured with a ring of its neighbours' cells, so a line leaves one
/// tile exactly where it enters the next. `None`: the tile has no data.
pub async fn contour_tile(
    state: &SharedState,
    index: usize,
    tile: TileId,
    heights: Heights,
    query: &ContourTileQuery,
) -> Result<Option<Vec<u8>>, ApiError> {
    check_finite("interval_m", query.interval_m)?;
    check_finite("offset_m", query.offset_m)?;
    let meta = state.tiles.layers[index].source.metadata();
    let levels = levels_from(
        query.interval_m,
        query.offset_m,
        default_tile_interval_m(meta.height_range_m),
    )?;
    crate::heights::check_available(heights).await?;
    let key = ContourTileKey {
        layer: index,
        tile,
        heights,
        interval_bits: levels.interval_m.to_bits(),
        offset_bits: levels.offset_m.to_bits(),
    };
    if let Some(cached) = state.contour_tiles.get(&key).await {
        return Ok(cached.as_ref().clone());
    }
    let encoded = Arc::new(contour_tile_uncached(state, index, tile, heights, levels).await?);
    state.contour_tiles.insert(key, Arc::clone(&encoded)).await;
    Ok(encoded.as_ref().clone())
}

async fn contour_tile_uncached(
    state: &SharedState,
    index: usize,
    tile: TileId,
    heights: Heights,
    levels: Levels,
) -> Result<Option<Vec<u8>>, ApiError> {
    let Some(mut padded) = state
        .tiles
        .heights_with_ring(index, tile, Priority::Interactive)
        .await
        .map_err(crate::api::tile_error)?
    else {
        return Ok(None);
    };
    tokio::task::spawn_blocking(move || {
        if heights == Heights::Egm96 {
            let grid = tile.pixel_grid(TileSize::Standard);
            let window = engine::tiles::PixelGrid {
                origin_x_m: grid.origin_x_m - grid.pixel_size_m,
                origin_y_m: grid.origin_y_m + grid.pixel_size_m,
                width: grid.width + 2,
                height: grid.height + 2,
                ..grid
            }
            .grid_spec();
            engine::gis::Geoid::with_egm96(|g| g.to_geoid_heights(&mut padded, &window))
                .and_then(|r| r)
                .map_err(|e| ApiError::internal(format!("geoid heights of tile {tile}: {e}")))?;
        }
        if let Some(range) = height_range(&padded) {
            check_level_count(levels, range, &format!("tile {tile}'s"))?;
        }
        let lines = contour_lines(&padded, levels, MAX_SEGMENTS).map_err(|e| {
            ApiError::too_large(format!("tile {tile}: {e}: use a larger interval_m"))
        })?;
        Ok(Some(tile_mvt(&lines, levels)))
    })
    .await
    .map_err(|e| ApiError::internal(format!("contouring tile {tile}: {e}")))?
}

/// The lines (in the padded grid's pixels) clipped to the tile and grouped by level.
fn tile_mvt(lines: &[ContourLine], levels: Levels) -> Vec<u8> {
    use engine::tiles::mvt::{clip_to_square, encode_lines, LineFeature, Value};
    let side = TileSize::Standard.px() as f64;
    let mut features: Vec<LineFeature> = Vec::new();
    for line in lines {
        // The padded grid's first cell is the western / northern neighbour's last.
        let in_tile: Vec<(f64, f64)> = line
            .points_px
            .iter()
            .map(|&(x, y)| (x - 1.0, y - 1.0))
            .collect();
        let parts = clip_to_square(&in_tile, side);
        if parts.is_empty() {
            continue;
        }
        let elev_m = (line.level_m * 1e6).round() / 1e6;
        match features.last_mut() {
            Some(f) if f.properties[0].1 == Value::Double(elev_m) => f.lines.extend(parts),
            _ => {
                let k = ((line.level_m - levels.offset_m) / levels.interval_m).round() as i64;
                features.push(LineFeature {
                    properties: vec![
                        ("elev_m", Value::Double(elev_m)),
                        ("index", Value::Bool(k.rem_euclid(INDEX_CONTOUR_EVERY) == 0)),
                    ],
                    lines: parts,
                });
            }
        }
    }
    encode_lines(TILE_LAYER, &features, side, 4096)
}
