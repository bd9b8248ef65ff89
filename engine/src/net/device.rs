//! Compute devices for the network.

use std::sync::Once;

static LOAD_CUDA: Once = Once::new();

/// Make libtorch's CUDA backend available when this machine has it.
///
/// The linker's default `--as-needed` drops `libtorch_cuda.so` from a tch binary (nothing
/// refers to it by symbol), so CUDA would stay invisible. Loading it here registers the
/// CUDA backend; on a machine without the CUDA libraries the load fails quietly and
/// libtorch runs on CPU.
pub fn load_cuda_backend() {
    LOAD_CUDA.call_once(|| {
        // SAFETY: dlopen with a valid NUL-terminated name; the handle is kept for the
        // process lifetime on purpose (the backend must stay registered).
        let name = c"libtorch_cuda.so";
        let handle = unsafe { libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
        if handle.is_null() {
            tracing::debug!("libtorch CUDA backend not loaded: running on CPU");
        }
    });
}

/// The best available device: the first CUDA device when there is one, else CPU.
pub fn default_device() -> tch::Device {
    load_cuda_backend();
    tch::Device::cuda_if_available()
}
