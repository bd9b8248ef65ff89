//! The tile server end to end: a real `dsmtiles serve` on loopback serving a DSM GeoTIFF
//! the test writes with GDAL from an analytic surface h = f(E, N) in UTM 40S, so expected
//! heights are known without dsmtiles. Tiles are read back with GDAL's own tools.

use std::path::{Path, PathBuf};
use std::process::Command;

use dsmtiles_tests::gdal::{
    assert_labelled_as_heights, gdal_transform, gdal_xyz, gdalinfo_json, run, tile_of,
    ORIGIN_SHIFT_M,
};
use dsmtiles_tests::{http, http_get, HttpResponse, ServerProcess};

const E0: f64 = 340_000.0;
const N_TOP: f64 = 7_690_000.0;
const PIXEL_M: f64 = 0.5;
const SIZE_PX: usize = 400;
const NODATA: f64 = -9999.0;
const UTM: &str = "EPSG:32740";

/// The analytic surface (m) at easting/northing.
fn f(e: f64, n: f64) -> f64 {
    let (de, dn) = (e - E0, n - (N_TOP - SIZE_PX as f64 * PIXEL_M));
    100.0 + 0.05 * de + 0.03 * dn + 3.0 * (de / 40.0).sin() * (dn / 55.0).cos()
}

/// Pixels of the 20×20 block in the north-east corner are nodata.
fn in_hole(col: usize, row: usize) -> bool {
    col >= SIZE_PX - 20 && row < 20
}

/// Writes the DSM as an ESRI ASCII grid and converts it with gdal_translate.
fn write_dsm(dir: &Path) -> PathBuf {
    let asc = dir.join("dsm.asc");
    let mut text = format!(
        "ncols {SIZE_PX}\nnrows {SIZE_PX}\nxllcorner {E0}\nyllcorner {}\ncellsize {PIXEL_M}\nNODATA_value {NODATA}\n",
        N_TOP - SIZE_PX as f64 * PIXEL_M
    );
    for row in 0..SIZE_PX {
        let n = N_TOP - (row as f64 + 0.5) * PIXEL_M;
        let line: Vec<String> = (0..SIZE_PX)
            .map(|col| {
                if in_hole(col, row) {
                    format!("{NODATA}")
                } else {
                    format!("{:.5}", f(E0 + (col as f64 + 0.5) * PIXEL_M, n))
                }
            })
            .collect();
        text.push_str(&line.join(" "));
        text.push('\n');
    }
    std::fs::write(&asc, text).unwrap();
    let tif = dir.join("dsm.tif");
    run(Command::new("gdal_translate")
        .args(["-q", "-ot", "Float32", "-a_srs", UTM])
        .arg(&asc)
        .arg(&tif));
    tif
}

struct Fixture {
    _dir: tempfile::TempDir,
    server: ServerProcess,
    /// Centre of the DSM in lon/lat.
    centre: (f64, f64),
}

fn start(extra: &[&str]) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let dsm = write_dsm(dir.path());
    let layer = format!("test={}", dsm.display());
    let mut args = vec!["--layer", layer.as_str(), "--log", "warn"];
    args.extend_from_slice(extra);
    let server = ServerProcess::start(&args);
    let c = (E0 + 100.0, N_TOP - 100.0);
    let centre = gdal_transform(&[c], UTM, "EPSG:4326")[0];
    Fixture {
        _dir: dir,
        server,
        centre,
    }
}

fn save(dir: &Path, name: &str, response: &HttpResponse) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, &response.body).unwrap();
    path
}

impl Fixture {
    /// POSTs a job request.
    fn post_job(&self, body: &serde_json::Value) -> HttpResponse {
        http(
            "POST",
            &self.server.url("/jobs"),
            &[("Content-Type", "application/json")],
            Some(body.to_string().as_bytes()),
        )
    }
}

fn metric(server: &ServerProcess, name_and_labels: &str) -> f64 {
    let text = http_get(&server.url("/metrics")).text();
    text.lines()
        .find_map(|l| {
            l.strip_prefix(name_and_labels)
                .and_then(|rest| rest.strip_prefix(' '))
        })
        .map(|v| v.trim().parse().unwrap())
        .unwrap_or(0.0)
}

const Z: u32 = 19;

#[test]
fn geotiff_tile_has_the_right_georeferencing_and_heights() {
    let fx = start(&[]);
    let (x, y) = tile_of(fx.centre.0, fx.centre.1, Z);
    let r = http_get(
        &fx.server
            .url(&format!("/layers/test/tiles/{Z}/{x}/{y}.tif")),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(r.header("content-type").unwrap().starts_with("image/tiff"));
    assert!(r.header("etag").is_some() && r.header("cache-control").unwrap().contains("max-age"));
    let dir = tempfile::tempdir().unwrap();
    let path = save(dir.path(), "tile.tif", &r);

    let info = gdalinfo_json(&path);
    assert_eq!(info["size"], serde_json::json!([256, 256]));
    assert_eq!(
        info["bands"].as_array().unwrap().len(),
        1,
        "single band, no mask"
    );
    assert_eq!(info["bands"][0]["type"], "Float32");
    assert_labelled_as_heights(&info);
    let nodata = &info["bands"][0]["noDataValue"];
    assert!(
        nodata
            .as_str()
            .is_some_and(|s| s.eq_ignore_ascii_case("nan")),
        "nodata {nodata}"
    );
    let wkt = info["coordinateSystem"]["wkt"].as_str().unwrap();
    assert!(wkt.contains("ID[\"EPSG\",3857]"), "{wkt}");
    let span = 2.0 * ORIGIN_SHIFT_M / 2f64.powi(Z as i32);
    let expected = [
        -ORIGIN_SHIFT_M + x as f64 * span,
        span / 256.0,
        0.0,
        ORIGIN_SHIFT_M - y as f64 * span,
        0.0,
        -span / 256.0,
    ];
    let gt: Vec<f64> = info["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for i in 0..6 {
        assert!(
            (gt[i] - expected[i]).abs() < 1e-6,
            "geotransform {gt:?}, expected {expected:?}"
        );
    }

    // Heights at the pixel centres against f, through GDAL's transform to UTM.
    let xyz = gdal_xyz(&path);
    assert_eq!(xyz.len(), 256 * 256);
    let utm = gdal_transform(
        &xyz.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>(),
        "EPSG:3857",
        UTM,
    );
    let mut worst: f64 = 0.0;
    let mut compared = 0;
    for (p, (e, n)) in xyz.iter().zip(&utm) {
        let inside = *e > E0 + PIXEL_M
            && *e < E0 + 200.0 - PIXEL_M
            && *n < N_TOP - 12.0
            && *n > N_TOP - 200.0 + PIXEL_M;
        if inside {
            assert!(p.2.is_finite(), "no height at E {e} N {n}");
            worst = worst.max((p.2 - f(*e, *n)).abs());
            compared += 1;
        }
    }
    assert!(
        compared > 10_000,
        "the tile should lie over the DSM ({compared} pixels compared)"
    );
    // Bilinear error of this surface at 0.5 m spacing is below 1 mm; Float32 adds ~10 µm.
    assert!(worst < 0.005, "worst height error {worst} m");
    eprintln!("geotiff tile {Z}/{x}/{y}: {compared} pixels, worst |h - f| = {worst:.5} m");
}

#[test]
fn png_tiles_decode_to_the_geotiff_heights_within_their_precision() {
    let fx = start(&[]);
    let (x, y) = tile_of(fx.centre.0, fx.centre.1, Z);
    let base = format!("/layers/test/tiles/{Z}/{x}/{y}");
    let dir = tempfile::tempdir().unwrap();
    for (suffix, px) in [("", 256usize), ("@2x", 512)] {
        let tif = http_get(&fx.server.url(&format!("{base}{suffix}.tif")));
        assert_eq!(tif.status, 200, "{}", tif.text());
        let heights: Vec<f64> = gdal_xyz(&save(dir.path(), &format!("t{suffix}.tif"), &tif))
            .iter()
            .map(|p| p.2)
            .collect();
        assert_eq!(heights.len(), px * px);
        for (ext, step, decode) in [
            (
                "png",
                0.1,
                (|r: f64, g: f64, b: f64| -10_000.0 + (r * 65_536.0 + g * 256.0 + b) * 0.1)
                    as fn(f64, f64, f64) -> f64,
            ),
            ("terrarium.png", 1.0 / 256.0, |r, g, b| {
                r * 256.0 + g + b / 256.0 - 32_768.0
            }),
        ] {
            let r = http_get(&fx.server.url(&format!("{base}{suffix}.{ext}")));
            assert_eq!(r.status, 200, "{}", r.text());
            assert_eq!(r.header("content-type"), Some("image/png"));
            let decoder = png::Decoder::new(std::io::Cursor::new(&r.body));
            let mut reader = decoder.read_info().unwrap();
            let mut buf = vec![0; reader.output_buffer_size().unwrap()];
            let info = reader.next_frame(&mut buf).unwrap();
            assert_eq!((info.width as usize, info.height as usize), (px, px));
            assert_eq!(info.color_type, png::ColorType::Rgb);
            let mut worst: f64 = 0.0;
            for (i, p) in buf[..info.buffer_size()].chunks_exact(3).enumerate() {
                let h = decode(p[0] as f64, p[1] as f64, p[2] as f64);
                if heights[i].is_finite() {
                    worst = worst.max((h - heights[i]).abs());
                } else {
                    assert!(
                        h.abs() < step,
                        "nodata should encode the default nodata height 0, got {h}"
                    );
                }
                assert_ne!(p, [0, 0, 0], "(0,0,0) must never be written");
            }
            // Rounded to the nearest step: at most half a step (+ Float32 noise).
            assert!(
                worst <= step / 2.0 + 1e-3,
                "{ext}{suffix}: worst {worst} for step {step}"
            );
        }
    }
}

#[test]
fn adjacent_tiles_agree_along_their_shared_edges() {
    let fx = start(&[]);
    let z = 20;
    let (x, y) = tile_of(fx.centre.0, fx.centre.1, z);
    let dir = tempfile::tempdir().unwrap();
    let get = |tx: u32, ty: u32| -> Vec<f64> {
        let r = http_get(
            &fx.server
                .url(&format!("/layers/test/tiles/{z}/{tx}/{ty}.tif")),
        );
        assert_eq!(r.status, 200);
        gdal_xyz(&save(dir.path(), &format!("{tx}_{ty}.tif"), &r))
            .iter()
            .map(|p| p.2)
            .collect()
    };
    let (a, east, south) = (get(x, y), get(x + 1, y), get(x, y + 1));
    let at = |t: &Vec<f64>, c: usize, r: usize| t[r * 256 + c];
    let median = |mut v: Vec<f64>| {
        v.retain(|d| d.is_finite());
        v.sort_by(|p, q| p.partial_cmp(q).unwrap());
        v[v.len() / 2]
    };
    // The step across the seam should look like the step between the last two columns
    // inside the tile (the surface's own gradient), not a jump.
    let seam_x = median(
        (0..256)
            .map(|r| (at(&east, 0, r) - at(&a, 255, r)).abs())
            .collect(),
    );
    let inner_x = median(
        (0..256)
            .map(|r| (at(&a, 255, r) - at(&a, 254, r)).abs())
            .collect(),
    );
    let seam_y = median(
        (0..256)
            .map(|c| (at(&south, c, 0) - at(&a, c, 255)).abs())
            .collect(),
    );
    let inner_y = median(
        (0..256)
            .map(|c| (at(&a, c, 255) - at(&a, c, 254)).abs())
            .collect(),
    );
    eprintln!("median step across seams: x {seam_x:.4} m (inside {inner_x:.4}), y {seam_y:.4} m (inside {inner_y:.4})");
    assert!(
        (seam_x - inner_x).abs() < 0.005,
        "x seam {seam_x} vs {inner_x}"
    );
    assert!(
        (seam_y - inner_y).abs() < 0.005,
        "y seam {seam_y} vs {inner_y}"
    );
}

#[test]
fn concurrent_requests_for_one_missing_tile_compute_it_once() {
    let fx = start(&[]);
    let (x, y) = tile_of(fx.centre.0, fx.centre.1, Z);
    let url = fx
        .server
        .url(&format!("/layers/test/tiles/{Z}/{x}/{y}.png"));
    let before = metric(&fx.server, "dsmtiles_tile_computations_all_total");
    let barrier = std::sync::Barrier::new(50);
    let bodies: Vec<Vec<u8>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..50)
            .map(|_| {
                s.spawn(|| {
                    barrier.wait();
                    let r = http_get(&url);
                    assert_eq!(r.status, 200, "{}", r.text());
                    r.body
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(
        bodies.iter().all(|b| b == &bodies[0]),
        "all answers carry the same tile"
    );
    let after = metric(&fx.server, "dsmtiles_tile_computations_all_total");
    assert_eq!(
        after - before,
        1.0,
        "50 concurrent requests should run one computation"
    );

    let hits = metric(
        &fx.server,
        &format!("dsmtiles_tile_requests_total{{zoom=\"{Z}\",cache=\"memory_hit\"}}"),
    );
    let started = std::time::Instant::now();
    let again = http_get(&url);
    let latency = started.elapsed();
    assert_eq!(again.status, 200);
    assert_eq!(again.body, bodies[0]);
    let hits_after = metric(
        &fx.server,
        &format!("dsmtiles_tile_requests_total{{zoom=\"{Z}\",cache=\"memory_hit\"}}"),
    );
    assert_eq!(
        hits_after - hits,
        1.0,
        "the repeat request is a memory-cache hit"
    );
    assert_eq!(
        metric(&fx.server, "dsmtiles_tile_computations_all_total"),
        after
    );
    eprintln!("cached tile latency (one request, loopback): {latency:?}");

    // ETag revalidation.
    let etag = again.header("etag").unwrap().to_string();
    let r = http("GET", &url, &[("If-None-Match", &etag)], None);
    assert_eq!(r.status, 304);
}

#[test]
fn disk_cache_serves_tiles_after_a_restart() {
    let cache = tempfile::tempdir().unwrap();
    let cache_dir = cache.path().to_str().unwrap().to_string();
    let fx = start(&["--cache-dir", &cache_dir]);
    let (x, y) = tile_of(fx.centre.0, fx.centre.1, Z);
    let path = format!("/layers/test/tiles/{Z}/{x}/{y}.tif");
    let first = http_get(&fx.server.url(&path));
    assert_eq!(first.status, 200);
    assert!(fx.server.terminate(), "graceful shutdown on SIGTERM");
    let dsm = fx._dir.path().join("dsm.tif");
    let layer = format!("test={}", dsm.display());
    let second = ServerProcess::start(&[
        "--layer",
        &layer,
        "--cache-dir",
        &cache_dir,
        "--log",
        "warn",
    ]);
    let r = http_get(&second.url(&path));
    assert_eq!(r.status, 200);
    assert_eq!(r.body, first.body);
    assert_eq!(metric(&second, "dsmtiles_tile_computations_all_total"), 0.0);
    assert_eq!(
        metric(
            &second,
            &format!("dsmtiles_tile_requests_total{{zoom=\"{Z}\",cache=\"disk_hit\"}}")
        ),
        1.0
    );
    // No temporary files are left beside the cached tiles.
    let leftovers = walk(cache.path())
        .into_iter()
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with(".tmp"))
        .count();
    assert_eq!(leftovers, 0);
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let p = entry.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn tiles_outside_coverage_are_204_and_bad_requests_are_problems() {
    let fx = start(&[]);
    let r = http_get(&fx.server.url("/layers/test/tiles/10/0/0.png"));
    assert_eq!(r.status, 204);
    assert!(r.body.is_empty());
    // Asked for, an explicit empty tile: NaN GeoTIFF, nodata-height PNG.
    let r = http_get(&fx.server.url("/layers/test/tiles/10/0/0.tif?empty=tile"));
    assert_eq!(r.status, 200);
    let dir = tempfile::tempdir().unwrap();
    let values = gdal_xyz(&save(dir.path(), "empty.tif", &r));
    assert_eq!(values.len(), 256 * 256);
    assert!(
        values.iter().all(|p| p.2.is_nan()),
        "empty GeoTIFF tile is all NaN"
    );
    let r = http_get(&fx.server.url("/layers/test/tiles/10/0/0@2x.png?empty=tile"));
    assert_eq!(r.status, 200);
    let mut reader = png::Decoder::new(std::io::Cursor::new(&r.body))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.width, 512);
    // Every pixel is the default nodata height 0 m: Terrain-RGB (1, 134, 160).
    assert!(buf[..info.buffer_size()]
        .chunks_exact(3)
        .all(|p| p == [1, 134, 160]));
    assert_eq!(
        http_get(&fx.server.url("/layers/test/tiles/10/0/0.png?empty=maybe")).status,
        400
    );

    let problem = |path: &str, status: u16, needle: &str| {
        let r = http_get(&fx.server.url(path));
        assert_eq!(r.status, status, "{path}: {}", r.text());
        assert_eq!(
            r.header("content-type"),
            Some("application/problem+json"),
            "{path}"
        );
        let p = r.json();
        assert_eq!(p["status"], status);
        let detail = p["detail"].as_str().unwrap();
        assert!(
            detail.contains(needle),
            "{path}: '{detail}' should mention '{needle}'"
        );
    };
    problem("/layers/nope/tiles/1/0/0.png", 404, "nope");
    problem("/layers/test/tiles/abc/0/0.png", 400, "abc");
    problem("/layers/test/tiles/2/4/0.png", 404, "x=4");
    problem("/layers/test/tiles/2/0/9.tif", 404, "y=9");
    problem("/layers/test/tiles/31/0/0.tif", 404, "zoom 31");
    problem("/layers/test/tiles/2/0/0.jpg", 404, "0.jpg");
    problem("/layers/test/point?lon=abc&lat=1", 400, "lon");
    problem("/layers/test/point?lat=1", 400, "lon");
    problem("/layers/test/point?lon=0&lat=89.9", 400, "89.9");
    problem("/layers/test/point?lon=10&lat=10", 404, "no elevation");
    problem("/no/such/route", 404, "no such resource");
    let r = http("DELETE", &fx.server.url("/layers"), &[], None);
    assert_eq!(r.status, 405);
    assert_eq!(r.header("content-type"), Some("application/problem+json"));
}

#[test]
fn point_query_interpolates_the_dsm() {
    let fx = start(&[]);
    let (e, n) = (E0 + 73.3, N_TOP - 121.7);
    let (lon, lat) = gdal_transform(&[(e, n)], UTM, "EPSG:4326")[0];
    let r = http_get(
        &fx.server
            .url(&format!("/layers/test/point?lon={lon}&lat={lat}")),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let v = r.json();
    let h = v["height_m"].as_f64().unwrap();
    assert!((h - f(e, n)).abs() < 0.005, "{h} vs {}", f(e, n));
    assert_eq!(v["confidence"], 1.0);
}

/// POSTs a profile request for the test layer.
fn post_profile(fx: &Fixture, body: &serde_json::Value) -> HttpResponse {
    http(
        "POST",
        &fx.server.url("/layers/test/profile"),
        &[("Content-Type", "application/json")],
        Some(body.to_string().as_bytes()),
    )
}

/// A line's samples hold the surface at their positions, spaced as asked, vertices
/// included; where the line runs off the layer they are null; points give what point
/// queries give; bad requests are problems.
#[test]
fn profile_samples_the_surface_along_a_line_and_at_points() {
    let fx = start(&[]);
    // 120 m east, then 180 m north-north-east, out of the layer (a 200 m square).
    let utm_vertices = [
        (E0 + 20.0, N_TOP - 150.0),
        (E0 + 140.0, N_TOP - 150.0),
        (E0 + 195.0, N_TOP + 30.0),
    ];
    let vertices = gdal_transform(&utm_vertices, UTM, "EPSG:4326");
    let coordinates: Vec<[f64; 2]> = vertices.iter().map(|&(lon, lat)| [lon, lat]).collect();
    let body = serde_json::json!({
        "geometry": {"type": "LineString", "coordinates": coordinates},
        "step_m": 2.0
    });
    let r = post_profile(&fx, &body);
    assert_eq!(r.status, 200, "{}", r.text());
    let profile = r.json();
    let samples = profile["samples"].as_array().unwrap();
    let distance = |s: &serde_json::Value| s["distance_m"].as_f64().unwrap();
    // 2 m apart or a little less where a leg ends, each vertex a sample.
    for w in samples.windows(2) {
        let gap = distance(&w[1]) - distance(&w[0]);
        assert!(gap > 1.5 && gap <= 2.0 + 1e-9, "samples {gap} m apart");
    }
    let at_vertex = |k: usize| {
        samples
            .iter()
            .find(|s| s["lon"] == coordinates[k][0] && s["lat"] == coordinates[k][1])
            .unwrap_or_else(|| panic!("vertex {k} is not a sample"))
    };
    assert_eq!(distance(at_vertex(0)), 0.0);
    // UTM 40S's scale at 55.45° E is within 10⁻⁴ of 1.
    assert!((distance(at_vertex(1)) - 120.0).abs() < 0.05);
    let length = profile["length_m"].as_f64().unwrap();
    assert!(
        (length - (120.0 + 55f64.hypot(180.0))).abs() < 0.1,
        "length {length} m"
    );
    assert_eq!(distance(samples.last().unwrap()), length);
    assert_eq!(samples.last().unwrap()["lon"], coordinates[2][0]);

    let lonlat: Vec<(f64, f64)> = samples
        .iter()
        .map(|s| (s["lon"].as_f64().unwrap(), s["lat"].as_f64().unwrap()))
        .collect();
    let utm = gdal_transform(&lonlat, "EPSG:4326", UTM);
    let (mut inside, mut null) = (0, 0);
    for (s, &(e, n)) in samples.iter().zip(&utm) {
        let interior = e > E0 + 1.0 && e < E0 + 189.0 && n > N_TOP - 199.0 && n < N_TOP - 1.0;
        if interior {
            let h = s["height_m"]
                .as_f64()
                .unwrap_or_else(|| panic!("({e}, {n}): {s}"));
            assert!((h - f(e, n)).abs() < 0.01, "({e}, {n}): {h} vs {}", f(e, n));
            inside += 1;
        } else if n > N_TOP + 1.0 {
            assert!(
                s["height_m"].is_null() && s["confidence"].is_null(),
                "({e}, {n}): {s}"
            );
            null += 1;
        }
    }
    assert!(inside > 100 && null > 10, "{inside} inside, {null} null");
    assert_eq!(
        profile["valid"].as_u64(),
        Some(samples.iter().filter(|s| s["height_m"].is_number()).count() as u64)
    );

    // The same samples as CSV, and as GeoJSON that GDAL's OGR reads as a point layer.
    let mut as_csv = body.clone();
    as_csv["format"] = "csv".into();
    let r = post_profile(&fx, &as_csv);
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("text/csv"));
    let text = r.text();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("distance_m,lon,lat,height_m,confidence"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), samples.len());
    for (row, s) in rows.iter().zip(samples) {
        // serde_json parses floats to within an ulp, not exactly.
        let lon = row[1].parse::<f64>().unwrap();
        assert!(
            (lon - s["lon"].as_f64().unwrap()).abs() < 1e-12,
            "{row:?} vs {s}"
        );
        let height = row[3].parse::<f64>().ok();
        match s["height_m"].as_f64() {
            Some(h) => assert!((height.unwrap() - h).abs() < 1e-4, "{row:?} vs {s}"),
            None => assert_eq!(row[3], "", "{row:?}"),
        }
    }
    let mut as_geojson = body.clone();
    as_geojson["format"] = "geojson".into();
    let r = post_profile(&fx, &as_geojson);
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("application/geo+json"));
    let dir = tempfile::tempdir().unwrap();
    let path = save(dir.path(), "profile.geojson", &r);
    let info = run(Command::new("ogrinfo").args(["-al", "-so"]).arg(&path));
    assert!(
        info.contains(&format!("Feature Count: {}", samples.len())),
        "{info}"
    );
    assert!(
        info.contains("Point") && info.contains("height_m: Real"),
        "{info}"
    );

    // Points: the same heights as point queries.
    let points = [coordinates[0], coordinates[1]];
    let r = post_profile(
        &fx,
        &serde_json::json!({"geometry": {"type": "MultiPoint", "coordinates": points}}),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    for (s, p) in r.json()["samples"].as_array().unwrap().iter().zip(points) {
        let q = http_get(
            &fx.server
                .url(&format!("/layers/test/point?lon={}&lat={}", p[0], p[1])),
        );
        assert_eq!(s["height_m"], q.json()["height_m"]);
        assert!(s.get("distance_m").is_none());
    }

    for (body, status, words) in [
        (
            serde_json::json!({"geometry": {"type": "LineString", "coordinates": [coordinates[0]]}}),
            422,
            "at least two",
        ),
        (
            serde_json::json!({"geometry": {"type": "MultiPoint", "coordinates": [[200.0, 0.0]]}}),
            422,
            "position 0",
        ),
        (
            serde_json::json!({"geometry": {"type": "LineString", "coordinates": coordinates}, "step_m": 0.0}),
            422,
            "step_m",
        ),
        (
            serde_json::json!({"geometry": {"type": "LineString", "coordinates": [[55.0, -21.0], [56.0, -21.0]]}, "step_m": 1.0}),
            413,
            "samples",
        ),
        (
            serde_json::json!({"geometry": {"type": "Polygon", "coordinates": []}}),
            422,
            "geometry",
        ),
    ] {
        let r = post_profile(&fx, &body);
        assert_eq!(r.status, status, "{body}: {}", r.text());
        assert_eq!(r.header("content-type"), Some("application/problem+json"));
        assert!(
            r.json()["detail"].as_str().unwrap().contains(words),
            "{body}: {}",
            r.text()
        );
    }
    let r = http(
        "POST",
        &fx.server.url("/layers/nope/profile"),
        &[("Content-Type", "application/json")],
        Some(body.to_string().as_bytes()),
    );
    assert_eq!(r.status, 404);
}

#[test]
fn layers_and_tilejson_describe_the_coverage() {
    let fx = start(&[]);
    let layers = http_get(&fx.server.url("/layers")).json();
    assert_eq!(layers[0]["name"], "test");
    let tj = http_get(&fx.server.url("/layers/test/tilejson.json")).json();
    assert_eq!(tj["tilejson"], "3.0.0");
    assert_eq!(tj["encoding"], "mapbox");
    assert!(tj["tiles"][0]
        .as_str()
        .unwrap()
        .ends_with("/layers/test/tiles/{z}/{x}/{y}.png"));
    let b: Vec<f64> = tj["bounds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // The bounds enclose the UTM square: the envelope of its corners in lon/lat.
    let corners = gdal_transform(
        &[
            (E0, N_TOP),
            (E0 + 200.0, N_TOP),
            (E0, N_TOP - 200.0),
            (E0 + 200.0, N_TOP - 200.0),
        ],
        UTM,
        "EPSG:4326",
    );
    let lons = corners.iter().map(|c| c.0);
    let lats = corners.iter().map(|c| c.1);
    let envelope = [
        lons.clone().fold(f64::MAX, f64::min),
        lats.clone().fold(f64::MAX, f64::min),
        lons.fold(f64::MIN, f64::max),
        lats.fold(f64::MIN, f64::max),
    ];
    for i in 0..4 {
        assert!(
            (b[i] - envelope[i]).abs() < 1e-6,
            "bounds {b:?} vs corner envelope {envelope:?}"
        );
    }
    // maxzoom: the first zoom whose ground pixel (at this latitude) is ≤ 0.5 m.
    let lat = (b[1] + b[3]) / 2.0;
    let ground = |z: i32| 2.0 * ORIGIN_SHIFT_M / 256.0 / 2f64.powi(z) * lat.to_radians().cos();
    let maxzoom = tj["maxzoom"].as_i64().unwrap() as i32;
    assert!(
        ground(maxzoom) <= PIXEL_M && ground(maxzoom - 1) > PIXEL_M,
        "maxzoom {maxzoom}"
    );
    let terrarium = http_get(&fx.server.url("/layers/test/tilejson.json?format=terrarium")).json();
    assert_eq!(terrarium["encoding"], "terrarium");
    assert_eq!(
        http_get(&fx.server.url("/layers/test/tilejson.json?format=jpeg")).status,
        400
    );
}

#[test]
fn jobs_produce_a_cog_in_utm_and_can_be_cancelled() {
    let fx = start(&["--max-job-area-km2", "1"]);
    let corners = gdal_transform(
        &[(E0 + 40.0, N_TOP - 160.0), (E0 + 160.0, N_TOP - 40.0)],
        UTM,
        "EPSG:4326",
    );
    let body = serde_json::json!({
        "layer": "test",
        "bbox": [corners[0].0, corners[0].1, corners[1].0, corners[1].1],
        "resolution_m": 1.0
    });
    let post = |b: &[u8]| {
        http(
            "POST",
            &fx.server.url("/jobs"),
            &[("Content-Type", "application/json")],
            Some(b),
        )
    };
    let r = fx.post_job(&body);
    assert_eq!(r.status, 202, "{}", r.text());
    let job = r.json();
    let id = job["id"].as_str().unwrap().to_string();
    assert_eq!(r.header("location"), Some(format!("/jobs/{id}").as_str()));
    assert_eq!(job["crs"], UTM, "default CRS is the AOI's UTM zone");

    let info = fx.server.wait_for_job(&id, 120);
    assert_eq!(info["tiles_done"], info["tiles_total"]);
    let dsm = http_get(&fx.server.url(&format!("/jobs/{id}/dsm.tif")));
    assert_eq!(dsm.status, 200);
    let dir = tempfile::tempdir().unwrap();
    let path = save(dir.path(), "job.tif", &dsm);
    let gi = gdalinfo_json(&path);
    assert_eq!(
        gi["metadata"]["IMAGE_STRUCTURE"]["LAYOUT"], "COG",
        "{}",
        gi["metadata"]
    );
    assert!(gi["coordinateSystem"]["wkt"]
        .as_str()
        .unwrap()
        .contains("ID[\"EPSG\",32740]"));
    assert_labelled_as_heights(&gi);
    let mut worst: f64 = 0.0;
    let mut compared = 0;
    for (e, n, h) in gdal_xyz(&path) {
        if h.is_finite() && e > E0 + 45.0 && e < E0 + 155.0 && n > N_TOP - 155.0 && n < N_TOP - 45.0
        {
            worst = worst.max((h - f(e, n)).abs());
            compared += 1;
        }
    }
    assert!(compared > 5_000, "{compared}");
    // Tiles at the zoom matching 1 m, then bilinear into the 1 m UTM grid: the surface's
    // curvature over ~1 m gives at most a few cm.
    assert!(worst < 0.05, "job DSM worst error {worst} m");

    // Removing a finished job deletes it.
    assert_eq!(
        http("DELETE", &fx.server.url(&format!("/jobs/{id}")), &[], None).status,
        200
    );
    assert_eq!(http_get(&fx.server.url(&format!("/jobs/{id}"))).status, 404);

    // Limits and validation.
    let big = serde_json::json!({"layer": "test", "bbox": [55.0, -21.5, 56.0, -20.5]});
    let r = post(big.to_string().as_bytes());
    assert_eq!(r.status, 413, "{}", r.text());
    assert!(r.json()["detail"].as_str().unwrap().contains("km²"));
    let r = post(b"{\"layer\": \"test\", \"bbox\": [");
    assert_eq!(r.status, 400, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("application/problem+json"));
    let r = post(serde_json::json!({"layer": "test"}).to_string().as_bytes());
    assert_eq!(r.status, 422);
    assert!(r.json()["detail"].as_str().unwrap().contains("bbox"));
    let mut bad_crs = body.clone();
    bad_crs["crs"] = "EPSG:999999".into();
    let r = post(bad_crs.to_string().as_bytes());
    assert_eq!(r.status, 422, "{}", r.text());
    assert!(r.json()["detail"].as_str().unwrap().contains("EPSG:999999"));
    bad_crs["crs"] = "not a crs".into();
    let r = post(bad_crs.to_string().as_bytes());
    assert_eq!(r.status, 422, "{}", r.text());
    let detail = r.json()["detail"].as_str().unwrap().to_string();
    assert!(detail.contains("CRS 'not a crs' is not one"), "{detail}");
    assert_eq!(http_get(&fx.server.url("/jobs/nope")).status, 404);

    // A geographic output: square cells of 1 m along the meridian, in degrees, with the
    // surface's heights at each cell's lon/lat.
    let mut geographic = body.clone();
    geographic["crs"] = "EPSG:4326".into();
    let r = fx.post_job(&geographic);
    assert_eq!(r.status, 202, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    fx.server.wait_for_job(&id, 120);
    let path = save(
        dir.path(),
        "job4326.tif",
        &http_get(&fx.server.url(&format!("/jobs/{id}/dsm.tif"))),
    );
    let gi = gdalinfo_json(&path);
    assert!(gi["coordinateSystem"]["wkt"]
        .as_str()
        .unwrap()
        .contains("ID[\"EPSG\",4326]"));
    let cell_deg = gi["geoTransform"][1].as_f64().unwrap();
    // 1 m of meridian near 21° S (≈ 110 720 m per degree).
    assert!(
        (cell_deg * 110_720.0 - 1.0).abs() < 2e-3,
        "cell {cell_deg}°"
    );
    let cells: Vec<(f64, f64, f64)> = gdal_xyz(&path)
        .into_iter()
        .filter(|c| c.2.is_finite())
        .collect();
    let lonlat: Vec<(f64, f64)> = cells.iter().map(|c| (c.0, c.1)).collect();
    let mut worst: f64 = 0.0;
    let mut compared = 0;
    for ((e, n), c) in gdal_transform(&lonlat, "EPSG:4326", UTM)
        .into_iter()
        .zip(&cells)
    {
        if e > E0 + 45.0 && e < E0 + 155.0 && n > N_TOP - 155.0 && n < N_TOP - 45.0 {
            worst = worst.max((c.2 - f(e, n)).abs());
            compared += 1;
        }
    }
    assert!(compared > 5_000, "{compared}");
    assert!(worst < 0.05, "geographic job DSM worst error {worst} m");
}

/// A job's GeoJSON MultiPolygon AOI (one polygon with a hole, one without): cells inside
/// the polygons hold the surface, cells outside them or in the hole are nodata.
#[test]
fn jobs_clip_to_a_multipolygon_with_a_hole() {
    let fx = start(&[]);
    // Rectangles in UTM metres, written as lon/lat rings.
    let rect =
        |e0: f64, n0: f64, e1: f64, n1: f64| [(e0, n0), (e1, n0), (e1, n1), (e0, n1), (e0, n0)];
    let ring = |corners: [(f64, f64); 5]| -> Vec<[f64; 2]> {
        gdal_transform(&corners, UTM, "EPSG:4326")
            .into_iter()
            .map(|(lon, lat)| [lon, lat])
            .collect()
    };
    let a = (E0 + 40.0, N_TOP - 160.0, E0 + 100.0, N_TOP - 100.0);
    let hole = (E0 + 60.0, N_TOP - 140.0, E0 + 80.0, N_TOP - 120.0);
    let b = (E0 + 120.0, N_TOP - 80.0, E0 + 160.0, N_TOP - 40.0);
    let geometry = serde_json::json!({"type": "MultiPolygon", "coordinates": [
        [ring(rect(a.0, a.1, a.2, a.3)), ring(rect(hole.0, hole.1, hole.2, hole.3))],
        [ring(rect(b.0, b.1, b.2, b.3))],
    ]});
    let body = serde_json::json!({"layer": "test", "geometry": geometry, "resolution_m": 1.0});
    let r = fx.post_job(&body);
    assert_eq!(r.status, 202, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    fx.server.wait_for_job(&id, 120);
    let dir = tempfile::tempdir().unwrap();
    let path = save(
        dir.path(),
        "clipped.tif",
        &http_get(&fx.server.url(&format!("/jobs/{id}/dsm.tif"))),
    );
    // Classify each cell centre (UTM) 2 m clear of every edge.
    let within = |r: (f64, f64, f64, f64), e: f64, n: f64, margin: f64| {
        e > r.0 + margin && e < r.2 - margin && n > r.1 + margin && n < r.3 - margin
    };
    let (mut kept, mut cut) = (0, 0);
    for (e, n, h) in gdal_xyz(&path) {
        let near_an_edge = [a, hole, b]
            .iter()
            .any(|&r| within(r, e, n, -2.0) && !within(r, e, n, 2.0));
        if near_an_edge {
            continue;
        }
        let inside = (within(a, e, n, 0.0) && !within(hole, e, n, 0.0)) || within(b, e, n, 0.0);
        if inside {
            assert!((h - f(e, n)).abs() < 0.05, "({e}, {n}): {h} inside the AOI");
            kept += 1;
        } else {
            assert!(h.is_nan(), "({e}, {n}): {h} outside the AOI");
            cut += 1;
        }
    }
    // A: 56² − hole 24² ≈ 2 560 cells, B: 36² ≈ 1 300; the box's rest ≈ 10 000.
    assert!(kept > 3_000 && cut > 5_000, "{kept} kept, {cut} cut");

    // Rings must be closed, in every polygon.
    let mut open = body.clone();
    open["geometry"]["coordinates"][1][0]
        .as_array_mut()
        .unwrap()
        .pop();
    let r = fx.post_job(&open);
    assert_eq!(r.status, 422, "{}", r.text());
    assert!(r.json()["detail"].as_str().unwrap().contains("closed"));
}
