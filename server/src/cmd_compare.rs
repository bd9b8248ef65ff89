//! `dsmtiles compare`: a DSM against a reference elevation model (LiDAR, a survey, another
//! pipeline's DSM) on the reference's grid: the statistics of their differences, per class
//! where classes are given, optionally after removing the shift between them.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use rayon::prelude::*;
use serde::Serialize;

use engine::compare::{
    check_tolerances, compare, las_class_name, Comparison, Coregistration, NuthKaab,
};
use engine::gis::{
    crs_units_per_metre, horizontal_crs, open_raster, polygons_in_crs, raster_height_reference,
    read_aoi_polygons, DsmBand, Geoid, HeightReference,
};
use engine::image::Image;
use engine::rasterize::{cells_inside, GridSpec};
use engine::tiles::resample::{apply_many, with_transform, write_cog_of, GeoRaster};

use crate::cmd_dsm::destination_folder;
use crate::cmd_ortho::{same_file, DsmHeightsArg, ResamplingArg};

/// Compare a DSM with a reference: how far its heights are from the reference's.
///
/// The DSM is sampled at the centre of every cell of the reference's grid (bilinear by
/// default; any CRS, reprojected on the fly) and the differences DSM − reference are
/// summarised as DEM validation reports them: the bias (mean, median), the spread (standard
/// deviation, NMAD, RMSE), percentiles of |Δh| (LE90 is the 90th), and the shares of cells
/// within tolerances, of the cells both have (accuracy) and of the reference's cells
/// (completeness: a cell the DSM leaves empty counts as a miss). Only the reference's cells
/// inside the DSM's extent count, and only the overlap of the two rasters is read, so a
/// large reference (a LiDAR mosaic, a VRT) may lie around a small DSM or the other way.
///
/// With `--classes` (a raster of class codes, e.g. ASPRS LAS classes of a LiDAR survey, or
/// `dsmtiles sim`'s truth_class.tif) the figures are also given per class. With
/// `--coregister` the DSM's horizontal and vertical shift against the reference is found
/// first by Nuth & Kääb's method (fitted on the reference's slopes) and removed, so the
/// figures measure the shape, the shift being reported beside them. Heights above the
/// ellipsoid and above the EGM96 geoid are told apart (from the files or
/// `--dsm-heights`/`--reference-heights`) and converted.
#[derive(Debug, Args)]
#[command(after_help = "Examples:
  dsmtiles compare dsm.tif lidar_dsm.tif
  dsmtiles compare dsm.tif lidar_dsm.tif --coregister --diff diff.tif --report report.json
  dsmtiles compare dsm.tif scene/truth_dsm.tif --classes scene/truth_class.tif --within 0.5,1,2
  dsmtiles compare dsm.tif lidar_dsm.tif --aoi stable_ground.gpkg --coregister   # shift fitted on stable terrain
  dsmtiles compare dsm.tif reference.tif --report -          # the figures as JSON on stdout")]
pub struct CompareArgs {
    /// The DSM to assess: a north-up raster GDAL reads, in any CRS.
    pub dsm: PathBuf,

    /// The reference heights; the comparison is made on its grid.
    pub reference: PathBuf,

    /// Tolerances (m, comma-separated) for the shares of cells within them.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_values_t = [0.5, 1.0, 2.0])]
    pub within: Vec<f64>,

    /// Find the DSM's shift against the reference (Nuth & Kääb) and remove it before the
    /// figures. Needs the reference on a projected grid of square cells.
    #[arg(long)]
    pub coregister: bool,

    /// Class codes (0–255) on any grid, e.g. a LiDAR classification: figures per class too
    /// (named after the ASPRS LAS classes).
    #[arg(long, value_name = "FILE")]
    pub classes: Option<PathBuf>,

    /// Compare only inside the polygons of this vector file (any OGR format, any CRS), e.g.
    /// an area of interest, or stable terrain to co-register on.
    #[arg(long, value_name = "FILE")]
    pub aoi: Option<PathBuf>,

    /// How the DSM is sampled at the reference's cell centres.
    #[arg(long, value_enum, default_value_t = ResamplingArg::Bilinear)]
    pub resampling: ResamplingArg,

    /// What the DSM's heights are measured from. `auto`: as the file says, else as the
    /// reference's.
    #[arg(long, value_enum, default_value_t = DsmHeightsArg::Auto)]
    pub dsm_heights: DsmHeightsArg,

    /// What the reference's heights are measured from. `auto`: as the file says, else as
    /// the DSM's.
    #[arg(long, value_enum, default_value_t = DsmHeightsArg::Auto)]
    pub reference_heights: DsmHeightsArg,

    /// Write the differences DSM − reference (after co-registration) here, on the
    /// reference's grid over the overlap (Cloud Optimized GeoTIFF, Float32, NaN where
    /// either has no height).
    #[arg(long, value_name = "FILE")]
    pub diff: Option<PathBuf>,

    /// Write the figures as JSON here; `-` prints them on stdout instead of the table.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
}

/// Larger references are refused: the comparison holds a few copies of the grid.
const MAX_CELLS: usize = 64 * 1024 * 1024;

/// A raster's georeferencing and stated height reference, before any cell is read.
struct Header {
    path: PathBuf,
    what: &'static str,
    geo_transform: [f64; 6],
    size: (usize, usize),
    /// Horizontal CRS (a compound CRS's horizontal part).
    crs: String,
    stated_heights: Option<HeightReference>,
}

/// Cells of the DSM read beyond the reference's extent: room for the co-registration's
/// shifts and the bilinear neighbours.
const DSM_MARGIN_CELLS: usize = 32;

#[derive(Serialize)]
struct Report {
    dsm: String,
    reference: String,
    grid: Grid,
    resampling: &'static str,
    heights: Heights,
    coregistration: Option<Coregistration>,
    all: Comparison,
    classes: Vec<ClassComparison>,
}

#[derive(Serialize)]
struct Grid {
    crs: String,
    geo_transform: [f64; 6],
    width: usize,
    height: usize,
}

#[derive(Serialize)]
struct Heights {
    /// `None` where neither file says (compared as they are).
    dsm: Option<&'static str>,
    reference: Option<&'static str>,
    /// True when the DSM's heights were converted to the reference's.
    converted: bool,
}

#[derive(Serialize)]
struct ClassComparison {
    code: u8,
    name: Option<&'static str>,
    #[serde(flatten)]
    comparison: Comparison,
}

/// What the comparison reads: the overlap of the two rasters, and how to bring the DSM's
/// heights to the reference's.
struct Overlap {
    reference: GeoRaster,
    dsm: GeoRaster,
    /// Which of the reference's cells lie inside the DSM's extent.
    inside: Vec<bool>,
    heights: Option<(HeightReference, HeightReference)>,
    /// What to add to the DSM's sampled heights (geoid undulations), if anything.
    correction: Option<Image<f32>>,
    classes: Option<ClassCodes>,
}

pub fn run(args: CompareArgs) -> Result<()> {
    check_outputs(&args)?;
    let overlap = read_overlap(&args)?;
    let (coregistration, dsm_on_grid) = dsm_on_reference_grid(&args, &overlap)?;
    let Overlap {
        reference, inside, ..
    } = &overlap;
    let all = compare(
        &dsm_on_grid.data,
        &reference.heights.data,
        |i| inside[i],
        &args.within,
    );
    let classes = match &overlap.classes {
        Some(c) => per_class(c, reference, &dsm_on_grid, inside, &args.within),
        None => Vec::new(),
    };
    if let Some(path) = &args.diff {
        write_differences(path, &dsm_on_grid, reference)?;
    }
    let report = Report {
        dsm: args.dsm.display().to_string(),
        reference: args.reference.display().to_string(),
        grid: Grid {
            crs: reference.crs.clone(),
            geo_transform: reference.geo_transform,
            width: reference.heights.width,
            height: reference.heights.height,
        },
        resampling: match args.resampling {
            ResamplingArg::Nearest => "nearest",
            ResamplingArg::Bilinear => "bilinear",
        },
        heights: Heights {
            dsm: overlap.heights.map(|h| h.0.vertical_reference()),
            reference: overlap.heights.map(|h| h.1.vertical_reference()),
            converted: overlap.correction.is_some(),
        },
        coregistration,
        all,
        classes,
    };
    write_report(&args, &report)
}

/// The tolerances and output paths, checked before anything is read.
fn check_outputs(args: &CompareArgs) -> Result<()> {
    check_tolerances(&args.within).map_err(|e| anyhow::anyhow!("--within: {e}"))?;
    if let Some(diff) = &args.diff {
        destination_folder(diff, "difference raster", "diff.tif")?;
        for input in [&args.dsm, &args.reference] {
            if same_file(diff, input) {
                bail!("--diff names an input, '{}'", input.display());
            }
        }
    }
    if let Some(report) = args.report.as_deref().filter(|p| *p != Path::new("-")) {
        destination_folder(report, "report", "report.json")?;
        if args
            .diff
            .as_deref()
            .is_some_and(|diff| same_file(diff, report))
        {
            bail!("--report and --diff name the same file");
        }
    }
    Ok(())
}

/// Reads only what overlaps: a large LiDAR reference around a small DSM, or a large DSM
/// around a small survey.
fn read_overlap(args: &CompareArgs) -> Result<Overlap> {
    let reference = Header::open(&args.reference, "reference")?;
    let dsm = Header::open(&args.dsm, "DSM")?;
    let heights = height_references(
        (&args.dsm, dsm.stated_heights, args.dsm_heights),
        (
            &args.reference,
            reference.stated_heights,
            args.reference_heights,
        ),
    );
    let no_overlap = || {
        anyhow::anyhow!(
            "the DSM '{}' and the reference '{}' do not overlap",
            args.dsm.display(),
            args.reference.display()
        )
    };
    let reference_window = reference
        .window_over(&dsm, dsm.whole(), 0)?
        .ok_or_else(no_overlap)?;
    let dsm_window = dsm
        .window_over(&reference, reference_window, DSM_MARGIN_CELLS)?
        .ok_or_else(no_overlap)?;
    let classes_header = match &args.classes {
        Some(path) => Some(Header::open(path, "classes raster")?),
        None => None,
    };
    let reference_raster = reference.read(reference_window)?;
    let dsm_raster = dsm.read(dsm_window)?;
    let correction = match heights {
        Some((dsm_heights, reference_heights)) => {
            height_correction(&reference_raster, dsm_heights, reference_heights)?
        }
        None => None,
    };
    let mut inside = footprint(&dsm_raster, &reference_raster)?;
    if !inside.iter().any(|&i| i) {
        return Err(no_overlap());
    }
    if let Some(path) = &args.aoi {
        let in_aoi = cells_in_aoi(path, &reference_raster)?;
        for (i, a) in inside.iter_mut().zip(in_aoi) {
            *i &= a;
        }
        if !inside.iter().any(|&i| i) {
            bail!(
                "the AOI '{}' covers none of the cells the DSM and the reference share",
                path.display()
            );
        }
    }
    let classes = match &classes_header {
        Some(header) => {
            let window = header.window_over(&reference, reference_window, 1)?;
            Some(class_codes(header, window, &reference_raster, &inside)?)
        }
        None => None,
    };
    Ok(Overlap {
        reference: reference_raster,
        dsm: dsm_raster,
        inside,
        heights,
        correction,
        classes,
    })
}

/// Which of the reference's cells have their centre inside the AOI's polygons.
fn cells_in_aoi(path: &Path, reference: &GeoRaster) -> Result<Vec<bool>> {
    let gt = &reference.geo_transform;
    if (gt[1] + gt[5]).abs() > 1e-6 * gt[1] {
        bail!(
            "--aoi needs the reference in square cells, not {} × {}: gdalwarp -tr",
            gt[1],
            -gt[5]
        );
    }
    let polygons = read_aoi_polygons(path).map_err(|e| anyhow::anyhow!("--aoi: {e}"))?;
    let in_crs = polygons_in_crs(&polygons, &reference.crs)
        .with_context(|| format!("--aoi: '{}' in the reference's CRS", path.display()))?;
    let grid = GridSpec {
        crs: reference.crs.clone(),
        origin_x: gt[0],
        origin_y: gt[3],
        pixel_size_m: gt[1],
        width: reference.heights.width,
        height: reference.heights.height,
    };
    Ok(cells_inside(&grid, &in_crs))
}

/// The DSM sampled at the reference's cell centres, in the reference's heights; with
/// `--coregister` moved by the shift found, which comes beside it.
fn dsm_on_reference_grid(
    args: &CompareArgs,
    overlap: &Overlap,
) -> Result<(Option<Coregistration>, Image<f32>)> {
    let Overlap {
        reference,
        dsm,
        inside,
        correction,
        ..
    } = overlap;
    let sample = |east_m: f64, north_m: f64, units_per_metre: f64| {
        let shift = (east_m * units_per_metre, north_m * units_per_metre);
        let mut heights = sample_onto(dsm, reference, shift, args.resampling)?;
        if let Some(correction) = correction {
            for (h, c) in heights.data.iter_mut().zip(&correction.data) {
                *h += c;
            }
        }
        Ok::<_, anyhow::Error>(heights)
    };
    if !args.coregister {
        return Ok((None, sample(0.0, 0.0, 1.0)?));
    }
    let (cell_m, units_per_metre) = metric_cell(reference)?;
    let found = NuthKaab::default()
        .coregister(
            &reference.heights,
            cell_m,
            |i| inside[i],
            |e, n| sample(e, n, units_per_metre).map_err(|e| format!("{e:#}")),
        )
        .context("co-registering the DSM on the reference")?;
    let s = found.shift;
    let mut aligned = sample(s.east_m, s.north_m, units_per_metre)?;
    for h in &mut aligned.data {
        *h -= s.up_m as f32;
    }
    Ok((Some(found), aligned))
}

/// The JSON report to its file or to stdout, and the table (unless the JSON went there).
fn write_report(args: &CompareArgs, report: &Report) -> Result<()> {
    let json = serde_json::to_string_pretty(report).context("serialising the report")?;
    match &args.report {
        Some(p) if p == Path::new("-") => println!("{json}"),
        other => {
            if let Some(path) = other {
                crate::write_atomically(path, json.as_bytes())
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            print_table(report).context("writing the table")?;
        }
    }
    Ok(())
}

impl Header {
    fn open(path: &Path, what: &'static str) -> Result<Self> {
        let shown = path.display();
        let ds =
            open_raster(path).map_err(|e| anyhow::anyhow!("cannot read {what} '{shown}': {e}"))?;
        let geo_transform = ds
            .geo_transform()
            .map_err(|e| anyhow::anyhow!("{what} '{shown}' has no georeferencing ({e})"))?;
        let gt = geo_transform;
        if gt[2] != 0.0 || gt[4] != 0.0 || gt[1] <= 0.0 || gt[5] >= 0.0 {
            bail!("{what} '{shown}' is rotated or not north-up: gdalwarp it to a north-up grid");
        }
        let stated_heights =
            raster_height_reference(&ds).map_err(|e| anyhow::anyhow!("{what} '{shown}': {e}"))?;
        let srs = ds
            .spatial_ref()
            .map_err(|e| anyhow::anyhow!("{what} '{shown}' has no CRS ({e})"))?;
        let crs = horizontal_crs(&srs).map_err(|e| anyhow::anyhow!("{what} '{shown}': {e}"))?;
        Ok(Self {
            path: path.to_path_buf(),
            what,
            geo_transform,
            size: ds.raster_size(),
            crs,
            stated_heights,
        })
    }

    fn whole(&self) -> [usize; 4] {
        [0, 0, self.size.0, self.size.1]
    }

    /// This raster's cells `[col, row, width, height]` under `other`'s cells `window`,
    /// widened by `margin` cells; `None` where they do not overlap.
    fn window_over(
        &self,
        other: &Header,
        window: [usize; 4],
        margin: usize,
    ) -> Result<Option<[usize; 4]>> {
        const STEPS: usize = 16;
        let [col, row, w, h] = window.map(|v| v as f64);
        let g = &other.geo_transform;
        let mut edge = Vec::with_capacity(4 * (STEPS + 1));
        for i in 0..=STEPS {
            let f = i as f64 / STEPS as f64;
            for (c, r) in [(f * w, 0.0), (f * w, h), (0.0, f * h), (w, f * h)] {
                edge.push((g[0] + (col + c) * g[1], g[3] + (row + r) * g[5]));
            }
        }
        with_transform(&other.crs, &self.crs, |t| {
            apply_many(t, &mut edge);
            Ok(())
        })
        .with_context(|| format!("locating the {} in the {}'s CRS", other.what, self.what))?;
        let gt = &self.geo_transform;
        let cells: Vec<(f64, f64)> = edge
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .map(|&(x, y)| ((x - gt[0]) / gt[1], (y - gt[3]) / gt[5]))
            .collect();
        if cells.is_empty() {
            return Ok(None);
        }
        let fold = |pick: fn(&(f64, f64)) -> f64, f: fn(f64, f64) -> f64, init: f64| {
            cells.iter().map(pick).fold(init, f)
        };
        let margin = margin as f64;
        let (w_max, h_max) = (self.size.0 as f64, self.size.1 as f64);
        let c0 = (fold(|p| p.0, f64::min, f64::MAX).floor() - margin).clamp(0.0, w_max);
        let c1 = (fold(|p| p.0, f64::max, f64::MIN).ceil() + margin).clamp(0.0, w_max);
        let r0 = (fold(|p| p.1, f64::min, f64::MAX).floor() - margin).clamp(0.0, h_max);
        let r1 = (fold(|p| p.1, f64::max, f64::MIN).ceil() + margin).clamp(0.0, h_max);
        if c1 <= c0 || r1 <= r0 {
            return Ok(None);
        }
        Ok(Some([
            c0 as usize,
            r0 as usize,
            (c1 - c0) as usize,
            (r1 - r0) as usize,
        ]))
    }

    /// The cells of `window`, NaN where the file has nodata.
    fn read(&self, window: [usize; 4]) -> Result<GeoRaster> {
        let [_, _, w, h] = window;
        if w * h > MAX_CELLS {
            bail!(
                "{} '{}': the {w}×{h} cells over the other raster are more than the \
                 {MAX_CELLS} this command compares at once; cut both with gdal_translate \
                 -projwin",
                self.what,
                self.path.display()
            );
        }
        let mut raster = GeoRaster::open_window(&self.path, Some(window))
            .with_context(|| format!("reading the {}", self.what))?;
        raster.crs = self.crs.clone();
        Ok(raster)
    }
}

/// Each side's height reference: as asked, else as its file states, else as the other
/// side's; `None` when neither is known (two rasters without a word are compared as they
/// are).
fn height_references(
    dsm: (&Path, Option<HeightReference>, DsmHeightsArg),
    reference: (&Path, Option<HeightReference>, DsmHeightsArg),
) -> Option<(HeightReference, HeightReference)> {
    let own = |(_, stated, asked): (&Path, Option<HeightReference>, DsmHeightsArg)| match asked {
        DsmHeightsArg::Ellipsoid => Some(HeightReference::Ellipsoid),
        DsmHeightsArg::Egm96 => Some(HeightReference::Egm96),
        DsmHeightsArg::Auto => stated,
    };
    let (d, r) = (own(dsm), own(reference));
    if d.is_none() && r.is_none() {
        tracing::warn!(
            "neither '{}' nor '{}' says what its heights are measured from: compared as they \
             are (--dsm-heights, --reference-heights)",
            dsm.0.display(),
            reference.0.display()
        );
        return None;
    }
    let resolved = |mine: Option<HeightReference>, other: Option<HeightReference>, path: &Path| {
        mine.unwrap_or_else(|| match other {
            Some(taken) => {
                tracing::warn!(
                    "'{}' does not say what its heights are measured from: taken as {}, as \
                     the other's",
                    path.display(),
                    taken.description()
                );
                taken
            }
            None => HeightReference::Ellipsoid,
        })
    };
    Some((resolved(d, r, dsm.0), resolved(r, d, reference.0)))
}

/// What to add to the DSM's heights on the reference's grid to bring them to the
/// reference's height reference; `None` when both share one.
fn height_correction(
    reference: &GeoRaster,
    dsm_heights: HeightReference,
    reference_heights: HeightReference,
) -> Result<Option<Image<f32>>> {
    if dsm_heights == reference_heights {
        return Ok(None);
    }
    // Ellipsoidal to geoid heights: H = h − N; back: h = H + N.
    let factor = match dsm_heights {
        HeightReference::Ellipsoid => -1.0,
        HeightReference::Egm96 => 1.0,
    };
    let (w, h) = (reference.heights.width, reference.heights.height);
    let mut correction = Image::filled(w, h, 0.0f32);
    Geoid::with_egm96(|g| {
        g.add_undulation(
            &mut correction,
            &reference.crs,
            &reference.geo_transform,
            factor,
        )
    })
    .and_then(|r| r)
    .context("converting between ellipsoidal and EGM96 heights")?;
    Ok(Some(correction))
}

/// Rows of the reference's grid reprojected at once: a block's points in memory, not the
/// whole grid's.
const ROWS_PER_BLOCK: usize = 64;

/// `f` of each of the reference's cell centres, moved by `shift` (CRS units, east and
/// north) and reprojected into `to_crs` (NaN where PROJ cannot), row by row.
fn map_centres<T: Send>(
    reference: &GeoRaster,
    to_crs: &str,
    shift: (f64, f64),
    f: impl Fn((f64, f64)) -> T + Sync,
) -> Result<Vec<T>> {
    let gt = &reference.geo_transform;
    let (w, h) = (reference.heights.width, reference.heights.height);
    let blocks: Vec<usize> = (0..h).step_by(ROWS_PER_BLOCK).collect();
    let mapped = blocks
        .into_par_iter()
        .map(|first_row| {
            let rows = first_row..(first_row + ROWS_PER_BLOCK).min(h);
            let mut points = Vec::with_capacity(rows.len() * w);
            for row in rows {
                let y = gt[3] + (row as f64 + 0.5) * gt[5] + shift.1;
                points.extend((0..w).map(|col| (gt[0] + (col as f64 + 0.5) * gt[1] + shift.0, y)));
            }
            with_transform(&reference.crs, to_crs, |t| {
                apply_many(t, &mut points);
                Ok(())
            })?;
            Ok(points.into_iter().map(&f).collect::<Vec<T>>())
        })
        .collect::<Result<Vec<Vec<T>>, engine::gis::GisError>>()
        .context("reprojecting the reference's grid")?;
    Ok(mapped.into_iter().flatten().collect())
}

/// `source` sampled at the reference's cell centres moved by `shift` (NaN without data).
fn sample_onto(
    source: &GeoRaster,
    reference: &GeoRaster,
    shift: (f64, f64),
    resampling: ResamplingArg,
) -> Result<Image<f32>> {
    let data = map_centres(reference, &source.crs, shift, |(x, y)| {
        let value = match resampling {
            ResamplingArg::Bilinear => source.sample(x, y),
            ResamplingArg::Nearest => sample_nearest(source, x, y),
        };
        value.unwrap_or(f32::NAN)
    })?;
    Image::from_vec(reference.heights.width, reference.heights.height, data)
        .context("sampling onto the reference's grid")
}

fn sample_nearest(raster: &GeoRaster, x: f64, y: f64) -> Option<f32> {
    let (col, row) = cell_of(raster, x, y)?;
    Some(*raster.heights.get(col, row)).filter(|v| v.is_finite())
}

/// The cell of `raster` holding a point of its CRS.
fn cell_of(raster: &GeoRaster, x: f64, y: f64) -> Option<(usize, usize)> {
    let gt = &raster.geo_transform;
    let col = (x - gt[0]) / gt[1];
    let row = (y - gt[3]) / gt[5];
    let inside = (0.0..raster.heights.width as f64).contains(&col)
        && (0.0..raster.heights.height as f64).contains(&row);
    inside.then_some((col as usize, row as usize))
}

/// Which of the reference's cells have their centre inside the DSM's extent.
fn footprint(dsm: &GeoRaster, reference: &GeoRaster) -> Result<Vec<bool>> {
    map_centres(reference, &dsm.crs, (0.0, 0.0), |(x, y)| {
        x.is_finite() && y.is_finite() && cell_of(dsm, x, y).is_some()
    })
}

/// The reference's cell size in ground metres and its CRS units per metre, for the
/// co-registration's slopes and shifts.
fn metric_cell(reference: &GeoRaster) -> Result<(f64, f64)> {
    let gt = &reference.geo_transform;
    if reference.crs_is_geographic {
        bail!(
            "--coregister needs the reference on a projected grid (metres), not in degrees: \
             gdalwarp -t_srs EPSG:326NN (its UTM zone) first"
        );
    }
    if (gt[1] + gt[5]).abs() > 1e-6 * gt[1] {
        bail!(
            "--coregister needs square cells; the reference's are {} × {}: gdalwarp -tr",
            gt[1],
            -gt[5]
        );
    }
    let lat = reference
        .lonlat_bounds()
        .map(|b| 0.5 * (b.south_deg + b.north_deg))
        .context("locating the reference")?;
    let units_per_metre = crs_units_per_metre(&reference.crs, lat)?;
    Ok((gt[1] / units_per_metre, units_per_metre))
}

/// Class codes on the reference's grid (nearest), NaN where the classes raster has none;
/// and which codes occur over the compared cells.
struct ClassCodes {
    codes: Image<f32>,
    present: Vec<u8>,
}

fn class_codes(
    header: &Header,
    window: Option<[usize; 4]>,
    reference: &GeoRaster,
    inside: &[bool],
) -> Result<ClassCodes> {
    let path = &header.path;
    let no_class = || {
        anyhow::anyhow!(
            "classes raster '{}' has no class over the compared cells",
            path.display()
        )
    };
    let classes = header.read(window.ok_or_else(no_class)?)?;
    let codes = sample_onto(&classes, reference, (0.0, 0.0), ResamplingArg::Nearest)?;
    if let Some(bad) = codes
        .data
        .iter()
        .find(|c| c.is_finite() && !(c.fract() == 0.0 && (0.0..=255.0).contains(*c)))
    {
        bail!(
            "classes raster '{}' holds {bad}, not a class code (integers 0–255)",
            path.display()
        );
    }
    let mut seen = [false; 256];
    for (c, &i) in codes.data.iter().zip(inside) {
        if c.is_finite() && i {
            seen[*c as usize] = true;
        }
    }
    let present: Vec<u8> = (0u8..=255).filter(|&c| seen[c as usize]).collect();
    if present.is_empty() {
        return Err(no_class());
    }
    Ok(ClassCodes { codes, present })
}

impl ClassCodes {
    fn is(&self, i: usize, code: u8) -> bool {
        self.codes.data[i] == code as f32
    }
}

fn per_class(
    classes: &ClassCodes,
    reference: &GeoRaster,
    dsm_on_grid: &Image<f32>,
    inside: &[bool],
    within: &[f64],
) -> Vec<ClassComparison> {
    classes
        .present
        .iter()
        .map(|&code| ClassComparison {
            code,
            name: las_class_name(code),
            comparison: compare(
                &dsm_on_grid.data,
                &reference.heights.data,
                |i| inside[i] && classes.is(i, code),
                within,
            ),
        })
        .collect()
}

fn write_differences(path: &Path, dsm_on_grid: &Image<f32>, reference: &GeoRaster) -> Result<()> {
    let mut diff = dsm_on_grid.clone();
    for (d, r) in diff.data.iter_mut().zip(&reference.heights.data) {
        *d -= r;
    }
    write_cog_of(
        &diff,
        &reference.crs,
        DsmBand::HeightDifference,
        &reference.geo_transform,
        path,
    )?;
    Ok(())
}

fn print_table(report: &Report) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    let g = &report.grid;
    writeln!(out, "DSM        {}", report.dsm)?;
    writeln!(
        out,
        "reference  {} ({} × {} cells over the overlap, {})",
        report.reference, g.width, g.height, g.crs
    )?;
    let h = &report.heights;
    let converted = if h.converted { ", converted" } else { "" };
    match (h.dsm, h.reference) {
        (Some(dsm), Some(reference)) => writeln!(
            out,
            "heights    DSM {dsm}, reference {reference}{converted}"
        )?,
        _ => writeln!(
            out,
            "heights    neither file says what they are measured from: compared as they are"
        )?,
    }
    if let Some(c) = &report.coregistration {
        let s = c.shift;
        if c.horizontal_found {
            writeln!(
                out,
                "shift      east {:+.3} m, north {:+.3} m, up {:+.3} m (Nuth & Kääb, {} \
                 iterations on {} sloping cells, their NMAD {:.3} → {:.3} m; all cells' NMAD \
                 {:.3} → {:.3} m); removed below",
                s.east_m,
                s.north_m,
                s.up_m,
                c.iterations,
                c.cells_used,
                c.sloping_nmad_before_m,
                c.sloping_nmad_after_m,
                c.nmad_before_m,
                c.nmad_after_m
            )?;
        } else if let Some(r) = c.rejected {
            writeln!(
                out,
                "shift      up {:+.3} m, removed below; no horizontal shift is applied: the \
                 best one, east {:+.3} m, north {:+.3} m (Nuth & Kääb on {} sloping cells), \
                 lowers their NMAD only from {:.3} to {:.3} m and raises all cells' from \
                 {:.3} to {:.3} m, so the differences are not a shift",
                s.up_m,
                r.east_m,
                r.north_m,
                c.cells_used,
                c.sloping_nmad_before_m,
                r.sloping_nmad_m,
                c.nmad_before_m,
                r.nmad_m
            )?;
        } else {
            writeln!(
                out,
                "shift      up {:+.3} m, removed below; no horizontal shift lowers the spread \
                 (Nuth & Kääb on {} sloping cells, their NMAD {:.3} m; all cells' NMAD \
                 {:.3} m), so none is applied",
                s.up_m, c.cells_used, c.sloping_nmad_before_m, c.nmad_before_m
            )?;
        }
    }
    let tolerances: Vec<String> = report
        .all
        .tolerances
        .iter()
        .map(|t| format!("<{} m", t.within_m))
        .collect();
    writeln!(
        out,
        "\n{:<20} {:>10} {:>10} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8}  {}",
        "class",
        "reference",
        "common",
        "ratio",
        "median",
        "NMAD",
        "|Δh| med",
        "p90",
        "p95",
        tolerances.join(" ")
    )?;
    writeln!(
        out,
        "{:<20} {:>10} {:>10} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8}  (% of common / % of reference)",
        "", "cells", "cells", "", "m", "m", "m", "m", "m"
    )?;
    let mut row = |name: &str, c: &Comparison| {
        let stats = c.difference.as_ref().map_or_else(
            || format!("{:>8} {:>8} {:>8} {:>8} {:>8}", "-", "-", "-", "-", "-"),
            |d| {
                format!(
                    "{:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
                    d.median_m, d.nmad_m, d.abs_median_m, d.abs_p90_m, d.abs_p95_m
                )
            },
        );
        let shares: Vec<String> = c
            .tolerances
            .iter()
            .map(|t| {
                format!(
                    "{:.1}/{:.1}",
                    100.0 * t.share_of_common,
                    100.0 * t.share_of_reference
                )
            })
            .collect();
        writeln!(
            out,
            "{name:<20} {:>10} {:>10} {:>6.3} {stats}  {}",
            c.reference_cells,
            c.common_cells,
            c.valid_ratio,
            shares.join(" ")
        )
    };
    row("all", &report.all)?;
    for class in &report.classes {
        let name = format!("{} {}", class.code, class.name.unwrap_or("(class)"));
        row(&name, &class.comparison)?;
    }
    Ok(())
}
