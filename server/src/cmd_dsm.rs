//! `dsmtiles dsm`: a fused DSM from overlapping images with RPCs, written as a Cloud
//! Optimized GeoTIFF with a confidence raster beside it and a JSON report.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::Serialize;

use engine::dsm::{self, Area, DsmOptions, DsmPlan, RunTotals, Stage, TileResult};
use engine::gis::{
    dsm_spatial_ref, label_dsm_band, polygons_in_crs, read_aoi_polygons, DsmBand, Geoid,
    HeightReference, LonLatPolygon,
};
use engine::rasterize::{cells_inside, GridSpec};

use crate::matcher_factory::MatcherSpec;
use crate::point_cloud;
use crate::sgm_settings::SgmSettings;
use engine::matching::SgmConfig;

/// Compute a Digital Surface Model from two or more overlapping satellite images with RPCs.
///
/// Pairs are chosen by their viewing geometry (see the report), each pair is rectified,
/// matched and triangulated, the pairwise DSMs are fused, and the result is written as a
/// Cloud Optimized GeoTIFF (Float32, NaN nodata, deflate, overviews) with
/// `<output stem>_confidence.tif` beside it.
///
/// Heights are metres above the WGS 84 ellipsoid, as the RPCs give them, or above the
/// EGM96 geoid with `--heights egm96`.
#[derive(Debug, Args)]
#[command(after_help = "Examples:
  dsmtiles dsm img_01.tif img_02.tif --roi 150,150,700,700 --resolution 0.5 -o dsm.tif
  dsmtiles dsm scene/view_*.tif --bbox 55.449,-20.901,55.452,-20.898 --report report.json -o dsm.tif
  dsmtiles dsm scene/view_*.tif --aoi parcel.gpkg --crs EPSG:4326 -o dsm.tif
  dsmtiles dsm catalog/items.json --bbox 55.449,-20.901,55.452,-20.898 -o dsm.tif
  dsmtiles dsm scene/view_*.tif --roi 64,64,640,640 --heights egm96 -o dsm_msl.tif
  dsmtiles dsm scene/view_*.tif --roi 64,64,640,640 --points cloud.las -o dsm.tif
  dsmtiles dsm scene/view_*.tif --roi 64,64,640,640 --sgm census=7x7,p1=16,p2=96 -o dsm.tif
  dsmtiles dsm scene/view_*.tif --roi 64,64,640,640 --matcher net \\
      --weights models/compact-synthetic/weights.safetensors -o dsm_net.tif")]
#[command(group(clap::ArgGroup::new("area").required(true).args(["roi", "bbox", "aoi"])))]
pub struct DsmArgs {
    /// Images with RPC cameras (GeoTIFF RPC tags, .RPB/_RPC.TXT sidecars, or DIMAP XML):
    /// files, directories of them, globs (quoted: 'scene/view_*.tif') or STAC JSON (an
    /// ItemCollection, Item or Catalog; its acquisition metadata overrides the files').
    /// `--roi` is in the first image's pixels (a directory's first file by name).
    #[arg(required = true, num_args = 1..)]
    pub images: Vec<PathBuf>,

    /// Area of interest as a pixel rectangle `x,y,w,h` of the first image.
    #[arg(long, value_parser = parse_roi)]
    pub roi: Option<[usize; 4]>,

    /// Area of interest as a WGS84 box `lon0,lat0,lon1,lat1` (degrees).
    #[arg(long, value_parser = parse_bbox, allow_hyphen_values = true)]
    pub bbox: Option<[f64; 4]>,

    /// Area of interest as the polygons of a vector file (GeoJSON, GeoPackage, Shapefile,
    /// KML, … in any CRS; every polygon of every layer): the DSM covers their bounding box
    /// and is nodata outside them.
    #[arg(long, value_name = "FILE")]
    pub aoi: Option<PathBuf>,

    /// Output cell size in metres (in a geographic CRS: square cells in degrees, this many
    /// metres along the meridian; in a CRS in feet, converted to feet).
    #[arg(long, default_value_t = 0.5)]
    pub resolution: f64,

    /// Output CRS: any projected or geographic CRS PROJ knows, e.g. EPSG:32740, EPSG:3857,
    /// EPSG:4326 or a PROJ string (default: the area's UTM zone).
    #[arg(long)]
    pub crs: Option<String>,

    /// Where heights are measured from: `ellipsoid` (WGS 84, as the RPCs give them) or
    /// `egm96` (the EGM96 geoid, ≈ mean sea level, as most "above sea level" DEMs; needs
    /// PROJ's EGM96 grid, Debian's proj-data). With egm96 the raster's CRS includes the
    /// vertical CRS "EGM96 height" (EPSG:5773).
    #[arg(long, value_name = "ellipsoid|egm96", default_value = "ellipsoid",
          value_parser = str::parse::<HeightReference>)]
    pub heights: HeightReference,

    /// Number of stereo pairs to fuse (the best by viewing geometry).
    #[arg(long, default_value_t = 3)]
    pub pairs: usize,

    /// Dense matcher: sgm, or net (the paper's network; needs --weights).
    #[arg(long, default_value = "sgm", value_parser = crate::matcher_factory::MATCHERS)]
    pub matcher: String,

    /// The net matcher's weights (safetensors), with the network config net.json beside
    /// them, as `dsmtiles train` writes them.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,

    /// The net matcher's devices: cpu, cuda (every GPU) or cuda:0,1 (one model replica per
    /// device, windows spread across them).
    #[arg(long, value_name = "D", default_value = "cpu")]
    pub device: String,

    /// SGM matcher parameters, KEY=VALUE,… (repeatable): census=WxH, paths=4|8|16,
    /// mgm=true, p1, p2, p2_edge, uniqueness, lr_check=PX|off, speckle, speckle_step,
    /// subpixel. Unset keys keep the defaults; `--help` lists them all.
    #[arg(long, value_name = "KEY=VALUE,…", value_parser = crate::sgm_settings::check_sgm_flag,
          long_help = crate::sgm_settings::SGM_KEYS_HELP)]
    pub sgm: Vec<String>,

    /// Scene heights `min,max` (m above the ellipsoid); estimated by a coarse pass if absent.
    #[arg(long, value_parser = parse_range, allow_hyphen_values = true)]
    pub height_range: Option<[f64; 2]>,

    /// Output tiles are processed this many cells a side at a time (bounds memory).
    #[arg(long, default_value_t = 1024)]
    pub tile_size: usize,

    /// Rasterisation: each point also reaches the cells within this radius (cells; 0: its own
    /// cell only), Gaussian-weighted with --sigma. Closes sampling gaps, smooths matching noise.
    #[arg(long, default_value_t = 2.0)]
    pub radius: f64,

    /// Rasterisation: σ of the Gaussian weights within --radius (cells).
    #[arg(long, default_value_t = 1.0)]
    pub sigma: f64,

    /// Disparity post-filter: each disparity becomes the weighted median of its neighbours
    /// within this radius (pixels of the rectified pair; weights favour similar intensity and
    /// nearby pixels). Removes matching noise and keeps depth steps on intensity edges;
    /// fills nothing. 0: off.
    #[arg(long, value_name = "PX", default_value_t = 4)]
    pub disparity_median: usize,

    /// Fill nodata holes of at most this many cells (0: off; large voids are never filled).
    #[arg(long, default_value_t = 0)]
    pub fill_holes: usize,

    /// Do not align the pairs' heights before fusing them. By default each pair's points are
    /// moved along its reference rays onto the first pair's DSM (the residual pointing error
    /// along the epipolar lines looks like a height offset, metres on narrow pairs), then all
    /// aligned pairs onto their consensus weighted by (base/height)²; the report gives each
    /// pair's offset.
    #[arg(long)]
    pub no_pair_alignment: bool,

    /// JSON report: pairs considered and chosen, timings per stage, counts.
    #[arg(long)]
    pub report: Option<PathBuf>,

    /// Also write every pair's rectified images and matches into this folder (created if
    /// missing): `tileNNN_<reference>_<target>_reference.tif` / `_target.tif` (Float32, NaN
    /// outside the source images), `_disparity.tif` (px, after the post-filter, NaN
    /// unmatched; reference(x, y) ≈ target(x − d, y)), `_confidence.tif` (0–1) and
    /// `_pair.json` (size and disparity range searched): the matcher's exact input and
    /// output, to inspect the rectification and matching or run another matcher on the pair.
    #[arg(long, value_name = "DIR")]
    pub keep_rectified: Option<PathBuf>,

    /// Plan only: choose the pairs, lay out the grid and tiles, find the height range (the
    /// coarse pass), check the destinations, print the plan and write --report; match
    /// nothing and write no raster.
    #[arg(long)]
    pub dry_run: bool,

    /// Also write the triangulated points as a LAS 1.4 point cloud (PDAL, QGIS,
    /// CloudCompare, laspy read it): every pair's points over the area, in the DSM's CRS and
    /// height reference, before any rasterisation or fusion. Intensity is the reference
    /// image's brightness, the point source ID the pair (1 = the first chosen pair, as in
    /// --report), and two extra dimensions say how far to trust each point: `confidence`
    /// (the matcher's, 0–1) and `intersection_error` (m).
    #[arg(long, value_name = "FILE.las")]
    pub points: Option<PathBuf>,

    /// Output DSM (Cloud Optimized GeoTIFF).
    #[arg(short, long)]
    pub output: PathBuf,
}

fn parse_numbers<T: std::str::FromStr, const N: usize>(
    s: &str,
    what: &str,
) -> Result<[T; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!(
            "{what}: expected {N} comma-separated numbers, got '{s}'"
        ));
    }
    let values: Result<Vec<T>, _> = parts.iter().map(|p| p.parse::<T>()).collect();
    let values = values.map_err(|_| format!("{what}: '{s}' has a value that is not a number"))?;
    values
        .try_into()
        .map_err(|_| format!("{what}: expected {N} numbers"))
}

fn parse_roi(s: &str) -> Result<[usize; 4], String> {
    parse_numbers(s, "--roi x,y,w,h (non-negative pixels)")
}

fn parse_bbox(s: &str) -> Result<[f64; 4], String> {
    parse_numbers(s, "--bbox lon0,lat0,lon1,lat1")
}

fn parse_range(s: &str) -> Result<[f64; 2], String> {
    parse_numbers(s, "--height-range min,max")
}

#[derive(Debug, Serialize)]
struct Report<'a> {
    images: Vec<String>,
    area: Area,
    /// `--aoi`: the vector file whose polygons bound the DSM (`area` is their box).
    #[serde(skip_serializing_if = "Option::is_none")]
    aoi: Option<AoiReport>,
    /// The dense matcher (`sgm`, `net`) and every processing option, for reproducing the run.
    matcher: &'a str,
    /// The SGM parameters used (all of them, defaults included); absent for other matchers.
    #[serde(skip_serializing_if = "Option::is_none")]
    sgm: Option<&'a SgmConfig>,
    options: &'a DsmOptions,
    /// Where the written heights are measured from (`ellipsoid`, `egm96`); the options'
    /// heights (`height_range_m`) are always ellipsoidal.
    heights: HeightReference,
    plan: &'a DsmPlan,
    /// `--dry-run`: planned only; no tiles were matched and nothing but the report written.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    dry_run: bool,
    tiles: Vec<TileReport>,
    totals: RunTotals,
    timings_s: Vec<(String, f64)>,
    outputs: Outputs,
    /// `--points`: how many points the cloud holds.
    #[serde(skip_serializing_if = "Option::is_none")]
    point_cloud_points: Option<u64>,
}

impl<'a> Report<'a> {
    /// The report of a run planned as `plan`, before any tile is computed.
    fn planned(
        args: &'a DsmArgs,
        images: &[dsm::InputImage],
        area: Area,
        aoi_polygons: Option<&[LonLatPolygon]>,
        spec: &'a MatcherSpec,
        options: &'a DsmOptions,
        plan: &'a DsmPlan,
    ) -> Self {
        Report {
            images: images
                .iter()
                .map(|i| i.path.display().to_string())
                .collect(),
            area,
            aoi: args
                .aoi
                .as_ref()
                .zip(aoi_polygons)
                .map(|(file, polygons)| AoiReport {
                    file: file.display().to_string(),
                    polygons: polygons.len(),
                }),
            matcher: &args.matcher,
            sgm: match spec {
                MatcherSpec::Sgm(config) => Some(config),
                MatcherSpec::Net { .. } => None,
            },
            options,
            heights: args.heights,
            plan,
            dry_run: args.dry_run,
            tiles: Vec::new(),
            totals: RunTotals::default(),
            timings_s: Vec::new(),
            outputs: Outputs {
                dsm: args.output.display().to_string(),
                confidence: confidence_path(&args.output).display().to_string(),
                points: args.points.as_ref().map(|p| p.display().to_string()),
            },
            point_cloud_points: None,
        }
    }

    /// Writes the report to `--report`, if asked for.
    fn write(&self, path: Option<&Path>) -> Result<()> {
        let Some(path) = path else {
            return Ok(());
        };
        let json = serde_json::to_vec_pretty(self).context("serialising the report")?;
        crate::write_atomically(path, &json)
            .with_context(|| format!("writing the report {}", path.display()))
    }
}

#[derive(Debug, Serialize)]
struct AoiReport {
    file: String,
    polygons: usize,
}

#[derive(Debug, Serialize)]
struct TileReport {
    index: usize,
    col0: usize,
    row0: usize,
    width: usize,
    height: usize,
    pairs: Vec<dsm::PairTileReport>,
}

#[derive(Debug, Serialize)]
struct Outputs {
    dsm: String,
    confidence: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    points: Option<String>,
}

/// `dsm.tif` → `dsm_confidence.tif`.
pub fn confidence_path(output: &Path) -> PathBuf {
    let stem = output
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dsm".into());
    output.with_file_name(format!("{stem}_confidence.tif"))
}

/// GDAL block cache of a `dsm` run: the work rasters and the COG copy go through it, and
/// 32 MiB writes as fast as the default (BENCHMARKS.md, "Large areas").
const GDAL_BLOCK_CACHE_MIB: u32 = 32;

pub fn run(args: DsmArgs) -> Result<()> {
    let started = Instant::now();
    crate::bound_gdal_block_cache(GDAL_BLOCK_CACHE_MIB);
    if args.pairs == 0 {
        bail!("--pairs must be at least 1");
    }
    if args.tile_size < 64 {
        bail!(
            "--tile-size {} is too small (at least 64 cells)",
            args.tile_size
        );
    }
    let aoi_polygons = match &args.aoi {
        Some(path) => Some(read_aoi_polygons(path).map_err(|e| anyhow::anyhow!("--aoi: {e}"))?),
        None => None,
    };
    let area = match (args.roi, args.bbox, &aoi_polygons) {
        (Some([x, y, w, h]), _, _) => Area::Roi { x, y, w, h },
        (None, Some([lon0, lat0, lon1, lat1]), _) => Area::Bbox {
            lon0,
            lat0,
            lon1,
            lat1,
        },
        (None, None, Some(polygons)) => bounding_box(polygons),
        (None, None, None) => bail!("give the area of interest with --roi, --bbox or --aoi"),
    };
    // Every destination is checked before any work, so that a run never fails at the end
    // with some of its files written.
    let out_dir = destination_folder(&args.output, "output", "dsm.tif")?;
    destination_folder(
        &confidence_path(&args.output),
        "confidence raster",
        "dsm.tif",
    )?;
    if let Some(report) = &args.report {
        destination_folder(report, "report", "report.json")?;
    }
    if let Some(points) = &args.points {
        point_cloud::check_destination(points)?;
        destination_folder(points, "point cloud", "cloud.las")?;
    }
    let mut options = DsmOptions {
        resolution_m: args.resolution,
        crs: args.crs.clone(),
        height_range_m: args.height_range.map(|[a, b]| (a, b)),
        tile_cells: args.tile_size,
        ..Default::default()
    };
    options.pair_selection.max_pairs = args.pairs;
    options.fusion.max_hole_cells = args.fill_holes;
    options.fusion.align_pairs = !args.no_pair_alignment;
    options.rasterize.radius_px = args.radius;
    options.rasterize.sigma_px = Some(args.sigma);
    options.disparity_median.radius_px = args.disparity_median;
    options.keep_rectified = args.keep_rectified.clone();
    options.keep_points = args.points.is_some();
    let sgm = crate::sgm_settings::with_flags(SgmSettings::default(), &args.sgm)
        .map_err(anyhow::Error::msg)?;
    let spec = MatcherSpec::new(
        &args.matcher,
        args.weights.as_deref(),
        Some(&args.device),
        &sgm,
    )?;
    let matcher = spec.build()?;
    let geoid = Geoid::for_reference(args.heights).context("--heights")?;

    let images = crate::pipeline_source::open_image_arguments(&args.images)?;
    let t_plan = Instant::now();
    let plan = dsm::plan(&images, area, &options).context("planning the DSM")?;
    let plan_s = t_plan.elapsed().as_secs_f64();
    tracing::info!(
        grid = grid_description(&plan.grid, args.resolution),
        tiles = plan.tiles.len(),
        heights = format!(
            "{:.1}–{:.1} m",
            plan.height_range_m.0, plan.height_range_m.1
        ),
        "planned"
    );
    for p in plan.pairs.chosen() {
        tracing::info!(
            "pair {} / {}: convergence {:.1}°, score {:.3}",
            p.reference_name,
            p.target_name,
            p.convergence_deg,
            p.score
        );
    }

    let mut report = Report::planned(
        &args,
        &images,
        area,
        aoi_polygons.as_deref(),
        &spec,
        &options,
        &plan,
    );
    if args.dry_run {
        report.timings_s = vec![("plan".to_string(), plan_s)];
        report.write(args.report.as_deref())?;
        print_plan(&plan, args.resolution);
        return Ok(());
    }

    // Everything is written in a temporary folder beside the output and renamed at the end:
    // an error leaves no partial file.
    let tmp = tempfile::Builder::new()
        .prefix(".dsmtiles-dsm-")
        .tempdir_in(&out_dir)
        .with_context(|| format!("creating a temporary folder in {}", out_dir.display()))?;
    let _on_interrupt = engine::partial::remove_on_interrupt(tmp.path());
    let work_dsm = tmp.path().join("dsm_work.tif");
    let work_conf = tmp.path().join("confidence_work.tif");
    let elevation = DsmBand::Elevation(args.heights);
    let mut dsm_ds = create_work_raster(&work_dsm, &plan, elevation)?;
    let mut conf_ds = create_work_raster(&work_conf, &plan, DsmBand::Confidence)?;
    let work_cloud = tmp.path().join("cloud.las");
    let mut cloud = args
        .points
        .as_ref()
        .map(|_| point_cloud::create(&work_cloud, &plan, args.heights))
        .transpose()?;

    let aoi_in_grid = aoi_polygons
        .as_deref()
        .map(|polygons| polygons_in_crs(polygons, &plan.grid.crs))
        .transpose()?;
    let bars = StageBars::new(&plan);
    let mut totals = RunTotals::default();
    let mut tile_reports = Vec::new();
    // With --aoi: the cells inside its polygons, and tiles with none are not computed.
    let mut area_cells = 0;
    for tile in &plan.tiles {
        let window = plan
            .grid
            .window(tile.col0 as i64, tile.row0 as i64, tile.width, tile.height);
        let inside = aoi_in_grid
            .as_deref()
            .map(|polygons| cells_inside(&window, polygons));
        let report = |pairs| TileReport {
            index: tile.index,
            col0: tile.col0,
            row0: tile.row0,
            width: tile.width,
            height: tile.height,
            pairs,
        };
        if let Some(inside) = &inside {
            let count = inside.iter().filter(|&&v| v).count();
            area_cells += count;
            if count == 0 {
                bars.skip_tile();
                tile_reports.push(report(Vec::new()));
                continue;
            }
        }
        let mut result =
            dsm::process_tile(&images, &plan, tile, matcher.as_ref(), &options, &|s| {
                bars.inc(s)
            })
            .with_context(|| format!("tile {} of {}", tile.index + 1, plan.tiles.len()))?;
        if let Some(inside) = &inside {
            keep_inside(&mut result, inside);
        }
        if let Some(cloud) = &mut cloud {
            let points = point_cloud::points_of_tile(
                std::mem::take(&mut result.points),
                &window,
                inside.as_deref(),
                geoid.as_ref(),
            )?;
            cloud
                .write(&points)
                .with_context(|| format!("writing the points of tile {}", tile.index + 1))?;
        }
        if let Some(geoid) = &geoid {
            geoid
                .to_geoid_heights(&mut result.elevation_m, &window)
                .with_context(|| format!("geoid heights of tile {}", tile.index + 1))?;
        }
        write_tile(&mut dsm_ds, &result, true)?;
        write_tile(&mut conf_ds, &result, false)?;
        totals.add_tile(&result);
        tile_reports.push(report(std::mem::take(&mut result.pairs)));
    }
    if aoi_in_grid.is_some() {
        totals.cells = area_cells;
    }
    bars.finish();
    let t_write = Instant::now();
    drop(dsm_ds);
    drop(conf_ds);
    let cog_dsm = tmp.path().join("dsm.tif");
    let cog_conf = tmp.path().join("confidence.tif");
    write_cog(&work_dsm, &cog_dsm)?;
    write_cog(&work_conf, &cog_conf)?;
    if let Some(cloud) = cloud.take() {
        report.point_cloud_points = Some(cloud.count());
        cloud.finish().context("finishing the point cloud")?;
    }
    let write_s = t_write.elapsed().as_secs_f64();

    let conf_path = confidence_path(&args.output);
    let mut timings_s = vec![("plan".to_string(), plan_s)];
    timings_s.extend(
        totals
            .timings_s
            .iter()
            .map(|(s, t)| (s.name().to_string(), *t)),
    );
    timings_s.push(("write".to_string(), write_s));
    timings_s.push(("total".to_string(), started.elapsed().as_secs_f64()));
    let valid_share = format!(
        "{:.1}% of {} cells",
        100.0 * totals.valid_cells as f64 / totals.cells.max(1) as f64,
        totals.cells
    );
    log_pair_alignments(&tile_reports);
    report.tiles = tile_reports;
    report.totals = totals;
    report.timings_s = timings_s;
    // The report first: it is the one write that can still fail for want of space.
    report.write(args.report.as_deref())?;
    std::fs::rename(&cog_conf, &conf_path)
        .with_context(|| format!("moving the confidence raster to {}", conf_path.display()))?;
    if let Some(points) = &args.points {
        std::fs::rename(&work_cloud, points)
            .with_context(|| format!("moving the point cloud to {}", points.display()))?;
    }
    std::fs::rename(&cog_dsm, &args.output)
        .with_context(|| format!("moving the DSM to {}", args.output.display()))?;
    tracing::info!(
        valid = valid_share,
        seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
        "wrote {}",
        args.output.display()
    );
    Ok(())
}

/// One line per aligned pair: the height offset removed from it (median over the tiles).
fn log_pair_alignments(tiles: &[TileReport]) {
    let mut offsets: Vec<(String, Vec<f64>)> = Vec::new();
    for pair in tiles.iter().flat_map(|t| &t.pairs) {
        let Some(alignment) = pair.alignment else {
            continue;
        };
        let name = format!("{} / {}", pair.reference, pair.target);
        match offsets.iter_mut().find(|(n, _)| *n == name) {
            Some((_, v)) => v.push(alignment.height_offset_m),
            None => offsets.push((name, vec![alignment.height_offset_m])),
        }
    }
    for (name, mut v) in offsets {
        v.sort_by(f64::total_cmp);
        tracing::info!(
            "pair {name}: heights {:+.2} m from the pairs' consensus, removed (median of {} tile{})",
            v[v.len() / 2],
            v.len(),
            if v.len() == 1 { "" } else { "s" }
        );
    }
}

/// The plan of a `--dry-run`, on standard output.
fn print_plan(plan: &DsmPlan, resolution_m: f64) {
    println!("grid: {}", grid_description(&plan.grid, resolution_m));
    let cells: usize = plan.tiles.iter().map(|t| t.width * t.height).sum();
    println!("tiles: {} ({cells} cells)", plan.tiles.len());
    println!(
        "heights: {:.1} to {:.1} m above the ellipsoid ({})",
        plan.height_range_m.0, plan.height_range_m.1, plan.height_source
    );
    for p in plan.pairs.chosen() {
        println!(
            "pair: {} / {}: convergence {:.1}°, score {:.3}",
            p.reference_name, p.target_name, p.convergence_deg, p.score
        );
    }
}

struct StageBars {
    _multi: MultiProgress,
    bars: Vec<(Stage, ProgressBar)>,
    /// Pairs per tile.
    pairs: u64,
}

impl StageBars {
    fn new(plan: &DsmPlan) -> Self {
        let multi = MultiProgress::new();
        let style = ProgressStyle::with_template("{prefix:>12} [{bar:32}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
        let pairs = plan.chosen_pairs().len() as u64;
        let tiles = plan.tiles.len() as u64;
        let bars = Stage::ALL
            .iter()
            .map(|&s| {
                let len = if s == Stage::Fuse {
                    tiles
                } else {
                    tiles * pairs
                };
                let bar = multi.add(ProgressBar::new(len));
                bar.set_style(style.clone());
                bar.set_prefix(s.name());
                (s, bar)
            })
            .collect();
        Self {
            _multi: multi,
            bars,
            pairs,
        }
    }

    fn inc(&self, stage: Stage) {
        if let Some((_, bar)) = self.bars.iter().find(|(s, _)| *s == stage) {
            bar.inc(1);
        }
    }

    /// A tile not computed (outside the AOI): every stage's bar moves past it.
    fn skip_tile(&self) {
        for (stage, bar) in &self.bars {
            bar.inc(if *stage == Stage::Fuse { 1 } else { self.pairs });
        }
    }

    fn finish(&self) {
        for (_, bar) in &self.bars {
            bar.finish();
        }
    }
}

/// The existing folder `path` is to be written in; an error naming `what` where `path` is
/// a directory itself (suggesting `example` inside it) or its folder does not exist.
pub(crate) fn destination_folder(path: &Path, what: &str, example: &str) -> Result<PathBuf> {
    if path.is_dir() {
        bail!(
            "{what} '{}' is a directory: give a file name, e.g. {}",
            path.display(),
            path.join(example).display()
        );
    }
    let folder = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    if !folder.is_dir() {
        bail!("{what} folder '{}' does not exist", folder.display());
    }
    Ok(folder)
}

/// The lon/lat box around the AOI's polygons.
fn bounding_box(polygons: &[LonLatPolygon]) -> Area {
    let vertices = || polygons.iter().flatten().flatten();
    let fold = |pick: fn(&(f64, f64)) -> f64, f: fn(f64, f64) -> f64, init: f64| {
        vertices().map(pick).fold(init, f)
    };
    Area::Bbox {
        lon0: fold(|p| p.0, f64::min, f64::INFINITY),
        lat0: fold(|p| p.1, f64::min, f64::INFINITY),
        lon1: fold(|p| p.0, f64::max, f64::NEG_INFINITY),
        lat1: fold(|p| p.1, f64::max, f64::NEG_INFINITY),
    }
}

/// Nodata (and confidence 0) in the tile's cells outside the AOI (`inside`, row-major).
fn keep_inside(tile: &mut TileResult, inside: &[bool]) {
    for ((height, confidence), inside) in tile
        .elevation_m
        .data
        .iter_mut()
        .zip(tile.confidence.data.iter_mut())
        .zip(inside)
    {
        if !inside {
            *height = f32::NAN;
            *confidence = 0.0;
        }
    }
}

/// "W×H cells at R m in CRS", with the cell size in the CRS's units where they are not
/// metres (degrees, feet).
fn grid_description(grid: &GridSpec, resolution_m: f64) -> String {
    let size = if (grid.pixel_size_m - resolution_m).abs() <= 1e-9 * resolution_m {
        format!("{resolution_m} m")
    } else {
        format!("{resolution_m} m ({:.4e} CRS units)", grid.pixel_size_m)
    };
    format!(
        "{}×{} cells at {size} in {}",
        grid.width, grid.height, grid.crs
    )
}

fn create_work_raster(path: &Path, plan: &DsmPlan, meaning: DsmBand) -> Result<gdal::Dataset> {
    let driver = gdal::DriverManager::get_driver_by_name("GTiff").context("GDAL GTiff driver")?;
    let options = gdal::cpl::CslStringList::from_iter(["TILED=YES", "BIGTIFF=IF_SAFER"]);
    let g = &plan.grid;
    let mut ds = driver
        .create_with_band_type_with_options::<f32, _>(path, g.width, g.height, 1, &options)
        .with_context(|| format!("creating {}", path.display()))?;
    ds.set_geo_transform(&g.geotransform())
        .context("setting the geotransform")?;
    let heights = match meaning {
        DsmBand::Elevation(heights) => heights,
        DsmBand::Confidence | DsmBand::HeightAboveGround | DsmBand::HeightDifference => {
            HeightReference::Ellipsoid
        }
    };
    let srs = dsm_spatial_ref(&g.crs, heights).with_context(|| format!("CRS '{}'", g.crs))?;
    ds.set_spatial_ref(&srs).context("setting the CRS")?;
    label_dsm_band(&mut ds, meaning).map_err(|e| anyhow::anyhow!("labelling the band: {e}"))?;
    if matches!(meaning, DsmBand::Elevation(_)) {
        let mut band = ds.rasterband(1)?;
        band.set_no_data_value(Some(f64::NAN))?;
        band.fill(f64::NAN, None)?;
    }
    Ok(ds)
}

fn write_tile(ds: &mut gdal::Dataset, tile: &TileResult, elevation: bool) -> Result<()> {
    let img = if elevation {
        &tile.elevation_m
    } else {
        &tile.confidence
    };
    let mut buffer = gdal::raster::Buffer::new((img.width, img.height), img.data.clone());
    ds.rasterband(1)?
        .write(
            (tile.spec.col0 as isize, tile.spec.row0 as isize),
            (img.width, img.height),
            &mut buffer,
        )
        .context("writing a tile")?;
    Ok(())
}

fn write_cog(src: &Path, dst: &Path) -> Result<()> {
    let ds = gdal::Dataset::open(src).with_context(|| format!("reopening {}", src.display()))?;
    let driver = gdal::DriverManager::get_driver_by_name("COG").context("GDAL COG driver")?;
    let options = gdal::cpl::CslStringList::from_iter([
        "COMPRESS=DEFLATE",
        "PREDICTOR=YES",
        "BLOCKSIZE=256",
        "OVERVIEWS=AUTO",
        "RESAMPLING=AVERAGE",
        "NUM_THREADS=ALL_CPUS",
    ]);
    ds.create_copy(&driver, dst, &options)
        .with_context(|| format!("writing the Cloud Optimized GeoTIFF {}", dst.display()))?;
    Ok(())
}
