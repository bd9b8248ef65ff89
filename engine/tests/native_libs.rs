//! The heavy native dependencies are really linked and work: libtorch, GDAL, PROJ.

#[cfg(feature = "gis")]
use std::path::{Path, PathBuf};

#[cfg(feature = "net")]
#[test]
fn libtorch_conv3d_forward_on_cpu() {
    use tch::{nn, nn::Module, Device, Kind, Tensor};
    let vs = nn::VarStore::new(Device::Cpu);
    let conv = nn::conv3d(
        vs.root(),
        1,
        4,
        3,
        nn::ConvConfig {
            padding: 1,
            ..Default::default()
        },
    );
    let input = Tensor::ones([1, 1, 6, 8, 10], (Kind::Float, Device::Cpu));
    let output = conv.forward(&input);
    assert_eq!(output.size(), vec![1, 4, 6, 8, 10]);
    // Inside the volume every output is bias + sum of the 27 weights of that channel.
    let weights = conv
        .ws
        .sum_dim_intlist([1i64, 2, 3, 4].as_slice(), false, Kind::Float);
    let bias = conv.bs.as_ref().expect("conv3d has a bias");
    let expected = &weights + bias;
    let centre = output.select(2, 3).select(2, 4).select(2, 5).squeeze_dim(0);
    let max_diff = (centre - expected).abs().max().double_value(&[]);
    assert!(max_diff < 1e-5, "conv3d centre values off by {max_diff}");
}

#[cfg(feature = "net")]
#[test]
fn libtorch_version_is_the_pinned_one() {
    assert!(
        engine::versions::LIBTORCH_BUILT.starts_with("2.11.0"),
        "built against libtorch {}",
        engine::versions::LIBTORCH_BUILT
    );
}

#[cfg(feature = "gis")]
fn write_tiff_with_rpc(path: &Path) {
    use gdal::{DriverManager, Metadata};
    let driver = DriverManager::get_driver_by_name("GTiff").expect("GTiff driver");
    let mut ds = driver
        .create_with_band_type::<u16, _>(path, 16, 16, 1)
        .expect("create test tiff");
    let rpc = [
        ("LINE_OFF", "512"),
        ("SAMP_OFF", "512"),
        ("LAT_OFF", "-21.0"),
        ("LONG_OFF", "55.5"),
        ("HEIGHT_OFF", "100"),
        ("LINE_SCALE", "512"),
        ("SAMP_SCALE", "512"),
        ("LAT_SCALE", "0.01"),
        ("LONG_SCALE", "0.01"),
        ("HEIGHT_SCALE", "500"),
        ("LINE_NUM_COEFF", "0 0 -1 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"),
        ("LINE_DEN_COEFF", "1 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"),
        ("SAMP_NUM_COEFF", "0 1 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"),
        ("SAMP_DEN_COEFF", "1 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"),
    ];
    for (key, value) in rpc {
        ds.set_metadata_item(key, value, "RPC")
            .expect("set RPC item");
    }
}

#[cfg(feature = "gis")]
#[test]
fn gdal_reads_the_rpc_metadata_domain_of_a_geotiff() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rpc.tif");
    write_tiff_with_rpc(&path);
    let items = engine::gis::read_metadata_domain(&path, "RPC").expect("read RPC domain");
    let get = |k: &str| {
        items
            .iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.trim().to_string())
    };
    assert_eq!(
        get("LINE_OFF").as_deref().map(str::parse::<f64>),
        Some(Ok(512.0))
    );
    assert_eq!(
        get("LAT_SCALE").as_deref().map(str::parse::<f64>),
        Some(Ok(0.01))
    );
    let samp_num = get("SAMP_NUM_COEFF").expect("SAMP_NUM_COEFF present");
    assert_eq!(samp_num.split_whitespace().count(), 20);
}

#[cfg(feature = "gis")]
fn shared_pair_image() -> Option<PathBuf> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/pleiades-s2p/pair/img_01.tif");
    path.exists().then_some(path)
}

#[cfg(feature = "gis")]
#[test]
fn gdal_reads_the_rpc_of_a_real_pleiades_image() {
    let Some(path) = shared_pair_image() else {
        eprintln!("SKIP: ../shared/data/pleiades-s2p absent (a fresh clone): real-image RPC check not run");
        return;
    };
    let items = engine::gis::read_metadata_domain(&path, "RPC").expect("read RPC domain");
    assert!(
        items.len() >= 14,
        "only {} RPC items in {}",
        items.len(),
        path.display()
    );
    let lat_off: f64 = items
        .iter()
        .find(|(k, _)| k == "LAT_OFF")
        .unwrap()
        .1
        .trim()
        .parse()
        .unwrap();
    assert!(
        (-22.0..-20.0).contains(&lat_off),
        "Réunion latitude expected, got {lat_off}"
    );
}

#[cfg(feature = "gis")]
#[test]
fn proj_transform_agrees_with_gdal_osr() {
    use gdal::spatial_ref::{AxisMappingStrategy, CoordTransform, SpatialRef};
    let ours = engine::gis::CrsTransform::new("EPSG:4326", "EPSG:32740").unwrap();
    let (lon, lat) = (55.45, -21.05);
    let (e, n) = ours.apply(lon, lat).unwrap();

    let mut wgs84 = SpatialRef::from_epsg(4326).unwrap();
    wgs84.set_axis_mapping_strategy(AxisMappingStrategy::TraditionalGisOrder);
    let mut utm = SpatialRef::from_epsg(32740).unwrap();
    utm.set_axis_mapping_strategy(AxisMappingStrategy::TraditionalGisOrder);
    let osr = CoordTransform::new(&wgs84, &utm).unwrap();
    let (mut xs, mut ys, mut zs) = ([lon], [lat], [0.0]);
    osr.transform_coords(&mut xs, &mut ys, &mut zs).unwrap();
    assert!(
        (e - xs[0]).abs() < 1e-6 && (n - ys[0]).abs() < 1e-6,
        "proj ({e}, {n}) vs OSR ({}, {})",
        xs[0],
        ys[0]
    );
    assert!(
        (e - 338_000.0).abs() < 10_000.0 && (n - 7_671_000.0).abs() < 10_000.0,
        "UTM 40S coords implausible: {e} {n}"
    );
}

#[cfg(feature = "gis")]
#[test]
fn runtime_versions_are_debians() {
    let v = engine::versions::native_versions();
    assert_eq!(v.gdal.as_deref(), Some("3.6.2"));
    assert!(
        v.proj.as_deref().is_some_and(|p| p.starts_with("9.1")),
        "PROJ {:?}",
        v.proj
    );
}
