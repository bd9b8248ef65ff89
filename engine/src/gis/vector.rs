//! Areas of interest from vector files (GeoJSON, GeoPackage, Shapefile, KML, … any format
//! GDAL/OGR reads): their polygons in WGS 84 longitude/latitude.

use std::path::Path;

use gdal::spatial_ref::{AxisMappingStrategy, CoordTransform, SpatialRef};
use gdal::vector::{Geometry, LayerAccess, OGRwkbGeometryType};
use gdal::{Dataset, DatasetOptions, GdalOpenFlags};

use super::gdal_message;

/// One polygon: its outer ring, then its holes; each ring a closed list of (lon, lat).
pub type LonLatPolygon = Vec<Vec<(f64, f64)>>;

/// Every polygon of every feature of every layer of a vector file (multi-polygons split),
/// in WGS 84 lon/lat. A layer without a CRS is taken as lon/lat (GeoJSON's rule). Points
/// and lines are skipped; a file with no polygon at all is an error that says what it
/// holds instead.
pub fn read_aoi_polygons(path: &Path) -> Result<Vec<LonLatPolygon>, String> {
    let shown = path.display();
    match std::fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(format!("'{shown}': no such file"))
        }
        Err(e) => return Err(format!("'{shown}': {e}")),
        // A directory may be a dataset too (shapefiles, a FileGDB).
        Ok(_) => {}
    }
    let options = DatasetOptions {
        open_flags: GdalOpenFlags::GDAL_OF_VECTOR,
        ..Default::default()
    };
    let dataset = Dataset::open_ex(path, options)
        .map_err(|_| format!("'{shown}' is not a vector file GDAL can read"))?;
    let mut wgs84 = SpatialRef::from_epsg(4326).map_err(|e| gdal_message(&e))?;
    wgs84.set_axis_mapping_strategy(AxisMappingStrategy::TraditionalGisOrder);
    let mut polygons = Vec::new();
    let mut other_geometries = 0usize;
    for mut layer in dataset.layers() {
        let to_lonlat = match layer.spatial_ref() {
            Some(srs) => Some(CoordTransform::new(&srs, &wgs84).map_err(|e| {
                format!(
                    "'{shown}', layer '{}': its CRS cannot be turned into lon/lat: {}",
                    layer.name(),
                    gdal_message(&e)
                )
            })?),
            None => None,
        };
        for feature in layer.features() {
            let Some(geometry) = feature.geometry() else {
                continue;
            };
            let geometry = match &to_lonlat {
                Some(t) => geometry.transform(t).map_err(|e| {
                    format!(
                        "'{shown}': a geometry outside its CRS: {}",
                        gdal_message(&e)
                    )
                })?,
                None => geometry.clone(),
            };
            if !collect_polygons(&geometry, &mut polygons) {
                other_geometries += 1;
            }
        }
    }
    if polygons.is_empty() {
        return Err(if other_geometries > 0 {
            format!("'{shown}' has no polygon, only {other_geometries} point or line geometries")
        } else {
            format!("'{shown}' has no polygon (no geometry at all)")
        });
    }
    Ok(polygons)
}

/// Appends the polygons of `geometry` (a polygon, a multi-polygon or a collection of them);
/// false where it held none.
fn collect_polygons(geometry: &Geometry, out: &mut Vec<LonLatPolygon>) -> bool {
    use OGRwkbGeometryType::*;
    let kind = gdal::vector::geometry_type_flatten(geometry.geometry_type());
    match kind {
        x if x == wkbPolygon => {
            let rings: LonLatPolygon = (0..geometry.geometry_count())
                .map(|k| ring_points(&geometry.get_geometry(k)))
                .filter(|ring| ring.len() >= 4)
                .collect();
            if rings.is_empty() {
                return false;
            }
            out.push(rings);
            true
        }
        x if x == wkbMultiPolygon || x == wkbGeometryCollection => {
            let mut any = false;
            for k in 0..geometry.geometry_count() {
                any |= collect_polygons(&geometry.get_geometry(k), out);
            }
            any
        }
        _ => false,
    }
}

fn ring_points(ring: &Geometry) -> Vec<(f64, f64)> {
    let mut points = Vec::new();
    ring.get_points(&mut points);
    points.into_iter().map(|(x, y, _)| (x, y)).collect()
}
