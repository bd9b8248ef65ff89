//! `dsmtiles gt`: rectified stereo windows with ground-truth disparity from a LiDAR DSM.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use engine::gt::{self, GtOptions, PairStats, WindowAction, WindowRecord};

/// Make training/evaluation pairs with ground-truth disparity from a LiDAR elevation raster
/// (the paper's satellite dataset method).
///
/// The LiDAR raster (any GDAL-readable DSM in any CRS, heights in the RPCs' datum: metres
/// above the WGS84 ellipsoid) is converted to WGS84 points. For every usable pair of images
/// (chosen by viewing geometry), both RPCs are approximated by affine cameras over the
/// LiDAR's 3-D box, the pair is epipolar-rectified and every LiDAR point is projected into
/// both rectified images: its disparity is x_ref − x_tgt (reference(x, y) ≈ target(x − d, y)).
/// Ground seen "through" roofs is removed (z-buffer of the highest points and walls, dilated,
/// with a tolerance), a dense disparity is interpolated from the sparse one, and windows are
/// cut with the sign rules: shift the target for slightly negative disparities, else flip the
/// pair, else discard.
///
/// Writes to DIR: pairNN/{reference,target,disparity_sparse,disparity_dense}.tif (and the
/// *_flipped disparities of the target view), pairNN/rRRRRR_cCCCCC_{ref,tgt,disp,disp_dense}.tif
/// per kept window (Float32, NaN = no ground truth), manifest.json / manifest_dense.json (the
/// training loader's format, sparse / dense disparity), windows.json (inputs, options, pairs,
/// every window with its action) and windows.csv.
#[derive(Debug, Args)]
#[command(
    after_help = "Example:\n  dsmtiles gt --lidar lidar_utm.tif img_01.tif img_02.tif img_03.tif --out gt/"
)]
pub struct GtArgs {
    /// LiDAR elevation raster (GeoTIFF or any GDAL raster, any CRS; nodata skipped).
    #[arg(long, value_name = "LIDAR.tif")]
    pub lidar: PathBuf,
    /// Images with RPC cameras (GeoTIFF RPC tags, .RPB/_RPC.TXT sidecars, or DIMAP XML):
    /// files, directories of them, globs or STAC JSON, as for `dsmtiles dsm`.
    #[arg(required = true, num_args = 1..)]
    pub images: Vec<PathBuf>,
    /// Output directory (must not exist or be empty).
    #[arg(short, long, value_name = "DIR")]
    pub out: PathBuf,
    /// Window size HEIGHTxWIDTH in pixels.
    #[arg(long, default_value = "256x512", value_parser = parse_window)]
    pub window: (usize, usize),
    /// Window step in pixels (both directions).
    #[arg(long, default_value_t = 64)]
    pub step: usize,
    /// Keep windows whose sparse ground truth covers at least this share of the pixels.
    #[arg(long, default_value_t = 0.4)]
    pub min_density: f64,
    /// Points lower than the dilated height mask by more than this are occluded (m).
    #[arg(long, default_value_t = 1.0)]
    pub occlusion_tolerance: f64,
    /// Half size of the square dilation of the height mask (pixels).
    #[arg(long, default_value_t = 1)]
    pub dilation: usize,
    /// Windows with disparities down to −this are shifted; more negative: flipped or dropped (px).
    #[arg(long, default_value_t = 10.0)]
    pub max_negative: f64,
    /// Number of pairs (the best by viewing geometry).
    #[arg(long, default_value_t = 10)]
    pub pairs: usize,
    /// Keep the rectification's registration (zero disparity at the LiDAR box's mid height)
    /// instead of shifting the target so that the pair's smallest disparity is about 0; the
    /// sign rules then shift, flip or drop many more windows.
    #[arg(long)]
    pub keep_rectification_offset: bool,
}

/// `HEIGHTxWIDTH` in pixels (the paper's order: 256x512).
pub fn parse_window(text: &str) -> Result<(usize, usize), String> {
    let (h, w) = text
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("'{text}': expected HEIGHTxWIDTH, e.g. 256x512"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("'{text}': '{v}' is not a whole number of pixels"))
    };
    Ok((parse(h)?, parse(w)?))
}

#[derive(Serialize)]
struct PairSummary {
    index: usize,
    dir: String,
    reference_image: String,
    target_image: String,
    convergence_deg: f64,
    width_px: usize,
    height_px: usize,
    disparity_range_px: (i32, i32),
    stats: PairStats,
}

#[derive(Serialize)]
struct Summary<'a> {
    lidar: String,
    images: Vec<String>,
    options: &'a GtOptions,
    pairs: Vec<PairSummary>,
    skipped_pairs: Vec<String>,
    windows: &'a [WindowRecord],
}

/// Removes the partial output unless disarmed: no half-written dataset is left behind.
struct Staging {
    dir: PathBuf,
    armed: bool,
    _on_interrupt: engine::partial::RemoveOnInterrupt,
}

impl Drop for Staging {
    fn drop(&mut self) {
        if self.armed {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn check_out_dir(out: &Path) -> Result<()> {
    if out.exists() {
        if !out.is_dir() {
            bail!("--out '{}' exists and is not a directory", out.display());
        }
        let mut entries =
            std::fs::read_dir(out).with_context(|| format!("reading --out '{}'", out.display()))?;
        if entries.next().is_some() {
            bail!(
                "--out '{}' is not empty: choose a new directory",
                out.display()
            );
        }
    }
    Ok(())
}

pub fn run(args: GtArgs) -> Result<()> {
    let options = GtOptions {
        window_height_px: args.window.0,
        window_width_px: args.window.1,
        step_px: args.step,
        min_density: args.min_density,
        occlusion_tolerance_m: args.occlusion_tolerance,
        dilation_px: args.dilation,
        max_negative_px: args.max_negative,
        max_pairs: args.pairs,
        register_min_disparity: !args.keep_rectification_offset,
        ..GtOptions::default()
    };
    options.validate()?;
    check_out_dir(&args.out)?;
    let lidar = gt::read_lidar(&args.lidar)?;
    tracing::info!(points = lidar.len(), "LiDAR read");
    let images = crate::pipeline_source::open_image_arguments(&args.images)?;
    let pairs = gt::select_gt_pairs(&lidar, &images, &options)?;

    let staging_dir = args.out.with_file_name(format!(
        ".{}.partial-{}",
        args.out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "gt".into()),
        std::process::id()
    ));
    std::fs::create_dir_all(&staging_dir)
        .with_context(|| format!("creating '{}'", staging_dir.display()))?;
    let mut staging = Staging {
        dir: staging_dir.clone(),
        armed: true,
        _on_interrupt: engine::partial::remove_on_interrupt(&staging_dir),
    };

    let bar = ProgressBar::new(pairs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut records = Vec::new();
    let mut summaries = Vec::new();
    let mut skipped: Vec<String> = Vec::new();
    for (k, pair) in pairs.iter().enumerate() {
        bar.set_message(format!(
            "{} / {}: rectify, project, filter",
            pair.reference_name, pair.target_name
        ));
        let truth = match gt::pair_ground_truth(
            &lidar,
            &images[pair.reference],
            &images[pair.target],
            &options,
        ) {
            Ok(truth) => truth,
            Err(e) => {
                // One unusable pair (e.g. no common LiDAR point) does not spoil the others.
                tracing::warn!(
                    "skipping pair {} / {}: {e}",
                    pair.reference_name,
                    pair.target_name
                );
                skipped.push(format!(
                    "{} / {}: {e}",
                    pair.reference_name, pair.target_name
                ));
                bar.inc(1);
                continue;
            }
        };
        let dir = gt::pair_dir_name(k);
        std::fs::create_dir_all(staging_dir.join(&dir))
            .with_context(|| format!("creating '{}'", staging_dir.join(&dir).display()))?;
        gt::write_pair_rasters(&staging_dir.join(&dir), &truth)?;
        records.extend(gt::write_windows(
            &staging_dir,
            &dir,
            k,
            pair,
            &truth,
            &options,
        )?);
        summaries.push(PairSummary {
            index: k,
            dir,
            reference_image: pair.reference_name.clone(),
            target_image: pair.target_name.clone(),
            convergence_deg: pair.convergence_deg,
            width_px: truth.transforms.width,
            height_px: truth.transforms.height,
            disparity_range_px: (
                truth.transforms.disparity.min_px,
                truth.transforms.disparity.max_px,
            ),
            stats: truth.stats,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    if summaries.is_empty() {
        bail!("no pair gave ground truth:\n  {}", skipped.join("\n  "));
    }

    let write_json = |name: &str, value: &serde_json::Value| -> Result<()> {
        let path = staging_dir.join(name);
        let text = serde_json::to_string_pretty(value)?;
        crate::write_atomically(&path, text.as_bytes())
            .with_context(|| format!("writing '{}'", path.display()))
    };
    write_json("manifest.json", &gt::loader_manifest(&records, false))?;
    write_json("manifest_dense.json", &gt::loader_manifest(&records, true))?;
    let used_pairs = summaries.len();
    let summary = Summary {
        lidar: args.lidar.display().to_string(),
        images: args
            .images
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
        options: &options,
        pairs: summaries,
        skipped_pairs: skipped,
        windows: &records,
    };
    write_json("windows.json", &serde_json::to_value(&summary)?)?;
    let csv_path = staging_dir.join("windows.csv");
    crate::write_atomically(&csv_path, gt::windows_csv(&records).as_bytes())
        .with_context(|| format!("writing '{}'", csv_path.display()))?;

    if args.out.exists() {
        std::fs::remove_dir(&args.out)
            .with_context(|| format!("replacing the empty '{}'", args.out.display()))?;
    }
    std::fs::rename(&staging_dir, &args.out).with_context(|| {
        format!(
            "moving '{}' to '{}'",
            staging_dir.display(),
            args.out.display()
        )
    })?;
    staging.armed = false;

    let count = |f: fn(&WindowAction) -> bool| records.iter().filter(|r| f(&r.action)).count();
    println!(
        "{} pair(s), {} windows: {} canonical, {} shifted, {} flipped, {} too sparse, {} too negative → {}",
        used_pairs,
        records.len(),
        count(|a| matches!(a, WindowAction::Canonical)),
        count(|a| matches!(a, WindowAction::Shifted { .. })),
        count(|a| matches!(a, WindowAction::Flipped { .. })),
        count(|a| matches!(a, WindowAction::DiscardedDensity)),
        count(|a| matches!(a, WindowAction::DiscardedNegative)),
        args.out.join("manifest.json").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_window;

    #[test]
    fn window_sizes_parse_as_height_by_width() {
        assert_eq!(parse_window("256x512"), Ok((256, 512)));
        assert_eq!(parse_window("64X128"), Ok((64, 128)));
        assert!(parse_window("256").is_err());
        assert!(parse_window("axb").is_err());
    }
}
