//! `dsmtiles compare` as a user runs it: the real binary on a synthetic scene's exact DSM
//! and on rasters GDAL made from it, its figures checked against an independent
//! computation from the rasters as GDAL reads them.

use std::path::Path;
use std::process::Command;

mod common;
use common::{dsmtiles, pleiades_data, read, small_city, Raster};

/// A GeoTIFF of `values` on `like`'s grid moved by (`east`, `north`) in its CRS units.
fn write_like(like: &Raster, values: &[f32], east: f64, north: f64, path: &Path) {
    let driver = gdal::DriverManager::get_driver_by_name("GTiff").unwrap();
    let (w, h) = like.size;
    let mut ds = driver
        .create_with_band_type::<f32, _>(path, w, h, 1)
        .unwrap();
    let mut gt = like.geotransform;
    gt[0] += east;
    gt[3] += north;
    ds.set_geo_transform(&gt).unwrap();
    ds.set_spatial_ref(&gdal::spatial_ref::SpatialRef::from_wkt(&like.srs_wkt).unwrap())
        .unwrap();
    let mut band = ds.rasterband(1).unwrap();
    band.set_no_data_value(Some(f64::NAN)).unwrap();
    let mut buffer = gdal::raster::Buffer::new((w, h), values.to_vec());
    band.write((0, 0), (w, h), &mut buffer).unwrap();
}

/// `dsmtiles compare ARGS… --report -`: the JSON report.
fn report(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["compare"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--report", "-"]);
    let out = dsmtiles(&all);
    assert!(
        out.status.success(),
        "{all:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("a JSON report on stdout")
}

fn number(v: &serde_json::Value, pointer: &str) -> f64 {
    v.pointer(pointer)
        .and_then(|n| n.as_f64())
        .unwrap_or_else(|| panic!("{pointer} in {v:#}"))
}

/// The `p`-th percentile of sorted values, linear between ranks (numpy's default).
fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = p / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (rank.floor() as usize, rank.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (rank - lo as f64)
}

fn str_arg(p: &Path) -> String {
    p.display().to_string()
}

/// A noisy copy of the exact DSM with holes, on the same grid: every figure of the report
/// (overall and per class) and every cell of the difference raster equal what the test
/// computes itself from the rasters.
#[test]
fn figures_equal_an_independent_computation() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let truth_path = scene.join("truth_dsm.tif");
    let truth = read(&truth_path);
    let classes = read(&scene.join("truth_class.tif")).values;
    // Errors of −1.5 … +1.5 m in a pattern, and a hole every 17th cell.
    let noisy: Vec<f32> = truth
        .values
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let e = ((i * 7919) % 1000) as f32 / 1000.0 * 3.0 - 1.5;
            if i % 17 == 0 {
                f32::NAN
            } else {
                t + e
            }
        })
        .collect();
    let noisy_path = dir.path().join("noisy.tif");
    write_like(&truth, &noisy, 0.0, 0.0, &noisy_path);
    let diff_path = dir.path().join("diff.tif");
    let r = report(&[
        &str_arg(&noisy_path),
        &str_arg(&truth_path),
        "--classes",
        &str_arg(&scene.join("truth_class.tif")),
        "--within",
        "0.5,1",
        "--diff",
        &str_arg(&diff_path),
    ]);

    let expect = |select: &dyn Fn(usize) -> bool, at: &str| {
        let mut d: Vec<f64> = (0..noisy.len())
            .filter(|&i| select(i) && noisy[i].is_finite() && truth.values[i].is_finite())
            .map(|i| noisy[i] as f64 - truth.values[i] as f64)
            .collect();
        let reference_cells = (0..noisy.len())
            .filter(|&i| select(i) && truth.values[i].is_finite())
            .count();
        assert!(d.len() > 1000, "{at}: {} cells", d.len());
        let mut abs: Vec<f64> = d.iter().map(|v| v.abs()).collect();
        abs.sort_by(f64::total_cmp);
        d.sort_by(f64::total_cmp);
        let median = percentile(&d, 50.0);
        let mut dev: Vec<f64> = d.iter().map(|v| (v - median).abs()).collect();
        dev.sort_by(f64::total_cmp);
        let within_1 = abs.iter().filter(|&&a| a < 1.0).count();
        let close = |name: &str, ours: f64, theirs: f64| {
            assert!(
                (ours - theirs).abs() < 1e-4,
                "{at} {name}: report {ours}, computed {theirs}"
            );
        };
        close(
            "common cells",
            number(&r, &format!("{at}/common_cells")),
            d.len() as f64,
        );
        close(
            "reference cells",
            number(&r, &format!("{at}/reference_cells")),
            reference_cells as f64,
        );
        close(
            "median",
            number(&r, &format!("{at}/difference/median_m")),
            median,
        );
        close(
            "mean",
            number(&r, &format!("{at}/difference/mean_m")),
            d.iter().sum::<f64>() / d.len() as f64,
        );
        close(
            "NMAD",
            number(&r, &format!("{at}/difference/nmad_m")),
            1.4826 * percentile(&dev, 50.0),
        );
        close(
            "|Δh| p90",
            number(&r, &format!("{at}/difference/abs_p90_m")),
            percentile(&abs, 90.0),
        );
        close(
            "share within 1 m of common",
            number(&r, &format!("{at}/tolerances/1/share_of_common")),
            within_1 as f64 / d.len() as f64,
        );
        close(
            "share within 1 m of reference",
            number(&r, &format!("{at}/tolerances/1/share_of_reference")),
            within_1 as f64 / reference_cells as f64,
        );
    };
    expect(&|_| true, "/all");
    let listed = r["classes"].as_array().unwrap();
    for (k, class) in listed.iter().enumerate() {
        let code = class["code"].as_u64().unwrap() as f32;
        expect(&|i| classes[i] == code, &format!("/classes/{k}"));
    }
    let names: Vec<&str> = listed.iter().filter_map(|c| c["name"].as_str()).collect();
    for name in ["ground", "high vegetation", "building"] {
        assert!(names.contains(&name), "{names:?}");
    }

    let diff = read(&diff_path);
    assert_eq!(
        (diff.size, diff.geotransform, &diff.srs_wkt),
        (truth.size, truth.geotransform, &truth.srs_wkt)
    );
    assert_eq!(diff.unit, "m");
    assert!(
        diff.description.contains("difference"),
        "{}",
        diff.description
    );
    for (i, &v) in diff.values.iter().enumerate() {
        let expected = noisy[i] - truth.values[i];
        assert!(
            (v.is_nan() && expected.is_nan()) || (v - expected).abs() < 1e-4,
            "cell {i}: {v} vs {expected}"
        );
    }
}

/// The exact DSM moved 1.3 m east, 0.7 m south and 0.5 m up: the co-registration finds
/// that shift and, removed, the two agree; without it the figures show the shift.
#[test]
fn coregistration_finds_a_known_shift() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let truth_path = scene.join("truth_dsm.tif");
    let truth = read(&truth_path);
    let raised: Vec<f32> = truth.values.iter().map(|v| v + 0.5).collect();
    let moved = dir.path().join("moved.tif");
    write_like(&truth, &raised, 1.3, -0.7, &moved);
    let (moved_arg, truth_arg) = (str_arg(&moved), str_arg(&truth_path));

    let plain = report(&[&moved_arg, &truth_arg]);
    assert!(plain["coregistration"].is_null());
    assert!(
        number(&plain, "/all/difference/abs_p90_m") > 1.0,
        "{plain:#}"
    );

    let aligned = report(&[&moved_arg, &truth_arg, "--coregister"]);
    let c = &aligned["coregistration"];
    assert_eq!(c["horizontal_found"], true, "{c:#}");
    for (key, expected) in [("east_m", 1.3), ("north_m", -0.7), ("up_m", 0.5)] {
        let found = number(c, &format!("/shift/{key}"));
        assert!((found - expected).abs() < 0.02, "{key}: {found}");
    }
    assert!(
        number(&aligned, "/all/difference/abs_p90_m") < 0.1,
        "{aligned:#}"
    );
    assert!(number(&aligned, "/all/tolerances/0/share_of_common") > 0.99);

    // Flat ground carries no horizontal information: named, not guessed.
    let flat = dir.path().join("flat.tif");
    let level: Vec<f32> = truth.values.iter().map(|_| 100.0).collect();
    write_like(&truth, &level, 0.0, 0.0, &flat);
    let out = dsmtiles(&["compare", &str_arg(&flat), &str_arg(&flat), "--coregister"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("too little sloping ground"), "{stderr}");
}

/// GDAL's own conversion to EPSG:5773 heights and its reprojection to degrees: compare
/// undoes both (to within a millimetre and a few centimetres) and says so.
#[test]
fn geoid_heights_and_other_crs_are_brought_to_the_reference() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let truth_path = scene.join("truth_dsm.tif");
    let truth_arg = str_arg(&truth_path);
    let gdalwarp = |args: &[&str], out: &Path| {
        let status = Command::new("gdalwarp")
            .args(["-q", "-overwrite"])
            .args(args)
            .arg(&truth_path)
            .arg(out)
            .status()
            .expect("running gdalwarp");
        assert!(status.success(), "gdalwarp {args:?}");
    };

    let geoid = dir.path().join("egm96.tif");
    gdalwarp(
        &["-s_srs", "EPSG:32740", "-t_srs", "EPSG:32740+5773"],
        &geoid,
    );
    let converted = report(&[&str_arg(&geoid), &truth_arg]);
    assert_eq!(converted["heights"]["dsm"], "EGM96 geoid", "{converted:#}");
    assert_eq!(converted["heights"]["converted"], true);
    assert!(number(&converted, "/all/difference/abs_p99_m") < 0.001);
    // Read as ellipsoidal, the geoid's undulation N is left in: what GDAL took off.
    let misread = report(&[&str_arg(&geoid), &truth_arg, "--dsm-heights", "ellipsoid"]);
    let (egm, truth) = (read(&geoid), read(&truth_path));
    let mut taken_off: Vec<f64> = egm
        .values
        .iter()
        .zip(&truth.values)
        .filter(|(e, t)| e.is_finite() && t.is_finite())
        .map(|(e, t)| (*e - *t) as f64)
        .collect();
    taken_off.sort_by(f64::total_cmp);
    let n = percentile(&taken_off, 50.0);
    assert!(n.abs() > 0.1, "undulation {n} m");
    let misread_median = number(&misread, "/all/difference/median_m");
    assert!((misread_median - n).abs() < 1e-3, "{misread_median} vs {n}");

    let degrees = dir.path().join("wgs84.tif");
    gdalwarp(&["-t_srs", "EPSG:4326", "-r", "bilinear"], &degrees);
    let reprojected = report(&[&str_arg(&degrees), &truth_arg]);
    let covered =
        number(&reprojected, "/all/common_cells") / number(&reprojected, "/all/reference_cells");
    assert!(covered > 0.99, "{reprojected:#}");
    assert!(number(&reprojected, "/all/difference/abs_median_m") < 0.05);
}

/// Bad input is named, exits non-zero, and leaves no difference raster behind.
#[test]
fn bad_input_is_named_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let truth_path = scene.join("truth_dsm.tif");
    let truth = read(&truth_path);
    let t = str_arg(&truth_path);
    let far = dir.path().join("far.tif");
    write_like(&truth, &truth.values, 50_000.0, 0.0, &far);
    let corrupt = dir.path().join("corrupt.tif");
    std::fs::write(&corrupt, b"not a tiff").unwrap();
    let diff = dir.path().join("diff.tif");
    let d = str_arg(&diff);
    let missing = str_arg(&dir.path().join("missing.tif"));
    let (far, corrupt) = (str_arg(&far), str_arg(&corrupt));
    let cases: [(&[&str], &str); 7] = [
        (&[&missing, &t], "cannot read DSM"),
        (&[&corrupt, &t], "cannot read DSM"),
        (&[&t, &corrupt], "cannot read reference"),
        (&[&far, &t], "do not overlap"),
        (&[&t, &t, "--within", "0"], "--within: 0 is not a tolerance"),
        (&[&t, &t, "--classes", &t], "not a class code"),
        (&[&t, &t, "--diff", &t], "--diff names an input"),
    ];
    for (args, expected) in cases {
        let mut all = vec!["compare"];
        all.extend_from_slice(args);
        if !args.contains(&"--diff") {
            all.extend_from_slice(&["--diff", &d]);
        }
        let out = dsmtiles(&all);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{all:?} succeeded");
        assert!(stderr.contains(expected), "{all:?}: {stderr}");
        assert!(!diff.exists(), "{all:?} left {}", diff.display());
    }
}

/// Real relief: s2p's Pléiades DSM moved by a known shift against itself.
#[test]
fn pleiades_relief_gives_the_shift_exactly() {
    let Some(data) = pleiades_data() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let s2p_path = data.join("pair/s2p_dsm.tif");
    let s2p = read(&s2p_path);
    let moved = dir.path().join("moved.tif");
    let lowered: Vec<f32> = s2p.values.iter().map(|v| v - 0.3).collect();
    write_like(&s2p, &lowered, -0.8, 0.6, &moved);
    let r = report(&[&str_arg(&moved), &str_arg(&s2p_path), "--coregister"]);
    let c = &r["coregistration"];
    for (key, expected) in [("east_m", -0.8), ("north_m", 0.6), ("up_m", -0.3)] {
        let found = number(c, &format!("/shift/{key}"));
        assert!((found - expected).abs() < 0.01, "{key}: {found} in {c:#}");
    }
}

/// A DSM over part of the reference, and a reference over part of the DSM: the overlap is
/// compared (only it is read), cell for cell.
#[test]
fn the_overlap_of_a_larger_raster_is_compared() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let truth_path = scene.join("truth_dsm.tif");
    let truth = read(&truth_path);
    let part = dir.path().join("part.tif");
    let status = Command::new("gdal_translate")
        .args(["-q", "-srcwin", "50", "60", "100", "80"])
        .arg(&truth_path)
        .arg(&part)
        .status()
        .expect("running gdal_translate");
    assert!(status.success());
    let width = truth.size.0;
    let in_part = (0..truth.values.len())
        .filter(|&i| (50..150).contains(&(i % width)) && (60..140).contains(&(i / width)))
        .filter(|&i| truth.values[i].is_finite())
        .count();
    assert!(in_part > 7000, "{in_part}");
    let (part_arg, truth_arg) = (str_arg(&part), str_arg(&truth_path));
    for (dsm, reference) in [(&part_arg, &truth_arg), (&truth_arg, &part_arg)] {
        let r = report(&[dsm, reference]);
        assert_eq!(
            number(&r, "/all/reference_cells") as usize,
            in_part,
            "{r:#}"
        );
        assert_eq!(number(&r, "/all/common_cells") as usize, in_part);
        assert_eq!(number(&r, "/all/difference/abs_p99_m"), 0.0);
    }
}

/// `--aoi`: only the cells whose centre is inside the polygons (here a rectangle in UTM,
/// written as GeoJSON with its CRS) are compared; an AOI elsewhere is named.
#[test]
fn an_aoi_limits_the_comparison_to_its_cells() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let truth_path = scene.join("truth_dsm.tif");
    let truth = read(&truth_path);
    let gt = truth.geotransform;
    let rectangle = |c0: f64, r0: f64, c1: f64, r1: f64, path: &Path| {
        let (x0, x1) = (gt[0] + c0 * gt[1], gt[0] + c1 * gt[1]);
        let (y0, y1) = (gt[3] + r0 * gt[5], gt[3] + r1 * gt[5]);
        let geojson = serde_json::json!({
            "type": "FeatureCollection",
            "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32740"}},
            "features": [{"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",
                "coordinates": [[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]]}}]
        });
        std::fs::write(path, geojson.to_string()).unwrap();
    };
    let aoi = dir.path().join("aoi.geojson");
    rectangle(40.0, 30.0, 140.0, 90.0, &aoi);
    let width = truth.size.0;
    let expected = (0..truth.values.len())
        .filter(|&i| (40..140).contains(&(i % width)) && (30..90).contains(&(i / width)))
        .filter(|&i| truth.values[i].is_finite())
        .count();
    let t = str_arg(&truth_path);
    let r = report(&[&t, &t, "--aoi", &str_arg(&aoi)]);
    assert_eq!(
        number(&r, "/all/reference_cells") as usize,
        expected,
        "{r:#}"
    );

    let far = dir.path().join("far.geojson");
    rectangle(5000.0, 5000.0, 5100.0, 5100.0, &far);
    let out = dsmtiles(&["compare", &t, &t, "--aoi", &str_arg(&far)]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("covers none of the cells"), "{stderr}");
}
