//! What the command tests share: running the real `dsmtiles` binary, a small synthetic
//! city, rasters as GDAL reads them, and finding the Pléiades data beside the project.
// Each test binary uses a part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gdal::Metadata;

/// `dsmtiles --log warn ARGS…`, its output captured.
pub fn dsmtiles(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dsmtiles"))
        .args(["--log", "warn"])
        .args(args)
        .output()
        .expect("running dsmtiles")
}

/// [`dsmtiles`], which must succeed.
pub fn succeed(args: &[&str]) {
    let out = dsmtiles(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `../shared/data/pleiades-s2p` (or `$DSMTILES_SHARED_DATA`), or `None` with a SKIP
/// message where it is absent (a fresh clone).
pub fn pleiades_data() -> Option<PathBuf> {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let found = std::env::var_os("DSMTILES_SHARED_DATA")
        .map(PathBuf::from)
        .into_iter()
        .chain([
            here.join("../../shared/data/pleiades-s2p"),
            here.join("../../../shared/data/pleiades-s2p"),
        ])
        .find(|d| d.join("pair/img_01.tif").exists());
    if found.is_none() {
        eprintln!("SKIP: ../shared/data/pleiades-s2p absent");
    }
    found
}

/// `dsmtiles sim` of a small city (seed 5, 256 px views at 1 m, 3 views) in `dir/scene`.
pub fn small_city(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    let scene_arg = scene.display().to_string();
    succeed(&[
        "sim", "--out", &scene_arg, "--seed", "5", "--views", "3", "--size", "256", "--gsd", "1",
    ]);
    scene
}

/// Band 1 of a raster as GDAL reads it (its nodata value as NaN), and its labels.
pub struct Raster {
    pub values: Vec<f32>,
    pub size: (usize, usize),
    pub geotransform: [f64; 6],
    pub srs_wkt: String,
    pub description: String,
    pub unit: String,
    pub dataset: gdal::Dataset,
}

pub fn read(path: &Path) -> Raster {
    let dataset = gdal::Dataset::open(path).unwrap();
    let size = dataset.raster_size();
    let band = dataset.rasterband(1).unwrap();
    let nodata = band.no_data_value().filter(|v| !v.is_nan());
    let values = band
        .read_as::<f32>((0, 0), size, size, None)
        .unwrap()
        .into_shape_and_vec()
        .1
        .into_iter()
        .map(|v| {
            if Some(v as f64) == nodata {
                f32::NAN
            } else {
                v
            }
        })
        .collect();
    let (description, unit) = (band.description().unwrap_or_default(), band.unit());
    Raster {
        values,
        size,
        geotransform: dataset.geo_transform().unwrap(),
        srs_wkt: dataset.spatial_ref().unwrap().to_wkt().unwrap(),
        description,
        unit,
        dataset,
    }
}
