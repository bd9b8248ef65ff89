//! Helpers for the end-to-end tests: find (or build) the real binaries, run them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// `target/<profile>/` of the test binary that is running, e.g. `target/release`.
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(Path::parent)
        .expect("test binary lives in target/<profile>/deps")
        .to_path_buf()
}

/// Build the `dsmtiles` binary and the GDAL plugin in this test's profile, once per test process.
fn ensure_built() -> &'static PathBuf {
    static BUILT: OnceLock<PathBuf> = OnceLock::new();
    BUILT.get_or_init(|| {
        let dir = profile_dir();
        let profile = dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("debug")
            .to_string();
        let profile = if profile == "debug" {
            "dev".to_string()
        } else {
            profile
        };
        let status = Command::new(env!("CARGO"))
            .current_dir(workspace_root())
            .args([
                "build",
                "--profile",
                &profile,
                "-p",
                "dsmtiles-server",
                "-p",
                "dsmtiles-gdal-plugin",
            ])
            .status()
            .expect("run cargo build");
        assert!(
            status.success(),
            "cargo build of dsmtiles and the plugin failed"
        );
        install_plugin(&dir);
        dir
    })
}

/// GDAL loads plugins named `gdal_<DRIVER>.so` from GDAL_DRIVER_PATH.
fn install_plugin(profile_dir: &Path) {
    let plugin_dir = profile_dir.join("gdalplugins");
    std::fs::create_dir_all(&plugin_dir).expect("create gdalplugins dir");
    std::fs::copy(
        profile_dir.join("libdsmtiles_gdal.so"),
        plugin_dir.join("gdal_DSMTILES.so"),
    )
    .expect("copy libdsmtiles_gdal.so to gdalplugins/gdal_DSMTILES.so");
}

/// Path of the real `dsmtiles` binary.
pub fn dsmtiles_bin() -> PathBuf {
    ensure_built().join("dsmtiles")
}

/// Directory holding `gdal_DSMTILES.so`, for GDAL_DRIVER_PATH.
pub fn gdal_plugin_dir() -> PathBuf {
    ensure_built().join("gdalplugins")
}

/// Run `dsmtiles ARGS…` and capture its output.
pub fn dsmtiles(args: &[&str]) -> Output {
    Command::new(dsmtiles_bin())
        .args(args)
        .output()
        .expect("spawn dsmtiles")
}

/// `../shared/data/pleiades-s2p` beside the project, when present.
pub fn shared_data() -> Option<PathBuf> {
    let path = workspace_root().join("../shared/data/pleiades-s2p");
    path.is_dir().then_some(path)
}

pub fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

pub fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}
