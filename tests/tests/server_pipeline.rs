//! An images layer end to end: `dsmtiles sim` writes a small synthetic city (3 views with
//! RPCs and its exact truth DSM), a real `dsmtiles serve` computes tiles from the views on
//! request, and the tiles are checked with GDAL's own tools against the truth resampled by
//! gdalwarp into each tile's grid.

use std::path::{Path, PathBuf};
use std::process::Command;

use dsmtiles_tests::gdal::{gdal_xyz, run, tile_of, ORIGIN_SHIFT_M};
use dsmtiles_tests::{dsmtiles, http, http_get, stderr, ServerProcess};

/// West, south, east, north of a tile in EPSG:3857 metres.
fn tile_bounds_m(z: u32, x: u32, y: u32) -> [f64; 4] {
    let span = 2.0 * ORIGIN_SHIFT_M / 2f64.powi(z as i32);
    let west = -ORIGIN_SHIFT_M + x as f64 * span;
    let north = ORIGIN_SHIFT_M - y as f64 * span;
    [west, north - span, west + span, north]
}

/// (column, row) of a tile cell.
type Cell = (usize, usize);

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty(), "median of nothing");
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

struct Scene {
    dir: tempfile::TempDir,
    server: ServerProcess,
    minzoom: u32,
    /// Lowest zoom computed from the images (from `/layers`); lower ones are down-sampled.
    min_compute_zoom: u32,
    maxzoom: u32,
    /// Centre of the layer's bounds (lon, lat).
    centre: (f64, f64),
}

/// How the test names the layer's images.
#[derive(Clone, Copy, PartialEq)]
enum Input {
    /// The scene directory (views chosen by content).
    Directory,
    /// A STAC ItemCollection beside the views.
    Stac,
}

impl Scene {
    fn start(input: Input) -> Scene {
        let dir = tempfile::tempdir().unwrap();
        let scene = dir.path().join("scene");
        let out = dsmtiles(&[
            "sim",
            "--out",
            scene.to_str().unwrap(),
            "--size",
            "512",
            "--views",
            "3",
        ]);
        assert!(out.status.success(), "dsmtiles sim: {}", stderr(&out));
        // The directory holds the views (with RPCs) and truth rasters (without): the layer
        // takes the views by content.
        let layer = match input {
            Input::Directory => format!("city={}", scene.display()),
            Input::Stac => {
                let features: Vec<serde_json::Value> = (0..3)
                    .map(|k| {
                        serde_json::json!({
                            "type": "Feature", "stac_version": "1.0.0", "id": format!("view-{k}"),
                            "properties": {"datetime": format!("2024-0{}-01T10:00:00Z", k + 1)},
                            "assets": {"image": {"href": format!("view_{k:02}.tif"),
                                                 "type": "image/tiff; application=geotiff",
                                                 "roles": ["data"]}}
                        })
                    })
                    .collect();
                let items = scene.join("items.json");
                let doc = serde_json::json!({"type": "FeatureCollection", "features": features});
                std::fs::write(&items, doc.to_string()).unwrap();
                format!("city={}", items.display())
            }
        };
        let server = ServerProcess::start(&["--layer", &layer, "--workers", "2", "--log", "warn"]);
        let tj = http_get(&server.url("/layers/city/tilejson.json"));
        assert_eq!(tj.status, 200, "{}", tj.text());
        let tj = tj.json();
        let b: Vec<f64> = tj["bounds"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let layers = http_get(&server.url("/layers")).json();
        let min_compute_zoom = layers[0]["min_compute_zoom"].as_u64().unwrap() as u32;
        Scene {
            dir,
            server,
            min_compute_zoom,
            minzoom: tj["minzoom"].as_u64().unwrap() as u32,
            maxzoom: tj["maxzoom"].as_u64().unwrap() as u32,
            centre: (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])),
        }
    }

    fn truth(&self) -> PathBuf {
        self.dir.path().join("scene/truth_dsm.tif")
    }

    /// Heights of a GeoTIFF tile read by GDAL, row-major (all NaN for a 204 tile).
    fn tile_heights(&self, z: u32, x: u32, y: u32) -> Vec<f64> {
        let url = format!("/layers/city/tiles/{z}/{x}/{y}.tif");
        let r = http_get(&self.server.url(&url));
        match r.status {
            204 => vec![f64::NAN; 256 * 256],
            200 => {
                let path = self.dir.path().join(format!("tile_{z}_{x}_{y}.tif"));
                std::fs::write(&path, &r.body).unwrap();
                raster_values(&path)
            }
            s => panic!("{url}: {s} {}", r.text()),
        }
    }

    /// Fetches a GeoTIFF tile (must be 200) and saves it.
    fn tile(&self, z: u32, x: u32, y: u32) -> PathBuf {
        let started = std::time::Instant::now();
        let r = http_get(
            &self
                .server
                .url(&format!("/layers/city/tiles/{z}/{x}/{y}.tif")),
        );
        assert_eq!(r.status, 200, "tile {z}/{x}/{y}: {}", r.text());
        eprintln!(
            "tile {z}/{x}/{y}: {:.2} s cold",
            started.elapsed().as_secs_f64()
        );
        let path = self.dir.path().join(format!("tile_{z}_{x}_{y}.tif"));
        std::fs::write(&path, &r.body).unwrap();
        path
    }

    /// The truth DSM resampled by gdalwarp (bilinear) into a tile's grid.
    fn truth_in_tile(&self, z: u32, x: u32, y: u32) -> PathBuf {
        let b = tile_bounds_m(z, x, y);
        let out = self.dir.path().join(format!("truth_{z}_{x}_{y}.tif"));
        run(Command::new("gdalwarp")
            .args(["-q", "-overwrite", "-t_srs", "EPSG:3857", "-r", "bilinear"])
            .args([
                "-ot",
                "Float32",
                "-dstnodata",
                "nan",
                "-ts",
                "256",
                "256",
                "-te",
            ])
            .args(b.iter().map(|v| format!("{v:.6}")))
            .arg(self.truth())
            .arg(&out));
        out
    }
}

#[test]
fn tiles_from_images_match_the_truth_and_their_neighbours() {
    let scene = Scene::start(Input::Directory);
    let z = scene.maxzoom;
    let (x, y) = tile_of(scene.centre.0, scene.centre.1, z);

    // Georeferencing, as GDAL reads it.
    let tile = scene.tile(z, x, y);
    let info: serde_json::Value =
        serde_json::from_str(&run(Command::new("gdalinfo").arg("-json").arg(&tile))).unwrap();
    assert_eq!(info["size"], serde_json::json!([256, 256]));
    let wkt = info["coordinateSystem"]["wkt"].as_str().unwrap();
    assert!(wkt.contains("\"EPSG\",3857"), "{wkt}");
    let gt: Vec<f64> = info["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let b = tile_bounds_m(z, x, y);
    let px = (b[2] - b[0]) / 256.0;
    assert!(
        (gt[0] - b[0]).abs() < 1e-3 && (gt[3] - b[3]).abs() < 1e-3,
        "{gt:?}"
    );
    assert!(
        (gt[1] - px).abs() < 1e-9 && (gt[5] + px).abs() < 1e-9,
        "{gt:?}"
    );

    // Heights against the truth in the same grid.
    let heights = raster_values(&tile);
    let truth = raster_values(&scene.truth_in_tile(z, x, y));
    assert_eq!(heights.len(), truth.len());
    let both: Vec<f64> = heights
        .iter()
        .zip(&truth)
        .filter(|(h, t)| h.is_finite() && t.is_finite())
        .map(|(h, t)| (h - t).abs())
        .collect();
    let truth_cells = truth.iter().filter(|t| t.is_finite()).count();
    let completeness = both.len() as f64 / truth_cells as f64;
    let median_error_m = median(both.clone());
    let within_1m = both.iter().filter(|e| **e < 1.0).count() as f64 / both.len() as f64;
    eprintln!(
        "tile {z}/{x}/{y} vs truth: completeness {:.1} % of {truth_cells} truth cells, median |error| {median_error_m:.2} m, {:.1} % within 1 m",
        100.0 * completeness,
        100.0 * within_1m
    );
    assert!(completeness > 0.5, "completeness {completeness}");
    assert!(median_error_m < 0.6, "median |error| {median_error_m} m");

    // The four neighbours: the step across each shared edge, pooled, against the step
    // between the last two rows/columns inside the tile.
    let at = |v: &[f64], c: usize, r: usize| v[r * 256 + c];
    let steps = |pairs: Vec<(f64, f64)>| -> Vec<f64> {
        pairs
            .into_iter()
            .map(|(a, b)| (a - b).abs())
            .filter(|d| d.is_finite())
            .collect()
    };
    let (mut seam, mut inside) = (Vec::new(), Vec::new());
    for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
        let n = raster_values(&scene.tile(z, (x as i64 + dx) as u32, (y as i64 + dy) as u32));
        // [cell in this tile, cell of the neighbour beside it, cell one further inside].
        let edge: Vec<[Cell; 3]> = (0..256)
            .map(|k| match (dx, dy) {
                (1, _) => [(255, k), (0, k), (254, k)],
                (-1, _) => [(0, k), (255, k), (1, k)],
                (_, 1) => [(k, 255), (k, 0), (k, 254)],
                _ => [(k, 0), (k, 255), (k, 1)],
            })
            .collect();
        seam.extend(steps(
            edge.iter()
                .map(|&[a, b, _]| (at(&heights, a.0, a.1), at(&n, b.0, b.1)))
                .collect(),
        ));
        inside.extend(steps(
            edge.iter()
                .map(|&[a, _, c]| (at(&heights, a.0, a.1), at(&heights, c.0, c.1)))
                .collect(),
        ));
    }
    let (seam_m, inside_m) = (median(seam.clone()), median(inside));
    eprintln!(
        "seams of {z}/{x}/{y} with its 4 neighbours: median step {seam_m:.3} m over {} edge cells (between the last two rows/columns inside: {inside_m:.3} m)",
        seam.len()
    );
    assert!(
        seam.len() > 256,
        "only {} cells meet at the seams",
        seam.len()
    );
    assert!(seam_m < 0.4, "median step across the seam {seam_m} m");
    assert!(
        seam_m < inside_m + 0.25,
        "seam step {seam_m} m vs {inside_m} m inside"
    );

    // Time per pipeline stage in /metrics.
    let metrics = http_get(&scene.server.url("/metrics")).text();
    for stage in ["rectify", "match", "triangulate", "rasterize", "fuse"] {
        let needle = format!("dsmtiles_stage_seconds_total{{stage=\"{stage}\"}} ");
        let seconds: f64 = metrics
            .lines()
            .find_map(|l| l.strip_prefix(needle.as_str()))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or_else(|| panic!("no {needle} in /metrics:\n{metrics}"));
        assert!(seconds > 0.0, "{stage}: {seconds} s");
    }
}

#[test]
fn tiles_outside_coverage_or_too_coarse_are_refused_clearly() {
    // This layer names its images through a STAC ItemCollection.
    let scene = Scene::start(Input::Stac);
    let layers = http_get(&scene.server.url("/layers")).json();
    let description = layers[0]["description"].as_str().unwrap_or_default();
    assert!(
        description.contains("items.json") && description.contains("3 images"),
        "{description}"
    );

    // A degree east of the scene: nothing to compute.
    let (x, y) = tile_of(scene.centre.0 + 1.0, scene.centre.1, scene.maxzoom);
    let r = http_get(
        &scene
            .server
            .url(&format!("/layers/city/tiles/{}/{x}/{y}.tif", scene.maxzoom)),
    );
    assert_eq!(r.status, 204, "{}", r.text());
    assert!(r.body.is_empty());

    // A point far outside (where Mercator's scale would ask for a zoom below the computed
    // ones): no data, not an error; inside: a height.
    let r = http_get(&scene.server.url("/layers/city/point?lon=-180&lat=84.0511"));
    assert_eq!(r.status, 404, "{}", r.text());
    let (lon, lat) = scene.centre;
    let r = http_get(
        &scene
            .server
            .url(&format!("/layers/city/point?lon={lon}&lat={lat}")),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(r.json()["height_m"].as_f64().unwrap().is_finite());

    // Below the minimum zoom: a problem naming it.
    assert!(scene.minzoom > 0 && scene.minzoom < scene.maxzoom);
    let z = scene.minzoom - 1;
    let (x, y) = tile_of(scene.centre.0, scene.centre.1, z);
    let r = http_get(
        &scene
            .server
            .url(&format!("/layers/city/tiles/{z}/{x}/{y}.png")),
    );
    assert_eq!(r.status, 404, "{}", r.text());
    assert_eq!(
        r.header("content-type"),
        Some("application/problem+json"),
        "{:?}",
        r.headers
    );
    let detail = r.json()["detail"].as_str().unwrap_or_default().to_string();
    assert!(
        detail.contains(&format!("minimum zoom {}", scene.minzoom)),
        "{detail}"
    );

    // The lowest served zoom is served (down-sampled from the coarsest computed zoom).
    let z = scene.minzoom;
    let (x, y) = tile_of(scene.centre.0, scene.centre.1, z);
    let r = http_get(
        &scene
            .server
            .url(&format!("/layers/city/tiles/{z}/{x}/{y}.tif")),
    );
    assert_eq!(r.status, 200, "{}", r.text());
}

/// NaN-aware 2×2 mean of four 256 px child tiles (NW, NE, SW, SE) into one 256 px grid.
fn down_sampled(children: &[Vec<f64>; 4]) -> Vec<f64> {
    let mut parent = vec![f64::NAN; 256 * 256];
    for (q, child) in children.iter().enumerate() {
        let (c0, r0) = ((q % 2) * 128, (q / 2) * 128);
        for r in 0..128 {
            for c in 0..128 {
                let block: Vec<f64> = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .iter()
                    .map(|(dc, dr)| child[(2 * r + dr) * 256 + 2 * c + dc])
                    .filter(|v| v.is_finite())
                    .collect();
                if !block.is_empty() {
                    parent[(r0 + r) * 256 + c0 + c] =
                        block.iter().sum::<f64>() / block.len() as f64;
                }
            }
        }
    }
    parent
}

#[test]
fn tiles_below_the_computed_zooms_are_their_children_down_sampled() {
    let scene = Scene::start(Input::Directory);
    // The default: three zooms below the lowest computed one are built from children.
    assert_eq!(scene.minzoom + 3, scene.min_compute_zoom);

    // A parent one zoom below the computed zooms, and its four computed children.
    let z = scene.min_compute_zoom - 1;
    let (x, y) = tile_of(scene.centre.0, scene.centre.1, z);
    // Eight clients at once for the cold parent: one down-sampling, each child computed once.
    let url = scene
        .server
        .url(&format!("/layers/city/tiles/{z}/{x}/{y}.tif"));
    let bodies: Vec<Vec<u8>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..8).map(|_| s.spawn(|| http_get(&url))).collect();
        handles
            .into_iter()
            .map(|h| {
                let r = h.join().unwrap();
                assert_eq!(r.status, 200, "{}", r.text());
                r.body
            })
            .collect()
    });
    assert!(bodies.iter().all(|b| *b == bodies[0]));
    let metrics = http_get(&scene.server.url("/metrics")).text();
    let computations = |zoom: u32| -> u64 {
        let needle = format!("dsmtiles_tile_computations_total{{zoom=\"{zoom}\"}} ");
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(needle.as_str()))
            .map_or(0, |v| v.trim().parse().unwrap())
    };
    assert_eq!(computations(z), 1, "{metrics}");
    assert!((1..=4).contains(&computations(z + 1)), "{metrics}");
    let parent = scene.tile_heights(z, x, y);
    let children = [(0, 0), (1, 0), (0, 1), (1, 1)]
        .map(|(dx, dy)| scene.tile_heights(z + 1, 2 * x + dx, 2 * y + dy));
    let expected = down_sampled(&children);
    let finite = expected.iter().filter(|v| v.is_finite()).count();
    assert!(
        finite > 100,
        "only {finite} cells with data in the parent {z}/{x}/{y}"
    );
    let mut max_diff_m = 0f64;
    for (k, (p, e)) in parent.iter().zip(&expected).enumerate() {
        assert_eq!(
            p.is_finite(),
            e.is_finite(),
            "cell {k}: parent {p}, children {e}"
        );
        if p.is_finite() {
            max_diff_m = max_diff_m.max((p - e).abs());
        }
    }
    eprintln!("parent {z}/{x}/{y}: {finite} cells, max |parent − down-sampled children| {max_diff_m:.2e} m");
    assert!(max_diff_m < 1e-3, "max difference {max_diff_m} m");

    // The lowest served zoom, three levels of children down, is served.
    let z = scene.minzoom;
    let (x, y) = tile_of(scene.centre.0, scene.centre.1, z);
    let lowest = scene.tile_heights(z, x, y);
    assert!(lowest.iter().any(|v| v.is_finite()), "no data at zoom {z}");
    let metrics = http_get(&scene.server.url("/metrics")).text();
    eprintln!(
        "{}",
        metrics
            .lines()
            .filter(|l| l.contains("computations"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

impl Scene {
    /// POSTs a job on the layer over a box of ±`half_deg` around the centre; its id.
    fn post_job(&self, half_deg: f64, resolution_m: f64) -> String {
        let (lon, lat) = self.centre;
        let body = serde_json::json!({
            "layer": "city",
            "bbox": [lon - half_deg, lat - half_deg, lon + half_deg, lat + half_deg],
            "resolution_m": resolution_m
        });
        let r = http(
            "POST",
            &self.server.url("/jobs"),
            &[("Content-Type", "application/json")],
            Some(body.to_string().as_bytes()),
        );
        assert_eq!(r.status, 202, "{}", r.text());
        r.json()["id"].as_str().unwrap().to_string()
    }

    fn job(&self, id: &str) -> serde_json::Value {
        http_get(&self.server.url(&format!("/jobs/{id}"))).json()
    }
}

#[test]
fn jobs_on_an_images_layer_match_the_truth_and_can_be_cancelled() {
    let scene = Scene::start(Input::Directory);
    // About 110 m × 110 m at 1 m: a few tiles computed from the views.
    let id = scene.post_job(0.0005, 1.0);
    let started = std::time::Instant::now();
    let info = scene.server.wait_for_job(&id, 300);
    eprintln!(
        "job {id}: {} tiles in {:.1} s",
        info["tiles_total"],
        started.elapsed().as_secs_f64()
    );
    assert_eq!(info["tiles_done"], info["tiles_total"]);
    let r = http_get(&scene.server.url(&format!("/jobs/{id}/dsm.tif")));
    assert_eq!(r.status, 200, "{}", r.text());
    let dsm = scene.dir.path().join("job.tif");
    std::fs::write(&dsm, &r.body).unwrap();

    // The truth resampled by gdalwarp into the job's grid (its CRS, extent and size).
    let gi = dsmtiles_tests::gdal::gdalinfo_json(&dsm);
    assert_eq!(gi["metadata"]["IMAGE_STRUCTURE"]["LAYOUT"], "COG");
    let crs = info["crs"].as_str().unwrap();
    let gt: Vec<f64> = gi["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (w, h) = (
        gi["size"][0].as_u64().unwrap() as f64,
        gi["size"][1].as_u64().unwrap() as f64,
    );
    let truth = scene.dir.path().join("truth_job.tif");
    let extent = [gt[0], gt[3] + h * gt[5], gt[0] + w * gt[1], gt[3]];
    run(Command::new("gdalwarp")
        .args([
            "-q",
            "-overwrite",
            "-t_srs",
            crs,
            "-r",
            "bilinear",
            "-ot",
            "Float32",
        ])
        .args([
            "-dstnodata",
            "nan",
            "-ts",
            &w.to_string(),
            &h.to_string(),
            "-te",
        ])
        .args(extent.iter().map(|v| format!("{v:.6}")))
        .arg(scene.truth())
        .arg(&truth));
    let (heights, truth) = (raster_values(&dsm), raster_values(&truth));
    assert_eq!(heights.len(), truth.len());
    let errors: Vec<f64> = heights
        .iter()
        .zip(&truth)
        .filter(|(h, t)| h.is_finite() && t.is_finite())
        .map(|(h, t)| (h - t).abs())
        .collect();
    let truth_cells = truth.iter().filter(|t| t.is_finite()).count();
    let completeness = errors.len() as f64 / truth_cells as f64;
    let median_error_m = median(errors);
    eprintln!(
        "job DSM ({w}×{h} cells in {crs}) vs truth: completeness {:.1} %, median |error| {median_error_m:.2} m",
        100.0 * completeness
    );
    // Loose: tiles at the zoom for 1 m, then bilinear into the UTM grid, over buildings.
    assert!(completeness > 0.5, "completeness {completeness}");
    assert!(median_error_m < 1.0, "median |error| {median_error_m} m");

    // A larger job at the native resolution, cancelled while it runs: it stays cancelled,
    // stops computing and has no result; a second DELETE removes it.
    let id = scene.post_job(0.004, 0.5);
    let started = std::time::Instant::now();
    while scene.job(&id)["state"] == "queued" {
        assert!(started.elapsed().as_secs() < 60, "job never started");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let delete = http(
        "DELETE",
        &scene.server.url(&format!("/jobs/{id}")),
        &[],
        None,
    );
    assert_eq!(delete.status, 200, "{}", delete.text());
    assert_eq!(delete.json()["state"], "cancelled");
    // At most the tile in flight finishes: the count settles well before the job's end.
    let mut before = scene.job(&id);
    let later = loop {
        std::thread::sleep(std::time::Duration::from_secs(2));
        let now = scene.job(&id);
        if now["tiles_done"] == before["tiles_done"] {
            break now;
        }
        assert!(started.elapsed().as_secs() < 60, "still computing: {now}");
        before = now;
    };
    eprintln!("cancelled job: {later}");
    assert_eq!(later["state"], "cancelled");
    assert!(
        later["tiles_done"].as_u64().unwrap() < later["tiles_total"].as_u64().unwrap(),
        "{later}"
    );
    let r = http_get(&scene.server.url(&format!("/jobs/{id}/dsm.tif")));
    assert_eq!(r.status, 409, "{}", r.text());
    let delete = http(
        "DELETE",
        &scene.server.url(&format!("/jobs/{id}")),
        &[],
        None,
    );
    assert_eq!(delete.status, 200);
    assert_eq!(
        http_get(&scene.server.url(&format!("/jobs/{id}"))).status,
        404
    );
}

#[test]
fn demo_serves_its_scene_and_prints_where_to_look() {
    use std::io::BufRead;
    // A small scene where the demo keeps its data: complete, so the demo reuses it.
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("demo-scene");
    let out = dsmtiles(&["sim", "--out", data.to_str().unwrap(), "--size", "384"]);
    assert!(out.status.success(), "dsmtiles sim: {}", stderr(&out));
    let written = std::fs::metadata(data.join("scene.json"))
        .and_then(|m| m.modified())
        .unwrap();
    let port = dsmtiles_tests::free_port();
    let listen = format!("127.0.0.1:{port}");
    let mut child = Command::new(dsmtiles_tests::dsmtiles_bin())
        .args(["demo", "--listen", &listen, "--data-dir"])
        .arg(&data)
        .args(["--log", "warn"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn dsmtiles demo");
    struct Kill(std::process::Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let stdout = child.stdout.take().unwrap();
    let _child = Kill(child);
    let mut lines = Vec::new();
    for line in std::io::BufReader::new(stdout).lines() {
        let line = line.unwrap();
        let last = line.contains("API");
        lines.push(line);
        if last {
            break;
        }
    }
    let text = lines.join("\n");
    eprintln!("{text}");
    let base = format!("http://{listen}");
    assert!(
        text.contains(&format!("DSMTILES:{base}/layers/demo")),
        "{text}"
    );
    assert!(
        text.contains(&format!("{base}/layers/demo/tilejson.json")),
        "{text}"
    );
    let started = std::time::Instant::now();
    while http_get(&format!("{base}/health")).status != 200 {
        assert!(
            started.elapsed().as_secs() < 60,
            "demo did not answer /health"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let layers = http_get(&format!("{base}/layers")).json();
    let names: Vec<&str> = layers
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|l| l["name"].as_str())
        .collect();
    assert_eq!(names, ["demo", "demo-truth"]);
    // The tile and point URLs it printed answer.
    for kind in ["a tile", "a point"] {
        let url = lines
            .iter()
            .find(|l| l.trim_start().starts_with(kind))
            .and_then(|l| l.split_whitespace().find(|w| w.starts_with("http://")))
            .unwrap_or_else(|| panic!("no {kind} URL in:\n{text}"));
        let r = http_get(url);
        assert!(
            r.status == 200 || r.status == 204,
            "{url}: {} {}",
            r.status,
            r.text()
        );
    }
    let reused = std::fs::metadata(data.join("scene.json"))
        .and_then(|m| m.modified())
        .unwrap();
    assert_eq!(written, reused, "the demo rewrote a complete scene");
}

/// Values of a single-band raster, row-major (NaN where nodata).
fn raster_values(raster: &Path) -> Vec<f64> {
    gdal_xyz(raster).into_iter().map(|(_, _, v)| v).collect()
}

/// `serve --sgm` reaches an images layer (its description names what was set, and it serves
/// heights), and values that do not fit together stop the server at start with the reason.
#[test]
fn sgm_settings_reach_an_images_layer_and_bad_ones_stop_the_start() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    let out = dsmtiles(&["sim", "--out", scene.to_str().unwrap(), "--size", "256"]);
    assert!(out.status.success(), "dsmtiles sim: {}", stderr(&out));
    let layer = format!("city={}", scene.display());

    let server = ServerProcess::start(&[
        "--layer",
        &layer,
        "--sgm",
        "census=7x5,lr_check=off",
        "--workers",
        "2",
        "--log",
        "warn",
    ]);
    let layers = http_get(&server.url("/layers")).json();
    let description = layers[0]["description"].as_str().unwrap_or_default();
    assert!(
        description.contains("sgm (census=7x5, lr_check=false)"),
        "{description}"
    );
    let (lon, lat) = {
        let b = &layers[0]["bounds"];
        let v = |k: usize| b[k].as_f64().unwrap();
        (0.5 * (v(0) + v(2)), 0.5 * (v(1) + v(3)))
    };
    let r = http_get(&server.url(&format!("/layers/city/point?lon={lon}&lat={lat}")));
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(r.json()["height_m"].as_f64().unwrap().is_finite());
    drop(server);

    let port = dsmtiles_tests::free_port().to_string();
    let mut child = Command::new(dsmtiles_tests::dsmtiles_bin())
        .args(["serve", "--layer", &layer, "--sgm", "p2=20", "--listen"])
        .arg(format!("127.0.0.1:{port}"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn dsmtiles serve");
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > std::time::Duration::from_secs(60) {
            let _ = child.kill();
            panic!("serve with p2 < p1 kept running");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let mut message = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut message).unwrap();
    assert!(!status.success());
    assert!(
        message.contains("SGM settings: penalties p1 = 24, p2 = 20"),
        "{message}"
    );
}

/// All tiles computed so far, from `/metrics`.
fn tiles_computed(scene: &Scene) -> u64 {
    let metrics = http_get(&scene.server.url("/metrics")).text();
    metrics
        .lines()
        .filter_map(|l| l.strip_prefix("dsmtiles_tile_computations_total{"))
        .filter_map(|l| l.split_once("} "))
        .map(|(_, v)| v.trim().parse::<u64>().unwrap())
        .sum()
}

/// Point queries on an images layer come from the tile cache: points in one tile cost one
/// tile computation, and the tile then served for that place is the same one.
#[test]
fn point_queries_on_an_images_layer_share_the_tile_cache() {
    let scene = Scene::start(Input::Directory);
    assert_eq!(tiles_computed(&scene), 0);
    let (lon, lat) = scene.centre;
    let height_at = |lon: f64, lat: f64| {
        let r = http_get(
            &scene
                .server
                .url(&format!("/layers/city/point?lon={lon}&lat={lat}")),
        );
        assert_eq!(r.status, 200, "{}", r.text());
        r.json()["height_m"].as_f64().unwrap()
    };
    let first = height_at(lon, lat);
    assert_eq!(height_at(lon, lat), first, "the same point twice");
    // A few metres away: the same 256 px tile at the native zoom (≈ 75 m across).
    let (x, y) = tile_of(lon, lat, scene.maxzoom);
    assert_eq!(tile_of(lon + 2e-5, lat, scene.maxzoom), (x, y));
    assert!(height_at(lon + 2e-5, lat).is_finite());
    assert_eq!(tiles_computed(&scene), 1, "three points, one tile");
    let r = http_get(
        &scene
            .server
            .url(&format!("/layers/city/tiles/{}/{x}/{y}.tif", scene.maxzoom)),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(
        tiles_computed(&scene),
        1,
        "the point's tile is the served tile"
    );
    // A profile at the same points: the point queries' heights, from the same tile.
    let body = serde_json::json!({"geometry": {
        "type": "MultiPoint", "coordinates": [[lon, lat], [lon + 2e-5, lat]]
    }});
    let r = http(
        "POST",
        &scene.server.url("/layers/city/profile"),
        &[("Content-Type", "application/json")],
        Some(body.to_string().as_bytes()),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let samples = r.json()["samples"].as_array().unwrap().clone();
    assert_eq!(samples[0]["height_m"].as_f64(), Some(first));
    assert_eq!(
        samples[1]["height_m"].as_f64(),
        Some(height_at(lon + 2e-5, lat))
    );
    assert_eq!(
        tiles_computed(&scene),
        1,
        "the profile's tile is the points' tile"
    );
}
