//! Synthetic satellite scenes with exact ground truth: a procedural city ([`city`]),
//! pushbroom cameras at orbit altitude ([`sensor`]), multi-date radiometry with exact ray
//! casting ([`render`]), the scene plan and scene.json ([`scene`]), GeoTIFF output
//! ([`write`]) and a contact sheet ([`preview`]).
//!
//! [`write_scene`] produces the whole directory `dsmtiles sim` writes.

pub mod city;
pub mod noise;
pub mod pair_truth;
pub mod preview;
pub mod render;
pub mod scene;
pub mod sensor;
pub mod write;

use std::path::{Path, PathBuf};

use thiserror::Error;

pub use scene::{Scene, SceneConfig, SceneDescription};

use crate::gis::{CrsTransform, GisError};

#[derive(Debug, Error)]
pub enum SimError {
    #[error("invalid scene configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Gis(#[from] GisError),
    #[error("writing '{path}': {message}")]
    Write { path: String, message: String },
    #[error("output directory '{path}': {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("RPC fit of view {view}: {message}")]
    Rpc { view: usize, message: String },
}

/// Files of a scene directory, in the order they are written.
pub const TRUTH_FILES: [&str; 3] = ["truth_dsm.tif", "truth_dtm.tif", "truth_class.tif"];

/// What [`write_scene`] reports as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    Truth,
    View { index: usize, of: usize },
    Preview,
    Done,
}

impl Scene {
    /// View `k`'s camera as a function (lon°, lat°, h m) → (col, row), GDAL pixel convention.
    pub fn view_camera(
        &self,
        k: usize,
    ) -> Result<impl Fn(f64, f64, f64) -> (f64, f64) + '_, SimError> {
        let to_utm = CrsTransform::new("EPSG:4326", &self.frame.crs())?;
        let sensor = &self.views[k].sensor;
        Ok(
            move |lon: f64, lat: f64, h: f64| match to_utm.apply(lon, lat) {
                Ok((e, n)) => {
                    let (x, y) = self.to_local(e, n);
                    sensor.project_local([x, y, h])
                }
                Err(_) => (f64::NAN, f64::NAN),
            },
        )
    }

    /// The lon/lat box that view `k` sees between heights `h_min_m` and `h_max_m`.
    pub fn view_ground_box_deg(
        &self,
        k: usize,
        h_min_m: f64,
        h_max_m: f64,
    ) -> Result<[f64; 4], SimError> {
        let to_geo = CrsTransform::new(&self.frame.crs(), "EPSG:4326")?;
        let sensor = &self.views[k].sensor;
        let (mut lon0, mut lat0, mut lon1, mut lat1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for z in [h_min_m, h_max_m] {
            for p in sensor.footprint(z) {
                let (lon, lat) =
                    to_geo.apply(p[0] + self.frame.centre_e_m, p[1] + self.frame.centre_n_m)?;
                lon0 = lon0.min(lon);
                lat0 = lat0.min(lat);
                lon1 = lon1.max(lon);
                lat1 = lat1.max(lat);
            }
        }
        Ok([lon0, lon1, lat0, lat1])
    }

    /// Acquisition metadata items of view `k` (TIFF default domain).
    pub fn view_metadata(&self, k: usize) -> Vec<(String, String)> {
        let v = &self.views[k];
        let a = &v.acquisition;
        let s = &v.sensor;
        [
            ("ACQUISITION_DATETIME", a.datetime_utc.clone()),
            ("TIFFTAG_DATETIME", a.tiff_datetime()),
            (
                "SATELLITE_AZIMUTH_DEG",
                format!("{:.4}", s.satellite_azimuth_deg),
            ),
            (
                "SATELLITE_ELEVATION_DEG",
                format!("{:.4}", s.satellite_elevation_deg),
            ),
            ("OFF_NADIR_DEG", format!("{:.4}", s.off_nadir_deg)),
            ("SUN_AZIMUTH_DEG", format!("{:.4}", a.sun_azimuth_deg)),
            ("SUN_ELEVATION_DEG", format!("{:.4}", a.sun_elevation_deg)),
            ("SENSOR", "dsmtiles-sim pushbroom".to_string()),
            ("SCENE_SEED", self.config.seed.to_string()),
            ("VIEW_INDEX", k.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// Removes the staging directory unless disarmed: no half-written scene is left behind.
struct Staging {
    dir: PathBuf,
    armed: bool,
    _on_interrupt: crate::partial::RemoveOnInterrupt,
}

impl Drop for Staging {
    fn drop(&mut self) {
        if self.armed {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn io_error(path: &Path, source: std::io::Error) -> SimError {
    SimError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Renders `scene` and writes it to `out_dir` (created if missing): the truth rasters, one
/// view per camera with its RPC, scene.json and optionally preview.png. Files are written
/// to a staging directory inside `out_dir` and moved into place only when all succeeded.
pub fn write_scene(
    scene: &Scene,
    out_dir: &Path,
    preview: bool,
    progress: &mut dyn FnMut(Progress),
) -> Result<SceneDescription, SimError> {
    let created = !out_dir.exists();
    let _on_interrupt = created.then(|| crate::partial::remove_if_empty_on_interrupt(out_dir));
    let result = write_scene_into(scene, out_dir, preview, progress);
    if result.is_err() && created {
        // Only succeeds when empty: nothing of ours is left, nothing else is touched.
        let _ = std::fs::remove_dir(out_dir);
    }
    result
}

fn write_scene_into(
    scene: &Scene,
    out_dir: &Path,
    preview: bool,
    progress: &mut dyn FnMut(Progress),
) -> Result<SceneDescription, SimError> {
    std::fs::create_dir_all(out_dir).map_err(|e| io_error(out_dir, e))?;
    let dir = out_dir.join(format!(".sim-staging-{}", std::process::id()));
    let staging = Staging {
        _on_interrupt: crate::partial::remove_on_interrupt(&dir),
        dir,
        armed: true,
    };
    std::fs::create_dir_all(&staging.dir).map_err(|e| io_error(&staging.dir, e))?;
    let mut files: Vec<String> = Vec::new();

    progress(Progress::Truth);
    let truth = scene.truth();
    let georef = write::Georef {
        geotransform: scene.truth_geotransform(),
        epsg: scene.frame.epsg,
    };
    let height_note = vec![
        (
            "UNITS".to_string(),
            "metre above the WGS84 ellipsoid".to_string(),
        ),
        (
            "VERTICAL_REFERENCE".to_string(),
            crate::rasterize::VERTICAL_REFERENCE.to_string(),
        ),
    ];
    write::write_geotiff(
        &staging.dir.join(TRUTH_FILES[0]),
        &truth.dsm_m,
        Some(&georef),
        None,
        &height_note,
        &[],
    )?;
    write::write_geotiff(
        &staging.dir.join(TRUTH_FILES[1]),
        &truth.dtm_m,
        Some(&georef),
        None,
        &height_note,
        &[],
    )?;
    let class_note: Vec<(String, String)> = city::class_code::TABLE
        .iter()
        .map(|&(code, name)| (format!("CLASS_{code}"), name.to_string()))
        .collect();
    write::write_geotiff(
        &staging.dir.join(TRUTH_FILES[2]),
        &truth.class,
        Some(&georef),
        None,
        &class_note,
        &[],
    )?;
    files.extend(TRUTH_FILES.iter().map(|f| f.to_string()));

    let (h_min_m, h_max_m) = scene.height_range_m();
    let mut fits = Vec::new();
    let mut stretched = Vec::new();
    for k in 0..scene.views.len() {
        progress(Progress::View {
            index: k,
            of: scene.views.len(),
        });
        let image = scene.render_view(k);
        let (rpc, fit) = rpc::fit_view(scene, k, h_min_m, h_max_m)?;
        fits.push(fit);
        let file = &scene.views[k].file;
        write::write_geotiff(
            &staging.dir.join(file),
            &image,
            None,
            None,
            &scene.view_metadata(k),
            &rpc,
        )?;
        files.push(file.clone());
        if preview {
            stretched.push(preview::stretch(&image));
        }
    }

    let description = scene.description(&fits);
    let json = serde_json::to_string_pretty(&description).map_err(|e| SimError::Write {
        path: "scene.json".into(),
        message: e.to_string(),
    })?;
    let json_path = staging.dir.join("scene.json");
    std::fs::write(&json_path, json + "\n").map_err(|e| io_error(&json_path, e))?;
    files.push("scene.json".into());

    if preview {
        progress(Progress::Preview);
        stretched.push(preview::hillshade(&truth.dsm_m, scene.truth_grid.gsd_m));
        stretched.push(preview::class_shades(&truth.class));
        preview::write_contact_sheet(&staging.dir.join("preview.png"), &stretched)?;
        files.push("preview.png".into());
    }

    for file in &files {
        let (from, to) = (staging.dir.join(file), out_dir.join(file));
        std::fs::rename(&from, &to).map_err(|e| io_error(&to, e))?;
    }
    remove_stale_outputs(out_dir, &files)?;
    progress(Progress::Done);
    Ok(description)
}

/// Largest RPC residual accepted against the simulated sensor (issue 4: < 0.01 px).
pub const RPC_TOLERANCE_PX: f64 = 0.01;

pub use rpc::fit_view as fit_view_rpc;

/// Removes views and a preview left by an earlier scene in the same directory (e.g. one
/// with more views), so the directory holds exactly one scene.
fn remove_stale_outputs(out_dir: &Path, written: &[String]) -> Result<(), SimError> {
    let entries = std::fs::read_dir(out_dir).map_err(|e| io_error(out_dir, e))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let ours = (name.starts_with("view_") && name.ends_with(".tif")) || name == "preview.png";
        if ours && !written.contains(&name) {
            std::fs::remove_file(entry.path()).map_err(|e| io_error(&entry.path(), e))?;
        }
    }
    Ok(())
}

mod rpc {
    use super::scene::RpcFitSummary;
    use super::{Scene, SimError, RPC_TOLERANCE_PX};
    use crate::camera::{fit_rpc, GroundBox};

    /// Fits an RPC to view `k`'s sensor over its footprint between `h_min_m` and `h_max_m`
    /// (widened by 10 m each way) and checks it against the tolerance.
    pub fn fit_view(
        scene: &Scene,
        k: usize,
        h_min_m: f64,
        h_max_m: f64,
    ) -> Result<(Vec<(String, String)>, RpcFitSummary), SimError> {
        let (h_min_m, h_max_m) = (h_min_m - 10.0, h_max_m + 10.0);
        let [lon_min_deg, lon_max_deg, lat_min_deg, lat_max_deg] =
            scene.view_ground_box_deg(k, h_min_m, h_max_m)?;
        let ground = GroundBox {
            lon_min_deg,
            lon_max_deg,
            lat_min_deg,
            lat_max_deg,
            h_min_m,
            h_max_m,
        };
        let camera = scene.view_camera(k)?;
        let sensor = &scene.views[k].sensor;
        let (rpc, report) =
            fit_rpc(&camera, &ground, sensor.width_px, sensor.height_px).map_err(|e| {
                SimError::Rpc {
                    view: k,
                    message: e.to_string(),
                }
            })?;
        let worst = report.max_residual_px.max(report.held_out_max_residual_px);
        if worst.is_nan() || worst >= RPC_TOLERANCE_PX {
            return Err(SimError::Rpc {
                view: k,
                message: format!("residual {worst:.4} px exceeds {RPC_TOLERANCE_PX} px"),
            });
        }
        let summary = RpcFitSummary {
            view: k,
            max_residual_px: report.max_residual_px,
            rms_residual_px: report.rms_residual_px,
            held_out_max_residual_px: report.held_out_max_residual_px,
        };
        Ok((rpc.to_gdal_metadata(), summary))
    }
}

/// Centroid (GDAL pixel convention) of the bright blob around (col, row): the pixels of a
/// `2·radius + 1` window brighter than halfway between the window's median and its maximum,
/// weighted by their excess. `None` when the window leaves the image or has no contrast.
pub fn bright_blob_centroid(
    image: &Image<u16>,
    col: f64,
    row: f64,
    radius: usize,
) -> Option<(f64, f64)> {
    let (c0, r0) = (
        col.floor() as isize - radius as isize,
        row.floor() as isize - radius as isize,
    );
    let side = 2 * radius as isize + 1;
    if c0 < 0 || r0 < 0 || c0 + side > image.width as isize || r0 + side > image.height as isize {
        return None;
    }
    let mut window: Vec<(usize, usize, f64)> = Vec::new();
    for r in r0..r0 + side {
        for c in c0..c0 + side {
            window.push((
                c as usize,
                r as usize,
                f64::from(*image.get(c as usize, r as usize)),
            ));
        }
    }
    let mut values: Vec<f64> = window.iter().map(|w| w.2).collect();
    values.sort_by(f64::total_cmp);
    let median = values[values.len() / 2];
    let max = values[values.len() - 1];
    if max - median < 50.0 {
        return None;
    }
    let threshold = median + 0.5 * (max - median);
    let (mut sc, mut sr, mut sw) = (0.0, 0.0, 0.0);
    for &(c, r, v) in &window {
        if v > threshold {
            let w = v - median;
            sc += w * (c as f64 + 0.5);
            sr += w * (r as f64 + 0.5);
            sw += w;
        }
    }
    Some((sc / sw, sr / sw))
}

use crate::image::Image;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Rpc;
    use gdal::Dataset;

    fn small_config(seed: u64) -> SceneConfig {
        SceneConfig {
            seed,
            views: 3,
            size_px: 256,
            gsd_m: 1.0,
            ..SceneConfig::default()
        }
    }

    fn read_u16(path: &Path) -> Image<u16> {
        let ds = Dataset::open(path).expect("open view");
        let band = ds.rasterband(1).expect("band");
        let (w, h) = ds.raster_size();
        let buf = band
            .read_as::<u16>((0, 0), (w, h), (w, h), None)
            .expect("read");
        Image::from_vec(w, h, buf.data().to_vec()).expect("size")
    }

    fn read_f32(path: &Path) -> (Image<f32>, [f64; 6]) {
        let ds = Dataset::open(path).expect("open truth");
        let band = ds.rasterband(1).expect("band");
        let (w, h) = ds.raster_size();
        let buf = band
            .read_as::<f32>((0, 0), (w, h), (w, h), None)
            .expect("read");
        (
            Image::from_vec(w, h, buf.data().to_vec()).expect("size"),
            ds.geo_transform().expect("geotransform"),
        )
    }

    #[test]
    fn written_scene_reads_back_and_markers_land_where_the_rpc_puts_them() {
        let dir = tempfile::tempdir().expect("tempdir");
        let scene = Scene::new(small_config(11)).expect("scene");
        let description = write_scene(&scene, dir.path(), true, &mut |_| {}).expect("write");
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                "preview.png",
                "scene.json",
                "truth_class.tif",
                "truth_dsm.tif",
                "truth_dtm.tif",
                "view_00.tif",
                "view_01.tif",
                "view_02.tif"
            ]
        );
        assert!(description
            .rpc_fit
            .iter()
            .all(|f| f.max_residual_px < RPC_TOLERANCE_PX));

        let (dsm, gt) = read_f32(&dir.path().join("truth_dsm.tif"));
        assert_eq!(dsm.data, scene.truth().dsm_m.data);
        let to_geo = CrsTransform::new(&scene.frame.crs(), "EPSG:4326").expect("proj");
        let mut checked = 0;
        for view in &scene.views {
            let path = dir.path().join(&view.file);
            let items = crate::gis::read_metadata_domain(&path, "RPC").expect("RPC domain");
            let rpc = Rpc::from_gdal_metadata(&items).expect("RPC parses");
            let meta = crate::gis::read_metadata_domain(&path, "").expect("metadata");
            let sun: f64 = meta
                .iter()
                .find(|(k, _)| k == "SUN_ELEVATION_DEG")
                .expect("sun item")
                .1
                .parse()
                .expect("number");
            assert!((sun - view.acquisition.sun_elevation_deg).abs() < 1e-3);
            let image = read_u16(&path);
            assert!(image.data.iter().all(|&v| v < 4096), "more than 12 bits");
            for marker in &scene.city.markers {
                // The truth DSM from the file, at the marker's UTM position.
                let (e, n) = (
                    marker.x_m + scene.frame.centre_e_m,
                    marker.y_m + scene.frame.centre_n_m,
                );
                let (i, j) = (
                    ((e - gt[0]) / gt[1]) as usize,
                    ((n - gt[3]) / gt[5]) as usize,
                );
                let h = f64::from(*dsm.get(i, j));
                assert!(
                    (h - marker.h_m).abs() < 0.01,
                    "{}: truth {h} vs marker {}",
                    marker.name,
                    marker.h_m
                );
                let (lon, lat) = to_geo.apply(e, n).expect("to lon/lat");
                let (col, row) = rpc.project(lon, lat, h);
                let radius = (marker.size_m / scene.config.gsd_m) as usize + 3;
                let Some((bc, br)) = bright_blob_centroid(&image, col, row, radius) else {
                    continue;
                };
                let miss = (bc - col).hypot(br - row);
                eprintln!("view {} {}: predicted ({col:.2}, {row:.2}), found ({bc:.2}, {br:.2}), miss {miss:.3} px", view.index, marker.name);
                assert!(
                    miss < 0.6,
                    "view {} {}: RPC says ({col:.2}, {row:.2}), image has ({bc:.2}, {br:.2})",
                    view.index,
                    marker.name
                );
                // The wrong height misses: the geometry really depends on the truth heights.
                if marker.name == "helipad" {
                    let (c0, r0) = rpc.project(lon, lat, scene.config.city.ground_height_m);
                    if view.sensor.off_nadir_deg > 10.0 {
                        assert!((c0 - col).hypot(r0 - row) > 50.0);
                    }
                }
                checked += 1;
            }
        }
        assert!(checked >= 3, "only {checked} markers were inside the views");
    }

    #[test]
    fn same_seed_same_bytes_other_seed_other_scene() {
        let dirs: Vec<_> = (0..3)
            .map(|_| tempfile::tempdir().expect("tempdir"))
            .collect();
        for (dir, seed) in dirs.iter().zip([5, 5, 6]) {
            let config = SceneConfig {
                size_px: 96,
                gsd_m: 2.0,
                views: 2,
                ..small_config(seed)
            };
            write_scene(
                &Scene::new(config).expect("scene"),
                dir.path(),
                false,
                &mut |_| {},
            )
            .expect("write");
        }
        for file in [
            "truth_dsm.tif",
            "truth_class.tif",
            "view_00.tif",
            "view_01.tif",
            "scene.json",
        ] {
            let read = |k: usize| std::fs::read(dirs[k].path().join(file)).expect("read");
            assert_eq!(read(0), read(1), "{file} differs for the same seed");
            assert_ne!(read(0), read(2), "{file} is the same for another seed");
        }
    }

    #[test]
    fn classes_and_heights_are_sane() {
        let scene = Scene::new(small_config(2)).expect("scene");
        let truth = scene.truth();
        let codes: Vec<u8> = city::class_code::TABLE.iter().map(|c| c.0).collect();
        assert!(truth.class.data.iter().all(|c| codes.contains(c)));
        let (lo, hi) = scene.height_range_m();
        let ground = scene.config.city.ground_height_m;
        assert!(
            lo > ground - 20.0 && hi > ground + 150.0 && hi < ground + 200.0,
            "{lo} … {hi}"
        );
        for (k, (d, t)) in truth.dsm_m.data.iter().zip(&truth.dtm_m.data).enumerate() {
            assert!(d >= t, "cell {k}: DSM {d} below DTM {t}");
            if truth.class.data[k] == city::class_code::BUILDING {
                assert!(d - t > 1.0, "building cell {k} only {} m high", d - t);
            }
        }
    }
}
