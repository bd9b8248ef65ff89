use std::path::PathBuf;

use super::*;
use crate::gis::CrsTransform;
use crate::matching::sgm::{SgmConfig, SgmMatcher};
use crate::matching::{DisparityRange, Matcher};
use crate::sim::write::{write_geotiff, Georef};
use crate::sim::{write_scene, Scene, SceneConfig};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// A constant-disparity toy pair: `d` everywhere inside a band of rows, NaN elsewhere.
fn toy_pair(width: usize, height: usize, d: f32, valid_rows: usize) -> PairGroundTruth {
    let mut sparse = Image::filled(width, height, f32::NAN);
    for y in 0..valid_rows.min(height) {
        for x in 0..width {
            sparse.data[y * width + x] = d;
        }
    }
    let ramp = Image {
        width,
        height,
        data: (0..width * height).map(|i| (i % width) as f32).collect(),
    };
    PairGroundTruth {
        reference_name: "a".into(),
        target_name: "b".into(),
        pair: RectifiedPair {
            reference: ramp.clone(),
            target: ramp,
            reference_mask: Image::filled(width, height, true),
            target_mask: Image::filled(width, height, true),
        },
        transforms: RectifyingTransforms {
            reference: crate::rectify::Affine2::IDENTITY,
            target: crate::rectify::Affine2::IDENTITY,
            width,
            height,
            disparity: DisparityRange {
                min_px: -20,
                max_px: 20,
            },
            epipolar_residual_px: 0.0,
        },
        dense: sparse.clone(),
        sparse_flipped: Image {
            width,
            height,
            data: sparse.data.iter().map(|v| -v).collect(),
        },
        dense_flipped: Image {
            width,
            height,
            data: sparse.data.iter().map(|v| -v).collect(),
        },
        sparse,
        stats: PairStats::default(),
    }
}

fn small_options() -> GtOptions {
    GtOptions {
        window_height_px: 16,
        window_width_px: 32,
        step_px: 8,
        ..GtOptions::default()
    }
}

#[test]
fn sign_rules_keep_shift_flip_or_discard() {
    assert_eq!(sign_shift(0.0, 10.0), Some(0));
    assert_eq!(sign_shift(3.2, 10.0), Some(0));
    assert_eq!(sign_shift(-3.2, 10.0), Some(4));
    assert_eq!(sign_shift(-9.9, 10.0), Some(10));
    assert_eq!(sign_shift(-10.0, 10.0), None);
    let opts = small_options();
    // Canonical.
    let gt = toy_pair(64, 32, 2.5, 32);
    let (action, density, crops) = cut_window(&gt, 0, 0, &opts);
    assert_eq!(action, WindowAction::Canonical);
    assert!((density - 1.0).abs() < 1e-12);
    assert!(crops.is_some_and(|c| c.sparse.data.iter().all(|&d| d == 2.5)));
    // Slightly negative: the target is cut 4 columns to the right, disparities + 4.
    let gt = toy_pair(64, 32, -3.5, 32);
    let (action, _, crops) = cut_window(&gt, 8, 0, &opts);
    assert_eq!(action, WindowAction::Shifted { shift_px: 4 });
    let c = crops.expect("kept");
    assert!(c.sparse.data.iter().all(|&d| d == 0.5));
    assert_eq!(c.target.data[0], 12.0, "target column 8 + 4");
    assert_eq!(c.reference.data[0], 8.0);
    // The shifted crop must stay inside the grid (32 + 4 + 32 > 64), else the flipped pair
    // (d = +3.5) is used.
    let (action, _, _) = cut_window(&gt, 32, 0, &opts);
    assert_eq!(action, WindowAction::Flipped { shift_px: 0 });
    // Strongly negative: the flipped pair has +15.
    let gt = toy_pair(64, 32, -15.0, 32);
    let (action, _, crops) = cut_window(&gt, 0, 0, &opts);
    assert_eq!(action, WindowAction::Flipped { shift_px: 0 });
    assert!(crops.is_some_and(|c| c.sparse.data.iter().all(|&d| d == 15.0)));
}

#[test]
fn windows_can_be_shifted_down_to_a_lowest_disparity() {
    let opts = GtOptions {
        lowest_window_disparity_px: Some(2.0),
        ..small_options()
    };
    // d = 20.5 at x0 = 24: the target is cut 18 columns to the left, disparities − 18.
    let gt = toy_pair(64, 32, 20.5, 32);
    let (action, _, crops) = cut_window(&gt, 24, 0, &opts);
    assert_eq!(action, WindowAction::Shifted { shift_px: -18 });
    let c = crops.expect("kept");
    assert!(c.sparse.data.iter().all(|&d| d == 2.5));
    assert_eq!(c.target.data[0], 6.0, "target column 24 − 18");
    // Near the left edge the shift stops at the grid: x0 = 8 allows 8 columns only.
    let (action, _, crops) = cut_window(&gt, 8, 0, &opts);
    assert_eq!(action, WindowAction::Shifted { shift_px: -8 });
    assert!(crops.is_some_and(|c| c.sparse.data.iter().all(|&d| d == 12.5)));
    // Negative windows are shifted up to the same lowest disparity.
    let gt = toy_pair(64, 32, -3.5, 32);
    let (action, _, crops) = cut_window(&gt, 8, 0, &opts);
    assert_eq!(action, WindowAction::Shifted { shift_px: 6 });
    assert!(crops.is_some_and(|c| c.sparse.data.iter().all(|&d| d == 2.5)));
}

#[test]
fn mixed_sign_window_is_discarded_and_sparse_windows_are_dropped() {
    let opts = small_options();
    let mut gt = toy_pair(64, 32, -15.0, 32);
    // Both views strongly negative somewhere: d ∈ {−15, +15}.
    for y in 0..32 {
        gt.sparse.data[y * 64 + 3] = 15.0;
        gt.sparse_flipped.data[y * 64 + 3] = -15.0;
    }
    let (action, _, crops) = cut_window(&gt, 0, 0, &opts);
    assert_eq!(action, WindowAction::DiscardedNegative);
    assert!(crops.is_none());
    // 6 of 16 rows valid: 37.5 % < 40 %.
    let gt = toy_pair(64, 16, 1.0, 6);
    let (action, density, _) = cut_window(&gt, 0, 0, &opts);
    assert_eq!(action, WindowAction::DiscardedDensity);
    assert!((density - 6.0 / 16.0).abs() < 1e-12);
    // 7 of 16 rows: 43.75 % kept.
    let gt = toy_pair(64, 16, 1.0, 7);
    assert_eq!(cut_window(&gt, 0, 0, &opts).0, WindowAction::Canonical);
}

#[test]
fn windows_slide_with_the_step() {
    let opts = small_options();
    let origins = window_origins(64, 33, &opts);
    // x: 0, 8, 16, 24, 32; y: 0, 8, 16.
    assert_eq!(origins.len(), 15);
    assert_eq!(origins.last(), Some(&(32, 16)));
    assert!(window_origins(31, 64, &opts).is_empty());
}

#[test]
fn dense_fill_interpolates_gaps_bilinearly_and_never_extrapolates() {
    let (w, h) = (9, 9);
    let mut sparse = Image::filled(w, h, f32::NAN);
    // Samples of the plane d = x + 2y on every 4th row and column.
    for y in (0..h).step_by(4) {
        for x in (0..w).step_by(4) {
            sparse.data[y * w + x] = (x + 2 * y) as f32;
        }
    }
    let dense = dense_disparity(&sparse, 8);
    for y in 0..h {
        for x in 0..w {
            let v = dense.data[y * w + x];
            let on_line = x % 4 == 0 || y % 4 == 0;
            if on_line {
                assert!((v - (x + 2 * y) as f32).abs() < 1e-4, "({x},{y}) = {v}");
            } else {
                assert!(
                    v.is_nan(),
                    "interior cells of a cell have no row/column pair"
                );
            }
        }
    }
    // Gaps longer than the limit stay empty; nothing is extrapolated past the last sample.
    let mut row = Image::filled(12, 1, f32::NAN);
    row.data[0] = 0.0;
    row.data[5] = 5.0;
    let dense = dense_disparity(&row, 3);
    assert!(dense.data[2].is_nan());
    let dense = dense_disparity(&row, 4);
    assert!((dense.data[2] - 2.0).abs() < 1e-6);
    assert!(dense.data[6].is_nan());
}

#[test]
fn occlusion_filter_removes_points_under_a_dilated_roof() {
    // A roof at 10 m covers x ∈ [4, 8]; ground points at 0 m interleave with it (sparse
    // roof: every other pixel) and outside it.
    let mut points = Vec::new();
    for x in 0..16 {
        let roof = (4..=8).contains(&x);
        if roof && x % 2 == 0 {
            points.push((x as f64, 10.0));
        }
        if !roof || x % 2 == 1 {
            points.push((x as f64, 0.0));
        }
    }
    let points: Vec<ProjectedPoint> = points
        .into_iter()
        .map(|(x, h)| ProjectedPoint {
            x_ref: x,
            y_ref: 0.0,
            x_tgt: x - 1.0,
            y_tgt: 0.0,
            h_m: h,
        })
        .collect();
    let keep = visible_points(&points, &[], View::Reference, 16, 1, 1, 1.0);
    for (p, k) in points.iter().zip(&keep) {
        let near_roof = (3.0..=9.0).contains(&p.x_ref);
        assert_eq!(*k, p.h_m > 5.0 || !near_roof, "{p:?}");
    }
    // A 0.8 m step stays within the 1 m tolerance.
    let step = [
        ProjectedPoint {
            x_ref: 0.0,
            y_ref: 0.0,
            x_tgt: 0.0,
            y_tgt: 0.0,
            h_m: 0.8,
        },
        ProjectedPoint {
            x_ref: 1.0,
            y_ref: 0.0,
            x_tgt: 0.0,
            y_tgt: 0.0,
            h_m: 0.0,
        },
    ];
    assert_eq!(
        visible_points(&step, &[], View::Reference, 4, 1, 1, 1.0),
        [true, true]
    );
}

/// The sim scene used by the accuracy tests, written once per test (2 cores: small).
fn sim_scene(dir: &Path) -> Scene {
    let config = SceneConfig {
        seed: 7,
        views: 3,
        size_px: 320,
        gsd_m: 0.5,
        ..SceneConfig::default()
    };
    let scene = Scene::new(config).expect("scene");
    write_scene(&scene, dir, false, &mut |_| {}).expect("write scene");
    scene
}

/// The scene written in `dir`, its truth DSM as LiDAR and its views as input images.
fn sim_scene_with_lidar(dir: &Path) -> (Scene, Lidar, Vec<InputImage>) {
    let scene = sim_scene(dir);
    let lidar = read_lidar(&dir.join("truth_dsm.tif")).expect("lidar");
    let paths: Vec<PathBuf> = scene.views.iter().map(|v| dir.join(&v.file)).collect();
    let images = dsm::open_images(&paths).expect("images");
    (scene, lidar, images)
}

/// First hit of the ray through `(col, row)` of view `k` with the truth surface (local m).
fn ray_hit(scene: &Scene, k: usize, col: f64, row: f64, h_top: f64) -> Option<[f64; 3]> {
    let sensor = &scene.views[k].sensor;
    let (o, d) = sensor.ray(col, row);
    let truth = scene.truth();
    let at = |t: f64| [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
    let below = |p: [f64; 3]| {
        truth
            .height_at_local(p[0], p[1])
            .is_some_and(|z| p[2] <= z as f64)
    };
    let mut t = (h_top - o[2]) / d[2];
    let step = 0.05;
    for _ in 0..4000 {
        let next = t + step;
        if below(at(next)) {
            let (mut lo, mut hi) = (t, next);
            for _ in 0..20 {
                let mid = 0.5 * (lo + hi);
                if below(at(mid)) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return Some(at(hi));
        }
        t = next;
    }
    None
}

/// Whether local point `p` is hidden from view `k` by the truth surface (marching towards
/// the satellite, 0.5 m above the point to ignore its own cell).
fn hidden(scene: &Scene, k: usize, p: [f64; 3], h_top: f64) -> bool {
    let sensor = &scene.views[k].sensor;
    let (col, row) = sensor.project_local(p);
    let (_, d) = sensor.ray(col, row);
    let truth = scene.truth();
    let mut t = 0.0;
    loop {
        t += 0.1;
        let q = [p[0] - t * d[0], p[1] - t * d[1], p[2] + 0.5 - t * d[2]];
        if q[2] > h_top {
            return false;
        }
        if truth
            .height_at_local(q[0], q[1])
            .is_some_and(|z| z as f64 > q[2])
        {
            return true;
        }
    }
}

fn view_index(scene: &Scene, name: &str) -> usize {
    scene
        .views
        .iter()
        .position(|v| v.file == name)
        .expect("view file")
}

#[test]
fn sim_ground_truth_matches_exact_disparity_and_drops_hidden_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (scene, lidar, images) = sim_scene_with_lidar(dir.path());
    let options = GtOptions::default();
    let pairs = select_gt_pairs(&lidar, &images, &options).expect("pairs");
    assert!(!pairs.is_empty());
    let pair = &pairs[0];
    let (ir, it) = (pair.reference, pair.target);
    let gt = pair_ground_truth(&lidar, &images[ir], &images[it], &options).expect("gt");
    let (kr, kt) = (
        view_index(&scene, &images[ir].name),
        view_index(&scene, &images[it].name),
    );
    let h_top = lidar.h_m.iter().copied().fold(f64::MIN, f64::max) + 1.0;
    let t = &gt.transforms;
    let inv_ref = t.reference.inverse().expect("invertible");
    // Exact disparity of each reference pixel with ground truth: ray cast of the pixel into
    // the truth surface with the sim's exact sensor, then the exact target projection.
    let mut errors = Vec::new();
    let (w, h) = (gt.sparse.width, gt.sparse.height);
    for y in (0..h).step_by(2) {
        for x in (0..w).step_by(2) {
            let d = gt.sparse.data[y * w + x];
            if !d.is_finite() {
                continue;
            }
            let (col, row) = inv_ref.apply(x as f64, y as f64);
            let Some(p) = ray_hit(&scene, kr, col, row, h_top) else {
                continue;
            };
            if hidden(&scene, kt, p, h_top) {
                continue;
            }
            let (c2, r2) = scene.views[kt].sensor.project_local(p);
            let (xt, _) = t.target.apply(c2, r2);
            errors.push((d as f64 - (x as f64 - xt)).abs());
        }
    }
    assert!(errors.len() > 1000, "{} pixels compared", errors.len());
    let med = median(errors.clone());
    let within_half = errors.iter().filter(|&&e| e < 0.5).count() as f64 / errors.len() as f64;
    eprintln!(
        "sim: {} pixels, median |error| {med:.4} px, {:.1} % within 0.5 px; stats {:?}",
        errors.len(),
        100.0 * within_half,
        gt.stats
    );
    assert!(med < 0.1, "median |error| {med} px");

    // Occlusion filter: hidden points determined by marching through the truth surface.
    let to_utm = CrsTransform::new("EPSG:4326", &scene.frame.crs()).expect("proj");
    let walls = occluders(&lidar, &images[ir].rpc, &images[it].rpc, t, &options);
    let lidar = lidar.seen_by(&[&images[ir], &images[it]], 2);
    let points = project_points(&lidar, &images[ir].rpc, &images[it].rpc, t);
    assert_eq!(points.len(), lidar.len());
    let keep = visible_points(
        &points,
        &walls,
        View::Reference,
        w,
        h,
        options.dilation_px,
        options.occlusion_tolerance_m,
    );
    let (mut hidden_n, mut hidden_kept, mut visible_n, mut visible_dropped) = (0, 0, 0, 0);
    for i in (0..lidar.len()).step_by(3) {
        let (e, n) = to_utm
            .apply(lidar.lon_deg[i], lidar.lat_deg[i])
            .expect("utm");
        let (x, y) = scene.to_local(e, n);
        if hidden(&scene, kr, [x, y, lidar.h_m[i]], h_top) {
            hidden_n += 1;
            hidden_kept += keep[i] as usize;
        } else {
            visible_n += 1;
            visible_dropped += !keep[i] as usize;
        }
    }
    let survive = hidden_kept as f64 / hidden_n.max(1) as f64;
    eprintln!(
        "sim occlusion: {hidden_n} hidden points, {:.2} % survive; {visible_n} visible, {:.2} % removed",
        100.0 * survive,
        100.0 * visible_dropped as f64 / visible_n.max(1) as f64
    );
    assert!(
        hidden_n > 200,
        "the scene must hide some ground ({hidden_n})"
    );
    assert!(
        survive < 0.02,
        "{:.2} % of hidden points survive",
        100.0 * survive
    );

    // A LiDAR raster 20 km away: a clear error naming the raster.
    let truth = scene.truth();
    let mut far = scene.truth_geotransform();
    far[0] += 20_000.0;
    let far_path = dir.path().join("far_lidar.tif");
    write_geotiff(
        &far_path,
        &truth.dsm_m,
        Some(&Georef {
            geotransform: far,
            epsg: scene.frame.epsg,
        }),
        None,
        &[],
        &[],
    )
    .expect("write far lidar");
    let far_lidar = read_lidar(&far_path).expect("read far lidar");
    let err = select_gt_pairs(&far_lidar, &images, &options).expect_err("no overlap");
    let text = err.to_string();
    assert!(matches!(err, GtError::NoOverlap { .. }), "{text}");
    assert!(
        text.contains("far_lidar.tif") && text.contains("does not overlap"),
        "{text}"
    );
}

fn pleiades_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("DSMTILES_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/pleiades-s2p")
        });
    dir.join("pair/s2p_dsm.tif").exists().then_some(dir)
}

#[test]
fn pleiades_windows_agree_with_sgm_on_the_same_rectified_pair() {
    let Some(dir) = pleiades_dir() else {
        eprintln!("SKIP: Pléiades data (pair/s2p_dsm.tif) not found; set DSMTILES_SHARED_DATA");
        return;
    };
    let lidar = read_lidar(&dir.join("pair/s2p_dsm.tif")).expect("lidar");
    let paths = vec![dir.join("pair/img_01.tif"), dir.join("pair/img_02.tif")];
    let images = dsm::open_images(&paths).expect("images");
    let options = GtOptions::default();
    let pairs = select_gt_pairs(&lidar, &images, &options).expect("pairs");
    let pair = pairs.first().expect("a usable pair");
    let gt = pair_ground_truth(
        &lidar,
        &images[pair.reference],
        &images[pair.target],
        &options,
    )
    .expect("gt");
    let sgm = SgmMatcher::new(SgmConfig::default());
    let map = sgm
        .match_pair(&gt.pair, gt.transforms.disparity)
        .expect("sgm");
    let mut diffs = Vec::new();
    let mut kept = 0;
    let (w, h) = (gt.sparse.width, gt.sparse.height);
    let mut seen = vec![false; w * h];
    for (x0, y0) in window_origins(w, h, &options) {
        let (action, _, _) = cut_window(&gt, x0, y0, &options);
        if !matches!(
            action,
            WindowAction::Canonical | WindowAction::Shifted { .. }
        ) {
            continue;
        }
        kept += 1;
        for y in y0..y0 + options.window_height_px {
            for x in x0..x0 + options.window_width_px {
                let i = y * w + x;
                let (g, s) = (gt.sparse.data[i], map.disparity_px.data[i]);
                if !seen[i] && g.is_finite() && s.is_finite() {
                    diffs.push((g - s) as f64);
                }
                seen[i] = true;
            }
        }
    }
    assert!(kept > 0, "no window kept");
    let abs: Vec<f64> = diffs.iter().map(|d| d.abs()).collect();
    let within1 = abs.iter().filter(|&&d| d <= 1.0).count() as f64 / abs.len() as f64;
    let med = median(diffs.clone());
    eprintln!(
        "pleiades: grid {w}×{h}, {kept} windows kept, {} pixels: median (GT − SGM) {med:.3} px, median |·| {:.3} px, {:.1} % within 1 px; stats {:?}",
        diffs.len(),
        median(abs),
        100.0 * within1,
        gt.stats
    );
    assert!(med.abs() < 0.5, "median GT − SGM {med} px");
    assert!(within1 > 0.6, "{:.1} % within 1 px", 100.0 * within1);
}

#[test]
fn written_rasters_decode_with_the_tiff_crate_as_the_training_loader_reads_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("disp.tif");
    let image = Image {
        width: 5,
        height: 3,
        data: (0..15)
            .map(|i| {
                if i % 4 == 0 {
                    f32::NAN
                } else {
                    i as f32 * 0.25
                }
            })
            .collect(),
    };
    write_f32_tiff(&path, &image).expect("write");
    let file = std::fs::File::open(&path).expect("open");
    let mut decoder = tiff::decoder::Decoder::new(std::io::BufReader::new(file)).expect("tiff");
    assert_eq!(decoder.dimensions().expect("dims"), (5, 3));
    let tiff::decoder::DecodingResult::F32(values) = decoder.read_image().expect("read") else {
        panic!("not float32");
    };
    for (a, b) in values.iter().zip(&image.data) {
        assert!(a == b || (a.is_nan() && b.is_nan()), "{a} vs {b}");
    }
}

#[test]
fn sim_pair_truth_agrees_with_ray_marching_and_with_the_lidar_ground_truth() {
    use crate::sim::pair_truth::write_pair_truth;
    let dir = tempfile::tempdir().expect("tempdir");
    let (scene, lidar, images) = sim_scene_with_lidar(dir.path());
    let options = GtOptions {
        window_height_px: 128,
        window_width_px: 256,
        ..GtOptions::default()
    };
    let out = dir.path().join("pair_truth");
    let (record, windows) =
        write_pair_truth(&scene, &images, &lidar, (0, 1), &options, &out).expect("pair truth");
    let read = |name: &str| read_f32(&out.join(&record.folder).join(name));
    let exact = read("disparity_sparse.tif");
    let stats = record.reference_grid;
    eprintln!("pair truth {record:?}");
    let lidar_gt = pair_ground_truth(&lidar, &images[0], &images[1], &options).expect("gt");
    let seen = lidar_gt
        .pair
        .reference_mask
        .data
        .iter()
        .filter(|&&v| v)
        .count();
    assert!(
        stats.with_disparity as f64 > 0.7 * seen as f64,
        "{stats:?} of {seen}"
    );
    assert!(
        stats.hidden_or_changed > 100,
        "towers hide something: {stats:?}"
    );
    assert!(stats.max_row_difference_px < 0.5, "{stats:?}");
    let (lo, hi) = exact
        .data
        .iter()
        .filter(|d| d.is_finite())
        .fold((f32::MAX, f32::MIN), |(a, b), &d| (a.min(d), b.max(d)));
    eprintln!("exact disparities {lo:.2} … {hi:.2} px");
    // The rectification's range comes from the LiDAR points both images see; the walls of a
    // tower whose top leaves one image lie beyond it, exactly.
    let range = record.transforms.disparity;
    let beyond = exact
        .data
        .iter()
        .filter(|&&d| d < range.min_px as f32 - 1.0 || d > range.max_px as f32 + 1.0)
        .count();
    let share = beyond as f64 / stats.with_disparity as f64;
    eprintln!(
        "{:.2} % beyond the rectification's range {range:?}",
        100.0 * share
    );
    assert!(share < 0.02, "{share}");

    // Independent check: brute-force marching through the truth raster.
    let h_top = lidar.h_m.iter().copied().fold(f64::MIN, f64::max) + 1.0;
    let t = &record.transforms;
    let inv_ref = t.reference.inverse().expect("invertible");
    let mut errors = Vec::new();
    for y in (0..exact.height).step_by(7) {
        for x in (0..exact.width).step_by(7) {
            let d = *exact.get(x, y);
            if !d.is_finite() {
                continue;
            }
            let (col, row) = inv_ref.apply(x as f64, y as f64);
            let Some(p) = ray_hit(&scene, 0, col, row, h_top) else {
                continue;
            };
            let (c2, r2) = scene.views[1].sensor.project_local(p);
            let (xt, _) = t.target.apply(c2, r2);
            errors.push((d as f64 - (x as f64 - xt)).abs());
        }
    }
    let med = median(errors.clone());
    let within = errors.iter().filter(|&&e| e < 0.25).count() as f64 / errors.len() as f64;
    eprintln!(
        "exact vs ray marching: {} pixels, median {med:.4} px, {:.1} % within 0.25 px",
        errors.len(),
        100.0 * within
    );
    assert!(errors.len() > 500);
    assert!(med < 0.05, "median {med} px");
    assert!(within > 0.95, "{within}");

    // The LiDAR-projected ground truth of the same rectification agrees where both exist.
    assert_eq!(lidar_gt.transforms, record.transforms, "same rectification");
    let diffs: Vec<f64> = lidar_gt
        .sparse
        .data
        .iter()
        .zip(&exact.data)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (a - b).abs() as f64)
        .collect();
    let med = median(diffs.clone());
    eprintln!(
        "exact vs LiDAR ground truth: {} pixels, median {med:.4} px",
        diffs.len()
    );
    assert!(med < 0.1, "median {med} px");
    assert!(windows.iter().any(|w| w.reference.is_some()), "{windows:?}");
}

fn read_f32(path: &Path) -> Image<f32> {
    let ds = gdal::Dataset::open(path).expect("open");
    let (w, h) = ds.raster_size();
    let band = ds.rasterband(1).expect("band");
    let buf = band
        .read_as::<f32>((0, 0), (w, h), (w, h), None)
        .expect("read");
    Image {
        width: w,
        height: h,
        data: buf.data().to_vec(),
    }
}
