//! Bad input gives typed errors whose messages name the file and the problem.

mod camera_common;

use camera_common::{fixture, shared_data};
use engine::camera::{read_rpc, CameraError};

fn problem(err: &CameraError) -> &CameraError {
    match err {
        CameraError::File { problem, .. } => problem,
        other => other,
    }
}

#[cfg(feature = "gis")]
#[test]
fn raster_without_rpc() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("plain.tif");
    let driver = gdal::DriverManager::get_driver_by_name("GTiff").expect("GTiff");
    driver
        .create_with_band_type::<u8, _>(&path, 8, 8, 1)
        .expect("create GeoTIFF");
    let err = read_rpc(&path).expect_err("no RPC");
    let msg = err.to_string();
    assert!(matches!(problem(&err), CameraError::NoRpc(_)), "{err:?}");
    assert!(msg.contains("plain.tif") && msg.contains("no RPC"), "{msg}");
}

#[test]
fn missing_file_names_the_file() {
    let err = read_rpc(std::path::Path::new("/nonexistent/dir/img.tif")).expect_err("missing");
    assert!(
        err.to_string().contains("/nonexistent/dir/img.tif"),
        "{err}"
    );
}

#[test]
fn nan_coefficient() {
    let text = std::fs::read_to_string(fixture("dg_img_02.xml")).expect("fixture");
    let start = text.find("<SAMPDENCOEF>").expect("tag") + "<SAMPDENCOEF>".len();
    let first_space = text[start..].find(' ').expect("list") + start;
    let second_end = text[first_space + 1..].find(' ').expect("list") + first_space + 1;
    let broken = format!("{}nan{}", &text[..first_space + 1], &text[second_end..]);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("nan_coeff.xml");
    std::fs::write(&path, broken).expect("write");
    let err = read_rpc(&path).expect_err("NaN coefficient");
    let msg = err.to_string();
    assert!(
        matches!(problem(&err), CameraError::BadField { .. }),
        "{err:?}"
    );
    assert!(
        msg.contains("nan_coeff.xml")
            && msg.contains("SAMPDENCOEF[2]")
            && msg.contains("not a finite"),
        "{msg}"
    );
}

#[test]
fn nan_in_gdal_metadata() {
    let Some(data) = shared_data("nan_in_gdal_metadata") else {
        return;
    };
    let rpc = read_rpc(&data.join("pair/img_01.tif")).expect("RPC");
    let mut items = rpc.to_gdal_metadata();
    items
        .iter_mut()
        .find(|(k, _)| k == "LAT_SCALE")
        .expect("LAT_SCALE")
        .1 = "NaN".into();
    let err = engine::camera::Rpc::from_gdal_metadata(&items).expect_err("NaN scale");
    assert!(err.to_string().contains("LAT_SCALE"), "{err}");
    let mut items = rpc.to_gdal_metadata();
    items.retain(|(k, _)| k != "LINE_NUM_COEFF");
    let err = engine::camera::Rpc::from_gdal_metadata(&items).expect_err("missing field");
    assert!(
        err.to_string().contains("LINE_NUM_COEFF is missing"),
        "{err}"
    );
}

#[test]
fn truncated_dimap_xml() {
    let text = std::fs::read_to_string(fixture("dimap_img_01.xml")).expect("fixture");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("RPC_truncated.XML");
    std::fs::write(&path, &text[..text.len() / 2]).expect("write");
    let err = read_rpc(&path).expect_err("truncated");
    let msg = err.to_string();
    assert!(matches!(problem(&err), CameraError::Xml(_)), "{err:?}");
    assert!(
        msg.contains("RPC_truncated.XML") && msg.contains("malformed XML"),
        "{msg}"
    );
}

#[test]
fn dimap_missing_coefficient() {
    let text = std::fs::read_to_string(fixture("dimap_img_01.xml")).expect("fixture");
    let inverse = text.find("<Inverse_Model>").expect("inverse");
    let start = text[inverse..].find("<LINE_DEN_COEFF_7>").expect("coeff") + inverse;
    let end = text[start..].find('\n').expect("eol") + start;
    let broken = format!("{}{}", &text[..start], &text[end..]);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("RPC_missing.XML");
    std::fs::write(&path, broken).expect("write");
    let err = read_rpc(&path).expect_err("missing coefficient");
    assert!(
        err.to_string().contains("LINE_DEN_COEFF_7 is missing"),
        "{err}"
    );
}

#[test]
fn point_far_outside_the_validity_box() {
    let rpc = read_rpc(&fixture("dg_img_02.xml")).expect("RPC");
    let v = rpc.validity();
    let far_lon = v.lon_max_deg + 10.0 * (v.lon_max_deg - v.lon_min_deg);
    let err = rpc
        .project_checked(far_lon, v.lat_min_deg, v.h_min_m)
        .expect_err("far");
    assert!(
        matches!(err, CameraError::OutsideValidity { .. }),
        "{err:?}"
    );
    assert!(
        err.to_string().contains("far outside the RPC validity box"),
        "{err}"
    );
    let err = rpc
        .localize(1e9, -1e9, rpc.height_off)
        .expect_err("far pixel");
    assert!(
        matches!(
            err,
            CameraError::OutsideValidity { .. } | CameraError::NoConvergence { .. }
        ),
        "{err:?}"
    );
    let err = rpc.localize(100.0, 100.0, 1e7).expect_err("absurd height");
    assert!(
        matches!(err, CameraError::HeightOutsideValidity { .. }),
        "{err:?}"
    );
    assert!(
        err.to_string()
            .contains("height 10000000 m is far outside the RPC height range"),
        "{err}"
    );
    assert!(rpc.localize(f64::NAN, 1.0, 0.0).is_err());
}

#[test]
fn xml_that_is_not_a_camera() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("other.xml");
    std::fs::write(&path, "<?xml version=\"1.0\"?><kml><Document/></kml>").expect("write");
    let err = read_rpc(&path).expect_err("not a camera");
    assert!(
        err.to_string().contains("other.xml") && err.to_string().contains("<kml>"),
        "{err}"
    );
}
