//! SceneFlow (FlyingThings3D / Driving / Monkaa): PNG images, PFM disparity (dense, left view).

use std::path::{Path, PathBuf};

use super::images::{read_pfm, read_png_gray};
use super::{list_files, StereoSample, StereoSource};
use crate::net::NetError;

/// Pairs `left/NAME.png`, `right/NAME.png` and `disparity/NAME.pfm` by file stem.
#[derive(Debug)]
pub struct SceneFlowSource {
    items: Vec<(PathBuf, PathBuf, PathBuf)>,
    root: String,
}

impl SceneFlowSource {
    pub fn new(left: &Path, right: &Path, disparity: &Path) -> Result<Self, NetError> {
        let mut items = vec![];
        for pfm in list_files(disparity, "pfm")? {
            let Some(stem) = pfm.file_stem().map(|s| s.to_os_string()) else {
                continue;
            };
            let l = left.join(&stem).with_extension("png");
            let r = right.join(&stem).with_extension("png");
            if l.is_file() && r.is_file() {
                items.push((l, r, pfm));
            }
        }
        if items.is_empty() {
            return Err(NetError::data(
                disparity.display(),
                format!(
                    "no SceneFlow samples: no NAME.pfm here with NAME.png in both {} and {}",
                    left.display(),
                    right.display()
                ),
            ));
        }
        Ok(Self {
            items,
            root: disparity.display().to_string(),
        })
    }
}

impl StereoSource for SceneFlowSource {
    fn name(&self) -> String {
        format!("sceneflow:{}", self.root)
    }
    fn len(&self) -> usize {
        self.items.len()
    }
    fn load(&self, index: usize) -> Result<StereoSample, NetError> {
        let (l, r, d) = &self.items[index % self.items.len()];
        let disparity = read_pfm(d)?;
        StereoSample {
            left: read_png_gray(l)?,
            right: read_png_gray(r)?,
            disparity,
        }
        .check(&d.display().to_string())
    }
}
