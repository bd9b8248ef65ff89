//! Pages for people: an index of the served layers at `/` and a map viewer per layer
//! (`/layers/{layer}/viewer`), self-contained (no external scripts, fonts or tiles).

use axum::extract::{Path, State};
use axum::http::{header, HeaderName, HeaderValue};
use axum::response::{IntoResponse, Response};

use crate::api::{find_layer, SharedState};
use crate::problem::{ApiError, Problem};

const VIEWER_HTML: &str = include_str!("../assets/viewer.html");
const VIEWER_JS: &str = include_str!("../assets/viewer.js");
const VIEWER_CSS: &str = include_str!("../assets/viewer.css");

/// Everything a page loads comes from this server; tiles are decoded in the page.
const CONTENT_SECURITY_POLICY: &str =
    "default-src 'self'; img-src 'self' data:; object-src 'none'; base-uri 'none'";

fn escape_html(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

fn page(html: String) -> Response {
    let headers: [(HeaderName, HeaderValue); 3] = [
        (
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/html; charset=utf-8"),
        ),
        (
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CONTENT_SECURITY_POLICY),
        ),
        (
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ),
    ];
    (headers, html).into_response()
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        body,
    )
        .into_response()
}

/// An HTML index of the served layers: each with its viewer, TileJSON and GDAL WMS links.
#[utoipa::path(
    get,
    path = "/",
    responses((status = 200, description = "HTML index of the layers", body = String, content_type = "text/html"))
)]
pub async fn index(State(state): State<SharedState>) -> Response {
    let rows: String = state
        .tiles
        .layers
        .iter()
        .map(|layer| {
            let meta = layer.source.metadata();
            let b = meta.bounds;
            let name = escape_html(&layer.name);
            format!(
                "<tr><td><a href=\"layers/{name}/viewer\">{name}</a></td><td>{}</td>\
                 <td>{:.5}, {:.5} – {:.5}, {:.5}</td><td>{:.2} m</td>\
                 <td><a href=\"layers/{name}/tilejson.json\">TileJSON</a> · \
                 <a href=\"layers/{name}/gdal_wms.xml\">GDAL WMS</a> · \
                 <a href=\"layers/{name}/tilejson.json?format=contours\">contour tiles</a> · \
                 <a href=\"layers/{name}/tilejson.json?format=slope\">slope tiles</a></td></tr>\n",
                escape_html(&meta.description),
                b.west_deg,
                b.south_deg,
                b.east_deg,
                b.north_deg,
                meta.native_gsd_m,
            )
        })
        .collect();
    let empty = if rows.is_empty() {
        "<tr><td colspan=\"5\">No layers: start the server with <code>--layer NAME=DSM.tif</code> \
         or <code>--config FILE</code>.</td></tr>"
    } else {
        ""
    };
    page(format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>dsmtiles</title><link rel=\"stylesheet\" href=\"assets/viewer.css\"></head>\
         <body class=\"index\"><header><strong>dsmtiles {}</strong> \
         <span>Digital Surface Models from satellite stereo</span></header><main class=\"index\">\
         <table><thead><tr><th>Layer</th><th>Description</th><th>Bounds (W, S – E, N)</th>\
         <th>Resolution</th><th>Services</th></tr></thead><tbody>\n{rows}{empty}</tbody></table>\
         <p>Every layer is also served as XYZ tiles (<code>.tif</code> Float32 GeoTIFF, \
         <code>.png</code> Terrain-RGB, <code>.terrarium.png</code>), to QGIS and GDAL through \
         its GDAL WMS description or the DSMTILES driver, as hillshades and slopes (XYZ \
         <code>.hillshade.png</code>, <code>.slope.png</code>, <code>.slope.tif</code>, aspect \
         <code>.aspect.tif</code>; and to WMTS clients \
         (<a href=\"wmts/1.0.0/WMTSCapabilities.xml\">capabilities</a>)), as contour lines \
         (GeoJSON of a box, or vector tiles <code>.contours.mvt</code>), and by point, \
         profile and area-statistics queries: see the <a href=\"openapi.json\">OpenAPI document</a>.</p></main></body></html>\n",
        env!("CARGO_PKG_VERSION"),
    ))
}

/// A map of the layer in the browser: colour relief and hillshade, or slope, from its GeoTIFF tiles,
/// the height under the pointer, and profiles along lines drawn on it.
#[utoipa::path(
    get,
    path = "/layers/{layer}/viewer",
    params(("layer" = String, Path, description = "Layer name")),
    responses(
        (status = 200, description = "HTML map viewer", body = String, content_type = "text/html"),
        (status = 404, description = "Unknown layer", body = Problem, content_type = "application/problem+json")
    )
)]
pub async fn viewer(
    State(state): State<SharedState>,
    Path(layer): Path<String>,
) -> Result<Response, ApiError> {
    let index = find_layer(&state, &layer)?;
    let name = escape_html(&state.tiles.layers[index].name);
    Ok(page(VIEWER_HTML.replace("{{LAYER}}", &name)))
}

/// The viewer's script.
#[utoipa::path(
    get,
    path = "/assets/viewer.js",
    responses((status = 200, description = "JavaScript", body = String, content_type = "text/javascript"))
)]
pub async fn viewer_js() -> Response {
    asset("text/javascript; charset=utf-8", VIEWER_JS)
}

/// The pages' style sheet.
#[utoipa::path(
    get,
    path = "/assets/viewer.css",
    responses((status = 200, description = "CSS", body = String, content_type = "text/css"))
)]
pub async fn viewer_css() -> Response {
    asset("text/css; charset=utf-8", VIEWER_CSS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn html_special_characters_are_escaped() {
        assert_eq!(
            escape_html("<a href=\"x\">R&D's</a>"),
            "&lt;a href=&quot;x&quot;&gt;R&amp;D&#39;s&lt;/a&gt;"
        );
    }

    #[test]
    fn the_viewer_names_its_layer_everywhere_it_needs_it() {
        let html = VIEWER_HTML.replace("{{LAYER}}", "demo");
        assert!(!html.contains("{{"), "unfilled placeholder");
        assert!(html.contains("<meta name=\"dsmtiles-layer\" content=\"demo\">"));
        assert!(html.contains("../../assets/viewer.js"));
    }
}
