//! Acquisition metadata of an image: date/time, satellite and sun angles. Every field is
//! optional: what the files do not say stays `None`.
//!
//! Sources, merged in this order (earlier ones win): a JSON sidecar (`IMAGE.acquisition.json`
//! or `IMAGE_STEM.json`, with the field names of [`Acquisition`]), vendor XML (Pléiades/SPOT
//! DIMAP, Maxar/DigitalGlobe), a DigitalGlobe `.IMD` file or GDAL's `IMD` domain, TIFF tags.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::CameraError;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Acquisition {
    /// Satellite or mission, e.g. "PHR1B", "WV03".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub satellite: Option<String>,
    /// Acquisition date/time as the vendor writes it (usually ISO 8601, UTC).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub datetime: Option<String>,
    /// Azimuth of the satellite seen from the ground, degrees clockwise from north.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub satellite_azimuth_deg: Option<f64>,
    /// Elevation of the satellite above the horizon, degrees (90 − incidence).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub satellite_elevation_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sun_azimuth_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sun_elevation_deg: Option<f64>,
}

impl Acquisition {
    pub fn is_empty(&self) -> bool {
        *self == Acquisition::default()
    }

    /// Fills the fields still absent here from `other`.
    pub fn or(self, other: Acquisition) -> Acquisition {
        Acquisition {
            satellite: self.satellite.or(other.satellite),
            datetime: self.datetime.or(other.datetime),
            satellite_azimuth_deg: self.satellite_azimuth_deg.or(other.satellite_azimuth_deg),
            satellite_elevation_deg: self
                .satellite_elevation_deg
                .or(other.satellite_elevation_deg),
            sun_azimuth_deg: self.sun_azimuth_deg.or(other.sun_azimuth_deg),
            sun_elevation_deg: self.sun_elevation_deg.or(other.sun_elevation_deg),
        }
    }

    /// From a parsed vendor XML document (DIMAP or DigitalGlobe); empty for other documents.
    pub fn from_xml(doc: &roxmltree::Document) -> Acquisition {
        let text = |name: &str| -> Option<String> {
            doc.descendants()
                .find(|n| n.has_tag_name(name))
                .and_then(|n| n.text())
                .map(|t| t.trim().to_string())
                .filter(|t| !t.is_empty())
        };
        let number = |name: &str| {
            text(name)
                .and_then(|t| t.parse::<f64>().ok())
                .filter(|v| v.is_finite())
        };
        let root = doc.root_element().tag_name().name();
        if root.eq_ignore_ascii_case("Dimap_Document") {
            let satellite = match (text("MISSION"), text("MISSION_INDEX")) {
                (Some(m), Some(i)) => Some(format!("{m} {i}")),
                (m, _) => m,
            };
            let datetime =
                text("TIME").or_else(|| match (text("IMAGING_DATE"), text("IMAGING_TIME")) {
                    (Some(d), Some(t)) => Some(format!("{d}T{t}")),
                    (d, _) => d,
                });
            Acquisition {
                satellite,
                datetime,
                satellite_azimuth_deg: number("AZIMUTH_ANGLE"),
                satellite_elevation_deg: number("INCIDENCE_ANGLE").map(|i| 90.0 - i),
                sun_azimuth_deg: number("SUN_AZIMUTH"),
                sun_elevation_deg: number("SUN_ELEVATION"),
            }
        } else {
            Acquisition {
                satellite: text("SATID"),
                datetime: text("FIRSTLINETIME"),
                satellite_azimuth_deg: number("MEANSATAZ"),
                satellite_elevation_deg: number("MEANSATEL"),
                sun_azimuth_deg: number("MEANSUNAZ"),
                sun_elevation_deg: number("MEANSUNEL"),
            }
        }
    }

    /// From the TIFF default-domain items that `dsmtiles sim` writes (`ACQUISITION_DATETIME`,
    /// `SATELLITE_AZIMUTH_DEG`, …), falling back to the baseline `TIFFTAG_DATETIME`.
    pub fn from_tiff_items<'a>(items: impl IntoIterator<Item = (&'a str, &'a str)>) -> Acquisition {
        let mut out = Acquisition::default();
        let mut tiff_datetime = None;
        for (key, value) in items {
            let value = value.trim();
            let number = value.parse::<f64>().ok().filter(|v| v.is_finite());
            match key.trim() {
                "ACQUISITION_DATETIME" if !value.is_empty() => {
                    out.datetime = Some(value.to_string())
                }
                "TIFFTAG_DATETIME" if !value.is_empty() => tiff_datetime = Some(value.to_string()),
                "SATELLITE_AZIMUTH_DEG" => out.satellite_azimuth_deg = number,
                "SATELLITE_ELEVATION_DEG" => out.satellite_elevation_deg = number,
                "SUN_AZIMUTH_DEG" => out.sun_azimuth_deg = number,
                "SUN_ELEVATION_DEG" => out.sun_elevation_deg = number,
                _ => {}
            }
        }
        out.datetime = out.datetime.or(tiff_datetime);
        out
    }

    /// From `key = value;` pairs of a DigitalGlobe `.IMD` file, or of GDAL's `IMD` domain
    /// (keys such as `IMAGE_1.meanSunAz`).
    pub fn from_imd_pairs<'a>(pairs: impl IntoIterator<Item = (&'a str, &'a str)>) -> Acquisition {
        let mut out = Acquisition::default();
        for (key, value) in pairs {
            let key = key
                .rsplit('.')
                .next()
                .unwrap_or(key)
                .trim()
                .to_ascii_lowercase();
            let value = value
                .trim()
                .trim_end_matches(';')
                .trim()
                .trim_matches('"')
                .to_string();
            let number = value.parse::<f64>().ok().filter(|v| v.is_finite());
            match key.as_str() {
                "satid" => out.satellite = out.satellite.or(Some(value)),
                "firstlinetime" => out.datetime = out.datetime.or(Some(value)),
                "meansataz" => out.satellite_azimuth_deg = out.satellite_azimuth_deg.or(number),
                "meansatel" => out.satellite_elevation_deg = out.satellite_elevation_deg.or(number),
                "meansunaz" => out.sun_azimuth_deg = out.sun_azimuth_deg.or(number),
                "meansunel" => out.sun_elevation_deg = out.sun_elevation_deg.or(number),
                _ => {}
            }
        }
        out
    }

    /// From the text of a DigitalGlobe `.IMD` file.
    pub fn from_imd_text(text: &str) -> Acquisition {
        Acquisition::from_imd_pairs(text.lines().filter_map(|l| l.split_once('=')))
    }

    /// From a JSON sidecar with the field names of this struct.
    pub fn from_json_file(path: &Path) -> Result<Acquisition, CameraError> {
        let text = std::fs::read_to_string(path).map_err(|e| CameraError::Io(e).in_file(path))?;
        serde_json::from_str(&text)
            .map_err(|e| CameraError::Invalid(format!("acquisition JSON: {e}")).in_file(path))
    }
}

/// The JSON sidecars looked for beside `image`.
pub fn json_sidecars(image: &Path) -> Vec<PathBuf> {
    let mut out = vec![PathBuf::from(format!(
        "{}.acquisition.json",
        image.display()
    ))];
    if image
        .extension()
        .is_some_and(|e| !e.eq_ignore_ascii_case("json"))
    {
        out.push(image.with_extension("json"));
    }
    out
}

/// Acquisition metadata from the JSON sidecars of `image`, if any.
pub fn read_json_sidecar(image: &Path) -> Result<Acquisition, CameraError> {
    for path in json_sidecars(image) {
        if path.is_file() {
            return Acquisition::from_json_file(&path);
        }
    }
    Ok(Acquisition::default())
}
