//! Orthophotos from a running server, on a layer computed from images: a job's
//! (`"product": "ortho"`) is what `dsmtiles ortho` makes of the layer's views on the job's
//! own DSM, and a `.ortho.png` tile is what it makes of them on the DSM tiles around it; a
//! layer read from a DSM raster refuses both.

use std::path::{Path, PathBuf};

use std::process::Command;

use dsmtiles_tests::gdal::{gdal_xyz, gdalinfo_json, geotransform, run, tile_of};
use dsmtiles_tests::{dsmtiles, http, http_get, png_rgba, simulate_scene, stderr, ServerProcess};

struct Served {
    dir: tempfile::TempDir,
    scene: PathBuf,
    server: ServerProcess,
    centre: (f64, f64),
}

fn serve() -> Served {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate_scene(
        dir.path(),
        &[
            "--size",
            "384",
            "--views",
            "3",
            "--seed",
            "2",
            "--same-pass",
        ],
    );
    let images = format!("city={}", scene.join("view_*.tif").display());
    let truth = format!("truth={}", scene.join("truth_dsm.tif").display());
    let server = ServerProcess::start(&["--layer", &images, "--layer", &truth, "--log", "warn"]);
    let b = server.layer_bounds("city");
    Served {
        dir,
        scene,
        server,
        centre: (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])),
    }
}

impl Served {
    fn post(&self, layer: &str, product: &str) -> dsmtiles_tests::HttpResponse {
        let (lon, lat) = self.centre;
        let half_deg = 0.0004;
        let body = serde_json::json!({
            "layer": layer,
            "bbox": [lon - half_deg, lat - half_deg, lon + half_deg, lat + half_deg],
            "resolution_m": 0.5,
            "product": product,
        });
        http(
            "POST",
            &self.server.url("/jobs"),
            &[("Content-Type", "application/json")],
            Some(body.to_string().as_bytes()),
        )
    }

    /// Runs a job on the images layer to its end; the raster, saved as `product`.tif.
    fn job(&self, product: &str) -> PathBuf {
        let r = self.post("city", product);
        assert_eq!(r.status, 202, "{}", r.text());
        let id = r.json()["id"].as_str().unwrap().to_string();
        let info = self.server.wait_for_job(&id, 300);
        assert_eq!(info["state"], "succeeded", "{info}");
        assert_eq!(info["product"], product);
        let raster = http_get(&self.server.url(info["dsm_url"].as_str().unwrap()));
        assert_eq!(raster.status, 200);
        let path = self.dir.path().join(format!("{product}.tif"));
        std::fs::write(&path, &raster.body).unwrap();
        path
    }
}

fn values(raster: &Path) -> Vec<f64> {
    gdal_xyz(raster).into_iter().map(|(_, _, v)| v).collect()
}

#[test]
fn an_orthophoto_job_is_dsmtiles_ortho_of_the_views_on_the_jobs_dsm() {
    let s = serve();
    let dsm = s.job("dsm");
    let ortho = s.job("ortho");
    let cli = s.dir.path().join("cli.tif");
    let views: Vec<String> = (0..3)
        .map(|k| s.scene.join(format!("view_0{k}.tif")).display().to_string())
        .collect();
    let mut args = vec!["--log", "warn", "ortho"];
    args.extend(views.iter().map(String::as_str));
    args.extend(["--dsm", dsm.to_str().unwrap(), "-o", cli.to_str().unwrap()]);
    let run = dsmtiles(&args);
    assert!(run.status.success(), "dsmtiles ortho: {}", stderr(&run));

    let (job_info, cli_info) = (gdalinfo_json(&ortho), gdalinfo_json(&cli));
    assert_eq!(job_info["size"], gdalinfo_json(&dsm)["size"]);
    assert_eq!(geotransform(&job_info), geotransform(&cli_info));
    assert_eq!(job_info["metadata"]["IMAGE_STRUCTURE"]["LAYOUT"], "COG");
    assert_eq!(
        job_info["metadata"][""]["DSMTILES_IMAGES"],
        "view_00.tif,view_01.tif,view_02.tif"
    );
    let (job, cli) = (values(&ortho), values(&cli));
    let heights = values(&dsm);
    let valid = job.iter().filter(|v| v.is_finite()).count();
    assert!(valid * 2 > job.len(), "{valid} of {} cells", job.len());
    for i in 0..job.len() {
        assert_eq!(job[i].is_finite(), cli[i].is_finite(), "cell {i}");
        assert!(
            heights[i].is_finite() || job[i].is_nan(),
            "cell {i} without a height"
        );
        if job[i].is_finite() {
            assert!(
                (job[i] - cli[i]).abs() < 1e-3,
                "cell {i}: {} vs {}",
                job[i],
                cli[i]
            );
        }
    }
}

#[test]
fn a_layer_without_images_refuses_orthophoto_jobs() {
    let s = serve();
    let r = s.post("truth", "ortho");
    assert_eq!(r.status, 422, "{}", r.text());
    assert!(r.text().contains("images"), "{}", r.text());
    let r = s.post("city", "orthophoto");
    assert_eq!(r.status, 422, "{}", r.text());
}

/// The tile's orthophoto is `dsmtiles ortho` of the views on the 3 × 3 DSM tiles around it
/// (its centre tile), stretched over the layer's `image_display_range`.
#[test]
fn an_orthophoto_tile_is_dsmtiles_ortho_on_the_dsm_tiles_around_it() {
    let s = serve();
    let z = s.server.layer_maxzoom("city") - 1;
    let (x, y) = tile_of(s.centre.0, s.centre.1, z);
    let mut around = Vec::new();
    for dy in -1i64..=1 {
        for dx in -1i64..=1 {
            let (tx, ty) = (x as i64 + dx, y as i64 + dy);
            let r = http_get(
                &s.server
                    .url(&format!("/layers/city/tiles/{z}/{tx}/{ty}.tif?empty=tile")),
            );
            assert_eq!(r.status, 200, "{z}/{tx}/{ty}: {}", r.text());
            let path = s.dir.path().join(format!("{tx}_{ty}.tif"));
            std::fs::write(&path, &r.body).unwrap();
            around.push(path);
        }
    }
    let vrt = s.dir.path().join("around.vrt");
    run(Command::new("gdalbuildvrt")
        .arg("-q")
        .arg(&vrt)
        .args(&around));
    let cli = s.dir.path().join("around_ortho.tif");
    let views: Vec<String> = (0..3)
        .map(|k| s.scene.join(format!("view_0{k}.tif")).display().to_string())
        .collect();
    let mut args = vec!["--log", "warn", "ortho"];
    args.extend(views.iter().map(String::as_str));
    args.extend(["--dsm", vrt.to_str().unwrap(), "-o", cli.to_str().unwrap()]);
    let out = dsmtiles(&args);
    assert!(out.status.success(), "dsmtiles ortho: {}", stderr(&out));
    let cli = values(&cli);
    assert_eq!(cli.len(), 768 * 768);

    let r = http_get(
        &s.server
            .url(&format!("/layers/city/tiles/{z}/{x}/{y}.ortho.png")),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("image/png"));
    let tile = png_rgba(&r.body);
    assert_eq!(tile.len(), 256 * 256);
    let layer = http_get(&s.server.url("/layers")).json()[0].clone();
    let range = &layer["image_display_range"];
    let (low, high) = (range[0].as_f64().unwrap(), range[1].as_f64().unwrap());
    assert!(high > low, "{range}");
    let (mut compared, mut off) = (0, 0);
    for row in 0..256 {
        for col in 0..256 {
            let [grey, _, _, alpha] = tile[row * 256 + col];
            let value = cli[(row + 256) * 768 + col + 256];
            assert_eq!(
                alpha == 255,
                value.is_finite(),
                "pixel {col},{row}: {value}"
            );
            if value.is_finite() {
                let level = 1.0 + 254.0 * ((value - low) / (high - low)).clamp(0.0, 1.0);
                compared += 1;
                if (level - grey as f64).abs() > 1.0 {
                    off += 1;
                }
            }
        }
    }
    assert!(compared > 30_000, "{compared} pixels with a value");
    assert_eq!(off, 0, "{off} of {compared} pixels more than a level off");

    let tilejson = http_get(&s.server.url("/layers/city/tilejson.json?format=ortho")).json();
    assert!(tilejson["tiles"][0]
        .as_str()
        .unwrap()
        .ends_with("{z}/{x}/{y}.ortho.png"));
    let refused = http_get(
        &s.server
            .url(&format!("/layers/truth/tiles/{z}/{x}/{y}.ortho.png")),
    );
    assert_eq!(refused.status, 404);
    assert!(refused.text().contains("images"), "{}", refused.text());
}

/// WMTS clients find the orthophoto as the style `ortho` of a layer of images: GDAL's WMTS
/// driver reads the tile's pixels as served.
#[test]
fn gdals_wmts_driver_reads_the_orthophoto_style() {
    let s = serve();
    let capabilities = s.server.url("/wmts/1.0.0/WMTSCapabilities.xml");
    let z = s.server.layer_maxzoom("city");
    let (x, y) = tile_of(s.centre.0, s.centre.1, z);
    let source = format!("WMTS:{capabilities},layer=city,style=ortho");
    let info = gdalinfo_json(&source);
    let gt = geotransform(&info);
    let (col, row) = dsmtiles_tests::gdal::tile_origin_px(&gt, z, x, y);
    let served = http_get(
        &s.server
            .url(&format!("/layers/city/tiles/{z}/{x}/{y}.ortho.png")),
    );
    assert_eq!(served.status, 200, "{}", served.text());
    let ours = png_rgba(&served.body);
    let band = |b: usize| -> Vec<f64> {
        let out = s.dir.path().join(format!("wmts_band{b}.tif"));
        run(Command::new("gdal_translate")
            .args(["-q", "-b", &b.to_string(), "-srcwin"])
            .args([col, row, 256, 256].map(|v| v.to_string()))
            .arg(&source)
            .arg(&out)
            .env("GDAL_DEFAULT_WMS_CACHE_PATH", s.dir.path().join("wmscache")));
        values(&out)
    };
    let (grey, alpha) = (band(1), band(4));
    let mut compared = 0;
    for (i, px) in ours.iter().enumerate() {
        // Pixels outside the dataset's extent come back transparent from GDAL.
        if alpha[i] == 0.0 && px[3] == 255 {
            continue;
        }
        assert_eq!(alpha[i], f64::from(px[3]), "alpha of pixel {i}");
        if px[3] == 255 {
            assert_eq!(grey[i], f64::from(px[0]), "pixel {i}");
            compared += 1;
        }
    }
    assert!(compared > 10_000, "{compared} pixels compared");
    let xml = http_get(&capabilities).text();
    let ortho_styles = xml
        .matches("<ows:Identifier>ortho</ows:Identifier>")
        .count();
    assert_eq!(
        ortho_styles, 1,
        "the images layer only, not the DSM raster layer"
    );
}
