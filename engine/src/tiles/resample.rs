//! Georeferenced height rasters in memory: read any single-band DSM GeoTIFF (any CRS),
//! sample it bilinearly at points of another CRS (PROJ inverse mapping per pixel), and
//! write grids out as Cloud-Optimised GeoTIFFs through GDAL's COG driver.

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use gdal::raster::Buffer;
use gdal::DriverManager;
use thiserror::Error;

use super::grid::{LonLatBounds, PixelGrid};
use crate::gis::{CrsTransform, GisError};
use crate::image::Image;

#[derive(Debug, Error)]
pub enum RasterError {
    #[error("cannot open DSM '{path}': {message}")]
    Open { path: String, message: String },
    #[error("DSM '{path}': {message}")]
    Invalid { path: String, message: String },
    #[error(transparent)]
    Transform(#[from] GisError),
    #[error("writing '{path}': {message}")]
    Write { path: String, message: String },
}

/// A north-up single-band height raster held in memory, with its CRS.
#[derive(Debug, Clone)]
pub struct GeoRaster {
    pub heights: Image<f32>,
    /// GDAL geotransform (no rotation terms).
    pub geo_transform: [f64; 6],
    /// A CRS definition PROJ understands: `EPSG:n` when the file names its authority, else WKT.
    pub crs: String,
    /// True when the CRS is geographic (degrees), false for projected (metres).
    pub crs_is_geographic: bool,
}

/// Largest DSM read into memory (pixels); larger rasters need a tiled reader.
pub const MAX_IN_MEMORY_PIXELS: usize = 400_000_000;

impl GeoRaster {
    /// Reads band 1 of a raster; its nodata value (and non-finite values) become NaN.
    pub fn open(path: &Path) -> Result<Self, RasterError> {
        Self::open_window(path, None)
    }

    /// [`GeoRaster::open`] of the cells `[col, row, width, height]` only (clipped to the
    /// raster), the geotransform moved to the window's corner; the whole raster for `None`.
    pub fn open_window(path: &Path, window: Option<[usize; 4]>) -> Result<Self, RasterError> {
        let shown = path.display().to_string();
        let invalid = |message: String| RasterError::Invalid {
            path: shown.clone(),
            message,
        };
        let ds = crate::gis::open_raster(path).map_err(|message| RasterError::Open {
            path: shown.clone(),
            message,
        })?;
        let gt = ds
            .geo_transform()
            .map_err(|e| invalid(format!("no georeferencing ({e})")))?;
        if gt[2] != 0.0 || gt[4] != 0.0 || gt[1] <= 0.0 || gt[5] >= 0.0 {
            return Err(invalid(format!(
                "geotransform {gt:?} is rotated or not north-up"
            )));
        }
        let srs = ds
            .spatial_ref()
            .map_err(|e| invalid(format!("no CRS ({e})")))?;
        let crs = match (srs.auth_name(), srs.auth_code()) {
            (Some(name), Ok(code)) => format!("{name}:{code}"),
            _ => srs
                .to_wkt()
                .map_err(|e| invalid(format!("CRS has no WKT ({e})")))?,
        };
        let (full_width, full_height) = ds.raster_size();
        let [col, row, width, height] = window.unwrap_or([0, 0, full_width, full_height]);
        let (col, row) = (col.min(full_width), row.min(full_height));
        let (width, height) = (width.min(full_width - col), height.min(full_height - row));
        let gt = [
            gt[0] + col as f64 * gt[1],
            gt[1],
            0.0,
            gt[3] + row as f64 * gt[5],
            0.0,
            gt[5],
        ];
        if width * height > MAX_IN_MEMORY_PIXELS {
            return Err(invalid(format!(
                "{width}×{height} pixels exceed the in-memory limit of {MAX_IN_MEMORY_PIXELS}"
            )));
        }
        let band = ds
            .rasterband(1)
            .map_err(|e| invalid(format!("no band 1 ({e})")))?;
        let nodata = band.no_data_value();
        let buffer = band
            .read_as::<f32>(
                (col as isize, row as isize),
                (width, height),
                (width, height),
                None,
            )
            .map_err(|e| invalid(format!("reading band 1: {e}")))?;
        let (_, mut data) = buffer.into_shape_and_vec();
        for v in &mut data {
            let is_nodata =
                nodata.is_some_and(|nd| (*v as f64) == nd || (nd.is_nan() && v.is_nan()));
            if is_nodata || !v.is_finite() {
                *v = f32::NAN;
            }
        }
        let heights = Image::from_vec(width, height, data)
            .ok_or_else(|| invalid("band size does not match the raster size".into()))?;
        Ok(Self {
            heights,
            geo_transform: gt,
            crs,
            crs_is_geographic: srs.is_geographic(),
        })
    }

    /// Bilinear height at a point in the raster's CRS; `None` outside the raster or where
    /// all four neighbours are nodata. Nodata neighbours are left out and the weights of
    /// the others renormalised, so holes do not grow by a pixel.
    pub fn sample(&self, x: f64, y: f64) -> Option<f32> {
        let gt = &self.geo_transform;
        let (w, h) = (self.heights.width as f64, self.heights.height as f64);
        let col = (x - gt[0]) / gt[1];
        let row = (y - gt[3]) / gt[5];
        if !(0.0..=w).contains(&col) || !(0.0..=h).contains(&row) {
            return None;
        }
        // Pixel centres are at +0.5; clamp to the outermost centres inside the footprint.
        let fc = (col - 0.5).clamp(0.0, w - 1.0);
        let fr = (row - 0.5).clamp(0.0, h - 1.0);
        let (c0, r0) = (fc.floor() as usize, fr.floor() as usize);
        let (c1, r1) = (
            (c0 + 1).min(self.heights.width - 1),
            (r0 + 1).min(self.heights.height - 1),
        );
        let (tx, ty) = (fc - c0 as f64, fr - r0 as f64);
        let taps = [
            (c0, r0, (1.0 - tx) * (1.0 - ty)),
            (c1, r0, tx * (1.0 - ty)),
            (c0, r1, (1.0 - tx) * ty),
            (c1, r1, tx * ty),
        ];
        let (mut sum, mut weight) = (0.0f64, 0.0f64);
        for (c, r, wgt) in taps {
            let v = *self.heights.get(c, r);
            if wgt > 0.0 && v.is_finite() {
                sum += v as f64 * wgt;
                weight += wgt;
            }
        }
        (weight > 1e-9).then(|| (sum / weight) as f32)
    }

    /// Samples the raster at the pixel centres of a grid in another CRS (`grid_crs`),
    /// NaN where there is no data.
    pub fn resample(
        &self,
        grid_crs: &str,
        geo_transform: &[f64; 6],
        width: usize,
        height: usize,
    ) -> Result<Image<f32>, RasterError> {
        let mut points: Vec<(f64, f64)> = Vec::with_capacity(width * height);
        for row in 0..height {
            let y = geo_transform[3] + (row as f64 + 0.5) * geo_transform[5];
            for col in 0..width {
                points.push((geo_transform[0] + (col as f64 + 0.5) * geo_transform[1], y));
            }
        }
        with_transform(grid_crs, &self.crs, |t| {
            apply_many(t, &mut points);
            Ok(())
        })?;
        let data = points
            .iter()
            .map(|&(x, y)| {
                if x.is_finite() && y.is_finite() {
                    self.sample(x, y).unwrap_or(f32::NAN)
                } else {
                    f32::NAN
                }
            })
            .collect();
        Ok(Image::from_vec(width, height, data)
            .unwrap_or_else(|| Image::filled(width, height, f32::NAN)))
    }

    /// Samples onto an EPSG:3857 tile grid.
    pub fn resample_to_tile(&self, grid: &PixelGrid) -> Result<Image<f32>, RasterError> {
        self.resample("EPSG:3857", &grid.geo_transform(), grid.width, grid.height)
    }

    /// Height at a longitude/latitude.
    pub fn sample_lonlat(&self, lon_deg: f64, lat_deg: f64) -> Result<Option<f32>, RasterError> {
        let (x, y) = with_transform("EPSG:4326", &self.crs, |t| t.apply(lon_deg, lat_deg))?;
        Ok(self.sample(x, y))
    }

    /// The raster's footprint in longitude/latitude (its edges densified, so curved
    /// projected edges are enclosed).
    pub fn lonlat_bounds(&self) -> Result<LonLatBounds, RasterError> {
        let gt = &self.geo_transform;
        let (w, h) = (self.heights.width as f64, self.heights.height as f64);
        let mut edge = Vec::new();
        const STEPS: usize = 16;
        for i in 0..=STEPS {
            let f = i as f64 / STEPS as f64;
            for (c, r) in [(f * w, 0.0), (f * w, h), (0.0, f * h), (w, f * h)] {
                edge.push((gt[0] + c * gt[1], gt[3] + r * gt[5]));
            }
        }
        with_transform(&self.crs, "EPSG:4326", |t| {
            apply_many(t, &mut edge);
            Ok(())
        })?;
        let (mut west, mut south, mut east, mut north) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for &(lon, lat) in edge.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
            west = west.min(lon);
            east = east.max(lon);
            south = south.min(lat);
            north = north.max(lat);
        }
        LonLatBounds::new(west, south, east, north).map_err(|e| RasterError::Invalid {
            path: "(in memory)".into(),
            message: format!("footprint: {e}"),
        })
    }

    /// Ground sample distance (m) of the raster's pixels.
    pub fn gsd_m(&self) -> f64 {
        let step = self.geo_transform[1];
        if self.crs_is_geographic {
            let lat =
                self.geo_transform[3] + self.geo_transform[5] * self.heights.height as f64 / 2.0;
            step * 111_320.0 * lat.to_radians().cos()
        } else {
            step
        }
    }

    /// Minimum and maximum height, or None when all pixels are nodata.
    pub fn height_range_m(&self) -> Option<(f32, f32)> {
        let mut it = self.heights.data.iter().copied().filter(|v| v.is_finite());
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
    }
}

thread_local! {
    /// PROJ objects are not Send: one per thread and CRS pair, created on first use.
    static TRANSFORMS: RefCell<HashMap<(String, String), Rc<CrsTransform>>> = RefCell::new(HashMap::new());
}

/// Runs `f` with this thread's cached transform from `from` to `to`.
pub fn with_transform<R>(
    from: &str,
    to: &str,
    f: impl FnOnce(&CrsTransform) -> Result<R, GisError>,
) -> Result<R, GisError> {
    let key = (from.to_string(), to.to_string());
    let cached = TRANSFORMS.with(|m| m.borrow().get(&key).cloned());
    let transform = match cached {
        Some(t) => t,
        None => {
            let t = Rc::new(CrsTransform::new(from, to)?);
            TRANSFORMS.with(|m| m.borrow_mut().insert(key, t.clone()));
            t
        }
    };
    f(&transform)
}

/// Transforms points in place; points PROJ cannot transform become NaN.
pub fn apply_many(transform: &CrsTransform, points: &mut [(f64, f64)]) {
    for p in points.iter_mut() {
        *p = transform.apply(p.0, p.1).unwrap_or((f64::NAN, f64::NAN));
    }
}

/// Writes a Float32 grid (NaN nodata) as a Cloud-Optimised GeoTIFF (deflate, predictor
/// for floats), first to a temporary file beside `path`, then renamed, so the result is
/// never half-written.
pub fn write_cog(
    heights: &Image<f32>,
    crs: &str,
    reference: crate::gis::HeightReference,
    geo_transform: &[f64; 6],
    path: &Path,
) -> Result<(), RasterError> {
    let band = crate::gis::DsmBand::Elevation(reference);
    write_cog_of(heights, crs, band, geo_transform, path)
}

/// [`write_cog`] of any band a DSM product has (heights, confidence, heights above ground).
pub fn write_cog_of(
    heights: &Image<f32>,
    crs: &str,
    band: crate::gis::DsmBand,
    geo_transform: &[f64; 6],
    path: &Path,
) -> Result<(), RasterError> {
    let reference = match band {
        crate::gis::DsmBand::Elevation(reference) => reference,
        _ => crate::gis::HeightReference::Ellipsoid,
    };
    let shown = path.display().to_string();
    let fail = |message: String| RasterError::Write {
        path: shown.clone(),
        message,
    };
    let srs = crate::gis::dsm_spatial_ref(crs, reference).map_err(|e| fail(e.to_string()))?;
    let mut ds = mem_raster(heights, &srs, geo_transform, f64::NAN)
        .map_err(|e| fail(crate::gis::gdal_message(&e)))?;
    crate::gis::label_dsm_band(&mut ds, band).map_err(fail)?;
    copy_as_cog(&ds, path)
}

/// `values` as a one-band in-memory raster on `geo_transform` in `srs`, with `nodata`,
/// named as dsmtiles' (`TIFFTAG_SOFTWARE`): what every raster dsmtiles writes starts as.
pub fn mem_raster<T: gdal::raster::GdalType + Copy>(
    values: &Image<T>,
    srs: &gdal::spatial_ref::SpatialRef,
    geo_transform: &[f64; 6],
    nodata: f64,
) -> Result<gdal::Dataset, gdal::errors::GdalError> {
    use gdal::Metadata;
    let mem = DriverManager::get_driver_by_name("MEM")?;
    let mut ds = mem.create_with_band_type::<T, _>("", values.width, values.height, 1)?;
    ds.set_geo_transform(geo_transform)?;
    ds.set_spatial_ref(srs)?;
    let software = format!("dsmtiles {}", env!("CARGO_PKG_VERSION"));
    ds.set_metadata_item("TIFFTAG_SOFTWARE", &software, "")?;
    {
        let mut band = ds.rasterband(1)?;
        band.set_no_data_value(Some(nodata))?;
        let mut buffer = Buffer::new((values.width, values.height), values.data.clone());
        band.write((0, 0), (values.width, values.height), &mut buffer)?;
    }
    Ok(ds)
}

/// Copies `ds` (an in-memory dataset, typically) to `path` as a Cloud-Optimised GeoTIFF
/// (deflate, predictor), through a temporary file beside it renamed at the end.
pub fn copy_as_cog(ds: &gdal::Dataset, path: &Path) -> Result<(), RasterError> {
    let shown = path.display().to_string();
    let fail = |message: String| RasterError::Write {
        path: shown.clone(),
        message,
    };
    let cog = DriverManager::get_driver_by_name("COG")
        .map_err(|e| fail(format!("GDAL has no COG driver: {e}")))?;
    let tmp: PathBuf = path.with_extension("tif.partial");
    let mut options = gdal::raster::RasterCreationOptions::new();
    for (k, v) in [
        ("COMPRESS", "DEFLATE"),
        ("PREDICTOR", "YES"),
        ("BLOCKSIZE", "256"),
    ] {
        options
            .set_name_value(k, v)
            .map_err(|e| fail(e.to_string()))?;
    }
    let written = ds
        .create_copy(&cog, &tmp, &options)
        .map_err(|e| fail(e.to_string()))?;
    drop(written);
    std::fs::rename(&tmp, path).map_err(|e| fail(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A UTM 40S raster whose heights are an analytic function of easting/northing.
    fn write_plane(dir: &Path) -> (PathBuf, [f64; 6]) {
        let gt = [340_000.0, 0.5, 0.0, 7_690_000.0, 0.0, -0.5];
        let f = |e: f64, n: f64| (0.01 * (e - 340_000.0) + 0.02 * (7_690_000.0 - n)) as f32;
        let (w, h) = (200, 100);
        let mut data = Vec::with_capacity(w * h);
        for r in 0..h {
            for c in 0..w {
                data.push(f(
                    gt[0] + (c as f64 + 0.5) * gt[1],
                    gt[3] + (r as f64 + 0.5) * gt[5],
                ));
            }
        }
        let img = Image::from_vec(w, h, data).unwrap();
        let path = dir.join("plane.tif");
        write_cog(&img, "EPSG:32740", Default::default(), &gt, &path).unwrap();
        (path, gt)
    }

    #[test]
    fn reads_back_a_cog_and_samples_a_plane_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let (path, gt) = write_plane(dir.path());
        let r = GeoRaster::open(&path).unwrap();
        assert_eq!(r.crs, "EPSG:32740");
        assert_eq!(r.geo_transform, gt);
        assert_eq!(r.gsd_m(), 0.5);
        // Bilinear interpolation of a plane is exact.
        let v = r.sample(340_030.3, 7_689_980.1).unwrap();
        let expected = 0.01 * 30.3 + 0.02 * 19.9;
        assert!((v as f64 - expected).abs() < 1e-4, "{v} vs {expected}");
        assert!(r.sample(339_000.0, 7_689_980.0).is_none());
        let b = r.lonlat_bounds().unwrap();
        assert!(
            b.west_deg > 50.0 && b.east_deg < 60.0 && b.north_deg < -20.0,
            "{b:?}"
        );
    }

    #[test]
    fn resampled_tile_follows_the_plane_through_proj() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write_plane(dir.path());
        let r = GeoRaster::open(&path).unwrap();
        let b = r.lonlat_bounds().unwrap();
        let (lon, lat) = (
            (b.west_deg + b.east_deg) / 2.0,
            (b.south_deg + b.north_deg) / 2.0,
        );
        let tile = super::super::grid::TileId::containing(lon, lat, 20).unwrap();
        let grid = tile.pixel_grid(super::super::grid::TileSize::Standard);
        let img = r.resample_to_tile(&grid).unwrap();
        let to_utm = CrsTransform::new("EPSG:3857", "EPSG:32740").unwrap();
        let mut checked = 0;
        for row in (0..256).step_by(17) {
            for col in (0..256).step_by(13) {
                let v = *img.get(col, row);
                if v.is_nan() {
                    continue;
                }
                let (x, y) = grid.pixel_centre(col, row);
                let (e, n) = to_utm.apply(x, y).unwrap();
                let expected = 0.01 * (e - 340_000.0) + 0.02 * (7_690_000.0 - n);
                assert!((v as f64 - expected).abs() < 1e-3, "{v} vs {expected}");
                checked += 1;
            }
        }
        assert!(checked > 10, "tile should overlap the raster");
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = GeoRaster::open(Path::new("/nonexistent/dsm.tif")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dsm.tif"), "{e}");
    }
}
