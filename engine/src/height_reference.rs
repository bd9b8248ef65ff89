//! Where heights are measured from: the WGS 84 ellipsoid (the RPCs' datum) or the EGM96
//! geoid, with the names rasters and tiles carry for each. The conversion itself needs
//! PROJ's grid: [`crate::gis::geoid`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::rasterize::{HEIGHT_DESCRIPTION, VERTICAL_REFERENCE};

/// EPSG code of "EGM96 height", the vertical CRS of heights above the EGM96 geoid.
pub const EGM96_HEIGHT_EPSG: u32 = 5773;

/// Where a DSM's heights are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeightReference {
    /// The WGS 84 ellipsoid, as the RPCs give heights.
    #[default]
    Ellipsoid,
    /// The EGM96 geoid (orthometric heights, ≈ mean sea level).
    Egm96,
}

impl HeightReference {
    pub const NAMES: [&'static str; 2] = ["ellipsoid", "egm96"];

    /// The band description of heights measured from here.
    pub fn description(self) -> &'static str {
        match self {
            Self::Ellipsoid => HEIGHT_DESCRIPTION,
            Self::Egm96 => "height above the EGM96 geoid",
        }
    }

    /// The `VERTICAL_REFERENCE` metadata item.
    pub fn vertical_reference(self) -> &'static str {
        match self {
            Self::Ellipsoid => VERTICAL_REFERENCE,
            Self::Egm96 => "EGM96 geoid",
        }
    }

    /// The vertical CRS to compound with the grid's CRS; none for ellipsoidal heights,
    /// which belong to the 3-D geographic CRS rather than to a vertical one.
    pub fn vertical_crs_epsg(self) -> Option<u32> {
        match self {
            Self::Ellipsoid => None,
            Self::Egm96 => Some(EGM96_HEIGHT_EPSG),
        }
    }
}

impl fmt::Display for HeightReference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Ellipsoid => "ellipsoid",
            Self::Egm96 => "egm96",
        })
    }
}

impl FromStr for HeightReference {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "ellipsoid" => Ok(Self::Ellipsoid),
            "egm96" => Ok(Self::Egm96),
            _ => Err(format!(
                "unknown height reference '{s}': expected {}",
                Self::NAMES.join(" or ")
            )),
        }
    }
}
