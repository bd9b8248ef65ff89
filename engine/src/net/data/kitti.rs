//! KITTI stereo 2012 / 2015 training sets: 16-bit PNG disparity / 256, 0 = no ground truth.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::images::{read_png_gray, read_png_raw};
use super::{list_files, StereoSample, StereoSource};
use crate::image::Image;
use crate::net::NetError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum KittiYear {
    #[serde(rename = "2012")]
    Y2012,
    #[serde(rename = "2015")]
    Y2015,
}

impl KittiYear {
    /// (left, right, disparity) folder names of the training set.
    fn folders(self) -> (&'static str, &'static str, &'static str) {
        match self {
            KittiYear::Y2012 => ("colored_0", "colored_1", "disp_occ"),
            KittiYear::Y2015 => ("image_2", "image_3", "disp_occ_0"),
        }
    }
}

#[derive(Debug)]
pub struct KittiSource {
    items: Vec<(PathBuf, PathBuf, PathBuf)>,
    root: String,
}

impl KittiSource {
    pub fn new(root: &Path, year: KittiYear) -> Result<Self, NetError> {
        let (l, r, d) = year.folders();
        let mut items = vec![];
        for disp in list_files(&root.join(d), "png")? {
            let Some(name) = disp.file_name() else {
                continue;
            };
            let (lp, rp) = (root.join(l).join(name), root.join(r).join(name));
            if lp.is_file() && rp.is_file() {
                items.push((lp, rp, disp));
            }
        }
        if items.is_empty() {
            return Err(NetError::data(
                root.display(),
                format!("no KITTI samples: expected {l}/, {r}/ and {d}/ with matching PNG names"),
            ));
        }
        Ok(Self {
            items,
            root: root.display().to_string(),
        })
    }
}

/// KITTI disparity PNG: `value / 256` pixels, 0 → NaN (no ground truth).
pub fn read_kitti_disparity(path: &Path) -> Result<Image<f32>, NetError> {
    let (w, h, c, v) = read_png_raw(path)?;
    if c != 1 {
        return Err(NetError::data(
            path.display(),
            format!("KITTI disparity must be a one-channel 16-bit PNG, found {c} channels"),
        ));
    }
    let data = v
        .into_iter()
        .map(|x| if x == 0.0 { f32::NAN } else { x / 256.0 })
        .collect();
    Ok(Image {
        width: w,
        height: h,
        data,
    })
}

impl StereoSource for KittiSource {
    fn name(&self) -> String {
        format!("kitti:{}", self.root)
    }
    fn len(&self) -> usize {
        self.items.len()
    }
    fn load(&self, index: usize) -> Result<StereoSample, NetError> {
        let (l, r, d) = &self.items[index % self.items.len()];
        StereoSample {
            left: read_png_gray(l)?,
            right: read_png_gray(r)?,
            disparity: read_kitti_disparity(d)?,
        }
        .check(&d.display().to_string())
    }
}
