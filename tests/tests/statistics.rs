//! `POST /layers/{layer}/statistics` against GDAL: gdalwarp cuts the same tiles with the
//! same polygon (pixel centres inside), and the figures are computed from what it keeps.

use std::f64::consts::PI;
use std::process::Command;

use dsmtiles_tests::gdal::{cs2cs_egm96_heights, gdal_xyz, gdalinfo_json, geotransform, run};
use dsmtiles_tests::{http, post_json, serve_small_city, square_ring, tiles_vrt, ServerProcess};
use serde_json::{json, Value};

fn post_statistics(server: &ServerProcess, body: &Value) -> dsmtiles_tests::HttpResponse {
    post_json(server, "/layers/demo/statistics", body)
}

#[test]
fn statistics_of_a_polygon_with_a_hole_are_those_of_gdalwarps_cutline() {
    let server = serve_small_city(&[]);
    let (lon, lat) = server.layer_centre("demo");
    // A square with a square hole, skewed so its edges cut pixels at all angles.
    let outer = json!([
        [lon - 0.0004, lat - 0.0003],
        [lon + 0.0003, lat - 0.0004],
        [lon + 0.0004, lat + 0.0003],
        [lon - 0.0003, lat + 0.0004],
        [lon - 0.0004, lat - 0.0003]
    ]);
    let polygon = json!({"type": "Polygon", "coordinates": [outer, square_ring(lon, lat, 0.0001)]});
    let base_m = 62.0;
    let response = post_statistics(&server, &json!({"geometry": polygon, "base_m": base_m}));
    assert_eq!(response.status, 200, "{}", response.text());
    let stats = response.json();
    let z = stats["zoom"].as_u64().unwrap() as u32;

    // The same tiles, mosaicked and cut by GDAL.
    let dir = tempfile::tempdir().unwrap();
    let vrt = tiles_vrt(
        &server,
        "demo",
        z,
        [lon - 0.0004, lat - 0.0004, lon + 0.0004, lat + 0.0004],
        dir.path(),
    );
    let info = gdalinfo_json(&vrt);
    let gt = geotransform(&info);
    let size: Vec<f64> = info["size"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let cutline = dir.path().join("area.geojson");
    std::fs::write(
        &cutline,
        json!({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, "geometry": polygon}]}).to_string(),
    )
    .unwrap();
    let cut = dir.path().join("cut.tif");
    let te = [
        gt[0],
        gt[3] + gt[5] * size[1],
        gt[0] + gt[1] * size[0],
        gt[3],
    ]
    .map(|v| v.to_string());
    run(Command::new("gdalwarp")
        .args(["-q", "-cutline"])
        .arg(&cutline)
        .args([
            "-dstnodata",
            "nan",
            "-tr",
            &gt[1].to_string(),
            &gt[1].to_string(),
            "-te",
        ])
        .args(&te)
        .arg(&vrt)
        .arg(&cut));
    let kept: Vec<(f64, f64, f64)> = gdal_xyz(&cut)
        .into_iter()
        .filter(|p| p.2.is_finite())
        .collect();
    let mut heights: Vec<f64> = kept.iter().map(|p| p.2).collect();
    heights.sort_by(f64::total_cmp);
    let n = heights.len();
    assert!(n > 1000, "{n} cells");
    let mean = heights.iter().sum::<f64>() / n as f64;
    let std = (heights.iter().map(|h| (h - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    let cell_area = |y_m: f64| {
        let lat = (2.0 * (y_m / 6_378_137.0).exp().atan() - PI / 2.0).cos();
        (gt[1] * lat).powi(2)
    };
    let above: f64 = kept
        .iter()
        .map(|p| (p.2 - base_m).max(0.0) * cell_area(p.1))
        .sum();
    let below: f64 = kept
        .iter()
        .map(|p| (base_m - p.2).max(0.0) * cell_area(p.1))
        .sum();

    let num = |k: &str| {
        stats[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} in {stats}"))
    };
    assert_eq!(stats["valid"].as_u64().unwrap() as usize, n, "{stats}");
    assert_eq!(
        stats["cells"], stats["valid"],
        "all inside has data: {stats}"
    );
    assert_eq!(num("min_m") as f32, heights[0] as f32);
    assert_eq!(num("max_m") as f32, heights[n - 1] as f32);
    assert_eq!(num("median_m") as f32, heights[n / 2] as f32);
    assert!(
        (num("mean_m") - mean).abs() < 1e-6 && (num("std_m") - std).abs() < 1e-6,
        "{stats}"
    );
    assert!(
        (num("volume_above_base_m3") / above - 1.0).abs() < 1e-9,
        "{stats} vs {above}"
    );
    assert!(
        (num("volume_below_base_m3") / below - 1.0).abs() < 1e-9,
        "{stats} vs {below}"
    );

    // Heights above the geoid: the same cells, lowered by the undulation there (PROJ's).
    let egm = post_statistics(&server, &json!({"geometry": polygon, "heights": "egm96"})).json();
    let undulation = mean - cs2cs_egm96_heights(&[(lon, lat, mean)])[0];
    assert_eq!(egm["heights"], "egm96");
    assert!(
        (egm["mean_m"].as_f64().unwrap() - (mean - undulation)).abs() < 0.01,
        "{egm} vs N = {undulation}"
    );
}

#[test]
fn bad_areas_get_problems_that_name_them() {
    let server = serve_small_city(&[]);
    let (lon, lat) = server.layer_centre("demo");
    let open = json!({"type": "Polygon", "coordinates": [[[lon, lat], [lon + 0.001, lat], [lon, lat + 0.001]]]});
    let cases = [
        (json!({"geometry": open}), 422, "must be closed"),
        (
            json!({"geometry": {"type": "Polygon", "coordinates": [square_ring(lon, lat, 0.0003)]}, "zoom": 30}),
            422,
            "outside the layer's zooms",
        ),
        (
            json!({"geometry": {"type": "Polygon", "coordinates": [square_ring(lon, lat, 0.0003)]}, "base_m": "x"}),
            422,
            "base_m",
        ),
        (
            json!({"geometry": {"type": "LineString", "coordinates": [[lon, lat], [lon, lat]]}}),
            422,
            "LineString",
        ),
    ];
    for (body, status, says) in cases {
        let r = post_statistics(&server, &body);
        assert_eq!(r.status, status, "{body}: {}", r.text());
        assert!(r.text().contains(says), "{body}: {}", r.text());
        assert!(r
            .header("content-type")
            .unwrap()
            .starts_with("application/problem+json"));
    }
    let outside = post_statistics(
        &server,
        &json!({"geometry": {"type": "Polygon", "coordinates": [square_ring(0.0, 0.0, 0.0003)]}}),
    );
    assert_eq!(outside.status, 200, "{}", outside.text());
    let outside = outside.json();
    assert_eq!(outside["valid"], 0, "{outside}");
    assert_eq!(outside["mean_m"], Value::Null, "{outside}");
    // An area much larger than the layer reads only the layer's tiles, at full resolution.
    let around = post_statistics(
        &server,
        &json!({"geometry": {"type": "Polygon", "coordinates": [square_ring(lon, lat, 1.0)]}}),
    );
    assert_eq!(around.status, 200, "{}", around.text());
    let around = around.json();
    let maxzoom =
        http("GET", &server.url("/layers/demo/tilejson.json"), &[], None).json()["maxzoom"].clone();
    assert_eq!(around["zoom"], maxzoom, "{around}");
    assert!(around["valid"].as_u64().unwrap() > 50_000, "{around}");
}
