//! Our RPC against two independent implementations on the real Pléiades images: GDAL's
//! RPC transformer (`gdaltransform`, run now) and rpcm (fixtures committed by
//! scripts/fixtures/camera_rpcm.py). Projection < 1e-3 px, localisation < 1e-8°.
//! Also the vendor XML readers (DIMAP with 1-based offsets, DigitalGlobe RPC00B/RPC00A).

mod camera_common;

use std::collections::BTreeMap;

use camera_common::{fixture, gdaltransform, read_table, shared_data, IMAGES};
use engine::camera::{read_camera, read_rpc, Rpc};

const PROJECTION_TOL_PX: f64 = 1e-3;
const LOCALISATION_TOL_DEG: f64 = 1e-8;
/// rpcm puts the centre of the top-left pixel at (0, 0), GDAL and dsmtiles at (0.5, 0.5).
const RPCM_TO_GDAL_PX: f64 = 0.5;

fn by_image(table: &str) -> BTreeMap<String, Vec<Vec<f64>>> {
    let mut out: BTreeMap<String, Vec<Vec<f64>>> = BTreeMap::new();
    for (name, values) in read_table(table) {
        out.entry(name).or_default().push(values);
    }
    out
}

#[test]
fn projection_agrees_with_rpcm() {
    let Some(data) = shared_data("projection_agrees_with_rpcm") else {
        return;
    };
    let table = by_image("rpcm_projection.txt");
    assert_eq!(table.len(), IMAGES.len());
    for (image, rows) in &table {
        let rpc = read_rpc(&data.join(image)).expect("RPC");
        let mut worst = 0.0f64;
        for r in rows {
            let (col, row) = rpc.project(r[0], r[1], r[2]);
            worst =
                worst.max((col - (r[3] + RPCM_TO_GDAL_PX)).hypot(row - (r[4] + RPCM_TO_GDAL_PX)));
        }
        eprintln!(
            "{image}: max |ours − rpcm| projection {worst:.2e} px over {} points",
            rows.len()
        );
        assert!(worst < PROJECTION_TOL_PX, "{image}: {worst} px");
    }
}

#[test]
fn localisation_agrees_with_rpcm() {
    let Some(data) = shared_data("localisation_agrees_with_rpcm") else {
        return;
    };
    for (image, rows) in &by_image("rpcm_localization.txt") {
        let rpc = read_rpc(&data.join(image)).expect("RPC");
        let mut worst = 0.0f64;
        for r in rows {
            let (lon, lat) = rpc
                .localize(r[0] + RPCM_TO_GDAL_PX, r[1] + RPCM_TO_GDAL_PX, r[2])
                .expect("localise");
            worst = worst.max((lon - r[3]).abs().max((lat - r[4]).abs()));
        }
        eprintln!("{image}: max |ours − rpcm| localisation {worst:.2e}°");
        assert!(worst < LOCALISATION_TOL_DEG, "{image}: {worst}°");
    }
}

#[test]
fn projection_agrees_with_gdal_rpc_transformer() {
    let Some(data) = shared_data("projection_agrees_with_gdal_rpc_transformer") else {
        return;
    };
    for (image, rows) in &by_image("rpcm_projection.txt") {
        let path = data.join(image);
        let rpc = read_rpc(&path).expect("RPC");
        let input: String = rows
            .iter()
            .map(|r| format!("{} {} {}\n", r[0], r[1], r[2]))
            .collect();
        let path_str = path.to_str().expect("utf-8 path");
        let gdal = gdaltransform(&["-i", "-rpc", "-output_xy", path_str], &input);
        assert_eq!(gdal.len(), rows.len());
        let mut worst = 0.0f64;
        for (r, g) in rows.iter().zip(&gdal) {
            let (col, row) = rpc.project(r[0], r[1], r[2]);
            worst = worst.max((col - g[0]).hypot(row - g[1]));
        }
        eprintln!("{image}: max |ours − GDAL| projection {worst:.2e} px");
        assert!(worst < PROJECTION_TOL_PX, "{image}: {worst} px");
    }
}

#[test]
fn localisation_agrees_with_gdal_rpc_transformer() {
    let Some(data) = shared_data("localisation_agrees_with_gdal_rpc_transformer") else {
        return;
    };
    for (image, rows) in &by_image("rpcm_localization.txt") {
        let path = data.join(image);
        let rpc = read_rpc(&path).expect("RPC");
        // GDAL's default inversion stops at 0.1 px; ask it for the same precision as ours.
        let path_str = path.to_str().expect("utf-8 path");
        let mut worst = 0.0f64;
        for r in rows {
            let (col, row, h) = (r[0] + RPCM_TO_GDAL_PX, r[1] + RPCM_TO_GDAL_PX, r[2]);
            let height = format!("RPC_HEIGHT={h}");
            let gdal = gdaltransform(
                &[
                    "-rpc",
                    "-to",
                    &height,
                    "-to",
                    "RPC_PIXEL_ERROR_THRESHOLD=1e-8",
                    "-output_xy",
                    path_str,
                ],
                &format!("{col} {row}\n"),
            );
            let (lon, lat) = rpc.localize(col, row, h).expect("localise");
            worst = worst.max((lon - gdal[0][0]).abs().max((lat - gdal[0][1]).abs()));
        }
        eprintln!("{image}: max |ours − GDAL| localisation {worst:.2e}°");
        assert!(worst < LOCALISATION_TOL_DEG, "{image}: {worst}°");
    }
}

#[test]
fn rpc_written_to_gdal_metadata_reads_back_exactly_through_gdal() {
    use gdal::Metadata;
    let Some(data) = shared_data("rpc_written_to_gdal_metadata_reads_back_exactly_through_gdal")
    else {
        return;
    };
    let rpc = read_rpc(&data.join("pair/img_02.tif"))
        .expect("RPC")
        .cropped_scaled(100.0, 50.0, 2.0);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("with_rpc.tif");
    {
        let driver = gdal::DriverManager::get_driver_by_name("GTiff").expect("GTiff driver");
        let mut ds = driver
            .create_with_band_type::<u8, _>(&path, 64, 64, 1)
            .expect("create GeoTIFF");
        for (k, v) in rpc.to_gdal_metadata() {
            ds.set_metadata_item(&k, &v, "RPC").expect("set RPC item");
        }
    }
    let back = read_rpc(&path).expect("read back");
    assert_eq!(back, rpc);
    // and GDAL's transformer uses the same camera
    let (col, row) = rpc.project(55.65, -21.232, 1100.0);
    let gdal = gdaltransform(
        &["-i", "-rpc", "-output_xy", path.to_str().expect("utf-8")],
        "55.65 -21.232 1100\n",
    );
    assert!(
        (gdal[0][0] - col).hypot(gdal[0][1] - row) < PROJECTION_TOL_PX,
        "{gdal:?} vs {col} {row}"
    );
}

#[test]
fn vendor_xml_projection_agrees_with_rpcm() {
    let table = by_image("xml_projection.txt");
    assert!(table.contains_key("dimap_img_01.xml") && table.contains_key("dg_img_02.xml"));
    for (file, rows) in &table {
        let rpc = read_rpc(&fixture(file)).expect("vendor XML RPC");
        let mut worst = 0.0f64;
        for r in rows {
            let (col, row) = rpc.project(r[0], r[1], r[2]);
            worst =
                worst.max((col - (r[3] + RPCM_TO_GDAL_PX)).hypot(row - (r[4] + RPCM_TO_GDAL_PX)));
        }
        assert!(worst < PROJECTION_TOL_PX, "{file}: {worst} px");
    }
}

#[test]
fn dimap_one_based_offsets_match_the_geotiff_camera() {
    let Some(data) = shared_data("dimap_one_based_offsets_match_the_geotiff_camera") else {
        return;
    };
    let tif = read_rpc(&data.join("pair/img_01.tif")).expect("GeoTIFF RPC");
    let dimap = read_rpc(&fixture("dimap_img_01.xml")).expect("DIMAP RPC");
    assert_eq!(dimap.line_num, tif.line_num);
    assert!(
        (dimap.line_off - tif.line_off).abs() < 1e-9
            && (dimap.samp_off - tif.samp_off).abs() < 1e-9
    );
    let (c1, r1) = tif.project(55.65, -21.232, 1100.0);
    let (c2, r2) = dimap.project(55.65, -21.232, 1100.0);
    assert!((c1 - c2).hypot(r1 - r2) < 1e-9);
}

/// RPC00A puts `xyz` before the squares. Evaluate the A-ordered file's coefficients with
/// the RPC00A monomials written out here, and compare with our reading of the file.
#[test]
fn rpc00a_is_remapped_to_rpc00b() {
    let a_file = read_rpc(&fixture("dg_img_02_rpc00a.xml")).expect("RPC00A file");
    let b_file = read_rpc(&fixture("dg_img_02.xml")).expect("RPC00B file");
    assert_eq!(a_file, b_file);
    assert_ne!(
        a_file.line_num[7], a_file.line_num[10],
        "fixture must distinguish the orders"
    );

    let text = std::fs::read_to_string(fixture("dg_img_02_rpc00a.xml")).expect("fixture");
    let list = |tag: &str| -> Vec<f64> {
        let start = text.find(&format!("<{tag}>")).expect("tag") + tag.len() + 2;
        let end = text[start..].find('<').expect("end") + start;
        text[start..end]
            .split_whitespace()
            .map(|v| v.parse().expect("number"))
            .collect()
    };
    let a_terms = |x: f64, y: f64, z: f64| -> [f64; 20] {
        [
            1.0,
            x,
            y,
            z,
            x * y,
            x * z,
            y * z,
            x * y * z,
            x * x,
            y * y,
            z * z,
            x * x * x,
            x * y * y,
            x * z * z,
            x * x * y,
            y * y * y,
            y * z * z,
            x * x * z,
            y * y * z,
            z * z * z,
        ]
    };
    let eval = |c: &[f64], t: &[f64; 20]| c.iter().zip(t).map(|(a, b)| a * b).sum::<f64>();
    let (x, y, z) = (0.3, -0.4, 0.7);
    let t = a_terms(x, y, z);
    let rpc: &Rpc = &a_file;
    let col_a = eval(&list("SAMPNUMCOEF"), &t) / eval(&list("SAMPDENCOEF"), &t) * rpc.samp_scale
        + rpc.samp_off
        + 0.5;
    let row_a = eval(&list("LINENUMCOEF"), &t) / eval(&list("LINEDENCOEF"), &t) * rpc.line_scale
        + rpc.line_off
        + 0.5;
    let (col, row) = rpc.project(
        rpc.lon_off + x * rpc.lon_scale,
        rpc.lat_off + y * rpc.lat_scale,
        rpc.height_off + z * rpc.height_scale,
    );
    assert!(
        (col - col_a).abs() < 1e-6 && (row - row_a).abs() < 1e-6,
        "{col} {row} vs {col_a} {row_a}"
    );
}

#[test]
fn vendor_xml_acquisition_metadata_is_read() {
    let dimap = read_camera(&fixture("dimap_img_01.xml")).expect("DIMAP");
    let a = &dimap.acquisition;
    assert_eq!(a.satellite.as_deref(), Some("PLEIADES 1B"));
    assert_eq!(a.datetime.as_deref(), Some("2013-06-29T06:37:22.125Z"));
    assert_eq!(a.satellite_azimuth_deg, Some(97.5));
    assert_eq!(a.satellite_elevation_deg, Some(90.0 - 12.25));
    assert_eq!(
        (a.sun_azimuth_deg, a.sun_elevation_deg),
        (Some(35.5), Some(41.75))
    );
    assert_eq!((dimap.width_px, dimap.height_px), (Some(1024), Some(1024)));

    let dg = read_camera(&fixture("dg_img_02.xml")).expect("DG");
    let a = &dg.acquisition;
    assert_eq!(a.satellite.as_deref(), Some("WV03"));
    assert_eq!(a.datetime.as_deref(), Some("2016-01-02T07:08:09.123456Z"));
    assert_eq!(
        (a.satellite_azimuth_deg, a.satellite_elevation_deg),
        (Some(250.75), Some(71.5))
    );
    assert_eq!(
        (a.sun_azimuth_deg, a.sun_elevation_deg),
        (Some(160.5), Some(38.25))
    );
}

#[test]
fn geotiff_without_acquisition_leaves_fields_absent() {
    let Some(data) = shared_data("geotiff_without_acquisition_leaves_fields_absent") else {
        return;
    };
    let camera = read_camera(&data.join("pair/img_01.tif")).expect("camera");
    assert_eq!(
        (camera.width_px, camera.height_px),
        (Some(1024), Some(1024))
    );
    assert!(camera.acquisition.sun_azimuth_deg.is_none());
    assert!(camera.acquisition.satellite_elevation_deg.is_none());
}

/// `.RPB` and `_RPC.TXT` sidecars: written by us, read by GDAL beside a plain GeoTIFF (the
/// path users hit), and read by us directly; all three must be the same camera.
#[test]
fn rpb_and_rpc_txt_sidecars_read_through_gdal() {
    use engine::camera::io::{to_rpb_text, to_rpc_txt};
    let rpc = read_rpc(&fixture("dg_img_02.xml")).expect("RPC");
    let dir = tempfile::tempdir().expect("tempdir");
    let driver = gdal::DriverManager::get_driver_by_name("GTiff").expect("GTiff");
    for (stem, sidecar, text) in [
        ("rpb", "rpb.RPB", to_rpb_text(&rpc)),
        ("txt", "txt_RPC.TXT", to_rpc_txt(&rpc)),
    ] {
        let image = dir.path().join(format!("{stem}.tif"));
        driver
            .create_with_band_type::<u8, _>(&image, 16, 16, 1)
            .expect("create GeoTIFF");
        std::fs::write(dir.path().join(sidecar), text).expect("write sidecar");
        let through_gdal = read_rpc(&image).unwrap_or_else(|e| panic!("GDAL reads {sidecar}: {e}"));
        let direct = read_rpc(&dir.path().join(sidecar)).expect("our sidecar parser");
        for (lon, lat, h) in [(55.65, -21.232, 1100.0), (55.70, -21.30, 2000.0)] {
            let a = rpc.project(lon, lat, h);
            let b = through_gdal.project(lon, lat, h);
            let c = direct.project(lon, lat, h);
            assert!(
                (a.0 - b.0).hypot(a.1 - b.1) < 1e-6,
                "{sidecar} via GDAL: {a:?} vs {b:?}"
            );
            assert!(
                (a.0 - c.0).hypot(a.1 - c.1) < 1e-9,
                "{sidecar} direct: {a:?} vs {c:?}"
            );
        }
        let p = image.to_str().expect("utf-8");
        let gdal = gdaltransform(&["-i", "-rpc", "-output_xy", p], "55.65 -21.232 1100\n");
        let (col, row) = rpc.project(55.65, -21.232, 1100.0);
        assert!((gdal[0][0] - col).hypot(gdal[0][1] - row) < PROJECTION_TOL_PX);
    }
}

/// Acquisition metadata from a JSON sidecar and a DigitalGlobe `.IMD` file beside a raster.
#[test]
fn acquisition_from_json_and_imd_sidecars() {
    use gdal::Metadata;
    let rpc = read_rpc(&fixture("dg_img_02.xml")).expect("RPC");
    let dir = tempfile::tempdir().expect("tempdir");
    let driver = gdal::DriverManager::get_driver_by_name("GTiff").expect("GTiff");
    let image = dir.path().join("scene.tif");
    {
        let mut ds = driver
            .create_with_band_type::<u8, _>(&image, 16, 16, 1)
            .expect("create GeoTIFF");
        for (k, v) in rpc.to_gdal_metadata() {
            ds.set_metadata_item(&k, &v, "RPC").expect("RPC item");
        }
    }
    std::fs::write(
        dir.path().join("scene.IMD"),
        "BEGIN_GROUP = IMAGE_1\n\tsatId = \"WV02\";\n\tfirstLineTime = 2015-05-06T07:08:09.000000Z;\n\tmeanSunAz = 150.1;\n\tmeanSunEl = 60.2;\n\tmeanSatAz = 20.3;\n\tmeanSatEl = 70.4;\nEND_GROUP = IMAGE_1\n",
    )
    .expect("IMD");
    let camera = read_camera(&image).expect("camera");
    let a = &camera.acquisition;
    assert_eq!(a.satellite.as_deref(), Some("WV02"));
    assert_eq!(a.sun_azimuth_deg, Some(150.1));
    assert_eq!(a.satellite_elevation_deg, Some(70.4));
    // a JSON sidecar wins over the IMD, field by field
    std::fs::write(
        dir.path().join("scene.tif.acquisition.json"),
        r#"{"sun_azimuth_deg": 151.5, "datetime": "2015-05-06T07:08:10Z"}"#,
    )
    .expect("json");
    let a = read_camera(&image).expect("camera").acquisition;
    assert_eq!(a.sun_azimuth_deg, Some(151.5));
    assert_eq!(a.datetime.as_deref(), Some("2015-05-06T07:08:10Z"));
    assert_eq!(a.sun_elevation_deg, Some(60.2));
    // a malformed sidecar is an error naming it
    std::fs::write(dir.path().join("scene.tif.acquisition.json"), "{ not json").expect("json");
    let err = read_camera(&image).expect_err("bad JSON");
    assert!(
        err.to_string().contains("scene.tif.acquisition.json"),
        "{err}"
    );
}

/// A Pléiades product directory: `RPC_<id>.XML` holds the camera, `DIM_<id>.XML` the raster
/// size and acquisition angles; either file gives the whole camera.
#[test]
fn dimap_product_rpc_and_dim_files_are_read_together() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rpc_text = std::fs::read_to_string(fixture("dimap_img_01.xml")).expect("fixture");
    // the RPC file of a real product carries no acquisition angles
    let start = rpc_text.find("  <Geometric_Data>").expect("block");
    let end = rpc_text.find("</Geometric_Data>").expect("block") + "</Geometric_Data>\n".len();
    let rpc_only = format!("{}{}", &rpc_text[..start], &rpc_text[end..]);
    std::fs::write(dir.path().join("RPC_PHR1B_P_TEST.XML"), rpc_only).expect("write");
    std::fs::write(
        dir.path().join("DIM_PHR1B_P_TEST.XML"),
        "<?xml version=\"1.0\"?><Dimap_Document><Raster_Data><Raster_Dimensions><NROWS>40000</NROWS><NCOLS>38582</NCOLS></Raster_Dimensions></Raster_Data>\
         <Geometric_Data><Use_Area><Located_Geometric_Values><TIME>2013-06-29T06:37:22.5Z</TIME>\
         <Acquisition_Angles><AZIMUTH_ANGLE>180.25</AZIMUTH_ANGLE><INCIDENCE_ANGLE>10.5</INCIDENCE_ANGLE></Acquisition_Angles>\
         <Solar_Incidences><SUN_AZIMUTH>33.0</SUN_AZIMUTH><SUN_ELEVATION>44.0</SUN_ELEVATION></Solar_Incidences>\
         </Located_Geometric_Values></Use_Area></Geometric_Data></Dimap_Document>",
    )
    .expect("write");
    let reference = read_rpc(&fixture("dimap_img_01.xml")).expect("fixture RPC");
    for name in ["RPC_PHR1B_P_TEST.XML", "DIM_PHR1B_P_TEST.XML"] {
        let camera = read_camera(&dir.path().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(camera.rpc, reference, "{name}");
        assert_eq!(
            (camera.width_px, camera.height_px),
            (Some(38582), Some(40000)),
            "{name}"
        );
        let a = &camera.acquisition;
        assert_eq!(
            a.datetime.as_deref(),
            Some("2013-06-29T06:37:22.5Z"),
            "{name}"
        );
        assert_eq!(a.satellite_azimuth_deg, Some(180.25), "{name}");
        assert_eq!(a.satellite_elevation_deg, Some(79.5), "{name}");
        assert_eq!(
            (a.sun_azimuth_deg, a.sun_elevation_deg),
            (Some(33.0), Some(44.0)),
            "{name}"
        );
    }
}
