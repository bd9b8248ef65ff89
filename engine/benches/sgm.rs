//! SGM matcher throughput in pixel-disparities per second (width · height · levels / time),
//! 8, 4 and 16 paths and 8-path MGM, on a synthetic rectified pair: blurred random texture,
//! the target shifted by a smooth disparity field. The side-by-side comparison with OpenCV's
//! StereoSGBM on real imagery is `scripts/bench-sgm` (see BENCHMARKS.md). Also the
//! pipeline's disparity post-filter (`guided_median`) on the 8-path result, in pixels per
//! second.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use engine::image::Image;
use engine::matching::sgm::SgmPaths;
use engine::matching::{
    guided_median, DisparityRange, GuidedMedian, Matcher, RectifiedPair, SgmConfig, SgmMatcher,
};

/// Blurred white noise from a fixed linear congruential sequence.
fn texture(width: usize, height: usize) -> Vec<f32> {
    let mut state = 12345u64;
    let noise: Vec<f32> = (0..width * height)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect();
    // 3×3 box blur, twice: texture at the scale of a pixel or two, like real imagery.
    let blur = |src: &[f32]| -> Vec<f32> {
        let mut out = vec![0.0; width * height];
        for y in 0..height {
            for x in 0..width {
                let mut sum = 0.0;
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let yy = (y as i64 + dy).clamp(0, height as i64 - 1) as usize;
                        let xx = (x as i64 + dx).clamp(0, width as i64 - 1) as usize;
                        sum += src[yy * width + xx];
                    }
                }
                out[y * width + x] = 255.0 * sum / 9.0;
            }
        }
        out
    };
    blur(&blur(&noise))
}

/// Reference = texture; target(u, y) = texture(u + d(u, y), y), linearly interpolated.
fn pair(width: usize, height: usize, levels: usize) -> RectifiedPair {
    let source_width = width + levels;
    let source = texture(source_width, height);
    let mut target = vec![0.0f32; width * height];
    for y in 0..height {
        for u in 0..width {
            let d = levels as f32
                * (0.3 + 0.2 * (u as f32 / width as f32) + 0.1 * (y as f32 / 37.0).sin());
            let s = u as f32 + d;
            let (s0, f) = (s.floor() as usize, s.fract());
            let row = &source[y * source_width..(y + 1) * source_width];
            target[y * width + u] = row[s0] * (1.0 - f) + row[(s0 + 1).min(source_width - 1)] * f;
        }
    }
    let reference: Vec<f32> = (0..height)
        .flat_map(|y| source[y * source_width..y * source_width + width].to_vec())
        .collect();
    RectifiedPair {
        reference: Image::from_vec(width, height, reference).expect("sizes match"),
        target: Image::from_vec(width, height, target).expect("sizes match"),
        reference_mask: Image::filled(width, height, true),
        target_mask: Image::filled(width, height, true),
    }
}

fn bench_sgm(c: &mut Criterion) {
    let mut group = c.benchmark_group("sgm");
    group.sample_size(10);
    let (width, height) = (512, 512);
    for levels in [64usize, 128] {
        let pair = pair(width, height, levels);
        let range = DisparityRange {
            min_px: 0,
            max_px: levels as i32 - 1,
        };
        group.throughput(Throughput::Elements((width * height * levels) as u64));
        for (name, paths, mgm) in [
            ("8_paths", SgmPaths::Eight, false),
            ("4_paths", SgmPaths::Four, false),
            ("16_paths", SgmPaths::Sixteen, false),
            ("8_paths_mgm", SgmPaths::Eight, true),
        ] {
            let matcher = SgmMatcher::new(SgmConfig {
                paths,
                mgm,
                ..SgmConfig::default()
            });
            group.bench_with_input(
                BenchmarkId::new(name, format!("{width}x{height}x{levels}")),
                &pair,
                |b, pair| {
                    b.iter(|| black_box(matcher.match_pair(pair, range).expect("valid input")))
                },
            );
        }
    }
    group.finish();
}

fn bench_guided_median(c: &mut Criterion) {
    let mut group = c.benchmark_group("guided_median");
    group.sample_size(10);
    let (width, height, levels) = (1024, 1024, 64);
    let pair = pair(width, height, levels);
    let range = DisparityRange {
        min_px: 0,
        max_px: levels as i32 - 1,
    };
    let matched = SgmMatcher::new(SgmConfig::default())
        .match_pair(&pair, range)
        .expect("valid input");
    group.throughput(Throughput::Elements((width * height) as u64));
    group.bench_function(
        BenchmarkId::new("default", format!("{width}x{height}")),
        |b| {
            b.iter(|| {
                let mut map = matched.clone();
                black_box(guided_median(
                    &mut map,
                    &pair.reference,
                    &pair.reference_mask,
                    &GuidedMedian::default(),
                ))
            })
        },
    );
    group.finish();
}

criterion_group!(benches, bench_sgm, bench_guided_median);
criterion_main!(benches);
