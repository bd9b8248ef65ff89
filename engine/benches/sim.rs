//! Synthetic scene throughput: planning + truth, one view's rendering (ray casting, shadow
//! map, MTF, noise) at 512² and 1024², and the RPC fit of a view. Wall-clock with rayon
//! on all cores; the default scene (seed 1, 0.5 m GSD, three views up to 30° off nadir).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use engine::sim::{Scene, SceneConfig};

fn scene(size_px: usize) -> Scene {
    Scene::new(SceneConfig {
        size_px,
        ..SceneConfig::default()
    })
    .expect("default scene plans")
}

fn bench_sim(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim");
    group.sample_size(10);
    for size in [512usize, 1024] {
        group.bench_with_input(BenchmarkId::new("truth", size), &size, |b, &size| {
            b.iter(|| {
                let s = scene(size);
                black_box(s.truth().dsm_m.data.len())
            })
        });
        let s = scene(size);
        let _ = s.truth();
        // The most oblique view is the slowest to ray-cast.
        let oblique = (0..s.views.len())
            .max_by(|&a, &b| {
                s.views[a]
                    .sensor
                    .off_nadir_deg
                    .total_cmp(&s.views[b].sensor.off_nadir_deg)
            })
            .unwrap_or(0);
        eprintln!(
            "sim bench {size}²: view {oblique} at {:.1}° off nadir, truth grid {}×{}",
            s.views[oblique].sensor.off_nadir_deg, s.truth_grid.width, s.truth_grid.height
        );
        group.bench_with_input(BenchmarkId::new("oblique_view", size), &size, |b, _| {
            b.iter(|| black_box(s.render_view(oblique)))
        });
        group.bench_with_input(BenchmarkId::new("rpc_fit", size), &size, |b, _| {
            let (lo, hi) = s.height_range_m();
            b.iter(|| black_box(engine::sim::fit_view_rpc(&s, oblique, lo, hi).expect("fit")))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_sim);
criterion_main!(benches);
