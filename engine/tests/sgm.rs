//! SGM matcher on synthetic rectified pairs whose disparity is known exactly: a random
//! band-limited texture seen through a piecewise-planar disparity field (a slanted
//! background at negative disparities and a fronto-parallel block in front of it).

use engine::image::Image;
use engine::matching::refine::Subpixel;
use engine::matching::sgm::SgmPaths;
use engine::matching::{
    DisparityMap, DisparityRange, MatchError, Matcher, RectifiedPair, SgmConfig, SgmMatcher,
};

/// SplitMix64: a small deterministic generator for test scenes.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A texture defined at every real (x, y): a sum of random plane waves.
struct Texture {
    waves: Vec<(f64, f64, f64, f64)>,
}

impl Texture {
    fn new(seed: u64) -> Self {
        let mut rng = Rng(seed);
        let waves = (0..64)
            .map(|_| {
                let frequency = 0.25 + 1.75 * rng.uniform(); // rad/px, below Nyquist
                let angle = std::f64::consts::TAU * rng.uniform();
                let phase = std::f64::consts::TAU * rng.uniform();
                let amplitude = 0.5 + rng.uniform();
                (
                    frequency * angle.cos(),
                    frequency * angle.sin(),
                    phase,
                    amplitude,
                )
            })
            .collect();
        Self { waves }
    }

    fn at(&self, x: f64, y: f64) -> f32 {
        let v: f64 = self
            .waves
            .iter()
            .map(|&(fx, fy, phase, a)| a * (fx * x + fy * y + phase).sin())
            .sum();
        (128.0 + 12.0 * v) as f32
    }
}

/// A rectified pair with its true disparity on the reference grid and where reference
/// pixels are visible in the target (not occluded, match inside the image).
struct Scene {
    pair: RectifiedPair,
    truth_px: Image<f32>,
    visible: Image<bool>,
    /// Distance in pixels to the nearest depth discontinuity or occlusion (capped).
    edge_distance_px: Image<u32>,
}

const W: usize = 192;
const H: usize = 128;

/// Slanted background `d = a + b·x + c·y` (negative) and a block at constant `d_block`.
struct Layout {
    background: (f64, f64, f64),
    block: (usize, usize, usize, usize), // x0, x1, y0, y1 on the reference
    block_disparity: f64,
}

fn layout() -> Layout {
    Layout {
        background: (-7.0, 0.015, 0.01),
        block: (70, 140, 30, 100),
        block_disparity: 9.0,
    }
}

fn piecewise_scene(layout: &Layout, seed: u64) -> Scene {
    let background_texture = Texture::new(seed);
    let block_texture = Texture::new(seed ^ 0x5555);
    let (a, b, c) = layout.background;
    let (bx0, bx1, by0, by1) = layout.block;
    let in_block = |x: f64, y: usize| y >= by0 && y < by1 && x >= bx0 as f64 && x < bx1 as f64;
    let mut rng = Rng(seed ^ 0xabc);
    let mut noise = || (rng.uniform() as f32 - 0.5) * 1.0;

    let mut reference = Image::filled(W, H, 0.0f32);
    let mut target = Image::filled(W, H, 0.0f32);
    let mut truth = Image::filled(W, H, 0.0f32);
    let mut visible = Image::filled(W, H, true);
    for y in 0..H {
        for x in 0..W {
            let (xf, yf) = (x as f64, y as f64);
            let (d, value) = if in_block(xf, y) {
                (layout.block_disparity, block_texture.at(xf, yf))
            } else {
                (a + b * xf + c * yf, background_texture.at(xf, yf))
            };
            *reference.get_mut(x, y) = value + noise();
            *truth.get_mut(x, y) = d as f32;
            let u = xf - d;
            let hidden_by_block = !in_block(xf, y) && in_block(u + layout.block_disparity, y);
            *visible.get_mut(x, y) = u >= 0.0 && u <= (W - 1) as f64 && !hidden_by_block;
        }
        for u in 0..W {
            let uf = u as f64;
            let xb = uf + layout.block_disparity;
            // The block is in front: it wins where it covers the target pixel.
            let value = if in_block(xb, y) {
                block_texture.at(xb, y as f64)
            } else {
                let x = (uf + a + c * y as f64) / (1.0 - b);
                background_texture.at(x, y as f64)
            };
            *target.get_mut(u, y) = value + noise();
        }
    }
    let edge_distance_px = edge_distance(&truth, &visible);
    Scene {
        pair: RectifiedPair {
            reference,
            target,
            reference_mask: Image::filled(W, H, true),
            target_mask: Image::filled(W, H, true),
        },
        truth_px: truth,
        visible,
        edge_distance_px,
    }
}

/// Chebyshev distance to the nearest pixel that is occluded or beside a jump of > 1 px.
fn edge_distance(truth: &Image<f32>, visible: &Image<bool>) -> Image<u32> {
    let (w, h) = (truth.width, truth.height);
    let mut edge = Image::filled(w, h, false);
    for y in 0..h {
        for x in 0..w {
            let d = *truth.get(x, y);
            let jump = (x + 1 < w && (truth.get(x + 1, y) - d).abs() > 1.0)
                || (y + 1 < h && (truth.get(x, y + 1) - d).abs() > 1.0);
            if jump || !visible.get(x, y) {
                *edge.get_mut(x, y) = true;
            }
        }
    }
    let cap = 8u32;
    let mut distance = Image::filled(w, h, cap);
    for y in 0..h {
        for x in 0..w {
            if !edge.get(x, y) {
                continue;
            }
            for yy in y.saturating_sub(cap as usize)..(y + cap as usize + 1).min(h) {
                for xx in x.saturating_sub(cap as usize)..(x + cap as usize + 1).min(w) {
                    let dist = (xx.abs_diff(x).max(yy.abs_diff(y))) as u32;
                    let cell = distance.get_mut(xx, yy);
                    *cell = (*cell).min(dist);
                }
            }
        }
    }
    distance
}

fn range() -> DisparityRange {
    DisparityRange {
        min_px: -16,
        max_px: 16,
    }
}

fn median(mut values: Vec<f32>) -> f32 {
    values.sort_by(f32::total_cmp);
    values[values.len() / 2]
}

/// Valid fraction and median |error| over pixels at least `margin_px` from discontinuities,
/// occlusions and the image border.
fn score(scene: &Scene, map: &DisparityMap, margin_px: u32) -> (f32, f32, usize) {
    let mut errors = Vec::new();
    let mut evaluated = 0;
    let m = margin_px as usize;
    for y in m..H - m {
        for x in m..W - m {
            if *scene.edge_distance_px.get(x, y) < margin_px {
                continue;
            }
            let u = x as f32 - scene.truth_px.get(x, y);
            if u < m as f32 || u > (W - 1 - m) as f32 {
                continue;
            }
            evaluated += 1;
            let d = *map.disparity_px.get(x, y);
            if d.is_finite() {
                errors.push((d - scene.truth_px.get(x, y)).abs());
            }
        }
    }
    let valid = errors.len() as f32 / evaluated as f32;
    (valid, median(errors), evaluated)
}

#[test]
fn recovers_a_piecewise_planar_scene_with_negative_disparities() {
    let scene = piecewise_scene(&layout(), 7);
    let matcher = SgmMatcher::default();
    assert_eq!(matcher.name(), "sgm");
    let map = matcher.match_pair(&scene.pair, range()).unwrap();
    let (valid, median_error, evaluated) = score(&scene, &map, 3);
    eprintln!("8 paths: valid {valid:.4}, median |error| {median_error:.4} px over {evaluated} px");
    assert!(evaluated > 15_000);
    assert!(valid >= 0.95, "valid fraction {valid}");
    assert!(median_error < 0.2, "median |error| {median_error}");
    // Both sides of the discontinuity are found: the block and the negative background.
    assert!((map.disparity_px.get(100, 60) - 9.0).abs() < 0.5);
    assert!((map.disparity_px.get(30, 60) - scene.truth_px.get(30, 60)).abs() < 0.5);
    // Confidence: in [0, 1], zero exactly where the disparity is missing.
    for (d, c) in map.disparity_px.data.iter().zip(&map.confidence.data) {
        assert!((0.0..=1.0).contains(c));
        if d.is_nan() {
            assert_eq!(*c, 0.0);
        }
    }
    let mean_confidence: f32 = map.confidence.data.iter().sum::<f32>() / (W * H) as f32;
    assert!(mean_confidence > 0.5, "mean confidence {mean_confidence}");
}

#[test]
fn four_paths_also_recover_the_scene() {
    let scene = piecewise_scene(&layout(), 11);
    let matcher = SgmMatcher::new(SgmConfig {
        paths: SgmPaths::Four,
        ..SgmConfig::default()
    });
    let map = matcher.match_pair(&scene.pair, range()).unwrap();
    let (valid, median_error, _) = score(&scene, &map, 3);
    eprintln!("4 paths: valid {valid:.4}, median |error| {median_error:.4} px");
    assert!(valid >= 0.9, "valid fraction {valid}");
    assert!(median_error < 0.25, "median |error| {median_error}");
}

fn constant_shift_pair(shift_px: f64, seed: u64) -> RectifiedPair {
    let texture = Texture::new(seed);
    let mut reference = Image::filled(W, H, 0.0f32);
    let mut target = Image::filled(W, H, 0.0f32);
    for y in 0..H {
        for x in 0..W {
            *reference.get_mut(x, y) = texture.at(x as f64, y as f64);
            *target.get_mut(x, y) = texture.at(x as f64 + shift_px, y as f64);
        }
    }
    RectifiedPair {
        reference,
        target,
        reference_mask: Image::filled(W, H, true),
        target_mask: Image::filled(W, H, true),
    }
}

#[test]
fn sub_pixel_disparity_of_a_non_integer_shift() {
    for shift in [3.3, -5.75, 0.5] {
        let pair = constant_shift_pair(shift, 3);
        let map = SgmMatcher::default().match_pair(&pair, range()).unwrap();
        let values: Vec<f32> = map
            .disparity_px
            .data
            .iter()
            .copied()
            .filter(|d| d.is_finite())
            .collect();
        let mean = values.iter().sum::<f32>() / values.len() as f32;
        let errors: Vec<f32> = values.iter().map(|d| (d - shift as f32).abs()).collect();
        let median_error = median(errors);
        eprintln!("shift {shift}: mean {mean:.3}, median |error| {median_error:.3}");
        assert!(values.len() > W * H * 8 / 10);
        assert!(
            (mean - shift as f32).abs() < 0.1,
            "shift {shift}: mean {mean}"
        );
        assert!(
            median_error < 0.15,
            "shift {shift}: median |error| {median_error}"
        );
    }
    // Integer disparities only: the same shift lands on whole pixels.
    let pair = constant_shift_pair(3.3, 3);
    let integer = SgmMatcher::new(SgmConfig {
        subpixel: Subpixel::Off,
        ..SgmConfig::default()
    })
    .match_pair(&pair, range())
    .unwrap();
    assert!(integer
        .disparity_px
        .data
        .iter()
        .filter(|d| d.is_finite())
        .all(|d| d.fract() == 0.0));
}

#[test]
fn left_right_check_invalidates_the_occluded_band() {
    let scene = piecewise_scene(&layout(), 5);
    let occluded: Vec<usize> = (0..W * H)
        .filter(|&i| {
            let (x, y) = (i % W, i / W);
            // occlusions beside the block, not the right border (where matches leave the image)
            !scene.visible.data[i] && x < 70 && (30..100).contains(&y)
        })
        .collect();
    assert!(occluded.len() > 500, "{} occluded pixels", occluded.len());
    let invalid_fraction = |map: &DisparityMap| {
        occluded
            .iter()
            .filter(|&&i| map.disparity_px.data[i].is_nan())
            .count() as f32
            / occluded.len() as f32
    };
    let checked = SgmMatcher::default()
        .match_pair(&scene.pair, range())
        .unwrap();
    let unchecked = SgmMatcher::new(SgmConfig {
        lr_max_diff_px: None,
        uniqueness: 0.0,
        speckle_min_region_px: 0,
        ..SgmConfig::default()
    })
    .match_pair(&scene.pair, range())
    .unwrap();
    let (with, without) = (invalid_fraction(&checked), invalid_fraction(&unchecked));
    eprintln!("occluded band invalid: {with:.3} with LR check, {without:.3} without");
    assert!(with >= 0.8, "only {with} of the occluded band is invalid");
    assert!(without < 0.2, "without checks {without} is invalid");
}

#[test]
fn masks_and_nan_pixels_are_respected() {
    let mut scene = piecewise_scene(&layout(), 9);
    let pair = &mut scene.pair;
    // reference: a masked block and a NaN block; target: a masked column band and NaNs.
    for y in 10..40 {
        for x in 10..40 {
            *pair.reference_mask.get_mut(x, y) = false;
        }
        for x in 150..170 {
            *pair.reference.get_mut(x, y) = f32::NAN;
        }
    }
    for y in 0..H {
        for u in 40..60 {
            *pair.target_mask.get_mut(u, y) = false;
        }
        if y > 90 {
            for u in 160..175 {
                *pair.target.get_mut(u, y) = f32::NAN;
            }
        }
    }
    let map = SgmMatcher::default().match_pair(pair, range()).unwrap();
    for y in 0..H {
        for x in 0..W {
            let d = *map.disparity_px.get(x, y);
            let reference_ok =
                *pair.reference_mask.get(x, y) && pair.reference.get(x, y).is_finite();
            if !reference_ok {
                assert!(d.is_nan(), "masked reference pixel ({x}, {y}) got {d}");
                assert_eq!(*map.confidence.get(x, y), 0.0);
                continue;
            }
            if d.is_nan() {
                continue;
            }
            // The integer match lands on a usable target pixel.
            let u = (x as f32 - d).round() as i64;
            let u_nearest = u.clamp(0, W as i64 - 1) as usize;
            let target_ok =
                |u: usize| *pair.target_mask.get(u, y) && pair.target.get(u, y).is_finite();
            assert!(
                target_ok(u_nearest)
                    || target_ok(u_nearest.saturating_sub(1))
                    || target_ok((u_nearest + 1).min(W - 1)),
                "({x}, {y}) d = {d} matches masked target pixel {u}"
            );
        }
    }
    // Away from masks the scene is still recovered.
    let (valid, median_error, _) = score(&scene, &map, 3);
    eprintln!("with masks: valid {valid:.3}, median |error| {median_error:.3}");
    assert!(median_error < 0.2);
}

#[test]
fn invalid_input_gets_clear_errors() {
    let scene = piecewise_scene(&layout(), 1);
    let matcher = SgmMatcher::default();
    let mut small = scene.pair.clone();
    small.target = Image::filled(W - 1, H, 0.0);
    match matcher.match_pair(&small, range()) {
        Err(e @ MatchError::SizeMismatch { .. }) => {
            assert!(e.to_string().contains(&format!("{}×{H}", W - 1)))
        }
        other => panic!("expected a size mismatch, got {other:?}"),
    }
    let empty = DisparityRange {
        min_px: 5,
        max_px: 4,
    };
    assert!(matches!(
        matcher.match_pair(&scene.pair, empty),
        Err(MatchError::EmptyRange {
            min_px: 5,
            max_px: 4
        })
    ));
    let mut bad_mask = scene.pair.clone();
    bad_mask.target_mask = Image::filled(W, H + 1, true);
    let err = matcher.match_pair(&bad_mask, range()).unwrap_err();
    assert!(err.to_string().contains("target_mask"), "{err}");
    let bad_config = SgmMatcher::new(SgmConfig {
        p1: 50,
        p2: 10,
        ..SgmConfig::default()
    });
    let err = bad_config.match_pair(&scene.pair, range()).unwrap_err();
    assert!(err.to_string().contains("p1 = 50"), "{err}");
}

/// Sizes of 4-connected regions whose neighbours differ by at most `step` px.
fn region_sizes(d: &Image<f32>, step: f32) -> Vec<usize> {
    let (w, h) = (d.width, d.height);
    let mut seen = vec![false; w * h];
    let mut sizes = Vec::new();
    for start in 0..w * h {
        if seen[start] || d.data[start].is_nan() {
            continue;
        }
        seen[start] = true;
        let mut queue = vec![start];
        let mut size = 0;
        while let Some(p) = queue.pop() {
            size += 1;
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            for (nx, ny) in [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)] {
                if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                    continue;
                }
                let q = ny as usize * w + nx as usize;
                if !seen[q] && !d.data[q].is_nan() && (d.data[q] - d.data[p]).abs() <= step {
                    seen[q] = true;
                    queue.push(q);
                }
            }
        }
        sizes.push(size);
    }
    sizes
}

#[test]
fn speckle_filter_removes_small_islands() {
    // Unrelated images: matches are noise, full of small islands.
    let mut rng = Rng(99);
    let mut noise_image = || {
        Image::from_vec(
            W,
            H,
            (0..W * H).map(|_| (rng.uniform() * 255.0) as f32).collect(),
        )
        .unwrap()
    };
    let pair = RectifiedPair {
        reference: noise_image(),
        target: noise_image(),
        reference_mask: Image::filled(W, H, true),
        target_mask: Image::filled(W, H, true),
    };
    let unfiltered = SgmMatcher::new(SgmConfig {
        speckle_min_region_px: 0,
        lr_max_diff_px: None,
        ..SgmConfig::default()
    })
    .match_pair(&pair, range())
    .unwrap();
    let min_region = 40;
    let small_before = region_sizes(&unfiltered.disparity_px, 1.0)
        .into_iter()
        .filter(|&s| s < min_region)
        .count();
    assert!(
        small_before > 20,
        "only {small_before} small regions to remove"
    );
    let filtered = SgmMatcher::new(SgmConfig {
        speckle_min_region_px: min_region,
        lr_max_diff_px: None,
        ..SgmConfig::default()
    })
    .match_pair(&pair, range())
    .unwrap();
    let sizes = region_sizes(&filtered.disparity_px, 1.0);
    assert!(sizes.iter().all(|&s| s >= min_region), "{sizes:?}");
    // Only pixels of removed regions changed.
    for (a, b) in unfiltered
        .disparity_px
        .data
        .iter()
        .zip(&filtered.disparity_px.data)
    {
        assert!(b.is_nan() || a == b);
    }
}

#[test]
fn results_are_deterministic_across_runs_and_thread_counts() {
    let scene = piecewise_scene(&layout(), 21);
    let matcher = SgmMatcher::default();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| matcher.match_pair(&scene.pair, range()).unwrap())
    };
    let first = run(2);
    let bits = |m: &DisparityMap| -> Vec<u32> {
        m.disparity_px
            .data
            .iter()
            .chain(&m.confidence.data)
            .map(|v| v.to_bits())
            .collect()
    };
    assert_eq!(bits(&first), bits(&run(2)));
    assert_eq!(bits(&first), bits(&run(1)));
    assert_eq!(bits(&first), bits(&run(4)));
}

#[test]
fn strips_bound_memory_and_agree_with_one_volume() {
    let scene = piecewise_scene(&layout(), 13);
    let whole = SgmMatcher::default()
        .match_pair(&scene.pair, range())
        .unwrap();
    // 1 MiB holds 109 rows of 192 × (48 + 2) bytes: the 128 rows need strips.
    let strips = SgmMatcher::new(SgmConfig {
        max_volume_mib: 1,
        strip_overlap_rows: 24,
        ..SgmConfig::default()
    })
    .match_pair(&scene.pair, range())
    .unwrap();
    let (valid, median_error, _) = score(&scene, &strips, 3);
    assert!(
        valid >= 0.95 && median_error < 0.2,
        "{valid} {median_error}"
    );
    let agree = whole
        .disparity_px
        .data
        .iter()
        .zip(&strips.disparity_px.data)
        .filter(|(a, b)| (a.is_nan() && b.is_nan()) || (*a - *b).abs() < 0.25)
        .count();
    assert!(agree as f32 / (W * H) as f32 > 0.97, "{agree} agree");
}

#[test]
fn degenerate_inputs_give_empty_maps_not_panics() {
    let matcher = SgmMatcher::default();
    let blank = |w: usize, h: usize, value: f32, valid: bool| RectifiedPair {
        reference: Image::filled(w, h, value),
        target: Image::filled(w, h, value),
        reference_mask: Image::filled(w, h, valid),
        target_mask: Image::filled(w, h, valid),
    };
    let wide = DisparityRange {
        min_px: -40,
        max_px: 40,
    };
    for (w, h) in [(0, 0), (1, 1), (3, 2), (2, 9)] {
        let map = matcher.match_pair(&blank(w, h, 1.0, true), wide).unwrap();
        assert_eq!((map.disparity_px.width, map.disparity_px.height), (w, h));
    }
    // Everything masked, or NaN: no disparity anywhere.
    for pair in [blank(40, 30, 1.0, false), blank(40, 30, f32::NAN, true)] {
        let map = matcher.match_pair(&pair, wide).unwrap();
        assert!(map.disparity_px.data.iter().all(|d| d.is_nan()));
        assert!(map.confidence.data.iter().all(|&c| c == 0.0));
    }
    // A range whose every match falls outside the target.
    let scene = piecewise_scene(&layout(), 2);
    let outside = DisparityRange {
        min_px: 500,
        max_px: 520,
    };
    let map = matcher.match_pair(&scene.pair, outside).unwrap();
    assert!(map.disparity_px.data.iter().all(|d| d.is_nan()));
    // Too many levels is refused by name.
    let huge = DisparityRange {
        min_px: 0,
        max_px: 10_000,
    };
    let err = matcher.match_pair(&scene.pair, huge).unwrap_err();
    assert!(err.to_string().contains("10001 levels"), "{err}");
}

#[test]
fn sixteen_paths_recover_the_scene() {
    let scene = piecewise_scene(&layout(), 13);
    let matcher = SgmMatcher::new(SgmConfig {
        paths: SgmPaths::Sixteen,
        ..SgmConfig::default()
    });
    let map = matcher.match_pair(&scene.pair, range()).unwrap();
    let (valid, median_error, _) = score(&scene, &map, 3);
    eprintln!("16 paths: valid {valid:.4}, median |error| {median_error:.4} px");
    assert!(valid >= 0.95, "valid fraction {valid}");
    assert!(median_error < 0.2, "median |error| {median_error}");
}

/// A weakly textured slanted plane (texture amplitude ≈ the noise): where SGM's 1-D paths
/// disagree they leave streaks of wrong disparities along the path directions.
fn weak_texture_pair(seed: u64) -> (RectifiedPair, Image<f32>) {
    let texture = Texture::new(seed);
    let mut rng = Rng(seed ^ 0x77);
    let mut noise = || (rng.uniform() as f32 - 0.5) * 8.0;
    let disparity = |x: f64, y: f64| 2.0 + 0.02 * x + 0.015 * y;
    let faint = |v: f32| 128.0 + (v - 128.0) * 0.06;
    let mut reference = Image::filled(W, H, 0.0f32);
    let mut target = Image::filled(W, H, 0.0f32);
    let mut truth = Image::filled(W, H, 0.0f32);
    for y in 0..H {
        for x in 0..W {
            let (xf, yf) = (x as f64, y as f64);
            *reference.get_mut(x, y) = faint(texture.at(xf, yf)) + noise();
            *truth.get_mut(x, y) = disparity(xf, yf) as f32;
            // target(u) = reference(u + d(u)) to first order (the slope is small)
            *target.get_mut(x, y) = faint(texture.at(xf + disparity(xf, yf), yf)) + noise();
        }
    }
    let pair = RectifiedPair {
        reference,
        target,
        reference_mask: Image::filled(W, H, true),
        target_mask: Image::filled(W, H, true),
    };
    (pair, truth)
}

/// Shortest run of wrong pixels, along a row or a column, counted as a streak.
const STREAK_MIN_PX: usize = 6;

/// Fraction of pixels (away from the borders) without a disparity within 1 px of the truth,
/// and the fraction of pixels inside a horizontal or vertical run of at least
/// [`STREAK_MIN_PX`] such pixels.
fn bad_pixels_and_streaks(map: &DisparityMap, truth: &Image<f32>) -> (f32, f32) {
    let margin = 24;
    let (w, h) = (W - 2 * margin, H - 2 * margin);
    let bad: Vec<bool> = (0..w * h)
        .map(|i| {
            let (x, y) = (margin + i % w, margin + i / w);
            let d = *map.disparity_px.get(x, y);
            !(d.is_finite() && (d - truth.get(x, y)).abs() <= 1.0)
        })
        .collect();
    let mut in_streak = vec![false; w * h];
    let mut mark_runs = |line: &[usize]| {
        let mut start = 0;
        while start < line.len() {
            let mut end = start;
            while end < line.len() && bad[line[end]] {
                end += 1;
            }
            if end - start >= STREAK_MIN_PX {
                line[start..end].iter().for_each(|&i| in_streak[i] = true);
            }
            start = end + 1;
        }
    };
    for y in 0..h {
        mark_runs(&(0..w).map(|x| y * w + x).collect::<Vec<_>>());
    }
    for x in 0..w {
        mark_runs(&(0..h).map(|y| y * w + x).collect::<Vec<_>>());
    }
    let fraction = |v: &[bool]| v.iter().filter(|&&b| b).count() as f32 / v.len() as f32;
    (fraction(&bad), fraction(&in_streak))
}

#[test]
fn mgm_reduces_streaks_on_weak_texture() {
    let mut measured = Vec::new();
    for seed in [21, 22, 23] {
        let (pair, truth) = weak_texture_pair(seed);
        for (paths, mgm) in [(SgmPaths::Four, false), (SgmPaths::Four, true)] {
            // Light penalties, under which 4-path SGM streaks on this texture (the default
            // 24/100 smooths enough that it barely does).
            let matcher = SgmMatcher::new(SgmConfig {
                paths,
                mgm,
                p1: 6,
                p2: 48,
                speckle_min_region_px: 0,
                uniqueness: 0.0,
                lr_max_diff_px: None,
                ..SgmConfig::default()
            });
            let map = matcher.match_pair(&pair, range()).unwrap();
            let (bad, streak) = bad_pixels_and_streaks(&map, &truth);
            eprintln!("seed {seed} {paths:?} mgm {mgm}: bad {bad:.4}, in streaks {streak:.4}");
            measured.push((bad, streak));
        }
    }
    let mean = |mgm: usize, f: fn(&(f32, f32)) -> f32| {
        measured.iter().skip(mgm).step_by(2).map(f).sum::<f32>() / 3.0
    };
    let (sgm_bad, mgm_bad) = (mean(0, |m| m.0), mean(1, |m| m.0));
    let (sgm_streak, mgm_streak) = (mean(0, |m| m.1), mean(1, |m| m.1));
    eprintln!("4 paths: bad {sgm_bad:.4} → MGM {mgm_bad:.4}; in streaks {sgm_streak:.4} → {mgm_streak:.4}");
    assert!(
        sgm_bad > 0.02,
        "the pair is too easy to show streaks ({sgm_bad})"
    );
    assert!(mgm_bad < sgm_bad, "MGM bad {mgm_bad} ≥ SGM {sgm_bad}");
    assert!(
        mgm_streak < sgm_streak,
        "MGM streaks {mgm_streak} ≥ SGM {sgm_streak}"
    );
}
