//! HTTP API: routes, handlers and the OpenAPI document generated from them.

use std::sync::Arc;

use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, HeaderValue, Response, StatusCode};
use axum::middleware::{self, Next};
use axum::response::IntoResponse;
use axum::routing::{get, post};
use axum::{Json, Router};
use engine::tiles::grid::zoom_for_gsd;
use engine::tiles::TileId;
use serde::{Deserialize, Serialize};
use tower_http::catch_panic::CatchPanicLayer;
use utoipa::{IntoParams, OpenApi, ToSchema};

use crate::compute::Priority;
use crate::jobs::{self, JobStore};
use crate::problem::{ensure_problem_json, panic_response, ApiError, Problem};
use crate::tile_cache::{LightingKey, TileEncoding, TileFormat, TileService, TileServiceError};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "dsmtiles",
        description = "Digital Surface Models from satellite stereo, computed lazily per tile. \
Tiles follow WebMercatorQuad (EPSG:3857) with XYZ addressing; errors are RFC 9457 problem+json."
    ),
    paths(
        crate::pages::index,
        crate::pages::viewer,
        crate::pages::viewer_js,
        crate::pages::viewer_css,
        health,
        metrics,
        list_layers,
        tilejson,
        gdal_wms,
        wmts_capabilities,
        point,
        crate::profile::profile,
        crate::statistics::statistics,
        crate::comparison::compare_layers,
        crate::contours::contours,
        tile_tif,
        tile_tif_2x,
        tile_png,
        tile_png_2x,
        tile_terrarium,
        tile_terrarium_2x,
        tile_hillshade,
        tile_hillshade_2x,
        tile_slope,
        tile_slope_2x,
        tile_slope_tif,
        tile_slope_tif_2x,
        tile_aspect_tif,
        tile_aspect_tif_2x,
        tile_confidence,
        tile_confidence_2x,
        tile_ortho,
        tile_ortho_2x,
        tile_contours,
        jobs::create_job,
        jobs::get_job,
        jobs::delete_job,
        jobs::job_dsm
    ),
    components(schemas(Problem, TileJsonFormat, EmptyTile, Legend, LegendStop))
)]
pub struct ApiDoc;

/// Everything the handlers share.
pub struct AppState {
    pub tiles: Arc<TileService>,
    pub jobs: JobStore,
    /// Base URL written into TileJSON (`https://maps.example.org`); from `Host` when absent.
    pub public_url: Option<String>,
    /// `Cache-Control` of tiles, e.g. `public, max-age=3600`.
    pub tile_cache_control: HeaderValue,
    /// Web origins whose pages may read the API (CORS).
    pub cors_origins: crate::cors::CorsOrigins,
    /// Encoded contour vector tiles.
    pub contour_tiles: crate::contours::ContourTileCache,
}

pub type SharedState = Arc<AppState>;

#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// Always "ok" when the service answers.
    pub status: String,
    /// dsmtiles version.
    pub version: String,
    /// Native libraries in use.
    pub libtorch: Option<String>,
    pub gdal: Option<String>,
    pub proj: Option<String>,
}

/// Liveness and the versions of the native libraries the service runs with.
#[utoipa::path(get, path = "/health", responses((status = 200, description = "Service is up", body = Health)))]
pub async fn health() -> Json<Health> {
    let native = engine::versions::native_versions();
    Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        libtorch: native.libtorch,
        gdal: native.gdal,
        proj: native.proj,
    })
}

/// Prometheus metrics: requests by status, tile cache hits/misses per zoom, computations,
/// time per stage, compute queue depth.
#[utoipa::path(get, path = "/metrics", responses((status = 200, description = "Prometheus text exposition format", content_type = "text/plain", body = String)))]
pub async fn metrics(State(state): State<SharedState>) -> impl IntoResponse {
    let tiles = &state.tiles;
    let text = tiles.metrics.render(
        tiles.pool.queued(),
        tiles.pool.running(),
        tiles.memory_bytes(),
    );
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text)
}

/// One served layer.
#[derive(Debug, Serialize, ToSchema)]
pub struct LayerInfo {
    pub name: String,
    pub description: String,
    /// West, south, east, north (degrees, WGS 84).
    pub bounds: [f64; 4],
    /// Lowest zoom served.
    pub minzoom: u8,
    /// Lowest zoom computed from the source directly; tiles from `minzoom` up to it are
    /// down-sampled from their children.
    pub min_compute_zoom: u8,
    /// Zoom where 256 px tiles reach the source's ground sample distance.
    pub maxzoom: u8,
    pub native_gsd_m: f64,
    pub height_min_m: Option<f32>,
    pub height_max_m: Option<f32>,
    /// URL path of the layer's TileJSON.
    pub tilejson: String,
    /// URL path of the layer's GDAL WMS service description (GDAL and QGIS without the plugin).
    pub gdal_wms: String,
    /// URL path of the layer's map viewer (an HTML page).
    pub viewer: String,
    /// File names of the images the layer's heights are computed from (a job can lay them
    /// on its DSM: `"product": "ortho"`); empty for a layer read from a DSM raster.
    pub images: Vec<String>,
    /// The image values that orthophoto tiles (`{z}/{x}/{y}.ortho.png`) show black and
    /// white (the 1st and 99th percentiles of the images'); absent without images.
    pub image_display_range: Option<[f32; 2]>,
}

fn layer_info(layer: &crate::layer::Layer) -> LayerInfo {
    let meta = layer.source.metadata();
    LayerInfo {
        name: layer.name.clone(),
        description: meta.description.clone(),
        bounds: meta.bounds.as_array(),
        minzoom: layer.source.min_served_zoom(),
        min_compute_zoom: layer.source.min_compute_zoom(),
        maxzoom: layer_maxzoom(layer),
        native_gsd_m: meta.native_gsd_m,
        height_min_m: meta.height_range_m.map(|r| r.0),
        height_max_m: meta.height_range_m.map(|r| r.1),
        tilejson: format!("/layers/{}/tilejson.json", layer.name),
        gdal_wms: format!("/layers/{}/gdal_wms.xml", layer.name),
        viewer: format!("/layers/{}/viewer", layer.name),
        images: layer
            .source
            .images()
            .iter()
            .map(|image| image.name.clone())
            .collect(),
        image_display_range: layer.source.image_display_range().map(|(lo, hi)| [lo, hi]),
    }
}

pub(crate) fn layer_maxzoom(layer: &crate::layer::Layer) -> u8 {
    let meta = layer.source.metadata();
    let lat = (meta.bounds.south_deg + meta.bounds.north_deg) / 2.0;
    zoom_for_gsd(meta.native_gsd_m, lat, 256).unwrap_or(18)
}

/// The layers this server serves.
#[utoipa::path(get, path = "/layers", responses((status = 200, description = "Served layers", body = Vec<LayerInfo>)))]
pub async fn list_layers(State(state): State<SharedState>) -> Json<Vec<LayerInfo>> {
    Json(state.tiles.layers.iter().map(|l| layer_info(l)).collect())
}

/// TileJSON 3.0.0 document of a layer.
#[derive(Debug, Serialize, ToSchema)]
pub struct TileJson {
    /// Always "3.0.0".
    pub tilejson: String,
    pub name: String,
    pub description: String,
    pub scheme: String,
    pub tiles: Vec<String>,
    pub minzoom: u8,
    pub maxzoom: u8,
    /// West, south, east, north (degrees).
    pub bounds: [f64; 4],
    /// Longitude, latitude, zoom.
    pub center: [f64; 3],
    /// "mapbox" (Terrain-RGB) or "terrarium" for PNG tiles; absent for GeoTIFF.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub encoding: Option<String>,
    /// The layers of vector tiles (contours).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vector_layers: Option<Vec<VectorLayer>>,
    /// What the colours of display tiles (slope) mean: a legend.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub legend: Option<Legend>,
}

/// The colour ramp of display tiles: colours at values, interpolated linearly between them,
/// the first and last colours beyond them; as `gdaldem color-relief` reads a colour table.
#[derive(Debug, Serialize, ToSchema)]
pub struct Legend {
    /// What the values are, e.g. "slope".
    pub title: String,
    /// Their unit, e.g. "degree".
    pub unit: String,
    /// Values in increasing order with their colours.
    pub stops: Vec<LegendStop>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct LegendStop {
    pub value: f64,
    /// "#rrggbb".
    pub colour: String,
}

/// The legend of slope tiles.
fn slope_legend() -> Legend {
    Legend {
        title: "slope".into(),
        unit: "degree".into(),
        stops: engine::tiles::slope::SLOPE_COLOUR_STOPS
            .iter()
            .map(|&(value, [r, g, b])| LegendStop {
                value: value.into(),
                colour: format!("#{r:02x}{g:02x}{b:02x}"),
            })
            .collect(),
    }
}

/// A layer of vector tiles, as TileJSON 3.0.0 describes it.
#[derive(Debug, Serialize, ToSchema)]
pub struct VectorLayer {
    pub id: String,
    pub description: String,
    /// Each attribute's name and type ("Number", "Boolean").
    pub fields: std::collections::BTreeMap<String, String>,
    pub minzoom: u8,
    pub maxzoom: u8,
}

/// Tile encoding a TileJSON points at.
#[derive(Debug, Clone, Copy, Default, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TileJsonFormat {
    /// Mapbox Terrain-RGB PNG.
    #[default]
    Png,
    /// Terrarium PNG.
    Terrarium,
    /// Float32 GeoTIFF.
    Tif,
    /// Grey hillshade PNG, for display (not heights).
    Hillshade,
    /// Slope PNG in colours, for display (the TileJSON's `legend` says which).
    Slope,
    /// The heights' confidence (0–1), Float32 GeoTIFF.
    Confidence,
    /// Contour lines as Mapbox Vector Tiles (layer `contours`).
    Contours,
    /// Grey true orthophoto PNG of the layer's images, for display (layers of images).
    Ortho,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct TileJsonQuery {
    /// Tile encoding the `tiles` URLs use (default png = Terrain-RGB).
    pub format: Option<TileJsonFormat>,
    /// Heights the `tiles` URLs give: above the ellipsoid (default) or the EGM96 geoid.
    #[param(inline)]
    pub heights: Option<crate::heights::Heights>,
    /// For `format=contours`: the height between lines (m); default about 20 levels over
    /// the layer's heights. The `tiles` URLs carry it, so every tile has the same levels.
    #[param(exclusive_minimum = 0.0)]
    pub interval_m: Option<f64>,
}

/// The query a tile URL carries for `heights` ("" for the default, ellipsoidal heights).
fn heights_query(heights: Option<crate::heights::Heights>) -> &'static str {
    match heights.unwrap_or_default() {
        crate::heights::Heights::Ellipsoid => "",
        crate::heights::Heights::Egm96 => "?heights=egm96",
    }
}

/// The query of a contour tile URL: its interval, and heights above the geoid if asked.
fn contours_query(interval_m: f64, heights: Option<crate::heights::Heights>) -> String {
    match heights_query(heights).strip_prefix('?') {
        Some(h) => format!("?interval_m={interval_m}&{h}"),
        None => format!("?interval_m={interval_m}"),
    }
}

fn base_url(state: &AppState, headers: &HeaderMap) -> String {
    if let Some(url) = &state.public_url {
        return url.trim_end_matches('/').to_string();
    }
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .filter(|h| {
            h.chars()
                .all(|c| c.is_ascii_alphanumeric() || ".-:[]".contains(c))
        })
        .unwrap_or("localhost");
    format!("http://{host}")
}

pub(crate) fn find_layer(state: &AppState, name: &str) -> Result<usize, ApiError> {
    state.tiles.layer_index(name).ok_or_else(|| {
        let known: Vec<&str> = state.tiles.layers.iter().map(|l| l.name.as_str()).collect();
        ApiError::not_found(format!(
            "unknown layer '{name}'; layers: {}",
            known.join(", ")
        ))
    })
}

/// TileJSON 3.0.0 for a layer, for MapLibre/Mapbox terrain sources and QGIS.
#[utoipa::path(
    get,
    path = "/layers/{layer}/tilejson.json",
    params(("layer" = String, Path, description = "Layer name"), TileJsonQuery, LightingQuery),
    responses(
        (status = 200, description = "TileJSON", body = TileJson),
        (status = 400, description = "Bad query", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "interval_m not a positive number, or a lighting value out of range", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn tilejson(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
    Query(query): Query<TileJsonQuery>,
    Query(lighting): Query<LightingQuery>,
    headers: HeaderMap,
) -> Result<Json<TileJson>, ApiError> {
    let index = find_layer(&state, &layer)?;
    let layer = &state.tiles.layers[index];
    let meta = layer.source.metadata();
    let format = query.format.unwrap_or_default();
    let (suffix, encoding) = match format {
        TileJsonFormat::Png => ("png", Some("mapbox")),
        TileJsonFormat::Terrarium => ("terrarium.png", Some("terrarium")),
        TileJsonFormat::Tif => ("tif", None),
        TileJsonFormat::Hillshade => ("hillshade.png", None),
        TileJsonFormat::Slope => ("slope.png", None),
        TileJsonFormat::Confidence => ("confidence.tif", None),
        TileJsonFormat::Contours => ("contours.mvt", None),
        TileJsonFormat::Ortho if layer.source.images().is_empty() => {
            return Err(ApiError::not_found(format!(
                "layer '{}' is read from a DSM raster: orthophoto tiles need a layer computed from images",
                layer.name
            )))
        }
        TileJsonFormat::Ortho => ("ortho.png", None),
    };
    let maxzoom = layer_maxzoom(layer);
    let minzoom = layer.source.min_served_zoom();
    let interval_m = match query.interval_m {
        Some(i) if i > 0.0 && i.is_finite() => i,
        Some(_) => {
            return Err(ApiError::unprocessable(
                "interval_m must be a positive number",
            ))
        }
        None => crate::contours::default_tile_interval_m(meta.height_range_m),
    };
    // Checked whatever the format, as interval_m is.
    lighting.key()?;
    let (url_query, vector_layers) = match format {
        TileJsonFormat::Contours => (
            contours_query(interval_m, query.heights),
            Some(vec![VectorLayer {
                id: crate::contours::TILE_LAYER.into(),
                description: format!(
                    "Contour lines every {interval_m} m: elev_m the height (m), index every fifth line"
                ),
                fields: [("elev_m", "Number"), ("index", "Boolean")]
                    .into_iter()
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect(),
                minzoom,
                maxzoom,
            }]),
        ),
        TileJsonFormat::Hillshade => (lighting.url_query(), None),
        // Like interval_m for contours, the lighting applies to hillshades only.
        _ => (heights_query(query.heights).to_string(), None),
    };
    let b = meta.bounds;
    Ok(Json(TileJson {
        tilejson: "3.0.0".into(),
        name: layer.name.clone(),
        description: match query.heights.unwrap_or_default() {
            crate::heights::Heights::Ellipsoid => meta.description.clone(),
            crate::heights::Heights::Egm96 => {
                format!("{}; heights above the EGM96 geoid", meta.description)
            }
        },
        scheme: "xyz".into(),
        tiles: vec![format!(
            "{}/layers/{}/tiles/{{z}}/{{x}}/{{y}}.{suffix}{url_query}",
            base_url(&state, &headers),
            layer.name,
        )],
        minzoom,
        maxzoom,
        bounds: b.as_array(),
        center: [
            (b.west_deg + b.east_deg) / 2.0,
            (b.south_deg + b.north_deg) / 2.0,
            maxzoom.saturating_sub(2) as f64,
        ],
        encoding: encoding.map(String::from),
        vector_layers,
        legend: matches!(format, TileJsonFormat::Slope).then(slope_legend),
    }))
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PointQuery {
    /// Longitude (degrees, WGS 84), −180 to 180.
    #[param(minimum = -180.0, maximum = 180.0)]
    pub lon: f64,
    /// Latitude (degrees, WGS 84), within Web Mercator's ±85.0511°.
    #[param(minimum = -85.05112877980659, maximum = 85.05112877980659)]
    pub lat: f64,
    /// Height above the ellipsoid (default, as the layer holds it) or the EGM96 geoid.
    #[param(inline)]
    pub heights: Option<crate::heights::Heights>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct GdalWmsQuery {
    /// Heights the described tiles give: above the ellipsoid (default) or the EGM96 geoid.
    #[param(inline)]
    pub heights: Option<crate::heights::Heights>,
    /// What the described raster holds: the heights (default) or their confidence (0–1,
    /// the `.confidence.tif` tiles).
    #[param(inline)]
    pub values: Option<WmsValues>,
}

/// What a GDAL WMS description's raster holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum WmsValues {
    #[default]
    Heights,
    Confidence,
}

/// A `<GDAL_WMS>` service description of a layer: GDAL's own WMS driver (any GDAL tool,
/// QGIS) reads it as a Float32 EPSG:3857 raster with overviews over the layer's GeoTIFF
/// tiles (heights, or with `?values=confidence` their confidence), without the DSMTILES
/// plugin: `gdalinfo http://HOST/layers/LAYER/gdal_wms.xml`.
#[utoipa::path(
    get,
    path = "/layers/{layer}/gdal_wms.xml",
    params(("layer" = String, Path, description = "Layer name"), GdalWmsQuery),
    responses(
        (status = 200, description = "GDAL WMS service description (TMS mini-driver)", body = String, content_type = "application/xml"),
        (status = 400, description = "Bad query", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn gdal_wms(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
    Query(query): Query<GdalWmsQuery>,
    headers: HeaderMap,
) -> Result<impl IntoResponse, ApiError> {
    let index = find_layer(&state, &layer)?;
    let layer = &state.tiles.layers[index];
    let meta = layer.source.metadata();
    let layer_url = format!("{}/layers/{}", base_url(&state, &headers), layer.name);
    let (tile_suffix, tile_query) = match query.values.unwrap_or_default() {
        WmsValues::Heights => ("tif", heights_query(query.heights)),
        WmsValues::Confidence => ("confidence.tif", ""),
    };
    let xml = crate::gdal_wms::service_description(&crate::gdal_wms::WmsLayer {
        layer_url: &layer_url,
        bounds: &meta.bounds,
        min_zoom: layer.source.min_served_zoom(),
        max_zoom: layer_maxzoom(layer),
        max_connections: state.tiles.pool.devices().len().clamp(2, 16),
        tile_suffix,
        tile_query,
    })
    .map_err(|e| ApiError::internal(format!("layer '{}': {e}", layer.name)))?;
    Ok(([(header::CONTENT_TYPE, "application/xml")], xml))
}

/// OGC WMTS 1.0.0 capabilities (RESTful) of every layer's hillshade and slope tiles (styles), for WMTS clients
/// (ArcGIS, QGIS, OpenLayers, GDAL's WMTS driver): `gdalinfo WMTS:http://HOST/wmts/1.0.0/WMTSCapabilities.xml`.
#[utoipa::path(
    get,
    path = "/wmts/1.0.0/WMTSCapabilities.xml",
    responses(
        (status = 200, description = "WMTS capabilities document", body = String, content_type = "application/xml")
    )
)]
pub async fn wmts_capabilities(
    State(state): State<SharedState>,
    headers: HeaderMap,
) -> Result<impl IntoResponse, ApiError> {
    let metas: Vec<_> = state
        .tiles
        .layers
        .iter()
        .map(|l| (l, l.source.metadata()))
        .collect();
    let layers: Vec<crate::wmts::WmtsLayer> = metas
        .iter()
        .map(|(l, meta)| crate::wmts::WmtsLayer {
            name: &l.name,
            description: &meta.description,
            bounds: &meta.bounds,
            min_zoom: l.source.min_served_zoom(),
            max_zoom: layer_maxzoom(l),
            ortho: !l.source.images().is_empty(),
        })
        .collect();
    let xml = crate::wmts::capabilities(&base_url(&state, &headers), &layers)
        .map_err(|e| ApiError::internal(format!("WMTS capabilities: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "application/xml")], xml))
}

/// Elevation at one position.
#[derive(Debug, Serialize, ToSchema)]
pub struct PointElevation {
    pub lon: f64,
    pub lat: f64,
    /// Height (m, bilinear in the source DSM) above the ellipsoid, or the geoid.
    pub height_m: f32,
    /// What `height_m` is measured from.
    pub heights: crate::heights::Heights,
    /// Confidence in [0, 1].
    pub confidence: f32,
}

/// Bilinear elevation and confidence at a longitude/latitude.
#[utoipa::path(
    get,
    path = "/layers/{layer}/point",
    params(("layer" = String, Path, description = "Layer name"), PointQuery),
    responses(
        (status = 200, description = "Elevation", body = PointElevation),
        (status = 400, description = "Missing or invalid lon/lat", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer, or no data at this position", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Compute queue full", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn point(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
    Query(query): Query<PointQuery>,
) -> Result<Json<PointElevation>, ApiError> {
    let index = find_layer(&state, &layer)?;
    let (lon, lat) = (query.lon, query.lat);
    engine::tiles::grid::lonlat_to_mercator(lon, lat)
        .map_err(|e| ApiError::bad_request(e.to_string()))?;
    // Through the tile cache where the source answers from tiles: repeated points near each
    // other cost one tile computation, not one each.
    let sample = crate::profile::sample_points(&state, index, &[(lon, lat)], ApiError::bad_request)
        .await?[0];
    let heights = query.heights.unwrap_or_default();
    match sample {
        Some(s) => {
            let mut height = [Some(s.height_m)];
            crate::heights::convert(heights, vec![(lon, lat)], &mut height).await?;
            Ok(Json(PointElevation {
                lon,
                lat,
                height_m: height[0].unwrap_or(s.height_m),
                heights,
                confidence: s.confidence,
            }))
        }
        None => Err(ApiError::not_found(format!(
            "layer '{layer}' has no elevation at lon {lon}, lat {lat}"
        ))),
    }
}

impl From<TileServiceError> for ApiError {
    fn from(e: TileServiceError) -> Self {
        tile_error(e)
    }
}

pub(crate) fn tile_error(e: TileServiceError) -> ApiError {
    match e {
        TileServiceError::Busy(m) => ApiError::busy(m),
        TileServiceError::Failed(m) => ApiError::internal(m),
    }
}

fn parse_coordinate(name: &str, text: &str) -> Result<u32, ApiError> {
    text.parse::<u32>().map_err(|_| {
        ApiError::bad_request(format!(
            "tile {name} '{text}' is not a non-negative integer"
        ))
    })
}

/// What to answer for a tile with no data.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum EmptyTile {
    /// 204 No Content.
    #[default]
    #[serde(rename = "204")]
    NoContent,
    /// 200 with a tile of nodata (NaN in GeoTIFF, the layer's nodata height in PNG).
    Tile,
}

#[derive(Debug, Deserialize)]
pub struct TileQuery {
    pub empty: Option<EmptyTile>,
    pub heights: Option<crate::heights::Heights>,
}

/// A hillshade's lighting, as gdaldem hillshade's `-az`, `-alt` and `-z`.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct LightingQuery {
    /// For hillshades: where the sun is, degrees clockwise from north (default 315).
    #[param(minimum = 0.0, maximum = 360.0)]
    pub azimuth_deg: Option<f64>,
    /// For hillshades: how high the sun is, degrees above the horizon (default 45).
    #[param(minimum = 0.0, maximum = 90.0)]
    pub altitude_deg: Option<f64>,
    /// For hillshades: the heights' vertical exaggeration (default 1; above 1 for subtle relief).
    #[param(minimum = 0.001, maximum = 10000.0)]
    pub z_factor: Option<f64>,
}

impl LightingQuery {
    fn given(&self) -> bool {
        self.azimuth_deg.is_some() || self.altitude_deg.is_some() || self.z_factor.is_some()
    }

    fn key(&self) -> Result<LightingKey, ApiError> {
        LightingKey::new(self.azimuth_deg, self.altitude_deg, self.z_factor)
            .map_err(ApiError::unprocessable)
    }

    /// The query string a hillshade tile URL carries ("" when nothing is given).
    fn url_query(&self) -> String {
        let parts: Vec<String> = [
            ("azimuth_deg", self.azimuth_deg),
            ("altitude_deg", self.altitude_deg),
            ("z_factor", self.z_factor),
        ]
        .iter()
        .filter_map(|(name, value)| value.map(|v| format!("{name}={v}")))
        .collect();
        if parts.is_empty() {
            String::new()
        } else {
            format!("?{}", parts.join("&"))
        }
    }
}

/// The one route behind all tile URLs: `/layers/{layer}/tiles/{z}/{x}/{y}[@2x].{tif|png|terrarium.png|hillshade.png|slope.png|slope.tif|aspect.tif|confidence.tif|ortho.png}`.
async fn tile(
    State(state): State<SharedState>,
    Path((layer, z, x, file)): Path<(String, String, String, String)>,
    Query(query): Query<TileQuery>,
    Query(contour_query): Query<crate::contours::ContourTileQuery>,
    Query(lighting): Query<LightingQuery>,
    headers: HeaderMap,
) -> Result<Response<Body>, ApiError> {
    let index = find_layer(&state, &layer)?;
    if let Some(y) = file.strip_suffix(".contours.mvt") {
        return contour_tile(&state, index, (&z, &x, y), &query, &contour_query).await;
    }
    let (y, size, format) = TileFormat::parse_segment(&file).ok_or_else(|| {
        ApiError::not_found(format!(
            "'{file}' is not a tile name: expected {{y}}.tif, {{y}}.png, {{y}}.terrarium.png, {{y}}.hillshade.png, {{y}}.slope.png, {{y}}.slope.tif, {{y}}.aspect.tif, {{y}}.confidence.tif, {{y}}.ortho.png (optionally with @2x before the extension) or {{y}}.contours.mvt"
        ))
    })?;
    let (z, x, y) = (
        parse_coordinate("z", &z)?,
        parse_coordinate("x", &x)?,
        parse_coordinate("y", y)?,
    );
    if format == TileFormat::Ortho && state.tiles.layers[index].source.images().is_empty() {
        return Err(ApiError::not_found(format!(
            "layer '{layer}' is read from a DSM raster: orthophoto tiles need a layer computed from images"
        )));
    }
    let tile = served_tile(&state, index, z, x, y)?;
    let heights = query.heights.unwrap_or_default();
    if lighting.given() && format != TileFormat::Hillshade {
        return Err(ApiError::bad_request(format!(
            "azimuth_deg, altitude_deg and z_factor light hillshade tiles, not .{} tiles",
            format.suffix()
        )));
    }
    let lighting = lighting.key()?;
    let body = state
        .tiles
        .tile(
            index,
            tile,
            size,
            TileEncoding {
                format,
                heights: heights.into(),
                lighting,
            },
            Priority::Interactive,
        )
        .await
        .map_err(tile_error)?;
    let not_modified = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| {
            v.split(',')
                .any(|tag| tag.trim() == body.etag || tag.trim() == "*")
        });
    let mut response = if not_modified {
        let mut r = Response::new(Body::empty());
        *r.status_mut() = StatusCode::NOT_MODIFIED;
        r
    } else {
        match &body.bytes {
            Some(bytes) => {
                let mut r = Response::new(Body::from(bytes.clone()));
                r.headers_mut().insert(
                    header::CONTENT_TYPE,
                    HeaderValue::from_static(format.content_type()),
                );
                r
            }
            None if query.empty == Some(EmptyTile::Tile) => {
                let nodata = state.tiles.layers[index].nodata_height_m;
                let bytes = tokio::task::spawn_blocking(move || {
                    crate::tile_cache::encode_empty(tile, size, format, heights.into(), nodata)
                })
                .await
                .map_err(|e| ApiError::internal(e.to_string()))?
                .map_err(tile_error)?;
                let mut r = Response::new(Body::from(bytes));
                r.headers_mut().insert(
                    header::CONTENT_TYPE,
                    HeaderValue::from_static(format.content_type()),
                );
                r
            }
            None => {
                let mut r = Response::new(Body::empty());
                *r.status_mut() = StatusCode::NO_CONTENT;
                r
            }
        }
    };
    let h = response.headers_mut();
    if let Some(v) = &body.etag_header {
        h.insert(header::ETAG, v.clone());
    }
    h.insert(header::CACHE_CONTROL, state.tile_cache_control.clone());
    Ok(response)
}

/// Tile z/x/y of the layer, refused below the layer's minimum zoom.
fn served_tile(state: &AppState, index: usize, z: u32, x: u32, y: u32) -> Result<TileId, ApiError> {
    let tile = TileId::new(z, x, y).map_err(|e| ApiError::not_found(e.to_string()))?;
    let layer = &state.tiles.layers[index];
    let source = &layer.source;
    let min_zoom = source.min_served_zoom();
    if tile.z < min_zoom {
        return Err(ApiError::not_found(format!(
            "zoom {z} is below layer '{}''s minimum zoom {min_zoom}: tiles this coarse would cost too much to build ({} zooms are down-sampled below the lowest computed zoom {})",
            layer.name,
            source.zooms_from_children(),
            source.min_compute_zoom()
        )));
    }
    Ok(tile)
}

/// A contour vector tile (`{y}.contours.mvt`).
async fn contour_tile(
    state: &SharedState,
    index: usize,
    (z, x, y): (&str, &str, &str),
    query: &TileQuery,
    contour_query: &crate::contours::ContourTileQuery,
) -> Result<Response<Body>, ApiError> {
    let (z, x, y) = (
        parse_coordinate("z", z)?,
        parse_coordinate("x", x)?,
        parse_coordinate("y", y)?,
    );
    let tile = served_tile(state, index, z, x, y)?;
    let heights = query.heights.unwrap_or_default();
    let bytes = crate::contours::contour_tile(state, index, tile, heights, contour_query).await?;
    let mut response = match bytes {
        None if query.empty != Some(EmptyTile::Tile) => {
            let mut r = Response::new(Body::empty());
            *r.status_mut() = StatusCode::NO_CONTENT;
            r
        }
        bytes => {
            let mut r = Response::new(Body::from(bytes.unwrap_or_default()));
            r.headers_mut().insert(
                header::CONTENT_TYPE,
                HeaderValue::from_static(crate::contours::MVT_CONTENT_TYPE),
            );
            r
        }
    };
    response
        .headers_mut()
        .insert(header::CACHE_CONTROL, state.tile_cache_control.clone());
    Ok(response)
}

/// Documents the contour vector tiles, served by [`tile`].
#[utoipa::path(
    get,
    path = "/layers/{layer}/tiles/{z}/{x}/{y}.contours.mvt",
    params(
        ("layer" = String, Path, description = "Layer name"),
        ("z" = u32, Path, description = "Zoom level, 0–30"),
        ("x" = u32, Path, description = "Column, 0 to 2^z − 1, west to east"),
        ("y" = u32, Path, description = "Row, 0 to 2^z − 1, north to south"),
        ("interval_m" = Option<f64>, Query, description = "Height between lines (m); default the same on every tile of the layer, about 20 levels over its heights (TileJSON `?format=contours` names it)", exclusive_minimum = 0.0),
        ("offset_m" = Option<f64>, Query, description = "Lines at offset_m + k × interval_m (m); default 0"),
        ("empty" = Option<EmptyTile>, Query, description = "Where the tile holds no data: `204` (default) answers 204 No Content, `tile` an empty vector tile"),
        ("heights" = Option<crate::heights::Heights>, Query, description = "Heights above the ellipsoid (default) or the EGM96 geoid")
    ),
    responses(
        (status = 200, description = "Mapbox Vector Tile 2.1, extent 4096: layer `contours`, one MultiLineString per level with `elev_m` (m) and `index` (every fifth level from offset_m); clipped to the tile, lines continuing into the neighbouring tiles", content_type = "application/vnd.mapbox-vector-tile", body = Vec<u8>,
         headers(("Cache-Control" = String))),
        (status = 204, description = "The tile holds no data"),
        (status = 400, description = "z, x or y is not an integer, or a bad parameter", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer, or z/x/y outside the tile matrix or below the layer's zooms", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "interval_m too small for the tile's heights", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "interval_m not above 0", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Compute queue full; retry after Retry-After seconds", body = Problem, content_type = "application/problem+json",
         headers(("Retry-After" = u32)))
    )
)]
#[allow(dead_code)]
fn tile_contours() {}

/// Documents one tile URL form; all are served by [`tile`] through one route, since the
/// router matches whole path segments and `{y}.tif` is one segment.
macro_rules! tile_doc {
    ($fn_name:ident, $path:literal, $content_type:literal, $what:literal $(, $param:tt)*) => {
        #[doc = $what]
        #[utoipa::path(
            get,
            path = $path,
            params(
                ("layer" = String, Path, description = "Layer name"),
                ("z" = u32, Path, description = "Zoom level, 0–30"),
                ("x" = u32, Path, description = "Column, 0 to 2^z − 1, west to east"),
                ("y" = u32, Path, description = "Row, 0 to 2^z − 1, north to south"),
                ("empty" = Option<EmptyTile>, Query, description = "Where the tile holds no data: `204` (default) answers 204 No Content, `tile` a tile of nodata"),
                ("heights" = Option<crate::heights::Heights>, Query, description = "Heights above the ellipsoid (default) or the EGM96 geoid")
                $(, $param)*
            ),
            responses(
                (status = 200, description = $what, content_type = $content_type, body = Vec<u8>,
                 headers(("ETag" = String), ("Cache-Control" = String))),
                (status = 204, description = "The tile is wholly outside the layer's coverage"),
                (status = 304, description = "Not modified (If-None-Match matched the ETag)"),
                (status = 400, description = "z, x or y is not an integer, a bad `empty` or `heights` value, or lighting given for a tile that is not a hillshade", body = Problem, content_type = "application/problem+json"),
                (status = 404, description = "Unknown layer, or z/x/y outside the tile matrix", body = Problem, content_type = "application/problem+json"),
                (status = 422, description = "A hillshade's azimuth_deg, altitude_deg or z_factor out of range", body = Problem, content_type = "application/problem+json"),
                (status = 503, description = "Compute queue full; retry after Retry-After seconds", body = Problem, content_type = "application/problem+json",
                 headers(("Retry-After" = u32)))
            )
        )]
        #[allow(dead_code)]
        fn $fn_name() {}
    };
}

tile_doc!(
    tile_tif,
    "/layers/{layer}/tiles/{z}/{x}/{y}.tif",
    "image/tiff; application=geotiff",
    "Float32 GeoTIFF tile, 256 px, EPSG:3857, NaN nodata, single band."
);
tile_doc!(
    tile_tif_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.tif",
    "image/tiff; application=geotiff",
    "Float32 GeoTIFF tile, 512 px, EPSG:3857, NaN nodata, single band."
);
tile_doc!(
    tile_png,
    "/layers/{layer}/tiles/{z}/{x}/{y}.png",
    "image/png",
    "Mapbox Terrain-RGB PNG tile, 256 px: h = −10000 + (R·65536 + G·256 + B)·0.1."
);
tile_doc!(
    tile_png_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.png",
    "image/png",
    "Mapbox Terrain-RGB PNG tile, 512 px."
);
tile_doc!(
    tile_terrarium,
    "/layers/{layer}/tiles/{z}/{x}/{y}.terrarium.png",
    "image/png",
    "Terrarium PNG tile, 256 px: h = R·256 + G + B/256 − 32768."
);
tile_doc!(
    tile_hillshade,
    "/layers/{layer}/tiles/{z}/{x}/{y}.hillshade.png",
    "image/png",
    "Hillshade PNG tile, 256 px, for display: grey and alpha, Horn's gradient, by default sun at azimuth 315°, altitude 45° (as gdaldem hillshade; azimuth_deg, altitude_deg and z_factor as its -az, -alt and -z), shaded with the neighbouring tiles' edges so tiles join without seams; transparent where there is no data.",
    LightingQuery
);
tile_doc!(
    tile_hillshade_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.hillshade.png",
    "image/png",
    "Hillshade PNG tile, 512 px.",
    LightingQuery
);
tile_doc!(
    tile_slope,
    "/layers/{layer}/tiles/{z}/{x}/{y}.slope.png",
    "image/png",
    "Slope PNG tile, 256 px, for display: RGBA, the slope (Horn's gradient, as gdaldem slope) in the colours of the legend of TileJSON `?format=slope` (light flat, dark steep: 0, 5, 15, 30, 45, 60, 90°), computed with the neighbouring tiles' edges so tiles join without seams; transparent where there is no data."
);
tile_doc!(
    tile_slope_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.slope.png",
    "image/png",
    "Slope PNG tile, 512 px."
);
tile_doc!(
    tile_slope_tif,
    "/layers/{layer}/tiles/{z}/{x}/{y}.slope.tif",
    "image/tiff; application=geotiff",
    "Slope GeoTIFF tile, 256 px, EPSG:3857: Float32 degrees from horizontal (0–90, Horn's gradient, as gdaldem slope), NaN nodata, computed with the neighbouring tiles' edges."
);
tile_doc!(
    tile_slope_tif_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.slope.tif",
    "image/tiff; application=geotiff",
    "Slope GeoTIFF tile, 512 px."
);
tile_doc!(
    tile_aspect_tif,
    "/layers/{layer}/tiles/{z}/{x}/{y}.aspect.tif",
    "image/tiff; application=geotiff",
    "Aspect GeoTIFF tile, 256 px, EPSG:3857: Float32 degrees clockwise from north (0 ≤ a < 360), the compass direction the surface faces downhill (Horn's gradient, as gdaldem aspect), NaN where flat or without data, computed with the neighbouring tiles' edges."
);
tile_doc!(
    tile_aspect_tif_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.aspect.tif",
    "image/tiff; application=geotiff",
    "Aspect GeoTIFF tile, 512 px."
);
tile_doc!(
    tile_confidence,
    "/layers/{layer}/tiles/{z}/{x}/{y}.confidence.tif",
    "image/tiff; application=geotiff",
    "Confidence GeoTIFF tile, 256 px, EPSG:3857: Float32 0 to 1 per pixel, how far the height is to be trusted (stereo layers: the share of pairwise DSMs supporting it, divided by 1 + their spread in metres; 1 where a DSM raster has data), NaN or 0 where there is no height."
);
tile_doc!(
    tile_confidence_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.confidence.tif",
    "image/tiff; application=geotiff",
    "Confidence GeoTIFF tile, 512 px."
);
tile_doc!(
    tile_ortho,
    "/layers/{layer}/tiles/{z}/{x}/{y}.ortho.png",
    "image/png",
    "Orthophoto PNG tile, 256 px, for display (layers computed from images; 404 for a layer read from a DSM raster): grey and alpha, the layer's images laid on the tile's heights as a true orthophoto, each pixel from the most nadir image that sees it (rays traced over the tile and its neighbours), the values of the layer's `image_display_range` black and white; transparent where no image sees the ground or there is no height. `heights` does not change it."
);
tile_doc!(
    tile_ortho_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.ortho.png",
    "image/png",
    "Orthophoto PNG tile, 512 px."
);
tile_doc!(
    tile_terrarium_2x,
    "/layers/{layer}/tiles/{z}/{x}/{y}@2x.terrarium.png",
    "image/png",
    "Terrarium PNG tile, 512 px."
);

async fn openapi_json() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

async fn count_requests(
    State(state): State<SharedState>,
    request: axum::extract::Request,
    next: Next,
) -> axum::response::Response {
    let response = next.run(request).await;
    state.tiles.metrics.request(response.status().as_u16());
    response
}

async fn fallback() -> ApiError {
    ApiError::not_found("no such resource; see /openapi.json for the routes")
}

/// The service's routes with problem+json errors, panic catching and request counting.
pub fn router(state: SharedState) -> Router {
    let router = Router::new()
        .route("/", get(crate::pages::index))
        .route("/assets/viewer.js", get(crate::pages::viewer_js))
        .route("/assets/viewer.css", get(crate::pages::viewer_css))
        .route("/layers/{layer}/viewer", get(crate::pages::viewer))
        .route("/health", get(health))
        .route("/metrics", get(metrics))
        .route("/openapi.json", get(openapi_json))
        .route("/layers", get(list_layers))
        .route("/layers/{layer}/tilejson.json", get(tilejson))
        .route("/layers/{layer}/gdal_wms.xml", get(gdal_wms))
        .route("/wmts/1.0.0/WMTSCapabilities.xml", get(wmts_capabilities))
        .route("/layers/{layer}/point", get(point))
        .route("/layers/{layer}/profile", post(crate::profile::profile))
        .route("/layers/{layer}/contours", get(crate::contours::contours))
        .route(
            "/layers/{layer}/statistics",
            post(crate::statistics::statistics),
        )
        .route(
            "/layers/{layer}/compare",
            post(crate::comparison::compare_layers),
        )
        .route("/layers/{layer}/tiles/{z}/{x}/{file}", get(tile))
        .merge(jobs::routes())
        .fallback(fallback)
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(middleware::map_response(ensure_problem_json))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            count_requests,
        ))
        // gzip where the client asks for it: JSON, XML, HTML, CSV; never the tiles, which
        // are compressed images already.
        .layer(tower_http::compression::CompressionLayer::new().gzip(true));
    // Outermost, so that preflights are answered and errors carry the headers too.
    let router = match state.cors_origins.layer() {
        Some(cors) => router.layer(cors),
        None => router,
    };
    router.with_state(state)
}

/// The OpenAPI document as YAML, exactly as committed at `openapi/openapi.yaml`.
pub fn openapi_yaml() -> Result<String, serde_json::Error> {
    ApiDoc::openapi()
        .to_yaml()
        .map_err(serde::de::Error::custom)
}
