//! What the command tests share: running the real `dsmtiles` binary, and finding the
//! Pléiades data beside the project.
// Each test binary uses a part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `dsmtiles --log warn ARGS…`, its output captured.
pub fn dsmtiles(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dsmtiles"))
        .args(["--log", "warn"])
        .args(args)
        .output()
        .expect("running dsmtiles")
}

/// [`dsmtiles`], which must succeed.
pub fn succeed(args: &[&str]) {
    let out = dsmtiles(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `../shared/data/pleiades-s2p` (or `$DSMTILES_SHARED_DATA`), or `None` with a SKIP
/// message where it is absent (a fresh clone).
pub fn pleiades_data() -> Option<PathBuf> {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let found = std::env::var_os("DSMTILES_SHARED_DATA")
        .map(PathBuf::from)
        .into_iter()
        .chain([
            here.join("../../shared/data/pleiades-s2p"),
            here.join("../../../shared/data/pleiades-s2p"),
        ])
        .find(|d| d.join("pair/img_01.tif").exists());
    if found.is_none() {
        eprintln!("SKIP: ../shared/data/pleiades-s2p absent");
    }
    found
}
