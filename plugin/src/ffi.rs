//! The C ABI the C++ shim calls. Every function catches panics: none may unwind into GDAL.

use std::ffi::{c_char, c_int, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::connection::{Connection, OpenOptions, TileRead};
use crate::mercator::TILE_SIZE_PX;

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
    c"DSMTILES:".as_ptr()
}

/// # Safety
/// `filename` is NULL or a NUL-terminated string (GDAL's `GDALOpenInfo::pszFilename`).
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_identify(filename: *const c_char) -> c_int {
    // SAFETY: per the contract above.
    let name = unsafe { optional_str(filename) };
    c_int::from(name.is_some_and(crate::is_connection_string))
}

/// # Safety
/// `ptr` is NULL or a NUL-terminated string.
unsafe fn optional_str<'a>(ptr: *const c_char) -> Option<&'a str> {
    if ptr.is_null() {
        return None;
    }
    // SAFETY: non-null and NUL-terminated per the contract above.
    unsafe { CStr::from_ptr(ptr) }.to_str().ok()
}

/// Copy `message` NUL-terminated into `buf` (truncated to `len`).
///
/// # Safety
/// `buf` is NULL or valid for `len` bytes.
unsafe fn write_error(buf: *mut c_char, len: usize, message: &str) {
    if buf.is_null() || len == 0 {
        return;
    }
    let bytes = message.as_bytes();
    let n = bytes.len().min(len - 1);
    // SAFETY: `buf` is valid for `len` bytes and `n < len`.
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), buf.cast::<u8>(), n);
        *buf.add(n) = 0;
    }
}

/// Open a connection string; NULL with `err` filled on failure.
///
/// # Safety
/// `name` is a NUL-terminated string; `options` is NULL or a NULL-terminated array of
/// NUL-terminated `KEY=VALUE` strings (GDAL's CSL); `err` is valid for `err_len` bytes.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_open(
    name: *const c_char,
    options: *const *const c_char,
    err: *mut c_char,
    err_len: usize,
) -> *mut Connection {
    let result = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: per the function's contract.
        let name = unsafe { optional_str(name) }.ok_or("connection string is not UTF-8")?;
        let url = name
            .get(crate::CONNECTION_PREFIX.len()..)
            .unwrap_or_default();
        // SAFETY: per the function's contract.
        let items = unsafe { csl_items(options) };
        let options = OpenOptions::parse(items.iter().map(String::as_str))?;
        Connection::open(url, options)
    }));
    match result {
        Ok(Ok(connection)) => Box::into_raw(Box::new(connection)),
        Ok(Err(message)) => {
            // SAFETY: per the function's contract.
            unsafe { write_error(err, err_len, &message) };
            std::ptr::null_mut()
        }
        Err(_) => {
            // SAFETY: per the function's contract.
            unsafe { write_error(err, err_len, "internal error while opening (panic)") };
            std::ptr::null_mut()
        }
    }
}

/// # Safety
/// `list` is NULL or a NULL-terminated array of NUL-terminated strings.
unsafe fn csl_items(list: *const *const c_char) -> Vec<String> {
    let mut items = Vec::new();
    if list.is_null() {
        return items;
    }
    let mut i = 0;
    loop {
        // SAFETY: the array is NULL-terminated, so every index up to the NULL is valid.
        let item = unsafe { *list.add(i) };
        if item.is_null() {
            break;
        }
        // SAFETY: each entry is NUL-terminated.
        items.push(
            unsafe { CStr::from_ptr(item) }
                .to_string_lossy()
                .into_owned(),
        );
        i += 1;
    }
    items
}

/// # Safety
/// `connection` came from `dsmtiles_open` and is not yet closed (or is NULL).
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_close(connection: *mut Connection) {
    if !connection.is_null() {
        // SAFETY: created by Box::into_raw in dsmtiles_open, closed once.
        drop(unsafe { Box::from_raw(connection) });
    }
}

/// Number of levels: 1 (full resolution) + overviews.
///
/// # Safety
/// `connection` is a live handle from `dsmtiles_open`.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_level_count(connection: *const Connection) -> c_int {
    // SAFETY: live handle per the contract.
    let connection = unsafe { &*connection };
    connection.layout.levels.len() as c_int
}

/// Zoom and raster size of a level (0 = full resolution).
///
/// # Safety
/// `connection` is a live handle; the out pointers are valid.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_level(
    connection: *const Connection,
    level: c_int,
    zoom: *mut c_int,
    width_px: *mut c_int,
    height_px: *mut c_int,
) -> c_int {
    // SAFETY: live handle per the contract.
    let connection = unsafe { &*connection };
    let Some(range) = usize::try_from(level)
        .ok()
        .and_then(|l| connection.layout.levels.get(l))
    else {
        return 0;
    };
    let (w, h) = connection.layout.size_px(level as usize);
    // SAFETY: out pointers valid per the contract.
    unsafe {
        *zoom = range.zoom as c_int;
        *width_px = w.min(i32::MAX as usize) as c_int;
        *height_px = h.min(i32::MAX as usize) as c_int;
    }
    1
}

/// GDAL geotransform of the full-resolution level (EPSG:3857 metres).
///
/// # Safety
/// `connection` is a live handle; `out` is valid for 6 doubles.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_geotransform(connection: *const Connection, out: *mut f64) {
    // SAFETY: live handle and 6 doubles per the contract.
    let (connection, out) = unsafe { (&*connection, std::slice::from_raw_parts_mut(out, 6)) };
    out.copy_from_slice(&connection.layout.geotransform());
}

/// The layer's height range in metres; 0 when the server does not report one.
///
/// # Safety
/// `connection` is a live handle; the out pointers are valid.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_height_range(
    connection: *const Connection,
    min_m: *mut f64,
    max_m: *mut f64,
) -> c_int {
    // SAFETY: live handle per the contract.
    let connection = unsafe { &*connection };
    match connection.layer.height_range_m {
        Some((lo, hi)) => {
            // SAFETY: out pointers valid per the contract.
            unsafe {
                *min_m = lo;
                *max_m = hi;
            }
            1
        }
        None => 0,
    }
}

/// The band's description (`which` 0), the heights' vertical reference (1; "" for a
/// confidence) or the band's unit (2; "" for a confidence).
///
/// # Safety
/// `connection` is a live handle.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_height_label(
    connection: *const Connection,
    which: c_int,
) -> *const c_char {
    // SAFETY: live handle per the contract.
    let labels = unsafe { &*connection }.band_labels();
    labels[usize::try_from(which).unwrap_or(0).min(2)].as_ptr()
}

/// The tile behind block (`block_x`, `block_y`) of a level.
fn block_tile(
    connection: &Connection,
    level: c_int,
    block_x: c_int,
    block_y: c_int,
) -> Option<(u32, u32, u32)> {
    let range = connection.layout.levels.get(usize::try_from(level).ok()?)?;
    let (bx, by) = (u32::try_from(block_x).ok()?, u32::try_from(block_y).ok()?);
    (bx < range.tiles_x() && by < range.tiles_y()).then_some((
        range.zoom,
        range.x0 + bx,
        range.y0 + by,
    ))
}

/// Read one 256×256 block into `buf`: 0 data, 1 no data (filled with NaN), -1 error (`err` filled).
///
/// # Safety
/// `connection` is a live handle; `buf` is valid for 256×256 floats; `err` for `err_len` bytes.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_read_block(
    connection: *const Connection,
    level: c_int,
    block_x: c_int,
    block_y: c_int,
    buf: *mut f32,
    err: *mut c_char,
    err_len: usize,
) -> c_int {
    // SAFETY: live handle and buffer size per the contract.
    let (connection, out) = unsafe {
        (
            &*connection,
            std::slice::from_raw_parts_mut(buf, TILE_SIZE_PX * TILE_SIZE_PX),
        )
    };
    let result = catch_unwind(AssertUnwindSafe(|| {
        let (z, x, y) = block_tile(connection, level, block_x, block_y).ok_or_else(|| {
            format!("block ({block_x}, {block_y}) of level {level} is outside the dataset")
        })?;
        connection.read_tile(z, x, y)
    }))
    .unwrap_or_else(|_| Err("internal error while reading a tile (panic)".to_string()));
    match result {
        Ok(TileRead::Data(values)) => {
            out.copy_from_slice(&values);
            0
        }
        Ok(TileRead::Empty) => {
            out.fill(f32::NAN);
            1
        }
        Err(message) => {
            // SAFETY: per the function's contract.
            unsafe { write_error(err, err_len, &message) };
            -1
        }
    }
}

/// Fetch the tiles of blocks `[bx0, bx1] × [by0, by1]` of a level in parallel, ahead of
/// the `dsmtiles_read_block` calls that follow.
///
/// # Safety
/// `connection` is a live handle.
#[no_mangle]
pub unsafe extern "C" fn dsmtiles_prefetch_blocks(
    connection: *const Connection,
    level: c_int,
    bx0: c_int,
    by0: c_int,
    bx1: c_int,
    by1: c_int,
) {
    // SAFETY: live handle per the contract.
    let connection = unsafe { &*connection };
    let _ = catch_unwind(AssertUnwindSafe(|| {
        let tiles: Vec<_> = (by0..=by1)
            .flat_map(|by| (bx0..=bx1).map(move |bx| (bx, by)))
            .filter_map(|(bx, by)| block_tile(connection, level, bx, by))
            .collect();
        connection.prefetch(&tiles);
    }));
}
