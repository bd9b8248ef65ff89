//! Shared helpers of the camera tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The five real Pléiades crops with RPCs in `../shared/data/pleiades-s2p`.
pub const IMAGES: [&str; 5] = [
    "pair/img_01.tif",
    "pair/img_02.tif",
    "triplet/img_01.tif",
    "triplet/img_02.tif",
    "triplet/img_03.tif",
];

/// `../shared/data/pleiades-s2p` beside the workspace (or `$DSMTILES_SHARED_DATA`), when
/// present; prints a SKIP line otherwise.
pub fn shared_data(test: &str) -> Option<PathBuf> {
    let path = std::env::var_os("DSMTILES_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/pleiades-s2p")
        });
    if path.is_dir() {
        Some(path)
    } else {
        eprintln!(
            "SKIP {test}: real Pléiades data not found at {} (set DSMTILES_SHARED_DATA)",
            path.display()
        );
        None
    }
}

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/camera")
        .join(name)
}

/// Rows `name v1 v2 …` of a committed fixture table (lines starting with `#` skipped).
pub fn read_table(name: &str) -> Vec<(String, Vec<f64>)> {
    let text = std::fs::read_to_string(fixture(name)).expect("fixture table");
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let mut fields = l.split_whitespace();
            let name = fields.next().expect("name field").to_string();
            let values = fields.map(|v| v.parse().expect("number")).collect();
            (name, values)
        })
        .collect()
}

/// A small deterministic generator for random test points.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        // splitmix64
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn uniform(&mut self, min: f64, max: f64) -> f64 {
        min + self.next_f64() * (max - min)
    }
}

/// Runs `gdaltransform ARGS` with `input` on stdin; rows of numbers from its stdout.
pub fn gdaltransform(args: &[&str], input: &str) -> Vec<Vec<f64>> {
    use std::io::Write;
    let mut child = std::process::Command::new("gdaltransform")
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("gdaltransform (GDAL command-line tools) must be installed");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.as_bytes())
        .expect("write to gdaltransform");
    let out = child.wait_with_output().expect("gdaltransform output");
    assert!(out.status.success(), "gdaltransform {args:?} failed");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            l.split_whitespace()
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}
