//! `dsmtiles ortho`: satellite images orthorectified onto a DSM, as one Cloud Optimized
//! GeoTIFF on the DSM's map grid (a true orthophoto by default).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use gdal::Metadata;
use rayon::prelude::*;

use engine::gis::{
    crs_units_per_metre, horizontal_crs, open_raster, raster_height_reference, Geoid,
    HeightReference,
};
use engine::image::Image;
use engine::ortho::{self, OrthoOptions, Resampling, Surface};
use engine::tiles::resample::{copy_as_cog, mem_raster, GeoRaster};

use crate::cmd_dsm::destination_folder;

/// Orthorectify images onto a DSM: a true orthophoto on the DSM's map grid.
///
/// Every cell of the DSM's grid takes the image value seen at its centre and height through
/// the image's RPC, so that the images line up with maps, the DSM and each other (roofs
/// over their footprints, not leaning).
///
/// By default the result is a true orthophoto: a cell the satellite could not see (behind
/// a building, a tree or a ridge) would show what hides it, a ghost of the building on the
/// ground beside it; those cells are found by tracing each cell's ray towards the satellite
/// over the DSM and are taken from the next image that sees them, or left empty (NaN).
/// With several images, each cell comes from the most nadir image that sees it.
#[derive(Debug, Args)]
#[command(after_help = "Examples:
  dsmtiles ortho scene/view_01.tif --dsm dsm.tif -o ortho.tif
  dsmtiles ortho scene/view_*.tif --dsm dsm.tif --sources sources.tif -o ortho.tif
  dsmtiles ortho img.tif --dsm dsm.tif --resolution 2 -o ortho_2m.tif
  dsmtiles ortho img.tif --dsm dsm.tif --keep-hidden -o ortho.tif   # as gdalwarp -rpc -to RPC_DEM=dsm.tif")]
pub struct OrthoArgs {
    /// Images with RPCs: files, a directory, a glob or a STAC JSON, as for `dsmtiles dsm`.
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,

    /// The surface: a north-up DSM GDAL reads (e.g. `dsmtiles dsm`'s), heights in metres.
    /// Cells without a height stay empty.
    #[arg(long, value_name = "FILE")]
    pub dsm: PathBuf,

    /// Cell size of the orthophoto, ground metres (default: the DSM's cells). Heights
    /// between the DSM's cells are interpolated bilinearly; coarser cells average the
    /// image's pixels instead of picking some.
    #[arg(long, value_name = "M")]
    pub resolution: Option<f64>,

    /// How image values are interpolated.
    #[arg(long, value_enum, default_value_t = ResamplingArg::Bilinear)]
    pub resampling: ResamplingArg,

    /// Keep, in cells the image cannot see, the pixels of what hides them (a plain
    /// orthorectification, as `gdalwarp -rpc -to RPC_DEM=` gives) instead of a true
    /// orthophoto.
    #[arg(long)]
    pub keep_hidden: bool,

    /// What the DSM's heights are measured from. `auto`: as the file says (dsmtiles writes
    /// it; a compound CRS with EPSG:5773 means EGM96), the ellipsoid when it says nothing.
    #[arg(long, value_enum, default_value_t = DsmHeightsArg::Auto)]
    pub dsm_heights: DsmHeightsArg,

    /// Also write which image each cell came from (Byte: k = the k-th IMAGE as given, 0
    /// none), on the same grid.
    #[arg(long, value_name = "FILE")]
    pub sources: Option<PathBuf>,

    /// Output orthophoto (Cloud Optimized GeoTIFF, Float32, NaN where no image gives a value).
    #[arg(short, long)]
    pub output: PathBuf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ResamplingArg {
    Nearest,
    Bilinear,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DsmHeightsArg {
    Auto,
    Ellipsoid,
    Egm96,
}

/// Larger orthophotos are refused: each cell costs about 50 bytes while it is computed.
const MAX_CELLS: usize = 16 * 1024 * 1024;

/// The orthophoto's grid: a north-up geotransform in a horizontal CRS.
struct OrthoGrid {
    crs: String,
    geo_transform: [f64; 6],
    width: usize,
    height: usize,
}

impl OrthoGrid {
    fn cell_centre(&self, col: usize, row: usize) -> (f64, f64) {
        let gt = &self.geo_transform;
        (
            gt[0] + (col as f64 + 0.5) * gt[1],
            gt[3] + (row as f64 + 0.5) * gt[5],
        )
    }
}

pub fn run(args: OrthoArgs) -> Result<()> {
    let started = Instant::now();
    if let Some(m) = args.resolution {
        engine::rasterize::check_resolution_m(m).context("--resolution")?;
    }
    let out_dir = destination_folder(&args.output, "output", "ortho.tif")?;
    if let Some(sources) = &args.sources {
        destination_folder(sources, "sources raster", "sources.tif")?;
        if same_file(sources, &args.output) {
            bail!("--sources and --output name the same file");
        }
    }
    if args.images.len() > u8::MAX as usize {
        bail!("{} images: at most 255 at once", args.images.len());
    }
    let images = crate::pipeline_source::open_any_image_arguments(&args.images)?;
    let (dsm, reference) = read_dsm(&args.dsm, args.dsm_heights)?;
    if !dsm.heights.data.iter().any(|h| h.is_finite()) {
        bail!(
            "DSM '{}' has no heights: every cell is nodata",
            args.dsm.display()
        );
    }
    let grid = ortho_grid(&dsm, args.resolution)?;
    let surface = surface_on(&grid, &dsm, reference)?;

    let options = OrthoOptions {
        resampling: match args.resampling {
            ResamplingArg::Nearest => Resampling::Nearest,
            ResamplingArg::Bilinear => Resampling::Bilinear,
        },
        keep_hidden: args.keep_hidden,
    };
    let bar = indicatif::ProgressBar::new(images.len() as u64).with_prefix("images");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix:>12} [{bar:32}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mosaic = ortho::true_orthophoto(&images, &surface, &options, &mut |report| {
        bar.suspend(|| {
            tracing::info!(
                incidence = report
                    .incidence_deg
                    .map(|d| format!("{d:.1}°"))
                    .unwrap_or_else(|| "unknown".into()),
                seen = report.counts.seen,
                hidden = report.counts.hidden,
                outside = report.counts.outside,
                filled = report.filled,
                "{}",
                report.name
            )
        });
        bar.inc(1);
    })
    .context("orthorectifying")?;
    bar.finish_and_clear();
    let with_height = surface
        .heights_m
        .data
        .iter()
        .filter(|h| h.is_finite())
        .count();
    let covered = mosaic.source.data.iter().filter(|&&s| s > 0).count();
    if covered == 0 {
        bail!(
            "no image sees any of the DSM's cells: do the images cover '{}'?",
            args.dsm.display()
        );
    }

    let tmp = tempfile::Builder::new()
        .prefix(".dsmtiles-ortho-")
        .tempdir_in(&out_dir)
        .with_context(|| format!("creating a temporary folder in {}", out_dir.display()))?;
    let _on_interrupt = engine::partial::remove_on_interrupt(tmp.path());
    let names: Vec<&str> = images.iter().map(|i| i.name.as_str()).collect();
    let work_ortho = tmp.path().join("ortho.tif");
    ortho::write_cog(
        &work_ortho,
        &grid.crs,
        &grid.geo_transform,
        &mosaic.values,
        &names,
    )?;
    if let Some(sources) = &args.sources {
        let work_sources = tmp.path().join("sources.tif");
        write_sources(&work_sources, &grid, &mosaic.source, &names)?;
        std::fs::rename(&work_sources, sources)
            .with_context(|| format!("moving the sources raster to {}", sources.display()))?;
    }
    std::fs::rename(&work_ortho, &args.output)
        .with_context(|| format!("moving the orthophoto to {}", args.output.display()))?;
    tracing::info!(
        grid = format!("{}×{} cells in {}", grid.width, grid.height, grid.crs),
        covered = format!(
            "{:.1}% of the {with_height} cells with a height",
            100.0 * covered as f64 / with_height.max(1) as f64
        ),
        seconds = format!("{:.2}", started.elapsed().as_secs_f64()),
        "wrote {}",
        args.output.display()
    );
    Ok(())
}

pub(crate) fn same_file(a: &Path, b: &Path) -> bool {
    let canonical = |p: &Path| {
        let folder = p
            .parent()
            .filter(|f| !f.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        folder
            .canonicalize()
            .ok()
            .map(|f| f.join(p.file_name().unwrap_or_default()))
    };
    a == b || canonical(a).is_some_and(|ca| canonical(b) == Some(ca))
}

/// The DSM, its horizontal CRS, and where its heights are measured from.
fn read_dsm(path: &Path, heights: DsmHeightsArg) -> Result<(GeoRaster, HeightReference)> {
    let ds = open_raster(path)
        .map_err(|e| anyhow::anyhow!("cannot read DSM '{}': {e}", path.display()))?;
    let (w, h) = ds.raster_size();
    if w * h > 4 * MAX_CELLS {
        bail!(
            "DSM '{}': {w}×{h} cells, more than this command lays images on at once; cut it \
             with gdal_translate -srcwin",
            path.display()
        );
    }
    let stated = raster_height_reference(&ds).map_err(|e| {
        anyhow::anyhow!(
            "DSM '{}': {e}; convert it with gdalwarp -t_srs",
            path.display()
        )
    })?;
    let reference = match (heights, stated) {
        (DsmHeightsArg::Ellipsoid, _) => HeightReference::Ellipsoid,
        (DsmHeightsArg::Egm96, _) => HeightReference::Egm96,
        (DsmHeightsArg::Auto, Some(stated)) => stated,
        (DsmHeightsArg::Auto, None) => {
            tracing::warn!(
                "'{}' does not say what its heights are measured from: taken as above the \
                 WGS 84 ellipsoid (--dsm-heights egm96 if they are above the geoid)",
                path.display()
            );
            HeightReference::Ellipsoid
        }
    };
    let mut dsm = GeoRaster::open(path)?;
    let srs = ds
        .spatial_ref()
        .map_err(|e| anyhow::anyhow!("DSM '{}' has no CRS ({e})", path.display()))?;
    dsm.crs = horizontal_crs(&srs).map_err(|e| anyhow::anyhow!("DSM '{}': {e}", path.display()))?;
    Ok((dsm, reference))
}

/// The DSM's grid, or one over the same extent with cells of `resolution_m` ground metres.
fn ortho_grid(dsm: &GeoRaster, resolution_m: Option<f64>) -> Result<OrthoGrid> {
    let gt = dsm.geo_transform;
    let (w, h) = (dsm.heights.width, dsm.heights.height);
    let grid = match resolution_m {
        None => OrthoGrid {
            crs: dsm.crs.clone(),
            geo_transform: gt,
            width: w,
            height: h,
        },
        Some(m) => {
            let centre_lat = dsm
                .lonlat_bounds()
                .map(|b| 0.5 * (b.south_deg + b.north_deg))
                .context("locating the DSM")?;
            let cell = m * crs_units_per_metre(&dsm.crs, centre_lat)?;
            let (extent_x, extent_y) = (w as f64 * gt[1], h as f64 * -gt[5]);
            OrthoGrid {
                crs: dsm.crs.clone(),
                geo_transform: [gt[0], cell, 0.0, gt[3], 0.0, -cell],
                width: (extent_x / cell).round().max(1.0) as usize,
                height: (extent_y / cell).round().max(1.0) as usize,
            }
        }
    };
    let cells = grid.width * grid.height;
    if cells > MAX_CELLS {
        bail!(
            "the orthophoto would have {}×{} cells, more than the {MAX_CELLS} this command \
             writes at once: a coarser --resolution, or a DSM cut with gdal_translate -srcwin",
            grid.width,
            grid.height
        );
    }
    if grid.width < 2 || grid.height < 2 {
        bail!(
            "the orthophoto would have {}×{} cells: at least 2×2 (a finer --resolution)",
            grid.width,
            grid.height
        );
    }
    Ok(grid)
}

/// Heights above the ellipsoid and lon/lat at every cell centre of the grid.
fn surface_on(grid: &OrthoGrid, dsm: &GeoRaster, reference: HeightReference) -> Result<Surface> {
    let same_grid = grid.geo_transform == dsm.geo_transform
        && grid.width == dsm.heights.width
        && grid.height == dsm.heights.height;
    let heights = if same_grid {
        dsm.heights.clone()
    } else {
        let data = (0..grid.width * grid.height)
            .into_par_iter()
            .map(|i| {
                let (x, y) = grid.cell_centre(i % grid.width, i / grid.width);
                dsm.sample(x, y).unwrap_or(f32::NAN)
            })
            .collect();
        Image::from_vec(grid.width, grid.height, data).expect("one height per cell")
    };
    let mut surface = Surface::on_grid(heights, &grid.crs, &grid.geo_transform)?;
    if reference == HeightReference::Egm96 {
        let n_m = Geoid::with_egm96(|g| g.undulation_m(&surface.lon_deg, &surface.lat_deg))
            .and_then(|r| r)
            .context("the EGM96 geoid (PROJ's egm96_15.gtx)")?;
        for (h, n) in surface.heights_m.data.iter_mut().zip(n_m) {
            *h += n as f32;
        }
    }
    Ok(surface)
}

fn write_sources(path: &Path, grid: &OrthoGrid, source: &Image<u8>, names: &[&str]) -> Result<()> {
    let srs = gdal::spatial_ref::SpatialRef::from_definition(&grid.crs)?;
    let mut ds = mem_raster(source, &srs, &grid.geo_transform, 0.0)?;
    for (k, name) in names.iter().enumerate() {
        ds.set_metadata_item(&format!("IMAGE_{}", k + 1), name, "")?;
    }
    ds.rasterband(1)?
        .set_description("image each cell came from (IMAGE_k metadata names it)")?;
    copy_as_cog(&ds, path)?;
    Ok(())
}
