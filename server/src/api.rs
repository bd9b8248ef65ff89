//! HTTP API: routes, handlers and the OpenAPI document generated from them.

use axum::{routing::get, Json, Router};
use serde::Serialize;
use utoipa::{OpenApi, ToSchema};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "dsmtiles",
        description = "Digital Surface Models from satellite stereo, computed lazily per tile."
    ),
    paths(health)
)]
pub struct ApiDoc;

#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// Always "ok" when the service answers.
    pub status: String,
    /// dsmtiles version.
    pub version: String,
    /// Native libraries in use.
    pub libtorch: Option<String>,
    pub gdal: Option<String>,
    pub proj: Option<String>,
}

/// Liveness and the versions of the native libraries the service runs with.
#[utoipa::path(get, path = "/health", responses((status = 200, description = "Service is up", body = Health)))]
pub async fn health() -> Json<Health> {
    let native = engine::versions::native_versions();
    Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        libtorch: native.libtorch,
        gdal: native.gdal,
        proj: native.proj,
    })
}

async fn openapi_json() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

pub fn router() -> Router {
    Router::new()
        .route("/health", get(health))
        .route("/openapi.json", get(openapi_json))
}

/// The OpenAPI document as YAML, exactly as committed at `openapi/openapi.yaml`.
pub fn openapi_yaml() -> Result<String, serde_json::Error> {
    ApiDoc::openapi()
        .to_yaml()
        .map_err(serde::de::Error::custom)
}
