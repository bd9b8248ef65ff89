//! `dsmtiles demo`: the synthetic scene, generated once, served with its DSM computed lazily
//! per tile from the views.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Parser};
use engine::tiles::grid::mercator_to_lonlat;
use engine::tiles::TileId;

use crate::cmd_serve::ServeArgs;
use crate::layer::{LayerConfig, LayerKind};
use crate::pipeline_source::PipelineSettings;
use crate::source::TileSource;

/// Serve the built-in synthetic city: layer `demo` is computed tile by tile from its
/// satellite views (stereo pipeline, SGM); layer `demo-truth` is the scene's exact DSM, to
/// compare against.
///
/// The scene (`dsmtiles sim` with its defaults) is written to --data-dir the first time and
/// reused afterwards.
#[derive(Debug, Args)]
#[command(
    after_help = "Example:\n  dsmtiles demo --listen 127.0.0.1:8080 --data-dir out/demo-scene"
)]
pub struct DemoArgs {
    /// Address to listen on.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8080")]
    pub listen: String,
    /// Where the synthetic scene lives (generated when absent or incomplete).
    #[arg(long, value_name = "DIR", default_value = "out/demo-scene")]
    pub data_dir: PathBuf,
    /// Disk cache of computed tiles (none when absent).
    #[arg(long, value_name = "DIR")]
    pub cache_dir: Option<PathBuf>,
}

/// `dsmtiles sim`'s arguments with their defaults, for `out`.
#[derive(Debug, Parser)]
struct SimDefaults {
    #[command(flatten)]
    sim: crate::cmd_sim::SimArgs,
}

fn default_sim_args(out: &Path) -> Result<crate::cmd_sim::SimArgs> {
    let out = out.to_string_lossy().into_owned();
    Ok(SimDefaults::try_parse_from(["sim", "--out", out.as_str()])
        .context("default scene arguments")?
        .sim)
}

/// The files a finished scene has (scene.json is written last).
fn scene_is_complete(dir: &Path, views: usize) -> bool {
    dir.join("scene.json").is_file()
        && dir.join("truth_dsm.tif").is_file()
        && (0..views).all(|k| dir.join(format!("view_{k:02}.tif")).is_file())
}

pub fn run(args: DemoArgs) -> Result<()> {
    let sim = default_sim_args(&args.data_dir)?;
    let views = sim
        .views
        .unwrap_or(engine::sim::scene::SceneConfig::default().views);
    if scene_is_complete(&args.data_dir, views) {
        tracing::info!("reusing the demo scene in {}", args.data_dir.display());
    } else {
        tracing::info!(
            "writing the demo scene to {} (once)",
            args.data_dir.display()
        );
        crate::cmd_sim::run(sim).context("generating the demo scene")?;
    }
    let views = args.data_dir.join("view_*.tif");
    let truth = args.data_dir.join("truth_dsm.tif");
    let layers = vec![
        LayerConfig {
            name: "demo".into(),
            path: views,
            kind: Some(LayerKind::Images),
            nodata_height_m: None,
            pipeline: Some(demo_pipeline_settings(&args.data_dir)?),
        },
        LayerConfig {
            name: "demo-truth".into(),
            path: truth,
            kind: Some(LayerKind::Raster),
            nodata_height_m: None,
            pipeline: None,
        },
    ];
    let serve = ServeArgs {
        config: None,
        layers,
        matcher: None,
        weights: None,
        device: None,
        sgm: Vec::new(),
        listen: Some(args.listen.clone()),
        cache_dir: args.cache_dir,
        memory_cache_mb: None,
        workers: None,
        queue_capacity: None,
        public_url: None,
        cors_origins: None,
        tile_max_age_s: 3600,
        max_job_area_km2: None,
        max_job_pixels: None,
    };
    crate::cmd_serve::run_with(serve, |layers| {
        if let Some(demo) = layers.iter().find(|l| l.name == "demo") {
            print_urls(&args.listen, demo.source.as_ref());
        }
    })
}

/// The scene documents its height range (as a user would know the terrain and the tallest
/// building): the search needs no coarse pass, and no tile depends on what one found.
fn demo_pipeline_settings(scene_dir: &Path) -> Result<PipelineSettings> {
    let path = scene_dir.join("scene.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let scene: engine::sim::SceneDescription =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let [h_min_m, h_max_m] = scene.height_range_m;
    Ok(PipelineSettings {
        height_range_m: Some([h_min_m - 10.0, h_max_m + 10.0]),
        ..PipelineSettings::default()
    })
}

fn print_urls(listen: &str, source: &dyn TileSource) {
    let base = format!("http://{listen}");
    let meta = source.metadata();
    let b = meta.bounds;
    let (lon, lat) = (
        0.5 * (b.west_deg + b.east_deg),
        0.5 * (b.south_deg + b.north_deg),
    );
    let z = engine::tiles::grid::zoom_for_gsd(meta.native_gsd_m, lat, 256).unwrap_or(18);
    let tile = TileId::containing(lon, lat, z).ok();
    println!("dsmtiles demo: a synthetic city, DSM computed per tile from its views");
    println!("  viewer     {base}/layers/demo/viewer   (open in a browser)");
    println!("  layers     {base}/layers");
    println!("  TileJSON   {base}/layers/demo/tilejson.json");
    if let Some(t) = tile {
        println!(
            "  a tile     {base}/layers/demo/tiles/{}/{}/{}.tif   (truth: /layers/demo-truth/tiles/{}/{}/{}.tif)",
            t.z, t.x, t.y, t.z, t.x, t.y
        );
        let mb = t.bounds();
        let centre = mercator_to_lonlat(
            0.5 * (mb.min_x_m + mb.max_x_m),
            0.5 * (mb.min_y_m + mb.max_y_m),
        );
        println!(
            "  a point    {base}/layers/demo/point?lon={:.6}&lat={:.6}",
            centre.0, centre.1
        );
    }
    println!("  zooms      {}–{z}", source.min_served_zoom());
    println!("  GDAL/QGIS  DSMTILES:{base}/layers/demo");
    println!("  no plugin  {base}/layers/demo/gdal_wms.xml   (GDAL's WMS driver)");
    println!("  hillshade  {base}/layers/demo/tiles/{{z}}/{{x}}/{{y}}.hillshade.png   (XYZ)");
    println!("  slope      {base}/layers/demo/tiles/{{z}}/{{x}}/{{y}}.slope.png   (XYZ; .slope.tif in degrees)");
    println!("  WMTS       {base}/wmts/1.0.0/WMTSCapabilities.xml");
    println!("  API        {base}/openapi.json");
}
