//! Counters behind `GET /metrics`, in the Prometheus text exposition format.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};

use engine::tiles::grid::MAX_ZOOM;

const ZOOMS: usize = MAX_ZOOM as usize + 1;

/// How a tile request was answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TileOutcome {
    /// From the in-memory cache (including requests that waited on another request's computation).
    MemoryHit,
    /// Read from the disk cache.
    DiskHit,
    /// Not cached: computed (or encoded from cached heights).
    Miss,
}

fn zeroed() -> [AtomicU64; ZOOMS] {
    std::array::from_fn(|_| AtomicU64::new(0))
}

pub struct Metrics {
    memory_hits: [AtomicU64; ZOOMS],
    disk_hits: [AtomicU64; ZOOMS],
    misses: [AtomicU64; ZOOMS],
    computations: [AtomicU64; ZOOMS],
    compute_micros: AtomicU64,
    encode_micros: AtomicU64,
    /// Stereo pipeline stages of tiles computed from images, in `Stage::ALL` order.
    pipeline_micros: [AtomicU64; 5],
    empty_tiles: AtomicU64,
    rejected_busy: AtomicU64,
    /// Indexed by status code (100–599).
    requests: Vec<AtomicU64>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self {
            memory_hits: zeroed(),
            disk_hits: zeroed(),
            misses: zeroed(),
            computations: zeroed(),
            compute_micros: AtomicU64::new(0),
            encode_micros: AtomicU64::new(0),
            pipeline_micros: std::array::from_fn(|_| AtomicU64::new(0)),
            empty_tiles: AtomicU64::new(0),
            rejected_busy: AtomicU64::new(0),
            requests: (0..600).map(|_| AtomicU64::new(0)).collect(),
        }
    }
}

impl Metrics {
    pub fn tile(&self, z: u8, outcome: TileOutcome) {
        let counters = match outcome {
            TileOutcome::MemoryHit => &self.memory_hits,
            TileOutcome::DiskHit => &self.disk_hits,
            TileOutcome::Miss => &self.misses,
        };
        counters[z as usize].fetch_add(1, Ordering::Relaxed);
    }

    pub fn computed(&self, z: u8, micros: u64, empty: bool) {
        self.computations[z as usize].fetch_add(1, Ordering::Relaxed);
        self.compute_micros.fetch_add(micros, Ordering::Relaxed);
        if empty {
            self.empty_tiles.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Adds one tile's pipeline stage times.
    pub fn pipeline_stages(&self, timings: &[(engine::dsm::Stage, std::time::Duration)]) {
        for (stage, d) in timings {
            if let Some(k) = engine::dsm::Stage::ALL.iter().position(|s| s == stage) {
                self.pipeline_micros[k].fetch_add(d.as_micros() as u64, Ordering::Relaxed);
            }
        }
    }

    pub fn encoded(&self, micros: u64) {
        self.encode_micros.fetch_add(micros, Ordering::Relaxed);
    }

    pub fn rejected_busy(&self) {
        self.rejected_busy.fetch_add(1, Ordering::Relaxed);
    }

    pub fn request(&self, status: u16) {
        if let Some(c) = self.requests.get(status as usize) {
            c.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The exposition text; `queued`/`running` are the compute pool's gauges now.
    pub fn render(&self, queued: usize, running: usize, memory_cache_bytes: u64) -> String {
        let mut out = String::new();
        let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let _ = writeln!(
            out,
            "# HELP dsmtiles_http_requests_total HTTP requests answered, by status code."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_http_requests_total counter");
        for (status, c) in self.requests.iter().enumerate() {
            let n = load(c);
            if n > 0 {
                let _ = writeln!(
                    out,
                    "dsmtiles_http_requests_total{{status=\"{status}\"}} {n}"
                );
            }
        }
        let _ = writeln!(
            out,
            "# HELP dsmtiles_tile_requests_total Tile requests by zoom and cache outcome."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_tile_requests_total counter");
        for (name, counters) in [
            ("memory_hit", &self.memory_hits),
            ("disk_hit", &self.disk_hits),
            ("miss", &self.misses),
        ] {
            for (z, c) in counters.iter().enumerate() {
                let n = load(c);
                if n > 0 {
                    let _ = writeln!(
                        out,
                        "dsmtiles_tile_requests_total{{zoom=\"{z}\",cache=\"{name}\"}} {n}"
                    );
                }
            }
        }
        let _ = writeln!(
            out,
            "# HELP dsmtiles_tile_computations_total Tiles computed by a source (or down-sampled from their children below its lowest computed zoom), by zoom."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_tile_computations_total counter");
        let mut total = 0;
        for (z, c) in self.computations.iter().enumerate() {
            let n = load(c);
            total += n;
            if n > 0 {
                let _ = writeln!(out, "dsmtiles_tile_computations_total{{zoom=\"{z}\"}} {n}");
            }
        }
        let _ = writeln!(
            out,
            "# HELP dsmtiles_tile_computations_all_total Tiles computed by a source, all zooms."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_tile_computations_all_total counter");
        let _ = writeln!(out, "dsmtiles_tile_computations_all_total {total}");
        let _ = writeln!(
            out,
            "# HELP dsmtiles_stage_seconds_total Time spent per stage."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_stage_seconds_total counter");
        let secs = |a: &AtomicU64| load(a) as f64 / 1e6;
        let _ = writeln!(
            out,
            "dsmtiles_stage_seconds_total{{stage=\"compute\"}} {}",
            secs(&self.compute_micros)
        );
        let _ = writeln!(
            out,
            "dsmtiles_stage_seconds_total{{stage=\"encode\"}} {}",
            secs(&self.encode_micros)
        );
        for (stage, micros) in engine::dsm::Stage::ALL.iter().zip(&self.pipeline_micros) {
            let _ = writeln!(
                out,
                "dsmtiles_stage_seconds_total{{stage=\"{}\"}} {}",
                stage.name(),
                secs(micros)
            );
        }
        let _ = writeln!(
            out,
            "# HELP dsmtiles_empty_tiles_total Computed tiles with no data (204)."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_empty_tiles_total counter");
        let _ = writeln!(
            out,
            "dsmtiles_empty_tiles_total {}",
            load(&self.empty_tiles)
        );
        let _ = writeln!(out, "# HELP dsmtiles_rejected_busy_total Requests refused with 503 because the compute queue was full.");
        let _ = writeln!(out, "# TYPE dsmtiles_rejected_busy_total counter");
        let _ = writeln!(
            out,
            "dsmtiles_rejected_busy_total {}",
            load(&self.rejected_busy)
        );
        let _ = writeln!(
            out,
            "# HELP dsmtiles_compute_queue_depth Compute tasks waiting."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_compute_queue_depth gauge");
        let _ = writeln!(out, "dsmtiles_compute_queue_depth {queued}");
        let _ = writeln!(
            out,
            "# HELP dsmtiles_compute_running Compute tasks running."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_compute_running gauge");
        let _ = writeln!(out, "dsmtiles_compute_running {running}");
        let _ = writeln!(
            out,
            "# HELP dsmtiles_memory_cache_bytes Bytes held by the in-memory caches."
        );
        let _ = writeln!(out, "# TYPE dsmtiles_memory_cache_bytes gauge");
        let _ = writeln!(out, "dsmtiles_memory_cache_bytes {memory_cache_bytes}");
        out
    }
}
