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

/// The six geotransform terms of `gdalinfo -json` output.
pub fn geotransform(info: &serde_json::Value) -> [f64; 6] {
    let gt: Vec<f64> = info["geoTransform"]
        .as_array()
        .expect("geoTransform")
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    gt.try_into().expect("six geotransform terms")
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

/// Zoom `z` tile (x, y)'s top-left pixel in a raster of geotransform `gt` (whole pixels).
pub fn tile_origin_px(gt: &[f64; 6], z: u32, x: u32, y: u32) -> (i64, i64) {
    let span = 2.0 * ORIGIN_SHIFT_M / 2f64.powi(z as i32);
    let col = (-ORIGIN_SHIFT_M + x as f64 * span - gt[0]) / gt[1];
    let row = (ORIGIN_SHIFT_M - y as f64 * span - gt[3]) / gt[5];
    assert!(
        (col - col.round()).abs() < 1e-6 && (row - row.round()).abs() < 1e-6,
        "the raster's pixels are the tiles' pixels: {col}, {row}"
    );
    (col.round() as i64, row.round() as i64)
}

/// Latitude of the centre of row `y` of zoom `z` tiles.
pub fn tile_centre_lat(y: u32, z: u32) -> f64 {
    let n = 2f64.powi(z as i32);
    let merc = std::f64::consts::PI * (1.0 - 2.0 * (y as f64 + 0.5) / n);
    merc.sinh().atan().to_degrees()
}

/// `gdaldem MODE ARGS` (with `-s` for ground metres at the tile's latitude) of the 3×3 block
/// of `.tif` tiles around zoom `z` tile (x, y), as GDAL mosaics them, cropped to that tile:
/// the cropped raster (256 × 256, so that edge pixels see the neighbours as in the mosaic).
/// At least five of the block's tiles must hold data.
pub fn gdaldem_of_tile(
    tile_url: impl Fn(u32, u32) -> String,
    (z, x, y): (u32, u32, u32),
    mode: &str,
    args: &[&str],
    dir: &Path,
) -> std::path::PathBuf {
    let mut tiles = Vec::new();
    for ty in y - 1..=y + 1 {
        for tx in x - 1..=x + 1 {
            let r = crate::http_get(&tile_url(tx, ty));
            if r.status == 200 {
                let path = dir.join(format!("{z}_{tx}_{ty}.tif"));
                std::fs::write(&path, &r.body).unwrap();
                tiles.push(path);
            }
        }
    }
    assert!(tiles.len() >= 5, "the block around the tile has data");
    let vrt = dir.join(format!("block_{mode}.vrt"));
    run(Command::new("gdalbuildvrt")
        .args(["-q", "-vrtnodata", "nan"])
        .arg(&vrt)
        .args(&tiles));
    let out = dir.join(format!("gdaldem_{mode}.tif"));
    let scale = tile_centre_lat(y, z).to_radians().cos().to_string();
    run(Command::new("gdaldem")
        .args([mode, "-q", "-s", &scale])
        .args(args)
        .arg(&vrt)
        .arg(&out));
    let (col0, row0) = tile_origin_px(&geotransform(&gdalinfo_json(&vrt)), z, x, y);
    let centre = dir.join(format!("gdaldem_{mode}_tile.tif"));
    run(Command::new("gdal_translate")
        .args([
            "-q",
            "-srcwin",
            &col0.to_string(),
            &row0.to_string(),
            "256",
            "256",
        ])
        .arg(&out)
        .arg(&centre));
    centre
}

/// Asserts that `gdalinfo -json` output describes band 1 as dsmtiles labels heights: the
/// description, the unit m and the vertical reference.
pub fn assert_labelled_as_heights(info: &serde_json::Value) {
    assert_height_labels(
        info,
        "height above the WGS 84 ellipsoid",
        "WGS 84 ellipsoid",
    );
}

/// Asserts that `gdalinfo -json` output describes band 1 as heights above the EGM96 geoid:
/// description, unit, vertical reference, and a compound CRS with "EGM96 height".
pub fn assert_labelled_as_geoid_heights(info: &serde_json::Value) {
    assert_height_labels(info, "height above the EGM96 geoid", "EGM96 geoid");
    let wkt = info["coordinateSystem"]["wkt"].as_str().unwrap_or_default();
    assert!(
        wkt.starts_with("COMPOUNDCRS") && wkt.contains("VERTCRS[\"EGM96 height\""),
        "{wkt}"
    );
}

/// Asserts that `gdalinfo -json` output describes band 1 as heights above the ground (an
/// nDSM): description, unit m, and neither a vertical reference nor a vertical CRS, which
/// such heights do not have.
pub fn assert_labelled_as_heights_above_ground(info: &serde_json::Value) {
    let band = &info["bands"][0];
    assert_eq!(band["unit"], "m", "{band}");
    assert_eq!(
        band["description"], "height above the ground (nDSM = DSM - DTM)",
        "{band}"
    );
    assert!(
        info["metadata"][""]["VERTICAL_REFERENCE"].is_null(),
        "{info}"
    );
    let wkt = info["coordinateSystem"]["wkt"].as_str().unwrap_or_default();
    assert!(
        !wkt.contains("VERTCRS"),
        "an nDSM has no vertical CRS: {wkt}"
    );
}

fn assert_height_labels(info: &serde_json::Value, description: &str, reference: &str) {
    let band = &info["bands"][0];
    assert_eq!(band["unit"], "m", "{band}");
    assert_eq!(band["description"], description, "{band}");
    let metadata = &info["metadata"];
    assert_eq!(metadata[""]["VERTICAL_REFERENCE"], reference, "{metadata}");
}

/// Runs a command that reads lines on stdin and answers on stdout: its output. Stdin is fed
/// from another thread, as such tools answer line by line and a full stdout pipe would
/// otherwise block both sides.
pub fn pipe_through(cmd: &mut Command, input: String) -> String {
    use std::io::Write;
    let mut child = cmd
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The first two numbers of each line.
fn pairs(text: &str) -> Vec<(f64, f64)> {
    text.lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            (v[0], v[1])
        })
        .collect()
}

/// Transforms points with GDAL's gdaltransform (x/lon first).
pub fn gdal_transform(points: &[(f64, f64)], from: &str, to: &str) -> Vec<(f64, f64)> {
    let input = points
        .iter()
        .map(|(x, y)| format!("{x:.9} {y:.9}\n"))
        .collect();
    pairs(&pipe_through(
        Command::new("gdaltransform").args(["-s_srs", from, "-t_srs", to, "-output_xy"]),
        input,
    ))
}

/// Cell centres of a raster in lon/lat, via `gdaltransform` from the raster's own CRS.
pub fn cells_to_lonlat(raster: &Path, cells: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let input = cells.iter().map(|(c, r)| format!("{c} {r}\n")).collect();
    pairs(&pipe_through(
        Command::new("gdaltransform")
            .args(["-t_srs", "EPSG:4326", "-output_xy"])
            .arg(raster),
        input,
    ))
}

/// Heights above the EGM96 geoid of points (lon°, lat°, ellipsoidal height m), by PROJ's
/// own `cs2cs` (EPSG:4979 → EPSG:4326 + EGM96 height; both take latitude first).
pub fn cs2cs_egm96_heights(points: &[(f64, f64, f64)]) -> Vec<f64> {
    let input = points
        .iter()
        .map(|(lon, lat, h)| format!("{lat:.9} {lon:.9} {h:.6}\n"))
        .collect();
    let out = pipe_through(
        Command::new("cs2cs").args(["-d", "6", "EPSG:4979", "EPSG:4326+5773"]),
        input,
    );
    let heights: Vec<f64> = out
        .lines()
        .map(|l| {
            l.split_whitespace()
                .nth(2)
                .and_then(|t| t.parse().ok())
                .unwrap_or_else(|| panic!("cs2cs output line {l:?}"))
        })
        .collect();
    assert_eq!(heights.len(), points.len(), "cs2cs answered every point");
    heights
}
