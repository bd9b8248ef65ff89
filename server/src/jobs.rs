//! Background jobs: a DSM of an area of interest, assembled from the layer's tiles at the
//! asked resolution (computed at background priority through the same caches as tile
//! requests), resampled into the asked CRS (default: the AOI's UTM zone) and written as a
//! Cloud-Optimised GeoTIFF; or what is derived from that DSM: its DTM, its nDSM, or the
//! layer's images laid on it (a true orthophoto).

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::http::{header, HeaderValue, Response, StatusCode};
use axum::routing::{get, post};
use axum::{Json, Router};
use engine::dtm::GroundFilter;
use engine::gis::{
    crs_units_per_metre, polygons_in_crs, DsmBand, Geoid, HeightReference, LonLatPolygon,
};
use engine::image::Image;
use engine::rasterize::{cells_inside, GridSpec};
use engine::tiles::grid::{lonlat_to_mercator, tile_range, zoom_for_gsd, LonLatBounds};
use engine::tiles::resample::{apply_many, with_transform, GeoRaster};
use engine::tiles::{TileId, TileSize};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::api::SharedState;
use crate::compute::Priority;
use crate::heights::Heights;
use crate::problem::{ApiError, Problem};
use crate::tile_cache::{TileService, TileServiceError};

/// Limits on what one job may ask for.
#[derive(Debug, Clone, Copy)]
pub struct JobLimits {
    pub max_area_km2: f64,
    pub max_pixels: u64,
}

impl Default for JobLimits {
    fn default() -> Self {
        Self {
            max_area_km2: 25.0,
            max_pixels: 50_000_000,
        }
    }
}

/// A GeoJSON Polygon or MultiPolygon (lon/lat, WGS 84). A polygon is an outer ring, then
/// holes; each position is [longitude, latitude] (an altitude, if given, is ignored).
#[derive(Debug, Clone, Deserialize, Serialize, ToSchema)]
#[serde(tag = "type")]
pub enum AoiGeometry {
    Polygon {
        coordinates: Vec<Vec<Vec<f64>>>,
    },
    MultiPolygon {
        coordinates: Vec<Vec<Vec<Vec<f64>>>>,
    },
}

/// Rings of positions: an outer ring, then its holes.
type Polygon = Vec<Vec<Vec<f64>>>;

impl AoiGeometry {
    fn polygons(&self) -> Vec<&Polygon> {
        match self {
            Self::Polygon { coordinates } => vec![coordinates],
            Self::MultiPolygon { coordinates } => coordinates.iter().collect(),
        }
    }
}

/// Output format of a job. Only Cloud-Optimised GeoTIFF for now.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum JobFormat {
    #[default]
    Cog,
}

/// What a job writes: the surface (DSM), the bare ground under its buildings and trees
/// (DTM), their heights above that ground (nDSM = DSM − DTM), or the layer's images laid on
/// its DSM (`ortho`: a true orthophoto, for layers computed from images).
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, ToSchema, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum JobProduct {
    #[default]
    Dsm,
    Dtm,
    Ndsm,
    Ortho,
}

/// Ground filtering (SMRF, as PDAL's `filters.smrf`) for the `dtm` and `ndsm` products;
/// every field optional, PDAL's defaults otherwise. In cities seen from satellites use
/// `window_m` 40 and `slope` 0.05 (blocks merge into wide objects); keep the defaults in
/// relief.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GroundFilterSettings {
    /// Largest window radius (m, default 18): over half the width of the widest object.
    #[schema(exclusive_minimum = 0, maximum = 1000)]
    pub window_m: Option<f64>,
    /// Terrain slope tolerated (rise over run, default 0.15).
    #[schema(exclusive_minimum = 0, maximum = 10)]
    pub slope: Option<f64>,
    /// Height from the provisional terrain still ground (m, default 0.5).
    #[schema(exclusive_minimum = 0, maximum = 100)]
    pub threshold_m: Option<f64>,
    /// Widening of that tolerance per unit of terrain slope (m, default 1.25).
    #[schema(minimum = 0, maximum = 100)]
    pub scalar: Option<f64>,
}

impl GroundFilterSettings {
    fn filter(&self) -> GroundFilter {
        let d = GroundFilter::default();
        GroundFilter {
            window_m: self.window_m.unwrap_or(d.window_m),
            slope: self.slope.unwrap_or(d.slope),
            threshold_m: self.threshold_m.unwrap_or(d.threshold_m),
            scalar: self.scalar.unwrap_or(d.scalar),
        }
    }
}

/// A request for the DSM (or DTM, nDSM, orthophoto) of an area.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    /// Layer to take heights from.
    pub layer: String,
    /// West, south, east, north (degrees). Exactly one of `bbox` and `geometry`.
    #[schema(min_items = 4, max_items = 4)]
    pub bbox: Option<Vec<f64>>,
    /// A GeoJSON Polygon or MultiPolygon; pixels outside it are nodata.
    pub geometry: Option<AoiGeometry>,
    /// Output pixel size (m); default the layer's native GSD. In a geographic CRS the
    /// cells are square in degrees, this many metres along the meridian.
    pub resolution_m: Option<f64>,
    /// Output CRS, e.g. "EPSG:32740" or "EPSG:4326" (any projected or geographic CRS PROJ
    /// knows); default the UTM zone of the AOI's centre.
    pub crs: Option<String>,
    #[serde(default)]
    pub format: JobFormat,
    /// Heights above the ellipsoid (default) or the EGM96 geoid.
    #[serde(default)]
    pub heights: Heights,
    /// `dsm` (default), `dtm`, `ndsm`, or `ortho` (the images of a layer computed from
    /// images, orthorectified onto its DSM: each cell from the most nadir image that sees
    /// it, NaN where none does; the image values as they are, whatever `heights` says).
    #[serde(default)]
    pub product: JobProduct,
    /// Ground filtering settings of the `dtm` and `ndsm` products.
    pub ground_filter: Option<GroundFilterSettings>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

/// A job's state and progress.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct JobInfo {
    pub id: String,
    pub state: JobState,
    pub layer: String,
    pub crs: String,
    pub resolution_m: f64,
    pub heights: Heights,
    pub product: JobProduct,
    pub width: u64,
    pub height: u64,
    pub tiles_done: u64,
    pub tiles_total: u64,
    /// Estimated seconds until done, once some tiles are done.
    pub eta_s: Option<f64>,
    /// Why the job failed.
    pub error: Option<String>,
    /// Where the result is, once succeeded.
    pub dsm_url: Option<String>,
}

struct Job {
    id: String,
    layer_index: usize,
    layer: String,
    aoi: LonLatBounds,
    geometry: Option<AoiGeometry>,
    zoom: u8,
    resolution_m: f64,
    heights: Heights,
    product: JobProduct,
    ground_filter: GroundFilter,
    /// The output raster: a north-up grid in the requested CRS.
    grid: GridSpec,
    output: PathBuf,
    state: Mutex<(JobState, Option<String>)>,
    cancel: AtomicBool,
    done: AtomicUsize,
    total: AtomicUsize,
    started: Instant,
}

impl Job {
    fn info(&self) -> JobInfo {
        let (state, error) = self
            .state
            .lock()
            .map(|s| s.clone())
            .unwrap_or((JobState::Failed, None));
        let done = self.done.load(Ordering::Relaxed) as u64;
        let total = self.total.load(Ordering::Relaxed) as u64;
        let eta_s = (state == JobState::Running && done > 0).then(|| {
            self.started.elapsed().as_secs_f64() / done as f64 * (total - done.min(total)) as f64
        });
        JobInfo {
            id: self.id.clone(),
            state,
            layer: self.layer.clone(),
            crs: self.grid.crs.clone(),
            resolution_m: self.resolution_m,
            heights: self.heights,
            product: self.product,
            width: self.grid.width as u64,
            height: self.grid.height as u64,
            tiles_done: done,
            tiles_total: total,
            eta_s,
            error,
            dsm_url: (state == JobState::Succeeded).then(|| format!("/jobs/{}/dsm.tif", self.id)),
        }
    }

    fn set_state(&self, state: JobState, error: Option<String>) {
        if let Ok(mut s) = self.state.lock() {
            // A cancelled job stays cancelled.
            if s.0 != JobState::Cancelled {
                *s = (state, error);
            }
        }
    }
}

/// All jobs of this server process.
pub struct JobStore {
    jobs: Mutex<HashMap<String, Arc<Job>>>,
    dir: PathBuf,
    limits: JobLimits,
    next_id: AtomicUsize,
}

impl JobStore {
    /// Results are written under `dir`.
    pub fn new(dir: PathBuf, limits: JobLimits) -> std::io::Result<Self> {
        std::fs::create_dir_all(&dir)?;
        Ok(Self {
            jobs: Mutex::new(HashMap::new()),
            dir,
            limits,
            next_id: AtomicUsize::new(1),
        })
    }

    fn get(&self, id: &str) -> Result<Arc<Job>, ApiError> {
        self.jobs
            .lock()
            .ok()
            .and_then(|j| j.get(id).cloned())
            .ok_or_else(|| ApiError::not_found(format!("no job '{id}'")))
    }
}

pub fn routes() -> Router<SharedState> {
    Router::new()
        .route("/jobs", post(create_job))
        .route("/jobs/{id}", get(get_job).delete(delete_job))
        .route("/jobs/{id}/dsm.tif", get(job_dsm))
}

/// The AOI's lon/lat box, validating bbox or polygon.
fn aoi_bounds(request: &JobRequest) -> Result<LonLatBounds, ApiError> {
    let check_position = |lon: f64, lat: f64| {
        lonlat_to_mercator(lon, lat)
            .map(|_| ())
            .map_err(|e| ApiError::unprocessable(format!("AOI: {e}")))
    };
    match (&request.bbox, &request.geometry) {
        (Some(_), Some(_)) => Err(ApiError::unprocessable("give either `bbox` or `geometry`, not both")),
        (None, None) => Err(ApiError::unprocessable("the AOI is missing: give `bbox` [west, south, east, north] or a GeoJSON Polygon `geometry`")),
        (Some(bbox), None) => {
            let &[w, s, e, n] = bbox.as_slice() else {
                return Err(ApiError::unprocessable(format!(
                    "bbox has {} numbers; give 4: [west, south, east, north]",
                    bbox.len()
                )));
            };
            check_position(w, s)?;
            check_position(e, n)?;
            LonLatBounds::new(w, s, e, n).map_err(|e| ApiError::unprocessable(format!("bbox: {e}")))
        }
        (None, Some(geometry)) => {
            let polygons = geometry.polygons();
            if polygons.is_empty() {
                return Err(ApiError::unprocessable("geometry: the multi-polygon has no polygons"));
            }
            let (mut w, mut s, mut e, mut n) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for polygon in polygons {
                if let Some(p) = polygon.iter().flatten().find(|p| !(2..=3).contains(&p.len())) {
                    return Err(ApiError::unprocessable(format!(
                        "geometry: position {p:?} must be [longitude, latitude] (optionally with altitude)"
                    )));
                }
                let outer = polygon
                    .first()
                    .ok_or_else(|| ApiError::unprocessable("geometry: a polygon has no rings"))?;
                if polygon.iter().any(|ring| ring.len() < 4 || ring.first() != ring.last()) {
                    return Err(ApiError::unprocessable("geometry: every ring needs at least 4 positions and must be closed"));
                }
                for p in polygon.iter().flatten() {
                    check_position(p[0], p[1])?;
                }
                for p in outer {
                    let (lon, lat) = (p[0], p[1]);
                    w = w.min(lon);
                    e = e.max(lon);
                    s = s.min(lat);
                    n = n.max(lat);
                }
            }
            LonLatBounds::new(w, s, e, n).map_err(|e| ApiError::unprocessable(format!("geometry: {e}")))
        }
    }
}

/// Approximate area of a lon/lat box (km²) on the sphere.
fn area_km2(b: &LonLatBounds) -> f64 {
    let r_km = 6_371.008_8;
    let lat = |d: f64| d.to_radians().sin();
    r_km * r_km
        * (b.east_deg - b.west_deg).to_radians()
        * (lat(b.north_deg) - lat(b.south_deg)).abs()
}

/// The output grid covering the AOI in `crs`, snapped to multiples of the cell size (the
/// resolution in the CRS's units: metres, feet, or degrees along the meridian).
fn output_grid(aoi: &LonLatBounds, crs: &str, resolution_m: f64) -> Result<GridSpec, String> {
    let lat_c = (aoi.south_deg + aoi.north_deg) / 2.0;
    let cell = resolution_m * crs_units_per_metre(crs, lat_c).map_err(|e| e.to_string())?;
    let mut edge = Vec::new();
    const STEPS: usize = 16;
    for i in 0..=STEPS {
        let f = i as f64 / STEPS as f64;
        let lon = aoi.west_deg + f * (aoi.east_deg - aoi.west_deg);
        let lat = aoi.south_deg + f * (aoi.north_deg - aoi.south_deg);
        edge.extend([
            (lon, aoi.south_deg),
            (lon, aoi.north_deg),
            (aoi.west_deg, lat),
            (aoi.east_deg, lat),
        ]);
    }
    with_transform("EPSG:4326", crs, |t| {
        apply_many(t, &mut edge);
        Ok(())
    })
    .map_err(|e| format!("CRS '{crs}': {e}"))?;
    let finite: Vec<_> = edge
        .iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    if finite.len() < edge.len() {
        return Err(format!("the AOI cannot be expressed in CRS '{crs}'"));
    }
    let min_x = finite.iter().map(|p| p.0).fold(f64::MAX, f64::min);
    let max_x = finite.iter().map(|p| p.0).fold(f64::MIN, f64::max);
    let min_y = finite.iter().map(|p| p.1).fold(f64::MAX, f64::min);
    let max_y = finite.iter().map(|p| p.1).fold(f64::MIN, f64::max);
    // Sizes are bounded by the job limits, checked by the caller.
    Ok(GridSpec::aligned(crs, min_x, min_y, max_x, max_y, cell))
}

/// Start computing the DSM (or DTM, nDSM, orthophoto) of an area: bbox or GeoJSON polygon, resolution, CRS.
#[utoipa::path(
    post,
    path = "/jobs",
    request_body = JobRequest,
    responses(
        (status = 202, description = "Job accepted", body = JobInfo, headers(("Location" = String))),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "AOI area or output pixels over the server's limits", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid AOI, resolution, CRS or fields, or an orthophoto asked of a layer without images", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn create_job(
    State(state): State<SharedState>,
    body: Result<Json<JobRequest>, JsonRejection>,
) -> Result<Response<Body>, ApiError> {
    let Json(request) = body.map_err(|e| ApiError::new(e.status(), e.body_text()))?;
    let layer_index = state
        .tiles
        .layer_index(&request.layer)
        .ok_or_else(|| ApiError::not_found(format!("unknown layer '{}'", request.layer)))?;
    let aoi = aoi_bounds(&request)?;
    let layer = &state.tiles.layers[layer_index];
    let meta = layer.source.metadata();
    if !aoi.intersects(&meta.bounds) {
        return Err(ApiError::unprocessable(format!(
            "the AOI {:?} does not overlap layer '{}' ({:?})",
            aoi.as_array(),
            layer.name,
            meta.bounds.as_array()
        )));
    }
    if request.product == JobProduct::Ortho && layer.source.images().is_empty() {
        return Err(ApiError::unprocessable(format!(
            "product 'ortho' needs a layer computed from images: '{}' is read from a DSM raster",
            layer.name
        )));
    }
    let limits = state.jobs.limits;
    let area = area_km2(&aoi);
    if area > limits.max_area_km2 {
        return Err(ApiError::too_large(format!(
            "the AOI covers {area:.1} km², over this server's limit of {} km²",
            limits.max_area_km2
        )));
    }
    let resolution_m = request.resolution_m.unwrap_or(meta.native_gsd_m);
    if !(resolution_m.is_finite() && (0.05..=10_000.0).contains(&resolution_m)) {
        return Err(ApiError::unprocessable(format!(
            "resolution_m {resolution_m} must be between 0.05 and 10000 m"
        )));
    }
    let ground_filter = request.ground_filter.unwrap_or_default().filter();
    ground_filter.windows(resolution_m).map_err(|e| {
        ApiError::unprocessable(e.with_parameter_named(|name| format!("ground_filter.{name}")))
    })?;
    let (lon_c, lat_c) = (
        (aoi.west_deg + aoi.east_deg) / 2.0,
        (aoi.south_deg + aoi.north_deg) / 2.0,
    );
    let crs = request
        .crs
        .clone()
        .unwrap_or_else(|| format!("EPSG:{}", engine::geodesy::utm_epsg(lon_c, lat_c)));
    if crs.len() > 2_000 {
        return Err(ApiError::unprocessable("crs is too long"));
    }
    let grid = {
        let (crs, aoi) = (crs.clone(), aoi);
        tokio::task::spawn_blocking(move || output_grid(&aoi, &crs, resolution_m))
            .await
            .map_err(|e| ApiError::internal(e.to_string()))?
            .map_err(ApiError::unprocessable)?
    };
    let pixels = grid.width as u64 * grid.height as u64;
    if pixels > limits.max_pixels {
        return Err(ApiError::too_large(format!(
            "the output would be {}×{} = {pixels} pixels, over this server's limit of {}",
            grid.width, grid.height, limits.max_pixels
        )));
    }
    // Tiles no finer than the source, nor than the output needs.
    let zoom = zoom_for_gsd(resolution_m.max(meta.native_gsd_m), lat_c, 256)
        .map_err(|e| ApiError::unprocessable(e.to_string()))?
        .max(layer.source.min_served_zoom());
    let (xs, ys) = tile_range(&aoi, zoom).map_err(|e| ApiError::unprocessable(e.to_string()))?;
    let tiles_total = (xs.end() - xs.start() + 1) as u64 * (ys.end() - ys.start() + 1) as u64;
    if tiles_total * 256 * 256 > limits.max_pixels * 4 {
        return Err(ApiError::too_large(format!(
            "the AOI needs {tiles_total} tiles at zoom {zoom}, over this server's limit"
        )));
    }
    crate::heights::check_available(request.heights).await?;
    let n = state.jobs.next_id.fetch_add(1, Ordering::Relaxed);
    let id = format!("{:08x}{:04x}", std::process::id(), n);
    let job = Arc::new(Job {
        id: id.clone(),
        layer_index,
        layer: layer.name.clone(),
        aoi,
        geometry: request.geometry.clone(),
        zoom,
        resolution_m,
        heights: request.heights,
        product: request.product,
        ground_filter,
        output: state.jobs.dir.join(format!("{id}.tif")),
        grid,
        state: Mutex::new((JobState::Queued, None)),
        cancel: AtomicBool::new(false),
        done: AtomicUsize::new(0),
        total: AtomicUsize::new(tiles_total as usize),
        started: Instant::now(),
    });
    if let Ok(mut jobs) = state.jobs.jobs.lock() {
        jobs.insert(id.clone(), job.clone());
    }
    let tiles = state.tiles.clone();
    let running = job.clone();
    tokio::spawn(async move {
        running.set_state(JobState::Running, None);
        match run_job(&tiles, &running).await {
            Ok(()) if running.cancel.load(Ordering::Relaxed) => {}
            Ok(()) => running.set_state(JobState::Succeeded, None),
            Err(e) => {
                tracing::warn!("job {} failed: {e}", running.id);
                running.set_state(JobState::Failed, Some(e));
            }
        }
    });
    let mut response = Response::new(Body::from(
        serde_json::to_vec(&job.info()).unwrap_or_default(),
    ));
    *response.status_mut() = StatusCode::ACCEPTED;
    let h = response.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    if let Ok(v) = HeaderValue::from_str(&format!("/jobs/{id}")) {
        h.insert(header::LOCATION, v);
    }
    Ok(response)
}

static POST_PROCESSING: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(1);

async fn run_job(tiles: &TileService, job: &Job) -> Result<(), String> {
    let (xs, ys) = tile_range(&job.aoi, job.zoom).map_err(|e| e.to_string())?;
    let (nx, ny) = (
        (xs.end() - xs.start() + 1) as usize,
        (ys.end() - ys.start() + 1) as usize,
    );
    let mut mosaic = Image::filled(nx * 256, ny * 256, f32::NAN);
    for (j, y) in ys.clone().enumerate() {
        for (i, x) in xs.clone().enumerate() {
            if job.cancel.load(Ordering::Relaxed) {
                return Ok(());
            }
            let tile = TileId { z: job.zoom, x, y };
            let data = loop {
                match tiles
                    .data(
                        job.layer_index,
                        tile,
                        TileSize::Standard,
                        Priority::Background,
                    )
                    .await
                {
                    Err(TileServiceError::Busy(_)) => {
                        tokio::time::sleep(Duration::from_millis(50)).await
                    }
                    other => break other.map_err(|e| e.to_string())?,
                }
            };
            if let Some(data) = data.as_ref() {
                for row in 0..256 {
                    let dst = mosaic.index(i * 256, j * 256 + row);
                    mosaic.data[dst..dst + 256].copy_from_slice(data.heights.row(row));
                }
            }
            job.done.fetch_add(1, Ordering::Relaxed);
        }
    }
    let origin = TileId {
        z: job.zoom,
        x: *xs.start(),
        y: *ys.start(),
    }
    .pixel_grid(TileSize::Standard);
    let raster = GeoRaster {
        heights: mosaic,
        geo_transform: origin.geo_transform(),
        crs: "EPSG:3857".into(),
        crs_is_geographic: false,
    };
    let grid = job.grid.clone();
    let geometry = job.geometry.clone();
    let output = job.output.clone();
    let reference = HeightReference::from(job.heights);
    let (product, ground_filter, resolution_m) = (job.product, job.ground_filter, job.resolution_m);
    // Ground filtering and orthorectification cost seconds a job: one at a time, so that a
    // burst of such jobs queues instead of taking every core from the tiles being served.
    let _post_processing = match product {
        JobProduct::Dsm => None,
        _ => Some(POST_PROCESSING.acquire().await.map_err(|e| e.to_string())?),
    };
    if job.cancel.load(Ordering::Relaxed) {
        return Ok(());
    }
    let images = tiles.layers[job.layer_index].source.images().to_vec();
    tokio::task::spawn_blocking(move || -> Result<(), String> {
        let mut heights = raster
            .resample(&grid.crs, &grid.geotransform(), grid.width, grid.height)
            .map_err(|e| e.to_string())?;
        if product == JobProduct::Ortho {
            return write_orthophoto(heights, &images, &grid, geometry.as_ref(), &output);
        }
        // Filtered over the whole box before any polygon clips it: the ground beside the
        // polygon's edge still tells what stands inside it.
        if product != JobProduct::Dsm {
            let terrain = ground_filter
                .terrain(&heights, resolution_m)
                .map_err(|e| format!("ground filtering: {e}"))?;
            heights = match product {
                JobProduct::Ndsm => terrain.normalised(&heights),
                _ => terrain.dtm_m,
            };
        }
        if let Some(geometry) = &geometry {
            clip_to_geometry(&mut heights, &grid, geometry)?;
        }
        // A height above the ground is the same above the ellipsoid as above the geoid.
        let band = match product {
            JobProduct::Ndsm => DsmBand::HeightAboveGround,
            _ => DsmBand::Elevation(reference),
        };
        let geoid = match band {
            DsmBand::Elevation(reference) => {
                Geoid::for_reference(reference).map_err(|e| e.to_string())?
            }
            _ => None,
        };
        if let Some(geoid) = geoid {
            geoid
                .to_geoid_heights(&mut heights, &grid)
                .map_err(|e| e.to_string())?;
        }
        engine::tiles::resample::write_cog_of(
            &heights,
            &grid.crs,
            band,
            &grid.geotransform(),
            &output,
        )
        .map_err(|e| e.to_string())
    })
    .await
    .map_err(|e| e.to_string())?
}

/// The images laid on `heights_m` (above the ellipsoid, on `grid`) as a true orthophoto,
/// clipped to the job's polygon and written as a COG at `output`.
fn write_orthophoto(
    heights_m: Image<f32>,
    images: &[engine::dsm::InputImage],
    grid: &GridSpec,
    geometry: Option<&AoiGeometry>,
    output: &std::path::Path,
) -> Result<(), String> {
    use engine::ortho::{self, OrthoOptions, Surface};
    let gt = grid.geotransform();
    let surface = Surface::on_grid(heights_m, &grid.crs, &gt).map_err(|e| e.to_string())?;
    let mut mosaic =
        ortho::true_orthophoto(images, &surface, &OrthoOptions::default(), &mut |_| {})
            .map_err(|e| format!("orthorectifying: {e}"))?;
    if let Some(geometry) = geometry {
        clip_to_geometry(&mut mosaic.values, grid, geometry)?;
    }
    let names: Vec<&str> = images.iter().map(|i| i.name.as_str()).collect();
    ortho::write_cog(output, &grid.crs, &gt, &mosaic.values, &names).map_err(|e| e.to_string())
}

/// Sets pixels whose centres fall outside every polygon (or in a hole) to NaN: the polygons
/// projected into the output grid once, then one scan line per row (no per-pixel
/// coordinates, whose memory would be 16 bytes a pixel).
fn clip_to_geometry(
    heights: &mut Image<f32>,
    grid: &GridSpec,
    geometry: &AoiGeometry,
) -> Result<(), String> {
    let lonlat: Vec<LonLatPolygon> = geometry
        .polygons()
        .into_iter()
        .map(|rings| {
            rings
                .iter()
                .map(|ring| ring.iter().map(|p| (p[0], p[1])).collect())
                .collect()
        })
        .collect();
    let polygons = polygons_in_crs(&lonlat, &grid.crs).map_err(|e| e.to_string())?;
    for (h, inside) in heights.data.iter_mut().zip(cells_inside(grid, &polygons)) {
        if !inside {
            *h = f32::NAN;
        }
    }
    Ok(())
}

/// State and progress of a job.
#[utoipa::path(
    get,
    path = "/jobs/{id}",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "Job state", body = JobInfo),
        (status = 404, description = "Unknown job", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn get_job(
    State(state): State<SharedState>,
    Path(id): Path<String>,
) -> Result<Json<JobInfo>, ApiError> {
    Ok(Json(state.jobs.get(&id)?.info()))
}

/// Cancel a job that is still running, or forget a finished one and delete its result.
#[utoipa::path(
    delete,
    path = "/jobs/{id}",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "Job cancelled or removed; its last state", body = JobInfo),
        (status = 404, description = "Unknown job", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn delete_job(
    State(state): State<SharedState>,
    Path(id): Path<String>,
) -> Result<Json<JobInfo>, ApiError> {
    let job = state.jobs.get(&id)?;
    let finished = matches!(
        job.info().state,
        JobState::Succeeded | JobState::Failed | JobState::Cancelled
    );
    if finished {
        if let Ok(mut jobs) = state.jobs.jobs.lock() {
            jobs.remove(&id);
        }
        let _ = tokio::fs::remove_file(&job.output).await;
    } else {
        job.cancel.store(true, Ordering::Relaxed);
        if let Ok(mut s) = job.state.lock() {
            *s = (JobState::Cancelled, None);
        }
    }
    Ok(Json(job.info()))
}

/// The job's DSM as a Cloud-Optimised GeoTIFF (Float32, NaN nodata), once it succeeded.
#[utoipa::path(
    get,
    path = "/jobs/{id}/dsm.tif",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "Cloud-Optimised GeoTIFF", content_type = "image/tiff; application=geotiff; profile=cloud-optimized", body = Vec<u8>),
        (status = 404, description = "Unknown job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job has not succeeded (yet)", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn job_dsm(
    State(state): State<SharedState>,
    Path(id): Path<String>,
) -> Result<Response<Body>, ApiError> {
    let job = state.jobs.get(&id)?;
    let info = job.info();
    if info.state != JobState::Succeeded {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            format!("job '{id}' is {:?}, not succeeded", info.state).to_lowercase(),
        ));
    }
    let bytes = tokio::fs::read(&job.output)
        .await
        .map_err(|e| ApiError::internal(format!("reading the result of job '{id}': {e}")))?;
    let mut response = Response::new(Body::from(bytes));
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("image/tiff; application=geotiff; profile=cloud-optimized"),
    );
    Ok(response)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_cells_are_the_resolution_in_the_crs_units() {
        let aoi = LonLatBounds::new(55.449, -20.9005, 55.4505, -20.8995).unwrap();
        let utm = output_grid(&aoi, "EPSG:32740", 0.5).unwrap();
        assert_eq!(utm.pixel_size_m, 0.5);
        let geographic = output_grid(&aoi, "EPSG:4326", 0.5).unwrap();
        let cell_deg = geographic.pixel_size_m;
        // Half a metre of meridian at 20.9° S (110 716 m per degree) is 4.516e-6°.
        assert!(
            (cell_deg * 110_716.0 / 0.5 - 1.0).abs() < 1e-3,
            "{cell_deg}"
        );
        // The same 0.001° (≈ 111 m) north–south in both grids.
        let rows = (geographic.height as i64, utm.height as i64);
        assert!((rows.0 - rows.1).abs() <= 4, "{rows:?}");
        let e = output_grid(&aoi, "foo", 0.5).unwrap_err();
        assert!(e.contains("CRS 'foo' is not one GDAL/PROJ knows"), "{e}");
    }

    #[test]
    fn area_of_a_degree_box_at_the_equator() {
        let b = LonLatBounds::new(0.0, 0.0, 1.0, 1.0).unwrap();
        // 111.2 km × 111.2 km, within 1 %.
        assert!((area_km2(&b) - 12_364.0).abs() < 124.0, "{}", area_km2(&b));
    }
}
