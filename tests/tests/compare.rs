//! `POST /layers/{layer}/compare` against `dsmtiles compare`: the same tiles, fetched and
//! mosaicked by GDAL, compared by the command give the same figures.

use std::process::Command;

use dsmtiles_tests::gdal::{gdal_transform, gdalinfo_json, geotransform, run};
use dsmtiles_tests::{
    dsmtiles_bin, post_json, serve_small_city, small_city, square_ring, tiles_vrt, ServerProcess,
};
use serde_json::{json, Value};

fn post_compare(server: &ServerProcess, layer: &str, body: &Value) -> dsmtiles_tests::HttpResponse {
    post_json(server, &format!("/layers/{layer}/compare"), body)
}

/// The city's exact DSM moved one metre east, served beside the original: over whole tiles
/// the endpoint's figures are those `dsmtiles compare` gives on the same tiles.
#[test]
fn the_endpoint_agrees_with_the_command_on_the_same_tiles() {
    let dir = tempfile::tempdir().unwrap();
    let truth = small_city().join("truth_dsm.tif");
    let info = gdalinfo_json(&truth);
    let gt = geotransform(&info);
    let size = &info["size"];
    let (w, h) = (size[0].as_f64().unwrap(), size[1].as_f64().unwrap());
    let moved = dir.path().join("moved.tif");
    let corners = [
        gt[0] + 1.0,
        gt[3],
        gt[0] + 1.0 + w * gt[1],
        gt[3] + h * gt[5],
    ];
    run(Command::new("gdal_translate")
        .args(["-q", "-a_ullr"])
        .args(corners.map(|v| v.to_string()))
        .arg(&truth)
        .arg(&moved));
    let layer = format!("moved={}", moved.display());
    let server = serve_small_city(&["--layer", &layer]);
    let (lon, lat) = server.layer_centre("demo");
    let z = 19;
    for sub in ["m", "t"] {
        std::fs::create_dir(dir.path().join(sub)).unwrap();
    }
    let box_deg = [lon - 0.0003, lat - 0.0003, lon + 0.0003, lat + 0.0003];
    let ours = tiles_vrt(&server, "moved", z, box_deg, &dir.path().join("m"));
    let theirs = tiles_vrt(&server, "demo", z, box_deg, &dir.path().join("t"));

    // The polygon of those whole tiles (a tenth of a pixel inside their edges).
    let vrt = geotransform(&gdalinfo_json(&ours));
    let vrt_size = &gdalinfo_json(&ours)["size"];
    let (vw, vh) = (vrt_size[0].as_f64().unwrap(), vrt_size[1].as_f64().unwrap());
    let inset = vrt[1] / 10.0;
    let mercator = [
        (vrt[0] + inset, vrt[3] + vh * vrt[5] + inset),
        (vrt[0] + vw * vrt[1] - inset, vrt[3] - inset),
    ];
    let lonlat = gdal_transform(&mercator, "EPSG:3857", "EPSG:4326");
    let (sw, ne) = (lonlat[0], lonlat[1]);
    let polygon = json!({"type": "Polygon", "coordinates": [[
        [sw.0, sw.1], [ne.0, sw.1], [ne.0, ne.1], [sw.0, ne.1], [sw.0, sw.1]
    ]]});
    let response = post_compare(
        &server,
        "moved",
        &json!({"reference": "demo", "geometry": polygon, "zoom": z, "within_m": [0.5, 1, 5]}),
    );
    assert_eq!(response.status, 200, "{}", response.text());
    let api = response.json();
    assert_eq!(api["cells"].as_f64().unwrap(), vw * vh, "{api}");

    let out = Command::new(dsmtiles_bin())
        .args(["--log", "error", "compare"])
        .arg(&ours)
        .arg(&theirs)
        .args([
            "--resampling",
            "nearest",
            "--within",
            "0.5,1,5",
            "--report",
            "-",
        ])
        .output()
        .expect("running dsmtiles compare");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cli: Value = serde_json::from_slice(&out.stdout).unwrap();
    let (a, c) = (&api["comparison"], &cli["all"]);
    for pointer in [
        "/reference_cells",
        "/dsm_cells",
        "/common_cells",
        "/difference/mean_m",
        "/difference/median_m",
        "/difference/nmad_m",
        "/difference/rmse_m",
        "/difference/abs_p90_m",
        "/difference/abs_p99_m",
        "/tolerances/0/share_of_common",
        "/tolerances/1/share_of_reference",
        "/tolerances/2/share_of_common",
    ] {
        let (x, y) = (
            a.pointer(pointer).and_then(Value::as_f64).unwrap(),
            c.pointer(pointer).and_then(Value::as_f64).unwrap(),
        );
        assert!(
            (x - y).abs() <= 1e-9 * y.abs().max(1.0),
            "{pointer}: API {x}, CLI {y}"
        );
    }
    // Moved a metre, the walls differ by their heights: not a zero comparison.
    assert!(a["difference"]["abs_p99_m"].as_f64().unwrap() > 3.0, "{a}");
}

#[test]
fn bad_requests_get_problems_that_name_them() {
    let server = serve_small_city(&[]);
    let (lon, lat) = server.layer_centre("demo");
    let area = json!({"type": "Polygon", "coordinates": [square_ring(lon, lat, 0.0002)]});
    let cases = [
        (
            json!({"reference": "nowhere", "geometry": area}),
            404,
            "nowhere",
        ),
        (json!({"geometry": area}), 422, "reference"),
        (
            json!({"reference": "demo", "geometry": area, "within_m": [0]}),
            422,
            "not a tolerance",
        ),
        (
            json!({"reference": "demo", "geometry": area, "within_m": []}),
            422,
            "1 to 16",
        ),
        (
            json!({"reference": "demo", "geometry": area, "zoom": 30}),
            422,
            "outside the layer's zooms",
        ),
    ];
    for (body, status, says) in cases {
        let r = post_compare(&server, "demo", &body);
        assert_eq!(r.status, status, "{body}: {}", r.text());
        assert!(r.text().contains(says), "{body}: {}", r.text());
    }
    // A layer against itself: nothing differs.
    let same = post_compare(
        &server,
        "demo",
        &json!({"reference": "demo", "geometry": area}),
    )
    .json();
    assert_eq!(same["comparison"]["difference"]["abs_p99_m"], 0.0, "{same}");
    assert_eq!(
        same["comparison"]["tolerances"][0]["share_of_reference"],
        1.0
    );
    // Far from both layers: no cells, no figures.
    let far = json!({"type": "Polygon", "coordinates": [square_ring(0.0, 0.0, 0.0002)]});
    let outside = post_compare(
        &server,
        "demo",
        &json!({"reference": "demo", "geometry": far}),
    );
    assert_eq!(outside.status, 200, "{}", outside.text());
    let outside = outside.json();
    assert_eq!(outside["cells"], 0, "{outside}");
    assert_eq!(outside["comparison"]["difference"], Value::Null);
}

/// A DSM raster in EGM96 heights (GDAL converted it) served beside its ellipsoidal original:
/// the service holds ellipsoidal heights, so the two layers agree at a point and in the
/// compare API, and the layer says what it converted.
#[test]
fn a_layer_of_geoid_heights_is_served_above_the_ellipsoid() {
    let dir = tempfile::tempdir().unwrap();
    let truth = small_city().join("truth_dsm.tif");
    let geoid = dir.path().join("egm96.tif");
    run(Command::new("gdalwarp")
        .args(["-q", "-s_srs", "EPSG:32740", "-t_srs", "EPSG:32740+5773"])
        .arg(&truth)
        .arg(&geoid));
    let layer = format!("geoid={}", geoid.display());
    let server = serve_small_city(&["--layer", &layer]);
    let (lon, lat) = server.layer_centre("demo");
    let point = |layer: &str| {
        let url = server.url(&format!("/layers/{layer}/point?lon={lon}&lat={lat}"));
        dsmtiles_tests::http_get(&url).json()["height_m"]
            .as_f64()
            .unwrap()
    };
    let (ellipsoidal, converted) = (point("demo"), point("geoid"));
    assert!(
        (ellipsoidal - converted).abs() < 0.002,
        "{ellipsoidal} vs {converted}"
    );
    let area = json!({"type": "Polygon", "coordinates": [square_ring(lon, lat, 0.0003)]});
    let r = post_compare(
        &server,
        "geoid",
        &json!({"reference": "demo", "geometry": area}),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let figures = &r.json()["comparison"];
    assert!(
        figures["common_cells"].as_u64().unwrap() > 10_000,
        "{figures}"
    );
    assert!(
        figures["difference"]["abs_p99_m"].as_f64().unwrap() < 0.01,
        "{figures}"
    );
    let layers = dsmtiles_tests::http_get(&server.url("/layers")).json();
    let described = layers
        .as_array()
        .unwrap()
        .iter()
        .find(|l| l["name"] == "geoid")
        .map(|l| l["description"].as_str().unwrap().to_string())
        .unwrap();
    assert!(
        described.contains("EGM96 heights served above the ellipsoid"),
        "{described}"
    );
}
