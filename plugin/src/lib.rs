//! The Rust side of the GDAL driver `DSMTILES`, called from the C++ shim in `cpp/`.

use std::ffi::{c_char, c_int, CStr};

/// Connection strings look like `DSMTILES:http://HOST:PORT/layers/LAYER`.
pub const CONNECTION_PREFIX: &CStr = c"DSMTILES:";

/// Whether a dataset name is a DSMTILES connection string.
pub fn is_connection_string(name: &str) -> bool {
    name.len() >= CONNECTION_PREFIX.count_bytes()
        && name[..CONNECTION_PREFIX.count_bytes()].eq_ignore_ascii_case("DSMTILES:")
}

extern "C" {
    fn dsmtiles_register_driver();
}

/// GDAL's plugin entry point: registers the `DSMTILES` driver.
#[no_mangle]
#[allow(non_snake_case)]
pub extern "C" fn GDALRegister_DSMTILES() {
    // SAFETY: the C++ registration takes no arguments and is idempotent.
    unsafe { dsmtiles_register_driver() }
}

#[no_mangle]
pub extern "C" fn dsmtiles_connection_prefix() -> *const c_char {
    CONNECTION_PREFIX.as_ptr()
}

/// # Safety
/// `filename` is NULL or a NUL-terminated string (GDAL's `GDALOpenInfo::pszFilename`).
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_identify(filename: *const c_char) -> c_int {
    if filename.is_null() {
        return 0;
    }
    // SAFETY: non-null and NUL-terminated per the contract above.
    let name = unsafe { CStr::from_ptr(filename) };
    c_int::from(name.to_str().is_ok_and(is_connection_string))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifies_by_prefix_only() {
        assert!(is_connection_string(
            "DSMTILES:http://127.0.0.1:8080/layers/demo"
        ));
        assert!(is_connection_string("dsmtiles:http://h/layers/x"));
        assert!(!is_connection_string("/data/dsm.tif"));
        assert!(!is_connection_string("DSM"));
        assert!(!is_connection_string("DSMTÍLES:x"));
    }
}
