//! `dsmtiles dtm`: the bare-ground terrain (DTM) under a DSM's buildings and trees, and
//! optionally their heights above it (nDSM), as Cloud Optimized GeoTIFFs on the DSM's grid.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use gdal::Metadata;

use engine::dtm::GroundFilter;
use engine::gis::{label_dsm_band, open_raster, set_band_unit, CrsTransform, DsmBand};
use engine::image::Image;
use engine::tiles::resample::{copy_as_cog, mem_raster, GeoRaster};

use crate::cmd_dsm::destination_folder;

/// The bare ground (DTM) under a DSM's buildings and trees, and their heights (nDSM).
///
/// The Digital Terrain Model is found by SMRF ground filtering, as PDAL's `filters.smrf`
/// does it for point clouds: successive morphological openings of growing windows lift off
/// whatever is narrower than the window (buildings, trees, cars), and the ground cells left
/// are interpolated under them.
///
/// The window must exceed half the width of the widest building (default 18 m: buildings
/// up to 36 m across); in steep terrain raise `--slope` so that ridges stay ground. With
/// `--ndsm` it also writes the heights above the ground (DSM − DTM): buildings' and trees'
/// heights. Both rasters are on the DSM's grid, in its CRS and height reference.
#[derive(Debug, Args)]
#[command(after_help = "Examples:
  dsmtiles dtm dsm.tif -o dtm.tif
  dsmtiles dtm dsm.tif --ndsm heights.tif -o dtm.tif
  dsmtiles dtm dsm.tif --window-m 40 -o dtm.tif        # large buildings (up to 80 m across)
  dsmtiles dtm mountains.tif --slope 0.7 -o dtm.tif    # steep terrain (up to 35°)")]
pub struct DtmArgs {
    /// The DSM: a north-up raster GDAL reads (e.g. `dsmtiles dsm`'s GeoTIFF), heights in
    /// metres, nodata or NaN where it has none.
    pub dsm: PathBuf,

    /// Largest window radius (m): more than half the width of the widest object to remove.
    #[arg(long, allow_hyphen_values = true, default_value_t = GroundFilter::default().window_m)]
    pub window_m: f64,

    /// Terrain slope the filter tolerates (rise over run: 0.15 ≈ 8.5°, 0.7 ≈ 35°).
    #[arg(long, allow_hyphen_values = true, default_value_t = GroundFilter::default().slope)]
    pub slope: f64,

    /// Cells within this height of the provisional terrain are ground (m).
    #[arg(long, allow_hyphen_values = true, default_value_t = GroundFilter::default().threshold_m)]
    pub threshold_m: f64,

    /// Widens that tolerance on sloping terrain: metres per unit of terrain slope.
    #[arg(long, allow_hyphen_values = true, default_value_t = GroundFilter::default().scalar)]
    pub scalar: f64,

    /// Also write the heights above the ground (nDSM = DSM − DTM) here.
    #[arg(long, value_name = "FILE")]
    pub ndsm: Option<PathBuf>,

    /// Output DTM (Cloud Optimized GeoTIFF).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// A DSM larger than this is refused: the filter holds about ten copies of it in memory.
const MAX_CELLS: usize = 64 * 1024 * 1024;

/// A DSM as read, and the `VERTICAL_REFERENCE` its file names (its DTM keeps it).
struct DsmRaster {
    raster: GeoRaster,
    vertical_reference: Option<String>,
}

/// Which of the two rasters is written, for its band's label.
#[derive(Clone, Copy)]
enum Output {
    Dtm,
    Ndsm,
}

pub fn run(args: DtmArgs) -> Result<()> {
    let started = Instant::now();
    let filter = GroundFilter {
        window_m: args.window_m,
        slope: args.slope,
        threshold_m: args.threshold_m,
        scalar: args.scalar,
    };
    filter.check().map_err(|e| {
        anyhow::anyhow!(e.with_parameter_named(|name| format!("--{}", name.replace('_', "-"))))
    })?;
    let out_dir = destination_folder(&args.output, "output", "dtm.tif")?;
    if let Some(ndsm) = &args.ndsm {
        destination_folder(ndsm, "nDSM", "ndsm.tif")?;
    }
    let dsm = read_dsm(&args.dsm)?;
    let cell_m = ground_cell_size_m(&dsm)?;
    let bar = indicatif::ProgressBar::new(0).with_prefix("windows");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix:>12} [{bar:32}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let heights = &dsm.raster.heights;
    let terrain = filter
        .terrain_with_progress(heights, cell_m, &|done, of| {
            bar.set_length(of as u64);
            bar.set_position(done as u64);
        })
        .with_context(|| format!("ground filtering {}", args.dsm.display()))?;
    bar.finish_and_clear();

    let tmp = tempfile::Builder::new()
        .prefix(".dsmtiles-dtm-")
        .tempdir_in(&out_dir)
        .with_context(|| format!("creating a temporary folder in {}", out_dir.display()))?;
    let _on_interrupt = engine::partial::remove_on_interrupt(tmp.path());
    let dtm_cog = tmp.path().join("dtm.tif");
    write_raster(&dtm_cog, &dsm, &terrain.dtm_m, Output::Dtm)?;
    if let Some(ndsm) = &args.ndsm {
        let ndsm_cog = tmp.path().join("ndsm.tif");
        write_raster(&ndsm_cog, &dsm, &terrain.normalised(heights), Output::Ndsm)?;
        std::fs::rename(&ndsm_cog, ndsm)
            .with_context(|| format!("moving the nDSM to {}", ndsm.display()))?;
    }
    std::fs::rename(&dtm_cog, &args.output)
        .with_context(|| format!("moving the DTM to {}", args.output.display()))?;

    let with_height = heights.data.iter().filter(|v| v.is_finite()).count();
    let ground = terrain.ground.data.iter().filter(|&&g| g).count();
    tracing::info!(
        ground = format!(
            "{:.1}% of the {with_height} cells with a height",
            100.0 * ground as f64 / with_height.max(1) as f64
        ),
        cell_m = format!("{cell_m:.3}"),
        seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
        "wrote {}",
        args.output.display()
    );
    Ok(())
}

fn read_dsm(path: &Path) -> Result<DsmRaster> {
    // The header first: a DSM too large is refused before it is read.
    let header =
        open_raster(path).map_err(|e| anyhow::anyhow!("cannot read '{}': {e}", path.display()))?;
    let (w, h) = header.raster_size();
    if w * h > MAX_CELLS {
        bail!(
            "'{}': {w}×{h} cells, more than the {MAX_CELLS} this command filters at once; \
             cut it with gdal_translate -srcwin",
            path.display()
        );
    }
    Ok(DsmRaster {
        raster: GeoRaster::open(path)?,
        vertical_reference: header.metadata_item("VERTICAL_REFERENCE", ""),
    })
}

/// The cell's size on the ground (m) at the grid's centre, whatever the CRS's units
/// (metres, feet, degrees, or Web Mercator's stretched metres).
fn ground_cell_size_m(dsm: &DsmRaster) -> Result<f64> {
    let gt = &dsm.raster.geo_transform;
    let (w, h) = (
        dsm.raster.heights.width as f64,
        dsm.raster.heights.height as f64,
    );
    let at = |col: f64, row: f64| (gt[0] + col * gt[1], gt[3] + row * gt[5]);
    let to_lonlat = CrsTransform::new(&dsm.raster.crs, "EPSG:4326")
        .context("the DSM's CRS cannot be turned into longitudes and latitudes")?;
    let lonlat = |(x, y): (f64, f64)| to_lonlat.apply(x, y).context("locating the DSM's centre");
    let centre = lonlat(at(w / 2.0, h / 2.0))?;
    let east = lonlat(at(w / 2.0 + 1.0, h / 2.0))?;
    let south = lonlat(at(w / 2.0, h / 2.0 + 1.0))?;
    let (m_per_deg_lon, m_per_deg_lat) = engine::geodesy::metres_per_degree(centre.1);
    let metres =
        |p: (f64, f64)| ((p.0 - centre.0) * m_per_deg_lon).hypot((p.1 - centre.1) * m_per_deg_lat);
    let (dx_m, dy_m) = (metres(east), metres(south));
    // Cells square in degrees are narrower than tall away from the equator; the windows
    // then are too, which the filter tolerates up to a factor of two.
    if !(dx_m > 0.0 && dy_m > 0.0 && (0.5..=2.0).contains(&(dx_m / dy_m))) {
        bail!(
            "the DSM's cells are {dx_m:.3} × {dy_m:.3} m on the ground: the filter needs cells \
             about as wide as tall (gdalwarp -t_srs to a projected CRS with square cells)"
        );
    }
    Ok((dx_m * dy_m).sqrt())
}

/// `values` on the DSM's grid and CRS as a COG at `path`, its band labelled as `what`.
fn write_raster(path: &Path, dsm: &DsmRaster, values: &Image<f32>, what: Output) -> Result<()> {
    let srs = gdal::spatial_ref::SpatialRef::from_definition(&dsm.raster.crs)?;
    let mut ds = mem_raster(values, &srs, &dsm.raster.geo_transform, f64::NAN)
        .context("writing the raster")?;
    match what {
        Output::Ndsm => label_dsm_band(&mut ds, DsmBand::HeightAboveGround),
        Output::Dtm => label_dtm_band(&mut ds, dsm.vertical_reference.as_deref()),
    }
    .map_err(anyhow::Error::msg)?;
    copy_as_cog(&ds, path)?;
    Ok(())
}

/// The DTM's heights are in the DSM's reference, which its file may name.
fn label_dtm_band(ds: &mut gdal::Dataset, vertical_reference: Option<&str>) -> Result<(), String> {
    let software = format!("dsmtiles {}", env!("CARGO_PKG_VERSION"));
    ds.set_metadata_item("TIFFTAG_SOFTWARE", &software, "")
        .map_err(|e| e.to_string())?;
    if let Some(reference) = vertical_reference {
        ds.set_metadata_item("VERTICAL_REFERENCE", reference, "")
            .map_err(|e| e.to_string())?;
    }
    ds.rasterband(1)
        .and_then(|mut band| band.set_description("ground height (DTM)"))
        .map_err(|e| e.to_string())?;
    set_band_unit(ds, "m")
}
