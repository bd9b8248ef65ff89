//! The dsmtiles service (axum) and the command-line jobs behind the `dsmtiles` binary.

pub mod api;
pub mod area;
pub mod child_tiles;
pub mod cli;
pub mod cmd_camera;
pub mod cmd_compare;
pub mod cmd_demo;
pub mod cmd_dsm;
pub mod cmd_dtm;
pub mod cmd_eval;
pub mod cmd_gt;
pub mod cmd_ortho;
pub mod cmd_serve;
pub mod cmd_sim;
pub mod cmd_train;
pub mod comparison;
pub mod compute;
pub mod contours;
pub mod cors;
pub mod gdal_wms;
pub mod heights;
pub mod interrupt;
pub mod jobs;
pub mod layer;
pub mod matcher_factory;
pub mod metrics;
pub mod pages;
pub mod pipeline_source;
pub mod point_cloud;
pub mod problem;
pub mod profile;
pub mod raster_source;
pub mod sgm_settings;
pub mod source;
pub mod stac;
pub mod statistics;
pub mod tile_cache;
pub mod wmts;

use std::path::Path;

/// Caps GDAL's block cache, which defaults to 5 % of the machine's memory and so, left alone,
/// grows with the area written or the tiles served rather than with the work at hand (a
/// 9 172² cell COG copy alone peaked at 589 MiB). A user's own `GDAL_CACHEMAX` wins. Call it
/// before the first raster I/O: GDAL reads the setting once.
pub fn bound_gdal_block_cache(mib: u32) {
    if std::env::var_os("GDAL_CACHEMAX").is_none() {
        if let Err(e) = gdal::config::set_config_option("GDAL_CACHEMAX", &mib.to_string()) {
            tracing::warn!("could not bound GDAL's block cache: {e}");
        }
    }
}

/// Write a file so that readers never see it half-written: a temporary file beside it,
/// then a rename.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    let _on_interrupt = engine::partial::remove_on_interrupt(tmp.path());
    std::io::Write::write_all(&mut tmp, bytes)?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}
