use std::process::Command;

// Compiles the C++ driver shim against Debian's GDAL headers.
fn main() {
    println!("cargo:rerun-if-changed=cpp/dsmtiles_driver.cpp");
    let cflags = gdal_config("--cflags");
    let mut build = cc::Build::new();
    build
        .cpp(true)
        .file("cpp/dsmtiles_driver.cpp")
        .flag_if_supported("-std=c++17");
    for flag in cflags.split_whitespace() {
        build.flag(flag);
    }
    build.compile("dsmtiles_driver");
    for flag in gdal_config("--libs").split_whitespace() {
        if let Some(dir) = flag.strip_prefix("-L") {
            println!("cargo:rustc-link-search=native={dir}");
        } else if let Some(lib) = flag.strip_prefix("-l") {
            println!("cargo:rustc-link-lib=dylib={lib}");
        }
    }
}

fn gdal_config(arg: &str) -> String {
    let out = Command::new("gdal-config")
        .arg(arg)
        .output()
        .unwrap_or_else(|e| {
            panic!("gdal-config {arg} failed ({e}): run scripts/setup (libgdal-dev)")
        });
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}
