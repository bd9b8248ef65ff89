//! The tiles an area request reads: one zoom for the whole area, the finest whose tiles
//! over it stay within [`MAX_TILES`] unless the client names one.

use engine::image::Image;
use engine::tiles::grid::tile_range;
use engine::tiles::{LonLatBounds, TileId, TileSize};

use crate::api::{AppState, SharedState};
use crate::compute::Priority;
use crate::heights::Heights;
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

/// What an area request reads: the part of the area inside the layer, one zoom, and the
/// tiles of that zoom over it.
pub struct AreaTiles {
    pub bounds: LonLatBounds,
    pub zoom: u8,
    pub tiles: Vec<TileId>,
}

impl AreaTiles {
    /// The tiles of layer `index` over `area`, at `asked_zoom` or the finest that fits;
    /// `None` where the area and the layer do not meet.
    pub fn over(
        state: &AppState,
        index: usize,
        area: &LonLatBounds,
        asked_zoom: Option<u8>,
    ) -> Result<Option<Self>, ApiError> {
        let layer = &state.tiles.layers[index];
        // Only the tiles where the area and the layer meet hold data.
        let Some(bounds) = area.intersection(&layer.source.metadata().bounds) else {
            return Ok(None);
        };
        let (min_zoom, max_zoom) = (
            layer.source.min_served_zoom(),
            crate::api::layer_maxzoom(layer),
        );
        let zoom = choose_zoom(&bounds, asked_zoom, min_zoom, max_zoom)?;
        let tiles = tiles_over(&bounds, zoom)?;
        Ok(Some(Self {
            bounds,
            zoom,
            tiles,
        }))
    }

    /// Ground size of a tile pixel at the middle latitude of the area (m).
    pub fn cell_size_m(&self) -> f64 {
        let centre_lat = (self.bounds.south_deg + self.bounds.north_deg) / 2.0;
        engine::tiles::grid::resolution_m(self.zoom, TileSize::Standard.px())
            * centre_lat.to_radians().cos()
    }

    /// Calls `each` with every tile's heights above `heights`' reference (`None`: no
    /// data), in no particular order, a few tiles at a time.
    pub async fn for_each_heights(
        &self,
        state: &SharedState,
        index: usize,
        heights: Heights,
        mut each: impl FnMut(TileId, Option<&Image<f32>>),
    ) -> Result<(), ApiError> {
        let reference = heights.into();
        crate::tile_cache::for_each_tile_data(
            &state.tiles,
            index,
            self.tiles.clone(),
            Priority::Interactive,
            |tile, data| {
                let converted = match data {
                    Some(d) => {
                        crate::tile_cache::in_reference(d, tile, TileSize::Standard, reference)?
                    }
                    None => None,
                };
                each(
                    tile,
                    converted.as_ref().or(data.as_ref()).map(|d| &d.heights),
                );
                Ok::<_, ApiError>(())
            },
        )
        .await
    }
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
