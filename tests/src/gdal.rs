//! GDAL's own command-line tools as independent readers of what dsmtiles writes and serves.

use std::path::Path;
use std::process::Command;

/// Web Mercator half-width (m), from the WGS 84 semi-major axis.
pub const ORIGIN_SHIFT_M: f64 = std::f64::consts::PI * 6_378_137.0;

/// Runs a command that must succeed; its standard output.
pub fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Pixel centres and values of a single-band raster (NaN where nodata), row-major, via
/// `gdal_translate -of XYZ`.
pub fn gdal_xyz(raster: &Path) -> Vec<(f64, f64, f64)> {
    let xyz = raster.with_extension("xyz");
    run(Command::new("gdal_translate")
        .args(["-q", "-of", "XYZ"])
        .arg(raster)
        .arg(&xyz));
    std::fs::read_to_string(&xyz)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|t| t.parse().unwrap_or(f64::NAN))
                .collect();
            (v[0], v[1], v[2])
        })
        .collect()
}

/// `gdalinfo -json` of a raster or connection string.
pub fn gdalinfo_json(raster: impl AsRef<std::ffi::OsStr>) -> serde_json::Value {
    serde_json::from_str(&run(Command::new("gdalinfo").arg("-json").arg(raster))).unwrap()
}

/// The XYZ tile containing lon/lat (the OSM slippy-map formula).
pub fn tile_of(lon: f64, lat: f64, z: u32) -> (u32, u32) {
    let n = 2f64.powi(z as i32);
    let x = ((lon + 180.0) / 360.0 * n).floor() as u32;
    let lat_r = lat.to_radians();
    let y = ((1.0 - (lat_r.tan() + 1.0 / lat_r.cos()).ln() / std::f64::consts::PI) / 2.0 * n)
        .floor() as u32;
    (x, y)
}

/// Asserts that `gdalinfo -json` output describes band 1 as dsmtiles labels heights: the
/// description, the unit m and the vertical reference.
pub fn assert_labelled_as_heights(info: &serde_json::Value) {
    let band = &info["bands"][0];
    assert_eq!(band["unit"], "m", "{band}");
    assert_eq!(
        band["description"], "height above the WGS 84 ellipsoid",
        "{band}"
    );
    assert_eq!(
        info["metadata"][""]["VERTICAL_REFERENCE"], "WGS 84 ellipsoid",
        "{}",
        info["metadata"]
    );
}
