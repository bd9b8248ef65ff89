//! The height reference a request asks for: the layer's ellipsoidal heights as they are, or
//! heights above the EGM96 geoid (`H = h − N`, N from PROJ's grid).

use engine::gis::{Geoid, HeightReference};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::problem::ApiError;

/// Where heights are measured from.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, ToSchema, PartialEq, Eq, Hash)]
#[serde(rename_all = "lowercase")]
pub enum Heights {
    /// The WGS 84 ellipsoid, as the layers' heights are.
    #[default]
    Ellipsoid,
    /// The EGM96 geoid (≈ mean sea level).
    Egm96,
}

impl From<Heights> for HeightReference {
    fn from(heights: Heights) -> Self {
        match heights {
            Heights::Ellipsoid => Self::Ellipsoid,
            Heights::Egm96 => Self::Egm96,
        }
    }
}

fn geoid_unavailable(e: impl std::fmt::Display) -> ApiError {
    ApiError::unprocessable(format!("this server cannot give EGM96 heights: {e}"))
}

/// Checks that the server can give `heights` (the EGM96 grid is installed).
pub async fn check_available(heights: Heights) -> Result<(), ApiError> {
    if heights == Heights::Ellipsoid {
        return Ok(());
    }
    tokio::task::spawn_blocking(|| Geoid::with_egm96(|_| ()))
        .await
        .map_err(|e| ApiError::internal(e.to_string()))?
        .map_err(geoid_unavailable)
}

/// Turns ellipsoidal heights at lon/lat positions into `heights`, in place (None stays).
pub async fn convert(
    heights: Heights,
    positions: Vec<(f64, f64)>,
    values: &mut [Option<f32>],
) -> Result<(), ApiError> {
    if heights == Heights::Ellipsoid || values.iter().all(Option::is_none) {
        return Ok(());
    }
    let undulations = tokio::task::spawn_blocking(move || {
        let (lon, lat): (Vec<f64>, Vec<f64>) = positions.into_iter().unzip();
        Geoid::with_egm96(|geoid| geoid.undulation_m(&lon, &lat))?
    })
    .await
    .map_err(|e| ApiError::internal(e.to_string()))?
    .map_err(geoid_unavailable)?;
    for (value, n) in values.iter_mut().zip(undulations) {
        if let Some(v) = value {
            *v -= n as f32;
        }
    }
    Ok(())
}
