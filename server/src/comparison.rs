//! `POST /layers/{layer}/compare`: how far a layer's heights are from another layer's (a
//! LiDAR DSM, a survey, the truth of a synthetic scene) inside an area, as `dsmtiles
//! compare` reports it: bias, NMAD, RMSE, percentiles of |Δh|, shares within tolerances.
//!
//! The cells are the tile pixels of one zoom (by default the finest both layers serve
//! whose tiles over the area stay within [`crate::area::MAX_TILES`]) whose centre is inside
//! the area and inside both layers; both layers' heights are above the ellipsoid there.

use std::collections::HashMap;

use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::Json;
use engine::compare::{check_tolerances, compare, Comparison};
use engine::tiles::grid::lonlat_to_mercator;
use engine::tiles::{LonLatBounds, TileId, TileSize};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::api::{find_layer, layer_maxzoom, SharedState};
use crate::area::AreaTiles;
use crate::heights::Heights;
use crate::problem::{ApiError, Problem};
use crate::statistics::{
    lonlat_bounds, mercator_polygons, pixels_inside, AreaGeometry, MercatorPolygon,
};

/// At most this many tolerances in one request.
const MAX_TOLERANCES: usize = 16;

/// A request to compare a layer with a reference layer inside an area.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CompareRequest {
    /// The layer whose heights are the reference (e.g. a LiDAR DSM's).
    pub reference: String,
    pub geometry: AreaGeometry,
    /// Tolerances (m) for the shares of cells within them; default 0.5, 1 and 2 m.
    #[schema(min_items = 1, max_items = 16)]
    pub within_m: Option<Vec<f64>>,
    /// Zoom of the tiles whose pixels are the cells; default the finest both layers serve
    /// with at most 64 tiles over the area.
    #[schema(maximum = 30)]
    pub zoom: Option<u8>,
}

/// The layer's heights against the reference's over the cells inside the area.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct LayerComparison {
    pub layer: String,
    pub reference: String,
    /// Zoom of the tiles used.
    pub zoom: u8,
    /// Ground size of a cell at the area's centre (m).
    pub cell_size_m: f64,
    /// Cells whose centre is inside the area and inside both layers.
    pub cells: usize,
    /// Differences layer − reference over those cells.
    pub comparison: Comparison,
}

/// Compares a layer's heights with a reference layer's inside a GeoJSON Polygon or
/// MultiPolygon.
#[utoipa::path(
    post,
    path = "/layers/{layer}/compare",
    params(("layer" = String, Path, description = "Layer name")),
    request_body = CompareRequest,
    responses(
        (status = 200, description = "The differences' figures", body = LayerComparison),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer or reference", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "The area needs too many tiles", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid geometry, zoom or tolerances", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Compute queue full", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn compare_layers(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
    body: Result<Json<CompareRequest>, JsonRejection>,
) -> Result<Json<LayerComparison>, ApiError> {
    let Json(request) = body.map_err(|e| ApiError::new(e.status(), e.body_text()))?;
    let index = find_layer(&state, &layer)?;
    let reference = find_layer(&state, &request.reference)?;
    let within_m = tolerances(request.within_m.as_deref())?;
    let polygons = mercator_polygons(&request.geometry)?;
    let layers = &state.tiles.layers;
    let coarser = if layer_maxzoom(&layers[reference]) < layer_maxzoom(&layers[index]) {
        reference
    } else {
        index
    };
    let no_cells = |layer: String, reference: String| {
        let zoom = request
            .zoom
            .unwrap_or_else(|| layer_maxzoom(&layers[coarser]));
        Json(LayerComparison {
            layer,
            reference,
            zoom,
            cell_size_m: 0.0,
            cells: 0,
            comparison: compare(&[], &[], |_| true, &within_m),
        })
    };
    // Where both layers are, at a zoom both serve.
    let shared = layers[index]
        .source
        .metadata()
        .bounds
        .intersection(&layers[reference].source.metadata().bounds);
    let Some(shared) = shared else {
        return Ok(no_cells(layer, request.reference));
    };
    let area = match lonlat_bounds(&polygons)?.intersection(&shared) {
        Some(bounds) => AreaTiles::over(&state, coarser, &bounds, request.zoom)?,
        None => None,
    };
    let Some(area) = area else {
        return Ok(no_cells(layer, request.reference));
    };
    let pixels = pixels_inside_both(&area, &polygons, &shared)?;
    let ours = heights_at(&state, &area, index, &pixels).await?;
    let theirs = heights_at(&state, &area, reference, &pixels).await?;
    let (mut dsm, mut truth) = (Vec::new(), Vec::new());
    for tile in &area.tiles {
        if let (Some(a), Some(b)) = (ours.get(tile), theirs.get(tile)) {
            dsm.extend_from_slice(a);
            truth.extend_from_slice(b);
        }
    }
    Ok(Json(LayerComparison {
        layer,
        reference: request.reference,
        zoom: area.zoom,
        cell_size_m: area.cell_size_m(),
        cells: truth.len(),
        comparison: compare(&dsm, &truth, |_| true, &within_m),
    }))
}

fn tolerances(asked: Option<&[f64]>) -> Result<Vec<f64>, ApiError> {
    let Some(asked) = asked else {
        return Ok(vec![0.5, 1.0, 2.0]);
    };
    if asked.is_empty() || asked.len() > MAX_TOLERANCES {
        return Err(ApiError::unprocessable(format!(
            "within_m needs 1 to {MAX_TOLERANCES} tolerances, not {}",
            asked.len()
        )));
    }
    check_tolerances(asked).map_err(|e| ApiError::unprocessable(format!("within_m: {e}")))?;
    Ok(asked.to_vec())
}

/// Per tile of the area, the pixels (row-major indices) whose centre is inside the polygons
/// and inside `bounds` (both layers' shared bounds).
fn pixels_inside_both(
    area: &AreaTiles,
    polygons: &[MercatorPolygon],
    bounds: &LonLatBounds,
) -> Result<HashMap<TileId, Vec<usize>>, ApiError> {
    let corner =
        |lon, lat| lonlat_to_mercator(lon, lat).map_err(|e| ApiError::unprocessable(e.to_string()));
    // A lon/lat box is a box in Web Mercator too.
    let (x0, y0) = corner(bounds.west_deg, bounds.south_deg)?;
    let (x1, y1) = corner(bounds.east_deg, bounds.north_deg)?;
    Ok(area
        .tiles
        .iter()
        .map(|&tile| {
            let grid = tile.pixel_grid(TileSize::Standard);
            let inside = pixels_inside(polygons, tile)
                .into_iter()
                .filter(|&i| {
                    let (x, y) = grid.pixel_centre(i % grid.width, i / grid.width);
                    (x0..=x1).contains(&x) && (y0..=y1).contains(&y)
                })
                .collect();
            (tile, inside)
        })
        .collect())
}

/// `layer`'s heights (NaN: none) at each tile's `pixels`, in their order.
async fn heights_at(
    state: &SharedState,
    area: &AreaTiles,
    layer: usize,
    pixels: &HashMap<TileId, Vec<usize>>,
) -> Result<HashMap<TileId, Vec<f32>>, ApiError> {
    let mut cells = HashMap::new();
    area.for_each_heights(state, layer, Heights::Ellipsoid, |tile, heights| {
        let inside = pixels.get(&tile).map_or(&[][..], Vec::as_slice);
        let values = match heights {
            Some(h) => inside.iter().map(|&i| h.data[i]).collect(),
            None => vec![f32::NAN; inside.len()],
        };
        cells.insert(tile, values);
    })
    .await?;
    Ok(cells)
}
