//! Exact disparity of a rectified pair of simulated views.
//!
//! Every pixel of one rectified view is traced back to its source pixel (inverse
//! rectification), its ray is cast into the height field of that view's date
//! ([`render::first_surface_point`]), and the surface point is projected into the other view
//! with the simulated sensor. The point counts only when the other view's own ray through that
//! pixel meets the same point: otherwise it is hidden there (occlusion) or the scene changed
//! between the dates. No interpolation, no LiDAR sampling: the disparity the rectification
//! implies, exactly.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::city::HeightField;
use super::render::first_surface_point;
use super::sensor::SensorModel;
use super::Scene;
use std::path::Path;

use crate::dsm::InputImage;
use crate::gt::{self, GtError, GtOptions, Lidar, WindowRecord};
use crate::image::Image;
use crate::pairs::PairAssessment;
use crate::rectify::{Affine2, RectifyingTransforms};

/// Two surface points closer than this (metres) are the same point.
pub const SAME_POINT_TOLERANCE_M: f64 = 0.35;

/// One view as seen from a rectified grid.
pub struct RectifiedView<'a> {
    pub sensor: &'a SensorModel,
    pub field: &'a HeightField,
    /// Source GDAL pixels → rectified pixels.
    pub rectifying: Affine2,
    /// Size of the source image (pixels): a match outside it has no pixel to match.
    pub image_size_px: (usize, usize),
    /// Size of the rectified grid.
    pub grid_size_px: (usize, usize),
}

impl RectifiedView<'_> {
    fn sees(&self, col: f64, row: f64) -> bool {
        let (w, h) = self.image_size_px;
        (0.0..w as f64).contains(&col) && (0.0..h as f64).contains(&row)
    }
}

/// Counts of what happened to the pixels of a grid.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PairTruthStats {
    pub pixels: usize,
    pub with_disparity: usize,
    /// The ray left the scene's grid.
    pub outside: usize,
    /// Hidden in the other view, or changed between the two dates.
    pub hidden_or_changed: usize,
    /// Largest |row difference| of the matches after rectification (pixels): how far the
    /// rectification is from exact epipolar geometry.
    pub max_row_difference_px: f64,
}

/// The exact disparity `d = x_from − x_to` of every pixel of the `width`×`height` rectified
/// grid of `from` (NaN where there is no visible correspondence), and its statistics.
pub fn exact_disparity(
    from: &RectifiedView,
    to: &RectifiedView,
    width: usize,
    height: usize,
) -> (Image<f32>, PairTruthStats) {
    let Some(unrectify) = from.rectifying.inverse() else {
        let nan = Image::filled(width, height, f32::NAN);
        return (nan, PairTruthStats::default());
    };
    let rows: Vec<(Vec<f32>, PairTruthStats)> = (0..height)
        .into_par_iter()
        .map(|y| {
            let mut stats = PairTruthStats::default();
            let row = (0..width)
                .map(|x| {
                    let (col, r) = unrectify.apply(x as f64, y as f64);
                    match correspondence(from, to, col, r) {
                        Match::Outside => {
                            stats.outside += 1;
                            f32::NAN
                        }
                        Match::Hidden => {
                            stats.hidden_or_changed += 1;
                            f32::NAN
                        }
                        Match::Seen { x_to, y_to } => {
                            stats.with_disparity += 1;
                            stats.max_row_difference_px =
                                stats.max_row_difference_px.max((y_to - y as f64).abs());
                            (x as f64 - x_to) as f32
                        }
                    }
                })
                .collect();
            (row, stats)
        })
        .collect();
    let mut stats = PairTruthStats {
        pixels: width * height,
        ..PairTruthStats::default()
    };
    let mut data = Vec::with_capacity(width * height);
    for (row, s) in rows {
        data.extend(row);
        stats.with_disparity += s.with_disparity;
        stats.outside += s.outside;
        stats.hidden_or_changed += s.hidden_or_changed;
        stats.max_row_difference_px = stats.max_row_difference_px.max(s.max_row_difference_px);
    }
    let image = Image {
        width,
        height,
        data,
    };
    (image, stats)
}

enum Match {
    Outside,
    Hidden,
    Seen { x_to: f64, y_to: f64 },
}

fn correspondence(from: &RectifiedView, to: &RectifiedView, col: f64, row: f64) -> Match {
    let Some(p) = first_surface_point(from.field, from.sensor, col, row) else {
        return Match::Outside;
    };
    let (col_to, row_to) = to.sensor.project_local(p);
    if !to.sees(col_to, row_to) {
        return Match::Outside;
    }
    let Some(q) = first_surface_point(to.field, to.sensor, col_to, row_to) else {
        return Match::Outside;
    };
    let gap_m = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
    if gap_m > SAME_POINT_TOLERANCE_M {
        return Match::Hidden;
    }
    let (x_to, y_to) = to.rectifying.apply(col_to, row_to);
    let (w, h) = to.grid_size_px;
    if !(0.0..w as f64).contains(&x_to) || !(0.0..h as f64).contains(&y_to) {
        return Match::Outside;
    }
    Match::Seen { x_to, y_to }
}

/// Exact disparities of views `k_ref`/`k_tgt` of `scene` for a rectification: on the
/// reference grid (`x_ref − x_tgt`) and on the target grid (`x_tgt − x_ref`, the flipped pair).
pub fn pair_exact_disparity(
    scene: &Scene,
    k_ref: usize,
    k_tgt: usize,
    transforms: &RectifyingTransforms,
) -> ([Image<f32>; 2], [PairTruthStats; 2]) {
    let (field_ref, field_tgt) = (scene.view_field(k_ref), scene.view_field(k_tgt));
    let (w, h) = (transforms.width, transforms.height);
    let size = scene.config.size_px;
    let view = |k: usize, field, rectifying| RectifiedView {
        sensor: &scene.views[k].sensor,
        field,
        rectifying,
        image_size_px: (size, size),
        grid_size_px: (w, h),
    };
    let reference = view(k_ref, &field_ref, transforms.reference);
    let target = view(k_tgt, &field_tgt, transforms.target);
    let (on_ref, stats_ref) = exact_disparity(&reference, &target, w, h);
    let (on_tgt, stats_tgt) = exact_disparity(&target, &reference, w, h);
    ([on_ref, on_tgt], [stats_ref, stats_tgt])
}

/// What `dsmtiles sim --pair-truth` wrote for one pair.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PairTruthRecord {
    pub reference_view: usize,
    pub target_view: usize,
    /// The views' files, relative to the output folder.
    pub reference_image: String,
    pub target_image: String,
    /// Folder of the pair's rasters, relative to the output folder.
    pub folder: String,
    pub transforms: RectifyingTransforms,
    pub reference_grid: PairTruthStats,
    pub target_grid: PairTruthStats,
    pub windows_kept: usize,
    pub windows_total: usize,
}

/// Rectifies views `k_ref`/`k_tgt` of the scene written in `scene_dir` as the ground-truth
/// tool does (affine cameras over the truth box, pointing correction, target shifted so the
/// smallest disparity is positive), replaces the LiDAR disparity by the exact one, and writes
/// the pair's rasters and training windows under `out_dir/<folder>/`.
pub fn write_pair_truth(
    scene: &Scene,
    images: &[InputImage],
    lidar: &Lidar,
    (k_ref, k_tgt): (usize, usize),
    options: &GtOptions,
    out_dir: &Path,
) -> Result<(PairTruthRecord, Vec<WindowRecord>), GtError> {
    let n = scene.views.len().min(images.len());
    if k_ref >= n || k_tgt >= n || k_ref == k_tgt {
        return Err(GtError::Option {
            name: "pair-truth",
            value: format!("{k_ref},{k_tgt}"),
            why: "needs two different view indices of the scene",
        });
    }
    let mut gt = gt::pair_ground_truth(lidar, &images[k_ref], &images[k_tgt], options)?;
    let ([on_ref, on_tgt], [stats_ref, stats_tgt]) =
        pair_exact_disparity(scene, k_ref, k_tgt, &gt.transforms);
    gt.sparse = mask_outside(on_ref, &gt.pair.reference_mask);
    gt.dense = gt.sparse.clone();
    gt.sparse_flipped = mask_outside(on_tgt, &gt.pair.target_mask);
    gt.dense_flipped = gt.sparse_flipped.clone();
    let folder = format!("pair_{k_ref:02}_{k_tgt:02}");
    let dir = out_dir.join(&folder);
    std::fs::create_dir_all(&dir).map_err(|e| GtError::Write {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    gt::write_pair_rasters(&dir, &gt)?;
    let assessment = assessment_of(lidar, images, (k_ref, k_tgt), options)?;
    let windows = gt::write_windows(out_dir, &folder, 0, &assessment, &gt, options)?;
    let record = PairTruthRecord {
        reference_view: k_ref,
        target_view: k_tgt,
        reference_image: format!("../{}", scene.views[k_ref].file),
        target_image: format!("../{}", scene.views[k_tgt].file),
        folder,
        transforms: gt.transforms,
        reference_grid: stats_ref,
        target_grid: stats_tgt,
        windows_kept: windows.iter().filter(|w| w.reference.is_some()).count(),
        windows_total: windows.len(),
    };
    Ok((record, windows))
}

fn mask_outside(mut disparity: Image<f32>, valid: &Image<bool>) -> Image<f32> {
    for (d, &ok) in disparity.data.iter_mut().zip(&valid.data) {
        if !ok {
            *d = f32::NAN;
        }
    }
    disparity
}

/// The pair's viewing geometry as the pair selection scores it, in the order asked.
fn assessment_of(
    lidar: &Lidar,
    images: &[InputImage],
    (k_ref, k_tgt): (usize, usize),
    options: &GtOptions,
) -> Result<PairAssessment, GtError> {
    let report = gt::assess_gt_pairs(lidar, images, options)?;
    let found = report
        .pairs
        .into_iter()
        .find(|p| {
            (p.reference, p.target) == (k_ref, k_tgt) || (p.reference, p.target) == (k_tgt, k_ref)
        })
        .ok_or_else(|| GtError::NoOverlap {
            lidar: lidar.path.clone(),
            detail: format!("views {k_ref} and {k_tgt} have no common view of the scene"),
        })?;
    Ok(if found.reference == k_ref {
        found
    } else {
        PairAssessment {
            reference: k_ref,
            target: k_tgt,
            reference_name: found.target_name.clone(),
            target_name: found.reference_name.clone(),
            incidence_reference_deg: found.incidence_target_deg,
            incidence_target_deg: found.incidence_reference_deg,
            ..found
        }
    })
}
