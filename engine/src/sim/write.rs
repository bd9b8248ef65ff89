//! GeoTIFF output through GDAL: the truth rasters (georeferenced in UTM) and the views
//! (sensor geometry, RPC in the RPC metadata domain, acquisition metadata as items).

use std::path::Path;

use gdal::raster::{Buffer, GdalType, RasterCreationOptions};
use gdal::spatial_ref::SpatialRef;
use gdal::{DriverManager, GeoTransform, Metadata};

use super::SimError;
use crate::image::Image;

fn write_error(path: &Path, e: impl std::fmt::Display) -> SimError {
    SimError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Where a raster sits: a geotransform and CRS, or none (sensor geometry).
pub struct Georef {
    pub geotransform: [f64; 6],
    pub epsg: u32,
}

/// Writes a single-band GeoTIFF (DEFLATE, tiled) with default-domain metadata items and,
/// when given, an RPC model in the RPC domain (GDAL stores it in the TIFF's RPC tag).
pub fn write_geotiff<T: GdalType + Copy>(
    path: &Path,
    image: &Image<T>,
    georef: Option<&Georef>,
    nodata: Option<f64>,
    metadata: &[(String, String)],
    rpc: &[(String, String)],
) -> Result<(), SimError> {
    let err = |e: gdal::errors::GdalError| write_error(path, e);
    let driver = DriverManager::get_driver_by_name("GTiff").map_err(err)?;
    let predictor = if T::datatype() == gdal::raster::GdalDataType::Float32 {
        "3"
    } else {
        "2"
    };
    let options = RasterCreationOptions::from_iter([
        "COMPRESS=DEFLATE".to_string(),
        format!("PREDICTOR={predictor}"),
        "TILED=YES".to_string(),
    ]);
    let mut dataset = driver
        .create_with_band_type_with_options::<T, _>(path, image.width, image.height, 1, &options)
        .map_err(err)?;
    if let Some(georef) = georef {
        let geotransform: GeoTransform = georef.geotransform;
        dataset.set_geo_transform(&geotransform).map_err(err)?;
        dataset
            .set_spatial_ref(&SpatialRef::from_epsg(georef.epsg).map_err(err)?)
            .map_err(err)?;
    }
    for (key, value) in metadata {
        dataset.set_metadata_item(key, value, "").map_err(err)?;
    }
    for (key, value) in rpc {
        dataset.set_metadata_item(key, value, "RPC").map_err(err)?;
    }
    {
        let mut band = dataset.rasterband(1).map_err(err)?;
        if let Some(nodata) = nodata {
            band.set_no_data_value(Some(nodata)).map_err(err)?;
        }
        let mut buffer = Buffer::new((image.width, image.height), image.data.clone());
        band.write((0, 0), (image.width, image.height), &mut buffer)
            .map_err(err)?;
    }
    dataset.flush_cache().map_err(err)?;
    dataset.close().map_err(err)?;
    Ok(())
}
