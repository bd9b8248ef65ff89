//! Ground-truth disparity from a LiDAR elevation raster (the paper's satellite dataset method).
//!
//! 1. The LiDAR raster (any GDAL-readable DSM, any CRS) becomes WGS84 points through PROJ.
//! 2. Each RPC is approximated by an affine camera over the LiDAR's 3-D box; the pair is
//!    rectified from those affine cameras with the pipeline's rectification, and every LiDAR
//!    point is projected (full RPC, then the rectifying maps) into both rectified images: the
//!    disparity is `x_ref − x_tgt`, so `reference(x, y) ≈ target(x − d, y)`.
//! 3. Occlusion ("bleed-through") filter, z-buffer style in each rectified view: the highest
//!    point of every pixel is dilated over a square neighbourhood and points lower than that
//!    mask by more than a tolerance are removed, so ground seen "through" roofs goes.
//! 4. Sparse disparity (one point per pixel, the highest) and a dense one filled from it by
//!    linear interpolation along rows and columns (bilinear on the sparse grid).
//! 5. Windows slid jointly over the rasters, kept when dense enough, with the paper's sign
//!    rules: shift the target for slightly negative disparities, otherwise try the flipped
//!    pair (target as reference, ground truth from the target view), otherwise discard.
//!
//! LiDAR heights are taken as the RPCs' heights (ellipsoidal): convert geoid heights first.

use std::path::Path;

use gdal::raster::{Buffer, RasterCreationOptions};
use gdal::DriverManager;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::affine::{approximate_affine, AffineCamera};
use crate::camera::{CameraError, GroundBox, Rpc};
use crate::dsm::{self, Area, DsmError, DsmOptions, InputImage};
use crate::gis::{CrsTransform, GisError};
use crate::ground_camera::GroundCamera;
use crate::image::{GrayImage, Image};
use crate::matching::RectifiedPair;
use crate::pairs::{PairAssessment, PairReport};
use crate::rectify::{
    rectify_with, rectifying_transforms, source_window, Affine2, RectifyConfig, RectifyError,
    RectifyingTransforms, SourceImage,
};

#[derive(Debug, Error)]
pub enum GtError {
    #[error("LiDAR raster '{path}': {message}")]
    Lidar { path: String, message: String },
    #[error("LiDAR raster '{lidar}' does not overlap the images: {detail}")]
    NoOverlap { lidar: String, detail: String },
    #[error("invalid option {name} = {value}: {why}")]
    Option {
        name: &'static str,
        value: String,
        why: &'static str,
    },
    #[error("pair {reference} / {target}: {source}")]
    Rectify {
        reference: String,
        target: String,
        #[source]
        source: RectifyError,
    },
    #[error("affine approximation of '{image}': {source}")]
    Affine {
        image: String,
        #[source]
        source: CameraError,
    },
    #[error(transparent)]
    Dsm(#[from] DsmError),
    #[error(transparent)]
    Gis(#[from] GisError),
    #[error("writing '{path}': {message}")]
    Write { path: String, message: String },
}

/// The LiDAR surface as WGS84 points (one per finite cell).
#[derive(Debug, Clone)]
pub struct Lidar {
    pub path: String,
    pub lon_deg: Vec<f64>,
    pub lat_deg: Vec<f64>,
    pub h_m: Vec<f64>,
    /// Raster cell (col, row) of each point, for the walls between neighbours.
    pub cell: Vec<(u32, u32)>,
    pub raster_width: usize,
    pub raster_height: usize,
}

impl Lidar {
    /// The lon/lat/height box of the points (heights widened to at least 2 m).
    pub fn ground_box(&self) -> GroundBox {
        let fold = |v: &[f64]| {
            v.iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)))
        };
        let (lon0, lon1) = fold(&self.lon_deg);
        let (lat0, lat1) = fold(&self.lat_deg);
        let (h0, h1) = fold(&self.h_m);
        let pad = (2.0 - (h1 - h0)).max(0.0) / 2.0;
        GroundBox {
            lon_min_deg: lon0,
            lon_max_deg: lon1,
            lat_min_deg: lat0,
            lat_max_deg: lat1,
            h_min_m: h0 - pad,
            h_max_m: h1 + pad,
        }
    }

    pub fn len(&self) -> usize {
        self.h_m.len()
    }

    /// The points that `min_images` of `images` or more see (inside the image at their height).
    pub fn seen_by(&self, images: &[&InputImage], min_images: usize) -> Lidar {
        let mut out = Lidar {
            path: self.path.clone(),
            lon_deg: Vec::new(),
            lat_deg: Vec::new(),
            h_m: Vec::new(),
            cell: Vec::new(),
            raster_width: self.raster_width,
            raster_height: self.raster_height,
        };
        for i in 0..self.len() {
            let (lon, lat, h) = (self.lon_deg[i], self.lat_deg[i], self.h_m[i]);
            let seen = images
                .iter()
                .filter(|im| inside_image(im, lon, lat, h))
                .count();
            if seen >= min_images {
                out.lon_deg.push(lon);
                out.lat_deg.push(lat);
                out.h_m.push(h);
                out.cell.push(self.cell[i]);
            }
        }
        out
    }

    pub fn is_empty(&self) -> bool {
        self.h_m.is_empty()
    }
}

fn inside_image(im: &InputImage, lon: f64, lat: f64, h: f64) -> bool {
    im.rpc
        .project_checked(lon, lat, h)
        .is_ok_and(|(c, r)| c >= 0.0 && r >= 0.0 && c < im.width as f64 && r < im.height as f64)
}

impl Lidar {
    /// Occluders for the z-buffer: points on the vertical walls between neighbouring cells
    /// whose heights differ by more than `min_step_m`, every `spacing_m` of height, at the
    /// edge's midpoint. LiDAR has no wall returns, yet walls hide what is behind them.
    pub fn wall_points(&self, min_step_m: f64, spacing_m: f64) -> Lidar {
        let (w, h) = (self.raster_width, self.raster_height);
        let mut index = vec![u32::MAX; w * h];
        for (i, &(c, r)) in self.cell.iter().enumerate() {
            index[r as usize * w + c as usize] = i as u32;
        }
        let mut out = Lidar {
            path: self.path.clone(),
            lon_deg: Vec::new(),
            lat_deg: Vec::new(),
            h_m: Vec::new(),
            cell: Vec::new(),
            raster_width: w,
            raster_height: h,
        };
        for (i, &(c, r)) in self.cell.iter().enumerate() {
            let (c, r) = (c as usize, r as usize);
            for (nc, nr) in [(c + 1, r), (c, r + 1)] {
                if nc >= w || nr >= h {
                    continue;
                }
                let j = index[nr * w + nc];
                if j == u32::MAX {
                    continue;
                }
                let j = j as usize;
                let (lo, hi) = (self.h_m[i].min(self.h_m[j]), self.h_m[i].max(self.h_m[j]));
                if hi - lo <= min_step_m {
                    continue;
                }
                let lon = 0.5 * (self.lon_deg[i] + self.lon_deg[j]);
                let lat = 0.5 * (self.lat_deg[i] + self.lat_deg[j]);
                let n = ((hi - lo) / spacing_m).ceil() as usize;
                for k in 0..n {
                    out.lon_deg.push(lon);
                    out.lat_deg.push(lat);
                    out.h_m.push(hi - k as f64 * spacing_m);
                    out.cell.push((c as u32, r as u32));
                }
            }
        }
        out
    }
}

/// Reads band 1 of a georeferenced elevation raster; nodata and non-finite cells are skipped,
/// cell centres are converted to WGS84 with PROJ.
pub fn read_lidar(path: &Path) -> Result<Lidar, GtError> {
    let err = |message: String| GtError::Lidar {
        path: path.display().to_string(),
        message,
    };
    let ds = crate::gis::open_raster(path).map_err(err)?;
    let (w, h) = ds.raster_size();
    if ds.raster_count() == 0 || w == 0 || h == 0 {
        return Err(err("no raster band".into()));
    }
    let gt = ds
        .geo_transform()
        .map_err(|e| err(format!("no geotransform ({e})")))?;
    let wkt = ds.projection();
    if wkt.trim().is_empty() {
        return Err(err("no coordinate reference system".into()));
    }
    let band = ds
        .rasterband(1)
        .map_err(|e| err(crate::gis::gdal_message(&e)))?;
    let nodata = band.no_data_value();
    let (_, data) = band
        .read_as::<f64>((0, 0), (w, h), (w, h), None)
        .map_err(|e| err(crate::gis::gdal_message(&e)))?
        .into_shape_and_vec();
    let to_wgs84 = CrsTransform::new(&wkt, "EPSG:4326")?;
    let mut lidar = Lidar {
        path: path.display().to_string(),
        lon_deg: Vec::new(),
        lat_deg: Vec::new(),
        h_m: Vec::new(),
        cell: Vec::new(),
        raster_width: w,
        raster_height: h,
    };
    for row in 0..h {
        for col in 0..w {
            let z = data[row * w + col];
            if !z.is_finite() || nodata.is_some_and(|nd| z == nd) || z < -1.0e4 {
                continue;
            }
            let (u, v) = (col as f64 + 0.5, row as f64 + 0.5);
            let x = gt[0] + u * gt[1] + v * gt[2];
            let y = gt[3] + u * gt[4] + v * gt[5];
            let (lon, lat) = to_wgs84.apply(x, y)?;
            lidar.lon_deg.push(lon);
            lidar.lat_deg.push(lat);
            lidar.h_m.push(z);
            lidar.cell.push((col as u32, row as u32));
        }
    }
    if lidar.is_empty() {
        return Err(err("no valid elevation cell".into()));
    }
    Ok(lidar)
}

/// `dsmtiles gt` settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GtOptions {
    /// Window size (pixels): the paper's 256 high × 512 wide.
    pub window_height_px: usize,
    pub window_width_px: usize,
    pub step_px: usize,
    /// Windows whose sparse ground truth covers less than this share are dropped.
    pub min_density: f64,
    /// Points lower than the dilated height mask by more than this are occluded (m).
    pub occlusion_tolerance_m: f64,
    /// Half size of the square dilation of the height mask (pixels).
    pub dilation_px: usize,
    /// Window minima above −this are fixed by shifting the target (pixels).
    pub max_negative_px: f64,
    /// When set, every window's target is shifted so that the window's smallest disparity
    /// becomes this (as far as the grid allows), the way the net matcher maps a range's
    /// minimum to 0; when not, only negative windows are shifted (the paper's rules).
    pub lowest_window_disparity_px: Option<f64>,
    /// Gaps of at most this many pixels are filled in the dense disparity.
    pub dense_max_gap_px: usize,
    /// Shift the rectified target so that the pair's smallest LiDAR disparity is 0 (plus
    /// the rectification's margin) instead of the box's mid height: most windows are then
    /// canonical. Off: the pipeline's registration, and the sign rules do all the work.
    pub register_min_disparity: bool,
    /// Number of pairs (best by viewing geometry).
    pub max_pairs: usize,
    /// Pairs whose common view covers less than this share of the LiDAR region seen by two
    /// images are not used (each pair's ground truth covers its common view only).
    pub min_pair_overlap: f64,
    pub rectify: RectifyConfig,
}

impl Default for GtOptions {
    fn default() -> Self {
        Self {
            window_height_px: 256,
            window_width_px: 512,
            step_px: 64,
            min_density: 0.4,
            occlusion_tolerance_m: 1.0,
            dilation_px: 1,
            max_negative_px: 10.0,
            lowest_window_disparity_px: None,
            dense_max_gap_px: 8,
            register_min_disparity: true,
            max_pairs: 10,
            min_pair_overlap: 0.1,
            rectify: RectifyConfig::default(),
        }
    }
}

impl GtOptions {
    pub fn validate(&self) -> Result<(), GtError> {
        let bad = |name, value: String, why| Err(GtError::Option { name, value, why });
        if self.window_height_px < 8 || self.window_width_px < 8 {
            return bad(
                "window",
                format!("{}x{}", self.window_height_px, self.window_width_px),
                "windows need at least 8 pixels a side",
            );
        }
        if self.step_px == 0 {
            return bad("step", "0".into(), "must be at least 1 pixel");
        }
        if !(0.0..=1.0).contains(&self.min_density) {
            return bad(
                "min-density",
                self.min_density.to_string(),
                "a share in [0, 1]",
            );
        }
        if !(self.occlusion_tolerance_m >= 0.0 && self.occlusion_tolerance_m.is_finite()) {
            return bad(
                "occlusion-tolerance",
                self.occlusion_tolerance_m.to_string(),
                "metres, finite and ≥ 0",
            );
        }
        if !(self.max_negative_px >= 0.0 && self.max_negative_px.is_finite()) {
            return bad(
                "max-negative",
                self.max_negative_px.to_string(),
                "pixels, finite and ≥ 0",
            );
        }
        Ok(())
    }
}

impl GroundCamera for AffineCamera {
    fn project(&self, lon_deg: f64, lat_deg: f64, h_m: f64) -> (f64, f64) {
        AffineCamera::project(self, lon_deg, lat_deg, h_m)
    }

    fn localize(&self, col_px: f64, row_px: f64, h_m: f64) -> Option<(f64, f64)> {
        // Linear in (lon, lat) at a given height: solve the 2×2 system.
        let m = self.matrix_lon_lat_h();
        let (c0, r0) = AffineCamera::project(self, 0.0, 0.0, h_m);
        let (a, b, c, d) = (m[0][0], m[0][1], m[1][0], m[1][1]);
        let det = a * d - b * c;
        if det.abs() < 1e-300 {
            return None;
        }
        let (u, v) = (col_px - c0, row_px - r0);
        Some(((d * u - b * v) / det, (a * v - c * u) / det))
    }
}

/// Height spacing of the wall occluders (m): finer than a pixel's relief displacement.
pub const WALL_SPACING_M: f64 = 0.25;

/// A LiDAR point in both rectified images.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectedPoint {
    pub x_ref: f64,
    pub y_ref: f64,
    pub x_tgt: f64,
    pub y_tgt: f64,
    pub h_m: f64,
}

/// Projects every LiDAR point through the cameras and the rectifying maps.
pub fn project_points(
    lidar: &Lidar,
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    transforms: &RectifyingTransforms,
) -> Vec<ProjectedPoint> {
    (0..lidar.len())
        .filter_map(|i| {
            let (lon, lat, h) = (lidar.lon_deg[i], lidar.lat_deg[i], lidar.h_m[i]);
            let p1 = cam_ref.project(lon, lat, h);
            let p2 = cam_tgt.project(lon, lat, h);
            let q1 = transforms.reference.apply(p1.0, p1.1);
            let q2 = transforms.target.apply(p2.0, p2.1);
            [q1.0, q1.1, q2.0, q2.1]
                .iter()
                .all(|v| v.is_finite())
                .then_some(ProjectedPoint {
                    x_ref: q1.0,
                    y_ref: q1.1,
                    x_tgt: q2.0,
                    y_tgt: q2.1,
                    h_m: h,
                })
        })
        .collect()
}

/// Which rectified view a ground-truth raster lies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum View {
    /// Reference grid, `d = x_ref − x_tgt`.
    Reference,
    /// Target grid (the flipped pair), `d = x_tgt − x_ref`.
    Target,
}

fn position(p: &ProjectedPoint, view: View) -> (f64, f64, f64) {
    match view {
        View::Reference => (p.x_ref, p.y_ref, p.x_ref - p.x_tgt),
        View::Target => (p.x_tgt, p.y_tgt, p.x_tgt - p.x_ref),
    }
}

fn pixel_of(x: f64, y: f64, width: usize, height: usize) -> Option<usize> {
    let (c, r) = (x.round(), y.round());
    (c >= 0.0 && r >= 0.0 && (c as usize) < width && (r as usize) < height)
        .then(|| r as usize * width + c as usize)
}

/// The occlusion ("bleed-through") filter in `view`: `true` for the points kept. Along a
/// line of sight height decreases away from the satellite, so the highest point of a pixel
/// is the one seen. The highest point (or occluder: wall points) of every pixel, dilated over `(2·dilation_px + 1)²` pixels, is a mask; a point lower
/// than the mask at its pixel by more than `tolerance_m` is hidden.
pub fn visible_points(
    points: &[ProjectedPoint],
    occluders: &[ProjectedPoint],
    view: View,
    width: usize,
    height: usize,
    dilation_px: usize,
    tolerance_m: f64,
) -> Vec<bool> {
    let mut top = vec![f64::NEG_INFINITY; width * height];
    let pixels: Vec<Option<usize>> = points
        .iter()
        .map(|p| {
            let (x, y, _) = position(p, view);
            pixel_of(x, y, width, height)
        })
        .collect();
    for (p, px) in points.iter().zip(&pixels) {
        if let Some(i) = *px {
            top[i] = top[i].max(p.h_m);
        }
    }
    for p in occluders {
        let (x, y, _) = position(p, view);
        if let Some(i) = pixel_of(x, y, width, height) {
            top[i] = top[i].max(p.h_m);
        }
    }
    let mask = dilate_max(&top, width, height, dilation_px);
    points
        .iter()
        .zip(&pixels)
        .map(|(p, px)| px.is_some_and(|i| p.h_m >= mask[i] - tolerance_m))
        .collect()
}

/// Separable square max filter of half size `r`.
fn dilate_max(values: &[f64], width: usize, height: usize, r: usize) -> Vec<f64> {
    let mut rows = vec![f64::NEG_INFINITY; values.len()];
    for y in 0..height {
        for x in 0..width {
            let (x0, x1) = (x.saturating_sub(r), (x + r).min(width - 1));
            rows[y * width + x] = values[y * width + x0..=y * width + x1]
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
        }
    }
    let mut out = vec![f64::NEG_INFINITY; values.len()];
    for y in 0..height {
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(height - 1));
        for x in 0..width {
            out[y * width + x] = (y0..=y1)
                .map(|yy| rows[yy * width + x])
                .fold(f64::NEG_INFINITY, f64::max);
        }
    }
    out
}

/// Sparse disparity on `view`'s grid from the kept points: per pixel, the highest point's
/// disparity; NaN elsewhere.
pub fn sparse_disparity(
    points: &[ProjectedPoint],
    keep: &[bool],
    view: View,
    width: usize,
    height: usize,
) -> Image<f32> {
    let mut out = Image::filled(width, height, f32::NAN);
    let mut top = vec![f64::NEG_INFINITY; width * height];
    for (p, _) in points.iter().zip(keep).filter(|(_, &k)| k) {
        let (x, y, d) = position(p, view);
        if let Some(i) = pixel_of(x, y, width, height) {
            if p.h_m > top[i] {
                top[i] = p.h_m;
                out.data[i] = d as f32;
            }
        }
    }
    out
}

/// Dense disparity: every NaN pixel lying in a gap of at most `max_gap_px` between two
/// values along its row and/or column gets their linear interpolation (the two directions
/// averaged, weighted by the inverse gap length). No extrapolation beyond the data.
pub fn dense_disparity(sparse: &Image<f32>, max_gap_px: usize) -> Image<f32> {
    let (w, h) = (sparse.width, sparse.height);
    let mut sum = vec![0.0f64; w * h];
    let mut weight = vec![0.0f64; w * h];
    let mut fill_line = |get: &dyn Fn(usize) -> f32, index: &dyn Fn(usize) -> usize, n: usize| {
        let mut last: Option<usize> = None;
        for k in 0..n {
            if get(k).is_nan() {
                continue;
            }
            if let Some(j) = last {
                let gap = k - j;
                if gap > 1 && gap - 1 <= max_gap_px {
                    let (a, b) = (get(j) as f64, get(k) as f64);
                    for m in j + 1..k {
                        let t = (m - j) as f64 / gap as f64;
                        let wgt = 1.0 / gap as f64;
                        sum[index(m)] += wgt * (a + t * (b - a));
                        weight[index(m)] += wgt;
                    }
                }
            }
            last = Some(k);
        }
    };
    for y in 0..h {
        fill_line(&|x| sparse.data[y * w + x], &|x| y * w + x, w);
    }
    for x in 0..w {
        fill_line(&|y| sparse.data[y * w + x], &|y| y * w + x, h);
    }
    let mut out = sparse.clone();
    for i in 0..w * h {
        if out.data[i].is_nan() && weight[i] > 0.0 {
            out.data[i] = (sum[i] / weight[i]) as f32;
        }
    }
    out
}

/// Ground truth of one rectified pair.
#[derive(Debug, Clone)]
pub struct PairGroundTruth {
    pub reference_name: String,
    pub target_name: String,
    /// The rectified images and their validity masks.
    pub pair: RectifiedPair,
    pub transforms: RectifyingTransforms,
    /// On the reference grid (`d = x_ref − x_tgt`).
    pub sparse: Image<f32>,
    pub dense: Image<f32>,
    /// On the target grid, for the flipped pair (`d = x_tgt − x_ref`).
    pub sparse_flipped: Image<f32>,
    pub dense_flipped: Image<f32>,
    pub stats: PairStats,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PairStats {
    pub points_projected: usize,
    pub points_occluded_reference: usize,
    pub points_occluded_target: usize,
    /// Largest error of each affine approximation over the box (pixels).
    pub affine_residual_reference_px: f64,
    pub affine_residual_target_px: f64,
    /// Largest |row difference| of the LiDAR points after rectification (pixels).
    pub max_row_difference_px: f64,
    pub pointing_shift_px: Option<f64>,
}

fn read_source(
    image: &InputImage,
    t: &Affine2,
    w: usize,
    h: usize,
) -> Result<SourceImage, GtError> {
    let window =
        source_window(t, w, h, image.width, image.height).ok_or_else(|| GtError::Rectify {
            reference: image.name.clone(),
            target: image.name.clone(),
            source: RectifyError::EmptySource,
        })?;
    Ok(SourceImage {
        pixels: dsm::read_window(&image.path, window)?,
        col0_px: window.0,
        row0_px: window.1,
        full_width: image.width,
        full_height: image.height,
    })
}

/// Rectifies `reference`/`target` from their affine approximations over the LiDAR box and
/// computes the sparse and dense ground truth of both views.
pub fn pair_ground_truth(
    lidar: &Lidar,
    reference: &InputImage,
    target: &InputImage,
    options: &GtOptions,
) -> Result<PairGroundTruth, GtError> {
    let full = lidar;
    let lidar = &lidar.seen_by(&[reference, target], 2);
    if lidar.len() < 3 {
        return Err(GtError::NoOverlap {
            lidar: lidar.path.clone(),
            detail: format!(
                "{} and {} see no common LiDAR point",
                reference.name, target.name
            ),
        });
    }
    let gbox = lidar.ground_box();
    let affine = |im: &InputImage| {
        approximate_affine(&im.rpc, &gbox).map_err(|source| GtError::Affine {
            image: im.name.clone(),
            source,
        })
    };
    let (aff_ref, res_ref) = affine(reference)?;
    let (aff_tgt, res_tgt) = affine(target)?;
    let rect_err = |source| GtError::Rectify {
        reference: reference.name.clone(),
        target: target.name.clone(),
        source,
    };
    let mut transforms =
        rectifying_transforms(&aff_ref, &aff_tgt, &gbox, &options.rectify).map_err(rect_err)?;
    if options.register_min_disparity {
        let points = project_points(lidar, &reference.rpc, &target.rpc, &transforms);
        register_min_disparity(
            &mut transforms,
            &points,
            options.rectify.disparity_margin_px,
        );
    }
    let (w, h) = (transforms.width, transforms.height);
    let src_ref = read_source(reference, &transforms.reference, w, h)?;
    let src_tgt = read_source(target, &transforms.target, w, h)?;
    let (pair, pointing, _) =
        rectify_with(&src_ref, &src_tgt, &mut transforms, &options.rectify).map_err(rect_err)?;
    let cam_ref: &Rpc = &reference.rpc;
    let cam_tgt: &Rpc = &target.rpc;
    let points = project_points(lidar, cam_ref, cam_tgt, &transforms);
    let walls = occluders(full, cam_ref, cam_tgt, &transforms, options);
    let (mut sparse, occluded_ref) =
        view_ground_truth(&points, &walls, View::Reference, w, h, options);
    let (mut sparse_flipped, occluded_tgt) =
        view_ground_truth(&points, &walls, View::Target, w, h, options);
    for (img, mask) in [
        (&mut sparse, &pair.reference_mask),
        (&mut sparse_flipped, &pair.target_mask),
    ] {
        for (d, &valid) in img.data.iter_mut().zip(&mask.data) {
            if !valid {
                *d = f32::NAN;
            }
        }
    }
    let dense = dense_disparity(&sparse, options.dense_max_gap_px);
    let dense_flipped = dense_disparity(&sparse_flipped, options.dense_max_gap_px);
    let max_row_difference_px = points
        .iter()
        .map(|p| (p.y_ref - p.y_tgt).abs())
        .fold(0.0, f64::max);
    Ok(PairGroundTruth {
        reference_name: reference.name.clone(),
        target_name: target.name.clone(),
        pair,
        transforms,
        sparse,
        dense,
        sparse_flipped,
        dense_flipped,
        stats: PairStats {
            points_projected: points.len(),
            points_occluded_reference: occluded_ref,
            points_occluded_target: occluded_tgt,
            affine_residual_reference_px: res_ref,
            affine_residual_target_px: res_tgt,
            max_row_difference_px,
            pointing_shift_px: pointing.map(|p| p.vertical_shift_px),
        },
    })
}

/// Shifts the target map by `s` columns so that the points' disparities become
/// `d − s ≥ margin`, and widens the grid on the left so that every reference pixel's match
/// `x − d` stays inside it.
pub fn register_min_disparity(
    transforms: &mut RectifyingTransforms,
    points: &[ProjectedPoint],
    margin_px: i32,
) {
    let (lo, hi) = points
        .iter()
        .map(|p| p.x_ref - p.x_tgt)
        .fold((f64::MAX, f64::MIN), |(a, b), d| (a.min(d), b.max(d)));
    if !(lo.is_finite() && hi.is_finite()) {
        return;
    }
    let s = lo.floor() - margin_px.max(0) as f64;
    let span = (hi - s).ceil() + margin_px.max(0) as f64;
    let widen = (span - transforms.disparity.max_px.max(0) as f64)
        .max(0.0)
        .ceil();
    let left = Affine2::translation(widen, 0.0);
    transforms.reference = left.after(&transforms.reference);
    transforms.target = Affine2::translation(widen + s, 0.0).after(&transforms.target);
    transforms.width += widen as usize;
    transforms.disparity = crate::matching::DisparityRange {
        min_px: 0,
        max_px: span as i32,
    };
}

/// What can hide a LiDAR point: every LiDAR point (also those outside one of the images: a
/// tower beside the image still hides ground inside it) and the walls between cells.
pub fn occluders(
    lidar: &Lidar,
    cam_ref: &dyn GroundCamera,
    cam_tgt: &dyn GroundCamera,
    transforms: &RectifyingTransforms,
    options: &GtOptions,
) -> Vec<ProjectedPoint> {
    let mut out = project_points(lidar, cam_ref, cam_tgt, transforms);
    out.extend(project_points(
        &lidar.wall_points(options.occlusion_tolerance_m, WALL_SPACING_M),
        cam_ref,
        cam_tgt,
        transforms,
    ));
    out
}

/// Sparse disparity of `view` after the occlusion filter, and the number of occluded points.
fn view_ground_truth(
    points: &[ProjectedPoint],
    occluders: &[ProjectedPoint],
    view: View,
    w: usize,
    h: usize,
    options: &GtOptions,
) -> (Image<f32>, usize) {
    let keep = visible_points(
        points,
        occluders,
        view,
        w,
        h,
        options.dilation_px,
        options.occlusion_tolerance_m,
    );
    let occluded = keep.iter().filter(|&&k| !k).count();
    (sparse_disparity(points, &keep, view, w, h), occluded)
}

/// What the sign rules did with a window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "action")]
pub enum WindowAction {
    /// Disparities already ≥ 0.
    Canonical,
    /// Slightly negative: the target was shifted by `shift_px` columns, added to `d`.
    Shifted { shift_px: i64 },
    /// Too negative: the pair was flipped (target as reference), then shifted by `shift_px`.
    Flipped { shift_px: i64 },
    /// Too negative both ways (or the shift leaves the rectified grid).
    DiscardedNegative,
    /// Ground truth below the density threshold.
    DiscardedDensity,
}

/// The shift that makes a window's disparities ≥ 0: `Some(0)` if they are, `Some(s)` with
/// `s = ⌈−min⌉` when `min > −max_negative_px`, `None` otherwise.
pub fn sign_shift(min_disparity_px: f64, max_negative_px: f64) -> Option<i64> {
    if min_disparity_px >= 0.0 {
        Some(0)
    } else if min_disparity_px > -max_negative_px {
        Some((-min_disparity_px).ceil() as i64)
    } else {
        None
    }
}

/// One window of one pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WindowRecord {
    pub id: String,
    pub pair: usize,
    pub reference_image: String,
    pub target_image: String,
    pub convergence_deg: f64,
    pub incidence_reference_deg: f64,
    pub incidence_target_deg: f64,
    /// Top-left pixel in the rectified grid.
    pub col0_px: usize,
    pub row0_px: usize,
    pub width_px: usize,
    pub height_px: usize,
    /// Share of pixels with sparse ground truth (of the grid used: reference, or target when flipped).
    pub density: f64,
    #[serde(flatten)]
    pub action: WindowAction,
    /// Disparity range of the written window (after shift / flip); NaN-free when kept.
    pub disparity_min_px: Option<f64>,
    pub disparity_max_px: Option<f64>,
    /// Files (relative to the output folder) when kept.
    pub reference: Option<String>,
    pub target: Option<String>,
    pub disparity_sparse: Option<String>,
    pub disparity_dense: Option<String>,
}

/// A window's crops once the rules are applied.
#[derive(Debug, Clone)]
pub struct WindowCrops {
    pub reference: GrayImage,
    pub target: GrayImage,
    pub sparse: Image<f32>,
    pub dense: Image<f32>,
}

fn crop<T: Copy>(img: &Image<T>, x0: usize, y0: usize, w: usize, h: usize) -> Image<T> {
    let mut data = Vec::with_capacity(w * h);
    for y in y0..y0 + h {
        data.extend_from_slice(&img.row(y)[x0..x0 + w]);
    }
    Image {
        width: w,
        height: h,
        data,
    }
}

fn density_and_min(sparse: &Image<f32>, x0: usize, y0: usize, w: usize, h: usize) -> (f64, f64) {
    let mut n = 0usize;
    let mut min = f64::INFINITY;
    for y in y0..y0 + h {
        for &d in &sparse.row(y)[x0..x0 + w] {
            if d.is_finite() {
                n += 1;
                min = min.min(d as f64);
            }
        }
    }
    (n as f64 / (w * h) as f64, min)
}

/// Applies the density and sign rules to the window at `(x0, y0)`: the action and, when kept,
/// the crops (target shifted, disparities offset) and the density.
pub fn cut_window(
    gt: &PairGroundTruth,
    x0: usize,
    y0: usize,
    options: &GtOptions,
) -> (WindowAction, f64, Option<WindowCrops>) {
    let (w, h) = (options.window_width_px, options.window_height_px);
    // The dense values interpolate sparse ones beyond the window too: both bound the shift.
    let (density, min) = density_and_min(&gt.sparse, x0, y0, w, h);
    let min = min.min(density_and_min(&gt.dense, x0, y0, w, h).1);
    if density < options.min_density {
        return (WindowAction::DiscardedDensity, density, None);
    }
    let grid_w = gt.sparse.width;
    let attempt = |reference: &GrayImage,
                   target: &GrayImage,
                   sparse: &Image<f32>,
                   dense: &Image<f32>,
                   min: f64| {
        let s = match options.lowest_window_disparity_px {
            Some(lowest) => ((lowest - min).ceil() as i64).max(-(x0 as i64)),
            None => sign_shift(min, options.max_negative_px)?,
        };
        // target'(u) = target(u + s) turns reference(x) = target(x − d) into d' = d + s.
        let start = x0 as i64 + s;
        if start < 0 || start as usize + w > grid_w {
            return None;
        }
        let add = |mut img: Image<f32>| {
            img.data.iter_mut().for_each(|d| *d += s as f32);
            img
        };
        Some((
            s,
            WindowCrops {
                reference: crop(reference, x0, y0, w, h),
                target: crop(target, start as usize, y0, w, h),
                sparse: add(crop(sparse, x0, y0, w, h)),
                dense: add(crop(dense, x0, y0, w, h)),
            },
        ))
    };
    if let Some((s, crops)) = attempt(
        &gt.pair.reference,
        &gt.pair.target,
        &gt.sparse,
        &gt.dense,
        min,
    ) {
        let action = if s == 0 {
            WindowAction::Canonical
        } else {
            WindowAction::Shifted { shift_px: s }
        };
        return (action, density, Some(crops));
    }
    let (density_f, min_f) = density_and_min(&gt.sparse_flipped, x0, y0, w, h);
    let min_f = min_f.min(density_and_min(&gt.dense_flipped, x0, y0, w, h).1);
    if density_f >= options.min_density {
        if let Some((s, crops)) = attempt(
            &gt.pair.target,
            &gt.pair.reference,
            &gt.sparse_flipped,
            &gt.dense_flipped,
            min_f,
        ) {
            return (
                WindowAction::Flipped { shift_px: s },
                density_f,
                Some(crops),
            );
        }
    }
    (WindowAction::DiscardedNegative, density, None)
}

/// Window origins covering a `width × height` grid with `step` (the last row/column of
/// windows ends at most `step − 1` pixels before the border).
pub fn window_origins(width: usize, height: usize, options: &GtOptions) -> Vec<(usize, usize)> {
    let (w, h, s) = (
        options.window_width_px,
        options.window_height_px,
        options.step_px,
    );
    if width < w || height < h {
        return Vec::new();
    }
    let mut out = Vec::new();
    for y0 in (0..=height - h).step_by(s) {
        for x0 in (0..=width - w).step_by(s) {
            out.push((x0, y0));
        }
    }
    out
}

/// Checks that at least two images see part of the LiDAR region and returns each image's
/// share of (a sample of) the LiDAR points.
pub fn check_overlap(lidar: &Lidar, images: &[InputImage]) -> Result<Vec<f64>, GtError> {
    let gbox = lidar.ground_box();
    let stride = (lidar.len() / 20_000).max(1);
    let sample: Vec<usize> = (0..lidar.len()).step_by(stride).collect();
    let coverage: Vec<f64> = images
        .iter()
        .map(|im| {
            let inside = sample
                .iter()
                .filter(|&&i| inside_image(im, lidar.lon_deg[i], lidar.lat_deg[i], lidar.h_m[i]))
                .count();
            inside as f64 / sample.len().max(1) as f64
        })
        .collect();
    if coverage.iter().filter(|&&c| c > 0.0).count() < 2 {
        let detail = images
            .iter()
            .zip(&coverage)
            .map(|(im, c)| format!("{} sees {:.0} %", im.name, 100.0 * c))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(GtError::NoOverlap {
            lidar: lidar.path.clone(),
            detail: format!(
                "box lon {:.6}..{:.6}, lat {:.6}..{:.6}, h {:.1}..{:.1} m; {detail} (need two images)",
                gbox.lon_min_deg,
                gbox.lon_max_deg,
                gbox.lat_min_deg,
                gbox.lat_max_deg,
                gbox.h_min_m,
                gbox.h_max_m
            ),
        });
    }
    Ok(coverage)
}

/// The usable pairs over the LiDAR region (the pipeline's pair selection).
pub fn select_gt_pairs(
    lidar: &Lidar,
    images: &[InputImage],
    options: &GtOptions,
) -> Result<Vec<PairAssessment>, GtError> {
    let report = assess_gt_pairs(lidar, images, options)?;
    Ok(report.chosen().cloned().collect())
}

/// Every pair of `images` over the LiDAR region they see, scored as the pipeline scores them.
pub fn assess_gt_pairs(
    lidar: &Lidar,
    images: &[InputImage],
    options: &GtOptions,
) -> Result<PairReport, GtError> {
    check_overlap(lidar, images)?;
    let all: Vec<&InputImage> = images.iter().collect();
    let seen = lidar.seen_by(&all, 2);
    if seen.len() < 3 {
        return Err(GtError::NoOverlap {
            lidar: lidar.path.clone(),
            detail: "no LiDAR point is seen by two images".into(),
        });
    }
    let gbox = seen.ground_box();
    let mut dsm_options = DsmOptions {
        height_range_m: Some((gbox.h_min_m, gbox.h_max_m)),
        ..DsmOptions::default()
    };
    dsm_options.pair_selection.max_pairs = options.max_pairs;
    dsm_options.pair_selection.min_overlap = options.min_pair_overlap;
    let plan = dsm::plan(
        images,
        Area::Bbox {
            lon0: gbox.lon_min_deg,
            lat0: gbox.lat_min_deg,
            lon1: gbox.lon_max_deg,
            lat1: gbox.lat_max_deg,
        },
        &dsm_options,
    )?;
    Ok(plan.pairs)
}

/// Writes a one-band Float32 TIFF (DEFLATE, no predictor: readable by the `tiff` crate).
pub fn write_f32_tiff(path: &Path, image: &Image<f32>) -> Result<(), GtError> {
    let err = |e: gdal::errors::GdalError| GtError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let driver = DriverManager::get_driver_by_name("GTiff").map_err(err)?;
    let options = RasterCreationOptions::from_iter(["COMPRESS=DEFLATE".to_string()]);
    let mut ds = driver
        .create_with_band_type_with_options::<f32, _>(path, image.width, image.height, 1, &options)
        .map_err(err)?;
    {
        let mut band = ds.rasterband(1).map_err(err)?;
        let mut buffer = Buffer::new((image.width, image.height), image.data.clone());
        band.write((0, 0), (image.width, image.height), &mut buffer)
            .map_err(err)?;
    }
    ds.flush_cache().map_err(err)?;
    ds.close().map_err(err)?;
    Ok(())
}

/// Writes a pair's full rasters into `dir`: `reference.tif`, `target.tif`,
/// `disparity_sparse.tif`, `disparity_dense.tif` (and the flipped-view ones).
pub fn write_pair_rasters(dir: &Path, gt: &PairGroundTruth) -> Result<(), GtError> {
    for (name, img) in [
        ("reference.tif", &gt.pair.reference),
        ("target.tif", &gt.pair.target),
        ("disparity_sparse.tif", &gt.sparse),
        ("disparity_dense.tif", &gt.dense),
        ("disparity_sparse_flipped.tif", &gt.sparse_flipped),
        ("disparity_dense_flipped.tif", &gt.dense_flipped),
    ] {
        write_f32_tiff(&dir.join(name), img)?;
    }
    Ok(())
}

/// Cuts, writes and records every window of a pair; files go to `out_dir/<pair_dir>/`.
pub fn write_windows(
    out_dir: &Path,
    pair_dir: &str,
    pair_index: usize,
    pair: &PairAssessment,
    gt: &PairGroundTruth,
    options: &GtOptions,
) -> Result<Vec<WindowRecord>, GtError> {
    let mut records = Vec::new();
    for (x0, y0) in window_origins(gt.sparse.width, gt.sparse.height, options) {
        let (action, density, crops) = cut_window(gt, x0, y0, options);
        let id = format!("{pair_dir}_r{y0:05}_c{x0:05}");
        let mut record = WindowRecord {
            id: id.clone(),
            pair: pair_index,
            reference_image: pair.reference_name.clone(),
            target_image: pair.target_name.clone(),
            convergence_deg: pair.convergence_deg,
            incidence_reference_deg: pair.incidence_reference_deg,
            incidence_target_deg: pair.incidence_target_deg,
            col0_px: x0,
            row0_px: y0,
            width_px: options.window_width_px,
            height_px: options.window_height_px,
            density,
            action,
            disparity_min_px: None,
            disparity_max_px: None,
            reference: None,
            target: None,
            disparity_sparse: None,
            disparity_dense: None,
        };
        if let Some(c) = crops {
            let (lo, hi) = c
                .sparse
                .data
                .iter()
                .chain(&c.dense.data)
                .filter(|d| d.is_finite())
                .fold((f64::MAX, f64::MIN), |(a, b), &d| {
                    (a.min(d as f64), b.max(d as f64))
                });
            let base = format!("r{y0:05}_c{x0:05}");
            let name = |suffix: &str| format!("{pair_dir}/{base}_{suffix}.tif");
            let files = [
                (name("ref"), &c.reference),
                (name("tgt"), &c.target),
                (name("disp"), &c.sparse),
                (name("disp_dense"), &c.dense),
            ];
            for (rel, img) in &files {
                write_f32_tiff(&out_dir.join(rel), img)?;
            }
            record.disparity_min_px = Some(lo);
            record.disparity_max_px = Some(hi);
            record.reference = Some(files[0].0.clone());
            record.target = Some(files[1].0.clone());
            record.disparity_sparse = Some(files[2].0.clone());
            record.disparity_dense = Some(files[3].0.clone());
        }
        records.push(record);
    }
    Ok(records)
}

/// The training loader's manifest (`engine::net::data::satellite`, version 1): the kept
/// windows with the sparse (`dense = false`) or dense disparity.
pub fn loader_manifest(records: &[WindowRecord], dense: bool) -> serde_json::Value {
    let windows: Vec<serde_json::Value> = records
        .iter()
        .filter_map(|r| {
            let disparity = if dense {
                r.disparity_dense.as_ref()
            } else {
                r.disparity_sparse.as_ref()
            }?;
            Some(serde_json::json!({
                "id": r.id,
                "reference": r.reference.as_ref()?,
                "target": r.target.as_ref()?,
                "disparity": disparity,
            }))
        })
        .collect();
    serde_json::json!({ "version": 1, "windows": windows })
}

/// The full window list as CSV (every window, kept or not).
pub fn windows_csv(records: &[WindowRecord]) -> String {
    let mut out = String::from(
        "id,pair,reference_image,target_image,convergence_deg,incidence_reference_deg,incidence_target_deg,col0_px,row0_px,width_px,height_px,density,action,shift_px,disparity_min_px,disparity_max_px,reference,target,disparity_sparse,disparity_dense\n",
    );
    let opt = |v: &Option<String>| v.clone().unwrap_or_default();
    let num = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_default();
    for r in records {
        let (action, shift) = match r.action {
            WindowAction::Canonical => ("canonical", "0".to_string()),
            WindowAction::Shifted { shift_px } => ("shifted", shift_px.to_string()),
            WindowAction::Flipped { shift_px } => ("flipped", shift_px.to_string()),
            WindowAction::DiscardedNegative => ("discarded_negative", String::new()),
            WindowAction::DiscardedDensity => ("discarded_density", String::new()),
        };
        out.push_str(&format!(
            "{},{},{},{},{:.3},{:.3},{:.3},{},{},{},{},{:.4},{},{},{},{},{},{},{},{}\n",
            r.id,
            r.pair,
            r.reference_image,
            r.target_image,
            r.convergence_deg,
            r.incidence_reference_deg,
            r.incidence_target_deg,
            r.col0_px,
            r.row0_px,
            r.width_px,
            r.height_px,
            r.density,
            action,
            shift,
            num(r.disparity_min_px),
            num(r.disparity_max_px),
            opt(&r.reference),
            opt(&r.target),
            opt(&r.disparity_sparse),
            opt(&r.disparity_dense),
        ));
    }
    out
}

/// The folder name of pair `k`.
pub fn pair_dir_name(k: usize) -> String {
    format!("pair{k:02}")
}

#[cfg(test)]
#[path = "gt_tests.rs"]
mod tests;
