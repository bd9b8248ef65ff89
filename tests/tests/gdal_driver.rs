//! The GDAL driver DSMTILES end to end: real GDAL tools and real QGIS against a running
//! `dsmtiles serve` on a synthetic scene's DSM.

use std::path::Path;
use std::process::{Command, Output};

use dsmtiles_tests::gdal::{
    assert_labelled_as_heights, gdal_xyz, gdalinfo_json, geotransform, ORIGIN_SHIFT_M,
};
use dsmtiles_tests::{
    gdal_plugin_dir, http_get, serve_small_city, small_city, stderr, stdout, ServerProcess,
};

fn start_server() -> ServerProcess {
    serve_small_city(&[])
}

fn connection(server: &ServerProcess) -> String {
    format!("DSMTILES:{}", server.url("/layers/demo"))
}

/// Full-resolution pixel (col, row) of the DSMTILES dataset at the layer's centre.
fn layer_centre_px(server: &ServerProcess, geotransform: &[f64]) -> (i64, i64) {
    let (lon, lat) = server.layer_centre("demo");
    let x = lon / 180.0 * ORIGIN_SHIFT_M;
    let y = (std::f64::consts::FRAC_PI_4 + lat.to_radians() / 2.0)
        .tan()
        .ln()
        * 6_378_137.0;
    (
        ((x - geotransform[0]) / geotransform[1]) as i64,
        ((y - geotransform[3]) / geotransform[5]) as i64,
    )
}

fn geotransform_of(conn: &str) -> [f64; 6] {
    geotransform(&serde_json::from_str(&gdal_ok("gdalinfo", &["-json", conn])).unwrap())
}

/// Puts the DSMTILES plugin on GDAL's driver path, or keeps GDAL to its own drivers.
fn with_plugin_or_not(command: &mut Command, with_plugin: bool) -> &mut Command {
    if with_plugin {
        command.env("GDAL_DRIVER_PATH", gdal_plugin_dir())
    } else {
        command
            .env_remove("GDAL_DRIVER_PATH")
            .env("GDAL_SKIP", "DSMTILES")
    }
}

/// A GDAL command, bounded in time, with or without the DSMTILES plugin.
fn gdal_command(tool: &str, args: &[&str], with_plugin: bool) -> Output {
    let mut command = Command::new("timeout");
    command.arg("120").arg(tool).args(args);
    with_plugin_or_not(&mut command, with_plugin)
        .output()
        .unwrap_or_else(|e| panic!("{tool}: {e} (gdal-bin installed?)"))
}

fn gdal_ok(tool: &str, args: &[&str]) -> String {
    gdal_command_ok(tool, args, true)
}

fn gdal_command_ok(tool: &str, args: &[&str], with_plugin: bool) -> String {
    let out = gdal_command(tool, args, with_plugin);
    assert!(
        out.status.success(),
        "{tool} {args:?} failed:\n{}{}",
        stdout(&out),
        stderr(&out)
    );
    stdout(&out)
}

/// `gdallocationinfo -valonly -wgs84 OPTIONS SOURCE LON LAT`: the value there.
fn value_at(source: &str, options: &[&str], (lon, lat): (f64, f64), with_plugin: bool) -> f64 {
    let (lon, lat) = (lon.to_string(), lat.to_string());
    let mut args = vec!["-valonly", "-wgs84"];
    args.extend_from_slice(options);
    args.extend([source, lon.as_str(), lat.as_str()]);
    gdal_command_ok("gdallocationinfo", &args, with_plugin)
        .trim()
        .parse()
        .expect("gdallocationinfo prints a number")
}

/// Single-band Float32 raster: (width, height, values, geotransform) through GDAL's own reader.
fn read_float_raster(path: &Path) -> (usize, usize, Vec<f32>, [f64; 6]) {
    let info = gdalinfo_json(path);
    let size = info["size"].as_array().expect("size");
    let (w, h) = (
        size[0].as_u64().unwrap() as usize,
        size[1].as_u64().unwrap() as usize,
    );
    let values: Vec<f32> = gdal_xyz(path)
        .into_iter()
        .map(|(_, _, v)| v as f32)
        .collect();
    assert_eq!(
        values.len(),
        w * h,
        "XYZ of {} has the wrong count",
        path.display()
    );
    (w, h, values, geotransform(&info))
}

/// A server tile's values, read by GDAL from the bytes the server sent.
fn decode_tile(bytes: &[u8]) -> Vec<f32> {
    let file = tempfile::Builder::new().suffix(".tif").tempfile().unwrap();
    std::fs::write(file.path(), bytes).unwrap();
    let (w, h, values, _) = read_float_raster(file.path());
    assert_eq!((w, h), (256, 256), "server tile size");
    values
}

#[test]
fn gdalinfo_shows_driver_size_srs_blocks_overviews_and_nodata() {
    let server = start_server();
    let info = gdal_ok("gdalinfo", &[&connection(&server)]);
    assert!(
        info.contains("Driver: DSMTILES/dsmtiles DSM tile server"),
        "{info}"
    );
    assert!(
        info.contains("Pseudo-Mercator") || info.contains("3857"),
        "SRS missing:\n{info}"
    );
    assert!(info.contains("Block=256x256 Type=Float32"), "{info}");
    assert!(info.contains("Overviews:"), "no overviews:\n{info}");
    assert!(
        info.to_ascii_lowercase().contains("nodata value=nan"),
        "{info}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&gdal_ok("gdalinfo", &["-json", &connection(&server)])).unwrap();
    // What the band holds, as the dsm command's rasters say it.
    assert_labelled_as_heights(&json);
    let size = json["size"].as_array().unwrap();
    assert_eq!(size[0].as_u64().unwrap() % 256, 0, "width is whole tiles");
    let overviews = json["bands"][0]["overviews"].as_array().unwrap();
    // Each overview halves the size exactly: every level is tile-aligned.
    let mut expected = size[0].as_u64().unwrap();
    for ov in overviews {
        expected /= 2;
        assert_eq!(ov["size"][0].as_u64().unwrap(), expected, "{ov}");
    }
}

#[test]
fn translate_window_equals_the_servers_tiles_pixel_for_pixel() {
    let server = start_server();
    let conn = connection(&server);
    let json: serde_json::Value =
        serde_json::from_str(&gdal_ok("gdalinfo", &["-json", &conn])).unwrap();
    let zoom: u32 = json["metadata"][""]["ZOOM"]
        .as_str()
        .expect("ZOOM metadata")
        .parse()
        .unwrap();
    let gt: Vec<f64> = json["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();

    // A 300×300 window around the layer's centre.
    let (cx, cy) = layer_centre_px(&server, &gt);
    let (x_off, y_off) = (cx - 150, cy - 150);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("window.tif");
    let srcwin = [
        x_off.to_string(),
        y_off.to_string(),
        "300".into(),
        "300".into(),
    ];
    gdal_ok(
        "gdal_translate",
        &[
            "-q",
            "-srcwin",
            &srcwin[0],
            &srcwin[1],
            &srcwin[2],
            &srcwin[3],
            &conn,
            out.to_str().unwrap(),
        ],
    );
    let (_, _, window, _) = read_float_raster(&out);

    let tile_x0 = ((gt[0] + ORIGIN_SHIFT_M) / (gt[1] * 256.0)).round() as i64;
    let tile_y0 = ((ORIGIN_SHIFT_M - gt[3]) / (gt[1] * 256.0)).round() as i64;
    let mut tiles = std::collections::HashMap::new();
    let mut compared = 0;
    for (i, &value) in window.iter().enumerate() {
        let (col, row) = (x_off + (i % 300) as i64, y_off + (i / 300) as i64);
        let (tx, ty) = (tile_x0 + col / 256, tile_y0 + row / 256);
        let tile = tiles.entry((tx, ty)).or_insert_with(|| {
            let r = http_get(&server.url(&format!("/layers/demo/tiles/{zoom}/{tx}/{ty}.tif")));
            match r.status {
                200 => decode_tile(&r.body),
                204 => vec![f32::NAN; 256 * 256],
                s => panic!("tile {zoom}/{tx}/{ty}: HTTP {s}: {}", r.text()),
            }
        });
        let expected = tile[((row % 256) * 256 + col % 256) as usize];
        assert!(
            value.to_bits() == expected.to_bits() || (value.is_nan() && expected.is_nan()),
            "pixel ({col}, {row}): GDAL {value} vs tile {expected}"
        );
        compared += usize::from(!value.is_nan());
    }
    assert!(tiles.len() >= 2, "window should span several tiles");
    assert!(
        compared > 300 * 300 / 2,
        "only {compared} valid pixels compared"
    );
}

#[test]
fn gdalwarp_to_utm_matches_the_truth_within_interpolation_error() {
    let server = start_server();
    let truth = small_city().join("truth_dsm.tif");
    let (tw, th, truth_values, tgt) = read_float_raster(&truth);
    let info: serde_json::Value =
        serde_json::from_str(&gdal_ok("gdalinfo", &["-json", truth.to_str().unwrap()])).unwrap();
    let epsg = info["stac"]["proj:epsg"]
        .as_u64()
        .expect("truth has an EPSG code");
    let te = [
        tgt[0],
        tgt[3] + tgt[5] * th as f64,
        tgt[0] + tgt[1] * tw as f64,
        tgt[3],
    ]
    .map(|v| v.to_string());
    let (tr, srs) = (tgt[1].to_string(), format!("EPSG:{epsg}"));
    let dir = tempfile::tempdir().unwrap();
    let warped = dir.path().join("utm.tif");
    gdal_ok(
        "gdalwarp",
        &[
            "-q", "-t_srs", &srs, "-tr", &tr, &tr, "-te", &te[0], &te[1], &te[2], &te[3], "-r",
            "bilinear",
        ]
        .into_iter()
        .chain([connection(&server).as_str(), warped.to_str().unwrap()])
        .collect::<Vec<_>>(),
    );
    let (ww, wh, warped_values, _) = read_float_raster(&warped);
    assert_eq!((ww, wh), (tw, th));
    let mut errors: Vec<f32> = truth_values
        .iter()
        .zip(&warped_values)
        .filter(|(t, w)| !t.is_nan() && !w.is_nan())
        .map(|(t, w)| (t - w).abs())
        .collect();
    let valid_share =
        errors.len() as f64 / truth_values.iter().filter(|v| !v.is_nan()).count() as f64;
    errors.sort_by(f32::total_cmp);
    let (median, p90) = (errors[errors.len() / 2], errors[errors.len() * 9 / 10]);
    eprintln!("gdalwarp of DSMTILES to {srs} vs truth: median |diff| {median:.3} m, p90 {p90:.3} m, valid {:.1} %", valid_share * 100.0);
    // Two bilinear resamplings (UTM -> 3857 tiles -> UTM) blur only building edges.
    assert!(median < 0.05, "median |diff| {median} m");
    assert!(p90 < 2.0, "p90 |diff| {p90} m");
    assert!(
        valid_share > 0.95,
        "only {:.1} % of the truth covered",
        valid_share * 100.0
    );
}

/// Lon/lat of the centre of a full-resolution pixel where the surface is locally flat, and its value.
fn flat_pixel(server: &ServerProcess, conn: &str) -> (f64, f64, f32) {
    const N: usize = 256;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("full.tif");
    let (cx, cy) = layer_centre_px(server, &geotransform_of(conn));
    let (x_off, y_off) = (cx - N as i64 / 2, cy - N as i64 / 2);
    let (x_off, y_off, n) = (x_off.to_string(), y_off.to_string(), N.to_string());
    gdal_ok(
        "gdal_translate",
        &[
            "-q",
            "-srcwin",
            &x_off,
            &y_off,
            &n,
            &n,
            conn,
            out.to_str().unwrap(),
        ],
    );
    let (_, _, v, gt) = read_float_raster(&out);
    // Bilinear interpolation reproduces a plane exactly, so at the centre of a locally planar
    // patch every resampling of the surface agrees.
    let planar = |col: usize, row: usize| {
        (row - 3..=row + 3).all(|r| {
            (col - 3..=col + 3).all(|c| {
                let at = |dc: isize, dr: isize| {
                    v[(r as isize + dr) as usize * N + (c as isize + dc) as usize]
                };
                let curvature = |a: f32, b: f32, c: f32| (a + c - 2.0 * b).abs();
                let edge = r == row - 3 || r == row + 3 || c == col - 3 || c == col + 3;
                at(0, 0).is_finite()
                    && (edge
                        || (curvature(at(-1, 0), at(0, 0), at(1, 0)) < 0.002
                            && curvature(at(0, -1), at(0, 0), at(0, 1)) < 0.002))
            })
        })
    };
    let (col, row) = (4..N - 4)
        .flat_map(|row| (4..N - 4).map(move |col| (col, row)))
        .find(|&(col, row)| planar(col, row))
        .expect("no planar 7×7 patch near the centre of the layer");
    let x = gt[0] + (col as f64 + 0.5) * gt[1];
    let y = gt[3] + (row as f64 + 0.5) * gt[5];
    let lon = x / ORIGIN_SHIFT_M * 180.0;
    let lat = (2.0 * (y / 6_378_137.0).exp().atan() - std::f64::consts::FRAC_PI_2).to_degrees();
    (lon, lat, v[row * N + col])
}

#[test]
fn gdallocationinfo_agrees_with_the_servers_point() {
    let server = start_server();
    let conn = connection(&server);
    let (lon, lat, _) = flat_pixel(&server, &conn);
    let value = value_at(&conn, &[], (lon, lat), true);
    let point = http_get(&server.url(&format!("/layers/demo/point?lon={lon}&lat={lat}"))).json();
    let served = point["height_m"].as_f64().expect("height_m");
    assert!(
        (value - served).abs() < 0.01,
        "gdallocationinfo {value} vs /point {served}"
    );
}

/// GDAL with its own drivers only: the DSMTILES plugin is not on the driver path.
fn gdal_without_plugin_ok(tool: &str, args: &[&str]) -> String {
    gdal_command_ok(tool, args, false)
}

/// Both rasters through `gdal_translate ARGS`, read back pixel for pixel.
fn translated_pair(conn: &str, wms_url: &str, args: &[&str]) -> (Vec<f32>, Vec<f32>) {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("plugin.tif"), dir.path().join("wms.tif"));
    let run = |source: &str, out: &Path, with_plugin: bool| {
        let mut all = vec!["-q"];
        all.extend_from_slice(args);
        all.extend_from_slice(&[source, out.to_str().unwrap()]);
        gdal_command_ok("gdal_translate", &all, with_plugin);
        read_float_raster(out).2
    };
    (run(conn, &a, true), run(wms_url, &b, false))
}

#[test]
fn gdal_wms_description_reads_the_plugins_raster_with_gdals_own_driver() {
    let server = start_server();
    let conn = connection(&server);
    let layers = http_get(&server.url("/layers")).json();
    let path = layers[0]["gdal_wms"].as_str().expect("gdal_wms in /layers");
    let wms_url = server.url(path);
    let plugin: serde_json::Value =
        serde_json::from_str(&gdal_ok("gdalinfo", &["-json", &conn])).unwrap();
    let wms: serde_json::Value =
        serde_json::from_str(&gdal_without_plugin_ok("gdalinfo", &["-json", &wms_url])).unwrap();

    assert_eq!(wms["driverShortName"], "WMS");
    assert_eq!(wms["size"], plugin["size"]);
    let (gp, gw) = (geotransform(&plugin), geotransform(&wms));
    for i in 0..6 {
        assert!(
            (gp[i] - gw[i]).abs() < 1e-6,
            "geotransform {gw:?} vs {gp:?}"
        );
    }
    let band = &wms["bands"][0];
    assert_eq!(band["type"], "Float32");
    assert_eq!(band["noDataValue"], "NaN");
    assert_eq!(
        band["overviews"].as_array().map(Vec::len),
        plugin["bands"][0]["overviews"].as_array().map(Vec::len)
    );
    assert!(wms["coordinateSystem"]["wkt"]
        .as_str()
        .unwrap()
        .contains("Pseudo-Mercator"));

    let (cx, cy) = layer_centre_px(&server, &gp);
    let srcwin = [
        (cx - 150).to_string(),
        (cy - 150).to_string(),
        "300".into(),
        "300".into(),
    ];
    let full_res = ["-srcwin", &srcwin[0], &srcwin[1], &srcwin[2], &srcwin[3]];
    let overview = ["-outsize", "12.5%", "12.5%"];
    for args in [&full_res[..], &overview[..]] {
        let (a, b) = translated_pair(&conn, &wms_url, args);
        assert_eq!(a.len(), b.len());
        let same = a
            .iter()
            .zip(&b)
            .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()));
        assert!(
            same,
            "gdal_translate {args:?}: the WMS description's pixels differ from the plugin's"
        );
        let valid = b.iter().filter(|v| !v.is_nan()).count();
        assert!(
            valid > b.len() / 10,
            "{args:?}: only {valid} of {} valid",
            b.len()
        );
    }
}

/// `-oo HEIGHTS=EGM96` (the plugin) and `gdal_wms.xml?heights=egm96` (GDAL's WMS driver)
/// read heights above the geoid: cs2cs's conversion of the ellipsoidal pixel, labelled so.
#[test]
fn geoid_heights_through_the_plugin_and_the_wms_description() {
    let server = start_server();
    let conn = connection(&server);
    let (lon, lat, _) = flat_pixel(&server, &conn);
    let ellipsoidal = value_at(&conn, &[], (lon, lat), true);
    let want = dsmtiles_tests::gdal::cs2cs_egm96_heights(&[(lon, lat, ellipsoidal)])[0];
    assert!(
        (ellipsoidal - want).abs() > 0.5,
        "the geoid is about a metre up here"
    );
    let wms = server.url("/layers/demo/gdal_wms.xml?heights=egm96");
    for (got, how) in [
        (
            value_at(&conn, &["-oo", "HEIGHTS=EGM96"], (lon, lat), true),
            "plugin",
        ),
        (value_at(&wms, &[], (lon, lat), false), "GDAL WMS"),
    ] {
        assert!(
            (got - want).abs() < 0.01,
            "{how}: {got} m, cs2cs says {want} m"
        );
    }
    let info: serde_json::Value = serde_json::from_str(&gdal_ok(
        "gdalinfo",
        &["-json", "-oo", "HEIGHTS=EGM96", &conn],
    ))
    .unwrap();
    assert_eq!(
        info["bands"][0]["description"],
        "height above the EGM96 geoid"
    );
    assert_eq!(info["metadata"][""]["VERTICAL_REFERENCE"], "EGM96 geoid");
    let bad = gdal_command("gdalinfo", &["-oo", "HEIGHTS=GEOID", &conn], true);
    assert!(!bad.status.success());
    assert!(
        stderr(&bad).contains("expected ELLIPSOID or EGM96"),
        "{}",
        stderr(&bad)
    );
}

/// `-oo VALUES=CONFIDENCE` reads the heights' confidence: the point query's, labelled as
/// a confidence (no unit, no vertical reference).
#[test]
fn the_plugin_reads_the_confidence_with_values_confidence() {
    let server = start_server();
    let conn = connection(&server);
    let (lon, lat, _) = flat_pixel(&server, &conn);
    let read = value_at(&conn, &["-oo", "VALUES=CONFIDENCE"], (lon, lat), true);
    let point = http_get(&server.url(&format!("/layers/demo/point?lon={lon}&lat={lat}"))).json();
    let served = point["confidence"].as_f64().expect("confidence");
    assert!(
        (read - served).abs() < 1e-6,
        "plugin {read}, /point {served}"
    );
    let info: serde_json::Value = serde_json::from_str(&gdal_ok(
        "gdalinfo",
        &["-json", "-mm", "-oo", "VALUES=CONFIDENCE", &conn],
    ))
    .unwrap();
    let band = &info["bands"][0];
    assert_eq!(
        band["description"], "confidence of the height, 0 to 1",
        "{info}"
    );
    assert!(band.get("unit").is_none(), "{info}");
    assert!(
        info["metadata"][""].get("VERTICAL_REFERENCE").is_none(),
        "{info}"
    );
    // A DSM raster's heights are measured: confidence 1 wherever it has data.
    assert_eq!(
        (band["computedMin"].as_f64(), band["computedMax"].as_f64()),
        (Some(1.0), Some(1.0)),
        "{info}"
    );
    let bad = gdal_command("gdalinfo", &["-oo", "VALUES=SLOPE", &conn], true);
    assert!(!bad.status.success());
    assert!(
        stderr(&bad).contains("expected HEIGHTS or CONFIDENCE"),
        "{}",
        stderr(&bad)
    );
}

#[test]
fn a_server_that_goes_away_mid_read_gives_a_gdal_error_not_a_hang() {
    let server = start_server();
    let conn = connection(&server);
    let pid = server.pid();
    // Open (TileJSON answered), then the server dies before any block is read.
    let script = format!(
        "import os, signal, sys\nfrom osgeo import gdal\ngdal.UseExceptions()\nds = gdal.Open({conn:?})\nos.kill({pid}, signal.SIGKILL)\n\
         try:\n    ds.GetRasterBand(1).ReadAsArray(0, 0, 512, 512)\n    print('READ-SUCCEEDED')\nexcept RuntimeError as e:\n    print('GDAL-ERROR', e)\n"
    );
    let out = Command::new("timeout")
        .args(["60", "/usr/bin/python3", "-c", &script])
        .env("GDAL_DRIVER_PATH", gdal_plugin_dir())
        .output()
        .expect("python3 with osgeo (python3-gdal)");
    let text = stdout(&out);
    assert!(
        out.status.code() != Some(124),
        "GDAL hung after the server went away"
    );
    assert!(
        text.contains("GDAL-ERROR") && text.contains("DSMTILES"),
        "{text}{}",
        stderr(&out)
    );
    drop(server);
}

#[test]
fn qgis_renders_the_layer_and_samples_the_servers_value() {
    let qgis_ok = Command::new("/usr/bin/python3")
        .args(["-c", "import qgis.core"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(qgis_ok, "python3-qgis is not installed: run scripts/setup");
    let server = start_server();
    let conn = connection(&server);
    let (lon, lat, _) = flat_pixel(&server, &conn);
    let served = http_get(&server.url(&format!("/layers/demo/point?lon={lon}&lat={lat}"))).json()
        ["height_m"]
        .as_f64()
        .unwrap();
    // Through the plugin, and through GDAL's own WMS driver with no plugin on the path.
    let wms_url = server.url("/layers/demo/gdal_wms.xml");
    for (source, plugin) in [(conn.as_str(), true), (wms_url.as_str(), false)] {
        let result = qgis_render(source, plugin, lon, lat);
        assert_eq!(result["valid"], true, "{source}: {result}");
        assert_eq!(result["crs"], "EPSG:3857", "{source}: {result}");
        assert!(
            result["nonempty_pixels"].as_u64().unwrap() > 1000,
            "{source}: rendered PNG is empty: {result}"
        );
        let sampled = result["value"].as_f64().expect("QGIS sampled a value");
        assert!(
            (sampled - served).abs() < 0.01,
            "{source}: QGIS {sampled} vs /point {served}"
        );
    }
}

/// Runs tests/qgis/render_layer.py on a raster source: its JSON result.
fn qgis_render(source: &str, with_plugin: bool, lon: f64, lat: f64) -> serde_json::Value {
    let png = std::env::temp_dir().join(format!("dsmtiles-qgis-render-{with_plugin}.png"));
    let result = dsmtiles_tests::qgis_script_with(
        "render_layer.py",
        &[
            source,
            png.to_str().unwrap(),
            &lon.to_string(),
            &lat.to_string(),
        ],
        |command| {
            with_plugin_or_not(command, with_plugin);
        },
    );
    eprintln!("QGIS rendered {source} to {}: {result}", png.display());
    result
}
