//! Slope and aspect tiles against `gdaldem slope` and `gdaldem aspect` (values) and
//! `gdaldem color-relief` (colours, with the TileJSON's legend as the colour table) on the
//! mosaic of the same GeoTIFF tiles and their neighbours; and as QGIS shows them.

use std::process::Command;

use dsmtiles_tests::gdal::{gdal_xyz, gdaldem_of_tile, gdalinfo_json, run, tile_of};
use dsmtiles_tests::{http_get, png_rgba, serve_small_city, ServerProcess};

/// The zoom below the layer's finest and the tile there at the layer's centre.
fn centre_tile(server: &ServerProcess) -> (u32, u32, u32) {
    let (lon, lat) = server.layer_centre("demo");
    let z = server.layer_maxzoom("demo") - 1;
    let (x, y) = tile_of(lon, lat, z);
    (z, x, y)
}

/// Values of band `band` of a raster, row-major.
fn band_values(raster: &std::path::Path, band: u32, dir: &std::path::Path) -> Vec<f64> {
    let out = dir.join(format!("band{band}.tif"));
    run(Command::new("gdal_translate")
        .args(["-q", "-b", &band.to_string()])
        .arg(raster)
        .arg(&out));
    gdal_xyz(&out).into_iter().map(|p| p.2).collect()
}

#[test]
fn slope_tiles_are_gdaldems_slope_of_the_heights_across_tile_edges() {
    let dir = tempfile::tempdir().unwrap();
    let server = serve_small_city(&[]);
    let (z, x, y) = centre_tile(&server);
    let expected_path = gdaldem_of_tile(
        |tx, ty| server.url(&format!("/layers/demo/tiles/{z}/{tx}/{ty}.tif")),
        (z, x, y),
        "slope",
        &[],
        dir.path(),
    );
    let expected: Vec<f64> = gdal_xyz(&expected_path).into_iter().map(|p| p.2).collect();
    let gdaldem_nodata = gdalinfo_json(&expected_path)["bands"][0]["noDataValue"]
        .as_f64()
        .unwrap();

    let served = http_get(&server.url(&format!("/layers/demo/tiles/{z}/{x}/{y}.slope.tif")));
    assert_eq!(served.status, 200, "{}", served.text());
    assert_eq!(
        served.header("content-type"),
        Some("image/tiff; application=geotiff")
    );
    let ours_path = dir.path().join("ours.tif");
    std::fs::write(&ours_path, &served.body).unwrap();
    let info = gdalinfo_json(&ours_path);
    assert_eq!(info["bands"][0]["unit"], "degree", "{info}");
    assert_eq!(
        info["bands"][0]["description"], "slope, degrees from horizontal",
        "{info}"
    );
    let ours: Vec<f64> = gdal_xyz(&ours_path).into_iter().map(|p| p.2).collect();
    assert_eq!(ours.len(), expected.len());
    let (mut compared, mut edge_compared, mut steep) = (0, 0, 0);
    for (i, (&ours, &gdal)) in ours.iter().zip(&expected).enumerate() {
        let (col, row) = (i % 256, i / 256);
        if gdal == gdaldem_nodata || gdal.is_nan() {
            assert!(
                ours.is_nan(),
                "pixel ({col}, {row}): gdaldem has nodata, we {ours}"
            );
            continue;
        }
        assert!(
            (ours - gdal).abs() < 0.01,
            "pixel ({col}, {row}): ours {ours}°, gdaldem {gdal}°"
        );
        compared += 1;
        edge_compared += usize::from(col == 0 || col == 255 || row == 0 || row == 255);
        steep += usize::from(gdal > 30.0);
    }
    eprintln!("{compared} slopes compared, {edge_compared} on the edges, {steep} above 30°");
    assert!(compared > 30_000, "{compared} pixels with a slope");
    // (Without the neighbours' ring none would be: a 3×3 window needs them.)
    assert!(edge_compared > 500, "{edge_compared} edge pixels");
    assert!(steep > 100, "a city has walls: {steep} pixels above 30°");
}

#[test]
fn aspect_tiles_are_gdaldems_aspect_of_the_heights_across_tile_edges() {
    let dir = tempfile::tempdir().unwrap();
    let server = serve_small_city(&[]);
    let (z, x, y) = centre_tile(&server);
    let tile_url = |tx: u32, ty: u32| server.url(&format!("/layers/demo/tiles/{z}/{tx}/{ty}.tif"));
    let aspect_path = gdaldem_of_tile(tile_url, (z, x, y), "aspect", &[], dir.path());
    let expected: Vec<f64> = gdal_xyz(&aspect_path).into_iter().map(|p| p.2).collect();
    let nodata = gdalinfo_json(&aspect_path)["bands"][0]["noDataValue"]
        .as_f64()
        .unwrap();
    let slope_path = gdaldem_of_tile(tile_url, (z, x, y), "slope", &[], dir.path());
    let slope: Vec<f64> = gdal_xyz(&slope_path).into_iter().map(|p| p.2).collect();

    let served = http_get(&server.url(&format!("/layers/demo/tiles/{z}/{x}/{y}.aspect.tif")));
    assert_eq!(served.status, 200, "{}", served.text());
    let ours_path = dir.path().join("aspect.tif");
    std::fs::write(&ours_path, &served.body).unwrap();
    let info = gdalinfo_json(&ours_path);
    assert_eq!(info["bands"][0]["unit"], "degree", "{info}");
    let ours: Vec<f64> = gdal_xyz(&ours_path).into_iter().map(|p| p.2).collect();
    let (mut compared, mut flat, mut quadrants) = (0, 0, [0; 4]);
    for (i, (&ours, &gdal)) in ours.iter().zip(&expected).enumerate() {
        let (col, row) = (i % 256, i / 256);
        if gdal == nodata || gdal.is_nan() {
            // Flat (no direction) or missing heights. Single-precision sums can also cancel
            // a gradient of a few millimetres that double precision keeps.
            assert!(
                ours.is_nan() || slope[i] < 0.05,
                "pixel ({col}, {row}): gdaldem has none, we {ours}° (slope {}°)",
                slope[i]
            );
            flat += 1;
            continue;
        }
        // Directions of nearly flat windows hang on the last bits of the sums.
        if slope[i] < 0.5 {
            continue;
        }
        assert!(
            (0.0..360.0).contains(&ours),
            "pixel ({col}, {row}): {ours}°"
        );
        let difference = (ours - gdal).rem_euclid(360.0);
        let difference = difference.min(360.0 - difference);
        // gdaldem sums the window in single precision, we in double: on gentle slopes its
        // directions are a few hundredths of a degree off.
        let tolerance = if slope[i] > 5.0 { 0.01 } else { 0.05 };
        assert!(
            difference < tolerance,
            "pixel ({col}, {row}): ours {ours}°, gdaldem {gdal}° (slope {}°)",
            slope[i]
        );
        compared += 1;
        quadrants[(gdal / 90.0) as usize % 4] += 1;
    }
    eprintln!("{compared} aspects compared, {flat} flat or empty, per quadrant {quadrants:?}");
    assert!(compared > 10_000, "{compared} sloping pixels");
    assert!(
        quadrants.iter().all(|&q| q > 500),
        "every way faced: {quadrants:?}"
    );
}

#[test]
fn slope_pngs_are_gdaldems_colour_relief_of_the_slope_in_the_legends_colours() {
    let dir = tempfile::tempdir().unwrap();
    let server = serve_small_city(&[]);
    let tilejson = http_get(&server.url("/layers/demo/tilejson.json?format=slope")).json();
    let url = tilejson["tiles"][0].as_str().unwrap();
    assert!(url.ends_with("/tiles/{z}/{x}/{y}.slope.png"), "{tilejson}");
    let legend = &tilejson["legend"];
    assert_eq!(
        (&legend["title"], &legend["unit"]),
        (&"slope".into(), &"degree".into())
    );
    // The legend as gdaldem's colour table.
    let mut table = String::new();
    for stop in legend["stops"].as_array().unwrap() {
        let hex = stop["colour"].as_str().unwrap();
        let rgb: Vec<u8> = [1, 3, 5]
            .iter()
            .map(|&k| u8::from_str_radix(&hex[k..k + 2], 16).unwrap())
            .collect();
        table += &format!("{} {} {} {} 255\n", stop["value"], rgb[0], rgb[1], rgb[2]);
    }
    table += "nv 0 0 0 0\n";
    let table_path = dir.path().join("slope_colours.txt");
    std::fs::write(&table_path, &table).unwrap();

    let (z, x, y) = centre_tile(&server);
    let slope = gdaldem_of_tile(
        |tx, ty| server.url(&format!("/layers/demo/tiles/{z}/{tx}/{ty}.tif")),
        (z, x, y),
        "slope",
        &[],
        dir.path(),
    );
    let coloured = dir.path().join("coloured.tif");
    run(Command::new("gdaldem")
        .args(["color-relief", "-q", "-alpha"])
        .arg(&slope)
        .arg(&table_path)
        .arg(&coloured));
    let bands: Vec<Vec<f64>> = (1..=4)
        .map(|b| band_values(&coloured, b, dir.path()))
        .collect();

    let served = http_get(&server.url(&format!("/layers/demo/tiles/{z}/{x}/{y}.slope.png")));
    assert_eq!(served.status, 200, "{}", served.text());
    assert_eq!(served.header("content-type"), Some("image/png"));
    let ours = png_rgba(&served.body);
    assert_eq!(ours.len(), bands[0].len());
    let (mut opaque, mut colours) = (0, std::collections::HashSet::new());
    for (i, px) in ours.iter().enumerate() {
        let gdal: Vec<f64> = bands.iter().map(|b| b[i]).collect();
        let (col, row) = (i % 256, i / 256);
        assert_eq!(
            px[3] as f64, gdal[3],
            "pixel ({col}, {row}): alpha {} vs gdaldem's {}",
            px[3], gdal[3]
        );
        if px[3] == 0 {
            continue;
        }
        for k in 0..3 {
            assert!(
                (px[k] as f64 - gdal[k]).abs() <= 1.0,
                "pixel ({col}, {row}): ours {px:?}, gdaldem {gdal:?}"
            );
        }
        opaque += 1;
        colours.insert(*px);
    }
    assert!(opaque > 30_000, "{opaque} coloured pixels");
    assert!(colours.len() > 200, "{} colours", colours.len());
}

#[test]
fn empty_slope_tiles_are_204_or_nodata_and_qgis_draws_the_slope_layer() {
    let dir = tempfile::tempdir().unwrap();
    let server = serve_small_city(&[]);
    assert_eq!(
        http_get(&server.url("/layers/demo/tiles/18/0/0.slope.png")).status,
        204
    );
    let empty = http_get(&server.url("/layers/demo/tiles/18/0/0.slope.png?empty=tile"));
    assert_eq!(empty.status, 200);
    assert!(png_rgba(&empty.body).iter().all(|p| p[3] == 0));
    let empty = http_get(&server.url("/layers/demo/tiles/18/0/0.slope.tif?empty=tile"));
    assert_eq!(empty.status, 200);
    let path = dir.path().join("empty.tif");
    std::fs::write(&path, &empty.body).unwrap();
    assert!(gdal_xyz(&path).iter().all(|p| p.2.is_nan()));
    let bad = http_get(&server.url("/layers/demo/tiles/18/0/0.slope.jpg"));
    assert_eq!(bad.status, 404);
    assert!(bad.text().contains("slope.png"), "{}", bad.text());

    let tilejson = http_get(&server.url("/layers/demo/tilejson.json?format=slope")).json();
    let source = format!(
        "type=xyz&url={}&zmin={}&zmax={}",
        tilejson["tiles"][0].as_str().unwrap(),
        tilejson["minzoom"],
        tilejson["maxzoom"]
    );
    let bounds = server.layer_bounds("demo");
    let result =
        dsmtiles_tests::qgis_render_tiles(&source, &bounds, &dir.path().join("slope.png"), false);
    let (opaque, sampled) = (
        result["opaque_pixels"].as_u64().unwrap(),
        result["sampled"].as_u64().unwrap(),
    );
    assert!(opaque * 10 > sampled * 8, "{result}");
    let log = server.log();
    assert!(!log.contains("ERROR"), "the server logged errors:\n{log}");
}
