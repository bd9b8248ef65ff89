//! The map viewer in a real browser (headless Chromium): it draws the layer, reads heights
//! under the pointer exactly as GDAL reads the served GeoTIFF tiles, and draws profiles the
//! API computes.

use std::f64::consts::PI;
use std::process::Command;
use std::time::Duration;

use dsmtiles_tests::browser::Browser;
use dsmtiles_tests::gdal::{run, ORIGIN_SHIFT_M};
use dsmtiles_tests::{http, http_get, serve_small_city, ServerProcess};
use serde_json::{json, Value};

const WIDTH_PX: u32 = 1000;
const HEIGHT_PX: u32 = 700;
/// The canvas's checkerboard colours, where the layer has no data.
const BACKGROUND: [[u8; 3]; 2] = [[227, 230, 234], [244, 245, 247]];

fn start_server() -> ServerProcess {
    serve_small_city(&[])
}

fn layer_info(server: &ServerProcess) -> Value {
    http_get(&server.url("/layers")).json()[0].clone()
}

fn wait_until_drawn(browser: &Browser) {
    browser.wait_for(
        "return document.body.dataset.state === 'ready' && document.body.dataset.tileZoom",
        Duration::from_secs(60),
    );
    let errors = browser.execute("return document.body.dataset.errors || null", json!([]));
    let status = browser.execute(
        "return document.getElementById('status').textContent",
        json!([]),
    );
    assert_eq!(errors, Value::Null, "the page reported errors: {status}");
}

/// A browser showing the layer's viewer at `view` (`""`, or a `#zoom/lat/lon` fragment),
/// drawn without errors.
fn open_viewer(server: &ServerProcess, view: &str) -> Browser {
    let browser = Browser::start(WIDTH_PX, HEIGHT_PX);
    browser.goto(&server.url(&format!("/layers/demo/viewer{view}")));
    wait_until_drawn(&browser);
    browser
}

/// RGB pixels of a screenshot and its width.
fn screenshot_rgb(browser: &Browser) -> (Vec<[u8; 3]>, usize) {
    let png = browser.screenshot_png();
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let pixels = buf[..info.buffer_size()]
        .chunks(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    (pixels, info.width as usize)
}

/// The canvas's position in the window (CSS pixels): left, top, width, height.
fn canvas_rect(browser: &Browser) -> [f64; 4] {
    let r = browser.execute(
        "const r = document.getElementById('map').getBoundingClientRect(); \
         return [r.left, r.top, r.width, r.height];",
        json!([]),
    );
    let v: Vec<f64> = r
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    [v[0], v[1], v[2], v[3]]
}

/// Global pixel (column, row) of a position at zoom z in 256 px Web Mercator tiles.
fn global_pixel(lon: f64, lat: f64, z: u32) -> (u64, u64) {
    let world_px = 256.0 * 2f64.powi(z as i32);
    let x = (lon + 180.0) / 360.0 * world_px;
    let y = (1.0 - (PI / 4.0 + lat.to_radians() / 2.0).tan().ln() / PI) / 2.0 * world_px;
    (x.floor() as u64, y.floor() as u64)
}

/// The readout after moving the pointer to (x, y) of the canvas.
fn readout_at(browser: &Browser, x: i64, y: i64) -> Value {
    browser.mouse_at("#map", x, y, false);
    browser.execute(
        "const d = document.getElementById('readout').dataset; \
         return {lon: d.lon, lat: d.lat, tile: d.tile, col: d.col, row: d.row, height: d.height, \
                 text: document.getElementById('readout').textContent};",
        json!([]),
    )
}

/// Value of pixel (col, row) of a served GeoTIFF tile, read by GDAL.
fn gdal_tile_value(server: &ServerProcess, tile: &str, query: &str, col: &str, row: &str) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tile.tif");
    let response = http_get(&server.url(&format!("/layers/demo/tiles/{tile}.tif{query}")));
    assert_eq!(response.status, 200, "tile {tile}: {}", response.text());
    std::fs::write(&path, &response.body).unwrap();
    let text = run(Command::new("gdallocationinfo")
        .arg("-valonly")
        .arg(&path)
        .args([col, row]));
    text.trim()
        .parse()
        .unwrap_or_else(|e| panic!("gdallocationinfo printed {text:?}: {e}"))
}

/// Moves the pointer over several canvas positions; each readout must name the tile pixel
/// under the pointer and show the value GDAL reads there.
fn assert_readouts_match_gdal(browser: &Browser, server: &ServerProcess, query: &str) -> usize {
    let [_, _, w, h] = canvas_rect(browser);
    let zoom: u32 = browser
        .execute("return document.body.dataset.tileZoom", json!([]))
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    let mut compared = 0;
    for (fx, fy) in [(0.5, 0.5), (0.3, 0.4), (0.62, 0.71), (0.45, 0.2)] {
        let r = readout_at(browser, (w * fx) as i64, (h * fy) as i64);
        let num = |k: &str| r[k].as_str().unwrap().parse::<f64>().unwrap();
        let (lon, lat) = (num("lon"), num("lat"));
        let tile = r["tile"].as_str().unwrap().to_string();
        let (col, row) = (r["col"].as_str().unwrap(), r["row"].as_str().unwrap());
        let parts: Vec<u64> = tile.split('/').map(|p| p.parse().unwrap()).collect();
        assert_eq!(parts[0], zoom as u64, "{r}");
        let (gx, gy) = global_pixel(lon, lat, zoom);
        assert_eq!(
            (gx, gy),
            (
                parts[1] * 256 + col.parse::<u64>().unwrap(),
                parts[2] * 256 + row.parse::<u64>().unwrap()
            ),
            "the readout's pixel is not the one under its position: {r}"
        );
        let served = gdal_tile_value(server, &tile, query, col, row);
        let shown = r["height"].as_str().unwrap();
        if served.is_nan() {
            assert_eq!(shown, "", "GDAL reads nodata, the page shows {r}");
            assert!(r["text"].as_str().unwrap().contains("no data"), "{r}");
            continue;
        }
        let shown: f64 = shown.parse().unwrap_or_else(|_| panic!("no height: {r}"));
        assert!(
            (shown - served).abs() < 1e-4,
            "page {shown} m vs GDAL {served} m at {r}"
        );
        assert!(
            r["text"]
                .as_str()
                .unwrap()
                .contains(&format!("{shown:.2} m")),
            "{r}"
        );
        compared += 1;
    }
    compared
}

#[test]
fn the_viewer_draws_the_layer_where_it_has_data() {
    let server = start_server();
    let browser = Browser::start(WIDTH_PX, HEIGHT_PX);
    // From the index page, as a user gets there.
    browser.goto(&server.url("/"));
    browser.click("a[href='layers/demo/viewer']");
    wait_until_drawn(&browser);
    let (pixels, width) = screenshot_rgb(&browser);
    let [left, top, w, h] = canvas_rect(&browser);
    let at = |fx: f64, fy: f64| pixels[(top + h * fy) as usize * width + (left + w * fx) as usize];
    // Fitted to the layer's bounds with a margin: the corners show no data, the centre does.
    for corner in [(0.01, 0.01), (0.99, 0.01), (0.01, 0.99), (0.99, 0.99)] {
        assert!(
            BACKGROUND.contains(&at(corner.0, corner.1)),
            "corner {corner:?} is drawn: {:?}",
            at(corner.0, corner.1)
        );
    }
    let mut colours = std::collections::HashSet::new();
    let mut drawn = 0;
    let mut total = 0;
    for j in 0..50 {
        for i in 0..50 {
            let p = at(0.4 + 0.2 * i as f64 / 50.0, 0.4 + 0.2 * j as f64 / 50.0);
            total += 1;
            if !BACKGROUND.contains(&p) {
                drawn += 1;
                colours.insert(p);
            }
        }
    }
    assert!(
        drawn * 10 > total * 9,
        "{drawn} of {total} centre pixels drawn"
    );
    assert!(
        colours.len() > 100,
        "a shaded DSM has many colours, the centre has {}",
        colours.len()
    );
    let legend = browser.execute(
        "return [document.getElementById('legend').hidden, \
                 document.getElementById('legend-low').textContent, \
                 document.getElementById('legend-high').textContent]",
        json!([]),
    );
    assert_eq!(legend[0], false, "{legend}");
    let metres = |v: &Value| -> f64 { v.as_str().unwrap().trim_end_matches(" m").parse().unwrap() };
    let info = layer_info(&server);
    let (low, high) = (metres(&legend[1]), metres(&legend[2]));
    assert!(
        low < high
            && low >= info["height_min_m"].as_f64().unwrap() - 0.1
            && high <= info["height_max_m"].as_f64().unwrap() + 0.1,
        "legend {low}..{high} m outside the layer's heights: {info}"
    );
}

#[test]
fn the_height_under_the_pointer_is_the_geotiff_tiles_value() {
    let server = start_server();
    let info = layer_info(&server);
    let (lon, lat) = server.layer_centre("demo");
    let maxzoom = info["maxzoom"].as_u64().unwrap();
    let browser = open_viewer(&server, &format!("#{maxzoom}/{lat:.7}/{lon:.7}"));
    let zoom = browser.execute("return document.body.dataset.tileZoom", json!([]));
    assert_eq!(
        zoom,
        json!(maxzoom.to_string()),
        "the view opened at the URL's zoom"
    );
    assert!(assert_readouts_match_gdal(&browser, &server, "") >= 3);

    // Heights above the geoid: the page asks for them and shows what those tiles hold.
    browser.click("#heights option[value='egm96']");
    wait_until_drawn(&browser);
    assert!(assert_readouts_match_gdal(&browser, &server, "?heights=egm96") >= 3);
    let text = readout_at(&browser, 500, 300)["text"].clone();
    assert!(text.as_str().unwrap().contains("EGM96"), "{text}");
}

/// The API's answer to a JSON request to `/layers/demo/{endpoint}`, which must succeed.
fn post_api(
    server: &ServerProcess,
    endpoint: &str,
    request: &Value,
) -> dsmtiles_tests::HttpResponse {
    let body = request.to_string();
    let response = http(
        "POST",
        &server.url(&format!("/layers/demo/{endpoint}")),
        &[("content-type", "application/json")],
        Some(body.as_bytes()),
    );
    assert_eq!(response.status, 200, "{}", response.text());
    response
}

/// Opens the viewer, draws `corners` (fractions of the map) with tool `tool` (profile or
/// area), presses its compute button, and waits for the result section to be ready.
fn draw_and_compute(server: &ServerProcess, tool: &str, corners: &[(f64, f64)]) -> Browser {
    let browser = open_viewer(server, "");
    let [_, _, w, h] = canvas_rect(&browser);
    browser.click(&format!("#{tool}-draw"));
    for (fx, fy) in corners {
        browser.mouse_at("#map", (w * fx) as i64, (h * fy) as i64, true);
    }
    browser.click(&format!("#{tool}-compute"));
    browser.wait_for(
        &format!("return document.getElementById('{tool}').dataset.state === 'ready'"),
        Duration::from_secs(60),
    );
    browser
}

#[test]
fn a_profile_drawn_on_the_map_is_the_apis_profile_of_that_line() {
    let server = start_server();
    let browser = draw_and_compute(
        &server,
        "profile",
        &[(0.38, 0.4), (0.6, 0.55), (0.55, 0.65)],
    );
    let shown = browser.execute(
        "const d = document.getElementById('profile').dataset; \
         return {request: JSON.parse(d.request), count: d.count, valid: d.valid, min: d.min, \
                 max: d.max, lines: document.querySelectorAll('#profile-chart polyline').length};",
        json!([]),
    );
    let request = &shown["request"];
    assert_eq!(
        request["geometry"]["coordinates"].as_array().unwrap().len(),
        3,
        "three clicks, three vertices: {shown}"
    );
    assert!(shown["lines"].as_u64().unwrap() >= 1, "no chart: {shown}");
    let api = post_api(&server, "profile", request).json();
    let samples = api["samples"].as_array().unwrap();
    let heights: Vec<f64> = samples
        .iter()
        .filter_map(|s| s["height_m"].as_f64())
        .collect();
    assert!(heights.len() > 10, "{api}");
    let num = |k: &str| shown[k].as_str().unwrap().parse::<f64>().unwrap();
    assert_eq!(num("count") as usize, samples.len());
    assert_eq!(num("valid") as usize, heights.len());
    let low = heights.iter().cloned().fold(f64::INFINITY, f64::min);
    let high = heights.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (num("min") - low).abs() < 1e-4 && (num("max") - high).abs() < 1e-4,
        "{shown}"
    );

    // The download links hold the API's answer in those formats.
    browser.wait_for(
        "return document.getElementById('profile').dataset.downloads === 'ready'",
        Duration::from_secs(60),
    );
    for (link, format) in [("profile-csv", "csv"), ("profile-geojson", "geojson")] {
        browser.click(&format!("#{link}"));
        let downloaded = browser.downloaded(&format!("profile.{format}"), Duration::from_secs(30));
        let mut with_format = request.clone();
        with_format["format"] = json!(format);
        let api = post_api(&server, "profile", &with_format);
        assert!(api.text().len() > 100, "{}", api.text());
        assert_eq!(String::from_utf8(downloaded).unwrap(), api.text(), "{link}");
    }
}

#[test]
fn arrow_keys_pan_and_plus_minus_zoom_the_map() {
    let server = start_server();
    let browser = open_viewer(&server, "#18/-20.9/55.45");
    browser.click("#map");
    let hash = || browser.execute("return location.hash", json!([]));
    let view = |hash: &Value| -> Vec<f64> {
        hash.as_str().unwrap()[1..]
            .split('/')
            .map(|v| v.parse().unwrap())
            .collect()
    };
    let press = |key: &str| {
        let before = hash();
        browser.press(key);
        browser.wait_for(
            &format!("return location.hash !== '{}'", before.as_str().unwrap()),
            Duration::from_secs(10),
        );
        view(&hash())
    };
    let start = view(&hash());
    let east = press("\u{E014}"); // ArrowRight
    assert!(
        east[2] > start[2] && east[1] == start[1],
        "{start:?} → {east:?}"
    );
    let north = press("\u{E013}"); // ArrowUp
    assert!(
        north[1] > east[1] && north[2] == east[2],
        "{east:?} → {north:?}"
    );
    assert_eq!(press("+")[0], 19.0);
    assert_eq!(press("-")[0], 18.0);
}

#[test]
fn pages_are_html_and_an_unknown_layer_has_no_viewer() {
    let server = start_server();
    let index = http_get(&server.url("/"));
    assert_eq!(index.status, 200);
    assert!(index
        .header("content-type")
        .unwrap()
        .starts_with("text/html"));
    assert!(
        index.text().contains("href=\"layers/demo/viewer\""),
        "{}",
        index.text()
    );
    for format in ["contours", "slope"] {
        assert!(
            index.text().contains(&format!(
                "href=\"layers/demo/tilejson.json?format={format}\""
            )),
            "{}",
            index.text()
        );
    }
    let viewer = http_get(&server.url("/layers/demo/viewer"));
    assert!(viewer
        .header("content-security-policy")
        .unwrap()
        .contains("default-src 'self'"));
    let missing = http_get(&server.url("/layers/nope/viewer"));
    assert_eq!(missing.status, 404);
    assert!(
        missing.text().contains("unknown layer 'nope'"),
        "{}",
        missing.text()
    );
    for (asset, kind) in [("viewer.js", "text/javascript"), ("viewer.css", "text/css")] {
        let response = http_get(&server.url(&format!("/assets/{asset}")));
        assert_eq!(response.status, 200);
        assert!(response.header("content-type").unwrap().starts_with(kind));
    }
}

#[test]
fn tiles_refused_by_a_busy_server_are_asked_again_until_the_map_is_drawn() {
    // One worker and one queued task: most of the page's simultaneous tile requests get 503.
    let server = serve_small_city(&["--workers", "1", "--queue-capacity", "1"]);
    let b = server.layer_bounds("demo");
    let (lon, lat) = server.layer_centre("demo");
    let browser = Browser::start(WIDTH_PX, HEIGHT_PX);
    browser.goto(&server.url(&format!("/layers/demo/viewer#18/{lat:.7}/{lon:.7}")));
    browser.wait_for(
        "return document.body.dataset.state === 'ready' && document.body.dataset.tileZoom",
        Duration::from_secs(150),
    );
    let retries = browser.execute("return document.body.dataset.busyRetries || '0'", json!([]));
    let metrics = http_get(&server.url("/metrics")).text();
    let refused: u64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("dsmtiles_rejected_busy_total "))
        .and_then(|v| v.trim().parse().ok())
        .expect("busy counter in /metrics");
    assert!(
        refused > 0,
        "the server refused nothing: the test proves nothing"
    );
    assert!(
        retries.as_str().unwrap().parse::<u64>().unwrap() > 0,
        "{refused} refusals, but the page never retried"
    );
    wait_until_drawn(&browser);
    // Across the middle row, from the layer's west edge to its east edge at zoom 18.
    let (pixels, width) = screenshot_rgb(&browser);
    let [left, top, w, h] = canvas_rect(&browser);
    let metres_per_px = 2.0 * ORIGIN_SHIFT_M / (256.0 * 2f64.powi(18));
    let canvas_x =
        |lon_deg: f64| left + w / 2.0 + (lon_deg - lon) / 180.0 * ORIGIN_SHIFT_M / metres_per_px;
    let (west_px, east_px) = (canvas_x(b[0]), canvas_x(b[2]));
    let drawn = (0..100)
        .filter(|i| {
            let x = west_px + (east_px - west_px) * (0.03 + 0.0094 * *i as f64);
            let y = top + h / 2.0;
            !BACKGROUND.contains(&pixels[y as usize * width + x as usize])
        })
        .count();
    assert!(
        drawn >= 98,
        "only {drawn} of 100 pixels across the layer drawn ({west_px:.0}–{east_px:.0} px)"
    );
}

#[test]
fn a_click_shows_the_point_querys_height_and_confidence() {
    let server = start_server();
    let browser = open_viewer(&server, "");
    let [_, _, w, h] = canvas_rect(&browser);
    for (fx, fy, expect_height) in [(0.5, 0.5, true), (0.01, 0.01, false)] {
        browser.mouse_at("#map", (w * fx) as i64, (h * fy) as i64, true);
        browser.wait_for(
            "const d = document.getElementById('point').dataset; \
             return d.state === 'ready' && d.query",
            Duration::from_secs(30),
        );
        let shown = browser.execute(
            "const e = document.getElementById('point'); \
             return {query: e.dataset.query, height: e.dataset.height, \
                     confidence: e.dataset.confidence, text: e.textContent};",
            json!([]),
        );
        let query = shown["query"].as_str().unwrap();
        let api = http_get(&server.url(&format!("/layers/demo/point?{query}")));
        if !expect_height {
            assert_eq!(api.status, 404, "{}", api.text());
            assert_eq!(shown["height"], "", "{shown}");
            assert!(
                shown["text"].as_str().unwrap().contains("no elevation"),
                "{shown}"
            );
            continue;
        }
        assert_eq!(api.status, 200, "{}", api.text());
        let api = api.json();
        let num = |k: &str| shown[k].as_str().unwrap().parse::<f64>().unwrap();
        assert!(
            (num("height") - api["height_m"].as_f64().unwrap()).abs() < 1e-4,
            "{shown} vs {api}"
        );
        assert!(
            (num("confidence") - api["confidence"].as_f64().unwrap()).abs() < 1e-6,
            "{shown} vs {api}"
        );
    }
}

#[test]
fn an_area_drawn_on_the_map_gets_the_apis_statistics_of_that_polygon() {
    let server = start_server();
    let browser = draw_and_compute(&server, "area", &[(0.42, 0.4), (0.6, 0.45), (0.5, 0.62)]);
    let shown = browser.execute(
        "const d = document.getElementById('area').dataset; \
         return {request: JSON.parse(d.request), valid: d.valid, min: d.min, max: d.max, \
                 mean: d.mean, median: d.median, text: document.getElementById('area-summary').textContent};",
        json!([]),
    );
    let ring = shown["request"]["geometry"]["coordinates"][0]
        .as_array()
        .unwrap();
    assert_eq!(ring.len(), 4, "three corners, closed: {shown}");
    assert_eq!(ring[0], ring[3]);
    let api = post_api(&server, "statistics", &shown["request"]).json();
    assert!(api["valid"].as_u64().unwrap() > 1000, "{api}");
    for (page, key) in [
        ("valid", "valid"),
        ("min", "min_m"),
        ("max", "max_m"),
        ("mean", "mean_m"),
        ("median", "median_m"),
    ] {
        let page_value: f64 = shown[page].as_str().unwrap().parse().unwrap();
        assert!(
            (page_value - api[key].as_f64().unwrap()).abs() < 1e-9,
            "{page}: {shown} vs {api}"
        );
    }
    assert!(
        shown["text"].as_str().unwrap().contains("cells with data"),
        "{shown}"
    );
}

/// With a second layer served (the city's heights 0.1 % higher), the viewer offers it as a
/// reference: *Compare* on a drawn area shows the compare API's figures for that polygon.
#[test]
fn an_area_drawn_on_the_map_is_compared_with_another_layer() {
    let dir = tempfile::tempdir().unwrap();
    let truth = dsmtiles_tests::small_city().join("truth_dsm.tif");
    let higher = dir.path().join("higher.tif");
    run(Command::new("gdal_translate")
        .args(["-q", "-ot", "Float32", "-scale", "0", "1000", "0", "1001"])
        .arg(&truth)
        .arg(&higher));
    let layer = format!("higher={}", higher.display());
    let server = serve_small_city(&["--layer", &layer]);
    let browser = open_viewer(&server, "");
    let offered = browser.execute(
        "const s = document.getElementById('compare-reference'); \
         return {hidden: s.hidden, options: [...s.options].map((o) => o.value)};",
        json!([]),
    );
    assert_eq!(offered["hidden"], false, "{offered}");
    assert_eq!(offered["options"], json!(["higher"]), "{offered}");
    let [_, _, w, h] = canvas_rect(&browser);
    browser.click("#area-draw");
    for (fx, fy) in [(0.42, 0.4), (0.6, 0.45), (0.5, 0.62)] {
        browser.mouse_at("#map", (w * fx) as i64, (h * fy) as i64, true);
    }
    browser.click("#area-compare");
    browser.wait_for(
        "return document.getElementById('comparison').dataset.state === 'ready'",
        Duration::from_secs(60),
    );
    let shown = browser.execute(
        "const d = document.getElementById('comparison').dataset; \
         return {request: JSON.parse(d.request), result: JSON.parse(d.result), \
                 text: document.getElementById('comparison-summary').textContent};",
        json!([]),
    );
    assert_eq!(shown["request"]["reference"], "higher", "{shown}");
    let api = post_api(&server, "compare", &shown["request"]).json();
    assert!(
        same_json(&shown["result"], &api),
        "the page shows what the API answers: {shown} vs {api}"
    );
    let median = api["comparison"]["difference"]["median_m"]
        .as_f64()
        .unwrap();
    // demo − higher = −0.001 × height (≈ 60–120 m here).
    assert!((-0.15..-0.05).contains(&median), "{api}");
    let text = shown["text"].as_str().unwrap();
    assert!(
        text.contains("against higher") && text.contains(&format!("{median:+.2} m")),
        "{text}"
    );
}

/// Equal JSON, numbers by value (JavaScript writes 1.0 as 1).
fn same_json(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x.as_f64() == y.as_f64(),
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same_json(p, q))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| same_json(v, w)))
        }
        _ => a == b,
    }
}

/// How many canvas pixels differ from the copy the page kept in `window.kept`, and the
/// mean brightness (0–765) of those pixels before and after.
fn pixels_changed_since_kept(browser: &Browser) -> (u64, f64, f64) {
    let v = browser.execute(
        "const c = document.getElementById('map'); \
         const now = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         let n = 0, before = 0, after = 0; \
         for (let i = 0; i < now.length; i += 4) { \
           if (now[i] !== kept[i] || now[i + 1] !== kept[i + 1] || now[i + 2] !== kept[i + 2]) { \
             n++; before += kept[i] + kept[i + 1] + kept[i + 2]; after += now[i] + now[i + 1] + now[i + 2]; } } \
         return [n, n ? before / n : 0, n ? after / n : 0];",
        json!([]),
    );
    (
        v[0].as_u64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

#[test]
fn contours_switched_on_are_the_apis_lines_of_the_view_drawn_over_the_map() {
    let server = start_server();
    let browser = open_viewer(&server, "");
    browser.execute(
        "const c = document.getElementById('map'); \
         window.kept = c.getContext('2d').getImageData(0, 0, c.width, c.height).data.slice();",
        json!([]),
    );
    browser.click("#contours");
    browser.wait_for(
        "return document.body.dataset.contoursState === 'ready' && document.body.dataset.state === 'ready'",
        Duration::from_secs(60),
    );
    let (url, count, zoom) = {
        let v = browser.execute(
            "return [document.body.dataset.contoursUrl, document.body.dataset.contours, \
                     document.body.dataset.tileZoom]",
            json!([]),
        );
        (
            v[0].as_str().unwrap().to_string(),
            v[1].as_str().unwrap().parse::<usize>().unwrap(),
            v[2].as_str().unwrap().to_string(),
        )
    };
    // The page drew what the API answers for the view's box at the view's tile zoom.
    assert!(url.contains(&format!("&zoom={zoom}")), "{url}");
    let api = http_get(&url);
    assert_eq!(api.status, 200, "{}", api.text());
    let collection = api.json();
    let features = collection["features"].as_array().unwrap();
    assert_eq!(features.len(), count);
    assert!(count > 10, "{count} lines over the city");
    let note = browser.execute(
        "return document.getElementById('contours-note').textContent",
        json!([]),
    );
    assert_eq!(
        note.as_str().unwrap(),
        format!(
            "{count} lines, every {} m",
            collection["interval_m"].as_f64().unwrap()
        )
    );
    // Dark lines over the relief, through the lines' vertices.
    let (changed, before, after) = pixels_changed_since_kept(&browser);
    assert!(
        changed > 2000 && after < before - 30.0,
        "{changed} pixels changed, brightness {before:.0} → {after:.0}"
    );
    let vertex_pixels_changed = browser.execute(
        "const c = document.getElementById('map'); \
         const now = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         const features = arguments[0]; let hit = 0; \
         for (const f of features) { \
           const [lon, lat] = f.geometry.coordinates[Math.floor(f.geometry.coordinates.length / 2)]; \
           const [x, y] = mercatorToCanvas(...lonLatToMercator(lon, lat)).map(Math.round); \
           let near = false; \
           for (let dy = -1; dy <= 1; dy++) for (let dx = -1; dx <= 1; dx++) { \
             const i = 4 * ((y + dy) * c.width + x + dx); \
             if (now[i] !== kept[i] || now[i + 1] !== kept[i + 1] || now[i + 2] !== kept[i + 2]) near = true; } \
           if (near) hit++; } \
         return hit;",
        json!([features]),
    );
    assert_eq!(
        vertex_pixels_changed.as_u64().unwrap() as usize,
        count,
        "every line is drawn through its middle vertex"
    );
    // Switched off, the map is as it was.
    browser.click("#contours");
    browser.wait_for(
        "return document.body.dataset.contours === undefined && document.body.dataset.state === 'ready'",
        Duration::from_secs(10),
    );
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(pixels_changed_since_kept(&browser).0, 0);
}

#[test]
fn an_area_exported_from_the_map_downloads_as_a_geotiff_of_that_polygon() {
    let server = start_server();
    let browser = draw_and_compute(&server, "area", &[(0.42, 0.4), (0.6, 0.45), (0.5, 0.62)]);
    browser.click("#area-export");
    browser.wait_for(
        "const s = document.getElementById('export').dataset.state; \
         return s === 'succeeded' || s === 'failed' ? s : null",
        Duration::from_secs(120),
    );
    let (state, text, job_id) = {
        let v = browser.execute(
            "const e = document.getElementById('export'); \
             return [e.dataset.state, e.textContent, e.dataset.job];",
            json!([]),
        );
        (
            v[0].as_str().unwrap().to_string(),
            v[1].as_str().unwrap().to_string(),
            v[2].as_str().unwrap().to_string(),
        )
    };
    assert_eq!(state, "succeeded", "{text}");
    // A DSM raster layer has no images to lay on itself.
    let ortho_hidden = browser.execute(
        "return document.querySelector('#export-product option[value=\"ortho\"]').hidden",
        json!([]),
    );
    assert_eq!(ortho_hidden, json!(true));
    let job = http_get(&server.url(&format!("/jobs/{job_id}"))).json();
    assert!(
        text.contains(job["crs"].as_str().unwrap()),
        "{text} / {job}"
    );
    browser.click("#export-link");
    let bytes = browser.downloaded("demo-dsm.tif", Duration::from_secs(30));
    let dir = tempfile::tempdir().unwrap();
    let tif = dir.path().join("demo-dsm.tif");
    std::fs::write(&tif, &bytes).unwrap();

    // GDAL reads the download as the job's raster: its grid, CRS and heights.
    let info: Value = serde_json::from_str(&run(Command::new("gdalinfo")
        .args(["-json", "-stats"])
        .arg(&tif)))
    .unwrap();
    assert_eq!(info["driverShortName"], "GTiff");
    assert_eq!(
        info["size"],
        json!([job["width"], job["height"]]),
        "{info} / {job}"
    );
    let epsg = job["crs"].as_str().unwrap().trim_start_matches("EPSG:");
    assert!(
        info["coordinateSystem"]["wkt"]
            .as_str()
            .unwrap()
            .contains(&format!("ID[\"EPSG\",{epsg}]")),
        "{info}"
    );
    let band = &info["bands"][0];
    assert_eq!(band["noDataValue"], "NaN", "{band}");
    let layer = layer_info(&server);
    let (min, max) = (
        band["minimum"].as_f64().unwrap(),
        band["maximum"].as_f64().unwrap(),
    );
    assert!(
        min >= layer["height_min_m"].as_f64().unwrap() - 0.5
            && max <= layer["height_max_m"].as_f64().unwrap() + 0.5
            && min < max,
        "heights {min}..{max} outside the layer's: {layer}"
    );
    // A triangle: its bounding box's corners are outside it, so nodata.
    let values = dsmtiles_tests::gdal::gdal_xyz(&tif);
    let (w, h) = (
        job["width"].as_u64().unwrap() as usize,
        job["height"].as_u64().unwrap() as usize,
    );
    for (col, row) in [(0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1)] {
        assert!(
            values[row * w + col].2.is_nan(),
            "corner {col},{row} has data"
        );
    }
    let valid = values.iter().filter(|p| p.2.is_finite()).count();
    assert!(
        valid * 4 > w * h && valid * 4 < w * h * 3,
        "a triangle fills about half its box: {valid} of {} cells",
        w * h
    );

    // The same area's heights above the ground (nDSM, city ground filter).
    browser.click("#export-product option[value='ndsm-city']");
    browser.click("#area-export");
    browser.wait_for(
        &format!(
            "const e = document.getElementById('export'); \
             return e.dataset.state === 'succeeded' && e.dataset.job !== '{job_id}' \
                 || e.dataset.state === 'failed' ? e.dataset.state : null"
        ),
        Duration::from_secs(120),
    );
    let text = browser.execute(
        "return document.getElementById('export').textContent",
        json!([]),
    );
    assert!(
        text.as_str().unwrap().contains("heights above the ground"),
        "{text}"
    );
    browser.click("#export-link");
    let ndsm = dir.path().join("demo-ndsm.tif");
    std::fs::write(
        &ndsm,
        browser.downloaded("demo-ndsm.tif", Duration::from_secs(30)),
    )
    .unwrap();
    dsmtiles_tests::gdal::assert_labelled_as_heights_above_ground(
        &dsmtiles_tests::gdal::gdalinfo_json(&ndsm),
    );
    let heights: Vec<f64> = dsmtiles_tests::gdal::gdal_xyz(&ndsm)
        .into_iter()
        .map(|p| p.2)
        .filter(|v| v.is_finite())
        .collect();
    let near_ground = heights.iter().filter(|v| v.abs() < 0.5).count();
    let top = heights.iter().copied().fold(f64::MIN, f64::max);
    assert!(
        near_ground * 4 > heights.len() && top <= max - min + 1.0,
        "{near_ground} of {} cells at the ground, highest {top} m (DSM {min}..{max} m)",
        heights.len()
    );
}

/// On a layer computed from images, the export offers the orthophoto: the layer's images
/// laid on its DSM over the drawn area, downloaded as a GeoTIFF that names them.
#[test]
fn an_orthophoto_of_an_area_is_exported_from_a_layer_of_images() {
    let server = dsmtiles_tests::serve_same_pass_city();
    let browser = Browser::start(WIDTH_PX, HEIGHT_PX);
    browser.goto(&server.url("/layers/city/viewer"));
    wait_until_drawn(&browser);
    let [_, _, w, h] = canvas_rect(&browser);
    browser.click("#area-draw");
    for (fx, fy) in [(0.45, 0.45), (0.55, 0.45), (0.55, 0.55), (0.45, 0.55)] {
        browser.mouse_at("#map", (w * fx) as i64, (h * fy) as i64, true);
    }
    browser.click("#export-product option[value='ortho']");
    browser.click("#area-export");
    browser.wait_for(
        "const s = document.getElementById('export').dataset.state; \
         return s === 'succeeded' || s === 'failed' ? s : null",
        Duration::from_secs(240),
    );
    let v = browser.execute(
        "const e = document.getElementById('export'); \
         return [e.dataset.state, e.textContent, \
                 document.querySelector('#export-product option[value=\"ortho\"]').hidden];",
        json!([]),
    );
    let text = v[1].as_str().unwrap().to_string();
    assert_eq!(v[0], "succeeded", "{text}");
    assert_eq!(v[2], json!(false), "offered for a layer of images");
    let images: Vec<String> = http_get(&server.url("/layers")).json()[0]["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i.as_str().unwrap().to_string())
        .collect();
    assert_eq!(images.len(), 3, "{images:?}");
    assert!(text.contains(&images.join(", ")), "{text}");
    browser.click("#export-link");
    let dir = tempfile::tempdir().unwrap();
    let tif = dir.path().join("city-ortho.tif");
    std::fs::write(
        &tif,
        browser.downloaded("city-ortho.tif", Duration::from_secs(30)),
    )
    .unwrap();
    let info = dsmtiles_tests::gdal::gdalinfo_json(&tif);
    assert_eq!(
        info["metadata"][""]["DSMTILES_IMAGES"],
        images.join(","),
        "{info}"
    );
    let values: Vec<f64> = dsmtiles_tests::gdal::gdal_xyz(&tif)
        .into_iter()
        .map(|p| p.2)
        .filter(|v| v.is_finite())
        .collect();
    assert!(values.len() > 1000, "{} cells with a value", values.len());
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let spread = values.iter().map(|v| (v - mean).abs()).sum::<f64>() / values.len() as f64;
    assert!(
        spread > 1.0,
        "an image, not a constant: mean {mean}, spread {spread}"
    );
}

/// The scale bar: its length on screen (CSS px), what it says (m) and the view (zoom, lat).
fn scale_bar(browser: &Browser) -> (f64, f64, f64, f64) {
    let v = browser.execute(
        "const r = document.getElementById('scale-bar').getBoundingClientRect(); \
         const [zoom, lat] = location.hash.slice(1).split('/').map(Number); \
         return [r.width, Number(document.getElementById('scale').dataset.metres), zoom, lat, \
                 document.getElementById('scale-label').textContent];",
        json!([]),
    );
    let label = v[4].as_str().unwrap();
    let metres = v[1].as_f64().unwrap();
    let said: f64 = match label.strip_suffix(" km") {
        Some(km) => km.parse::<f64>().unwrap() * 1000.0,
        None => label.strip_suffix(" m").unwrap().parse().unwrap(),
    };
    assert_eq!(said, metres, "the label says the bar's length: {label}");
    (
        v[0].as_f64().unwrap(),
        metres,
        v[2].as_f64().unwrap(),
        v[3].as_f64().unwrap(),
    )
}

#[test]
fn the_scale_bar_is_as_long_as_it_says_at_the_views_latitude() {
    let server = start_server();
    let browser = open_viewer(&server, "");
    let mut lengths = Vec::new();
    for step in 0..3 {
        if step > 0 {
            let before = browser.execute("return location.hash", json!([]));
            browser.click("#zoom-in");
            browser.wait_for(
                &format!("return location.hash !== {before}"),
                Duration::from_secs(10),
            );
            wait_until_drawn(&browser);
        }
        let (width_px, metres, zoom, lat) = scale_bar(&browser);
        // Web Mercator: 2πR / (256 · 2^zoom) m per CSS pixel at the equator, × cos(lat).
        let ground_per_px =
            2.0 * ORIGIN_SHIFT_M / (256.0 * 2f64.powf(zoom)) * lat.to_radians().cos();
        assert!(
            (width_px * ground_per_px / metres - 1.0).abs() < 0.01,
            "{width_px} px × {ground_per_px} m/px against {metres} m"
        );
        assert!((48.0..=120.0).contains(&width_px), "{width_px} px");
        let first = metres / 10f64.powf(metres.log10().floor());
        assert!(
            [1.0, 2.0, 5.0].iter().any(|m| (first - m).abs() < 1e-9),
            "{metres} m is not 1, 2 or 5 × 10ⁿ"
        );
        lengths.push(metres);
    }
    assert!(
        lengths[2] < lengths[0],
        "zooming in shortens the bar's length: {lengths:?}"
    );
}

/// The slope legend's first colour (flat ground), from TileJSON.
fn flat_slope_colour(server: &ServerProcess) -> [u8; 3] {
    let tilejson = http_get(&server.url("/layers/demo/tilejson.json?format=slope")).json();
    let hex = tilejson["legend"]["stops"][0]["colour"]
        .as_str()
        .unwrap()
        .to_string();
    [1, 3, 5].map(|k| u8::from_str_radix(&hex[k..k + 2], 16).unwrap())
}

/// Chooses the map's style and waits until it is drawn in it.
fn choose_style(browser: &Browser, style: &str) {
    browser.click(&format!("#shading option[value='{style}']"));
    browser.wait_for(
        &format!("return document.getElementById('legend').dataset.style === '{style}'"),
        Duration::from_secs(10),
    );
    wait_until_drawn(browser);
}

/// RGBA pixels of a served slope PNG tile.
fn slope_tile_rgba(server: &ServerProcess, tile: &str) -> Vec<[u8; 4]> {
    let response = http_get(&server.url(&format!("/layers/demo/tiles/{tile}.slope.png")));
    assert_eq!(response.status, 200, "tile {tile}: {}", response.text());
    dsmtiles_tests::png_rgba(&response.body)
}

#[test]
fn the_slope_style_draws_the_slope_tiles_colours_with_their_legend() {
    let server = start_server();
    let info = layer_info(&server);
    let (lon, lat) = server.layer_centre("demo");
    let z = info["maxzoom"].as_u64().unwrap() - 1;
    let browser = open_viewer(&server, &format!("#{z}/{lat:.7}/{lon:.7}"));
    choose_style(&browser, "slope");
    let legend = browser.execute(
        "return [document.getElementById('legend').hidden, \
                 document.getElementById('legend-low').textContent, \
                 document.getElementById('legend-high').textContent]",
        json!([]),
    );
    assert_eq!(legend, json!([false, "0°", "90° slope"]));

    // The page computes slopes from the heights it shows; the tiles with Horn's gradient
    // on the tile grid. Compared under the pointer, where the readout names the tile pixel.
    let (pixels, width) = screenshot_rgb(&browser);
    let [left, top, w, h] = canvas_rect(&browser);
    let mut tiles = std::collections::HashMap::new();
    let mut differences = Vec::new();
    let flat = flat_slope_colour(&server);
    for j in 0..12 {
        for i in 0..12 {
            let (x, y) = (w * (0.2 + 0.055 * i as f64), h * (0.2 + 0.055 * j as f64));
            let r = readout_at(&browser, x as i64, y as i64);
            if r["height"].as_str() == Some("") {
                continue;
            }
            let tile = r["tile"].as_str().unwrap().to_string();
            let rgba = tiles
                .entry(tile.clone())
                .or_insert_with(|| slope_tile_rgba(&server, &tile));
            let (col, row): (usize, usize) = (
                r["col"].as_str().unwrap().parse().unwrap(),
                r["row"].as_str().unwrap().parse().unwrap(),
            );
            let served = rgba[row * 256 + col];
            // Flat pixels are the first colour on both sides whatever the scale; compare
            // where there is a slope to get right.
            if served[3] == 0 || served[..3] == flat {
                continue;
            }
            let shown = pixels[(top + y) as usize * width + (left + x) as usize];
            let difference = (0..3)
                .map(|k| (shown[k] as i32 - served[k] as i32).abs())
                .max()
                .unwrap();
            differences.push(difference);
        }
    }
    differences.sort_unstable();
    eprintln!("colour differences, page vs slope tiles: {differences:?}");
    assert!(
        differences.len() >= 20,
        "{} sloping pixels compared",
        differences.len()
    );
    // A slope off by the latitude's cos (0.67 here) gives a median 7 and a 3rd quartile 13.
    let median = differences[differences.len() / 2];
    let upper_quartile = differences[differences.len() * 3 / 4];
    assert!(
        median <= 2 && upper_quartile <= 8,
        "median {median}, 3rd quartile {upper_quartile}: {differences:?}"
    );
}

/// `layer`'s viewer at its maximum zoom, centred so that every canvas pixel centre is a
/// tile pixel centre (on a pixel corner where the canvas has an even number of pixels, on a
/// centre where odd): the page's bilinear sampling then returns the pixels' own values. The
/// browser, the zoom, the global pixel at the view's centre and the canvas size.
fn view_on_tile_pixels(server: &ServerProcess, layer: &str) -> (Browser, u32, (u64, u64), Value) {
    let z = server.layer_maxzoom(layer);
    let (lon, lat) = server.layer_centre(layer);
    let browser = Browser::start(WIDTH_PX, HEIGHT_PX);
    browser.goto(&server.url(&format!("/layers/{layer}/viewer#{z}/{lat}/{lon}")));
    wait_until_drawn(&browser);
    let size = browser.execute(
        "const c = document.getElementById('map'); return [c.width, c.height];",
        json!([]),
    );
    let odd = |k: usize| (size[k].as_u64().unwrap() % 2) as f64 / 2.0;
    let (gx, gy) = global_pixel(lon, lat, z);
    let world_px = 256.0 * 2f64.powi(z as i32);
    let centre_lon = (gx as f64 + odd(0)) / world_px * 360.0 - 180.0;
    let centre_lat = (PI * (1.0 - 2.0 * (gy as f64 + odd(1)) / world_px))
        .sinh()
        .atan()
        .to_degrees();
    browser.goto("about:blank");
    browser.goto(&server.url(&format!(
        "/layers/{layer}/viewer#{z}/{centre_lat:.10}/{centre_lon:.10}"
    )));
    wait_until_drawn(&browser);
    (browser, z, (gx, gy), size)
}

/// A canvas pixel and the tile pixel under it.
#[derive(Debug)]
struct PixelUnder {
    canvas: (u64, u64),
    /// `z/x/y` of the tile.
    tile: String,
    col: usize,
    row: usize,
}

/// An 8 × 8 lattice of canvas pixels around the view's centre (whose global pixel at zoom
/// `z` is `centre`), each with the tile pixel under it, for a view of
/// [`view_on_tile_pixels`].
fn pixels_under_the_view(size: &Value, centre: (u64, u64), z: u32) -> Vec<PixelUnder> {
    let (width_px, height_px) = (size[0].as_u64().unwrap(), size[1].as_u64().unwrap());
    let mut out = Vec::new();
    for j in 0..8 {
        for i in 0..8 {
            let (px, py) = (width_px * (6 + i) / 20, height_px * (6 + j) / 20);
            let (tx_px, ty_px) = (centre.0 + px - width_px / 2, centre.1 + py - height_px / 2);
            out.push(PixelUnder {
                canvas: (px, py),
                tile: format!("{z}/{}/{}", tx_px / 256, ty_px / 256),
                col: (tx_px % 256) as usize,
                row: (ty_px % 256) as usize,
            });
        }
    }
    out
}

/// The RGBA the page drew at canvas pixel `(px, py)`.
fn canvas_pixel(browser: &Browser, (px, py): (u64, u64)) -> Vec<f64> {
    let v = browser.execute(
        "return Array.from(document.getElementById('map').getContext('2d')\
         .getImageData(arguments[0], arguments[1], 1, 1).data)",
        json!([px, py]),
    );
    v.as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect()
}

/// On a layer of images, the orthophoto style draws the orthophoto tiles' grey levels
/// (pixel for pixel where the view's pixels are the tiles'); on a DSM raster layer it is not
/// offered.
#[test]
fn the_orthophoto_style_draws_the_orthophoto_tiles() {
    let raster = start_server();
    let browser = open_viewer(&raster, "");
    let offered = browser.execute(
        "return !document.querySelector('#shading option[value=\"ortho\"]').hidden",
        json!([]),
    );
    assert_eq!(offered, json!(false), "a DSM raster layer has no images");
    drop(browser);

    let server = dsmtiles_tests::serve_same_pass_city();
    let (browser, z, (gx, gy), size) = view_on_tile_pixels(&server, "city");
    choose_style(&browser, "ortho");
    let legend_hidden =
        browser.execute("return document.getElementById('legend').hidden", json!([]));
    assert_eq!(legend_hidden, json!(true));

    let mut tiles = std::collections::HashMap::new();
    let (mut compared, mut distinct) = (0, std::collections::BTreeSet::new());
    for p in pixels_under_the_view(&size, (gx, gy), z) {
        let pixels = tiles.entry(p.tile.clone()).or_insert_with(|| {
            let r = http_get(&server.url(&format!("/layers/city/tiles/{}.ortho.png", p.tile)));
            assert_eq!(r.status, 200, "{}: {}", p.tile, r.text());
            dsmtiles_tests::png_rgba(&r.body)
        });
        let [grey, _, _, alpha] = pixels[p.row * 256 + p.col];
        let shown = canvas_pixel(&browser, p.canvas);
        if alpha == 0 {
            assert_eq!(shown[3], 0.0, "{p:?}: transparent in the tile");
            continue;
        }
        for (k, channel) in shown.iter().take(3).enumerate() {
            assert!(
                (channel - f64::from(grey)).abs() <= 1.0,
                "{p:?} channel {k}: drawn {shown:?}, tile grey {grey}"
            );
        }
        compared += 1;
        distinct.insert(grey);
    }
    assert!(compared > 40, "{compared} pixels compared");
    assert!(
        distinct.len() > 10,
        "an image, not a flat tone: {distinct:?}"
    );
}

#[test]
fn the_confidence_style_draws_each_pixels_confidence_in_its_colours() {
    let dir = tempfile::tempdir().unwrap();
    // A stereo layer, whose confidence varies.
    let server = dsmtiles_tests::serve_same_pass_city();
    let (browser, z, (gx, gy), size) = view_on_tile_pixels(&server, "city");
    choose_style(&browser, "confidence");
    let legend = browser.execute(
        "return [document.getElementById('legend-low').textContent, \
                 document.getElementById('legend-high').textContent]",
        json!([]),
    );
    assert_eq!(legend, json!(["0", "1 confidence"]));

    // What the page drew, read back from its canvas, against the tile pixel under each.
    let mut tiles = std::collections::HashMap::new();
    let (mut compared, mut distinct) = (0, std::collections::BTreeSet::new());
    for p in pixels_under_the_view(&size, (gx, gy), z) {
        let (tile, col, row, (px, py)) = (&p.tile, p.col, p.row, p.canvas);
        let values = tiles.entry(tile.clone()).or_insert_with(|| {
            let response =
                http_get(&server.url(&format!("/layers/city/tiles/{tile}.confidence.tif")));
            assert_eq!(response.status, 200, "{tile}: {}", response.text());
            let path = dir.path().join(format!("{}.tif", tile.replace('/', "_")));
            std::fs::write(&path, &response.body).unwrap();
            dsmtiles_tests::gdal::gdal_xyz(&path)
                .into_iter()
                .map(|p| p.2)
                .collect::<Vec<f64>>()
        });
        let confidence = values[row * 256 + col];
        let shown = canvas_pixel(&browser, (px, py));
        if confidence.is_nan() || shown[3] == 0.0 {
            continue;
        }
        let expected = browser.execute(
            "return stopsColour(CONFIDENCE_RAMP, arguments[0]).map(Math.round)",
            json!([confidence]),
        );
        for k in 0..3 {
            let want = expected[k].as_f64().unwrap();
            assert!(
                (shown[k] - want).abs() <= 1.0,
                "canvas ({px}, {py}), tile {tile} pixel ({col}, {row}): confidence \
                     {confidence} is {expected}, the page shows {shown:?}"
            );
        }
        compared += 1;
        distinct.insert((confidence * 100.0).round() as i64);
    }
    assert!(compared >= 30, "{compared} pixels compared");
    assert!(distinct.len() >= 3, "confidences compared: {distinct:?}");
}
