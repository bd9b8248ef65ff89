//! `dsmtiles gt` end to end: a synthetic scene from the real binary, its truth DSM as the
//! LiDAR; the written windows are read back with GDAL's own gdalinfo.

use std::path::Path;
use std::process::Command;

use dsmtiles_tests::{dsmtiles, stderr, stdout};

fn gdalinfo_stats(path: &Path) -> serde_json::Value {
    let out = Command::new("gdalinfo")
        .args(["-json", "-stats", path.to_str().expect("utf-8")])
        .output()
        .expect("gdalinfo");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("gdalinfo json")
}

fn write_scene(dir: &Path) -> std::path::PathBuf {
    let scene = dir.join("scene");
    let run = dsmtiles(&[
        "sim",
        "--out",
        scene.to_str().expect("utf-8"),
        "--seed",
        "7",
        "--views",
        "3",
        "--size",
        "320",
        "--gsd",
        "0.5",
        "--log",
        "warn",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    scene
}

#[test]
fn gt_writes_windows_with_non_negative_disparity_and_the_loader_manifest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = write_scene(dir.path());
    let out = dir.path().join("gt");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let args = [
        "gt".to_string(),
        "--lidar".into(),
        s(&scene.join("truth_dsm.tif")),
        s(&scene.join("view_00.tif")),
        s(&scene.join("view_01.tif")),
        s(&scene.join("view_02.tif")),
        "--out".into(),
        s(&out),
        "--window".into(),
        "64x128".into(),
        "--step".into(),
        "32".into(),
        "--log".into(),
        "warn".into(),
    ];
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let run = dsmtiles(&args);
    assert!(run.status.success(), "{}", stderr(&run));
    assert!(stdout(&run).contains("windows"), "{}", stdout(&run));

    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("manifest.json")).expect("manifest"),
    )
    .expect("json");
    assert_eq!(manifest["version"], 1);
    let windows = manifest["windows"].as_array().expect("windows");
    assert!(!windows.is_empty(), "no window kept");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("windows.json")).expect("windows.json"),
    )
    .expect("json");
    let all = summary["windows"].as_array().expect("all windows");
    let csv = std::fs::read_to_string(out.join("windows.csv")).expect("csv");
    assert_eq!(csv.lines().count(), all.len() + 1, "one CSV row per window");
    let kept: Vec<&serde_json::Value> = all.iter().filter(|w| w["reference"].is_string()).collect();
    assert_eq!(kept.len(), windows.len());
    for w in &kept {
        assert!(w["density"].as_f64().expect("density") >= 0.4);
        assert!(w["disparity_min_px"].as_f64().expect("min") >= 0.0, "{w}");
    }
    // The loader's entries name exactly id/reference/target/disparity, files that exist.
    for w in windows.iter().take(5) {
        let keys: Vec<&str> = w
            .as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect();
        assert_eq!(keys.len(), 4, "{keys:?}");
        for key in ["reference", "target", "disparity"] {
            assert!(out.join(w[key].as_str().expect("path")).is_file(), "{w}");
        }
        let info = gdalinfo_stats(&out.join(w["disparity"].as_str().expect("path")));
        let band = &info["bands"][0];
        assert_eq!(band["type"], "Float32");
        let min = band["minimum"].as_f64().expect("minimum");
        assert!(min >= 0.0, "window disparity min {min}");
        assert_eq!(info["size"][0], 128);
        assert_eq!(info["size"][1], 64);
    }
    // A second run into the now non-empty directory is refused.
    let again = dsmtiles(&args);
    assert!(!again.status.success());
    assert!(stderr(&again).contains("not empty"), "{}", stderr(&again));
}

#[test]
fn gt_refuses_a_lidar_raster_that_does_not_overlap_the_images() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = write_scene(dir.path());
    let info = gdalinfo_stats(&scene.join("truth_dsm.tif"));
    let gt: Vec<f64> = info["geoTransform"]
        .as_array()
        .expect("geotransform")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    let (w, h) = (
        info["size"][0].as_f64().expect("w"),
        info["size"][1].as_f64().expect("h"),
    );
    let far = dir.path().join("far.tif");
    let (ulx, uly) = (gt[0] + 30_000.0, gt[3]);
    let status = Command::new("gdal_translate")
        .args([
            "-q",
            "-a_ullr",
            &ulx.to_string(),
            &uly.to_string(),
            &(ulx + w * gt[1]).to_string(),
            &(uly + h * gt[5]).to_string(),
            scene.join("truth_dsm.tif").to_str().expect("utf-8"),
            far.to_str().expect("utf-8"),
        ])
        .status()
        .expect("gdal_translate");
    assert!(status.success());
    let out = dir.path().join("gt");
    let run = dsmtiles(&[
        "gt",
        "--lidar",
        far.to_str().expect("utf-8"),
        scene.join("view_00.tif").to_str().expect("utf-8"),
        scene.join("view_01.tif").to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(!run.status.success());
    let err = stderr(&run);
    assert!(
        err.contains("does not overlap") && err.contains("far.tif"),
        "{err}"
    );
    assert!(!out.exists(), "nothing written on error");
}
