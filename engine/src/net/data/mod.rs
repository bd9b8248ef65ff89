//! Training and evaluation data: stereo pairs with ground-truth disparity from SceneFlow
//! (PFM), KITTI 2012/2015 (16-bit PNG / 256, sparse), satellite ground-truth windows (a JSON
//! manifest of GeoTIFFs) and synthetic random-dot scenes with exact disparity.
//!
//! Every sample is grayscale `f32` with disparity in the pipeline's convention
//! (`left(x) ≈ right(x − d)`, `d >= 0` for these sources); unknown disparity is NaN.

pub mod images;
pub mod kitti;
pub mod satellite;
pub mod sceneflow;
pub mod synthetic;

use serde::{Deserialize, Serialize};

use super::NetError;
use crate::image::{GrayImage, Image};

/// One training pair with ground truth.
#[derive(Debug, Clone)]
pub struct StereoSample {
    pub left: GrayImage,
    pub right: GrayImage,
    /// Disparity of each left pixel; NaN where unknown (sparse ground truth).
    pub disparity: Image<f32>,
}

impl StereoSample {
    pub fn check(self, what: &str) -> Result<Self, NetError> {
        let (l, r, d) = (&self.left, &self.right, &self.disparity);
        if (l.width, l.height) != (r.width, r.height) || (l.width, l.height) != (d.width, d.height)
        {
            return Err(NetError::data(
                what,
                format!(
                    "left {}×{}, right {}×{} and disparity {}×{} differ in size",
                    l.width, l.height, r.width, r.height, d.width, d.height
                ),
            ));
        }
        Ok(self)
    }
}

/// A dataset of stereo samples, loaded on demand.
pub trait StereoSource: Send + Sync {
    fn name(&self) -> String;
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn load(&self, index: usize) -> Result<StereoSample, NetError>;
}

/// A data source as written in a training/evaluation config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum SourceSpec {
    /// SceneFlow: left/right image folders and a disparity (PFM) folder, paired by file stem.
    Sceneflow {
        left: std::path::PathBuf,
        right: std::path::PathBuf,
        disparity: std::path::PathBuf,
    },
    /// KITTI stereo 2012 or 2015 training folder.
    Kitti {
        root: std::path::PathBuf,
        year: kitti::KittiYear,
    },
    /// Satellite ground-truth windows listed in a manifest (see [`satellite`]).
    Satellite { manifest: std::path::PathBuf },
    /// Random-dot scenes generated on the fly.
    Synthetic(synthetic::SyntheticSpec),
}

impl SourceSpec {
    pub fn open(&self) -> Result<Box<dyn StereoSource>, NetError> {
        Ok(match self {
            SourceSpec::Sceneflow {
                left,
                right,
                disparity,
            } => Box::new(sceneflow::SceneFlowSource::new(left, right, disparity)?),
            SourceSpec::Kitti { root, year } => Box::new(kitti::KittiSource::new(root, *year)?),
            SourceSpec::Satellite { manifest } => {
                Box::new(satellite::SatelliteSource::from_manifest(manifest)?)
            }
            SourceSpec::Synthetic(spec) => Box::new(synthetic::SyntheticSource::new(spec.clone())?),
        })
    }
}

/// Files of `dir` with extension `ext`, sorted by name.
pub(crate) fn list_files(
    dir: &std::path::Path,
    ext: &str,
) -> Result<Vec<std::path::PathBuf>, NetError> {
    let entries = std::fs::read_dir(dir).map_err(|source| NetError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut files: Vec<_> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case(ext))
        })
        .collect();
    files.sort();
    Ok(files)
}
