//! GDAL raster I/O and PROJ coordinate transforms (system libraries).
//!
//! Exactly one PROJ library is in the process: the `proj` crate links Debian's libproj,
//! the same one GDAL uses.

use std::path::Path;

use thiserror::Error;

pub mod geoid;
mod vector;
pub use geoid::{Geoid, HeightReference, EGM96_HEIGHT_EPSG};
pub use vector::{read_aoi_polygons, LonLatPolygon};

#[derive(Debug, Error)]
pub enum GisError {
    #[error("cannot open '{path}': {message}")]
    Open { path: String, message: String },
    #[error("coordinate transform {from} -> {to}: {message}")]
    Transform {
        from: String,
        to: String,
        message: String,
    },
    #[error(
        "CRS '{crs}' is not one GDAL/PROJ knows: give EPSG:N (e.g. EPSG:32740 or EPSG:4326), \
         ESRI:N, a PROJ string or WKT"
    )]
    UnknownCrs { crs: String },
    #[error(
        "CRS '{crs}' ({name}, {kind}) is not a map CRS: a DSM needs a geographic or projected CRS"
    )]
    NotAMapCrs {
        crs: String,
        name: String,
        kind: &'static str,
    },
}

/// How a grid's cells are measured in a CRS: its units per ground metre near `lat_deg`
/// (1 for UTM, ≈ 3.28 for a US-feet state plane, ≈ 9e-6 for degrees of a geographic CRS,
/// measured along the meridian so that square cells keep the asked size north–south).
/// Also the check that `crs` is a CRS at all, with a message naming it.
pub fn crs_units_per_metre(crs: &str, lat_deg: f64) -> Result<f64, GisError> {
    // GDAL's own error says only "OSRSetFromUserInput returned error 5".
    let srs =
        gdal::spatial_ref::SpatialRef::from_definition(crs).map_err(|_| GisError::UnknownCrs {
            crs: crs.to_string(),
        })?;
    if srs.is_geographic() {
        // `angular_units` is radians per unit; metres per radian along the meridian.
        let (_, metres_per_degree_lat) = crate::geodesy::metres_per_degree(lat_deg);
        let metres_per_unit = metres_per_degree_lat.to_degrees() * srs.angular_units();
        return Ok(1.0 / metres_per_unit);
    }
    if srs.is_projected() {
        return Ok(1.0 / srs.linear_units());
    }
    Err(GisError::NotAMapCrs {
        crs: crs.to_string(),
        name: srs.name().unwrap_or_else(|| "unnamed".into()),
        kind: if srs.is_geocentric() {
            "geocentric"
        } else {
            "neither geographic nor projected"
        },
    })
}

/// GDAL's own message of an error, without the binding's "CPL error class …" wrapping: what
/// a user can act on ("… IReadBlock failed …", "… not recognized as a supported file format").
pub fn gdal_message(error: &gdal::errors::GdalError) -> String {
    use gdal::errors::GdalError;
    match error {
        GdalError::CplError { msg, .. } | GdalError::NullPointer { msg, .. } if !msg.is_empty() => {
            msg.clone()
        }
        other => other.to_string(),
    }
}

/// Opens a raster, or says why not in words a user can act on: a missing file, a directory,
/// an unreadable file, or one that GDAL does not recognise (GDAL's own message when it has
/// one; the binding returns an empty one for an unrecognised format).
pub fn open_raster(path: &Path) -> Result<gdal::Dataset, String> {
    // Opened once by hand so that a missing or unreadable file gets the system's reason,
    // which GDAL reduces to an empty message.
    let file = std::fs::File::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => "no such file".to_string(),
        _ => e.to_string(),
    })?;
    if file.metadata().is_ok_and(|m| m.is_dir()) {
        return Err("is a directory, not a raster file".into());
    }
    gdal::Dataset::open(path).map_err(|e| match &e {
        gdal::errors::GdalError::NullPointer { msg, .. } if msg.is_empty() => {
            "not a raster GDAL can read (not a GeoTIFF or other supported format, or truncated)"
                .to_string()
        }
        _ => gdal_message(&e),
    })
}

/// All `KEY=VALUE` items of one metadata domain of a raster (e.g. `"RPC"`), in file order.
pub fn read_metadata_domain(path: &Path, domain: &str) -> Result<Vec<(String, String)>, GisError> {
    use gdal::Metadata;
    let dataset = open_raster(path).map_err(|message| GisError::Open {
        path: path.display().to_string(),
        message,
    })?;
    let items = dataset.metadata_domain(domain).unwrap_or_default();
    Ok(items
        .iter()
        .filter_map(|item| item.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect())
}

/// A PROJ transformation between two CRSs given as `EPSG:N` (or any PROJ definition),
/// always in (x = easting/longitude, y = northing/latitude) order.
pub struct CrsTransform {
    proj: proj::Proj,
    from: String,
    to: String,
}

impl CrsTransform {
    pub fn new(from: &str, to: &str) -> Result<Self, GisError> {
        let proj = proj::Proj::new_known_crs(from, to, None).map_err(|e| GisError::Transform {
            from: from.to_string(),
            to: to.to_string(),
            message: e.to_string(),
        })?;
        Ok(Self {
            proj,
            from: from.to_string(),
            to: to.to_string(),
        })
    }

    pub fn apply(&self, x: f64, y: f64) -> Result<(f64, f64), GisError> {
        self.proj.convert((x, y)).map_err(|e| GisError::Transform {
            from: self.from.clone(),
            to: self.to.clone(),
            message: e.to_string(),
        })
    }
}

/// Polygons (lon/lat) in `crs`, their edges densified to ≤ 1e-4° (≈ 11 m) so that lines
/// straight in lon/lat stay where they are in the map projection.
pub fn polygons_in_crs(
    polygons: &[LonLatPolygon],
    crs: &str,
) -> Result<Vec<crate::rasterize::MapPolygon>, GisError> {
    const STEP_DEG: f64 = 1e-4;
    let to_map = CrsTransform::new("EPSG:4326", crs)?;
    let ring_in_crs = |ring: &Vec<(f64, f64)>| {
        let mut out = Vec::with_capacity(ring.len());
        for (a, b) in ring.iter().zip(ring.iter().skip(1)) {
            let steps = ((b.0 - a.0).hypot(b.1 - a.1) / STEP_DEG).ceil().max(1.0);
            for k in 0..steps as usize {
                let t = k as f64 / steps;
                out.push(to_map.apply(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))?);
            }
        }
        Ok(out)
    };
    polygons
        .iter()
        .map(|rings| rings.iter().map(ring_in_crs).collect())
        .collect()
}

/// What a band of a DSM product holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DsmBand {
    /// Heights in metres above the ellipsoid or the geoid.
    Elevation(HeightReference),
    /// The fused height's confidence, 0 to 1.
    Confidence,
    /// Heights above the ground (nDSM: DSM minus DTM), metres; no vertical reference.
    HeightAboveGround,
    /// A DSM's heights minus a reference's (`dsmtiles compare`), metres.
    HeightDifference,
}

/// Writes into `dataset` what its first band holds, so that GIS software shows it: the
/// band's description and unit, and on the dataset where heights are measured from and
/// which software made them. Copies (COG, gdal_translate) keep them.
pub fn label_dsm_band(dataset: &mut gdal::Dataset, meaning: DsmBand) -> Result<(), String> {
    use gdal::Metadata;
    let (description, unit, reference) = match meaning {
        DsmBand::Elevation(heights) => (heights.description(), "m", heights),
        DsmBand::Confidence => (
            "confidence of the fused height (0 none … 1 full)",
            "",
            HeightReference::Ellipsoid,
        ),
        DsmBand::HeightAboveGround => (
            "height above the ground (nDSM = DSM - DTM)",
            "m",
            HeightReference::Ellipsoid,
        ),
        DsmBand::HeightDifference => (
            "height difference (DSM - reference)",
            "m",
            HeightReference::Ellipsoid,
        ),
    };
    let software = format!("dsmtiles {}", env!("CARGO_PKG_VERSION"));
    dataset
        .set_metadata_item("TIFFTAG_SOFTWARE", &software, "")
        .map_err(|e| gdal_message(&e))?;
    // Heights come from the RPCs, which are ellipsoidal, unless turned into geoid heights.
    // Each cell's value stands for the whole cell (GDAL's default, said explicitly).
    let vertical = matches!(meaning, DsmBand::Elevation(_)).then(|| reference.vertical_reference());
    for (key, value) in [
        ("VERTICAL_REFERENCE", vertical),
        ("AREA_OR_POINT", Some("Area")),
    ] {
        if let Some(value) = value {
            dataset
                .set_metadata_item(key, value, "")
                .map_err(|e| gdal_message(&e))?;
        }
    }
    let mut band = dataset.rasterband(1).map_err(|e| gdal_message(&e))?;
    band.set_description(description)
        .map_err(|e| gdal_message(&e))?;
    set_band_unit(dataset, unit)
}

/// Sets band 1's unit (GDAL's unit type, e.g. "m"), which the gdal crate cannot.
pub fn set_band_unit(dataset: &gdal::Dataset, unit: &str) -> Result<(), String> {
    let band = dataset.rasterband(1).map_err(|e| gdal_message(&e))?;
    let unit = std::ffi::CString::new(unit).map_err(|_| "a unit name without NUL".to_string())?;
    // SAFETY: the band handle is valid while `band` lives; GDAL copies the string.
    let status = unsafe { gdal_sys::GDALSetRasterUnitType(band.c_rasterband(), unit.as_ptr()) };
    if status != gdal_sys::CPLErr::CE_None {
        return Err("GDAL could not set the band's unit".into());
    }
    Ok(())
}

/// The CRS a DSM raster is written with: `crs`, compounded with the vertical CRS of geoid
/// heights (e.g. "WGS 84 / UTM zone 40S + EGM96 height") so that GIS software knows them.
pub fn dsm_spatial_ref(
    crs: &str,
    heights: HeightReference,
) -> Result<gdal::spatial_ref::SpatialRef, GisError> {
    use gdal::spatial_ref::SpatialRef;
    let unknown = || GisError::UnknownCrs {
        crs: crs.to_string(),
    };
    let horizontal = SpatialRef::from_definition(crs).map_err(|_| unknown())?;
    let Some(epsg) = heights.vertical_crs_epsg() else {
        return Ok(horizontal);
    };
    let vertical = SpatialRef::from_epsg(epsg).map_err(|_| unknown())?;
    let name = format!(
        "{} + {}",
        horizontal.name().unwrap_or_default(),
        vertical.name().unwrap_or_default()
    );
    let name = std::ffi::CString::new(name).map_err(|_| unknown())?;
    // SAFETY: all three handles are valid while their owners live; OSRSetCompoundCS clones
    // the two parts into the new one, which `from_c_obj` clones again before it is freed.
    unsafe {
        let compound = gdal_sys::OSRNewSpatialReference(std::ptr::null());
        let status = gdal_sys::OSRSetCompoundCS(
            compound,
            name.as_ptr(),
            horizontal.to_c_hsrs(),
            vertical.to_c_hsrs(),
        );
        let result = if status == gdal_sys::OGRErr::OGRERR_NONE {
            SpatialRef::from_c_obj(compound).map_err(|_| unknown())
        } else {
            Err(unknown())
        };
        gdal_sys::OSRRelease(compound);
        result
    }
}

/// The runtime PROJ library version, e.g. "9.1.1".
pub fn proj_runtime_version() -> Result<String, GisError> {
    let transform = CrsTransform::new("EPSG:4326", "EPSG:3857")?;
    let info = transform.proj.lib_info().map_err(|e| GisError::Transform {
        from: "EPSG:4326".into(),
        to: "EPSG:3857".into(),
        message: e.to_string(),
    })?;
    Ok(info
        .release
        .trim_start_matches("Rel. ")
        .split(',')
        .next()
        .unwrap_or_default()
        .to_string())
}

/// Where a raster's heights are measured from, as its file says: the vertical part of a
/// compound CRS, or else the `VERTICAL_REFERENCE` item dsmtiles writes. `Ok(None)` when it
/// says nothing; an error naming a vertical reference other than the two dsmtiles knows.
/// The CRS wins over the item: GDAL's tools keep a CRS true when they convert heights
/// (`gdalwarp -t_srs EPSG:32740+5773`) but copy metadata items as they were.
pub fn raster_height_reference(dataset: &gdal::Dataset) -> Result<Option<HeightReference>, String> {
    use gdal::Metadata;
    if let Some(srs) = dataset.spatial_ref().ok().filter(|srs| srs.is_compound()) {
        return match authority_of(&srs, "VERT_CS") {
            Some((name, code)) if name == "EPSG" && code == EGM96_HEIGHT_EPSG.to_string() => {
                Ok(Some(HeightReference::Egm96))
            }
            _ => Err(format!(
                "heights in the vertical CRS '{}', neither the WGS 84 ellipsoid nor EGM96",
                srs.get_attr_value("COMPD_CS|VERT_CS", 0)
                    .ok()
                    .flatten()
                    .unwrap_or_else(|| "unknown".into())
            )),
        };
    }
    let Some(named) = dataset.metadata_item("VERTICAL_REFERENCE", "") else {
        return Ok(None);
    };
    [HeightReference::Ellipsoid, HeightReference::Egm96]
        .into_iter()
        .find(|r| r.vertical_reference().eq_ignore_ascii_case(named.trim()))
        .map(Some)
        .ok_or_else(|| {
            format!("heights above '{named}', neither the WGS 84 ellipsoid nor the EGM96 geoid")
        })
}

/// The horizontal CRS of a raster, as `EPSG:N` where it has a code, otherwise its WKT;
/// for a compound CRS (a DSM with geoid heights) its horizontal part.
pub fn horizontal_crs(srs: &gdal::spatial_ref::SpatialRef) -> Result<String, String> {
    let whole = || match (srs.auth_name(), srs.auth_code()) {
        (Some(name), Ok(code)) => Ok(format!("{name}:{code}")),
        _ => srs.to_wkt().map_err(|e| gdal_message(&e)),
    };
    if !srs.is_compound() {
        return whole();
    }
    for key in ["PROJCS", "GEOGCS"] {
        if let Some((name, code)) = authority_of(srs, key) {
            return Ok(format!("{name}:{code}"));
        }
    }
    Err("a compound CRS whose horizontal part has no EPSG code".into())
}

/// The authority name and code of a CRS's node `key` (e.g. "PROJCS" inside a compound).
fn authority_of(srs: &gdal::spatial_ref::SpatialRef, key: &str) -> Option<(String, String)> {
    let key = std::ffi::CString::new(key).ok()?;
    // SAFETY: the handle is valid while `srs` lives; the returned strings belong to it
    // and are copied at once.
    unsafe {
        let name = gdal_sys::OSRGetAuthorityName(srs.to_c_hsrs(), key.as_ptr());
        let code = gdal_sys::OSRGetAuthorityCode(srs.to_c_hsrs(), key.as_ptr());
        if name.is_null() || code.is_null() {
            return None;
        }
        Some((
            std::ffi::CStr::from_ptr(name)
                .to_string_lossy()
                .into_owned(),
            std::ffi::CStr::from_ptr(code)
                .to_string_lossy()
                .into_owned(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crs_units_per_metre_of_projected_geographic_and_foot_crs() {
        assert_eq!(crs_units_per_metre("EPSG:32740", -21.0).unwrap(), 1.0);
        // NAD83 / New York Long Island, US survey feet (1200/3937 m).
        let feet = crs_units_per_metre("EPSG:2263", 40.7).unwrap();
        assert!((feet - 3937.0 / 1200.0).abs() < 1e-9, "{feet}");
        // One degree of latitude is 110 574 m at the equator and 111 694 m at the poles.
        let at_equator = crs_units_per_metre("EPSG:4326", 0.0).unwrap();
        assert!((1.0 / at_equator - 110_574.3).abs() < 1.0, "{at_equator}");
        let at_pole = crs_units_per_metre("EPSG:4326", 90.0).unwrap();
        assert!((1.0 / at_pole - 111_693.9).abs() < 1.0, "{at_pole}");
    }

    #[test]
    fn unknown_and_non_map_crs_are_named() {
        for crs in ["foo", "EPSG:99999"] {
            let e = crs_units_per_metre(crs, 0.0).unwrap_err().to_string();
            assert!(e.contains(&format!("CRS '{crs}' is not one")), "{e}");
        }
        // Geocentric (ECEF) coordinates are no grid for a DSM.
        let e = crs_units_per_metre("EPSG:4978", 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("geocentric) is not a map CRS"), "{e}");
    }
    #[test]
    fn a_compound_crs_names_geoid_heights_and_its_horizontal_part() {
        let mem = gdal::DriverManager::get_driver_by_name("MEM").unwrap();
        let mut ds = mem.create_with_band_type::<f32, _>("", 2, 2, 1).unwrap();
        assert_eq!(raster_height_reference(&ds).unwrap(), None);
        let compound = dsm_spatial_ref("EPSG:32740", HeightReference::Egm96).unwrap();
        ds.set_spatial_ref(&compound).unwrap();
        assert_eq!(
            raster_height_reference(&ds).unwrap(),
            Some(HeightReference::Egm96)
        );
        assert_eq!(horizontal_crs(&compound).unwrap(), "EPSG:32740");
        let plain = gdal::spatial_ref::SpatialRef::from_epsg(4326).unwrap();
        assert_eq!(horizontal_crs(&plain).unwrap(), "EPSG:4326");
        // An item copied from the ellipsoidal original does not outweigh the CRS.
        use gdal::Metadata;
        ds.set_metadata_item("VERTICAL_REFERENCE", "WGS 84 ellipsoid", "")
            .unwrap();
        assert_eq!(
            raster_height_reference(&ds).unwrap(),
            Some(HeightReference::Egm96)
        );
        // Without a vertical CRS the item says it.
        ds.set_spatial_ref(&plain).unwrap();
        assert_eq!(
            raster_height_reference(&ds).unwrap(),
            Some(HeightReference::Ellipsoid)
        );
        ds.set_metadata_item("VERTICAL_REFERENCE", "NAVD88", "")
            .unwrap();
        assert!(raster_height_reference(&ds).unwrap_err().contains("NAVD88"));
    }
}
