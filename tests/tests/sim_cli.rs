//! `dsmtiles sim` end to end: the real binary writes a scene; GDAL's own tools (gdalinfo,
//! gdaltransform with GDAL's RPC transformer, gdal_translate) read it back.

use std::path::Path;
use std::process::Command;

use dsmtiles_tests::{dsmtiles, stderr};

fn gdal_tool(args: &[&str], stdin: Option<&str>) -> String {
    let mut child = Command::new(args[0])
        .args(&args[1..])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn {}: {e}", args[0]));
    if let Some(text) = stdin {
        use std::io::Write;
        child
            .stdin
            .take()
            .expect("stdin")
            .write_all(text.as_bytes())
            .expect("write stdin");
    }
    let out = child.wait_with_output().expect("wait");
    assert!(
        out.status.success(),
        "{:?}: {}",
        args,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn numbers(text: &str) -> Vec<f64> {
    text.split_whitespace()
        .filter_map(|t| t.parse().ok())
        .collect()
}

/// A window of a raster as numbers, through `gdal_translate -of AAIGrid`.
fn read_window(path: &Path, col0: usize, row0: usize, side: usize) -> Vec<f64> {
    let text = gdal_tool(
        &[
            "gdal_translate",
            "-q",
            "-of",
            "AAIGrid",
            "-srcwin",
            &col0.to_string(),
            &row0.to_string(),
            &side.to_string(),
            &side.to_string(),
            path.to_str().expect("utf-8 path"),
            "/vsistdout/",
        ],
        None,
    );
    // Skip the 5 header lines (ncols, nrows, xllcorner, yllcorner, cellsize).
    text.lines().skip(5).flat_map(numbers).collect()
}

#[test]
fn sim_writes_views_that_gdal_tools_read_with_rpc_and_acquisition_metadata() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out_dir = dir.path().join("scene");
    let out = out_dir.to_str().expect("utf-8");
    let run = dsmtiles(&[
        "sim", "--out", out, "--seed", "4", "--views", "2", "--size", "256", "--gsd", "1", "--log",
        "warn",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    for file in [
        "truth_dsm.tif",
        "truth_dtm.tif",
        "truth_class.tif",
        "view_00.tif",
        "view_01.tif",
        "scene.json",
    ] {
        assert!(out_dir.join(file).is_file(), "{file} missing");
    }
    assert!(
        !out_dir.join("preview.png").exists(),
        "preview without --preview"
    );

    let dsm_info = gdal_tool(
        &[
            "gdalinfo",
            out_dir.join("truth_dsm.tif").to_str().expect("path"),
        ],
        None,
    );
    assert!(dsm_info.contains("Type=Float32"), "{dsm_info}");
    assert!(dsm_info.contains("UTM zone 40S"), "{dsm_info}");
    let class_info = gdal_tool(
        &[
            "gdalinfo",
            out_dir.join("truth_class.tif").to_str().expect("path"),
        ],
        None,
    );
    assert!(class_info.contains("Type=Byte"), "{class_info}");

    let scene: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.join("scene.json")).expect("scene.json"),
    )
    .expect("json");
    let centre_e = scene["frame"]["centre_e_m"].as_f64().expect("centre_e");
    let centre_n = scene["frame"]["centre_n_m"].as_f64().expect("centre_n");
    let helipad = scene["markers"]
        .as_array()
        .expect("markers")
        .iter()
        .find(|m| m["name"] == "helipad")
        .expect("helipad");
    let (e, n, h) = (
        centre_e + helipad["x_m"].as_f64().expect("x"),
        centre_n + helipad["y_m"].as_f64().expect("y"),
        helipad["h_m"].as_f64().expect("h"),
    );
    // The truth DSM at the helipad, read by GDAL, is the helipad's height.
    let truth = numbers(&gdal_tool(
        &[
            "gdallocationinfo",
            "-valonly",
            "-geoloc",
            out_dir.join("truth_dsm.tif").to_str().expect("path"),
            &e.to_string(),
            &n.to_string(),
        ],
        None,
    ));
    assert!(
        (truth[0] - h).abs() < 0.01,
        "truth {truth:?} vs helipad {h}"
    );
    let lonlat = numbers(&gdal_tool(
        &[
            "gdaltransform",
            "-s_srs",
            "EPSG:32740",
            "-t_srs",
            "EPSG:4326",
        ],
        Some(&format!("{e} {n} {h}\n")),
    ));

    let mut found = 0;
    for (k, view) in scene["views"].as_array().expect("views").iter().enumerate() {
        let path = out_dir.join(format!("view_{k:02}.tif"));
        let info = gdal_tool(&["gdalinfo", path.to_str().expect("path")], None);
        assert!(info.contains("Type=UInt16"), "{info}");
        assert!(
            info.contains("RPC Metadata:") && info.contains("LINE_NUM_COEFF="),
            "no RPC domain:\n{info}"
        );
        let date = view["acquisition"]["datetime_utc"].as_str().expect("date");
        assert!(
            info.contains(&format!("ACQUISITION_DATETIME={date}")),
            "{info}"
        );
        for key in [
            "SUN_AZIMUTH_DEG=",
            "SUN_ELEVATION_DEG=",
            "SATELLITE_AZIMUTH_DEG=",
            "SATELLITE_ELEVATION_DEG=",
        ] {
            assert!(info.contains(key), "{key} missing:\n{info}");
        }
        // GDAL's own RPC transformer puts the helipad (truth position and height) where the
        // rendered bright square is.
        let pixel = numbers(&gdal_tool(
            &["gdaltransform", "-i", "-rpc", path.to_str().expect("path")],
            Some(&format!("{} {} {}\n", lonlat[0], lonlat[1], lonlat[2])),
        ));
        let (col, row) = (pixel[0], pixel[1]);
        let radius = 10usize;
        if col < radius as f64 + 1.0
            || row < radius as f64 + 1.0
            || col > 255.0 - radius as f64
            || row > 255.0 - radius as f64
        {
            continue;
        }
        let (c0, r0) = (col as usize - radius, row as usize - radius);
        let side = 2 * radius + 1;
        let window = read_window(&path, c0, r0, side);
        assert_eq!(window.len(), side * side);
        let mut sorted = window.clone();
        sorted.sort_by(f64::total_cmp);
        let (median, max) = (sorted[sorted.len() / 2], sorted[sorted.len() - 1]);
        let threshold = median + 0.5 * (max - median);
        let (mut sc, mut sr, mut sw) = (0.0, 0.0, 0.0);
        for (idx, &v) in window.iter().enumerate() {
            if v > threshold {
                sc += (v - median) * ((c0 + idx % side) as f64 + 0.5);
                sr += (v - median) * ((r0 + idx / side) as f64 + 0.5);
                sw += v - median;
            }
        }
        let (bc, br) = (sc / sw, sr / sw);
        assert!(
            (bc - col).hypot(br - row) < 0.75,
            "view {k}: GDAL RPC says ({col:.2}, {row:.2}), bright square at ({bc:.2}, {br:.2})"
        );
        found += 1;
    }
    assert!(found >= 1, "the helipad was inside no view");
}

#[test]
fn sim_preview_and_determinism() {
    let dir = tempfile::tempdir().expect("tempdir");
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    // An earlier two-view scene in `a` is replaced entirely by the one-view scene below.
    let earlier = dsmtiles(&[
        "sim",
        "--out",
        a.to_str().expect("utf-8"),
        "--seed",
        "3",
        "--views",
        "2",
        "--size",
        "64",
        "--gsd",
        "2",
        "--log",
        "warn",
    ]);
    assert!(earlier.status.success(), "{}", stderr(&earlier));
    assert!(a.join("view_01.tif").is_file());
    for out in [&a, &b] {
        let run = dsmtiles(&[
            "sim",
            "--out",
            out.to_str().expect("utf-8"),
            "--seed",
            "9",
            "--views",
            "1",
            "--size",
            "128",
            "--gsd",
            "2",
            "--preview",
            "--log",
            "warn",
        ]);
        assert!(run.status.success(), "{}", stderr(&run));
    }
    assert!(
        !a.join("view_01.tif").exists(),
        "a stale view of the earlier scene is left"
    );
    let png = std::fs::read(a.join("preview.png")).expect("preview.png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    for file in ["view_00.tif", "truth_dsm.tif", "scene.json", "preview.png"] {
        assert_eq!(
            std::fs::read(a.join(file)).expect("a"),
            std::fs::read(b.join(file)).expect("b"),
            "{file} differs"
        );
    }
    // scene.json regenerates the scene; a flag on top of it changes it.
    let c = dir.path().join("c");
    let config = a.join("scene.json");
    let run = dsmtiles(&[
        "sim",
        "--out",
        c.to_str().expect("utf-8"),
        "--config",
        config.to_str().expect("utf-8"),
        "--log",
        "warn",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    assert_eq!(
        std::fs::read(a.join("view_00.tif")).expect("a"),
        std::fs::read(c.join("view_00.tif")).expect("c")
    );
    let run = dsmtiles(&[
        "sim",
        "--out",
        c.to_str().expect("utf-8"),
        "--config",
        config.to_str().expect("utf-8"),
        "--seed",
        "10",
        "--log",
        "warn",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    assert_ne!(
        std::fs::read(a.join("view_00.tif")).expect("a"),
        std::fs::read(c.join("view_00.tif")).expect("c")
    );
}

#[test]
fn sim_bad_arguments_fail_clearly_without_writing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out_dir = dir.path().join("never");
    let out = out_dir.to_str().expect("utf-8");
    for (args, expect) in [
        (vec!["--size", "5"], "size"),
        (vec!["--gsd", "-1"], "gsd"),
        (vec!["--views", "0"], "views"),
        (vec!["--lat", "89"], "lat"),
        (vec!["--gsd", "abc"], "--gsd"),
    ] {
        let mut full = vec!["sim", "--out", out];
        full.extend(args.iter());
        let run = dsmtiles(&full);
        assert!(!run.status.success(), "{args:?} succeeded");
        let err = stderr(&run);
        assert!(
            err.contains(expect),
            "{args:?}: error does not name '{expect}': {err}"
        );
        assert!(!out_dir.exists(), "{args:?} left {out_dir:?} behind");
    }
    // A configuration file with a misspelt control.
    let config = dir.path().join("config.json");
    std::fs::write(
        &config,
        r#"{"views": 2, "city": {"max_tower_hieght_m": 90}}"#,
    )
    .expect("write");
    let run = dsmtiles(&[
        "sim",
        "--out",
        out,
        "--config",
        config.to_str().expect("utf-8"),
    ]);
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("max_tower_hieght_m"),
        "{}",
        stderr(&run)
    );
    assert!(!out_dir.exists());
    // --out naming a file.
    let file = dir.path().join("file.txt");
    std::fs::write(&file, "x").expect("write");
    let run = dsmtiles(&[
        "sim",
        "--out",
        file.to_str().expect("utf-8"),
        "--size",
        "64",
    ]);
    assert!(!run.status.success());
    assert!(stderr(&run).contains("not a directory"), "{}", stderr(&run));
}

/// A whole single-band raster (width, height, values with NaN), through `gdal_translate`.
fn read_raster(path: &Path) -> (usize, usize, Vec<f64>) {
    let text = gdal_tool(
        &[
            "gdal_translate",
            "-q",
            "-of",
            "AAIGrid",
            path.to_str().expect("utf-8 path"),
            "/vsistdout/",
        ],
        None,
    );
    let header = |key: &str| -> usize {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or_else(|| panic!("{key} in AAIGrid header of {}", path.display()))
    };
    let (w, h) = (header("ncols"), header("nrows"));
    let values: Vec<f64> = text
        .lines()
        .skip_while(|l| l.starts_with(|c: char| c.is_ascii_alphabetic()) && !l.starts_with("nan"))
        .flat_map(numbers)
        .collect();
    assert_eq!(values.len(), w * h, "{}", path.display());
    (w, h, values)
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

#[test]
fn sim_pair_truth_disparity_warps_the_target_onto_the_reference() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("scene");
    let out_s = out.to_str().expect("utf-8");
    let run = dsmtiles(&[
        "sim",
        "--out",
        out_s,
        "--seed",
        "5",
        "--size",
        "256",
        "--pair-truth",
        "0,1",
        "--truth-window",
        "64x128",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let pair = out.join("pair_truth/pair_00_01");
    let (w, h, reference) = read_raster(&pair.join("reference.tif"));
    let (_, _, target) = read_raster(&pair.join("target.tif"));
    let (_, _, disparity) = read_raster(&pair.join("disparity_sparse.tif"));
    let target_at = |x: f64, y: usize| -> Option<f64> {
        let x0 = x.floor();
        if x0 < 0.0 || x0 + 1.0 >= w as f64 {
            return None;
        }
        let (i, t) = (y * w + x0 as usize, x - x0);
        let v = target[i] * (1.0 - t) + target[i + 1] * t;
        v.is_finite().then_some(v)
    };
    let mut finite: Vec<f64> = disparity
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .collect();
    finite.sort_by(f64::total_cmp);
    assert!(
        finite.len() > w * h / 10,
        "{} of {} pixels",
        finite.len(),
        w * h
    );
    let median_d = finite[finite.len() / 2];
    // Reference pixels against the target sampled at the exact disparity, at the exact
    // disparity off by ±1.5 px, and at the median disparity (a flat-earth guess).
    let correlation_at = |offset: f64, flat: bool| -> (usize, f64) {
        let (mut r, mut t) = (vec![], vec![]);
        for y in 0..h {
            for x in 0..w {
                let d = disparity[y * w + x];
                if !d.is_finite() || !reference[y * w + x].is_finite() {
                    continue;
                }
                let d = if flat { median_d } else { d + offset };
                if let Some(v) = target_at(x as f64 - d, y) {
                    r.push(reference[y * w + x]);
                    t.push(v);
                }
            }
        }
        (r.len(), correlation(&r, &t))
    };
    let (n, c_exact) = correlation_at(0.0, false);
    let c_off = [-1.5, 1.5].map(|o| correlation_at(o, false).1);
    let c_flat = correlation_at(0.0, true).1;
    eprintln!(
        "pair truth: {n} pixels, disparities {:.1} … {:.1} px; correlation of the reference with the target at the exact disparity {c_exact:.3}, off by ∓1.5 px {c_off:.3?}, at the median disparity {c_flat:.3}",
        finite[0],
        finite[finite.len() - 1]
    );
    assert!(c_exact > 0.75, "exact disparity correlation {c_exact}");
    assert!(
        c_off.iter().all(|&c| c_exact > c + 0.02),
        "{c_exact} vs {c_off:?}"
    );
    assert!(c_exact > c_flat + 0.02, "{c_exact} vs flat {c_flat}");

    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("pair_truth/manifest.json")).expect("manifest"),
    )
    .expect("manifest json");
    let windows = manifest["windows"].as_array().expect("windows");
    assert!(!windows.is_empty(), "{manifest}");
    for key in ["reference", "target", "disparity"] {
        let rel = windows[0][key].as_str().expect(key);
        assert!(out.join("pair_truth").join(rel).is_file(), "{rel}");
    }

    // A pair the scene does not have: a clear error before anything is written.
    let bad = dir.path().join("bad");
    let run = dsmtiles(&[
        "sim",
        "--out",
        bad.to_str().expect("utf-8"),
        "--size",
        "64",
        "--pair-truth",
        "0,7",
    ]);
    assert!(!run.status.success());
    assert!(
        stderr(&run).contains("--pair-truth '0,7'"),
        "{}",
        stderr(&run)
    );
    assert!(!bad.exists(), "nothing written for a bad --pair-truth");
}

/// `camera info` on the sim's views: the view angles at the image centre match the sensor's
/// own satellite elevation and azimuth (azimuth as a UTM grid bearing, so within the grid
/// convergence, < 1° here). Their RPCs span only the scene's heights (±≈ 100 m), which the
/// ray used for the angles once stepped far outside.
#[test]
fn camera_info_view_angles_match_the_simulated_sensors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out_dir = dir.path().join("scene");
    let out = out_dir.to_str().expect("utf-8");
    let run = dsmtiles(&[
        "sim", "--out", out, "--seed", "6", "--views", "3", "--size", "160", "--log", "warn",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let scene: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("scene.json")).expect("scene.json"))
            .expect("scene JSON");
    for view in scene["views"].as_array().expect("views") {
        let file = out_dir.join(view["file"].as_str().expect("file"));
        let info = dsmtiles(&["camera", "info", file.to_str().expect("utf-8"), "--json"]);
        assert!(info.status.success(), "{}", stderr(&info));
        let info: serde_json::Value =
            serde_json::from_slice(&info.stdout).expect("camera info JSON");
        let angle = |v: &serde_json::Value, key: &str| v[key].as_f64().expect(key);
        let measured = &info["centre"]["view"];
        let sensor = &view["sensor"];
        let elevation = angle(measured, "elevation_deg");
        let truth = angle(sensor, "satellite_elevation_deg");
        assert!(
            (elevation - truth).abs() < 0.05,
            "elevation {elevation} vs {truth}"
        );
        if truth < 85.0 {
            let azimuth = angle(measured, "azimuth_deg");
            let truth = angle(sensor, "satellite_azimuth_deg");
            let diff = (azimuth - truth + 540.0).rem_euclid(360.0) - 180.0;
            assert!(diff.abs() < 1.0, "azimuth {azimuth} vs {truth}");
        }
    }
}
