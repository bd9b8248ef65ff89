//! Confidence tiles: how far each height is to be trusted, as Float32 GeoTIFF tiles that
//! GDAL reads directly and through the layer's GDAL WMS description, holding what the point
//! query reports.

use std::process::Command;

use dsmtiles_tests::gdal::{gdal_xyz, gdalinfo_json, run, tile_of, ORIGIN_SHIFT_M};
use dsmtiles_tests::{http_get, serve_same_pass_city, serve_small_city, ServerProcess};

/// Pixel centres (EPSG:3857) and values of a served GeoTIFF tile, read by GDAL.
fn tile_values(
    server: &ServerProcess,
    tile: &str,
    suffix: &str,
    dir: &std::path::Path,
) -> Vec<(f64, f64, f64)> {
    let layer = layer_of(server);
    let response = http_get(&server.url(&format!("/layers/{layer}/tiles/{tile}.{suffix}")));
    assert_eq!(response.status, 200, "{tile}.{suffix}: {}", response.text());
    let path = dir.join(format!("{}.{suffix}", tile.replace('/', "_")));
    std::fs::write(&path, &response.body).unwrap();
    gdal_xyz(&path)
}

/// The one layer a test's server serves.
fn layer_of(server: &ServerProcess) -> String {
    http_get(&server.url("/layers")).json()[0]["name"]
        .as_str()
        .unwrap()
        .to_string()
}

/// The finest zoom's tile at the centre of the server's layer, as `z/x/y`.
fn centre_tile(server: &ServerProcess) -> String {
    let layer = layer_of(server);
    let z = server.layer_maxzoom(&layer);
    let (lon, lat) = server.layer_centre(&layer);
    let (x, y) = tile_of(lon, lat, z);
    format!("{z}/{x}/{y}")
}

fn mercator_to_lonlat(x: f64, y: f64) -> (f64, f64) {
    let lon = x / ORIGIN_SHIFT_M * 180.0;
    let lat = (2.0 * (y / 6_378_137.0).exp().atan() - std::f64::consts::FRAC_PI_2).to_degrees();
    (lon, lat)
}

/// Indices of pixels of a 256² tile whose 3×3 neighbourhood all has heights, spread over it.
fn pixels_inside_data(heights: &[(f64, f64, f64)], count: usize) -> Vec<usize> {
    let inside = |i: usize| {
        let (col, row) = (i % 256, i / 256);
        (1..255).contains(&col)
            && (1..255).contains(&row)
            && (-1..=1).all(|dr: i64| {
                (-1..=1).all(|dc: i64| {
                    let j = (row as i64 + dr) as usize * 256 + (col as i64 + dc) as usize;
                    heights[j].2.is_finite()
                })
            })
    };
    let candidates: Vec<usize> = (0..heights.len()).filter(|&i| inside(i)).collect();
    let step = (candidates.len() / count).max(1);
    candidates.into_iter().step_by(step).take(count).collect()
}

#[test]
fn confidence_tiles_of_a_stereo_layer_hold_the_point_querys_confidence_of_each_height() {
    let dir = tempfile::tempdir().unwrap();
    // Three views of one pass: two or three pairs per tile, whose agreement varies.
    let server = serve_same_pass_city();
    let tile = centre_tile(&server);
    let heights = tile_values(&server, &tile, "tif", dir.path());
    let confidence = tile_values(&server, &tile, "confidence.tif", dir.path());
    assert_eq!(heights.len(), confidence.len());

    let path = dir
        .path()
        .join(format!("{}.confidence.tif", tile.replace('/', "_")));
    let info = gdalinfo_json(path);
    let band = &info["bands"][0];
    assert!(
        band["description"]
            .as_str()
            .unwrap()
            .starts_with("confidence of the height"),
        "{info}"
    );
    assert!(
        band.get("unit").is_none(),
        "a confidence has no unit: {info}"
    );

    let (mut with_height, mut distinct) = (0, std::collections::BTreeSet::new());
    for (h, c) in heights.iter().zip(&confidence) {
        if h.2.is_nan() {
            assert!(c.2.is_nan() || c.2 == 0.0, "no height, confidence {}", c.2);
            continue;
        }
        assert!((0.0..=1.0).contains(&c.2), "confidence {} at {h:?}", c.2);
        with_height += 1;
        distinct.insert((c.2 * 1000.0).round() as i64);
    }
    assert!(with_height > 30_000, "{with_height} pixels with a height");
    assert!(
        distinct.len() > 5,
        "a stereo DSM's confidence varies: {} distinct values",
        distinct.len()
    );

    // At pixel centres the point query's bilinear value is the pixel's own.
    let samples = pixels_inside_data(&heights, 12);
    assert_eq!(samples.len(), 12);
    for i in samples {
        let (lon, lat) = mercator_to_lonlat(confidence[i].0, confidence[i].1);
        let point =
            http_get(&server.url(&format!("/layers/city/point?lon={lon}&lat={lat}"))).json();
        let served = point["confidence"].as_f64().expect("confidence");
        assert!(
            (served - confidence[i].2).abs() < 1e-4,
            "pixel {i}: /point {served}, tile {}",
            confidence[i].2
        );
    }
}

#[test]
fn a_dsm_rasters_confidence_is_one_where_it_has_heights_and_gdal_reads_it_through_wms() {
    let dir = tempfile::tempdir().unwrap();
    let server = serve_small_city(&[]);
    let tile = centre_tile(&server);
    let heights = tile_values(&server, &tile, "tif", dir.path());
    let confidence = tile_values(&server, &tile, "confidence.tif", dir.path());
    for (h, c) in heights.iter().zip(&confidence) {
        assert_eq!(h.2.is_nan(), c.2.is_nan(), "height {h:?}, confidence {c:?}");
        assert!(
            c.2.is_nan() || c.2 == 1.0,
            "a measured DSM's confidence: {c:?}"
        );
    }

    let description = server.url("/layers/demo/gdal_wms.xml?values=confidence");
    let info = gdalinfo_json(&description);
    assert_eq!(info["bands"][0]["type"], "Float32", "{info}");
    // Pixels with heights, and one without: the WMS raster's nodata there.
    let empty = heights.iter().position(|h| h.2.is_nan());
    for i in pixels_inside_data(&heights, 4).into_iter().chain(empty) {
        let (lon, lat) = mercator_to_lonlat(confidence[i].0, confidence[i].1);
        let read: f64 = run(Command::new("gdallocationinfo")
            .args(["-valonly", "-wgs84"])
            .arg(&description)
            .args([lon.to_string(), lat.to_string()])
            .env("GDAL_DEFAULT_WMS_CACHE_PATH", dir.path().join("wmscache")))
        .trim()
        .parse()
        .unwrap_or(f64::NAN);
        let tile_value = confidence[i].2;
        assert!(
            (read - tile_value).abs() < 1e-6 || (read.is_nan() && tile_value.is_nan()),
            "pixel {i}: GDAL WMS {read}, tile {tile_value}"
        );
    }
    let bad = http_get(&server.url("/layers/demo/gdal_wms.xml?values=slope"));
    assert_eq!(bad.status, 400, "{}", bad.text());
}
