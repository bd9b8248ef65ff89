//! Height errors of predicted disparities: each window pixel's disparity triangulated
//! through the two views' RPCs, against the height its true disparity triangulates to.
//!
//! Needs the geometry of the windows: `pairs.json` (the rectifying transforms of each pair
//! and its views) and `windows.csv` (where each window lies, shifted or flipped) beside the
//! manifest, as `dsmtiles sim --pair-truth` writes them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::camera::Rpc;
use crate::dsm;
use crate::rectify::{Affine2, RectifyingTransforms};
use crate::triangulate::{intersect, TriangulateConfig};

use super::NetError;

/// Every `STRIDE`-th pixel in each direction is triangulated (the errors are smooth).
const STRIDE: usize = 2;

#[derive(Debug, Clone, Deserialize)]
struct PairEntry {
    reference_view: usize,
    target_view: usize,
    #[serde(default)]
    reference_image: Option<String>,
    #[serde(default)]
    target_image: Option<String>,
    folder: String,
    transforms: RectifyingTransforms,
}

/// Where one window lies and how to triangulate its pixels.
#[derive(Debug, Clone)]
pub struct WindowGeometry {
    /// The window's disparities are the grid's plus this.
    pub shift_px: i64,
    pub col0_px: usize,
    pub row0_px: usize,
    /// Rectified pixels → source pixels, of the window's reference and target views (the
    /// pair's target and reference when the window is flipped).
    pub unrectify_reference: Affine2,
    pub unrectify_target: Affine2,
    pub camera_reference: Rpc,
    pub camera_target: Rpc,
    pub triangulation: TriangulateConfig,
}

/// The windows' geometry by window id, when the files are beside `manifest`; `None` when
/// they are not (a dataset without cameras).
pub fn window_geometry(
    manifest: &Path,
) -> Result<Option<HashMap<String, WindowGeometry>>, NetError> {
    let dir = manifest.parent().unwrap_or(Path::new("."));
    let (pairs_path, windows_path) = (dir.join("pairs.json"), dir.join("windows.csv"));
    if !pairs_path.is_file() || !windows_path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&pairs_path).map_err(|source| NetError::Io {
        path: pairs_path.display().to_string(),
        source,
    })?;
    let pairs: Vec<PairEntry> = serde_json::from_str(&text)
        .map_err(|e| NetError::data(pairs_path.display(), format!("not a pairs.json: {e}")))?;
    let mut cameras: HashMap<String, (Rpc, Rpc, &PairEntry)> = HashMap::new();
    for pair in &pairs {
        let image = |name: &Option<String>, view: usize| -> PathBuf {
            dir.join(
                name.clone()
                    .unwrap_or_else(|| format!("../view_{view:02}.tif")),
            )
        };
        let paths = [
            image(&pair.reference_image, pair.reference_view),
            image(&pair.target_image, pair.target_view),
        ];
        let images = dsm::open_images(&paths)
            .map_err(|e| NetError::data(pairs_path.display(), e.to_string()))?;
        cameras.insert(
            pair.folder.clone(),
            (images[0].rpc.clone(), images[1].rpc.clone(), pair),
        );
    }
    let csv = std::fs::read_to_string(&windows_path).map_err(|source| NetError::Io {
        path: windows_path.display().to_string(),
        source,
    })?;
    let mut out = HashMap::new();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| NetError::data(windows_path.display(), format!("no column {name}")))
    };
    let (c_id, c_col, c_row, c_action, c_shift) = (
        column("id")?,
        column("col0_px")?,
        column("row0_px")?,
        column("action")?,
        column("shift_px")?,
    );
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let Some(id) = f.get(c_id) else { continue };
        let flipped = match f.get(c_action).copied() {
            Some("canonical") | Some("shifted") => false,
            Some("flipped") => true,
            _ => continue,
        };
        let Some((folder, _)) = id.rsplit_once("_r") else {
            continue;
        };
        let Some((rpc_ref, rpc_tgt, pair)) = cameras.get(folder) else {
            continue;
        };
        let number = |i: usize| f.get(i).and_then(|v| v.parse::<i64>().ok());
        let (Some(col0), Some(row0), Some(shift)) = (number(c_col), number(c_row), number(c_shift))
        else {
            continue;
        };
        let t = &pair.transforms;
        let (rect_ref, rect_tgt, cam_ref, cam_tgt) = if flipped {
            (t.target, t.reference, rpc_tgt, rpc_ref)
        } else {
            (t.reference, t.target, rpc_ref, rpc_tgt)
        };
        let (Some(unrectify_reference), Some(unrectify_target)) =
            (rect_ref.inverse(), rect_tgt.inverse())
        else {
            return Err(NetError::data(
                pairs_path.display(),
                format!("pair {folder}: a rectifying transform is not invertible"),
            ));
        };
        out.insert(
            id.to_string(),
            WindowGeometry {
                shift_px: shift,
                col0_px: col0 as usize,
                row0_px: row0 as usize,
                unrectify_reference,
                unrectify_target,
                camera_reference: cam_ref.clone(),
                camera_target: cam_tgt.clone(),
                triangulation: TriangulateConfig {
                    start_height_m: cam_ref.height_off,
                    ..TriangulateConfig::default()
                },
            },
        );
    }
    Ok(Some(out))
}

/// Height (m) of window pixel `(u, v)` with window disparity `d`; `None` when it does not
/// triangulate.
pub fn height_of(g: &WindowGeometry, u: usize, v: usize, d: f32) -> Option<f64> {
    let d_grid = d as f64 - g.shift_px as f64;
    let (x, y) = ((g.col0_px + u) as f64, (g.row0_px + v) as f64);
    let reference = g.unrectify_reference.apply(x, y);
    let target = g.unrectify_target.apply(x - d_grid, y);
    intersect(
        &g.camera_reference,
        &g.camera_target,
        reference,
        target,
        &g.triangulation,
    )
    .map(|p| p.h_m)
}

/// Height errors of a set of predictions.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HeightMetrics {
    /// Pixels compared (every second pixel of each window in both directions).
    pub pixels: usize,
    pub median_abs_error_m: f64,
    pub mean_abs_error_m: f64,
    /// Share of the truth's pixels predicted within 1 m of their true height (holes count
    /// as misses).
    pub within_1m: f64,
    /// Share of the truth's pixels the predictions cover (predictions may leave holes).
    pub completeness: f64,
}

#[derive(Debug, Default)]
pub struct HeightAccumulator {
    errors_m: Vec<f64>,
    truth_pixels: usize,
}

impl HeightAccumulator {
    /// Adds one window: predicted and true disparities, row-major `width` wide.
    pub fn add(
        &mut self,
        g: &WindowGeometry,
        predicted: &[f32],
        truth: &[f32],
        width: usize,
        max_disparity: f32,
    ) {
        let height = truth.len() / width.max(1);
        for v in (0..height).step_by(STRIDE) {
            for u in (0..width).step_by(STRIDE) {
                let i = v * width + u;
                let t = truth[i];
                if !(t.is_finite() && t > 0.0 && t < max_disparity) {
                    continue;
                }
                let Some(h_true) = height_of(g, u, v, t) else {
                    continue;
                };
                self.truth_pixels += 1;
                let p = predicted[i];
                if let Some(h) = p.is_finite().then(|| height_of(g, u, v, p)).flatten() {
                    self.errors_m.push((h - h_true).abs());
                }
            }
        }
    }

    pub fn finish(&self) -> HeightMetrics {
        let mut e = self.errors_m.clone();
        e.sort_by(f64::total_cmp);
        let n = e.len().max(1) as f64;
        HeightMetrics {
            pixels: e.len(),
            median_abs_error_m: e.get(e.len() / 2).copied().unwrap_or(f64::NAN),
            mean_abs_error_m: e.iter().sum::<f64>() / n,
            within_1m: e.iter().filter(|&&x| x < 1.0).count() as f64
                / self.truth_pixels.max(1) as f64,
            completeness: e.len() as f64 / self.truth_pixels.max(1) as f64,
        }
    }
}
