//! The tiles an area request reads: one zoom for the whole area, the finest whose tiles
//! over it stay within [`MAX_TILES`] unless the client names one.

use engine::tiles::grid::tile_range;
use engine::tiles::{LonLatBounds, TileId};

use crate::problem::ApiError;

/// The most tiles one area request may read.
pub const MAX_TILES: usize = 64;

/// The tiles' zoom: the one asked for, or the finest whose tiles over `bounds` fit.
pub fn choose_zoom(
    bounds: &LonLatBounds,
    asked: Option<u8>,
    min_zoom: u8,
    max_zoom: u8,
) -> Result<u8, ApiError> {
    let count = |z: u8| -> Result<usize, ApiError> {
        let (xs, ys) = tile_range(bounds, z).map_err(|e| ApiError::unprocessable(e.to_string()))?;
        Ok(xs.count() * ys.count())
    };
    if let Some(z) = asked {
        if !(min_zoom..=max_zoom).contains(&z) {
            return Err(ApiError::unprocessable(format!(
                "zoom {z} is outside the layer's zooms {min_zoom}–{max_zoom}"
            )));
        }
        let n = count(z)?;
        if n > MAX_TILES {
            return Err(ApiError::too_large(format!(
                "the area spans {n} tiles at zoom {z}, over the limit of {MAX_TILES}: ask for a \
                 lower zoom or a smaller area"
            )));
        }
        return Ok(z);
    }
    for z in (min_zoom..=max_zoom).rev() {
        if count(z)? <= MAX_TILES {
            return Ok(z);
        }
    }
    Err(ApiError::too_large(format!(
        "the area spans more than {MAX_TILES} tiles even at the layer's lowest zoom {min_zoom}: \
         split it, or compute a DSM of it with POST /jobs"
    )))
}

/// The tiles of `zoom` over `bounds`.
pub fn tiles_over(bounds: &LonLatBounds, zoom: u8) -> Result<Vec<TileId>, ApiError> {
    let (xs, ys) = tile_range(bounds, zoom).map_err(|e| ApiError::unprocessable(e.to_string()))?;
    ys.flat_map(|y| xs.clone().map(move |x| (x, y)))
        .map(|(x, y)| {
            TileId::new(zoom.into(), x, y).map_err(|e| ApiError::unprocessable(e.to_string()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_zoom_is_the_finest_whose_tiles_fit_and_too_many_are_refused() {
        // About 1 km square at 21° S: 64 tiles of 153 m at zoom 18, 256 of 76 m at zoom 19.
        let b = LonLatBounds::new(55.45, -20.905, 55.4596, -20.896).unwrap();
        assert_eq!(choose_zoom(&b, None, 13, 19).unwrap(), 18);
        let e = choose_zoom(&b, Some(19), 13, 19).unwrap_err();
        assert_eq!(e.status, axum::http::StatusCode::PAYLOAD_TOO_LARGE);
        assert!(e.detail.contains("over the limit of 64"), "{}", e.detail);
        let e = choose_zoom(&b, None, 19, 19).unwrap_err();
        assert!(e.detail.contains("POST /jobs"), "{}", e.detail);
    }
}
