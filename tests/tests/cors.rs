//! Cross-origin reads from a real browser (headless Chromium): a page on another origin
//! fetches tiles and posts profiles as `--cors-origins` allows, and the browser enforces it.

use dsmtiles_tests::browser::Browser;
use dsmtiles_tests::gdal::tile_of;
use dsmtiles_tests::{http_get, simulate_scene, ServerProcess};
use serde_json::{json, Value};

/// `fetch(url, init)` run by the page the browser shows: status, ETag and body size, or the
/// error the browser raised.
fn fetch_from_page(browser: &Browser, url: &str, init: Value) -> Value {
    browser.execute_async(
        "const [url, init, done] = arguments; \
         fetch(url, init) \
           .then(r => r.arrayBuffer().then(b => \
             done({status: r.status, etag: r.headers.get('etag'), bytes: b.byteLength}))) \
           .catch(e => done({error: String(e)}));",
        json!([url, init]),
    )
}

fn profile_init(lon: f64, lat: f64) -> Value {
    let body = json!({"geometry": {"type": "LineString",
        "coordinates": [[lon - 0.0003, lat], [lon + 0.0003, lat]]}});
    json!({"method": "POST", "headers": {"content-type": "application/json"}, "body": body.to_string()})
}

#[test]
fn pages_on_other_origins_read_tiles_and_profiles_as_the_cors_setting_allows() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate_scene(
        dir.path(),
        &["--size", "256", "--views", "2", "--seed", "5"],
    );
    let layer = format!("demo={}", scene.join("truth_dsm.tif").display());
    // The page's origin: another server, reached as localhost (127.0.0.1 is another origin).
    let pages = ServerProcess::start(&["--layer", &layer]);
    let page_origin = pages.base_url.replace("127.0.0.1", "localhost");
    let any = ServerProcess::start(&["--layer", &layer]);
    let listed = ServerProcess::start(&["--layer", &layer, "--cors-origins", &page_origin]);
    let none = ServerProcess::start(&["--layer", &layer, "--cors-origins", "none"]);

    let (lon, lat) = any.layer_centre("demo");
    let z = http_get(&any.url("/layers/demo/tilejson.json")).json()["maxzoom"]
        .as_u64()
        .unwrap() as u32;
    let (x, y) = tile_of(lon, lat, z);
    let tile_path = format!("/layers/demo/tiles/{z}/{x}/{y}.png");
    let direct = http_get(&any.url(&tile_path));
    assert_eq!(direct.status, 200, "{}", direct.text());

    let browser = Browser::start(800, 600);
    browser.goto(&format!("{page_origin}/openapi.json"));
    for (server, allowed) in [(&any, true), (&listed, true), (&none, false)] {
        let tile = fetch_from_page(&browser, &server.url(&tile_path), json!({}));
        // A JSON POST is preflighted (OPTIONS) before the browser sends it.
        let profile = fetch_from_page(
            &browser,
            &server.url("/layers/demo/profile"),
            profile_init(lon, lat),
        );
        if allowed {
            assert_eq!(tile["status"], 200, "{tile}");
            assert_eq!(tile["bytes"], direct.body.len(), "{tile}");
            assert_eq!(
                tile["etag"].as_str(),
                direct.header("etag"),
                "the ETag is exposed to the page: {tile}"
            );
            assert_eq!(profile["status"], 200, "{profile}");
        } else {
            for refused in [&tile, &profile] {
                assert!(
                    refused["error"]
                        .as_str()
                        .is_some_and(|e| e.contains("Failed to fetch")),
                    "the browser let a page of {page_origin} read a server without CORS: {refused}"
                );
            }
        }
    }
    // A listed origin only: the same page served as 127.0.0.1 is another origin.
    browser.goto(&pages.url("/openapi.json"));
    let refused = fetch_from_page(&browser, &listed.url(&tile_path), json!({}));
    assert!(
        refused["error"]
            .as_str()
            .is_some_and(|e| e.contains("Failed to fetch")),
        "an origin not in the list read a tile: {refused}"
    );
    let allowed = fetch_from_page(&browser, &any.url(&tile_path), json!({}));
    assert_eq!(allowed["status"], 200, "{allowed}");
}
