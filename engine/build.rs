use std::path::Path;

// Binaries and tests of this crate find libtorch through an rpath, not LD_LIBRARY_PATH,
// and report the libtorch version they were built against.
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let libtorch = std::env::var("LIBTORCH").ok();
    if let Some(dir) = &libtorch {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
    let version = libtorch
        .as_deref()
        .and_then(|dir| std::fs::read_to_string(Path::new(dir).join("version.py")).ok())
        .and_then(|text| parse_torch_version(&text))
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=DSMTILES_LIBTORCH_VERSION={version}");
}

fn parse_torch_version(version_py: &str) -> Option<String> {
    let line = version_py.lines().find(|l| l.starts_with("__version__"))?;
    Some(line.split(['\'', '"']).nth(1)?.to_string())
}
