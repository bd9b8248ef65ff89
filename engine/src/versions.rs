//! Versions of the native libraries this build links and runs with.

/// The libtorch (PyTorch) version this binary was built against and finds through its rpath.
pub const LIBTORCH_BUILT: &str = env!("DSMTILES_LIBTORCH_VERSION");

/// Versions of the native libraries in use, for `--version` and the server's `/health`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NativeVersions {
    pub libtorch: Option<String>,
    pub gdal: Option<String>,
    pub proj: Option<String>,
}

pub fn native_versions() -> NativeVersions {
    NativeVersions {
        libtorch: libtorch_version(),
        gdal: gdal_version(),
        proj: proj_version(),
    }
}

/// The libtorch version with the devices it sees at run time (this also links libtorch
/// into every binary, so the rpath is exercised wherever the engine is used).
#[cfg(feature = "net")]
fn libtorch_version() -> Option<String> {
    crate::net::device::load_cuda_backend();
    let cuda = match tch::Cuda::device_count() {
        0 => "no CUDA device".to_string(),
        n => format!("{n} CUDA device(s)"),
    };
    Some(format!(
        "{LIBTORCH_BUILT} ({cuda}, {} CPU threads)",
        tch::get_num_threads()
    ))
}

#[cfg(not(feature = "net"))]
fn libtorch_version() -> Option<String> {
    None
}

#[cfg(feature = "gis")]
fn gdal_version() -> Option<String> {
    Some(gdal::version::version_info("RELEASE_NAME"))
}

#[cfg(not(feature = "gis"))]
fn gdal_version() -> Option<String> {
    None
}

#[cfg(feature = "gis")]
fn proj_version() -> Option<String> {
    crate::gis::proj_runtime_version().ok()
}

#[cfg(not(feature = "gis"))]
fn proj_version() -> Option<String> {
    None
}
