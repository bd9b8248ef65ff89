//! The dsmtiles service (axum) and the command-line jobs behind the `dsmtiles` binary.

pub mod api;
pub mod child_tiles;
pub mod cli;
pub mod cmd_camera;
pub mod cmd_demo;
pub mod cmd_dsm;
pub mod cmd_eval;
pub mod cmd_gt;
pub mod cmd_serve;
pub mod cmd_sim;
pub mod cmd_train;
pub mod compute;
pub mod jobs;
pub mod layer;
pub mod matcher_factory;
pub mod metrics;
pub mod pipeline_source;
pub mod problem;
pub mod raster_source;
pub mod sgm_settings;
pub mod source;
pub mod stac;
pub mod tile_cache;

use std::path::Path;

/// Write a file so that readers never see it half-written: a temporary file beside it,
/// then a rename.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    std::io::Write::write_all(&mut tmp, bytes)?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}
