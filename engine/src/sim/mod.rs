//! Synthetic satellite scenes with exact ground truth: a procedural city ([`city`]),
//! pushbroom cameras at orbit altitude ([`sensor`]), multi-date radiometry with exact ray
//! casting ([`render`]), the scene plan and scene.json ([`scene`]), GeoTIFF output
//! ([`write`]) and a contact sheet ([`preview`]).
//!
//! [`write_scene`] produces the whole directory `dsmtiles sim` writes.

pub mod city;
pub mod noise;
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
    std::fs::create_dir_all(out_dir).map_err(|e| io_error(out_dir, e))?;
    let staging = Staging {
        dir: out_dir.join(format!(".sim-staging-{}", std::process::id())),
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
    let height_note = vec![(
        "UNITS".to_string(),
        "metre above the WGS84 ellipsoid".to_string(),
    )];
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
    progress(Progress::Done);
    Ok(description)
}

/// Largest RPC residual accepted against the simulated sensor (issue 4: < 0.01 px).
pub const RPC_TOLERANCE_PX: f64 = 0.01;

mod rpc {
    use super::scene::RpcFitSummary;
    use super::{Scene, SimError, RPC_TOLERANCE_PX};
    use crate::camera::{fit_rpc, GroundBox};

    /// Fits an RPC to view `k`'s sensor over its footprint between `h_min_m` and `h_max_m`
    /// (widened by 10 m each way) and checks it against the tolerance.
    pub fn fit_view(scene: &Scene, k: usize, h_min_m: f64, h_max_m: f64) -> Result<(Vec<(String, String)>, RpcFitSummary), SimError> {
        let (h_min_m, h_max_m) = (h_min_m - 10.0, h_max_m + 10.0);
        let [lon_min_deg, lon_max_deg, lat_min_deg, lat_max_deg] = scene.view_ground_box_deg(k, h_min_m, h_max_m)?;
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
        let (rpc, report) = fit_rpc(&camera, &ground, sensor.width_px, sensor.height_px).map_err(|e| SimError::Rpc {
            view: k,
            message: e.to_string(),
        })?;
        let worst = report.max_residual_px.max(report.held_out_max_residual_px);
        if !(worst < RPC_TOLERANCE_PX) {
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
