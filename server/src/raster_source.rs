//! A layer served from an existing DSM raster (any CRS GDAL and PROJ know), resampled
//! bilinearly into each tile's EPSG:3857 grid.

use std::path::{Path, PathBuf};

use engine::gis::{horizontal_crs, open_raster, raster_height_reference, Geoid, HeightReference};
use engine::image::Image;
use engine::tiles::resample::GeoRaster;
use engine::tiles::{TileId, TileSize};

use crate::source::{PointSample, SourceError, SourceMetadata, TileData, TileSource};

pub struct RasterSource {
    raster: GeoRaster,
    metadata: SourceMetadata,
}

impl RasterSource {
    /// Reads the whole raster into memory. Heights above the EGM96 geoid (a compound CRS
    /// or `VERTICAL_REFERENCE` says so) are turned into ellipsoidal ones, which every tile,
    /// point and comparison of the service holds.
    pub fn open(path: &Path) -> Result<Self, SourceError> {
        let input = |e: String| SourceError::Input(e);
        let (raster, reference) = read_ellipsoidal(path).map_err(input)?;
        let bounds = raster
            .lonlat_bounds()
            .map_err(|e| input(format!("{}: {e}", path.display())))?;
        let file =
            std::fs::metadata(path).map_err(|e| input(format!("{}: {e}", path.display())))?;
        let modified = file
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let canonical: PathBuf = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
        let version = format!(
            "raster-{:016x}",
            fnv1a64(format!("{}|{}|{}", canonical.display(), file.len(), modified).as_bytes())
        );
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let metadata = SourceMetadata {
            bounds,
            native_gsd_m: raster.gsd_m(),
            height_range_m: raster.height_range_m(),
            version,
            description: format!(
                "DSM raster {name} ({}, {:.2} m{})",
                short_crs(&raster.crs),
                raster.gsd_m(),
                match reference {
                    HeightReference::Egm96 => ", EGM96 heights served above the ellipsoid",
                    HeightReference::Ellipsoid => "",
                }
            ),
        };
        Ok(Self { raster, metadata })
    }
}

/// The raster with heights above the ellipsoid, its CRS the horizontal one, and the height
/// reference its file named (the ellipsoid when it names none).
fn read_ellipsoidal(path: &Path) -> Result<(GeoRaster, HeightReference), String> {
    let shown = path.display();
    let ds = open_raster(path).map_err(|e| format!("cannot read '{shown}': {e}"))?;
    let reference = raster_height_reference(&ds)
        .map_err(|e| format!("'{shown}': {e}; convert it with gdalwarp -t_srs"))?
        .unwrap_or(HeightReference::Ellipsoid);
    let srs = ds
        .spatial_ref()
        .map_err(|e| format!("'{shown}' has no CRS ({e})"))?;
    let crs = horizontal_crs(&srs).map_err(|e| format!("'{shown}': {e}"))?;
    drop(ds);
    let mut raster = GeoRaster::open(path).map_err(|e| e.to_string())?;
    raster.crs = crs;
    if reference == HeightReference::Egm96 {
        Geoid::with_egm96(|g| {
            g.add_undulation(&mut raster.heights, &raster.crs, &raster.geo_transform, 1.0)
        })
        .and_then(|r| r)
        .map_err(|e| format!("'{shown}': turning EGM96 heights into ellipsoidal ones: {e}"))?;
    }
    Ok((raster, reference))
}

fn short_crs(crs: &str) -> &str {
    if crs.len() <= 24 {
        crs
    } else {
        "custom CRS"
    }
}

/// FNV-1a, 64 bit: a stable hash for cache keys (std's hasher may change between releases).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

impl TileSource for RasterSource {
    fn metadata(&self) -> &SourceMetadata {
        &self.metadata
    }

    fn compute_tile(&self, tile: TileId, size: TileSize) -> Result<Option<TileData>, SourceError> {
        if !tile.lonlat_bounds().intersects(&self.metadata.bounds) {
            return Ok(None);
        }
        let grid = tile.pixel_grid(size);
        let heights = self
            .raster
            .resample_to_tile(&grid)
            .map_err(|e| SourceError::Compute {
                tile,
                message: e.to_string(),
            })?;
        if heights.data.iter().all(|v| v.is_nan()) {
            return Ok(None);
        }
        // A measured DSM carries no per-pixel confidence: full confidence where it has data.
        let confidence = Image::from_vec(
            heights.width,
            heights.height,
            heights
                .data
                .iter()
                .map(|v| if v.is_nan() { f32::NAN } else { 1.0 })
                .collect(),
        )
        .unwrap_or_else(|| Image::filled(heights.width, heights.height, f32::NAN));
        Ok(Some(TileData {
            heights,
            confidence,
            stage_timings: Vec::new(),
        }))
    }

    /// Points are read from the raster itself, at its own resolution, not from tiles.
    fn point_tile(&self, _lon_deg: f64, _lat_deg: f64) -> Result<Option<TileId>, SourceError> {
        Ok(None)
    }

    fn point(&self, lon_deg: f64, lat_deg: f64) -> Result<Option<PointSample>, SourceError> {
        if !self.metadata.bounds.contains(lon_deg, lat_deg) {
            return Ok(None);
        }
        // A position the raster's CRS cannot express holds no data either.
        let h = self.raster.sample_lonlat(lon_deg, lat_deg).unwrap_or(None);
        Ok(h.map(|height_m| PointSample {
            height_m,
            confidence: 1.0,
        }))
    }
}
