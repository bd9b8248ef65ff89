//! `dsmtiles serve`: the HTTP tile service.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Args;

use crate::api::{router, AppState};
use crate::compute::ComputePool;
use crate::jobs::{JobLimits, JobStore};
use crate::layer::{parse_layer_flag, ConfigFile, Layer, LayerConfig, LayerKind};
use crate::metrics::Metrics;
use crate::tile_cache::{CacheSettings, TileService};

/// Serve DSM layers as web map tiles (GeoTIFF, Terrain-RGB, Terrarium, hillshade, slope), point queries,
/// profiles and area jobs over HTTP, with a map viewer per layer.
/// Memory for encoded contour vector tiles (MiB), beside the height tiles' cache.
const CONTOUR_TILE_CACHE_MIB: u64 = 64;

#[derive(Debug, Args)]
#[command(after_help = "Examples:
  dsmtiles serve --layer reunion=dsm.tif
  dsmtiles serve --layer city='scene/view_*.tif'
  dsmtiles serve --config dsmtiles.toml --listen 0.0.0.0:8080 --cache-dir /var/cache/dsmtiles

Then open http://127.0.0.1:8080/ in a browser (a map viewer per layer: relief, the height
under the pointer, profiles), /layers and /openapi.json; in QGIS or any GDAL tool,
DSMTILES:http://127.0.0.1:8080/layers/NAME (the driver in target/release/gdalplugins), or
without the driver http://127.0.0.1:8080/layers/NAME/gdal_wms.xml (GDAL's WMS driver;
?values=confidence for the heights' confidence, also as {z}/{x}/{y}.confidence.tif tiles).
Hillshades and slopes: /layers/NAME/tiles/{z}/{x}/{y}.hillshade.png, .slope.png (XYZ; slope
in degrees as Float32 GeoTIFF: .slope.tif, aspect: .aspect.tif) and
/wmts/1.0.0/WMTSCapabilities.xml (WMTS). Heights along a line: POST /layers/NAME/profile
with a GeoJSON LineString; statistics and volumes of an area: POST /layers/NAME/statistics
with a Polygon; contour lines of a box as GeoJSON (QGIS opens the URL as a vector layer):
GET /layers/NAME/contours?bbox=W,S,E,N&interval_m=5, or as vector tiles (MVT):
/layers/NAME/tiles/{z}/{x}/{y}.contours.mvt. Heights above the EGM96 geoid instead
of the ellipsoid: ?heights=egm96 on tiles, points, contours and TileJSON.")]
pub struct ServeArgs {
    /// TOML configuration: `listen`, `cache_dir`, `memory_cache_mb`, `workers`,
    /// `queue_capacity`, `max_job_area_km2`, `max_job_pixels`, `cors_origins` and `[[layer]]` tables
    /// (`name`, `path`, `kind`, `nodata_height_m`, `[layer.pipeline]`). Flags override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,

    /// A layer: NAME=PATH where PATH is a DSM raster (any CRS), or a directory or glob
    /// (quote it) of images with RPCs, computed per tile by the stereo pipeline. Repeat for
    /// more layers.
    #[arg(long = "layer", value_name = "NAME=PATH", value_parser = parse_layer_flag)]
    pub layers: Vec<LayerConfig>,

    /// Dense matcher of the images layers given by --layer: sgm, or net (the paper's
    /// network, with --weights) [default: sgm].
    #[arg(long, value_name = "NAME", value_parser = crate::matcher_factory::MATCHERS)]
    pub matcher: Option<String>,

    /// The net matcher's weights (safetensors, with net.json beside it) for --layer layers.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,

    /// The net matcher's devices for --layer layers: cpu, cuda (every GPU) or cuda:0,1.
    /// On CUDA the compute pool runs one worker per GPU [default: cpu].
    #[arg(long, value_name = "D")]
    pub device: Option<String>,

    /// SGM parameters of the --layer layers, KEY=VALUE,… (keys as `dsmtiles dsm --sgm`;
    /// on top of a config file's `[layer.pipeline.sgm]`), e.g. census=7x7,p1=16.
    #[arg(long, value_name = "KEY=VALUE,…", value_parser = crate::sgm_settings::check_sgm_flag)]
    pub sgm: Vec<String>,

    /// Address to listen on [default: 127.0.0.1:8080].
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<String>,

    /// Disk cache of encoded tiles (kept across restarts; keyed by layer version and
    /// settings). No disk cache when absent.
    #[arg(long, value_name = "DIR")]
    pub cache_dir: Option<PathBuf>,

    /// In-memory tile cache size (MiB) [default: 512].
    #[arg(long, value_name = "N")]
    pub memory_cache_mb: Option<u64>,

    /// CPU compute workers [default: number of CPUs].
    #[arg(long, value_name = "N")]
    pub workers: Option<usize>,

    /// Compute tasks that may wait before requests get 503 + Retry-After [default: 64].
    #[arg(long, value_name = "N")]
    pub queue_capacity: Option<usize>,

    /// Base URL written into TileJSON (e.g. https://maps.example.org); the request's Host when absent.
    #[arg(long, value_name = "URL")]
    pub public_url: Option<String>,

    /// Web origins whose pages may read the API from a browser (CORS): * (any: tiles are
    /// public data and requests carry no browser credentials), none (same-origin pages only),
    /// or a comma-separated list such as https://maps.example.org,http://localhost:5173
    /// [default: *].
    #[arg(long, value_name = "ORIGINS", value_parser = clap::value_parser!(crate::cors::CorsOrigins))]
    pub cors_origins: Option<crate::cors::CorsOrigins>,

    /// `Cache-Control: max-age` of tiles, seconds.
    #[arg(long, value_name = "S", default_value_t = 3600)]
    pub tile_max_age_s: u32,

    /// Largest AOI a job may ask for (km²) [default: 25].
    #[arg(long, value_name = "KM2")]
    pub max_job_area_km2: Option<f64>,

    /// Most output pixels a job may ask for [default: 50000000].
    #[arg(long, value_name = "N")]
    pub max_job_pixels: Option<u64>,
}

/// GDAL block cache of the server: image windows read for neighbouring tiles and the DSM
/// layers' blocks stay cached, within a bound the memory figures can count on.
const GDAL_BLOCK_CACHE_MIB: u32 = 128;

pub fn run(args: ServeArgs) -> Result<()> {
    run_with(args, |_| {})
}

/// Serves until SIGINT/SIGTERM; `on_ready` sees the opened layers before serving starts.
pub fn run_with(args: ServeArgs, on_ready: impl FnOnce(&[Layer])) -> Result<()> {
    crate::bound_gdal_block_cache(GDAL_BLOCK_CACHE_MIB);
    let config = match &args.config {
        Some(path) => ConfigFile::read(path)?,
        None => ConfigFile::default(),
    };
    let mut layer_configs = config.layers.clone();
    for mut layer in args.layers.iter().cloned() {
        with_matcher_flags(&mut layer, &args)?;
        layer_configs.push(layer);
    }
    if layer_configs.is_empty() {
        bail!(
            "no layers to serve: give --layer NAME=PATH or a --config file with [[layer]] tables"
        );
    }
    let mut layers = Vec::new();
    for lc in &layer_configs {
        if layers.iter().any(|l: &Layer| l.name == lc.name) {
            bail!("layer '{}' is configured twice", lc.name);
        }
        let layer = Layer::open(lc)?;
        tracing::info!(
            "layer '{}': {}",
            layer.name,
            layer.source.metadata().description
        );
        layers.push(layer);
    }

    on_ready(&layers);

    let listen = args
        .listen
        .or(config.listen)
        .unwrap_or_else(|| "127.0.0.1:8080".to_string());
    let cache_dir = args.cache_dir.or(config.cache_dir);
    let memory_mb = args
        .memory_cache_mb
        .or(config.memory_cache_mb)
        .unwrap_or(512);
    let workers = args.workers.or(config.workers).unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let queue_capacity = args.queue_capacity.or(config.queue_capacity).unwrap_or(64);
    let cors_origins = args
        .cors_origins
        .clone()
        .or(config.cors_origins.clone())
        .unwrap_or_default();
    let defaults = JobLimits::default();
    let limits = JobLimits {
        max_area_km2: args
            .max_job_area_km2
            .or(config.max_job_area_km2)
            .unwrap_or(defaults.max_area_km2),
        max_pixels: args
            .max_job_pixels
            .or(config.max_job_pixels)
            .unwrap_or(defaults.max_pixels),
    };

    // Job results live in the cache dir, or in a temporary directory removed at exit.
    let scratch = tempfile::tempdir().context("creating a temporary directory for job results")?;
    let jobs_dir = cache_dir
        .as_ref()
        .map(|d| d.join("jobs"))
        .unwrap_or_else(|| scratch.path().to_path_buf());
    let jobs = JobStore::new(jobs_dir.clone(), limits)
        .with_context(|| format!("creating {}", jobs_dir.display()))?;
    if let Some(dir) = &cache_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating cache dir {}", dir.display()))?;
    }

    let cuda_ordinals: Vec<usize> = layers
        .iter()
        .flat_map(|l| l.source.cuda_ordinals())
        .collect();
    if !cuda_ordinals.is_empty() {
        tracing::info!(
            "a net matcher runs on CUDA: one compute worker per GPU, for every layer ({workers} CPU workers not started)"
        );
    }
    let pool = ComputePool::for_devices(workers, &cuda_ordinals, queue_capacity);
    let tiles = Arc::new(TileService::new(
        layers,
        pool.clone(),
        Arc::new(Metrics::default()),
        CacheSettings {
            memory_bytes: memory_mb * 1024 * 1024,
            disk_dir: cache_dir,
        },
    ));
    let state = Arc::new(AppState {
        tiles,
        jobs,
        public_url: args.public_url,
        tile_cache_control: axum::http::HeaderValue::from_str(&format!(
            "public, max-age={}",
            args.tile_max_age_s
        ))
        .context("Cache-Control value")?,
        cors_origins,
        contour_tiles: crate::contours::contour_tile_cache(CONTOUR_TILE_CACHE_MIB),
    });

    let devices: Vec<String> = pool.devices().iter().map(|d| d.to_string()).collect();
    let cors = state.cors_origins.to_string();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("dsmtiles-http")
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&listen)
            .await
            .with_context(|| format!("listening on {listen}"))?;
        let addr = listener.local_addr().context("local address")?;
        tracing::info!(
            "dsmtiles serving on http://{addr} (compute workers {}, {memory_mb} MiB memory cache, CORS origins {cors})",
            devices.join(", ")
        );
        axum::serve(listener, router(state))
            .with_graceful_shutdown(shutdown_signal())
            .await
            .context("serving HTTP")
    })?;
    pool.shutdown();
    drop(scratch);
    tracing::info!("dsmtiles stopped");
    Ok(())
}

/// `--matcher`, `--weights`, `--device` and `--sgm` set the pipeline settings of the
/// `--layer` layers of images (raster layers have no matcher).
fn with_matcher_flags(layer: &mut LayerConfig, args: &ServeArgs) -> Result<()> {
    let given = args.matcher.is_some()
        || args.weights.is_some()
        || args.device.is_some()
        || !args.sgm.is_empty();
    let images = match layer.kind {
        Some(kind) => kind == LayerKind::Images,
        None => crate::pipeline_source::is_image_set(&layer.path),
    };
    if !given || !images {
        return Ok(());
    }
    let pipeline = layer.pipeline.get_or_insert_with(Default::default);
    if let Some(matcher) = &args.matcher {
        pipeline.matcher = matcher.clone();
    }
    if args.weights.is_some() {
        pipeline.weights = args.weights.clone();
    }
    if args.device.is_some() {
        pipeline.device = args.device.clone();
    }
    let sgm = std::mem::take(&mut pipeline.sgm);
    pipeline.sgm = crate::sgm_settings::with_flags(sgm, &args.sgm).map_err(anyhow::Error::msg)?;
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
    tracing::info!("shutting down: finishing requests in flight");
}
