//! GDAL raster I/O and PROJ coordinate transforms (system libraries).
//!
//! Exactly one PROJ library is in the process: the `proj` crate links Debian's libproj,
//! the same one GDAL uses.

use std::path::Path;

use thiserror::Error;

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
