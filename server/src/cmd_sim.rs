//! `dsmtiles sim`: write a synthetic satellite scene with exact ground truth.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use engine::dsm;
use engine::gt::{self, GtOptions};
use engine::sim::{self, pair_truth, scene, Progress, Scene, SceneConfig};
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
    /// Output directory (created if missing; an earlier scene there is replaced).
    #[arg(short, long, value_name = "DIR")]
    pub out: PathBuf,
    /// Scene configuration (JSON): every control of the city, sensor and radiometry, as in
    /// the `config` object of a scene.json (a whole scene.json is accepted too, so a scene
    /// can be regenerated from it). Flags given on the command line override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Random seed: each seed is a different city, dates and viewpoints [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of views (1 … 99), on different dates with different viewpoints (or, with
    /// --same-pass, along one pass) [default: 3].
    #[arg(long)]
    pub views: Option<usize>,
    /// Width and height of each view in pixels (32 … 8192) [default: 1024].
    #[arg(long, value_name = "PX")]
    pub size: Option<usize>,
    /// Ground sample distance of the truth and (near nadir) of the views, metres [default: 0.5].
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub gsd: Option<f64>,
    /// Scene centre latitude, degrees [default: -20.9].
    #[arg(long, allow_negative_numbers = true)]
    pub lat: Option<f64>,
    /// Scene centre longitude, degrees [default: 55.45].
    #[arg(long, allow_negative_numbers = true)]
    pub lon: Option<f64>,
    /// Height of the landmark tower near the centre (the tallest structure), metres [default: 165].
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub max_height: Option<f64>,
    /// Largest off-nadir angle of the views, degrees [default: 30].
    #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
    pub max_off_nadir: Option<f64>,
    /// Acquire the views in one pass, fore to aft along the track, seconds apart (like a
    /// Pléiades tri-stereo product): the same sun, season and objects in every view, the
    /// off-nadir angles spread over ±half of --max-off-nadir. Default: revisits on different
    /// dates, with moving shadows, seasonal vegetation and changed objects.
    #[arg(long)]
    pub same_pass: bool,
    /// Also write preview.png, a contact sheet of the views and the truth.
    #[arg(long)]
    pub preview: bool,
    /// Also write the exact disparity of a rectified pair of views, `I,J` (view indices;
    /// repeat for more pairs) or `best` (the pairs the ground-truth pair selection keeps).
    /// The pair is rectified as `dsmtiles gt` does; every pixel's disparity comes from ray
    /// casting into the scene at each view's date (NaN where hidden in the other view or
    /// changed between the dates). Written to DIR/pair_truth/: each pair's rasters
    /// (reference.tif, target.tif, disparity_sparse.tif, …), training windows, manifest.json
    /// (the `satellite` training source's format; each window's target is shifted so its
    /// smallest disparity is 2 px, as the net matcher shifts every range to start at 0),
    /// windows.csv and pairs.json.
    #[arg(long, value_name = "I,J|best")]
    pub pair_truth: Vec<String>,
    /// Size of the training windows cut from each pair by --pair-truth, HEIGHTxWIDTH (as
    /// `dsmtiles gt --window`).
    #[arg(long, value_name = "HxW", default_value = "256x512", value_parser = crate::cmd_gt::parse_window)]
    pub truth_window: (usize, usize),
}

/// A `--pair-truth` value.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PairChoice {
    Views(usize, usize),
    Best,
}

fn parse_pair_choice(text: &str, views: usize) -> Result<PairChoice> {
    if text.trim() == "best" {
        return Ok(PairChoice::Best);
    }
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let indices: Option<Vec<usize>> = parts.iter().map(|p| p.parse().ok()).collect();
    match indices.as_deref() {
        Some(&[i, j]) if i != j && i < views && j < views => Ok(PairChoice::Views(i, j)),
        _ => bail!(
            "--pair-truth '{text}': expected two different view indices 'I,J' below {views} (the scene has {views} views), or 'best'"
        ),
    }
}

/// A scene configuration from a JSON file: a `SceneConfig` object or a whole scene.json.
fn read_config(path: &Path) -> Result<SceneConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading --config '{}'", path.display()))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("--config '{}' is not valid JSON", path.display()))?;
    let config = match value.get("generator").and(value.get("config")) {
        Some(inner) => inner.clone(),
        None => value,
    };
    serde_json::from_value(config)
        .with_context(|| format!("--config '{}' is not a scene configuration", path.display()))
}

impl SimArgs {
    /// The configuration: the --config file (or the defaults), then the flags given.
    pub fn config(&self) -> Result<SceneConfig> {
        let mut config = match &self.config {
            Some(path) => read_config(path)?,
            None => SceneConfig {
                centre_lon_deg: scene::DEFAULT_LON_DEG,
                centre_lat_deg: scene::DEFAULT_LAT_DEG,
                ..SceneConfig::default()
            },
        };
        let set = |target: &mut f64, value: Option<f64>| {
            if let Some(v) = value {
                *target = v;
            }
        };
        if let Some(seed) = self.seed {
            config.seed = seed;
        }
        if let Some(views) = self.views {
            config.views = views;
        }
        if let Some(size) = self.size {
            config.size_px = size;
        }
        set(&mut config.gsd_m, self.gsd);
        set(&mut config.centre_lat_deg, self.lat);
        set(&mut config.centre_lon_deg, self.lon);
        set(&mut config.city.max_tower_height_m, self.max_height);
        set(&mut config.max_off_nadir_deg, self.max_off_nadir);
        if self.same_pass {
            config.acquisition = scene::AcquisitionMode::SamePass;
        }
        Ok(config)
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
    let scene = Scene::new(args.config()?).context("planning the scene")?;
    let pair_choices = args
        .pair_truth
        .iter()
        .map(|p| parse_pair_choice(p, scene.views.len()))
        .collect::<Result<Vec<_>>>()?;
    let truth_options = pair_truth_options(args.truth_window);
    truth_options.validate()?;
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
    if !pair_choices.is_empty() {
        write_pair_truths(&scene, &args.out, &pair_choices, &truth_options)?;
    }
    Ok(())
}

/// Each pair-truth window's smallest disparity (pixels).
const LOWEST_WINDOW_DISPARITY_PX: f64 = 2.0;

/// How `--pair-truth` rectifies and cuts windows: as `dsmtiles gt` does, windows of
/// `(height, width)` overlapping by half their height, each starting at a low disparity.
fn pair_truth_options((window_height_px, window_width_px): (usize, usize)) -> GtOptions {
    GtOptions {
        window_width_px,
        window_height_px,
        step_px: (window_height_px / 2).max(16),
        // The net matcher shifts every range to start at 0: so do the training windows.
        lowest_window_disparity_px: Some(LOWEST_WINDOW_DISPARITY_PX),
        ..GtOptions::default()
    }
}

/// `--pair-truth`: the exact disparity of each chosen pair, in DIR/pair_truth/.
fn write_pair_truths(
    scene: &Scene,
    dir: &Path,
    choices: &[PairChoice],
    options: &GtOptions,
) -> Result<()> {
    let lidar = gt::read_lidar(&dir.join("truth_dsm.tif")).context("reading the truth DSM")?;
    let paths: Vec<PathBuf> = scene.views.iter().map(|v| dir.join(&v.file)).collect();
    let images = dsm::open_images(&paths).context("opening the views")?;
    let mut pairs = Vec::new();
    for choice in choices {
        match *choice {
            PairChoice::Views(i, j) => pairs.push((i, j)),
            PairChoice::Best => pairs.extend(
                gt::select_gt_pairs(&lidar, &images, options)?
                    .iter()
                    .map(|p| (p.reference, p.target)),
            ),
        }
    }
    let mut seen = std::collections::HashSet::new();
    pairs.retain(|pair| seen.insert(*pair));
    let out = dir.join("pair_truth");
    if out.exists() {
        std::fs::remove_dir_all(&out).with_context(|| format!("replacing '{}'", out.display()))?;
    }
    let bar = ProgressBar::new(pairs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} pair truth {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let (mut records, mut windows) = (Vec::new(), Vec::new());
    for (index, (i, j)) in pairs.into_iter().enumerate() {
        bar.set_message(format!("views {i},{j}: rectifying, ray casting"));
        let (record, mut pair_windows) =
            pair_truth::write_pair_truth(scene, &images, &lidar, (i, j), options, &out)
                .with_context(|| format!("exact disparity of views {i},{j}"))?;
        pair_windows.iter_mut().for_each(|w| w.pair = index);
        tracing::info!(
            views = ?(i, j),
            with_disparity = record.reference_grid.with_disparity,
            pixels = record.reference_grid.pixels,
            hidden_or_changed = record.reference_grid.hidden_or_changed,
            windows_kept = record.windows_kept,
            "pair truth written"
        );
        records.push(record);
        windows.extend(pair_windows);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let write = |name: &str, text: String| {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing '{}'", path.display()))
    };
    write("pairs.json", serde_json::to_string_pretty(&records)?)?;
    write(
        "manifest.json",
        serde_json::to_string_pretty(&gt::loader_manifest(&windows, false))?,
    )?;
    write("windows.csv", gt::windows_csv(&windows))?;
    Ok(())
}
