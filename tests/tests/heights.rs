//! Heights above the EGM96 geoid (`dsm --heights egm96`, a job's `"heights": "egm96"`)
//! against PROJ's own `cs2cs`, and the rasters' vertical CRS as GDAL reads it.

use std::path::{Path, PathBuf};

use dsmtiles_tests::gdal::{
    assert_labelled_as_geoid_heights, assert_labelled_as_heights, cells_to_lonlat,
    cs2cs_egm96_heights, gdal_xyz, gdalinfo_json,
};
use dsmtiles_tests::{dsmtiles, http, http_get, simulate_scene, stderr, ServerProcess};

fn simulate(dir: &Path) -> PathBuf {
    simulate_scene(
        dir,
        &["--size", "256", "--gsd", "1", "--views", "3", "--seed", "5"],
    )
}

fn run_dsm(scene: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let views: Vec<String> = (0..3)
        .map(|k| scene.join(format!("view_{k:02}.tif")).display().to_string())
        .collect();
    let mut args = vec!["--log", "warn", "dsm"];
    args.extend(views.iter().map(String::as_str));
    args.extend(["--roi", "64,64,128,128", "--resolution", "1", "-o"]);
    args.push(out.to_str().unwrap());
    args.extend_from_slice(extra);
    dsmtiles(&args)
}

/// Every `step`-th cell where both rasters hold a height: (col, row, ellipsoidal, geoid).
fn paired_cells(ellipsoidal: &Path, geoid: &Path, step: usize) -> Vec<(usize, usize, f64, f64)> {
    let width = gdalinfo_json(ellipsoidal)["size"][0].as_u64().unwrap() as usize;
    let (a, b) = (gdal_xyz(ellipsoidal), gdal_xyz(geoid));
    assert_eq!(a.len(), b.len(), "same grid");
    let same_nodata = a.iter().zip(&b).all(|(p, q)| p.2.is_nan() == q.2.is_nan());
    assert!(
        same_nodata,
        "the geoid heights have the ellipsoidal ones' nodata"
    );
    a.iter()
        .zip(&b)
        .enumerate()
        .filter(|(_, (p, _))| p.2.is_finite())
        .step_by(step)
        .map(|(i, (p, q))| (i % width, i / width, p.2, q.2))
        .collect()
}

/// The geoid heights are cs2cs's conversion of the ellipsoidal ones at each cell's lon/lat.
fn assert_geoid_heights_are_cs2cs(ellipsoidal: &Path, geoid: &Path) {
    let cells = paired_cells(ellipsoidal, geoid, 37);
    assert!(cells.len() >= 20, "only {} cells compared", cells.len());
    let centres: Vec<(f64, f64)> = cells
        .iter()
        .map(|&(c, r, _, _)| (c as f64 + 0.5, r as f64 + 0.5))
        .collect();
    let lonlat = cells_to_lonlat(ellipsoidal, &centres);
    let points: Vec<(f64, f64, f64)> = lonlat
        .iter()
        .zip(&cells)
        .map(|(&(lon, lat), &(_, _, h, _))| (lon, lat, h))
        .collect();
    let expected = cs2cs_egm96_heights(&points);
    let mut shift_m = 0.0;
    for (&(col, row, h, got), want) in cells.iter().zip(&expected) {
        assert!(
            (got - want).abs() < 0.005,
            "cell ({col}, {row}): {got} m, cs2cs says {want} m (ellipsoidal {h} m)"
        );
        shift_m = h - got;
    }
    // Not a no-op: at Réunion EGM96 lies about a metre above the ellipsoid.
    assert!(shift_m.abs() > 0.5, "undulation {shift_m} m");
}

#[test]
fn dsm_heights_egm96_are_the_ellipsoidal_heights_converted_by_proj() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path());
    let (ellipsoidal, geoid) = (dir.path().join("ell.tif"), dir.path().join("geoid.tif"));
    let report = dir.path().join("report.json");
    let run = run_dsm(&scene, &ellipsoidal, &[]);
    assert!(run.status.success(), "{}", stderr(&run));
    let run = run_dsm(
        &scene,
        &geoid,
        &["--heights", "egm96", "--report", report.to_str().unwrap()],
    );
    assert!(run.status.success(), "{}", stderr(&run));

    assert_labelled_as_heights(&gdalinfo_json(&ellipsoidal));
    assert_labelled_as_geoid_heights(&gdalinfo_json(&geoid));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(report["heights"], "egm96");
    assert_geoid_heights_are_cs2cs(&ellipsoidal, &geoid);

    let bad = dir.path().join("bad.tif");
    let run = run_dsm(&scene, &bad, &["--heights", "geoid"]);
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("expected ellipsoid or egm96"),
        "{}",
        stderr(&run)
    );
    assert!(!bad.exists());
}

/// Jobs, point queries and profiles give geoid heights on request: cs2cs's conversion of
/// the ellipsoidal ones they give by default.
#[test]
fn the_server_gives_egm96_heights_on_request() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path());
    let layer = format!("truth={}", scene.join("truth_dsm.tif").display());
    let server = ServerProcess::start(&["--layer", &layer, "--log", "warn"]);
    let b: Vec<f64> = http_get(&server.url("/layers")).json()[0]["bounds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (dx, dy) = ((b[2] - b[0]) * 0.3, (b[3] - b[1]) * 0.3);
    let bbox = [b[0] + dx, b[1] + dy, b[2] - dx, b[3] - dy];
    let post = |body: serde_json::Value| {
        http(
            "POST",
            &server.url("/jobs"),
            &[("Content-Type", "application/json")],
            Some(body.to_string().as_bytes()),
        )
    };
    let mut rasters = Vec::new();
    for heights in ["ellipsoid", "egm96"] {
        let r = post(serde_json::json!({
            "layer": "truth", "bbox": bbox, "resolution_m": 1.0, "heights": heights
        }));
        assert_eq!(r.status, 202, "{}", r.text());
        let id = r.json()["id"].as_str().unwrap().to_string();
        let info = server.wait_for_job(&id, 120);
        assert_eq!(info["heights"], heights);
        let dsm = http_get(&server.url(&format!("/jobs/{id}/dsm.tif")));
        assert_eq!(dsm.status, 200);
        let path = dir.path().join(format!("job_{heights}.tif"));
        std::fs::write(&path, &dsm.body).unwrap();
        rasters.push(path);
    }
    assert_labelled_as_heights(&gdalinfo_json(&rasters[0]));
    assert_labelled_as_geoid_heights(&gdalinfo_json(&rasters[1]));
    assert_geoid_heights_are_cs2cs(&rasters[0], &rasters[1]);

    let (lon, lat) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
    let point = |heights: &str| {
        let r = http_get(&server.url(&format!("/layers/truth/point?lon={lon}&lat={lat}{heights}")));
        assert_eq!(r.status, 200, "{}", r.text());
        r.json()
    };
    let (ellipsoidal, geoid) = (point(""), point("&heights=egm96"));
    assert_eq!(ellipsoidal["heights"], "ellipsoid");
    assert_eq!(geoid["heights"], "egm96");
    let h = ellipsoidal["height_m"].as_f64().unwrap();
    let want = cs2cs_egm96_heights(&[(lon, lat, h)])[0];
    let got = geoid["height_m"].as_f64().unwrap();
    assert!(
        (got - want).abs() < 0.005,
        "point: {got} m, cs2cs says {want} m"
    );

    let line = serde_json::json!({"type": "LineString", "coordinates": [[bbox[0], bbox[1]], [bbox[2], bbox[3]]]});
    let profile = |heights: &str| {
        let body = serde_json::json!({"geometry": line, "step_m": 5.0, "heights": heights});
        let r = http(
            "POST",
            &server.url("/layers/truth/profile"),
            &[("Content-Type", "application/json")],
            Some(body.to_string().as_bytes()),
        );
        assert_eq!(r.status, 200, "{}", r.text());
        r.json()["samples"].as_array().unwrap().clone()
    };
    let (ellipsoidal, geoid) = (profile("ellipsoid"), profile("egm96"));
    let points: Vec<(f64, f64, f64)> = ellipsoidal
        .iter()
        .filter_map(|s| {
            let h = s["height_m"].as_f64()?;
            Some((s["lon"].as_f64().unwrap(), s["lat"].as_f64().unwrap(), h))
        })
        .collect();
    assert!(points.len() > 20, "{} valid samples", points.len());
    let want = cs2cs_egm96_heights(&points);
    let got: Vec<f64> = geoid
        .iter()
        .filter_map(|s| s["height_m"].as_f64())
        .collect();
    assert_eq!(got.len(), want.len(), "the same samples hold heights");
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 0.005, "profile: {g} m, cs2cs says {w} m");
    }

    let tilejson = http_get(&server.url("/layers/truth/tilejson.json?format=tif&heights=egm96"));
    let url = tilejson.json()["tiles"][0].as_str().unwrap().to_string();
    assert!(url.ends_with("/{z}/{x}/{y}.tif?heights=egm96"), "{url}");

    let r = post(serde_json::json!({"layer": "truth", "bbox": bbox, "heights": "geoid"}));
    assert_eq!(r.status, 422, "{}", r.text());
    let detail = r.json()["detail"].as_str().unwrap().to_string();
    assert!(
        detail.contains("heights") && detail.contains("egm96"),
        "{detail}"
    );
}
