//! Satellite ground-truth windows (from LiDAR through the cameras), listed in a manifest.
//!
//! Manifest format (JSON, version 1), paths relative to the manifest's folder:
//! ```json
//! {
//!   "version": 1,
//!   "windows": [
//!     { "id": "pair03_r12_c07",
//!       "reference": "pair03/r12_c07_ref.tif",
//!       "target": "pair03/r12_c07_tgt.tif",
//!       "disparity": "pair03/r12_c07_disp.tif" }
//!   ]
//! }
//! ```
//! `reference` / `target`: one-band TIFFs (any sample type) of an epipolar-rectified window;
//! `disparity`: one-band float32 TIFF on the reference grid, in pixels, with the pipeline's
//! convention `reference(x) ≈ target(x − d)` and `d >= 0` (shift the target beforehand for
//! pairs with negative disparities, as the matcher does), NaN where there is no ground truth.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::images::read_tiff_gray;
use super::{StereoSample, StereoSource};
use crate::net::NetError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SatelliteManifest {
    pub version: u32,
    pub windows: Vec<SatelliteWindow>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SatelliteWindow {
    #[serde(default)]
    pub id: String,
    pub reference: PathBuf,
    pub target: PathBuf,
    pub disparity: PathBuf,
}

#[derive(Debug)]
pub struct SatelliteSource {
    dir: PathBuf,
    manifest_path: String,
    windows: Vec<SatelliteWindow>,
}

impl SatelliteSource {
    pub fn from_manifest(path: &Path) -> Result<Self, NetError> {
        let text = std::fs::read_to_string(path).map_err(|source| NetError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let manifest: SatelliteManifest = serde_json::from_str(&text).map_err(|e| {
            NetError::data(path.display(), format!("not a satellite manifest: {e}"))
        })?;
        if manifest.version != 1 {
            return Err(NetError::data(
                path.display(),
                format!(
                    "manifest version {} (this build reads version 1)",
                    manifest.version
                ),
            ));
        }
        if manifest.windows.is_empty() {
            return Err(NetError::data(path.display(), "manifest lists no windows"));
        }
        Ok(Self {
            dir: path.parent().map(Path::to_path_buf).unwrap_or_default(),
            manifest_path: path.display().to_string(),
            windows: manifest.windows,
        })
    }
}

impl StereoSource for SatelliteSource {
    fn name(&self) -> String {
        format!("satellite:{}", self.manifest_path)
    }
    fn len(&self) -> usize {
        self.windows.len()
    }
    fn load(&self, index: usize) -> Result<StereoSample, NetError> {
        let w = &self.windows[index % self.windows.len()];
        let disparity_path = self.dir.join(&w.disparity);
        StereoSample {
            left: read_tiff_gray(&self.dir.join(&w.reference))?,
            right: read_tiff_gray(&self.dir.join(&w.target))?,
            disparity: read_tiff_gray(&disparity_path)?,
        }
        .check(&disparity_path.display().to_string())
    }
}
