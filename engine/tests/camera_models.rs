//! Affine approximation, RPC fitting and view geometry on the real Pléiades images.

mod camera_common;

use std::path::Path;

use camera_common::{read_table, shared_data};
use engine::camera::affine::{approximate_affine_in_frame, largest_affine_tile_m};
use engine::camera::view::{
    convergence_angle_deg, footprint, overlap, view_angles, view_direction_ecef,
};
use engine::camera::{approximate_affine, fit_rpc, read_rpc, AffineCamera, GroundBox, Rpc};
use engine::geodesy::{dot3, geodetic_to_ecef, lonlat_to_utm};

/// Median of the valid heights of s2p's DSM of the pair (the scene's typical height).
fn scene_height_m(data: &Path) -> f64 {
    let ds = gdal::Dataset::open(data.join("pair/s2p_dsm.tif")).expect("s2p DSM");
    let band = ds.rasterband(1).expect("band 1");
    let nodata = band.no_data_value();
    let (w, h) = ds.raster_size();
    let buf = band
        .read_as::<f64>((0, 0), (w, h), (w, h), None)
        .expect("read DSM");
    let mut v: Vec<f64> = buf
        .data()
        .iter()
        .copied()
        .filter(|x| x.is_finite() && Some(*x) != nodata)
        .collect();
    assert!(!v.is_empty(), "DSM has valid pixels");
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// ROI of pair/config.json: x=150 y=150 w=700 h=700 in img_01, centre (500, 500).
const ROI_CENTRE_PX: (f64, f64) = (500.0, 500.0);

/// The issue asks for < 0.05 px over 500 m × 500 m × [h−50, h+150]. On this pair the
/// RPCs' x·z (column–height) term alone moves pixels by ≈0.07 px over such a box, so an
/// affine camera cannot do it there (an independent numpy least-squares fit over the same
/// box gives the same 0.110 px): the 500 m residual is reported loudly and the tile shrinks
/// until the affine residual is below 0.05 px. The residual reported must be honest, and the
/// shrunk tile must meet the bound off the fitting grid too.
#[test]
fn affine_approximation_of_the_pair_over_a_500m_box() {
    let Some(data) = shared_data("affine_approximation_of_the_pair_over_a_500m_box") else {
        return;
    };
    let h = scene_height_m(&data);
    let rpc1 = read_rpc(&data.join("pair/img_01.tif")).expect("RPC 1");
    let rpc2 = read_rpc(&data.join("pair/img_02.tif")).expect("RPC 2");
    let (lon, lat) = rpc1
        .localize(ROI_CENTRE_PX.0, ROI_CENTRE_PX.1, h)
        .expect("ROI centre");
    let ground = GroundBox::around(lon, lat, h, 250.0, 250.0, -50.0, 150.0);
    for (name, rpc) in [("img_01", &rpc1), ("img_02", &rpc2)] {
        let (affine, max_px) = approximate_affine(rpc, &ground).expect("affine");
        assert_off_grid_residual_is_honest(rpc, &affine, &ground, max_px);
        let (side_m, residual_px) =
            largest_affine_tile_m(rpc, (lon, lat, h), (-50.0, 150.0), 0.05, 500.0)
                .expect("some tile meets 0.05 px");
        if max_px >= 0.05 {
            eprintln!(
                "WARNING {name}: the affine camera misses by {max_px:.4} px over a 500 m × 500 m × [h−50, h+150] \
                 tile (h = {h:.1} m): the tile size must shrink to {side_m:.0} m ({residual_px:.4} px)"
            );
        } else {
            eprintln!(
                "{name}: affine over 500 m × 500 m × [h−50, h+150] (h = {h:.1} m): {max_px:.4} px"
            );
        }
        assert!(
            residual_px < 0.05 && side_m >= 100.0,
            "{name}: {side_m} m, {residual_px} px"
        );
        // the same fit in UTM metres (PROJ) and in local ENU: lon/lat → UTM/ENU is not affine
        // at the centimetre level over 500 m (the meridians converge: ~15 mm across the tile
        // here), so the residuals differ by a few hundredths of a pixel at most
        let (epsg, _, _) = lonlat_to_utm(lon, lat).expect("PROJ");
        let utm = engine::geodesy::epsg_transform(4326, epsg).expect("PROJ");
        let to_utm = |lo: f64, la: f64, z: f64| {
            let (e, n) = utm.apply(lo, la).expect("PROJ");
            [e, n, z]
        };
        let (c_utm, _, utm_px) =
            approximate_affine_in_frame(rpc, &ground, &to_utm).expect("UTM affine");
        assert!(
            (utm_px - max_px).abs() < 0.03,
            "{name}: UTM {utm_px} vs {max_px}"
        );
        let (e, n) = utm.apply(lon, lat).expect("PROJ");
        let c = rpc.project(lon, lat, h).0;
        let c_aff = c_utm[0] * e + c_utm[1] * n + c_utm[2] * h + c_utm[3];
        assert!((c - c_aff).abs() <= utm_px, "{name}: {c} vs {c_aff}");
        let frame = engine::geodesy::EnuFrame::new(lon, lat, h);
        let to_enu = |lo: f64, la: f64, z: f64| frame.geodetic_to_enu(lo, la, z);
        let (_, _, enu_px) =
            approximate_affine_in_frame(rpc, &ground, &to_enu).expect("ENU affine");
        assert!(
            (enu_px - max_px).abs() < 0.03,
            "{name}: ENU {enu_px} vs {max_px}"
        );
        eprintln!("{name}: 500 m affine residual: lon/lat {max_px:.4} px, UTM {utm_px:.4} px, ENU {enu_px:.4} px");
        let shrunk = GroundBox::around(lon, lat, h, side_m / 2.0, side_m / 2.0, -50.0, 150.0);
        let (affine, shrunk_px) = approximate_affine(rpc, &shrunk).expect("affine");
        assert!(shrunk_px < 0.05, "{name}: {shrunk_px}");
        assert_off_grid_residual_is_honest(rpc, &affine, &shrunk, shrunk_px);
    }
}

/// Off the fitting grid the affine camera is no worse than the reported residual (+50 %).
fn assert_off_grid_residual_is_honest(
    rpc: &Rpc,
    affine: &AffineCamera,
    ground: &GroundBox,
    max_px: f64,
) {
    let mut worst = 0.0f64;
    for i in 0..7 {
        for j in 0..7 {
            for k in 0..3 {
                let t = |n: usize, of: usize| (n as f64 + 0.5) / of as f64;
                let p = (
                    ground.lon_min_deg + t(i, 7) * (ground.lon_max_deg - ground.lon_min_deg),
                    ground.lat_min_deg + t(j, 7) * (ground.lat_max_deg - ground.lat_min_deg),
                    ground.h_min_m + t(k, 3) * (ground.h_max_m - ground.h_min_m),
                );
                let (c, r) = rpc.project(p.0, p.1, p.2);
                let (ca, ra) = affine.project(p.0, p.1, p.2);
                worst = worst.max((c - ca).hypot(r - ra));
                let m = affine.matrix_lon_lat_h();
                let cm = m[0][0] * p.0 + m[0][1] * p.1 + m[0][2] * p.2 + m[0][3];
                assert!((cm - ca).abs() < 1e-6, "raw matrix agrees: {cm} vs {ca}");
            }
        }
    }
    assert!(
        worst <= max_px * 1.5 + 1e-6,
        "{worst} px off-grid vs {max_px} reported"
    );
}

/// A ground box covering a pixel window of `rpc` between two heights.
fn window_box(rpc: &Rpc, c0: f64, r0: f64, w: f64, hgt: f64, h_min: f64, h_max: f64) -> GroundBox {
    let mut b = GroundBox {
        lon_min_deg: f64::INFINITY,
        lon_max_deg: f64::NEG_INFINITY,
        lat_min_deg: f64::INFINITY,
        lat_max_deg: f64::NEG_INFINITY,
        h_min_m: h_min,
        h_max_m: h_max,
    };
    for (c, r) in [(c0, r0), (c0 + w, r0), (c0, r0 + hgt), (c0 + w, r0 + hgt)] {
        for h in [h_min, h_max] {
            let (lon, lat) = rpc.localize(c, r, h).expect("corner");
            b.lon_min_deg = b.lon_min_deg.min(lon);
            b.lon_max_deg = b.lon_max_deg.max(lon);
            b.lat_min_deg = b.lat_min_deg.min(lat);
            b.lat_max_deg = b.lat_max_deg.max(lat);
        }
    }
    b
}

#[test]
fn rpc_fit_on_a_crop_and_a_2x_downsample() {
    let Some(data) = shared_data("rpc_fit_on_a_crop_and_a_2x_downsample") else {
        return;
    };
    let h = scene_height_m(&data);
    let rpc = read_rpc(&data.join("pair/img_01.tif")).expect("RPC");
    let (h_min, h_max) = (h - 200.0, h + 300.0);

    // crop of the ROI: x=150 y=150 w=700 h=700
    let crop = |lon: f64, lat: f64, z: f64| {
        let (c, r) = rpc.project(lon, lat, z);
        (c - 150.0, r - 150.0)
    };
    let ground = window_box(&rpc, 150.0, 150.0, 700.0, 700.0, h_min, h_max);
    let (fitted, report) = fit_rpc(&crop, &ground, 700, 700).expect("fit crop");
    eprintln!("crop fit: {report:?}");
    assert!(
        report.max_residual_px < 0.01 && report.held_out_max_residual_px < 0.01,
        "{report:?}"
    );
    let exact = rpc.cropped_scaled(150.0, 150.0, 1.0);
    let (lon, lat) = rpc.localize(400.0, 600.0, h).expect("point");
    let (a, b) = (fitted.project(lon, lat, h), exact.project(lon, lat, h));
    assert!((a.0 - b.0).hypot(a.1 - b.1) < 0.01, "{a:?} vs {b:?}");

    // 2× downsample of the whole 1024² image: pixel edges scale, so c' = c / 2
    let half = |lon: f64, lat: f64, z: f64| {
        let (c, r) = rpc.project(lon, lat, z);
        (c / 2.0, r / 2.0)
    };
    let ground = window_box(&rpc, 0.0, 0.0, 1024.0, 1024.0, h_min, h_max);
    let (_, report) = fit_rpc(&half, &ground, 512, 512).expect("fit downsample");
    eprintln!("2× downsample fit: {report:?}");
    assert!(
        report.max_residual_px < 0.01 && report.held_out_max_residual_px < 0.01,
        "{report:?}"
    );
}

#[test]
fn view_angles_agree_with_rpcm_and_the_ray_is_a_ray() {
    let Some(data) = shared_data("view_angles_agree_with_rpcm_and_the_ray_is_a_ray") else {
        return;
    };
    for (image, r) in read_table("rpcm_incidence.txt") {
        let rpc = read_rpc(&data.join(&image)).expect("RPC");
        let (lon, lat, h) = (r[0], r[1], r[2]);
        let d = view_direction_ecef(&rpc, lon, lat, h).expect("direction");
        // rpcm measures the zenith against the geocentric vertical
        let p = geodetic_to_ecef(lon, lat, h);
        let n = dot3(p, p).sqrt();
        let zenith_geocentric = dot3(d, p.map(|v| v / n)).acos().to_degrees();
        assert!(
            (zenith_geocentric - r[3]).abs() < 1e-3,
            "{image}: {zenith_geocentric} vs rpcm {}",
            r[3]
        );
        let view = view_angles(&rpc, lon, lat, h).expect("angles");
        // rpcm's azimuth is from UTM grid north: compare the grid bearing of our ray, 100 m up
        let up = 100.0 / view.direction_enu[2];
        let q = [p[0] + up * d[0], p[1] + up * d[1], p[2] + up * d[2]];
        let (qlon, qlat, _) = engine::geodesy::ecef_to_geodetic(q);
        let (_, e0, n0) = lonlat_to_utm(lon, lat).expect("PROJ");
        let (_, e1, n1) = lonlat_to_utm(qlon, qlat).expect("PROJ");
        let grid_azimuth = (e1 - e0).atan2(n1 - n0).to_degrees().rem_euclid(360.0);
        let daz = (grid_azimuth - r[4] + 540.0).rem_euclid(360.0) - 180.0;
        assert!(
            daz.abs() < 1e-2,
            "{image}: grid azimuth {grid_azimuth} vs rpcm {}",
            r[4]
        );
        // and the true-north azimuth differs from it by the meridian convergence only (< 2°)
        let dtrue = (view.azimuth_deg - grid_azimuth + 540.0).rem_euclid(360.0) - 180.0;
        assert!(dtrue.abs() < 2.0, "{image}: {}", view.azimuth_deg);
        assert!(view.incidence_deg > 0.0 && view.incidence_deg < 45.0);
        eprintln!(
            "{image}: incidence {:.3}°, azimuth {:.3}°",
            view.incidence_deg, view.azimuth_deg
        );
        // points along the viewing ray all project on the same pixel
        let (c0, r0) = rpc.project(lon, lat, h);
        for t in [150.0, 800.0] {
            let q = [p[0] + t * d[0], p[1] + t * d[1], p[2] + t * d[2]];
            let (qlon, qlat, qh) = engine::geodesy::ecef_to_geodetic(q);
            let (c, rr) = rpc.project(qlon, qlat, qh);
            assert!(
                (c - c0).hypot(rr - r0) < 1e-3,
                "{image}: ray point {t} m off by {} px",
                (c - c0).hypot(rr - r0)
            );
        }
    }
}

#[test]
fn pair_convergence_footprints_and_overlap() {
    let Some(data) = shared_data("pair_convergence_footprints_and_overlap") else {
        return;
    };
    let h = scene_height_m(&data);
    let rpc1 = read_rpc(&data.join("pair/img_01.tif")).expect("RPC 1");
    let rpc2 = read_rpc(&data.join("pair/img_02.tif")).expect("RPC 2");
    let (lon, lat) = rpc1
        .localize(ROI_CENTRE_PX.0, ROI_CENTRE_PX.1, h)
        .expect("ROI centre");
    let angle = convergence_angle_deg(&rpc1, &rpc2, lon, lat, h).expect("convergence");
    // independent: the angle between the two ENU directions from view_angles
    let (v1, v2) = (
        view_angles(&rpc1, lon, lat, h).expect("v1"),
        view_angles(&rpc2, lon, lat, h).expect("v2"),
    );
    let cos = dot3(v1.direction_enu, v2.direction_enu);
    assert!((cos.acos().to_degrees() - angle).abs() < 1e-9);
    assert!(angle > 1.0 && angle < 40.0, "pair convergence {angle}°");
    eprintln!("pair convergence angle at the ROI centre: {angle:.3}°");

    let fp1 = footprint(&rpc1, 1024, 1024, h - 100.0, h + 100.0).expect("footprint 1");
    let fp2 = footprint(&rpc2, 1024, 1024, h - 100.0, h + 100.0).expect("footprint 2");
    // the ROI, localised in img_01, lies inside both footprints
    let roi: Vec<(f64, f64)> = [
        (150.0, 150.0),
        (850.0, 150.0),
        (850.0, 850.0),
        (150.0, 850.0),
    ]
    .iter()
    .map(|&(c, r)| rpc1.localize(c, r, h).expect("ROI corner"))
    .collect();
    let o1 = overlap(&fp1, &roi);
    assert!((o1.fraction_of_aoi - 1.0).abs() < 1e-9, "{o1:?}");
    // the ROI is 700 px at ~0.5 m: about 350 m × 350 m
    assert!(
        o1.aoi_m2 > 0.8 * 350.0 * 350.0 && o1.aoi_m2 < 1.5 * 350.0 * 350.0,
        "{o1:?}"
    );
    let o2 = overlap(&fp2, &roi);
    assert!(o2.fraction_of_aoi > 0.5, "{o2:?}");
    // an AOI 5 km away is not covered
    let far: Vec<(f64, f64)> = roi.iter().map(|&(x, y)| (x + 0.05, y)).collect();
    assert_eq!(overlap(&fp1, &far).fraction_of_aoi, 0.0);
}
