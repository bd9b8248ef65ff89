//! `dsmtiles sim`: write a synthetic satellite scene with exact ground truth.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use engine::sim::{self, scene, Progress, Scene, SceneConfig};
use indicatif::{ProgressBar, ProgressStyle};

/// Generate a synthetic city seen by K satellite views, with its exact truth.
///
/// Writes to DIR: truth_dsm.tif (Float32, local UTM zone, metres above the WGS84 ellipsoid),
/// truth_dtm.tif (bare ground), truth_class.tif (UInt8, ASPRS LAS codes: 2 ground,
/// 5 tree, 6 building, 9 water), view_00.tif … (UInt16 12-bit panchromatic in sensor
/// geometry, RPC in the RPC metadata domain fitted to < 0.01 px, acquisition date/time and
/// sun/satellite angles as metadata items), scene.json (everything about the scene) and,
/// with --preview, preview.png (views, hillshaded truth, class map).
///
/// The same arguments always give byte-identical files. The default centre is
/// Saint-Denis, La Réunion (lon 55.45, lat -20.9, UTM 40S / EPSG:32740).
#[derive(Debug, Args)]
#[command(
    after_help = "Example:\n  dsmtiles sim --out scene --seed 7 --views 3 --size 1024 --gsd 0.5 --preview"
)]
pub struct SimArgs {
    /// Output directory (created if missing; existing scene files are replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Random seed: each seed is a different city, dates and viewpoints.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of views (1 … 99), on different dates with different viewpoints.
    #[arg(long, default_value_t = 3)]
    pub views: usize,
    /// Width and height of each view in pixels (32 … 8192).
    #[arg(long, default_value_t = 1024, value_name = "PX")]
    pub size: usize,
    /// Ground sample distance of the truth and (near nadir) of the views, metres.
    #[arg(
        long,
        default_value_t = 0.5,
        value_name = "M",
        allow_negative_numbers = true
    )]
    pub gsd: f64,
    /// Scene centre latitude, degrees.
    #[arg(long, default_value_t = scene::DEFAULT_LAT_DEG, allow_negative_numbers = true)]
    pub lat: f64,
    /// Scene centre longitude, degrees.
    #[arg(long, default_value_t = scene::DEFAULT_LON_DEG, allow_negative_numbers = true)]
    pub lon: f64,
    /// Height of the landmark tower near the centre, metres (the tallest structure).
    #[arg(
        long,
        default_value_t = 165.0,
        value_name = "M",
        allow_negative_numbers = true
    )]
    pub max_height: f64,
    /// Largest off-nadir angle of the views, degrees.
    #[arg(
        long,
        default_value_t = 30.0,
        value_name = "DEG",
        allow_negative_numbers = true
    )]
    pub max_off_nadir: f64,
    /// Also write preview.png, a contact sheet of the views and the truth.
    #[arg(long)]
    pub preview: bool,
}

impl SimArgs {
    pub fn config(&self) -> SceneConfig {
        let mut config = SceneConfig {
            seed: self.seed,
            views: self.views,
            size_px: self.size,
            gsd_m: self.gsd,
            centre_lon_deg: self.lon,
            centre_lat_deg: self.lat,
            max_off_nadir_deg: self.max_off_nadir,
            ..SceneConfig::default()
        };
        config.city.max_tower_height_m = self.max_height;
        config
    }
}

pub fn run(args: SimArgs) -> Result<()> {
    if args.out.exists() && !args.out.is_dir() {
        bail!(
            "--out '{}' exists and is not a directory",
            args.out.display()
        );
    }
    // Validate everything before anything is written.
    let scene = Scene::new(args.config()).context("planning the scene")?;
    let steps = scene.views.len() as u64 + 1 + u64::from(args.preview);
    let bar = ProgressBar::new(steps);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let mut on_progress = |p: Progress| match p {
        Progress::Truth => bar.set_message("truth rasters"),
        Progress::View { index, of } => {
            bar.inc(1);
            bar.set_message(format!("view {}/{of}: ray casting, RPC fit", index + 1));
        }
        Progress::Preview => {
            bar.inc(1);
            bar.set_message("preview");
        }
        Progress::Done => bar.inc(1),
    };
    let description = sim::write_scene(&scene, &args.out, args.preview, &mut on_progress)
        .with_context(|| format!("writing the scene to '{}'", args.out.display()))?;
    bar.finish_and_clear();
    let worst_fit = description
        .rpc_fit
        .iter()
        .map(|f| f.max_residual_px.max(f.held_out_max_residual_px))
        .fold(0.0, f64::max);
    tracing::info!(
        out = %args.out.display(),
        views = description.views.len(),
        heights_m = ?description.height_range_m,
        rpc_max_residual_px = worst_fit,
        seconds = started.elapsed().as_secs_f64(),
        "scene written"
    );
    Ok(())
}
