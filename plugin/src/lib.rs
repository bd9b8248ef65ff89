//! The Rust side of the GDAL driver `DSMTILES`, called from the C++ shim in `cpp/`.
//!
//! A dataset is a dsmtiles layer: `DSMTILES:http://HOST:PORT/layers/LAYER`. Its full
//! resolution is the layer's max zoom of the WebMercatorQuad grid; each lower zoom down to
//! the one where the layer fits in a few tiles is an overview. Blocks are the server's
//! 256×256 Float32 GeoTIFF tiles, one HTTP request each.

mod connection;
mod ffi;
mod mercator;

pub use connection::{Connection, OpenOptions, TileRead};
pub use mercator::{DatasetLayout, TileRange};

/// Connection strings look like `DSMTILES:http://HOST:PORT/layers/LAYER`.
pub const CONNECTION_PREFIX: &str = "DSMTILES:";

/// Whether a dataset name is a DSMTILES connection string.
pub fn is_connection_string(name: &str) -> bool {
    name.get(..CONNECTION_PREFIX.len())
        .is_some_and(|prefix| prefix.eq_ignore_ascii_case(CONNECTION_PREFIX))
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
