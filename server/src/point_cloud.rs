//! `dsmtiles dsm --points cloud.las`: the triangulated points of every pair as a LAS 1.4
//! point cloud beside the DSM, in the DSM's CRS and height reference.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{bail, Context, Result};

use engine::dsm::DsmPlan;
use engine::gis::{crs_units_per_metre, dsm_spatial_ref, Geoid, HeightReference};
use engine::image::Image;
use engine::las::{day_of_year, CloudPoint, LasSpec, LasWriter};
use engine::rasterize::GridSpec;

pub type CloudWriter = LasWriter<BufWriter<File>>;

/// Stored coordinate resolution: a millimetre (in the CRS's units for x and y).
const RESOLUTION_M: f64 = 0.001;

/// Refuses a destination that is not a `.las` file, before any work.
pub fn check_destination(path: &Path) -> Result<()> {
    let extension = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match extension.as_deref() {
        Some("las") => Ok(()),
        Some("laz") => bail!(
            "--points {}: LAZ (compressed LAS) is not written; give a .las file (`pdal translate` \
             or `laszip` compress it)",
            path.display()
        ),
        _ => bail!(
            "--points {}: the point cloud is written as LAS 1.4; give a file name ending in .las",
            path.display()
        ),
    }
}

/// Opens `path` for the points of `plan`'s grid, the header saying its CRS (with EGM96
/// heights, the compound CRS) and a millimetre resolution.
pub fn create(path: &Path, plan: &DsmPlan, heights: HeightReference) -> Result<CloudWriter> {
    let grid = &plan.grid;
    let srs = dsm_spatial_ref(&grid.crs, heights)
        .with_context(|| format!("CRS '{}' of the point cloud", grid.crs))?;
    let crs_wkt = srs.to_wkt().context("the point cloud's CRS as WKT")?;
    let lat_deg = plan.aoi_lonlat.first().map(|p| p.1).unwrap_or_default();
    let xy_scale = RESOLUTION_M * crs_units_per_metre(&grid.crs, lat_deg)?;
    let now_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or_default();
    let (creation_day_of_year, creation_year) = day_of_year(now_s);
    let spec = LasSpec {
        crs_wkt,
        scale: [xy_scale, xy_scale, RESOLUTION_M],
        offset: [
            (grid.origin_x / xy_scale / 1000.0).round() * xy_scale * 1000.0,
            (grid.origin_y / xy_scale / 1000.0).round() * xy_scale * 1000.0,
            0.0,
        ],
        generating_software: format!("dsmtiles {}", env!("CARGO_PKG_VERSION")),
        creation_day_of_year,
        creation_year,
    };
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    LasWriter::create(BufWriter::new(file), spec)
        .with_context(|| format!("writing {}", path.display()))
}

/// Keeps the points of a tile's window (`window`, its core cells) that lie in cells
/// `inside` the AOI (all when `None`), and turns their heights into the DSM's reference.
pub fn points_of_tile(
    mut points: Vec<CloudPoint>,
    window: &GridSpec,
    inside: Option<&[bool]>,
    geoid: Option<&Geoid>,
) -> Result<Vec<CloudPoint>> {
    let cell = |p: &CloudPoint| {
        let (col, row) = window.to_cell(p.x, p.y);
        let clamp = |v: f64, n: usize| (v.floor().max(0.0) as usize).min(n.saturating_sub(1));
        clamp(row, window.height) * window.width + clamp(col, window.width)
    };
    if let Some(inside) = inside {
        points.retain(|p| inside[cell(p)]);
    }
    if let Some(geoid) = geoid {
        // The geoid's height above the ellipsoid per cell, negated: what to_geoid_heights
        // makes of zeros.
        let mut offsets_m = Image::filled(window.width, window.height, 0.0f32);
        geoid
            .to_geoid_heights(&mut offsets_m, window)
            .context("geoid heights of the point cloud")?;
        for p in &mut points {
            p.z_m += offsets_m.data[cell(p)] as f64;
        }
    }
    Ok(points)
}
