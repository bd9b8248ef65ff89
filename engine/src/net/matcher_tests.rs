//! Tests of the `net` matcher: range mapping, window planning, stitching, NaN handling,
//! devices and precision (CPU; random tiny weights).

use tch::Device;

use super::config::NetConfig;
use super::matcher::{
    map_pair, plan_axis, range_chunks, window_bytes, NetMatcher, Precision, RangeMapping,
    WindowOptions,
};
use crate::image::Image;
use crate::matching::{DisparityRange, Matcher, RectifiedPair};

/// Pseudo-random texture, unique per (x, y): value at column `x` of row `y`.
fn texture(x: i64, y: usize) -> f32 {
    let v = (x.wrapping_mul(7919) ^ (y as i64).wrapping_mul(104_729)) as u64;
    let v = v.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
    (v % 1000) as f32
}

/// `reference(x) = target(x − d)`: the target holds the texture shifted by `d`.
fn shifted_pair(w: usize, h: usize, d: i32) -> RectifiedPair {
    let mut reference = Image::filled(w, h, 0.0f32);
    let mut target = Image::filled(w, h, 0.0f32);
    for y in 0..h {
        for x in 0..w {
            *reference.get_mut(x, y) = texture(x as i64, y);
            *target.get_mut(x, y) = texture(x as i64 + d as i64, y);
        }
    }
    RectifiedPair {
        reference,
        target,
        reference_mask: Image::filled(w, h, true),
        target_mask: Image::filled(w, h, true),
    }
}

#[test]
fn shift_and_flip_mapping_round_trips_disparities() {
    let (w, h) = (80, 3);
    for (min_px, max_px, d_true) in [(-60, -10, -37), (5, 40, 22), (-10, 20, 7), (-30, -30, -30)] {
        let range = DisparityRange { min_px, max_px };
        let mapping = RangeMapping::new(range, 64).unwrap();
        assert_eq!(mapping.flip, min_px + max_px < 0, "{range:?}");
        let pair = shifted_pair(w, h, d_true);
        let mapped = map_pair(&pair, &mapping);
        // The disparity the network should find, from the mapping's definition.
        let d_net = if mapping.flip { -d_true } else { d_true } - mapping.shift_px;
        assert!(
            (0..mapping.levels as i32).contains(&d_net),
            "{range:?} → {d_net}"
        );
        assert_eq!(mapping.to_pipeline(d_net as f32), d_true as f32);
        let mut checked = 0;
        for y in 0..h {
            for xp in 0..w {
                let xt = xp as i32 - d_net;
                if xt < 0 || !mapped.target_valid[y * w + xt as usize] {
                    continue;
                }
                // The prepared pair satisfies ref'(x) = target'(x − d_net) with d_net >= 0 ...
                assert_eq!(
                    mapped.reference[y * w + xp],
                    mapped.target[y * w + xt as usize],
                    "{range:?} y={y} x'={xp}"
                );
                // ... and its column x' holds the original reference column.
                let x = mapping.prepared_column(xp, w);
                assert_eq!(mapped.reference[y * w + xp], texture(x as i64, y));
                checked += 1;
            }
        }
        assert!(checked > w, "{range:?}: only {checked} pixels checked");
    }
}

#[test]
fn range_wider_than_the_network_is_rejected() {
    let err = RangeMapping::new(
        DisparityRange {
            min_px: -40,
            max_px: 40,
        },
        64,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("81 levels") && err.contains("64"), "{err}");
}

#[test]
fn window_cores_tile_the_axis_inside_their_windows() {
    for (size, window, lo, hi) in [
        (1000, 256, 96, 32),
        (300, 512, 10, 10),
        (257, 256, 40, 8),
        (700, 64, 40, 40),
    ] {
        let spans = plan_axis(size, window, lo, hi);
        let mut next = 0;
        for s in &spans {
            assert_eq!(s.core_start, next);
            assert!(s.core_end > s.core_start);
            assert!(s.start <= s.core_start && s.core_end <= s.start + s.len);
            assert_eq!(s.len % 16, 0);
            assert!(s.len <= window.max(size.div_ceil(16) * 16));
            next = s.core_end;
        }
        assert_eq!(next, size, "{size} {window}");
    }
    // Interior windows keep the requested context.
    let spans = plan_axis(1000, 256, 96, 32);
    for s in &spans[1..spans.len() - 1] {
        assert!(s.core_start - s.start >= 96 && s.start + s.len - s.core_end >= 32);
    }
}

fn tiny_matcher(options: WindowOptions, devices: &[Device]) -> NetMatcher {
    NetMatcher::with_random_weights(NetConfig::tiny(), devices, options, 7).unwrap()
}

#[test]
fn memory_budget_shrinks_windows_and_rejects_impossible_budgets() {
    let options = WindowOptions {
        window_px: 512,
        memory_budget_bytes: window_bytes(32, 128, 128),
        ..WindowOptions::default()
    };
    let m = tiny_matcher(options.clone(), &[Device::Cpu]);
    let (w, h) = m.window_size(2000, 2000).unwrap();
    assert!(window_bytes(32, w, h) <= options.memory_budget_bytes);
    assert!(w < 512 && h < 512 && w % 16 == 0 && h % 16 == 0, "{w}×{h}");
    let starved = tiny_matcher(
        WindowOptions {
            memory_budget_bytes: 1000,
            ..WindowOptions::default()
        },
        &[Device::Cpu],
    );
    let err = starved.window_size(100, 100).unwrap_err().to_string();
    assert!(err.contains("too small"), "{err}");
}

#[test]
fn matcher_output_has_pair_size_nan_where_invalid_and_bounded_values() {
    let (w, h) = (72, 40); // not multiples of 16: padded internally
    let mut pair = shifted_pair(w, h, -12);
    for y in 5..12 {
        for x in 30..40 {
            *pair.reference.get_mut(x, y) = f32::NAN;
        }
    }
    for y in 20..30 {
        for x in 50..60 {
            *pair.reference_mask.get_mut(x, y) = false;
        }
    }
    let m = tiny_matcher(WindowOptions::default(), &[Device::Cpu]);
    assert_eq!(m.name(), "net");
    let range = DisparityRange {
        min_px: -20,
        max_px: -4,
    };
    let out = m.match_pair(&pair, range).unwrap();
    assert_eq!((out.disparity_px.width, out.disparity_px.height), (w, h));
    assert_eq!((out.confidence.width, out.confidence.height), (w, h));
    assert!(out.disparity_px.get(35, 8).is_nan());
    assert!(out.disparity_px.get(55, 25).is_nan());
    let mut finite = 0;
    for (d, c) in out.disparity_px.data.iter().zip(&out.confidence.data) {
        if d.is_finite() {
            finite += 1;
            assert!(
                (-20.5..=-3.5).contains(d),
                "disparity {d} outside the range"
            );
            assert!((0.0..=1.0).contains(c));
        } else {
            assert_eq!(*c, 0.0);
        }
    }
    assert!(finite > w * h / 2, "only {finite} finite disparities");
    // Mismatched sizes are an error, not a panic.
    let mut bad = pair.clone();
    bad.target = Image::filled(w - 1, h, 0.0);
    assert!(m.match_pair(&bad, range).is_err());
}

fn disparity_difference(a: &[f32], b: &[f32]) -> (f32, f32) {
    let mut diffs: Vec<f32> = a
        .iter()
        .zip(b)
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(x, y)| (x - y).abs())
        .collect();
    diffs.sort_by(f32::total_cmp);
    let max = diffs.last().copied().unwrap_or(0.0);
    (diffs[diffs.len() / 2], max)
}

#[test]
fn windows_stitch_like_one_big_window() {
    let (w, h) = (256, 96);
    let pair = shifted_pair(w, h, 9);
    let range = DisparityRange {
        min_px: 0,
        max_px: 31,
    };
    let whole_matcher = tiny_matcher(WindowOptions::default(), &[Device::Cpu]);
    let whole = whole_matcher.match_pair(&pair, range).unwrap();
    // The same weights through a file (seeding is process-global and tests run in parallel).
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("w.safetensors");
    whole_matcher.save_weights(&weights).unwrap();
    let windowed_options = WindowOptions {
        window_px: 192,
        overlap_px: 48,
        ..WindowOptions::default()
    };
    let windowed = NetMatcher::from_weights(
        &weights,
        NetConfig::tiny(),
        &[Device::Cpu],
        windowed_options,
    )
    .unwrap();
    assert!(windowed.window_size(w, h).unwrap().0 < w);
    let parts = windowed.match_pair(&pair, range).unwrap();
    // Windows see less context than the whole image (pooling and the 3-D receptive field
    // reach beyond the margins), so a few pixels differ; misplaced windows would shift
    // almost every pixel.
    let mut diffs: Vec<f32> = whole
        .disparity_px
        .data
        .iter()
        .zip(&parts.disparity_px.data)
        .map(|(a, b)| (a - b).abs())
        .filter(|x| x.is_finite())
        .collect();
    assert!(diffs.len() > w * h * 3 / 4);
    diffs.sort_by(f32::total_cmp);
    let pct = |q: usize| diffs[diffs.len() * q / 1000];
    eprintln!(
        "windowed vs whole |Δd| px: median {} p99 {} p99.9 {} max {}",
        pct(500),
        pct(990),
        pct(999),
        diffs[diffs.len() - 1]
    );
    assert!(
        pct(500) < 0.01 && pct(990) < 0.25,
        "windows disagree with the whole image"
    );
}

#[test]
fn two_replicas_round_robin_give_the_single_replica_result() {
    let (w, h) = (256, 64);
    let pair = shifted_pair(w, h, 5);
    let range = DisparityRange {
        min_px: 0,
        max_px: 31,
    };
    let options = WindowOptions {
        window_px: 128,
        overlap_px: 16,
        ..WindowOptions::default()
    };
    let one = tiny_matcher(options.clone(), &[Device::Cpu])
        .match_pair(&pair, range)
        .unwrap();
    let two = tiny_matcher(options, &[Device::Cpu, Device::Cpu])
        .match_pair(&pair, range)
        .unwrap();
    let (_, max) = disparity_difference(&one.disparity_px.data, &two.disparity_px.data);
    assert!(max < 1e-4, "replicas disagree by {max} px");
}

#[test]
fn bf16_runs_on_cpu_and_f16_autocast_needs_cuda() {
    let pair = shifted_pair(64, 32, 3);
    let range = DisparityRange {
        min_px: 0,
        max_px: 15,
    };
    let bf16 = tiny_matcher(
        WindowOptions {
            precision: Precision::Bf16,
            ..WindowOptions::default()
        },
        &[Device::Cpu],
    );
    let f32 = tiny_matcher(WindowOptions::default(), &[Device::Cpu]);
    let a = bf16.match_pair(&pair, range).unwrap();
    let b = f32.match_pair(&pair, range).unwrap();
    let (median, _) = disparity_difference(&a.disparity_px.data, &b.disparity_px.data);
    // Replicas beyond the first are bf16 too.
    let two = tiny_matcher(
        WindowOptions {
            precision: Precision::Bf16,
            window_px: 32,
            overlap_px: 0,
            ..WindowOptions::default()
        },
        &[Device::Cpu, Device::Cpu],
    );
    assert!(two.match_pair(&pair, range).is_ok());
    // Random weights give no meaningful accuracy comparison; the bf16 path must run and give
    // disparities inside the range.
    eprintln!("bf16 vs f32 (random tiny weights): median |Δd| = {median} px");
    assert_eq!(a.disparity_px.data.len(), 64 * 32);
    let in_range = |d: &f32| !d.is_finite() || (-0.5..=15.5).contains(d);
    assert!(a.disparity_px.data.iter().all(in_range));
    // Before the range check, every pixel of the bf16 network output is finite.
    let mapping = RangeMapping::new(range, 32).unwrap();
    let prepared = super::matcher::prepare_pair(&pair, &mapping);
    let (raw, peak) = bf16.infer_prepared(&prepared, mapping.levels).unwrap();
    assert!(raw
        .iter()
        .all(|d| d.is_finite() && (-0.01..=31.01).contains(d)));
    assert!(peak.iter().all(|p| (0.0..=1.0).contains(p)));
    let err = NetMatcher::with_random_weights(
        NetConfig::tiny(),
        &[Device::Cpu],
        WindowOptions {
            precision: Precision::F16,
            ..WindowOptions::default()
        },
        1,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("needs a CUDA device"), "{err}");
}

#[test]
fn from_weights_loads_what_was_saved_and_names_missing_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    let seeded = tiny_matcher(WindowOptions::default(), &[Device::Cpu]);
    seeded.save_weights(&path).unwrap();
    let pair = shifted_pair(64, 32, 3);
    let range = DisparityRange {
        min_px: 0,
        max_px: 15,
    };
    let loaded = NetMatcher::from_weights(
        &path,
        NetConfig::tiny(),
        &[Device::Cpu],
        WindowOptions::default(),
    )
    .unwrap();
    let other = NetMatcher::with_random_weights(
        NetConfig::tiny(),
        &[Device::Cpu],
        WindowOptions::default(),
        99,
    )
    .unwrap();
    let a = loaded.match_pair(&pair, range).unwrap();
    let b = seeded.match_pair(&pair, range).unwrap();
    let c = other.match_pair(&pair, range).unwrap();
    let (_, max) = disparity_difference(&a.disparity_px.data, &b.disparity_px.data);
    assert!(max < 1e-5, "{max}");
    let (_, max_other) = disparity_difference(&a.disparity_px.data, &c.disparity_px.data);
    assert!(max_other > 1e-3, "other weights give the same output");
    // The model-parallel split (two stores; both CPU here) gives the same result.
    let split = NetMatcher::from_weights_split(
        &path,
        NetConfig::tiny(),
        Device::Cpu,
        Device::Cpu,
        WindowOptions::default(),
    )
    .unwrap();
    let s = split.match_pair(&pair, range).unwrap();
    let (_, max_split) = disparity_difference(&a.disparity_px.data, &s.disparity_px.data);
    assert!(max_split < 1e-5, "split differs by {max_split}");
    let err = NetMatcher::from_weights(
        &dir.path().join("nope.safetensors"),
        NetConfig::tiny(),
        &[Device::Cpu],
        WindowOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("nope.safetensors") && err.contains("not found"),
        "{err}"
    );
    // With the config beside the weights, as `dsmtiles train` leaves them.
    std::fs::write(
        dir.path().join("net.json"),
        serde_json::to_string(&NetConfig::tiny()).unwrap(),
    )
    .unwrap();
    let beside =
        NetMatcher::from_weights_dir(&path, &[Device::Cpu], WindowOptions::default()).unwrap();
    let (_, max_beside) = disparity_difference(
        &a.disparity_px.data,
        &beside.match_pair(&pair, range).unwrap().disparity_px.data,
    );
    assert!(max_beside < 1e-5);
    std::fs::write(dir.path().join("net.json"), "{\"max_disparity\": 20}").unwrap();
    let err = NetMatcher::from_weights_dir(&path, &[Device::Cpu], WindowOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("max_disparity = 20"), "{err}");
    let wrong = NetConfig {
        width_multiplier: 0.5,
        ..NetConfig::tiny()
    };
    let err = NetMatcher::from_weights(&path, wrong, &[Device::Cpu], WindowOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("w.safetensors"), "{err}");
}

#[test]
fn ranges_wider_than_the_network_are_searched_in_overlapping_chunks() {
    let range = DisparityRange {
        min_px: -30,
        max_px: 70,
    };
    let chunks = range_chunks(range, 32);
    assert!(chunks.len() >= 4, "{chunks:?}");
    assert_eq!(chunks[0].min_px, -30);
    assert_eq!(chunks.last().unwrap().max_px, 70);
    for pair in chunks.windows(2) {
        assert!(
            pair[1].min_px <= pair[0].max_px - 4,
            "chunks overlap: {chunks:?}"
        );
    }
    assert!(chunks.iter().all(|c| c.levels() == 32), "{chunks:?}");
    assert_eq!(
        range_chunks(
            DisparityRange {
                min_px: 0,
                max_px: 31
            },
            32
        )
        .len(),
        1
    );

    // The matcher answers over the whole wide range instead of refusing it.
    let (w, h) = (96, 32);
    let pair = shifted_pair(w, h, 40);
    let m = tiny_matcher(WindowOptions::default(), &[Device::Cpu]);
    let out = m.match_pair(&pair, range).unwrap();
    let finite: Vec<f32> = out
        .disparity_px
        .data
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .collect();
    assert!(finite.len() > w * h / 3, "{} finite", finite.len());
    assert!(finite.iter().all(|d| (-30.5..=70.5).contains(d)));
}
