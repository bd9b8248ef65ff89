//! Height statistics inside a polygon: `POST /layers/{layer}/statistics` — the elevation
//! summary of an area of interest, and cut/fill volumes against a base height.
//!
//! The cells are the layer's tile pixels at one zoom (by default the finest whose tiles
//! over the area stay within [`crate::area::MAX_TILES`]). A cell is inside when its centre is (even-odd
//! rule, so holes are outside), tested in Web Mercator where tile pixels are squares: the
//! rule of GDAL's cutlines.

use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::Json;
use engine::tiles::grid::lonlat_to_mercator;
use engine::tiles::grid::PixelGrid;
use engine::tiles::{LonLatBounds, TileId, TileSize};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::api::{find_layer, SharedState};
use crate::area::AreaTiles;
use crate::heights::Heights;
use crate::problem::{ApiError, Problem};
use crate::profile::{positions, Position};

/// A polygon as rings of Web Mercator vertices (m), the first outer, the others holes.
pub(crate) type MercatorPolygon = Vec<Vec<(f64, f64)>>;

/// The most vertices of all rings together (each row of cells crosses every edge).
pub const MAX_VERTICES: usize = 10_000;

/// The area: a GeoJSON Polygon or MultiPolygon (WGS 84 degrees; first ring outer, the
/// others holes; rings closed).
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(tag = "type")]
pub enum AreaGeometry {
    Polygon {
        #[schema(min_items = 1)]
        coordinates: Vec<Vec<Position>>,
    },
    MultiPolygon {
        #[schema(min_items = 1)]
        coordinates: Vec<Vec<Vec<Position>>>,
    },
}

/// A request for the statistics of the heights inside an area.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StatisticsRequest {
    pub geometry: AreaGeometry,
    /// Heights above the ellipsoid (default, as the layer holds them) or the EGM96 geoid.
    #[serde(default)]
    pub heights: Heights,
    /// Volumes above and below this height (m): a stockpile's or a pit's base.
    pub base_m: Option<f64>,
    /// Zoom of the tiles whose pixels are the cells; default the finest with at most 64
    /// tiles over the area.
    #[schema(maximum = 30)]
    pub zoom: Option<u8>,
}

/// Statistics of the cells inside the area; the heights' figures are null without data.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct AreaStatistics {
    pub layer: String,
    pub heights: Heights,
    /// Zoom of the tiles used.
    pub zoom: u8,
    /// Ground size of a cell at the area's centre (m).
    pub cell_size_m: f64,
    /// Cells whose centre is inside the area (and inside the layer's bounds).
    pub cells: usize,
    /// Of those, cells with a height.
    pub valid: usize,
    /// Ground area of the cells with a height (m²).
    pub valid_area_m2: f64,
    pub min_m: Option<f32>,
    pub max_m: Option<f32>,
    /// Mean, standard deviation and median of the cells' heights (each cell counts once).
    pub mean_m: Option<f64>,
    pub std_m: Option<f64>,
    pub median_m: Option<f32>,
    pub base_m: Option<f64>,
    /// Σ max(h − base, 0) × cell area over the cells with a height (m³).
    pub volume_above_base_m3: Option<f64>,
    /// Σ max(base − h, 0) × cell area (m³).
    pub volume_below_base_m3: Option<f64>,
}

/// Polygons as rings of Web Mercator vertices, each ring checked and closed.
pub(crate) fn mercator_polygons(geometry: &AreaGeometry) -> Result<Vec<MercatorPolygon>, ApiError> {
    let polygons: Vec<&Vec<Vec<Position>>> = match geometry {
        AreaGeometry::Polygon { coordinates } => vec![coordinates],
        AreaGeometry::MultiPolygon { coordinates } => coordinates.iter().collect(),
    };
    if polygons.is_empty() {
        return Err(ApiError::unprocessable("a MultiPolygon needs a polygon"));
    }
    let vertices: usize = polygons.iter().flat_map(|p| p.iter()).map(Vec::len).sum();
    if vertices > MAX_VERTICES {
        return Err(ApiError::unprocessable(format!(
            "the area has {vertices} vertices, over the limit of {MAX_VERTICES}: simplify it"
        )));
    }
    polygons
        .into_iter()
        .enumerate()
        .map(|(p, rings)| {
            if rings.is_empty() {
                return Err(ApiError::unprocessable(format!("polygon {p} has no ring")));
            }
            rings
                .iter()
                .enumerate()
                .map(|(r, ring)| {
                    let lonlat = positions(ring)?;
                    if lonlat.len() < 4 || lonlat.first() != lonlat.last() {
                        return Err(ApiError::unprocessable(format!(
                            "ring {r} of polygon {p} must be closed (its last position equal \
                             to its first) with at least 4 positions"
                        )));
                    }
                    lonlat
                        .into_iter()
                        .map(|(lon, lat)| {
                            lonlat_to_mercator(lon, lat)
                                .map_err(|e| ApiError::unprocessable(e.to_string()))
                        })
                        .collect()
                })
                .collect()
        })
        .collect()
}

pub(crate) fn lonlat_bounds(polygons: &[MercatorPolygon]) -> Result<LonLatBounds, ApiError> {
    let points = polygons.iter().flatten().flatten();
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for &(x, y) in points {
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let (w, s) = engine::tiles::grid::mercator_to_lonlat(x0, y0);
    let (e, n) = engine::tiles::grid::mercator_to_lonlat(x1, y1);
    LonLatBounds::new(w, s, e, n).map_err(|e| ApiError::unprocessable(e.to_string()))
}

/// The Mercator x intervals of row `y` inside the polygons (even-odd rule per polygon).
fn row_spans(polygons: &[MercatorPolygon], y: f64) -> Vec<(f64, f64)> {
    let mut spans = Vec::new();
    for rings in polygons {
        let mut crossings: Vec<f64> = rings
            .iter()
            .flat_map(|ring| ring.windows(2))
            .filter(|e| (e[0].1 > y) != (e[1].1 > y))
            .map(|e| e[0].0 + (y - e[0].1) / (e[1].1 - e[0].1) * (e[1].0 - e[0].0))
            .collect();
        crossings.sort_by(f64::total_cmp);
        spans.extend(crossings.chunks_exact(2).map(|c| (c[0], c[1])));
    }
    spans
}

/// The columns of a tile's `grid` whose centre x lies in the span [x0, x1).
fn columns_inside((x0, x1): (f64, f64), grid: &PixelGrid) -> std::ops::Range<usize> {
    let px = grid.pixel_size_m;
    let first = ((x0 - grid.origin_x_m) / px - 0.5).ceil().max(0.0) as usize;
    let end = (((x1 - grid.origin_x_m) / px - 0.5).ceil().max(0.0) as usize).min(grid.width);
    first..end.max(first)
}

/// The pixels (row-major indices) of `tile` whose centre is inside the polygons.
pub(crate) fn pixels_inside(polygons: &[MercatorPolygon], tile: TileId) -> Vec<usize> {
    let grid = tile.pixel_grid(TileSize::Standard);
    let mut inside = Vec::new();
    for row in 0..grid.height {
        let y = grid.origin_y_m - (row as f64 + 0.5) * grid.pixel_size_m;
        for span in row_spans(polygons, y) {
            inside.extend(columns_inside(span, &grid).map(|col| row * grid.width + col));
        }
    }
    inside
}

/// Running sums over the cells inside.
#[derive(Default)]
struct Tally {
    cells: usize,
    heights: Vec<f32>,
    area_m2: f64,
    above_m3: f64,
    below_m3: f64,
}

impl Tally {
    fn add_tile(
        &mut self,
        polygons: &[MercatorPolygon],
        tile: TileId,
        heights: Option<&engine::image::Image<f32>>,
        base_m: Option<f64>,
    ) {
        let grid = tile.pixel_grid(TileSize::Standard);
        let px = grid.pixel_size_m;
        for row in 0..grid.height {
            let y = grid.origin_y_m - (row as f64 + 0.5) * px;
            let lat = engine::tiles::grid::mercator_to_lonlat(0.0, y).1;
            let cell_area_m2 = (px * lat.to_radians().cos()).powi(2);
            for span in row_spans(polygons, y) {
                for col in columns_inside(span, &grid) {
                    self.cells += 1;
                    let Some(h) = heights.map(|h| *h.get(col, row)).filter(|h| h.is_finite())
                    else {
                        continue;
                    };
                    self.heights.push(h);
                    self.area_m2 += cell_area_m2;
                    if let Some(base) = base_m {
                        let d = f64::from(h) - base;
                        self.above_m3 += d.max(0.0) * cell_area_m2;
                        self.below_m3 += (-d).max(0.0) * cell_area_m2;
                    }
                }
            }
        }
    }

    fn finish(
        mut self,
        layer: String,
        request: &StatisticsRequest,
        zoom: u8,
        cell_size_m: f64,
    ) -> AreaStatistics {
        let n = self.heights.len();
        let mean =
            (n > 0).then(|| self.heights.iter().map(|&h| f64::from(h)).sum::<f64>() / n as f64);
        let std = mean.map(|m| {
            (self
                .heights
                .iter()
                .map(|&h| (f64::from(h) - m).powi(2))
                .sum::<f64>()
                / n as f64)
                .sqrt()
        });
        let min = self.heights.iter().copied().reduce(f32::min);
        let max = self.heights.iter().copied().reduce(f32::max);
        let median = (n > 0).then(|| *self.heights.select_nth_unstable_by(n / 2, f32::total_cmp).1);
        let with_base = |v: f64| request.base_m.filter(|_| n > 0).map(|_| v);
        AreaStatistics {
            layer,
            heights: request.heights,
            zoom,
            cell_size_m,
            cells: self.cells,
            valid: n,
            valid_area_m2: self.area_m2,
            min_m: min,
            max_m: max,
            mean_m: mean,
            std_m: std,
            median_m: median,
            base_m: request.base_m,
            volume_above_base_m3: with_base(self.above_m3),
            volume_below_base_m3: with_base(self.below_m3),
        }
    }
}

/// Statistics of the heights inside a GeoJSON Polygon or MultiPolygon.
#[utoipa::path(
    post,
    path = "/layers/{layer}/statistics",
    params(("layer" = String, Path, description = "Layer name")),
    request_body = StatisticsRequest,
    responses(
        (status = 200, description = "Statistics of the cells inside the area", body = AreaStatistics),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "The area needs too many tiles", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid geometry, zoom or base", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Compute queue full", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn statistics(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
    body: Result<Json<StatisticsRequest>, JsonRejection>,
) -> Result<Json<AreaStatistics>, ApiError> {
    let Json(request) = body.map_err(|e| ApiError::new(e.status(), e.body_text()))?;
    let index = find_layer(&state, &layer)?;
    if request.base_m.is_some_and(|b| !b.is_finite()) {
        return Err(ApiError::unprocessable("base_m must be a finite number"));
    }
    let polygons = mercator_polygons(&request.geometry)?;
    crate::heights::check_available(request.heights).await?;
    let Some(area) = AreaTiles::over(&state, index, &lonlat_bounds(&polygons)?, request.zoom)?
    else {
        let zoom = request
            .zoom
            .unwrap_or_else(|| crate::api::layer_maxzoom(&state.tiles.layers[index]));
        return Ok(Json(Tally::default().finish(layer, &request, zoom, 0.0)));
    };
    let mut tally = Tally::default();
    area.for_each_heights(&state, index, request.heights, |tile, heights| {
        tally.add_tile(&polygons, tile, heights, request.base_m)
    })
    .await?;
    Ok(Json(tally.finish(
        layer,
        &request,
        area.zoom,
        area.cell_size_m(),
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: f64, y0: f64, side: f64) -> Vec<(f64, f64)> {
        vec![
            (x0, y0),
            (x0 + side, y0),
            (x0 + side, y0 + side),
            (x0, y0 + side),
            (x0, y0),
        ]
    }

    #[test]
    fn a_hole_splits_the_rows_that_cross_it() {
        let polygons = vec![vec![square(0.0, 0.0, 10.0), square(4.0, 4.0, 2.0)]];
        assert_eq!(row_spans(&polygons, 5.0), vec![(0.0, 4.0), (6.0, 10.0)]);
        assert_eq!(row_spans(&polygons, 1.0), vec![(0.0, 10.0)]);
        assert!(row_spans(&polygons, 11.0).is_empty());
    }

    #[test]
    fn areas_with_too_many_vertices_are_refused() {
        let ring: Vec<Position> = (0..=MAX_VERTICES)
            .map(|k| {
                let a = k as f64 / MAX_VERTICES as f64 * std::f64::consts::TAU;
                Position(vec![a.cos() * 0.01, a.sin() * 0.01])
            })
            .collect();
        let e = mercator_polygons(&AreaGeometry::Polygon {
            coordinates: vec![ring],
        })
        .unwrap_err();
        assert!(e.detail.contains("over the limit of 10000"), "{}", e.detail);
    }

    #[test]
    fn open_rings_are_refused_with_their_place() {
        let p = |lon: f64, lat: f64| Position(vec![lon, lat]);
        let geometry = AreaGeometry::Polygon {
            coordinates: vec![vec![p(0.0, 0.0), p(1.0, 0.0), p(1.0, 1.0), p(0.0, 1.0)]],
        };
        let e = mercator_polygons(&geometry).unwrap_err();
        assert!(
            e.detail.contains("ring 0 of polygon 0 must be closed"),
            "{}",
            e.detail
        );
    }
}
