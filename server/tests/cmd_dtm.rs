//! `dsmtiles dtm` as a user runs it: the real binary on a synthetic scene's exact DSM,
//! checked against the scene's exact terrain with GDAL.

use std::process::Command;

mod common;
use common::{dsmtiles, read, small_city, succeed};

/// Median |error| and share within 1 m of `ours` against `truth` on the cells `select`s.
fn errors(ours: &[f32], truth: &[f32], select: impl Fn(usize) -> bool) -> (f32, f64) {
    let mut e: Vec<f32> = (0..truth.len())
        .filter(|&i| select(i) && ours[i].is_finite() && truth[i].is_finite())
        .map(|i| (ours[i] - truth[i]).abs())
        .collect();
    assert!(e.len() > 100, "{} cells compared", e.len());
    e.sort_by(f32::total_cmp);
    let within = e.iter().filter(|&&v| v < 1.0).count() as f64 / e.len() as f64;
    (e[e.len() / 2], within)
}

/// On the scene's exact DSM, the DTM finds the exact terrain under the buildings and trees
/// (with the settings for cities), and the nDSM their heights; both rasters are on the
/// DSM's grid, in its CRS, labelled for GIS software.
#[test]
fn terrain_and_heights_of_a_synthetic_city() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let (dtm, ndsm) = (dir.path().join("dtm.tif"), dir.path().join("ndsm.tif"));
    let dsm_arg = scene.join("truth_dsm.tif").display().to_string();
    let (dtm_arg, ndsm_arg) = (dtm.display().to_string(), ndsm.display().to_string());
    succeed(&[
        "dtm",
        &dsm_arg,
        "--window-m",
        "40",
        "--slope",
        "0.05",
        "--ndsm",
        &ndsm_arg,
        "-o",
        &dtm_arg,
    ]);
    let dsm = read(&scene.join("truth_dsm.tif"));
    let truth = read(&scene.join("truth_dtm.tif"));
    let class = read(&scene.join("truth_class.tif")).values;
    let (ours, heights) = (read(&dtm), read(&ndsm));
    for r in [&ours, &heights] {
        assert_eq!(
            (r.size, r.geotransform, &r.srs_wkt),
            (dsm.size, dsm.geotransform, &dsm.srs_wkt)
        );
        assert_eq!(r.unit, "m");
    }
    assert!(ours.description.contains("DTM"), "{}", ours.description);
    assert!(heights.description.contains("above the ground"));

    let building = |i: usize| class[i] == 6.0;
    assert!((0..class.len()).filter(|&i| building(i)).count() > 1000);
    for (name, select) in [
        (
            "ground",
            Box::new(|i: usize| class[i] == 2.0) as Box<dyn Fn(usize) -> bool>,
        ),
        ("building", Box::new(building)),
        ("tree", Box::new(|i: usize| class[i] == 5.0)),
    ] {
        let (median, within) = errors(&ours.values, &truth.values, select);
        assert!(
            median < 0.1 && within > 0.95,
            "DTM under {name}: median {median} m, {within} within 1 m"
        );
    }
    let true_heights: Vec<f32> = dsm
        .values
        .iter()
        .zip(&truth.values)
        .map(|(s, t)| s - t)
        .collect();
    let (median, within) = errors(&heights.values, &true_heights, building);
    assert!(
        median < 0.1 && within > 0.95,
        "building heights: median {median} m, {within} within 1 m"
    );

    // In degrees (cells square in degrees, 6 % narrower than tall here) the same terrain.
    let geographic = dir.path().join("dsm_4326.tif");
    let warp = Command::new("gdalwarp")
        .args([
            "-q",
            "-t_srs",
            "EPSG:4326",
            "-r",
            "near",
            "-dstnodata",
            "nan",
        ])
        .arg(scene.join("truth_dsm.tif"))
        .arg(&geographic)
        .output()
        .unwrap();
    assert!(
        warp.status.success(),
        "{}",
        String::from_utf8_lossy(&warp.stderr)
    );
    let geo_dtm = dir.path().join("dtm_4326.tif");
    succeed(&[
        "dtm",
        geographic.to_str().unwrap(),
        "--window-m",
        "40",
        "--slope",
        "0.05",
        "-o",
        geo_dtm.to_str().unwrap(),
    ]);
    let (geo_in, geo_out) = (read(&geographic), read(&geo_dtm));
    assert_eq!(geo_out.srs_wkt, geo_in.srs_wkt);
    let lowered = geo_in
        .values
        .iter()
        .zip(&geo_out.values)
        .filter(|(z, g)| z.is_finite() && **z - **g > 3.0)
        .count();
    let lowered_utm = dsm
        .values
        .iter()
        .zip(&ours.values)
        .filter(|(z, g)| z.is_finite() && **z - **g > 3.0)
        .count();
    let ratio = lowered as f64 / lowered_utm as f64;
    // The geographic grid has about as many cells (its cells are about as large).
    assert!(
        (0.8..1.25).contains(&ratio),
        "{lowered} cells lifted off in degrees, {lowered_utm} in UTM"
    );

    // PDAL's default window (18 m) leaves the widest buildings standing: the setting
    // matters, and the test can tell.
    succeed(&["dtm", &dsm_arg, "-o", &dtm_arg]);
    let (_, within) = errors(&read(&dtm).values, &truth.values, building);
    assert!(
        within < 0.9,
        "default window: {within} of the building cells right"
    );
}

#[test]
fn bad_input_is_named_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_city(dir.path());
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let out = out_dir.join("dtm.tif").display().to_string();
    let dsm = scene.join("truth_dsm.tif").display().to_string();
    let view = scene.join("view_00.tif").display().to_string();
    let missing = dir.path().join("missing.tif").display().to_string();
    let elsewhere = dir.path().join("no/such/dtm.tif").display().to_string();
    for (args, message) in [
        (
            vec![missing.as_str(), "-o", &out],
            "missing.tif': no such file",
        ),
        (vec![view.as_str(), "-o", &out], "no georeferencing"),
        (
            vec![dsm.as_str(), "--window-m", "0", "-o", &out],
            "--window-m 0: must be a positive number",
        ),
        (
            vec![dsm.as_str(), "--slope", "-1", "-o", &out],
            "--slope -1: must be a positive rise over run",
        ),
        (vec![dsm.as_str(), "-o", &elsewhere], "output folder"),
    ] {
        let mut full = vec!["dtm"];
        full.extend(&args);
        let run = dsmtiles(&full);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{args:?} succeeded");
        assert!(
            stderr.contains(message),
            "{args:?}: expected '{message}' in {stderr}"
        );
        let left: Vec<_> = std::fs::read_dir(&out_dir).unwrap().collect();
        assert!(left.is_empty(), "{args:?} left {left:?}");
    }
}
