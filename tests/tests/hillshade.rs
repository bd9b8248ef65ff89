//! Hillshade tiles against `gdaldem hillshade` on the mosaic of the same GeoTIFF tiles and
//! their neighbours: the same shading, and no seams at tile edges.

use std::process::Command;

use dsmtiles_tests::gdal::{
    gdal_xyz, gdaldem_of_tile, gdalinfo_json, geotransform, run, tile_of, tile_origin_px,
    ORIGIN_SHIFT_M,
};
use dsmtiles_tests::{http_get, png_rgba, serve_small_city, ServerProcess};

fn start_server() -> ServerProcess {
    serve_small_city(&[])
}

/// Grey and alpha of a grey + alpha PNG.
fn decode_grey_alpha(png_bytes: &[u8]) -> (Vec<(u8, u8)>, u32) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(png_bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::GrayscaleAlpha);
    let pixels = buf[..info.buffer_size()]
        .chunks(2)
        .map(|p| (p[0], p[1]))
        .collect();
    (pixels, info.width)
}

/// Asserts that the served hillshade tile z/x/y (`query` its lighting) is gdaldem
/// hillshade's (`args` the same lighting) of the mosaic of the tile and its neighbours.
fn assert_hillshade_is_gdaldems(
    server: &ServerProcess,
    (z, x, y): (u32, u32, u32),
    query: &str,
    args: &[&str],
    dir: &std::path::Path,
) -> Vec<(u8, u8)> {
    // gdaldem's shading of the 3×3 block of GeoTIFF tiles around it, over that tile.
    let centre = gdaldem_of_tile(
        |tx, ty| server.url(&format!("/layers/demo/tiles/{z}/{tx}/{ty}.tif")),
        (z, x, y),
        "hillshade",
        args,
        dir,
    );
    let expected: Vec<f64> = gdal_xyz(&centre).into_iter().map(|p| p.2).collect();

    let served = http_get(&server.url(&format!(
        "/layers/demo/tiles/{z}/{x}/{y}.hillshade.png{query}"
    )));
    assert_eq!(served.status, 200, "{}", served.text());
    assert_eq!(served.header("content-type"), Some("image/png"));
    let (ours, width) = decode_grey_alpha(&served.body);
    assert_eq!((width, ours.len()), (256, expected.len()));
    let (mut shaded_px, mut off_by_one) = (0, 0);
    let mut levels = std::collections::HashSet::new();
    for (i, (&(grey, alpha), &gdal)) in ours.iter().zip(&expected).enumerate() {
        let (col, row) = (i % 256, i / 256);
        if gdal.is_nan() || gdal == 0.0 {
            assert_eq!(
                alpha, 0,
                "{query}: pixel ({col}, {row}): gdaldem has nodata, we shade {grey}"
            );
            continue;
        }
        assert_eq!(
            alpha, 255,
            "{query}: pixel ({col}, {row}): gdaldem shades {gdal}, ours is transparent"
        );
        let diff = (grey as f64 - gdal).abs();
        assert!(
            diff <= 1.0,
            "{query}: pixel ({col}, {row}): ours {grey}, gdaldem {gdal}"
        );
        off_by_one += usize::from(diff > 0.0);
        shaded_px += 1;
        levels.insert(grey);
    }
    // Edges included: the ring comes from the neighbouring tiles, as in the mosaic.
    let edge_shaded = ours
        .iter()
        .enumerate()
        .filter(|(i, p)| {
            (i % 256 == 0 || i % 256 == 255 || i / 256 == 0 || i / 256 == 255) && p.1 == 255
        })
        .count();
    assert!(shaded_px > 30_000, "{query}: {shaded_px} shaded pixels");
    eprintln!("{query}: {shaded_px} pixels shaded, {off_by_one} of them one level off gdaldem");
    // (Without the neighbours' ring none would be: a 3×3 window needs them.)
    assert!(
        edge_shaded > 500,
        "{query}: only {edge_shaded} of the 1020 edge pixels shaded"
    );
    assert!(levels.len() > 50, "{query}: {} grey levels", levels.len());
    assert!(
        off_by_one * 100 < shaded_px,
        "{query}: {off_by_one} of {shaded_px} pixels differ by 1"
    );
    ours
}

#[test]
fn hillshade_tiles_are_gdaldems_hillshade_of_the_heights_across_tile_edges() {
    let dir = tempfile::tempdir().unwrap();
    let server = start_server();
    let (lon, lat) = server.layer_centre("demo");
    let z = server.layer_maxzoom("demo") - 1;
    let (x, y) = tile_of(lon, lat, z);
    let default = assert_hillshade_is_gdaldems(
        &server,
        (z, x, y),
        "",
        &["-az", "315", "-alt", "45"],
        dir.path(),
    );
    // Another sun and exaggerated relief, as gdaldem's -az, -alt and -z.
    let lit = assert_hillshade_is_gdaldems(
        &server,
        (z, x, y),
        "?azimuth_deg=100&altitude_deg=25.5&z_factor=2.5",
        &["-az", "100", "-alt", "25.5", "-z", "2.5"],
        dir.path(),
    );
    let changed = default.iter().zip(&lit).filter(|(a, b)| a != b).count();
    assert!(changed > 20_000, "only {changed} pixels shaded differently");
}

#[test]
fn lighting_out_of_range_or_on_other_tiles_is_refused_and_tilejson_carries_it() {
    let server = start_server();
    let tile = "/layers/demo/tiles/18/0/0";
    for (query, status, names) in [
        ("hillshade.png?azimuth_deg=400", 422, "azimuth_deg"),
        ("hillshade.png?altitude_deg=-1", 422, "altitude_deg"),
        ("hillshade.png?z_factor=0", 422, "z_factor"),
        ("hillshade.png?z_factor=lots", 400, "z_factor"),
        ("tif?azimuth_deg=90", 400, "hillshade"),
    ] {
        let r = http_get(&server.url(&format!("{tile}.{query}")));
        assert_eq!(r.status, status, "{query}: {}", r.text());
        assert!(r.text().contains(names), "{query}: {}", r.text());
    }
    let tilejson = http_get(
        &server.url("/layers/demo/tilejson.json?format=hillshade&azimuth_deg=100&z_factor=2"),
    )
    .json();
    let url = tilejson["tiles"][0].as_str().unwrap();
    assert!(
        url.ends_with("/tiles/{z}/{x}/{y}.hillshade.png?azimuth_deg=100&z_factor=2"),
        "{tilejson}"
    );
    let refused =
        http_get(&server.url("/layers/demo/tilejson.json?format=hillshade&altitude_deg=91"));
    assert_eq!(refused.status, 422, "{}", refused.text());
}

#[test]
fn hillshade_tiles_are_listed_in_tilejson_and_empty_ones_are_204() {
    let server = start_server();
    let tilejson = http_get(&server.url("/layers/demo/tilejson.json?format=hillshade")).json();
    let url = tilejson["tiles"][0].as_str().unwrap();
    assert!(
        url.ends_with("/tiles/{z}/{x}/{y}.hillshade.png"),
        "{tilejson}"
    );
    assert!(tilejson.get("encoding").is_none(), "{tilejson}");
    let far = http_get(&server.url("/layers/demo/tiles/18/0/0.hillshade.png"));
    assert_eq!(far.status, 204);
    let empty = http_get(&server.url("/layers/demo/tiles/18/0/0.hillshade.png?empty=tile"));
    assert_eq!(empty.status, 200);
    let (pixels, _) = decode_grey_alpha(&empty.body);
    assert!(
        pixels.iter().all(|p| p.1 == 0),
        "an empty tile is transparent"
    );
}

/// Renders a QGIS "wms" provider source over `bounds` with tests/qgis/render_tiles.py: its
/// JSON result, after asserting that the layer is valid and mostly drawn.
fn qgis_render_shaded(source: &str, bounds: &[f64], png: &std::path::Path) -> serde_json::Value {
    let result = dsmtiles_tests::qgis_render_tiles(source, bounds, png, false);
    let (opaque, sampled) = (
        result["opaque_pixels"].as_u64().unwrap(),
        result["sampled"].as_u64().unwrap(),
    );
    // The layer's bounds fill the view: nearly all of it is shaded, in many greys.
    assert!(opaque * 10 > sampled * 8, "{result}");
    assert!(result["grey_levels"].as_u64().unwrap() > 50, "{result}");
    result
}

#[test]
fn qgis_shows_the_hillshade_as_an_xyz_and_as_a_wmts_layer() {
    let dir = tempfile::tempdir().unwrap();
    let server = start_server();
    let tilejson = http_get(&server.url("/layers/demo/tilejson.json?format=hillshade")).json();
    let bounds = server.layer_bounds("demo");
    let xyz = format!(
        "type=xyz&url={}&zmin={}&zmax={}",
        tilejson["tiles"][0].as_str().unwrap(),
        tilejson["minzoom"],
        tilejson["maxzoom"]
    );
    qgis_render_shaded(&xyz, &bounds, &dir.path().join("xyz.png"));
    let wmts = format!(
        "crs=EPSG:3857&format=image/png&layers=demo&styles=hillshade&tileMatrixSet=WebMercatorQuad&url={}",
        server.url("/wmts/1.0.0/WMTSCapabilities.xml")
    );
    qgis_render_shaded(&wmts, &bounds, &dir.path().join("wmts.png"));
    let log = server.log();
    assert!(
        !log.contains("ERROR"),
        "the server logged errors while QGIS read it:\n{log}"
    );
}

#[test]
fn gdals_wmts_driver_reads_the_hillshade_and_slope_tiles_pixel_for_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let server = start_server();
    let maxzoom = server.layer_maxzoom("demo");
    let (lon, lat) = server.layer_centre("demo");
    let (x, y) = tile_of(lon, lat, maxzoom);
    for (style, suffix) in [("", "hillshade"), (",style=slope", "slope")] {
        let source = format!(
            "WMTS:{},layer=demo{style}",
            server.url("/wmts/1.0.0/WMTSCapabilities.xml")
        );
        let info = gdalinfo_json(&source);
        assert_eq!(info["bands"].as_array().unwrap().len(), 4, "RGBA: {info}");
        let gt = geotransform(&info);
        let span = 2.0 * ORIGIN_SHIFT_M / 2f64.powi(maxzoom as i32);
        assert!(
            (gt[1] - span / 256.0).abs() < 1e-9,
            "full resolution is the max zoom: {gt:?}"
        );
        let (col, row) = tile_origin_px(&gt, maxzoom, x, y);
        let served = http_get(&server.url(&format!(
            "/layers/demo/tiles/{maxzoom}/{x}/{y}.{suffix}.png"
        )));
        let ours = png_rgba(&served.body);
        let band = |b: usize| -> Vec<f64> {
            let out = dir.path().join(format!("{suffix}_band{b}.tif"));
            run(Command::new("gdal_translate")
                .args(["-q", "-b", &b.to_string(), "-srcwin"])
                .args([col, row, 256, 256].map(|v| v.to_string()))
                .arg(&source)
                .arg(&out)
                // The WMTS driver caches tiles, by default in ./gdalwmscache.
                .env("GDAL_DEFAULT_WMS_CACHE_PATH", dir.path().join("wmscache")));
            gdal_xyz(&out).into_iter().map(|p| p.2).collect()
        };
        let bands: Vec<Vec<f64>> = (1..=4).map(band).collect();
        let mut compared = 0;
        for (i, px) in ours.iter().enumerate() {
            // Pixels of the tile outside the dataset's extent come back transparent from GDAL.
            if bands[3][i] == 0.0 && px[3] == 255 {
                continue;
            }
            assert_eq!(
                bands[3][i],
                f64::from(px[3]),
                "{suffix}: alpha of pixel {i}"
            );
            if px[3] == 255 {
                for k in 0..3 {
                    assert_eq!(bands[k][i], f64::from(px[k]), "{suffix}: pixel {i} {px:?}");
                }
                compared += 1;
            }
        }
        assert!(compared > 30_000, "{suffix}: {compared} pixels compared");
    }
}
