//! Heights along a line or at many points in one request: `POST /layers/{layer}/profile`.
//!
//! A LineString is sampled every `step_m` along each segment (its vertices included), a
//! MultiPoint at each point. Samples are answered from the tiles a point query would use,
//! each tile fetched once through the tile cache, a few at a time.

use std::collections::HashMap;

use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use engine::tiles::TileId;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::api::{find_layer, tile_error, SharedState};
use crate::compute::Priority;
use crate::heights::Heights;
use crate::problem::{ApiError, Problem};
use crate::source::{sample_tile, PointSample, SourceError};

/// The most samples one request may ask for.
pub const MAX_SAMPLES: usize = 10_000;
/// The most distinct tiles one request may need.
pub const MAX_TILES: usize = 256;
/// The finest sample spacing along a line (m).
const MIN_STEP_M: f64 = 0.01;

/// A GeoJSON position: `[longitude, latitude]` in degrees (WGS 84); an altitude, if given,
/// is ignored.
#[derive(Debug, Clone, Deserialize)]
#[serde(transparent)]
pub struct Position(pub Vec<f64>);

impl utoipa::PartialSchema for Position {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, Type};
        let number = |description: &str, limit: f64| {
            ObjectBuilder::new()
                .schema_type(Type::Number)
                .description(Some(description))
                .minimum(Some(-limit))
                .maximum(Some(limit))
                .build()
        };
        ArrayBuilder::new()
            .description(Some(
                "[longitude, latitude] in degrees (WGS 84); an altitude is ignored",
            ))
            .prefix_items([
                number("longitude (degrees)", 180.0),
                number(
                    "latitude (degrees), within Web Mercator's limit",
                    engine::tiles::grid::MAX_LATITUDE_DEG,
                ),
            ])
            .items(ObjectBuilder::new().schema_type(Type::Number).build())
            .min_items(Some(2))
            .max_items(Some(3))
            .into()
    }
}

impl ToSchema for Position {}

/// Where to sample.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(tag = "type")]
pub enum ProfileGeometry {
    /// Sampled every `step_m` along each segment, vertices included.
    LineString {
        #[schema(min_items = 2)]
        coordinates: Vec<Position>,
    },
    /// Sampled at each point.
    MultiPoint {
        #[schema(min_items = 1, max_items = 10000)]
        coordinates: Vec<Position>,
    },
}

/// A request for heights along a line or at points.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ProfileRequest {
    pub geometry: ProfileGeometry,
    /// Spacing of the samples along a LineString (m, at least 0.01); default the layer's
    /// native ground sample distance. Checked, but not used, for a MultiPoint.
    #[schema(minimum = 0.01)]
    pub step_m: Option<f64>,
    /// Heights above the ellipsoid (default, as the layer holds them) or the EGM96 geoid.
    #[serde(default)]
    pub heights: Heights,
    #[serde(default)]
    pub format: ProfileFormat,
}

/// How the samples come back.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ProfileFormat {
    /// A [`Profile`] object (application/json).
    #[default]
    Json,
    /// A GeoJSON FeatureCollection of Point features, the height as each point's third
    /// coordinate (absent where there is no data) and in its properties
    /// (application/geo+json): GIS software opens it as a layer.
    Geojson,
    /// One line per sample: `distance_m,lon,lat,height_m,confidence`, empty where there is
    /// no data (text/csv).
    Csv,
}

/// One sample.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ProfileSample {
    pub lon: f64,
    pub lat: f64,
    /// Distance along the line from its first vertex (m); absent for a MultiPoint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
    /// Height as the layer's point queries give it (m, bilinear); null where there is no data.
    pub height_m: Option<f32>,
    /// Confidence in [0, 1]; null where there is no data.
    pub confidence: Option<f32>,
}

/// Heights along a line or at points.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Profile {
    pub layer: String,
    /// What the samples' heights are measured from.
    pub heights: Heights,
    /// Length of the line (m); absent for a MultiPoint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub length_m: Option<f64>,
    /// Samples with a height.
    pub valid: usize,
    pub samples: Vec<ProfileSample>,
}

/// Positions as (lon, lat), each checked: two or three finite numbers within Web Mercator.
pub(crate) fn positions(coordinates: &[Position]) -> Result<Vec<(f64, f64)>, ApiError> {
    coordinates
        .iter()
        .enumerate()
        .map(|(i, Position(p))| {
            let ok = matches!(p.len(), 2 | 3)
                && engine::tiles::grid::lonlat_to_mercator(p[0], p[1]).is_ok();
            if ok {
                Ok((p[0], p[1]))
            } else {
                Err(ApiError::unprocessable(format!(
                    "position {i} ({p:?}) is not [lon, lat] within ±180°, ±85.05°"
                )))
            }
        })
        .collect()
}

/// Ground distance (m) between two nearby lon/lat positions (local ellipsoidal scale).
fn distance_m(a: (f64, f64), b: (f64, f64)) -> f64 {
    let (per_lon, per_lat) = engine::geodesy::metres_per_degree((a.1 + b.1) / 2.0);
    ((b.0 - a.0) * per_lon).hypot((b.1 - a.1) * per_lat)
}

/// Intervals of at most `step_m` a segment of `length_m` is cut into (a length a rounding
/// error over a multiple of the step gets no extra sample).
fn steps(length_m: f64, step_m: f64) -> usize {
    (length_m / step_m * (1.0 - 1e-9)).ceil().max(1.0) as usize
}

/// Samples every `step_m` along a polyline, every vertex included: (lon, lat, distance).
fn sample_line(vertices: &[(f64, f64)], step_m: f64) -> Result<Vec<(f64, f64, f64)>, ApiError> {
    let lengths: Vec<f64> = vertices
        .windows(2)
        .map(|w| distance_m(w[0], w[1]))
        .collect();
    let count: f64 = lengths
        .iter()
        .map(|&l| steps(l, step_m) as f64)
        .sum::<f64>()
        + 1.0;
    if count > MAX_SAMPLES as f64 {
        return Err(ApiError::too_large(format!(
            "the line ({:.0} m) at step_m {step_m} needs {count:.0} samples, over the limit \
             of {MAX_SAMPLES}: give a larger step_m",
            lengths.iter().sum::<f64>()
        )));
    }
    let mut samples = Vec::with_capacity(count as usize);
    let mut along_m = 0.0;
    for (w, &length) in vertices.windows(2).zip(&lengths) {
        let n = steps(length, step_m);
        for k in 0..n {
            let t = k as f64 / n as f64;
            let p = (
                w[0].0 + t * (w[1].0 - w[0].0),
                w[0].1 + t * (w[1].1 - w[0].1),
            );
            samples.push((p.0, p.1, along_m + t * length));
        }
        along_m += length;
    }
    let last = vertices[vertices.len() - 1];
    samples.push((last.0, last.1, along_m));
    Ok(samples)
}

/// Heights along a GeoJSON LineString or at the points of a MultiPoint.
#[utoipa::path(
    post,
    path = "/layers/{layer}/profile",
    params(("layer" = String, Path, description = "Layer name")),
    request_body = ProfileRequest,
    responses(
        (status = 200, description = "Samples, in order", content(
            (Profile = "application/json"),
            (serde_json::Value = "application/geo+json"),
            (String = "text/csv")
        )),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown layer", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Too many samples or tiles", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid geometry or step", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Compute queue full", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn profile(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
    body: Result<Json<ProfileRequest>, JsonRejection>,
) -> Result<Response, ApiError> {
    let Json(request) = body.map_err(|e| ApiError::new(e.status(), e.body_text()))?;
    let index = find_layer(&state, &layer)?;
    let native_gsd_m = state.tiles.layers[index].source.metadata().native_gsd_m;
    let step_m = request.step_m.unwrap_or(native_gsd_m);
    if !(step_m.is_finite() && step_m >= MIN_STEP_M) {
        return Err(ApiError::unprocessable(format!(
            "step_m {step_m} must be at least {MIN_STEP_M} m"
        )));
    }
    let (points, length_m) = match &request.geometry {
        ProfileGeometry::LineString { coordinates } => {
            let vertices = positions(coordinates)?;
            if vertices.len() < 2 {
                return Err(ApiError::unprocessable(
                    "a LineString needs at least two positions",
                ));
            }
            let samples = sample_line(&vertices, step_m)?;
            let length = samples.last().map(|s| s.2);
            (
                samples
                    .into_iter()
                    .map(|(x, y, d)| (x, y, Some(d)))
                    .collect(),
                length,
            )
        }
        ProfileGeometry::MultiPoint { coordinates } => {
            if !(1..=MAX_SAMPLES).contains(&coordinates.len()) {
                return Err(ApiError::unprocessable(format!(
                    "a MultiPoint needs 1 to {MAX_SAMPLES} positions, not {}",
                    coordinates.len()
                )));
            }
            let points = positions(coordinates)?;
            (
                points
                    .into_iter()
                    .map(|(x, y)| (x, y, None))
                    .collect::<Vec<_>>(),
                None,
            )
        }
    };
    let positions: Vec<(f64, f64)> = points.iter().map(|&(lon, lat, _)| (lon, lat)).collect();
    let samples = sample_points(&state, index, &positions, ApiError::unprocessable).await?;
    let mut heights: Vec<Option<f32>> = samples.iter().map(|s| s.map(|s| s.height_m)).collect();
    crate::heights::convert(request.heights, positions, &mut heights).await?;
    let samples: Vec<ProfileSample> = points
        .iter()
        .zip(samples.iter().zip(heights))
        .map(
            |(&(lon, lat, distance_m), (sample, height_m))| ProfileSample {
                lon,
                lat,
                distance_m,
                height_m,
                confidence: sample.map(|s| s.confidence),
            },
        )
        .collect();
    let profile = Profile {
        layer,
        heights: request.heights,
        length_m,
        valid: samples.iter().filter(|s| s.height_m.is_some()).count(),
        samples,
    };
    Ok(match request.format {
        ProfileFormat::Json => Json(profile).into_response(),
        ProfileFormat::Geojson => (
            [(header::CONTENT_TYPE, "application/geo+json")],
            Json(geojson(&profile)),
        )
            .into_response(),
        ProfileFormat::Csv => ([(header::CONTENT_TYPE, "text/csv")], csv(&profile)).into_response(),
    })
}

/// The samples as a GeoJSON FeatureCollection of 3-D points.
fn geojson(profile: &Profile) -> serde_json::Value {
    let features: Vec<serde_json::Value> = profile
        .samples
        .iter()
        .map(|s| {
            let mut position = vec![s.lon, s.lat];
            position.extend(s.height_m.map(f64::from));
            serde_json::json!({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": position},
                "properties": {
                    "distance_m": s.distance_m,
                    "height_m": s.height_m,
                    "confidence": s.confidence,
                    "heights": profile.heights,
                }
            })
        })
        .collect();
    serde_json::json!({"type": "FeatureCollection", "name": profile.layer, "features": features})
}

/// The samples as CSV with a header line.
fn csv(profile: &Profile) -> String {
    let field = |v: Option<String>| v.unwrap_or_default();
    let mut out = String::from("distance_m,lon,lat,height_m,confidence\n");
    for s in &profile.samples {
        out.push_str(&format!(
            "{},{},{},{},{}\n",
            field(s.distance_m.map(|d| format!("{d:.3}"))),
            s.lon,
            s.lat,
            field(s.height_m.map(|h| h.to_string())),
            field(s.confidence.map(|c| c.to_string())),
        ));
    }
    out
}

/// The (ellipsoidal) height at each lon/lat point, answered from the tile a point query
/// uses, or by sources that sample themselves (a DSM raster) in one compute task. Problems
/// with a position become `input_error` (400 for a query string, 422 for a JSON body).
pub(crate) async fn sample_points(
    state: &SharedState,
    index: usize,
    points: &[(f64, f64)],
    input_error: fn(String) -> ApiError,
) -> Result<Vec<Option<PointSample>>, ApiError> {
    let source_error = |e: SourceError| match e {
        SourceError::Input(m) => input_error(m),
        e @ SourceError::Compute { .. } => ApiError::internal(e.to_string()),
    };
    let source = state.tiles.layers[index].source.clone();
    let mut by_tile: HashMap<TileId, Vec<usize>> = HashMap::new();
    let mut untiled = Vec::new();
    for (i, &(lon, lat)) in points.iter().enumerate() {
        match source.point_tile(lon, lat).map_err(source_error)? {
            Some(tile) => by_tile.entry(tile).or_default().push(i),
            None => untiled.push(i),
        }
    }
    if by_tile.len() > MAX_TILES {
        return Err(ApiError::too_large(format!(
            "the samples lie in {} tiles, over the limit of {MAX_TILES}: sample a shorter \
             line or fewer points",
            by_tile.len()
        )));
    }
    let mut out = vec![None; points.len()];
    // Sources that sample themselves (a DSM raster), all in one compute task.
    if !untiled.is_empty() {
        let where_: Vec<(f64, f64)> = untiled
            .iter()
            .map(|&i| (points[i].0, points[i].1))
            .collect();
        let sampled = state
            .tiles
            .pool
            .run(Priority::Interactive, move |_| {
                where_
                    .iter()
                    .map(|&(lon, lat)| source.point(lon, lat))
                    .collect::<Result<Vec<_>, _>>()
            })
            .await
            .map_err(|e| tile_error(e.into()))?
            .map_err(source_error)?;
        for (i, s) in untiled.into_iter().zip(sampled) {
            out[i] = s;
        }
    }
    let tiles: Vec<TileId> = by_tile.keys().copied().collect();
    crate::tile_cache::for_each_tile_data(
        &state.tiles,
        index,
        tiles,
        Priority::Interactive,
        |tile, data| {
            let Some(data) = data else { return Ok(()) };
            for &i in &by_tile[&tile] {
                out[i] = sample_tile(data, tile, points[i].0, points[i].1).map_err(source_error)?;
            }
            Ok::<_, ApiError>(())
        },
    )
    .await?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_samples_keep_the_vertices_and_the_step() {
        let (per_lon, _) = engine::geodesy::metres_per_degree(-20.9);
        // 100 m east, then 50 m north.
        let a = (55.45, -20.9);
        let b = (55.45 + 100.0 / per_lon, -20.9);
        let c = (
            b.0,
            -20.9 + 50.0 / engine::geodesy::metres_per_degree(-20.9).1,
        );
        let samples = sample_line(&[a, b, c], 10.0).unwrap();
        assert_eq!(samples.len(), 10 + 5 + 1);
        assert_eq!((samples[0].0, samples[0].1), a);
        assert_eq!((samples[10].0, samples[10].1), b);
        assert_eq!((samples[15].0, samples[15].1), c);
        assert!((samples[3].2 - 30.0).abs() < 1e-6);
        assert!((samples[15].2 - 150.0).abs() < 0.01, "{}", samples[15].2);
    }

    #[test]
    fn too_many_samples_are_refused_before_any_are_made() {
        let err = sample_line(&[(0.0, 0.0), (1.0, 0.0)], 0.01).unwrap_err();
        assert_eq!(err.status, axum::http::StatusCode::PAYLOAD_TOO_LARGE);
    }
}
