//! Camera geometry throughput: RPC projections and localisations per second on one core.
//!
//! Uses the RPC of the real Pléiades image `../shared/data/pleiades-s2p/pair/img_01.tif`
//! (or `$DSMTILES_SHARED_DATA/pair/img_01.tif`)
//! (or `$DSMTILES_SHARED_DATA/pair/img_01.tif`) when present, else a fixed synthetic RPC with the same structure (printed at start).

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use engine::camera::Rpc;

fn bench_rpc() -> Rpc {
    let data = std::env::var_os("DSMTILES_SHARED_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/pleiades-s2p")
        });
    let image = data.join("pair/img_01.tif");
    match engine::camera::read_rpc(&image) {
        Ok(rpc) => {
            eprintln!("camera bench: RPC of {}", image.display());
            rpc
        }
        Err(e) => {
            eprintln!("camera bench: {e}; using a synthetic RPC");
            let mut line_num = [1e-4; 20];
            let mut samp_num = [1e-4; 20];
            let mut den = [1e-6; 20];
            line_num[2] = -1.0;
            samp_num[1] = 1.0;
            den[0] = 1.0;
            Rpc {
                line_num,
                line_den: den,
                samp_num,
                samp_den: den,
                line_off: 512.0,
                line_scale: 512.0,
                samp_off: 512.0,
                samp_scale: 512.0,
                lat_off: -21.23,
                lat_scale: 0.05,
                lon_off: 55.71,
                lon_scale: 0.05,
                height_off: 1000.0,
                height_scale: 1000.0,
            }
        }
    }
}

/// A deterministic spread of ground points inside the validity box.
fn ground_points(rpc: &Rpc, n: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let v = rpc.validity();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut lon = Vec::with_capacity(n);
    let mut lat = Vec::with_capacity(n);
    let mut h = Vec::with_capacity(n);
    for _ in 0..n {
        lon.push(v.lon_min_deg + next() * (v.lon_max_deg - v.lon_min_deg));
        lat.push(v.lat_min_deg + next() * (v.lat_max_deg - v.lat_min_deg));
        h.push(v.h_min_m + next() * (v.h_max_m - v.h_min_m));
    }
    (lon, lat, h)
}

fn projection(c: &mut Criterion) {
    let rpc = bench_rpc();
    let n = 1 << 16;
    let (lon, lat, h) = ground_points(&rpc, n);
    let mut col = vec![0.0; n];
    let mut row = vec![0.0; n];
    let mut group = c.benchmark_group("rpc_projection");
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function(BenchmarkId::new("project_many", n), |b| {
        b.iter(|| rpc.project_many(black_box(&lon), &lat, &h, &mut col, &mut row))
    });
    group.bench_function(BenchmarkId::new("project_scalar_loop", n), |b| {
        b.iter(|| {
            for i in 0..n {
                let (c, r) = rpc.project(black_box(lon[i]), lat[i], h[i]);
                col[i] = c;
                row[i] = r;
            }
        })
    });
    group.finish();
}

fn localisation(c: &mut Criterion) {
    let rpc = bench_rpc();
    let n = 1 << 12;
    let (lon, lat, h) = ground_points(&rpc, n);
    let mut col = vec![0.0; n];
    let mut row = vec![0.0; n];
    rpc.project_many(&lon, &lat, &h, &mut col, &mut row);
    let mut group = c.benchmark_group("rpc_localisation");
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function(BenchmarkId::new("localize", n), |b| {
        b.iter(|| {
            let mut sum = 0.0;
            for i in 0..n {
                if let Ok((x, y)) = rpc.localize(black_box(col[i]), row[i], h[i]) {
                    sum += x + y;
                }
            }
            sum
        })
    });
    group.finish();
}

criterion_group!(benches, projection, localisation);
criterion_main!(benches);
