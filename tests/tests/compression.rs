//! Responses are gzip-compressed for clients that ask (JSON, XML, HTML), and tiles, already
//! compressed images, are sent as they are.

use std::io::Write;
use std::process::{Command, Stdio};

use dsmtiles_tests::{http, http_get, serve_small_city};

/// `gzip -dc` of `bytes`.
fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut child = Command::new("gzip")
        .arg("-dc")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("gzip");
    child.stdin.take().unwrap().write_all(bytes).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "not gzip data");
    out.stdout
}

#[test]
fn documents_are_gzipped_on_request_and_tiles_never() {
    let server = serve_small_city(&[]);
    let gzip = [("accept-encoding", "gzip")];
    for path in [
        "/openapi.json",
        "/layers",
        "/layers/demo/gdal_wms.xml",
        "/wmts/1.0.0/WMTSCapabilities.xml",
        "/",
        "/assets/viewer.js",
    ] {
        let plain = http_get(&server.url(path));
        let zipped = http("GET", &server.url(path), &gzip, None);
        assert_eq!(plain.header("content-encoding"), None, "{path}");
        assert_eq!(zipped.header("content-encoding"), Some("gzip"), "{path}");
        assert!(
            zipped.body.len() < plain.body.len(),
            "{path}: gzip made it bigger"
        );
        assert_eq!(gunzip(&zipped.body), plain.body, "{path}");
    }
    let tilejson = http_get(&server.url("/layers/demo/tilejson.json")).json();
    let z = tilejson["maxzoom"].as_u64().unwrap() as u32;
    let (lon, lat) = server.layer_centre("demo");
    let (x, y) = dsmtiles_tests::gdal::tile_of(lon, lat, z);
    for suffix in ["tif", "png", "hillshade.png"] {
        let url = server.url(&format!("/layers/demo/tiles/{z}/{x}/{y}.{suffix}"));
        let plain = http_get(&url);
        let asked = http("GET", &url, &gzip, None);
        assert_eq!(asked.status, 200, "{suffix}");
        assert_eq!(
            asked.header("content-encoding"),
            None,
            "{suffix} tiles are sent as they are"
        );
        assert_eq!(asked.body, plain.body, "{suffix}");
        assert_eq!(asked.header("etag"), plain.header("etag"), "{suffix}");
    }
}
