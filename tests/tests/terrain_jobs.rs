//! Jobs that write the terrain (`"product": "dtm"`) or the heights above it (`"ndsm"`) of
//! an area, from a running server, checked with GDAL against a synthetic city's exact
//! terrain.

use std::path::{Path, PathBuf};
use std::process::Command;

use dsmtiles_tests::gdal::{
    assert_labelled_as_heights_above_ground, gdal_xyz, gdalinfo_json, geotransform, run,
};
use dsmtiles_tests::{http, http_get, simulate_scene, ServerProcess};

/// `raster`'s values, and those of `other` resampled (nearest) onto its grid.
fn values_on_grid_of(raster: &Path, other: &Path, name: &str) -> (Vec<f64>, Vec<f64>) {
    let info = gdalinfo_json(raster);
    let gt = geotransform(&info);
    let size: Vec<u64> = info["size"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    let (x1, y0) = (
        gt[0] + gt[1] * size[0] as f64,
        gt[3] + gt[5] * size[1] as f64,
    );
    let warped = raster.with_file_name(format!("{name}_on_job_grid.tif"));
    let srs = info["coordinateSystem"]["wkt"]
        .as_str()
        .unwrap()
        .to_string();
    run(Command::new("gdalwarp")
        .args(["-q", "-overwrite", "-r", "near", "-t_srs", &srs, "-te"])
        .args([gt[0], y0, x1, gt[3]].map(|v| v.to_string()))
        .args(["-ts", &size[0].to_string(), &size[1].to_string()])
        .arg(other)
        .arg(&warped));
    let values = |p: &Path| gdal_xyz(p).into_iter().map(|(_, _, v)| v).collect();
    (values(raster), values(&warped))
}

fn within_1m(ours: &[f64], truth: &[f64], select: impl Fn(usize) -> bool) -> f64 {
    let compared: Vec<f64> = (0..ours.len())
        .filter(|&i| select(i) && ours[i].is_finite() && truth[i].is_finite())
        .map(|i| (ours[i] - truth[i]).abs())
        .collect();
    assert!(compared.len() > 100, "{} cells compared", compared.len());
    compared.iter().filter(|&&e| e < 1.0).count() as f64 / compared.len() as f64
}

struct Served {
    _dir: tempfile::TempDir,
    scene: PathBuf,
    server: ServerProcess,
    bbox: [f64; 4],
}

fn serve_truth() -> Served {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate_scene(
        dir.path(),
        &["--size", "256", "--gsd", "1", "--views", "3", "--seed", "5"],
    );
    let layer = format!("truth={}", scene.join("truth_dsm.tif").display());
    let server = ServerProcess::start(&["--layer", &layer, "--log", "warn"]);
    let b = server.layer_bounds("truth");
    let (dx, dy) = ((b[2] - b[0]) * 0.1, (b[3] - b[1]) * 0.1);
    Served {
        _dir: dir,
        scene,
        server,
        bbox: [b[0] + dx, b[1] + dy, b[2] - dx, b[3] - dy],
    }
}

impl Served {
    fn post(&self, body: serde_json::Value) -> dsmtiles_tests::HttpResponse {
        http(
            "POST",
            &self.server.url("/jobs"),
            &[("Content-Type", "application/json")],
            Some(body.to_string().as_bytes()),
        )
    }

    /// Runs a job to its end and saves its raster as `name`.tif beside the scene.
    fn job(&self, extra: serde_json::Value, name: &str) -> PathBuf {
        let mut body =
            serde_json::json!({"layer": "truth", "bbox": self.bbox, "resolution_m": 1.0});
        body.as_object_mut()
            .unwrap()
            .extend(extra.as_object().unwrap().clone());
        let r = self.post(body);
        assert_eq!(r.status, 202, "{}", r.text());
        let id = r.json()["id"].as_str().unwrap().to_string();
        let info = self.server.wait_for_job(&id, 120);
        assert_eq!(info["state"], "succeeded", "{info}");
        let raster = http_get(&self.server.url(info["dsm_url"].as_str().unwrap()));
        assert_eq!(raster.status, 200);
        let path = self.scene.with_file_name(format!("{name}.tif"));
        std::fs::write(&path, &raster.body).unwrap();
        path
    }
}

/// A DTM job with the settings for cities finds the exact terrain under the buildings, an
/// nDSM job their exact heights, the same above the ellipsoid or the geoid, labelled as
/// heights above the ground.
#[test]
fn terrain_and_object_heights_of_an_area() {
    let s = serve_truth();
    let city = serde_json::json!({"window_m": 40, "slope": 0.05});
    let dtm = s.job(
        serde_json::json!({"product": "dtm", "ground_filter": city}),
        "dtm",
    );
    let (ours, truth) = values_on_grid_of(&dtm, &s.scene.join("truth_dtm.tif"), "truth_dtm");
    let (_, class) = values_on_grid_of(&dtm, &s.scene.join("truth_class.tif"), "class");
    let building = |i: usize| class[i] == 6.0;
    let ground = |i: usize| class[i] == 2.0;
    let (b, g) = (
        within_1m(&ours, &truth, building),
        within_1m(&ours, &truth, ground),
    );
    assert!(
        b > 0.9 && g > 0.9,
        "DTM within 1 m: buildings {b}, ground {g}"
    );

    let default = s.job(serde_json::json!({"product": "dtm"}), "dtm_default");
    let (ours_default, _) = values_on_grid_of(&default, &s.scene.join("truth_dtm.tif"), "t2");
    let b_default = within_1m(&ours_default, &truth, building);
    assert!(
        b_default < b,
        "default filter {b_default} vs city settings {b}"
    );

    let heights = |h: &str| {
        let extra = serde_json::json!({"product": "ndsm", "ground_filter": city, "heights": h});
        s.job(extra, &format!("ndsm_{h}"))
    };
    let (ndsm, ndsm_egm96) = (heights("ellipsoid"), heights("egm96"));
    assert_labelled_as_heights_above_ground(&gdalinfo_json(&ndsm_egm96));
    let (a, b_egm) = values_on_grid_of(&ndsm, &ndsm_egm96, "ndsm_again");
    assert!(a
        .iter()
        .zip(&b_egm)
        .all(|(x, y)| x == y || (x.is_nan() && y.is_nan())));
    // On the job's grid the nDSM is the DSM job's heights less the DTM job's.
    let dsm_job = s.job(serde_json::json!({}), "dsm");
    let (dsm, _) = values_on_grid_of(&dsm_job, &dtm, "unused");
    for ((n, d), t) in a.iter().zip(&dsm).zip(&ours) {
        assert!(
            (n - (d - t)).abs() < 1e-3 || (n.is_nan() && d.is_nan()),
            "nDSM {n}, DSM {d}, DTM {t}"
        );
    }
    // Against the exact heights: the cells at roof edges differ, where the tiles' Web
    // Mercator cells and the scene's UTM cells take different sides of the edge.
    let (_, exact_dsm) = values_on_grid_of(&ndsm, &s.scene.join("truth_dsm.tif"), "truth_dsm");
    let true_heights: Vec<f64> = exact_dsm.iter().zip(&truth).map(|(d, t)| d - t).collect();
    let h = within_1m(&a, &true_heights, building);
    assert!(h > 0.8, "building heights within 1 m: {h}");
}

#[test]
fn bad_ground_filters_are_refused_by_name() {
    let s = serve_truth();
    for (filter, resolution, message) in [
        (
            serde_json::json!({"slope": -1}),
            1.0,
            "ground_filter.slope -1",
        ),
        (serde_json::json!({"window_m": 100}), 0.1, "at most 400"),
        (serde_json::json!({"radius": 3}), 1.0, "unknown field"),
    ] {
        let r = s.post(serde_json::json!({"layer": "truth", "bbox": s.bbox,
            "resolution_m": resolution, "product": "dtm", "ground_filter": filter}));
        assert_eq!(r.status, 422, "{filter}: {}", r.text());
        assert!(r.text().contains(message), "{filter}: {}", r.text());
    }
}
