//! Property test: project∘localise is the identity (< 1e-6 px) on random points across the
//! whole validity box, for a synthetic RPC and for the real Pléiades RPCs.

mod camera_common;

use camera_common::{shared_data, Rng, IMAGES};
use engine::camera::{read_rpc, Rpc};

/// A rational camera with every term in use (input data, not an expected result).
fn synthetic_rpc() -> Rpc {
    let mut samp_num = [0.0; 20];
    let mut line_num = [0.0; 20];
    let mut samp_den = [0.0; 20];
    let mut line_den = [0.0; 20];
    for k in 0..20 {
        let s = 1.0 / (1 + k * k) as f64;
        samp_num[k] = 2e-3 * s * if k % 2 == 0 { 1.0 } else { -1.0 };
        line_num[k] = -1.5e-3 * s;
        samp_den[k] = 1e-3 * s;
        line_den[k] = -8e-4 * s * if k % 3 == 0 { 1.0 } else { -1.0 };
    }
    samp_num[1] = 1.02;
    samp_num[2] = 0.05;
    samp_num[3] = 0.2;
    line_num[1] = -0.03;
    line_num[2] = -0.98;
    line_num[3] = 0.1;
    samp_den[0] = 1.0;
    line_den[0] = 1.0;
    Rpc {
        line_num,
        line_den,
        samp_num,
        samp_den,
        line_off: 20000.0,
        line_scale: 20000.0,
        samp_off: 17500.0,
        samp_scale: 17500.0,
        lat_off: 43.3,
        lat_scale: 0.1,
        lon_off: 5.4,
        lon_scale: 0.12,
        height_off: 200.0,
        height_scale: 500.0,
    }
}

/// Max reprojection error (px) of project∘localise over `n` random points of the box.
fn round_trip_max_px(rpc: &Rpc, n: usize, seed: u64) -> f64 {
    let v = rpc.validity();
    let mut rng = Rng::new(seed);
    let mut worst = 0.0f64;
    for _ in 0..n {
        let lon = rng.uniform(v.lon_min_deg, v.lon_max_deg);
        let lat = rng.uniform(v.lat_min_deg, v.lat_max_deg);
        let h = rng.uniform(v.h_min_m, v.h_max_m);
        let (col, row) = rpc.project(lon, lat, h);
        let (lon2, lat2) = rpc
            .localize(col, row, h)
            .unwrap_or_else(|e| panic!("localise ({col}, {row}, {h}) from ({lon}, {lat}): {e}"));
        let (col2, row2) = rpc.project(lon2, lat2, h);
        worst = worst.max((col2 - col).hypot(row2 - row));
        // Localisation must also recover the ground point (the RPC is invertible here).
        assert!(
            (lon2 - lon).abs() < 1e-9 && (lat2 - lat).abs() < 1e-9,
            "({lon}, {lat}) → ({lon2}, {lat2})"
        );
    }
    worst
}

#[test]
fn round_trip_synthetic_rpc_whole_box() {
    let worst = round_trip_max_px(&synthetic_rpc(), 20_000, 1);
    assert!(worst < 1e-6, "max round-trip error {worst:e} px");
}

#[test]
fn round_trip_real_pleiades_rpcs_whole_box() {
    let Some(data) = shared_data("round_trip_real_pleiades_rpcs_whole_box") else {
        return;
    };
    for (i, image) in IMAGES.iter().enumerate() {
        let rpc = read_rpc(&data.join(image)).expect("RPC of a Pléiades crop");
        let worst = round_trip_max_px(&rpc, 5_000, 100 + i as u64);
        eprintln!("{image}: max project∘localise error {worst:.2e} px");
        assert!(worst < 1e-6, "{image}: max round-trip error {worst:e} px");
    }
}

#[test]
fn project_many_equals_project() {
    let rpc = synthetic_rpc();
    let v = rpc.validity();
    let mut rng = Rng::new(7);
    let n = 1003; // not a multiple of the lane count
    let lon: Vec<f64> = (0..n)
        .map(|_| rng.uniform(v.lon_min_deg, v.lon_max_deg))
        .collect();
    let lat: Vec<f64> = (0..n)
        .map(|_| rng.uniform(v.lat_min_deg, v.lat_max_deg))
        .collect();
    let h: Vec<f64> = (0..n).map(|_| rng.uniform(v.h_min_m, v.h_max_m)).collect();
    let mut col = vec![0.0; n];
    let mut row = vec![0.0; n];
    rpc.project_many(&lon, &lat, &h, &mut col, &mut row);
    for i in 0..n {
        let (c, r) = rpc.project(lon[i], lat[i], h[i]);
        assert!(
            (c - col[i]).abs() < 1e-8 && (r - row[i]).abs() < 1e-8,
            "{i}: {c} {r} vs {} {}",
            col[i],
            row[i]
        );
    }
}

#[test]
fn gdal_metadata_round_trip_is_exact() {
    let rpc = synthetic_rpc();
    let back = Rpc::from_gdal_metadata(&rpc.to_gdal_metadata()).expect("parse own metadata");
    assert_eq!(back, rpc);
}

#[test]
fn cropped_scaled_rpc_composes_exactly() {
    let rpc = synthetic_rpc();
    let (c0, r0, s) = (1234.0, 567.0, 2.0);
    let crop = rpc.cropped_scaled(c0, r0, s);
    let mut rng = Rng::new(9);
    let v = rpc.validity();
    for _ in 0..1000 {
        let (lon, lat, h) = (
            rng.uniform(v.lon_min_deg, v.lon_max_deg),
            rng.uniform(v.lat_min_deg, v.lat_max_deg),
            rng.uniform(v.h_min_m, v.h_max_m),
        );
        let (c, r) = rpc.project(lon, lat, h);
        let (c2, r2) = crop.project(lon, lat, h);
        assert!(((c - c0) / s - c2).abs() < 1e-7 && ((r - r0) / s - r2).abs() < 1e-7);
    }
}
