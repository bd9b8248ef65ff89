//! `dsmtiles dsm` as a user runs it: the real binary, real GDAL files.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

/// The real Pléiades pair (img_01, img_02), or `None` with a SKIP message when
/// `../shared/data/pleiades-s2p` (or `$DSMTILES_SHARED_DATA`) is absent.
fn pleiades_pair() -> Option<(PathBuf, PathBuf)> {
    let data = common::pleiades_data()?;
    Some((data.join("pair/img_01.tif"), data.join("pair/img_02.tif")))
}

fn dsmtiles(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dsmtiles"))
        .args(["--log", "warn", "dsm"])
        .args(args)
        .output()
        .expect("running dsmtiles")
}

/// Runs a failing command and checks: exit ≠ 0, the message, nothing left in `dir`.
fn assert_fails_cleanly(dir: &Path, args: &[&str], message: &str) {
    let out = dsmtiles(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(
        stderr.contains(message),
        "{args:?}: expected '{message}' in: {stderr}"
    );
    let left: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert!(left.is_empty(), "{args:?} left {left:?}");
}

#[test]
fn bad_input_fails_with_a_clear_message_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dsm.tif");
    let out = out.to_str().unwrap();
    let missing = dir.path().join("missing.tif");
    let missing = missing.to_str().unwrap();
    assert_fails_cleanly(
        dir.path(),
        &[missing, missing, "--roi", "0,0,10,10", "-o", out],
        "missing.tif': no such file",
    );
    // Destinations are checked before any work: a run never fails at its end with some of
    // its files written (a directory as output used to leave the confidence raster).
    let folder = dir.path().to_str().unwrap();
    assert_fails_cleanly(
        dir.path(),
        &[missing, missing, "--roi", "0,0,10,10", "-o", folder],
        "is a directory: give a file name",
    );
    let report_elsewhere = dir.path().join("no/such/folder/report.json");
    assert_fails_cleanly(
        dir.path(),
        &[
            missing,
            missing,
            "--roi",
            "0,0,10,10",
            "--report",
            report_elsewhere.to_str().unwrap(),
            "-o",
            out,
        ],
        "report folder",
    );
    for (sgm, message) in [
        ("p2=20", "SGM settings: penalties p1 = 24, p2 = 20"),
        ("census=4x4", "must be odd"),
        ("speed=1", "unknown --sgm key 'speed'"),
    ] {
        let args = [
            missing,
            missing,
            "--roi",
            "0,0,10,10",
            "--sgm",
            sgm,
            "-o",
            out,
        ];
        assert_fails_cleanly(dir.path(), &args, message);
    }
    let Some((a, b)) = pleiades_pair() else {
        return;
    };
    let (a, b) = (a.to_str().unwrap(), b.to_str().unwrap());
    assert_fails_cleanly(
        dir.path(),
        &[a, "--roi", "150,150,700,700", "-o", out],
        "at least two images",
    );
    assert_fails_cleanly(
        dir.path(),
        &[a, b, "--roi", "900,900,700,700", "-o", out],
        "not inside",
    );
    assert_fails_cleanly(
        dir.path(),
        &[
            a,
            b,
            "--bbox",
            "10,10,10.01,10.01",
            "--height-range",
            "2250,2400",
            "-o",
            out,
        ],
        "outside",
    );
    assert_fails_cleanly(
        dir.path(),
        &[
            a,
            b,
            "--roi",
            "150,150,700,700",
            "--resolution",
            "0",
            "--height-range",
            "2250,2400",
            "-o",
            out,
        ],
        "absurd",
    );
    assert_fails_cleanly(
        dir.path(),
        &[
            a,
            b,
            "--roi",
            "150,150,700,700",
            "--resolution",
            "abc",
            "-o",
            out,
        ],
        "--resolution",
    );
    // A file that is not an image.
    let junk = dir.path().join("junk.tif");
    std::fs::write(&junk, b"not a tiff").unwrap();
    let out2 = dsmtiles(&[
        a,
        junk.to_str().unwrap(),
        "--roi",
        "150,150,700,700",
        "-o",
        out,
    ]);
    assert!(!out2.status.success());
    assert!(String::from_utf8_lossy(&out2.stderr).contains("junk.tif"));
    assert!(!Path::new(out).exists());
}

#[test]
fn unreadable_images_are_named_with_the_reason() {
    let inputs = tempfile::tempdir().unwrap();
    let scene = simulate(inputs.path(), &["--size", "160"]);
    let view = |i: usize| scene.join(format!("view_0{i}.tif"));
    let junk = inputs.path().join("junk.tif");
    std::fs::write(&junk, b"not a tiff").unwrap();
    let bytes = std::fs::read(view(1)).unwrap();
    let truncated = inputs.path().join("truncated.tif");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();

    let out_dir = tempfile::tempdir().unwrap();
    let out = out_dir.path().join("dsm.tif");
    let out = out.to_str().unwrap();
    let good = view(0);
    let good = good.to_str().unwrap();
    let empty = inputs.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let empty = empty.to_str().unwrap();
    for (other, message) in [
        (
            junk.to_str().unwrap(),
            "junk.tif': not a raster GDAL can read",
        ),
        (empty, "empty' holds no images with RPCs"),
        (truncated.to_str().unwrap(), "truncated.tif'"),
    ] {
        let args = [good, other, "--roi", "16,16,128,128", "-o", out];
        assert_fails_cleanly(out_dir.path(), &args, message);
    }
}

fn read_band(path: &Path) -> (Vec<f32>, usize, usize, [f64; 6]) {
    let ds = gdal::Dataset::open(path).unwrap();
    let (w, h) = ds.raster_size();
    let band = ds.rasterband(1).unwrap();
    let data = band.read_as::<f32>((0, 0), (w, h), (w, h), None).unwrap();
    (
        data.into_shape_and_vec().1,
        w,
        h,
        ds.geo_transform().unwrap(),
    )
}

/// A raster without georeferencing (the rectified images): its pixels and size.
fn read_pixels(path: &Path) -> (Vec<f32>, usize, usize) {
    let ds = gdal::Dataset::open(path).unwrap();
    let (w, h) = ds.raster_size();
    let band = ds.rasterband(1).unwrap();
    let data = band.read_as::<f32>((0, 0), (w, h), (w, h), None).unwrap();
    (data.into_shape_and_vec().1, w, h)
}

fn percentile(sorted: &[f32], q: f64) -> f32 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The real Pléiades pair against s2p's DSM of the same ROI (another pipeline, not truth).
#[test]
fn pleiades_pair_dsm_agrees_with_s2p() {
    let Some((a, b)) = pleiades_pair() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dsm.tif");
    let report = dir.path().join("report.json");
    let run = dsmtiles(&[
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--roi",
        "150,150,700,700",
        "--resolution",
        "0.5",
        "--report",
        report.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );

    // A COG: Float32, NaN nodata, deflate, overviews; the confidence raster beside it.
    let ds = gdal::Dataset::open(&out).unwrap();
    use gdal::Metadata;
    assert_eq!(
        ds.metadata_item("LAYOUT", "IMAGE_STRUCTURE").as_deref(),
        Some("COG")
    );
    assert_eq!(
        ds.metadata_item("COMPRESSION", "IMAGE_STRUCTURE")
            .as_deref(),
        Some("DEFLATE")
    );
    let band = ds.rasterband(1).unwrap();
    assert_eq!(band.band_type(), gdal::raster::GdalDataType::Float32);
    assert!(band.no_data_value().unwrap().is_nan());
    assert!(band.overview_count().unwrap() >= 1);
    assert!(dir.path().join("dsm_confidence.tif").exists());
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let pairs = report["plan"]["pairs"]["pairs"].as_array().unwrap();
    assert!(pairs[0]["chosen"].as_bool().unwrap());
    assert!(report["timings_s"].as_array().unwrap().len() >= 7);

    // Compare on the common cells (both grids are aligned on multiples of 0.5 m).
    let (ours, w, h, gt) = read_band(&out);
    let (theirs, rw, rh, rgt) = read_band(&a.with_file_name("s2p_dsm.tif"));
    let dc = ((gt[0] - rgt[0]) / 0.5).round() as i64;
    let dr = ((rgt[3] - gt[3]) / 0.5).round() as i64;
    let mut diffs = Vec::new();
    let mut ours_valid_on_ref = 0usize;
    for r in 0..rh as i64 {
        for c in 0..rw as i64 {
            let (oc, or) = (c - dc, r - dr);
            if oc < 0 || or < 0 || oc >= w as i64 || or >= h as i64 {
                continue;
            }
            let o = ours[or as usize * w + oc as usize];
            let t = theirs[r as usize * rw + c as usize];
            if o.is_finite() {
                ours_valid_on_ref += 1;
                if t.is_finite() {
                    diffs.push((o - t).abs());
                }
            }
        }
    }
    let theirs_valid = theirs.iter().filter(|v| v.is_finite()).count();
    diffs.sort_by(f32::total_cmp);
    let (median, p90) = (percentile(&diffs, 0.5), percentile(&diffs, 0.9));
    let ratio = ours_valid_on_ref as f64 / theirs_valid as f64;
    eprintln!("pair vs s2p: median |diff| {median:.3} m, p90 {p90:.3} m, valid ratio {ratio:.3}");
    assert!(median <= 0.3, "median |diff| {median} m");
    assert!(p90 <= 1.5, "p90 |diff| {p90} m");
    assert!(ratio >= 0.98, "valid cells {ratio} of s2p's");
}

/// A lon/lat box and a Web Mercator grid, as the tile server asks for.
#[test]
fn bbox_in_web_mercator() {
    let Some((a, b)) = pleiades_pair() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dsm3857.tif");
    let run = dsmtiles(&[
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--bbox",
        "55.649,-21.232,55.652,-21.229",
        "--crs",
        "EPSG:3857",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let ds = gdal::Dataset::open(&out).unwrap();
    assert_eq!(ds.spatial_ref().unwrap().auth_code().unwrap(), 3857);
    let (values, w, h, gt) = read_band(&out);
    // 0.003° of longitude is ≈ 334 Web Mercator metres: ≈ 668 cells of 0.5.
    assert!((w as i64 - 668).abs() <= 2, "width {w}");
    assert!(h > 600, "height {h}");
    assert_eq!(gt[1], 0.5);
    let valid: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
    assert!(
        valid.len() as f64 > 0.9 * (w * h) as f64,
        "{} of {}",
        valid.len(),
        w * h
    );
    // Heights of the area (s2p's DSM of the ROI spans ≈ 2270–2377 m).
    let mut sorted = valid;
    sorted.sort_by(f32::total_cmp);
    let (lo, hi) = (percentile(&sorted, 0.01), percentile(&sorted, 0.99));
    assert!(lo > 2250.0 && hi < 2400.0, "{lo} … {hi}");
}

fn simulate(dir: &Path, extra: &[&str]) -> PathBuf {
    let out = dir.join("scene");
    let run = Command::new(env!("CARGO_BIN_EXE_dsmtiles"))
        .args(["--log", "warn", "sim", "--out", out.to_str().unwrap()])
        .args(["--seed", "5", "--views", "3"])
        .args(extra)
        .output()
        .expect("running dsmtiles sim");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    out
}

/// The paths of a simulated scene's three views.
fn view_paths(scene: &Path) -> Vec<String> {
    (0..3)
        .map(|k| scene.join(format!("view_{k:02}.tif")).display().to_string())
        .collect()
}

/// The report of a `dsm --report` run on the scene's three views (DSM `dsm.tif` in `dir`).
fn dsm_report(
    dir: &Path,
    scene: &Path,
    roi: &str,
    resolution: &str,
    extra: &[&str],
) -> serde_json::Value {
    let report = dir.join("report.json");
    let views = view_paths(scene);
    let mut args: Vec<&str> = views.iter().map(String::as_str).collect();
    let (report_arg, out_arg) = (
        report.display().to_string(),
        dir.join("dsm.tif").display().to_string(),
    );
    args.extend([
        "--roi",
        roi,
        "--resolution",
        resolution,
        "--report",
        &report_arg,
        "-o",
        &out_arg,
    ]);
    args.extend(extra);
    let run = dsmtiles(&args);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap()
}

/// The report names the matcher and every option of the run, and `--disparity-median 0`
/// really turns the post-filter off (the DSM differs from the default run's).
#[test]
fn report_records_the_options_and_the_disparity_median_is_wired() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1"]);
    let (on_dir, off_dir) = (dir.path().join("on"), dir.path().join("off"));
    std::fs::create_dir(&on_dir).unwrap();
    std::fs::create_dir(&off_dir).unwrap();
    let on = dsm_report(&on_dir, &scene, "64,64,128,128", "1", &[]);
    let off = dsm_report(
        &off_dir,
        &scene,
        "64,64,128,128",
        "1",
        &["--disparity-median", "0", "--radius", "1.5"],
    );
    assert_eq!(on["matcher"], "sgm");
    assert_eq!(on["options"]["disparity_median"]["radius_px"], 4);
    assert_eq!(on["options"]["rasterize"]["radius_px"], 2.0);
    assert_eq!(off["options"]["disparity_median"]["radius_px"], 0);
    assert_eq!(off["options"]["rasterize"]["radius_px"], 1.5);
    let (with, _, _, _) = read_band(&on_dir.join("dsm.tif"));
    let (_, w, h, _) = read_band(&off_dir.join("dsm.tif"));
    // Same radius as the default run, only the filter off.
    let plain = dsm_report(
        &off_dir,
        &scene,
        "64,64,128,128",
        "1",
        &["--disparity-median", "0"],
    );
    assert_eq!(plain["options"]["disparity_median"]["radius_px"], 0);
    let (without, pw, ph, _) = read_band(&off_dir.join("dsm.tif"));
    assert_eq!((w, h), (pw, ph));
    let moved = with
        .iter()
        .zip(&without)
        .filter(|(a, b)| a.is_finite() && b.is_finite() && (*a - *b).abs() > 0.01)
        .count();
    assert!(
        moved * 20 > with.iter().filter(|v| v.is_finite()).count(),
        "the post-filter moved only {moved} cells"
    );

    // What the rasters hold, as GIS software shows it.
    use gdal::Metadata;
    let dsm = gdal::Dataset::open(on_dir.join("dsm.tif")).unwrap();
    let band = dsm.rasterband(1).unwrap();
    assert_eq!(band.unit(), "m");
    assert_eq!(
        band.description().unwrap(),
        "height above the WGS 84 ellipsoid"
    );
    assert_eq!(
        dsm.metadata_item("VERTICAL_REFERENCE", "").as_deref(),
        Some("WGS 84 ellipsoid")
    );
    let software = dsm.metadata_item("TIFFTAG_SOFTWARE", "").unwrap();
    assert!(software.starts_with("dsmtiles "), "{software}");
    let confidence = gdal::Dataset::open(on_dir.join("dsm_confidence.tif")).unwrap();
    let description = confidence.rasterband(1).unwrap().description().unwrap();
    assert!(description.starts_with("confidence"), "{description}");

    // A dry run plans exactly what the run did, and writes only the report.
    let dry_dir = dir.path().join("dry");
    std::fs::create_dir(&dry_dir).unwrap();
    let dry = dsm_report(&dry_dir, &scene, "64,64,128,128", "1", &["--dry-run"]);
    assert_eq!(dry["dry_run"], true);
    assert!(on.get("dry_run").is_none());
    assert_eq!(dry["plan"], on["plan"]);
    assert_eq!(dry["tiles"].as_array().map(Vec::len), Some(0));
    let written: Vec<_> = std::fs::read_dir(&dry_dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(written, ["report.json"], "a dry run writes the report only");
}

/// `--crs` takes any map CRS: a geographic one gets square cells of the resolution along the
/// meridian, in degrees, holding the same heights as the UTM grid; a CRS that is not one
/// stops the run before any work, naming it.
#[test]
fn geographic_grids_hold_the_same_heights_and_unknown_crs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1"]);
    let (utm_dir, geo_dir, bad_dir) = (
        dir.path().join("utm"),
        dir.path().join("geo"),
        dir.path().join("bad"),
    );
    for d in [&utm_dir, &geo_dir, &bad_dir] {
        std::fs::create_dir(d).unwrap();
    }
    let roi = "64,64,128,128";
    dsm_report(&utm_dir, &scene, roi, "1", &[]);
    let geo = dsm_report(&geo_dir, &scene, roi, "1", &["--crs", "EPSG:4326"]);
    assert_eq!(geo["plan"]["grid"]["crs"], "EPSG:4326");
    let (_, _, _, gt) = read_band(&geo_dir.join("dsm.tif"));
    // 1 m of meridian at the scene's 20.9° S is 1 / 110 716 of a degree.
    assert!((gt[1] * 110_716.0 - 1.0).abs() < 1e-3, "cell {}°", gt[1]);
    assert_eq!(gt[5], -gt[1]);

    // The geographic DSM warped (nearest) onto the UTM DSM's grid.
    let (utm, w, h, ugt) = read_band(&utm_dir.join("dsm.tif"));
    let warped = geo_dir.join("on_utm.tif");
    let utm_wkt = gdal::Dataset::open(utm_dir.join("dsm.tif"))
        .unwrap()
        .spatial_ref()
        .unwrap()
        .to_wkt()
        .unwrap();
    let extent = [
        ugt[0],
        ugt[3] + h as f64 * ugt[5],
        ugt[0] + w as f64 * ugt[1],
        ugt[3],
    ];
    let run = Command::new("gdalwarp")
        .args(["-q", "-r", "near", "-dstnodata", "nan", "-t_srs", &utm_wkt])
        .args(["-ts", &w.to_string(), &h.to_string(), "-te"])
        .args(extent.iter().map(|v| v.to_string()))
        .arg(geo_dir.join("dsm.tif"))
        .arg(&warped)
        .output()
        .expect("gdalwarp");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let (on_utm, _, _, _) = read_band(&warped);
    let mut differences: Vec<f32> = utm
        .iter()
        .zip(&on_utm)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (a - b).abs())
        .collect();
    let valid = utm.iter().filter(|v| v.is_finite()).count();
    assert!(
        differences.len() * 10 > valid * 9,
        "{} of {valid}",
        differences.len()
    );
    differences.sort_by(f32::total_cmp);
    let median = percentile(&differences, 0.5);
    assert!(median < 0.25, "median |UTM − geographic| {median} m");

    let views = view_paths(&scene);
    let out = bad_dir.join("dsm.tif").display().to_string();
    for (crs, message) in [
        ("foo", "CRS 'foo' is not one GDAL/PROJ knows"),
        ("EPSG:4978", "is not a map CRS"),
    ] {
        let mut args: Vec<&str> = views.iter().map(String::as_str).collect();
        args.extend(["--roi", roi, "--crs", crs, "-o", &out]);
        assert_fails_cleanly(&bad_dir, &args, message);
    }
}

/// `--aoi` takes polygons from a vector file in any CRS: the DSM covers their box, holds
/// exactly the heights of a `--bbox` run of that box inside them and nodata outside.
#[test]
fn aoi_polygons_bound_the_dsm() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1"]);
    // A triangle (half its bounding box) around the scene's centre (55.45° E, 20.9° S).
    let (w, s, e, n) = (55.4494, -20.9005, 55.4506, -20.8995);
    let geojson = dir.path().join("aoi.geojson");
    let triangle = serde_json::json!({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",
            "coordinates": [[[w, s], [e, s], [(w + e) / 2.0, n], [w, s]]]}},
        {"type": "Feature", "properties": {}, "geometry": {"type": "Point",
            "coordinates": [w, n]}}]});
    std::fs::write(&geojson, triangle.to_string()).unwrap();
    let views = view_paths(&scene);
    let run_dsm = |area: &[&str], name: &str| {
        let out = dir.path().join(name);
        let mut args: Vec<&str> = views.iter().map(String::as_str).collect();
        let out_arg = out.display().to_string();
        args.extend(area);
        args.extend(["--resolution", "1", "-o", &out_arg]);
        let run = dsmtiles(&args);
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        read_band(&out)
    };
    let aoi = geojson.display().to_string();
    let (in_aoi, width, height, gt) = run_dsm(&["--aoi", &aoi], "aoi.tif");
    let bbox = format!("{w},{s},{e},{n}");
    let (in_box, bw, bh, bgt) = run_dsm(&["--bbox", &bbox], "box.tif");
    assert_eq!((width, height, gt), (bw, bh, bgt), "same grid");
    let finite = |v: &[f32]| v.iter().filter(|h| h.is_finite()).count();
    for (a, b) in in_aoi.iter().zip(&in_box) {
        assert!(
            a.is_nan() || a == b,
            "{a} inside the AOI but {b} in the box run"
        );
    }
    let share = finite(&in_aoi) as f64 / finite(&in_box) as f64;
    assert!(
        (0.4..0.6).contains(&share),
        "the triangle kept {share} of the box"
    );
    // The box's top corners lie outside the triangle.
    for col in [0, width - 1] {
        assert!(
            in_aoi[col].is_nan() && in_box[col].is_finite(),
            "corner column {col}"
        );
    }

    // The same triangle as a GeoPackage in UTM gives the same DSM.
    let gpkg = dir.path().join("aoi_utm.gpkg");
    let ogr = Command::new("ogr2ogr")
        .args(["-t_srs", "EPSG:32740"])
        .arg(&gpkg)
        .arg(&geojson)
        .output()
        .expect("ogr2ogr");
    assert!(
        ogr.status.success(),
        "{}",
        String::from_utf8_lossy(&ogr.stderr)
    );
    let (from_gpkg, _, _, _) = run_dsm(&["--aoi", &gpkg.display().to_string()], "gpkg.tif");
    let differing = from_gpkg
        .iter()
        .zip(&in_aoi)
        .filter(|(a, b)| a.is_finite() != b.is_finite())
        .count();
    assert!(differing * 200 < width * height, "{differing} cells differ");

    // Two small squares at opposite corners of their box, with 64-cell tiles: the tiles
    // between them are not computed, and the report counts only the cells inside.
    let corners = dir.path().join("corners.geojson");
    let square = |lon: f64, lat: f64| {
        let d = 0.0002;
        serde_json::json!([[
            [lon, lat],
            [lon + d, lat],
            [lon + d, lat + d],
            [lon, lat + d],
            [lon, lat]
        ]])
    };
    let squares = serde_json::json!({"type": "MultiPolygon",
        "coordinates": [square(w, s), square(e - 0.0002, n - 0.0002)]});
    std::fs::write(&corners, squares.to_string()).unwrap();
    let report_path = dir.path().join("corners.json");
    let (in_squares, sw, sh, _) = run_dsm(
        &[
            "--aoi",
            corners.to_str().unwrap(),
            "--tile-size",
            "64",
            "--report",
            report_path.to_str().unwrap(),
        ],
        "corners.tif",
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report_path).unwrap()).unwrap();
    let tiles = report["tiles"].as_array().unwrap();
    let skipped = tiles
        .iter()
        .filter(|t| t["pairs"].as_array().unwrap().is_empty())
        .count();
    assert!(
        tiles.len() >= 4 && skipped >= 2,
        "{skipped} of {} tiles skipped",
        tiles.len()
    );
    // Each square is ≈ 21 m × 22 m: ≈ 470 cells of 1 m.
    let area_cells = report["totals"]["cells"].as_u64().unwrap();
    assert!(
        (700..1100).contains(&area_cells),
        "{area_cells} cells in the squares"
    );
    let valid = finite(&in_squares);
    assert!(
        valid as u64 <= area_cells && valid * 10 > area_cells as usize * 6,
        "{valid} valid of {area_cells}"
    );
    assert!(sw * sh > 4 * area_cells as usize, "{sw}×{sh}");

    // Files without a polygon, or no file at all.
    let points = dir.path().join("points.geojson");
    std::fs::write(
        &points,
        serde_json::json!({"type": "Point", "coordinates": [w, s]}).to_string(),
    )
    .unwrap();
    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    let out = bad.join("dsm.tif").display().to_string();
    let missing = dir.path().join("missing.geojson").display().to_string();
    let points = points.display().to_string();
    for (file, message) in [
        (points.as_str(), "has no polygon, only 1 point or line"),
        (missing.as_str(), "missing.geojson': no such file"),
    ] {
        let mut args: Vec<&str> = views.iter().map(String::as_str).collect();
        args.extend(["--aoi", file, "-o", &out]);
        assert_fails_cleanly(&bad, &args, message);
    }
}

/// `--sgm` reaches the matcher: the report lists every SGM parameter used, and turning the
/// left-right check and the speckle filter off leaves more matched cells.
#[test]
fn sgm_settings_reach_the_matcher_and_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1"]);
    let (checked_dir, unchecked_dir) = (dir.path().join("checked"), dir.path().join("unchecked"));
    std::fs::create_dir(&checked_dir).unwrap();
    std::fs::create_dir(&unchecked_dir).unwrap();
    let exact = ["--radius", "0"];
    let checked = dsm_report(&checked_dir, &scene, "64,64,128,128", "1", &exact);
    let sgm = &checked["sgm"];
    assert_eq!(sgm["census_window"]["width"], 5);
    assert_eq!(
        (sgm["p1"].as_u64(), sgm["p2"].as_u64()),
        (Some(24), Some(100))
    );
    assert_eq!(sgm["lr_max_diff_px"], 1);
    assert_eq!(sgm["speckle_min_region_px"], 60);
    let unchecked = dsm_report(
        &unchecked_dir,
        &scene,
        "64,64,128,128",
        "1",
        &[
            &exact[..],
            &["--sgm", "census=7x5,lr_check=off", "--sgm", "speckle=0"],
        ]
        .concat(),
    );
    let sgm = &unchecked["sgm"];
    assert_eq!(sgm["census_window"]["width"], 7);
    assert_eq!(sgm["census_window"]["height"], 5);
    assert!(sgm["lr_max_diff_px"].is_null(), "{sgm}");
    assert_eq!(sgm["speckle_min_region_px"], 0);
    assert_eq!(sgm["p1"], 24, "unset keys keep their defaults");
    let valid = |d: &Path| {
        let (v, _, _, _) = read_band(&d.join("dsm.tif"));
        v.iter().filter(|x| x.is_finite()).count()
    };
    let (with_checks, without) = (valid(&checked_dir), valid(&unchecked_dir));
    assert!(
        without > with_checks + with_checks / 50,
        "valid cells: {with_checks} with the checks, {without} without"
    );
}

fn pairs_of(report: &serde_json::Value) -> Vec<serde_json::Value> {
    report["plan"]["pairs"]["pairs"].as_array().unwrap().clone()
}

/// Pair selection reads the acquisition dates and sun angles that `dsmtiles sim` writes into
/// its views' TIFF metadata: revisits are weeks apart with different suns, one pass seconds.
#[test]
fn pair_report_uses_the_views_acquisition_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let small = ["--size", "256", "--gsd", "1"];
    let revisits = simulate(dir.path(), &small);
    for pair in pairs_of(&dsm_report(
        dir.path(),
        &revisits,
        "64,64,128,128",
        "1",
        &[],
    )) {
        let days = pair["time_difference_days"].as_f64().expect("time known");
        assert!(days >= 12.0, "revisits {days} days apart: {pair}");
        assert!(pair["sun_difference_deg"].as_f64().expect("sun known") > 0.1);
    }
    let pass_dir = dir.path().join("pass");
    std::fs::create_dir(&pass_dir).unwrap();
    let pass = simulate(&pass_dir, &[&small[..], &["--same-pass"]].concat());
    let report = dsm_report(&pass_dir, &pass, "64,64,128,128", "1", &[]);
    let pairs = pairs_of(&report);
    assert_eq!(pairs.len(), 3);
    for pair in &pairs {
        let days = pair["time_difference_days"].as_f64().expect("time known");
        assert!(days * 86_400.0 <= 91.0, "one pass, {days} days apart");
        assert!(pair["sun_difference_deg"].as_f64().expect("sun known") < 0.5);
        assert_eq!(pair["chosen"], true, "{pair}");
    }
    // Fore and aft views look at the scene from opposite ends of the track.
    let scene: serde_json::Value =
        serde_json::from_slice(&std::fs::read(pass.join("scene.json")).unwrap()).unwrap();
    let azimuth = |k: usize| scene["views"][k]["sensor"]["satellite_azimuth_deg"].as_f64();
    let turn = (azimuth(0).unwrap() - azimuth(2).unwrap()).rem_euclid(360.0);
    assert!(
        (150.0..=210.0).contains(&turn),
        "fore/aft azimuths differ by {turn}°"
    );
}

/// The landmark tower's roof holds few sparse matches; the coarse pass must still search up
/// to its top (its dense 1/4-resolution match finds it), or the roof would be a void.
#[test]
fn coarse_pass_searches_up_to_the_tower_top() {
    let dir = tempfile::tempdir().unwrap();
    let scene_dir = simulate(dir.path(), &["--size", "512"]);
    let report = dsm_report(dir.path(), &scene_dir, "64,64,384,384", "0.5", &[]);
    let scene: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scene_dir.join("scene.json")).unwrap()).unwrap();
    let tower_top_m = scene["height_range_m"][1].as_f64().unwrap();
    let searched = &report["plan"]["height_range_m"];
    assert!(
        searched[1].as_f64().unwrap() >= tower_top_m,
        "searched {searched} m, tower top {tower_top_m} m"
    );
}

/// `--keep-rectified` writes each chosen pair's rectified images and matched disparity and
/// confidence (GDAL-readable, the size the report gives) and the disparity range the matcher
/// searched; a folder that cannot be created is a clear error that leaves no DSM behind.
#[test]
fn keep_rectified_writes_each_pairs_matcher_input() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1"]);
    let kept = dir.path().join("rectified");
    let kept_arg = kept.display().to_string();
    let report = dsm_report(
        dir.path(),
        &scene,
        "64,64,128,128",
        "1",
        &["--keep-rectified", &kept_arg],
    );
    let pairs = report["tiles"][0]["pairs"].as_array().unwrap();
    assert!(!pairs.is_empty());
    let files = std::fs::read_dir(&kept).unwrap().count();
    assert_eq!(files, 5 * pairs.len(), "five files per pair");
    let infos: Vec<serde_json::Value> = std::fs::read_dir(&kept)
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.to_string_lossy().ends_with("_pair.json"))
        .map(|path| serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap())
        .collect();
    for pair in pairs {
        let info = infos
            .iter()
            .find(|info| info["reference"] == pair["reference"] && info["target"] == pair["target"])
            .unwrap_or_else(|| panic!("no _pair.json for {pair}"));
        assert_eq!(info["tile"], 0);
        for key in ["disparity_min_px", "disparity_max_px"] {
            assert_eq!(info[key], pair[key], "{key} of {info}");
        }
        let size = (
            pair["rectified_width"].as_u64().unwrap() as usize,
            pair["rectified_height"].as_u64().unwrap() as usize,
        );
        for which in ["reference", "target"] {
            let name = info[format!("{which}_image")].as_str().unwrap();
            let (data, w, h) = read_pixels(&kept.join(name));
            assert_eq!((w, h), size, "{name}");
            let finite: Vec<f32> = data.iter().copied().filter(|v| v.is_finite()).collect();
            assert!(
                finite.len() * 2 > data.len(),
                "{name}: mostly outside the images"
            );
            let (lo, hi) = finite
                .iter()
                .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            assert!(hi > lo, "{name} is flat");
        }
        let (disparity, w, h) = read_pixels(&kept.join(info["disparity_image"].as_str().unwrap()));
        let (confidence, cw, ch) =
            read_pixels(&kept.join(info["confidence_image"].as_str().unwrap()));
        assert_eq!(((w, h), (cw, ch)), (size, size));
        let range = (
            info["disparity_min_px"].as_f64().unwrap() as f32,
            info["disparity_max_px"].as_f64().unwrap() as f32,
        );
        let matched = disparity.iter().filter(|d| d.is_finite()).count();
        // Multi-date views of a small scene (shadows and cars change, walls occlude) and
        // the rectified frame's margins: about half the pixels match.
        assert!(
            matched * 3 > disparity.len(),
            "{matched} of {} matched",
            disparity.len()
        );
        for (&d, &c) in disparity.iter().zip(&confidence) {
            assert!((0.0..=1.0).contains(&c), "confidence {c}");
            if d.is_finite() {
                assert!(
                    d >= range.0 - 1.0 && d <= range.1 + 1.0,
                    "{d} outside {range:?}"
                );
            } else {
                assert_eq!(c, 0.0, "confidence where unmatched");
            }
        }
    }

    let blocked = dir.path().join("a_file");
    std::fs::write(&blocked, b"not a folder").unwrap();
    let out = dir.path().join("blocked.tif");
    let views = view_paths(&scene);
    let mut args: Vec<&str> = views.iter().map(String::as_str).collect();
    let (blocked_arg, out_arg) = (
        blocked.join("sub").display().to_string(),
        out.display().to_string(),
    );
    args.extend([
        "--roi",
        "64,64,128,128",
        "--resolution",
        "1",
        "--keep-rectified",
        &blocked_arg,
        "-o",
        &out_arg,
    ]);
    let run = dsmtiles(&args);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("a_file"), "{stderr}");
    assert!(!out.exists());
}

/// The images can be a directory, a glob or a STAC ItemCollection: the same views, the same
/// plan; the STAC items' dates override the files'.
#[test]
fn images_from_a_directory_a_glob_or_stac_items() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1"]);
    let run = |images: &[&str], name: &str| {
        let out = dir.path().join(name);
        std::fs::create_dir(&out).unwrap();
        let report = out.join("report.json");
        let mut args = images.to_vec();
        let (report_arg, out_arg) = (
            report.display().to_string(),
            out.join("dsm.tif").display().to_string(),
        );
        args.extend(["--roi", "64,64,128,128", "--resolution", "1", "--dry-run"]);
        args.extend(["--report", &report_arg, "-o", &out_arg]);
        let run = dsmtiles(&args);
        assert!(
            run.status.success(),
            "{images:?}: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&std::fs::read(&report).unwrap()).unwrap()
    };
    let views = view_paths(&scene);
    let files = run(
        &views.iter().map(String::as_str).collect::<Vec<_>>(),
        "files",
    );
    let folder = run(&[scene.to_str().unwrap()], "folder");
    let glob = scene.join("view_*.tif").display().to_string();
    let globbed = run(&[&glob], "glob");
    assert_eq!(
        folder["images"], files["images"],
        "the views only, not the truth rasters"
    );
    assert_eq!(folder["plan"], files["plan"]);
    assert_eq!(globbed["plan"], files["plan"]);

    // All three items on one day: the pairs are no longer revisits.
    let features: Vec<serde_json::Value> = (0..3)
        .map(|k| {
            serde_json::json!({
                "type": "Feature", "stac_version": "1.0.0", "id": format!("view-{k}"),
                "properties": {"datetime": format!("2024-05-01T10:00:0{k}Z")},
                "assets": {"image": {"href": format!("view_{k:02}.tif"), "roles": ["data"]}}
            })
        })
        .collect();
    let items = scene.join("items.json");
    let doc = serde_json::json!({"type": "FeatureCollection", "features": features});
    std::fs::write(&items, doc.to_string()).unwrap();
    let stac = run(&[items.to_str().unwrap()], "stac");
    assert_eq!(stac["images"], files["images"]);
    for (from_stac, from_files) in pairs_of(&stac).iter().zip(pairs_of(&files)) {
        let days = from_stac["time_difference_days"].as_f64().unwrap();
        assert!(days * 86_400.0 < 3.0, "STAC dates: {days} days apart");
        assert!(from_files["time_difference_days"].as_f64().unwrap() >= 12.0);
    }
}

/// Reads a LAS file with laspy (the project's `.venv`, installed by `scripts/setup`): a JSON
/// summary of the header, and the points' x, y, z, point source ID, intensity, confidence
/// and intersection error as rows of f64 in `dump`.
fn read_las_with_laspy(las: &Path, dump: &Path) -> serde_json::Value {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    let script = r#"
import json, sys
import laspy, numpy as np
las = laspy.read(sys.argv[1])
h = las.header
wkt = [v.string for v in h.vlrs if v.record_id == 2112]
columns = [las.x, las.y, las.z, las.point_source_id, las.intensity,
           las.confidence, las.intersection_error]
np.stack([np.asarray(c, dtype=np.float64) for c in columns], axis=1).tofile(sys.argv[2])
print(json.dumps({
    "version": str(h.version), "point_format": h.point_format.id,
    "count": int(h.point_count), "mins": list(h.mins), "maxs": list(h.maxs),
    "extra_dimensions": list(h.point_format.extra_dimension_names),
    "wkt": wkt[0] if wkt else None,
    "return_numbers": sorted(set(int(v) for v in np.unique(las.return_number))),
}))
"#;
    let out = Command::new(&python)
        .args(["-c", script])
        .arg(las)
        .arg(dump)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/setup)", python.display()));
    assert!(
        out.status.success(),
        "laspy: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn las_rows(dump: &Path) -> Vec<[f64; 7]> {
    std::fs::read(dump)
        .unwrap()
        .chunks_exact(56)
        .map(|row| {
            std::array::from_fn(|i| f64::from_le_bytes(row[i * 8..i * 8 + 8].try_into().unwrap()))
        })
        .collect()
}

/// The cell of each LAS row in a north-up grid (`None` outside it).
fn cells_of(rows: &[[f64; 7]], gt: &[f64; 6], w: usize, h: usize) -> Vec<Option<usize>> {
    rows.iter()
        .map(|r| {
            let col = ((r[0] - gt[0]) / gt[1]).floor();
            let row = ((r[1] - gt[3]) / gt[5]).floor();
            ((0.0..w as f64).contains(&col) && (0.0..h as f64).contains(&row))
                .then(|| row as usize * w + col as usize)
        })
        .collect()
}

/// `--points` writes every triangulated point as LAS 1.4 that laspy reads: in the DSM's CRS
/// (GDAL finds the same CRS in its WKT), inside the DSM's grid, each pair named; with one
/// pair and no Gaussian spreading each DSM cell is the mean of its points; with `--heights
/// egm96` the points move by the geoid as the DSM's cells do.
#[test]
fn point_cloud_holds_the_triangulated_points() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1"]);
    let dump = dir.path().join("points.f64");
    let run = |name: &str, extra: &[&str]| {
        let run_dir = dir.path().join(name);
        std::fs::create_dir(&run_dir).unwrap();
        let cloud = run_dir.join("cloud.las");
        let cloud_arg = cloud.display().to_string();
        let mut args = vec!["--points", cloud_arg.as_str()];
        args.extend(extra);
        let report = dsm_report(&run_dir, &scene, "32,32,192,192", "1", &args);
        let header = read_las_with_laspy(&cloud, &dump);
        let dsm = run_dir.join("dsm.tif");
        (report, header, las_rows(&dump), read_band(&dsm), dsm)
    };

    let (report, header, rows, (_, w, h, gt), dsm_path) = run("default", &[]);
    assert_eq!(header["version"], "1.4");
    assert_eq!(header["point_format"], 6);
    assert_eq!(header["count"].as_u64().unwrap(), rows.len() as u64);
    assert_eq!(
        report["point_cloud_points"].as_u64().unwrap(),
        rows.len() as u64
    );
    assert_eq!(header["return_numbers"], serde_json::json!([1]));
    assert_eq!(
        header["extra_dimensions"],
        serde_json::json!(["confidence", "intersection_error"])
    );
    let dsm_srs = gdal::Dataset::open(&dsm_path)
        .unwrap()
        .spatial_ref()
        .unwrap();
    let las_srs = gdal::spatial_ref::SpatialRef::from_wkt(header["wkt"].as_str().unwrap()).unwrap();
    assert!(las_srs == dsm_srs, "LAS CRS {:?}", las_srs.name());
    assert!(
        rows.len() > w * h,
        "{} points for {w}×{h} cells",
        rows.len()
    );
    let chosen = pairs_of(&report)
        .iter()
        .filter(|p| p["chosen"] == true)
        .count();
    assert!(chosen >= 2, "{chosen} pairs chosen");
    for (r, cell) in rows.iter().zip(cells_of(&rows, &gt, w, h)) {
        assert!(cell.is_some(), "point {r:?} outside the DSM's grid");
        assert!(
            (1.0..=chosen as f64).contains(&r[3]),
            "point source {}",
            r[3]
        );
        assert!((0.0..=1.0).contains(&r[5]), "confidence {}", r[5]);
        assert!((0.0..=1.0).contains(&r[6]), "intersection error {} m", r[6]);
    }
    for pair in 1..=chosen {
        assert!(
            rows.iter().any(|r| r[3] as usize == pair),
            "no point of pair {pair}"
        );
    }
    let intensities: std::collections::BTreeSet<u64> = rows.iter().map(|r| r[4] as u64).collect();
    assert!(
        intensities.len() > 100,
        "{} distinct intensities",
        intensities.len()
    );

    // One pair, each point in its own cell only, in tiles of 64 cells: a DSM cell is the
    // mean of its points, so no point of a tile's overlap is written twice (but where a
    // point within a millimetre of a cell edge is stored across it).
    let one_pair = ["--pairs", "1", "--radius", "0", "--tile-size", "64"];
    let (report, _, rows, (heights, w, h, gt), _) = run("one_pair", &one_pair);
    let tiles = report["plan"]["tiles"].as_array().unwrap().len();
    assert!(tiles >= 9, "{tiles} tiles");
    let cells = cells_of(&rows, &gt, w, h);
    let mut sums = vec![(0.0f64, 0usize); w * h];
    for (r, cell) in rows.iter().zip(&cells) {
        let s = &mut sums[cell.unwrap()];
        *s = (s.0 + r[2], s.1 + 1);
    }
    let (mut same, mut compared, mut finite) = (0, 0, 0);
    for (&(sum, n), &height) in sums.iter().zip(&heights) {
        finite += height.is_finite() as usize;
        if n > 0 || height.is_finite() {
            compared += 1;
            same += (n > 0 && (sum / n as f64 - height as f64).abs() < 0.002) as usize;
        }
    }
    assert!(finite > w * h / 2, "{finite} of {} cells", w * h);
    assert!(
        same as f64 > 0.995 * compared as f64,
        "{same} of {compared} cells are the mean of their points"
    );

    // Above the geoid: the same points, each moved as its DSM cell is.
    let (_, header, egm_rows, (egm_heights, ..), _) =
        run("egm96", &[&one_pair[..], &["--heights", "egm96"]].concat());
    assert!(header["wkt"].as_str().unwrap().contains("EGM96"));
    assert_eq!(egm_rows.len(), rows.len());
    let mut moved = 0;
    for ((ell, egm), cell) in rows.iter().zip(&egm_rows).zip(&cells) {
        assert_eq!((ell[0], ell[1]), (egm[0], egm[1]));
        let cell = cell.unwrap();
        let cell_shift = (heights[cell] - egm_heights[cell]) as f64;
        if cell_shift.is_finite() {
            let shift = ell[2] - egm[2];
            assert!(
                (shift - cell_shift).abs() < 0.005,
                "shift {shift} m vs the DSM cell's {cell_shift} m"
            );
            moved += 1;
        }
    }
    assert!(moved > rows.len() / 2, "{moved} points compared");
}

#[test]
fn point_cloud_destinations_are_checked_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dsm.tif");
    let out = out.to_str().unwrap();
    let missing = dir.path().join("missing.tif");
    let missing = missing.to_str().unwrap();
    for (points, message) in [
        ("cloud.laz", "LAZ (compressed LAS) is not written"),
        ("cloud.ply", "give a file name ending in .las"),
        ("no/such/folder/cloud.las", "point cloud folder"),
    ] {
        let points = dir.path().join(points);
        let args = [
            missing,
            missing,
            "--roi",
            "0,0,10,10",
            "--points",
            points.to_str().unwrap(),
            "-o",
            out,
        ];
        assert_fails_cleanly(dir.path(), &args, message);
    }
}

/// A copy of `view` whose RPC is `rows` and `cols` pixels off what the image shows, as a
/// real RPC's pointing error leaves it.
fn with_pointing_error(view: &Path, copy: &Path, cols: f64, rows: f64) {
    use gdal::Metadata;
    std::fs::copy(view, copy).unwrap();
    let mut dataset = gdal::Dataset::open_ex(
        copy,
        gdal::DatasetOptions {
            open_flags: gdal::GdalOpenFlags::GDAL_OF_UPDATE | gdal::GdalOpenFlags::GDAL_OF_RASTER,
            ..Default::default()
        },
    )
    .unwrap();
    for (key, delta) in [("SAMP_OFF", cols), ("LINE_OFF", rows)] {
        let value: f64 = dataset
            .metadata_item(key, "RPC")
            .expect("an RPC")
            .trim()
            .parse()
            .unwrap();
        dataset
            .set_metadata_item(key, &(value + delta).to_string(), "RPC")
            .unwrap();
    }
}

/// The share of the cells both hold where a DSM is within 1 m of the truth once its median
/// difference from the truth is removed, and that median (m), from `dsmtiles compare --diff`.
fn within_1m_after_bias(dsm: &Path, truth: &Path) -> (f64, f64) {
    let diff = dsm.with_extension("diff.tif");
    let run = Command::new(env!("CARGO_BIN_EXE_dsmtiles"))
        .args(["--log", "error", "compare"])
        .args([dsm, truth])
        .arg("--diff")
        .arg(&diff)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let (differences, _, _, _) = read_band(&diff);
    let mut differences: Vec<f32> = differences.into_iter().filter(|d| d.is_finite()).collect();
    differences.sort_by(f32::total_cmp);
    let bias = percentile(&differences, 0.5);
    let within = differences
        .iter()
        .filter(|d| (*d - bias).abs() < 1.0)
        .count();
    (within as f64 / differences.len() as f64, bias as f64)
}

/// One view's RPC a pixel and a half off, as real RPCs are: the pointing correction removes
/// the parallax across the epipolar lines, and the part along them offsets the heights of
/// both pairs with that view by metres. The pairs are aligned before fusion: the offsets the
/// report gives between pairs are those the error makes, and the fused DSM is as consistent
/// as the one from exact RPCs. (Its level is not: three views of one pass cannot tell an
/// along-track error growing with the view's position from a height offset, so the absolute
/// height stays as uncertain as the RPCs make it.) `--no-pair-alignment` shows the cost.
#[test]
fn pairs_are_aligned_in_height_before_fusion() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate(dir.path(), &["--size", "256", "--gsd", "1", "--same-pass"]);
    let biased = dir.path().join("biased");
    std::fs::create_dir(&biased).unwrap();
    for k in 0..2 {
        let name = format!("view_{k:02}.tif");
        std::fs::copy(scene.join(&name), biased.join(&name)).unwrap();
    }
    with_pointing_error(
        &scene.join("view_02.tif"),
        &biased.join("view_02.tif"),
        1.0,
        1.5,
    );
    let truth = scene.join("truth_dsm.tif");
    let run = |views: &Path, name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        std::fs::create_dir(&out).unwrap();
        let report = dsm_report(&out, views, "32,32,192,192", "1", extra);
        (report, within_1m_after_bias(&out.join("dsm.tif"), &truth))
    };
    let (_, exact) = run(&scene, "exact", &[]);
    let (report, aligned) = run(&biased, "aligned", &[]);
    let (unaligned_report, unaligned) = run(&biased, "unaligned", &["--no-pair-alignment"]);
    eprintln!("within 1 m once the bias is removed (bias m): exact {exact:?}, aligned {aligned:?}, unaligned {unaligned:?}");

    let offset_of = |reference: &str, target: &str| {
        report["tiles"][0]["pairs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["reference"] == reference && p["target"] == target)
            .unwrap()["alignment"]["height_offset_m"]
            .as_f64()
            .unwrap()
    };
    let exact_pair = offset_of("view_00.tif", "view_01.tif");
    // The error through each pair's geometry (rows are along the track here): the wide pair
    // view_00/view_02 sees it at half the height of the narrow view_01/view_02.
    let narrow = offset_of("view_01.tif", "view_02.tif") - exact_pair;
    let wide = offset_of("view_00.tif", "view_02.tif") - exact_pair;
    assert!(
        narrow > 4.0 && narrow < 5.5,
        "view_01/view_02 {narrow} m above view_00/view_01"
    );
    assert!(
        (wide - 0.5 * narrow).abs() < 0.4,
        "view_00/view_02 {wide} m, half of {narrow}"
    );
    for pair in unaligned_report["tiles"][0]["pairs"].as_array().unwrap() {
        assert!(pair["alignment"].is_null(), "{pair}");
    }
    assert!(aligned.0 > exact.0 - 0.02, "{aligned:?} against {exact:?}");
    assert!(
        unaligned.0 < aligned.0 - 0.05,
        "{unaligned:?} against {aligned:?}"
    );
}

/// A DSM off in height through a pointing error, compared with the truth by
/// `compare --coregister`: its points lie on the reference's rays at the wrong height, and
/// the fit on the slopes (walls, trees) finds a shift that hardly lowers their spread and
/// spreads the differences over all cells. Such a shift is reported as rejected and not
/// applied; the height offset is removed. (Same-pass seed 2 at 768 px is where it was seen:
/// −0.46 m east, +0.46 m north for a 0.3 % fall on the slopes and a 2 % rise over all.)
#[test]
fn coregistration_does_not_apply_a_shift_that_spreads_the_differences() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    let scene_arg = scene.display().to_string();
    common::succeed(&[
        "sim",
        "--out",
        &scene_arg,
        "--seed",
        "2",
        "--views",
        "3",
        "--size",
        "768",
        "--same-pass",
    ]);
    let biased = dir.path().join("view_01.tif");
    with_pointing_error(&scene.join("view_01.tif"), &biased, 1.0, 1.5);
    let (view_00, biased_arg, dsm_arg) = (
        scene.join("view_00.tif").display().to_string(),
        biased.display().to_string(),
        dir.path().join("dsm.tif").display().to_string(),
    );
    common::succeed(&[
        "dsm",
        &view_00,
        &biased_arg,
        "--roi",
        "64,64,640,640",
        "-o",
        &dsm_arg,
    ]);
    let truth = scene.join("truth_dsm.tif").display().to_string();
    let compare = common::dsmtiles(&["compare", &dsm_arg, &truth, "--coregister", "--report", "-"]);
    assert!(
        compare.status.success(),
        "{}",
        String::from_utf8_lossy(&compare.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&compare.stdout).unwrap();
    let c = &report["coregistration"];
    // The height offset the error makes along the epipolar lines is found and removed.
    let up_m = c["shift"]["up_m"].as_f64().unwrap();
    assert!(up_m > 1.0 && up_m < 3.0, "{c}");
    assert_eq!(c["horizontal_found"], false, "{c}");
    assert_eq!(
        (
            c["shift"]["east_m"].as_f64(),
            c["shift"]["north_m"].as_f64()
        ),
        (Some(0.0), Some(0.0))
    );
    let rejected = &c["rejected"];
    assert!(
        rejected["sloping_nmad_m"].as_f64().unwrap() < c["sloping_nmad_before_m"].as_f64().unwrap()
            && rejected["nmad_m"].as_f64().unwrap() > c["nmad_before_m"].as_f64().unwrap(),
        "{c}"
    );
    assert_eq!(c["nmad_after_m"], c["nmad_before_m"], "{c}");
}
