//! The stereo pipeline end to end: images with RPCs and an area of interest in, a fused DSM
//! out, tile by tile (memory bounded by the tile size, not the area).
//!
//! Planning: the area (a ROI in the first image, or a lon/lat box), the scene's height range
//! (given, or from a coarse pass: sparse matches over the RPC validity heights, triangulated),
//! the output grid, the pairs (stage 1) and the tiles. Per tile and chosen pair: rectify
//! (stage 2), match (stage 3), triangulate (4), rasterise on the tile grid with its overlap
//! (5); then fuse the pairs (6) and hand the tile's core to the caller, which writes it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::align::{
    align_on_anchor, consensus_offset_m, stereo_weight, PairAlignment, MIN_ALIGNMENT_POINTS,
};
use crate::camera::{self, Acquisition, CameraError, GroundBox, Rpc};
use crate::fusion::{fuse, FusionError, FusionOptions};
use crate::gis::{crs_units_per_metre, CrsTransform, GisError};
use crate::image::{GrayImage, Image};
use crate::las::CloudPoint;
use crate::matching::{
    guided_median, DisparityMap, DisparityRange, GuidedMedian, MatchError, Matcher, RectifiedPair,
    SgmConfig, SgmMatcher,
};
use crate::pairs::{
    parse_datetime_unix_s, select_pairs, ImageView, PairReport, PairSelectionConfig,
};
use crate::rasterize::{
    check_resolution_m, rasterize, GridSpec, MapPoint, RasterDsm, RasterizeError, RasterizeOptions,
};
use crate::rectify::{
    box_downsample, rectify_with, rectifying_transforms, source_window, sparse_matches,
    PointingCorrection, RectifyConfig, RectifyError, RectifyingTransforms, SourceImage,
    SparseMatch,
};
use crate::triangulate::{intersect, triangulate, TriangulateConfig, TriangulationStats};

/// The area of interest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Area {
    /// A pixel rectangle of the first image.
    Roi {
        x: usize,
        y: usize,
        w: usize,
        h: usize,
    },
    /// A WGS84 box (degrees).
    Bbox {
        lon0: f64,
        lat0: f64,
        lon1: f64,
        lat1: f64,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DsmOptions {
    pub resolution_m: f64,
    /// Output CRS, e.g. `EPSG:32740`; the UTM zone of the area when `None`.
    pub crs: Option<String>,
    /// Scene heights (m, ellipsoidal); estimated by a coarse pass when `None`.
    pub height_range_m: Option<(f64, f64)>,
    /// Output tile side (cells) and the overlap matched around each tile (cells).
    pub tile_cells: usize,
    pub tile_overlap_cells: usize,
    pub pair_selection: PairSelectionConfig,
    pub rectify: RectifyConfig,
    /// Intensity-guided weighted median of every matcher's disparities before triangulation
    /// (`radius_px` 0: off).
    pub disparity_median: GuidedMedian,
    pub triangulate: TriangulateConfig,
    pub rasterize: RasterizeOptions,
    pub fusion: FusionOptions,
    /// Folder that receives every pair's rectified images, searched disparity range and
    /// matched disparity, per tile ([`write_rectified_pair`]); `None`: nothing written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keep_rectified: Option<PathBuf>,
    /// Keep every tile's triangulated points inside its core ([`TileResult::points`]), for
    /// a point cloud beside the DSM.
    #[serde(default)]
    pub keep_points: bool,
}

impl Default for DsmOptions {
    fn default() -> Self {
        Self {
            resolution_m: 0.5,
            crs: None,
            height_range_m: None,
            tile_cells: 1024,
            tile_overlap_cells: 24,
            pair_selection: PairSelectionConfig::default(),
            rectify: RectifyConfig::default(),
            disparity_median: GuidedMedian::default(),
            triangulate: TriangulateConfig::default(),
            // A 1 m Gaussian footprint at 0.5 m cells: closes sampling gaps, averages noise.
            rasterize: RasterizeOptions {
                radius_px: 2.0,
                sigma_px: Some(1.0),
            },
            fusion: FusionOptions::default(),
            keep_rectified: None,
            keep_points: false,
        }
    }
}

#[derive(Debug, Error)]
pub enum DsmError {
    #[error("need at least two images for stereo, got {0}")]
    TooFewImages(usize),
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error("cannot read '{path}': {message}")]
    Read { path: String, message: String },
    #[error("ROI x={x} y={y} w={w} h={h} is not inside '{path}' ({width}×{height} pixels)")]
    RoiOutside {
        path: String,
        x: usize,
        y: usize,
        w: usize,
        h: usize,
        width: usize,
        height: usize,
    },
    #[error("bounding box lon [{lon0}, {lon1}] lat [{lat0}, {lat1}] is invalid: need finite degrees with lon0 < lon1, lat0 < lat1, lat within ±85°")]
    BadBbox {
        lon0: f64,
        lat0: f64,
        lon1: f64,
        lat1: f64,
    },
    #[error("the area of interest is outside the footprint of {0}")]
    AreaOutside(String),
    #[error("no usable stereo pair for this area:\n{0}")]
    NoPairs(String),
    #[error("height range [{0}, {1}] m is invalid: need finite h_min < h_max")]
    BadHeightRange(f64, f64),
    #[error("{0}")]
    BadDisparityMedian(String),
    #[error("could not estimate the scene's heights from {pair}: {problem} (give the height range explicitly)")]
    HeightEstimate { pair: String, problem: String },
    #[error(transparent)]
    Gis(#[from] GisError),
    #[error(transparent)]
    Rasterize(#[from] RasterizeError),
    #[error("rectifying {pair}: {error}")]
    Rectify { pair: String, error: RectifyError },
    #[error("matching {pair}: {error}")]
    Match { pair: String, error: MatchError },
    #[error("triangulating {pair}: {message}")]
    Triangulate { pair: String, message: String },
    #[error(transparent)]
    Fusion(#[from] FusionError),
    #[error("map projection to {crs} is not smooth enough over a tile (residual {residual_m} m)")]
    Projection { crs: String, residual_m: f64 },
    #[error("writing tile: {0}")]
    Sink(String),
    #[error("writing '{path}': {message}")]
    Write { path: String, message: String },
}

/// One input image: its file, RPC, size and acquisition metadata.
#[derive(Debug, Clone)]
pub struct InputImage {
    pub path: PathBuf,
    pub name: String,
    pub rpc: Rpc,
    pub width: usize,
    pub height: usize,
    pub acquisition: Acquisition,
    /// Pyramid level of this view of the file: 1 = full resolution, 2 = every pixel is 2×2
    /// of the file's, …; `rpc`, `width` and `height` are those of the level.
    pub pyramid_scale: usize,
    /// Dynamic range of the pixel values: the file's `NBITS`, or its data type's width.
    pub value_bits: u32,
}

impl InputImage {
    /// The same image downsampled `scale` times (box-averaged when read), with the exact
    /// RPC of that level, so coarse tiles cost about as much as native ones.
    pub fn pyramid_level(&self, scale: usize) -> InputImage {
        let scale = scale.max(1);
        let total = self.pyramid_scale * scale;
        let mut level = self.clone();
        level.rpc = self.rpc.cropped_scaled(0.0, 0.0, scale as f64);
        level.width = (self.width / scale).max(1);
        level.height = (self.height / scale).max(1);
        level.pyramid_scale = total;
        level
    }
}

/// Opens every image: its RPC and size; errors name the file.
pub fn open_images(paths: &[PathBuf]) -> Result<Vec<InputImage>, DsmError> {
    if paths.len() < 2 {
        return Err(DsmError::TooFewImages(paths.len()));
    }
    paths.iter().map(|path| open_image(path)).collect()
}

/// Opens one image: its RPC, size and acquisition; errors name the file.
pub fn open_image(path: &Path) -> Result<InputImage, DsmError> {
    let dataset = crate::gis::open_raster(path).map_err(|message| DsmError::Read {
        path: path.display().to_string(),
        message,
    })?;
    let (width, height) = dataset.raster_size();
    if dataset.raster_count() == 0 || width == 0 || height == 0 {
        return Err(DsmError::Read {
            path: path.display().to_string(),
            message: "no raster band".into(),
        });
    }
    let file = camera::read_camera(path)?;
    let value_bits = value_bits(&dataset);
    Ok(InputImage {
        name: path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string()),
        path: path.to_path_buf(),
        rpc: file.rpc,
        width,
        height,
        acquisition: file.acquisition,
        pyramid_scale: 1,
        value_bits,
    })
}

/// Bits of band 1's values: `NBITS` where the file says (12-bit imagery in 16-bit pixels),
/// otherwise the width of an integer data type; 16 for anything else.
fn value_bits(dataset: &gdal::Dataset) -> u32 {
    use gdal::Metadata;
    let Ok(band) = dataset.rasterband(1) else {
        return 16;
    };
    let nbits = band
        .metadata_item("NBITS", "IMAGE_STRUCTURE")
        .and_then(|v| v.trim().parse::<u32>().ok())
        .filter(|&n| (1..=16).contains(&n));
    nbits.unwrap_or(match band.band_type() {
        gdal::raster::GdalDataType::UInt8 => 8,
        _ => 16,
    })
}

/// A pixel value as a LAS intensity: scaled from `value_bits` to 16 bits.
fn intensity_of(value: f32, value_bits: u32) -> u16 {
    let scaled = value as f64 * (65_536.0 / (1u64 << value_bits) as f64);
    scaled.round().clamp(0.0, 65_535.0) as u16
}

/// Reads array window `(col0, row0, w, h)` of band 1 as f32.
pub fn read_window(
    path: &Path,
    window: (usize, usize, usize, usize),
) -> Result<GrayImage, DsmError> {
    let err = |message: String| DsmError::Read {
        path: path.display().to_string(),
        message,
    };
    let dataset = crate::gis::open_raster(path).map_err(err)?;
    let band = dataset
        .rasterband(1)
        .map_err(|e| err(crate::gis::gdal_message(&e)))?;
    let (c0, r0, w, h) = window;
    let buffer = band
        .read_as::<f32>((c0 as isize, r0 as isize), (w, h), (w, h), None)
        .map_err(|e| {
            err(format!(
                "window {c0},{r0} {w}×{h}: {}",
                crate::gis::gdal_message(&e)
            ))
        })?;
    let (_, data) = buffer.into_shape_and_vec();
    Image::from_vec(w, h, data).ok_or_else(|| err("short read".into()))
}

/// Reads window `(col0, row0, w, h)` of pyramid level `scale` of band 1 (level pixel
/// (c, r) covers file pixels [c·scale, (c+1)·scale)), box-averaged by GDAL.
pub fn read_window_scaled(
    path: &Path,
    window: (usize, usize, usize, usize),
    scale: usize,
) -> Result<GrayImage, DsmError> {
    if scale <= 1 {
        return read_window(path, window);
    }
    let err = |message: String| DsmError::Read {
        path: path.display().to_string(),
        message,
    };
    let dataset = crate::gis::open_raster(path).map_err(err)?;
    let (full_w, full_h) = dataset.raster_size();
    let band = dataset
        .rasterband(1)
        .map_err(|e| err(crate::gis::gdal_message(&e)))?;
    let (c0, r0, w, h) = window;
    let (fc0, fr0) = (c0 * scale, r0 * scale);
    let (fw, fh) = (
        (w * scale).min(full_w.saturating_sub(fc0)),
        (h * scale).min(full_h.saturating_sub(fr0)),
    );
    if fw == 0 || fh == 0 {
        return Err(err(format!(
            "window {c0},{r0} {w}×{h} at 1/{scale} is outside the image"
        )));
    }
    let buffer = band
        .read_as::<f32>(
            (fc0 as isize, fr0 as isize),
            (fw, fh),
            (w, h),
            Some(gdal::raster::ResampleAlg::Average),
        )
        .map_err(|e| {
            err(format!(
                "window {c0},{r0} {w}×{h} at 1/{scale}: {}",
                crate::gis::gdal_message(&e)
            ))
        })?;
    let (_, data) = buffer.into_shape_and_vec();
    Image::from_vec(w, h, data).ok_or_else(|| err("short read".into()))
}

fn read_source(
    image: &InputImage,
    to_rect: &crate::rectify::Affine2,
    width: usize,
    height: usize,
) -> Result<Option<SourceImage>, DsmError> {
    let Some(window) = source_window(to_rect, width, height, image.width, image.height) else {
        return Ok(None);
    };
    let pixels = read_window_scaled(&image.path, window, image.pyramid_scale)?;
    Ok(Some(SourceImage {
        pixels,
        col0_px: window.0,
        row0_px: window.1,
        full_width: image.width,
        full_height: image.height,
    }))
}

/// One output tile: the core it writes and the grid it is computed on (core + overlap).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TileSpec {
    pub index: usize,
    /// Core cells in the output grid.
    pub col0: usize,
    pub row0: usize,
    pub width: usize,
    pub height: usize,
    /// The grid matched and rasterised: core plus overlap.
    pub work_grid: GridSpec,
    pub overlap_cells: usize,
}

/// Everything decided before any dense matching.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DsmPlan {
    pub grid: GridSpec,
    /// The area of interest as a lon/lat polygon.
    pub aoi_lonlat: Vec<(f64, f64)>,
    pub height_range_m: (f64, f64),
    /// How the height range was obtained.
    pub height_source: String,
    /// The coarse pass's sparse points (empty when the height range was given), pooled into
    /// each tile's own range.
    #[serde(skip)]
    pub coarse_points: Vec<CoarsePoint>,
    pub pairs: PairReport,
    pub tiles: Vec<TileSpec>,
}

impl DsmPlan {
    pub fn chosen_pairs(&self) -> Vec<(usize, usize)> {
        self.pairs
            .chosen()
            .map(|p| (p.reference, p.target))
            .collect()
    }
}

/// Samples per side of the AOI used for coverage and overlap.
const AOI_SAMPLES: usize = 12;

fn polygon_samples(poly: &[(f64, f64)]) -> Vec<(f64, f64)> {
    // Bilinear samples of a quadrilateral AOI (corners in order).
    let (a, b, c, d) = (poly[0], poly[1], poly[2], poly[3]);
    let mut out = Vec::with_capacity(AOI_SAMPLES * AOI_SAMPLES);
    for i in 0..AOI_SAMPLES {
        let v = (i as f64 + 0.5) / AOI_SAMPLES as f64;
        for j in 0..AOI_SAMPLES {
            let u = (j as f64 + 0.5) / AOI_SAMPLES as f64;
            let top = (a.0 + (b.0 - a.0) * u, a.1 + (b.1 - a.1) * u);
            let bottom = (d.0 + (c.0 - d.0) * u, d.1 + (c.1 - d.1) * u);
            out.push((
                top.0 + (bottom.0 - top.0) * v,
                top.1 + (bottom.1 - top.1) * v,
            ));
        }
    }
    out
}

fn common_validity(images: &[InputImage]) -> (f64, f64) {
    images.iter().fold((f64::MIN, f64::MAX), |(lo, hi), im| {
        let v = im.rpc.validity();
        (lo.max(v.h_min_m), hi.min(v.h_max_m))
    })
}

fn image_views(
    images: &[InputImage],
    aoi: &[(f64, f64)],
    heights: (f64, f64),
) -> Result<Vec<ImageView>, DsmError> {
    let samples = polygon_samples(aoi);
    let (clon, clat) = (
        samples.iter().map(|p| p.0).sum::<f64>() / samples.len() as f64,
        samples.iter().map(|p| p.1).sum::<f64>() / samples.len() as f64,
    );
    let hmid = 0.5 * (heights.0 + heights.1);
    // A ground point is seen when it projects inside the image at every height of the range.
    let coverage: Vec<Vec<bool>> = images
        .iter()
        .map(|im| {
            samples
                .iter()
                .map(|&p| {
                    [heights.0, heights.1].iter().all(|&h| {
                        im.rpc.project_checked(p.0, p.1, h).is_ok_and(|(c, r)| {
                            c >= 0.0 && r >= 0.0 && c <= im.width as f64 && r <= im.height as f64
                        })
                    })
                })
                .collect()
        })
        .collect();
    if coverage.iter().all(|c| !c.contains(&true)) {
        let names: Vec<&str> = images.iter().map(|im| im.name.as_str()).collect();
        return Err(DsmError::AreaOutside(format!(
            "every image ({})",
            names.join(", ")
        )));
    }
    images
        .iter()
        .zip(coverage)
        .map(|(im, covers)| {
            // An image that sees none of the area may not even have valid angles there.
            let angles = view_angles_within(&im.rpc, clon, clat, hmid, common_validity(images));
            let angles = match angles {
                Ok(a) => a,
                Err(_) if !covers.contains(&true) => camera::view::ViewAngles {
                    incidence_deg: f64::NAN,
                    elevation_deg: f64::NAN,
                    azimuth_deg: f64::NAN,
                    direction_enu: [0.0, 0.0, 1.0],
                },
                Err(e) => return Err(e.in_file(&im.path).into()),
            };
            let acq = &im.acquisition;
            Ok(ImageView {
                name: im.name.clone(),
                incidence_deg: angles.incidence_deg,
                azimuth_deg: angles.azimuth_deg,
                direction_enu: angles.direction_enu,
                covers,
                time_unix_s: acq.datetime.as_deref().and_then(parse_datetime_unix_s),
                sun_azimuth_deg: acq.sun_azimuth_deg,
                sun_elevation_deg: acq.sun_elevation_deg,
            })
        })
        .collect()
}

/// The viewing angles at a ground point from the image ray's points at two heights inside
/// the RPC's validity range (a fixed ±500 m step leaves the range of RPCs fitted on a flat
/// scene).
fn view_angles_within(
    rpc: &Rpc,
    lon_deg: f64,
    lat_deg: f64,
    h_m: f64,
    validity: (f64, f64),
) -> Result<camera::view::ViewAngles, CameraError> {
    use crate::geodesy::{geodetic_to_ecef, EnuFrame};
    let (col, row) = rpc.project_checked(lon_deg, lat_deg, h_m)?;
    let (h0, h1) = validity;
    let (lon0, lat0) = rpc.localize(col, row, h0)?;
    let (lon1, lat1) = rpc.localize(col, row, h1)?;
    let (a, b) = (
        geodetic_to_ecef(lon0, lat0, h0),
        geodetic_to_ecef(lon1, lat1, h1),
    );
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let enu = EnuFrame::new(lon_deg, lat_deg, h_m).ecef_direction_to_enu(d.map(|v| v / n));
    let incidence_deg = enu[2].clamp(-1.0, 1.0).acos().to_degrees();
    Ok(camera::view::ViewAngles {
        incidence_deg,
        elevation_deg: 90.0 - incidence_deg,
        azimuth_deg: enu[0].atan2(enu[1]).to_degrees().rem_euclid(360.0),
        direction_enu: enu,
    })
}

fn lonlat_box(poly: &[(f64, f64)], heights: (f64, f64)) -> GroundBox {
    let lon_min = poly.iter().map(|p| p.0).fold(f64::MAX, f64::min);
    let lon_max = poly.iter().map(|p| p.0).fold(f64::MIN, f64::max);
    let lat_min = poly.iter().map(|p| p.1).fold(f64::MAX, f64::min);
    let lat_max = poly.iter().map(|p| p.1).fold(f64::MIN, f64::max);
    GroundBox {
        lon_min_deg: lon_min,
        lon_max_deg: lon_max,
        lat_min_deg: lat_min,
        lat_max_deg: lat_max,
        h_min_m: heights.0,
        h_max_m: heights.1,
    }
}

fn roi_polygon(
    image: &InputImage,
    roi: (usize, usize, usize, usize),
    h_m: f64,
) -> Result<Vec<(f64, f64)>, DsmError> {
    let (x, y, w, h) = roi;
    let corners = [
        (x as f64, y as f64),
        ((x + w) as f64, y as f64),
        ((x + w) as f64, (y + h) as f64),
        (x as f64, (y + h) as f64),
    ];
    corners
        .iter()
        .map(|&(c, r)| {
            image
                .rpc
                .localize(c, r, h_m)
                .map_err(|e| e.in_file(&image.path).into())
        })
        .collect()
}

/// Makes the polygon counter-clockwise in (lon, lat).
fn counter_clockwise(mut poly: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    let n = poly.len();
    let twice: f64 = (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum();
    if twice < 0.0 {
        poly.reverse();
    }
    poly
}

/// The area's lon/lat polygon, the height range and how it was found, and the pair report.
pub fn plan(images: &[InputImage], area: Area, options: &DsmOptions) -> Result<DsmPlan, DsmError> {
    if images.len() < 2 {
        return Err(DsmError::TooFewImages(images.len()));
    }
    if let Some((lo, hi)) = options.height_range_m {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(DsmError::BadHeightRange(lo, hi));
        }
    }
    options
        .disparity_median
        .validate()
        .map_err(DsmError::BadDisparityMedian)?;
    check_resolution_m(options.resolution_m)?;
    if let Some(crs) = &options.crs {
        // Before the coarse pass, so a mistyped CRS fails at once.
        crs_units_per_metre(crs, 0.0)?;
    }
    let validity = common_validity(images);
    let first = &images[0];
    let mut aoi = match area {
        Area::Roi { x, y, w, h } => {
            if w == 0 || h == 0 || x + w > first.width || y + h > first.height {
                return Err(DsmError::RoiOutside {
                    path: first.path.display().to_string(),
                    x,
                    y,
                    w,
                    h,
                    width: first.width,
                    height: first.height,
                });
            }
            let h0 = options
                .height_range_m
                .map_or(first.rpc.height_off, |(lo, hi)| 0.5 * (lo + hi));
            counter_clockwise(roi_polygon(first, (x, y, w, h), h0)?)
        }
        Area::Bbox {
            lon0,
            lat0,
            lon1,
            lat1,
        } => {
            let ok = [lon0, lat0, lon1, lat1].iter().all(|v| v.is_finite())
                && lon0 < lon1
                && lat0 < lat1
                && lat0 > -85.0
                && lat1 < 85.0;
            if !ok {
                return Err(DsmError::BadBbox {
                    lon0,
                    lat0,
                    lon1,
                    lat1,
                });
            }
            vec![(lon0, lat0), (lon1, lat0), (lon1, lat1), (lon0, lat1)]
        }
    };
    let mut coarse = Vec::new();
    let (height_range_m, height_source) = match options.height_range_m {
        Some(range) => (range, "given".to_string()),
        None => {
            // Coarse pass on the best pair, searching the whole validity height range.
            let h0 = first.rpc.height_off;
            let views = image_views(images, &aoi, (h0, h0))?;
            let report = select_pairs(&views, &options.pair_selection);
            let best = report
                .chosen()
                .next()
                .ok_or_else(|| no_pairs(&report, images))?;
            let (i, j) = (best.reference, best.target);
            let points = coarse_points(
                &images[i],
                &images[j],
                &lonlat_box(&aoi, validity),
                &options.rectify,
                COARSE_WINDOW_M,
            )?;
            let (lo, med, hi) = height_summary(&points);
            coarse = points;
            // Kept for the whole run (each tile pools the points near it): no growth slack.
            coarse.shrink_to_fit();
            if let Area::Roi { x, y, w, h } = area {
                // The ROI's ground footprint depends on the height it is localised at.
                aoi = counter_clockwise(roi_polygon(first, (x, y, w, h), med)?);
            }
            let (range, margin) = height_range_with_margin(lo, hi);
            (
                range,
                format!(
                    "coarse pass on {} / {}: heights of sparse and 1/{COARSE_BLOCK_PX}-resolution dense matches lowest {lo:.1} m, median {med:.1} m, highest {hi:.1} m (each supported by {HEIGHT_SUPPORT_COUNT} within {HEIGHT_SUPPORT_TOLERANCE_M} m), ±{margin:.0} m margin",
                    images[i].name, images[j].name
                ),
            )
        }
    };
    let views = image_views(images, &aoi, height_range_m)?;
    let pairs = select_pairs(&views, &options.pair_selection);
    if pairs.chosen().next().is_none() {
        return Err(no_pairs(&pairs, images));
    }
    let (clon, clat) = (
        aoi.iter().map(|p| p.0).sum::<f64>() / aoi.len() as f64,
        aoi.iter().map(|p| p.1).sum::<f64>() / aoi.len() as f64,
    );
    let crs = options
        .crs
        .clone()
        .unwrap_or_else(|| format!("EPSG:{}", crate::geodesy::utm_epsg(clon, clat)));
    let cell_size = options.resolution_m * crs_units_per_metre(&crs, clat)?;
    let to_map = CrsTransform::new("EPSG:4326", &crs)?;
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for k in 0..aoi.len() {
        let (a, b) = (aoi[k], aoi[(k + 1) % aoi.len()]);
        for s in 0..8 {
            let t = s as f64 / 8.0;
            let (x, y) = to_map.apply(a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)?;
            xs.push(x);
            ys.push(y);
        }
    }
    let fold = |v: &[f64], f: fn(f64, f64) -> f64, init: f64| v.iter().copied().fold(init, f);
    let grid = GridSpec::covering(
        &crs,
        fold(&xs, f64::min, f64::MAX),
        fold(&ys, f64::min, f64::MAX),
        fold(&xs, f64::max, f64::MIN),
        fold(&ys, f64::max, f64::MIN),
        cell_size,
    )?;
    let tiles = plan_tiles(
        &grid,
        options.tile_cells.max(64),
        options.tile_overlap_cells,
    );
    Ok(DsmPlan {
        grid,
        aoi_lonlat: aoi,
        height_range_m,
        height_source,
        coarse_points: coarse,
        pairs,
        tiles,
    })
}

fn no_pairs(report: &PairReport, images: &[InputImage]) -> DsmError {
    if report.pairs.is_empty() {
        return DsmError::TooFewImages(images.len());
    }
    DsmError::NoPairs(
        report
            .pairs
            .iter()
            .map(|p| format!("  {} / {}: {}", p.reference_name, p.target_name, p.reason))
            .collect::<Vec<_>>()
            .join("\n"),
    )
}

fn plan_tiles(grid: &GridSpec, tile: usize, overlap: usize) -> Vec<TileSpec> {
    let mut tiles = Vec::new();
    for row0 in (0..grid.height).step_by(tile) {
        for col0 in (0..grid.width).step_by(tile) {
            let (w, h) = (tile.min(grid.width - col0), tile.min(grid.height - row0));
            tiles.push(TileSpec {
                index: tiles.len(),
                col0,
                row0,
                width: w,
                height: h,
                work_grid: grid.window(
                    col0 as i64 - overlap as i64,
                    row0 as i64 - overlap as i64,
                    w + 2 * overlap,
                    h + 2 * overlap,
                ),
                overlap_cells: overlap,
            });
        }
    }
    tiles
}

/// Largest side (m) of one coarse-pass window; larger areas are sampled by up to 4×4 windows,
/// so the coarse pass costs a bounded amount of memory whatever the area.
pub const COARSE_WINDOW_M: f64 = 600.0;

/// Heights (robust lowest, median, robust highest, see [`robust_height_extremes`]) of sparse
/// matches between two images over `gbox` (its height range is the search range), pooled
/// over windows of at most `window_m` (e.g. [`COARSE_WINDOW_M`]) spread over the box.
pub fn estimate_heights_over(
    reference: &InputImage,
    target: &InputImage,
    gbox: &GroundBox,
    cfg: &RectifyConfig,
    window_m: f64,
) -> Result<(f64, f64, f64), DsmError> {
    let points = coarse_points(reference, target, gbox, cfg, window_m)?;
    tracing::debug!(matches = points.len(), "coarse height pass");
    Ok(height_summary(&points))
}

/// Robust lowest, median and robust highest height of coarse points (at least one).
fn height_summary(points: &[CoarsePoint]) -> (f64, f64, f64) {
    let mut heights: Vec<f64> = points.iter().map(|p| p[2]).collect();
    heights.sort_by(f64::total_cmp);
    let (low, high) = robust_height_extremes(&heights);
    (low, heights[heights.len() / 2], high)
}

/// The sparse points of [`estimate_heights_over`] (at least 10).
pub fn coarse_points(
    reference: &InputImage,
    target: &InputImage,
    gbox: &GroundBox,
    cfg: &RectifyConfig,
    window_m: f64,
) -> Result<Vec<CoarsePoint>, DsmError> {
    let (mx, my) =
        crate::ground_camera::metres_per_degree(0.5 * (gbox.lat_min_deg + gbox.lat_max_deg));
    let (wx, wy) = (
        (gbox.lon_max_deg - gbox.lon_min_deg) * mx,
        (gbox.lat_max_deg - gbox.lat_min_deg) * my,
    );
    let (nx, ny) = (
        ((wx / window_m).ceil() as usize).clamp(1, 4),
        ((wy / window_m).ceil() as usize).clamp(1, 4),
    );
    let (dlon, dlat) = (
        (gbox.lon_max_deg - gbox.lon_min_deg) / nx as f64,
        (gbox.lat_max_deg - gbox.lat_min_deg) / ny as f64,
    );
    let (hlon, hlat) = (0.5 * dlon.min(window_m / mx), 0.5 * dlat.min(window_m / my));
    let mut heights = Vec::new();
    let mut last_error = None;
    for iy in 0..ny {
        for ix in 0..nx {
            let (clon, clat) = (
                gbox.lon_min_deg + (ix as f64 + 0.5) * dlon,
                gbox.lat_min_deg + (iy as f64 + 0.5) * dlat,
            );
            let window = GroundBox {
                lon_min_deg: clon - hlon,
                lon_max_deg: clon + hlon,
                lat_min_deg: clat - hlat,
                lat_max_deg: clat + hlat,
                ..*gbox
            };
            match sparse_points(reference, target, &window, cfg) {
                Ok(h) => heights.extend(h),
                Err(e) => last_error = Some(e),
            }
        }
    }
    if heights.len() < 10 {
        return Err(last_error.unwrap_or_else(|| DsmError::HeightEstimate {
            pair: format!("{} / {}", reference.name, target.name),
            problem: format!("only {} reliable sparse matches (need 10)", heights.len()),
        }));
    }
    Ok(heights)
}

/// Sparse heights within this distance of each other support each other.
const HEIGHT_SUPPORT_TOLERANCE_M: f64 = 3.0;
/// Heights (themselves included) needed within the tolerance for a height to count.
const HEIGHT_SUPPORT_COUNT: usize = 3;

/// The lowest and highest of the sorted sparse `heights` that have at least
/// [`HEIGHT_SUPPORT_COUNT`] heights within [`HEIGHT_SUPPORT_TOLERANCE_M`]: isolated
/// mismatches are dropped, while the few matches on a small tall object (a tower top) are
/// kept, which a percentile would cut. Falls back to the 2nd/98th percentiles when no
/// height is supported.
pub fn robust_height_extremes(heights: &[f64]) -> (f64, f64) {
    let supported = |i: usize| heights_near(heights, heights[i]) >= HEIGHT_SUPPORT_COUNT;
    let q = |f: f64| heights[((heights.len() - 1) as f64 * f).round() as usize];
    let low = (0..heights.len()).find(|&i| supported(i));
    let high = (0..heights.len()).rev().find(|&i| supported(i));
    match (low, high) {
        (Some(lo), Some(hi)) => (heights[lo], heights[hi]),
        _ => (q(0.02), q(0.98)),
    }
}

/// The search height range from coarse-pass extremes: a margin of a quarter of their spread
/// (at least 20 m) on each side.
fn height_range_with_margin(low_m: f64, high_m: f64) -> ((f64, f64), f64) {
    let margin = (0.25 * (high_m - low_m)).max(20.0);
    ((low_m - margin, high_m + margin), margin)
}

/// A triangulated sparse match of the coarse pass: lon, lat (degrees), height (m).
pub type CoarsePoint = [f64; 3];

/// Triangulated sparse matches between two images over one window, near the window.
fn sparse_points(
    reference: &InputImage,
    target: &InputImage,
    gbox: &GroundBox,
    cfg: &RectifyConfig,
) -> Result<Vec<CoarsePoint>, DsmError> {
    let pair = format!("{} / {}", reference.name, target.name);
    let fail = |problem: String| DsmError::HeightEstimate {
        pair: pair.clone(),
        problem,
    };
    let mut coarse = *cfg;
    coarse.pointing_correction = false;
    coarse.vertical_search_px = cfg.vertical_search_px.max(10);
    coarse.disparity_margin_px = cfg.disparity_margin_px.max(10);
    let mut t = rectifying_transforms(&reference.rpc, &target.rpc, gbox, &coarse).map_err(|e| {
        DsmError::Rectify {
            pair: pair.clone(),
            error: e,
        }
    })?;
    let src_ref = read_source(reference, &t.reference, t.width, t.height)?
        .ok_or_else(|| fail("the area is outside the reference image".into()))?;
    let src_tgt = read_source(target, &t.target, t.width, t.height)?
        .ok_or_else(|| fail("the area is outside the target image".into()))?;
    let (rect, _, _) =
        rectify_with(&src_ref, &src_tgt, &mut t, &coarse).map_err(|e| DsmError::Rectify {
            pair: pair.clone(),
            error: e,
        })?;
    let (Some(inv_ref), Some(inv_tgt)) = (t.reference.inverse(), t.target.inverse()) else {
        return Err(fail("singular rectification".into()));
    };
    let tri = TriangulateConfig {
        start_height_m: 0.5 * (gbox.h_min_m + gbox.h_max_m),
        max_error_m: 5.0,
        ..Default::default()
    };
    let ground = |m: &SparseMatch| -> Option<CoarsePoint> {
        let p1 = inv_ref.apply(m.x_ref, m.y_ref);
        let p2 = inv_tgt.apply(m.x_tgt, m.y_tgt);
        intersect(&reference.rpc, &target.rpc, p1, p2, &tri)
            .filter(|g| g.error_m <= 5.0 && g.h_m >= gbox.h_min_m && g.h_m <= gbox.h_max_m)
            .filter(|g| near_box(gbox, g.lon_deg, g.lat_deg))
            .map(|g| [g.lon_deg, g.lat_deg, g.h_m])
    };
    let sparse = sparse_matches(&rect, t.disparity, &coarse);
    let mut points: Vec<CoarsePoint> = sparse.iter().filter_map(ground).collect();
    let dense = dense_coarse_matches(&rect, t.disparity);
    let dense: Vec<CoarsePoint> = dense.par_iter().filter_map(ground).collect();
    let support = DENSE_SUPPORT_COUNT.max(dense.len() / DENSE_SUPPORT_SHARE);
    points.extend(well_supported(dense, support));
    Ok(points)
}

/// Side of the pixel blocks averaged before the coarse pass's dense match.
const COARSE_BLOCK_PX: usize = 4;
/// Dense coarse heights (themselves included) needed within [`HEIGHT_SUPPORT_TOLERANCE_M`]
/// for one to join the coarse points, at least: 24 blocks (≈ 100 m² at 0.5 m), or one in
/// [`DENSE_SUPPORT_SHARE`] of the dense points, so that a tower roof counts and scattered
/// mismatches do not.
const DENSE_SUPPORT_COUNT: usize = 24;
const DENSE_SUPPORT_SHARE: usize = 500;

/// The dense coarse match's SGM: lighter penalties than the full-resolution defaults, which
/// at 1/4 resolution smooth a tower roof (16 blocks across) into the ground around it.
fn coarse_sgm() -> SgmConfig {
    SgmConfig {
        p1: 6,
        p2: 48,
        ..SgmConfig::default()
    }
}

/// Dense SGM on the pair averaged over blocks of [`COARSE_BLOCK_PX`]: one match per block,
/// in full-resolution rectified coordinates. Sparse matches are few on small roofs, and a
/// tower top they miss would fall outside the searched heights; a dense match finds it.
fn dense_coarse_matches(rect: &RectifiedPair, range: DisparityRange) -> Vec<SparseMatch> {
    let f = COARSE_BLOCK_PX;
    let (w, h) = (rect.reference.width / f, rect.reference.height / f);
    if w < 32 || h < 32 {
        return Vec::new();
    }
    let coarse = RectifiedPair {
        reference: box_downsample(&rect.reference, f),
        target: box_downsample(&rect.target, f),
        reference_mask: block_all(&rect.reference_mask, f),
        target_mask: block_all(&rect.target_mask, f),
    };
    let coarse_range = DisparityRange {
        min_px: range.min_px.div_euclid(f as i32) - 1,
        max_px: (range.max_px + f as i32 - 1).div_euclid(f as i32) + 1,
    };
    let Ok(map) = SgmMatcher::new(coarse_sgm()).match_pair(&coarse, coarse_range) else {
        return Vec::new();
    };
    let centre = |c: usize| (c * f) as f64 + 0.5 * (f - 1) as f64;
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let d = *map.disparity_px.get(x, y);
            if d.is_finite() {
                let (x_ref, y_ref) = (centre(x), centre(y));
                out.push(SparseMatch {
                    x_ref,
                    y_ref,
                    x_tgt: x_ref - d as f64 * f as f64,
                    y_tgt: y_ref,
                    ncc: f64::NAN,
                });
            }
        }
    }
    out
}

/// Whether every pixel of each `f`×`f` block is valid.
fn block_all(mask: &Image<bool>, f: usize) -> Image<bool> {
    let (w, h) = (mask.width / f, mask.height / f);
    let data = (0..w * h)
        .map(|k| {
            let (bx, by) = (k % w * f, k / w * f);
            (by..by + f).all(|y| (bx..bx + f).all(|x| *mask.get(x, y)))
        })
        .collect();
    Image::from_vec(w, h, data).expect("block-sized buffer")
}

/// The points with at least `count` heights (themselves included) within
/// [`HEIGHT_SUPPORT_TOLERANCE_M`].
fn well_supported(mut points: Vec<CoarsePoint>, count: usize) -> Vec<CoarsePoint> {
    points.sort_by(|a, b| a[2].total_cmp(&b[2]));
    let heights: Vec<f64> = points.iter().map(|p| p[2]).collect();
    points
        .into_iter()
        .filter(|p| heights_near(&heights, p[2]) >= count)
        .collect()
}

/// How many of the sorted `heights` lie within [`HEIGHT_SUPPORT_TOLERANCE_M`] of `h`.
fn heights_near(heights: &[f64], h: f64) -> usize {
    let lo = heights.partition_point(|&v| v < h - HEIGHT_SUPPORT_TOLERANCE_M);
    let hi = heights.partition_point(|&v| v <= h + HEIGHT_SUPPORT_TOLERANCE_M);
    hi - lo
}

/// Whether a point lies in `gbox` grown by its own size on every side. The rectified window
/// spans the box at every searched height, so with a wide height range it sees far more
/// ground than the box; the heights that bound the box's relief are those of the box and
/// its neighbourhood, not of distant ground. The neighbourhood (not the box alone) because
/// sparse matches miss the bottoms of shadowed ravines and the like, which the relief
/// around them bounds.
fn near_box(gbox: &GroundBox, lon_deg: f64, lat_deg: f64) -> bool {
    let (grow_lon, grow_lat) = (
        gbox.lon_max_deg - gbox.lon_min_deg,
        gbox.lat_max_deg - gbox.lat_min_deg,
    );
    (gbox.lon_min_deg - grow_lon..=gbox.lon_max_deg + grow_lon).contains(&lon_deg)
        && (gbox.lat_min_deg - grow_lat..=gbox.lat_max_deg + grow_lat).contains(&lat_deg)
}

/// The pipeline's stages, for progress and timings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Rectify,
    Match,
    Triangulate,
    Rasterize,
    Fuse,
}

impl Stage {
    pub const ALL: [Stage; 5] = [
        Stage::Rectify,
        Stage::Match,
        Stage::Triangulate,
        Stage::Rasterize,
        Stage::Fuse,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Stage::Rectify => "rectify",
            Stage::Match => "match",
            Stage::Triangulate => "triangulate",
            Stage::Rasterize => "rasterize",
            Stage::Fuse => "fuse",
        }
    }
}

/// Per-pair figures of one tile.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PairTileReport {
    pub reference: String,
    pub target: String,
    pub rectified_width: usize,
    pub rectified_height: usize,
    pub disparity_min_px: i32,
    pub disparity_max_px: i32,
    /// Heights searched on this tile, and how they were found ([`tile_height_range`]).
    pub height_range_m: (f64, f64),
    pub height_source: String,
    pub epipolar_residual_px: f64,
    pub pointing: Option<PointingCorrection>,
    pub sparse_matches: usize,
    pub triangulation: TriangulationStats,
    /// How this pair's heights were aligned before fusion ([`crate::align`]): its offset from
    /// the pairs' consensus. `None` with alignment off, with a single pair, or with too few
    /// points in common with the anchor.
    #[serde(default)]
    pub alignment: Option<PairAlignment>,
    pub valid_cells: usize,
}

/// A finished tile: its core, ready to be written at `(spec.col0, spec.row0)`.
#[derive(Debug, Clone)]
pub struct TileResult {
    pub spec: TileSpec,
    pub elevation_m: Image<f32>,
    pub confidence: Image<f32>,
    /// The triangulated points over the core (heights above the ellipsoid), when
    /// [`DsmOptions::keep_points`]; empty otherwise.
    pub points: Vec<CloudPoint>,
    pub pairs: Vec<PairTileReport>,
    pub timings: Vec<(Stage, Duration)>,
}

/// Corners and edge midpoints of a grid, in lon/lat.
pub fn grid_outline_lonlat(grid: &GridSpec) -> Result<Vec<(f64, f64)>, DsmError> {
    let to_lonlat = CrsTransform::new(&grid.crs, "EPSG:4326")?;
    let mut corners = Vec::new();
    for (fx, fy) in [
        (0.0, 0.0),
        (1.0, 0.0),
        (1.0, 1.0),
        (0.0, 1.0),
        (0.5, 0.0),
        (1.0, 0.5),
        (0.5, 1.0),
        (0.0, 0.5),
    ] {
        let x = grid.origin_x + fx * grid.width as f64 * grid.pixel_size_m;
        let y = grid.origin_y - fy * grid.height as f64 * grid.pixel_size_m;
        corners.push(to_lonlat.apply(x, y)?);
    }
    Ok(corners)
}

/// The height range searched on one tile, and how it was found: the given range; the
/// plan's coarse pass when the plan has one tile; otherwise a coarse pass over this tile
/// (searching the images' RPC height range), or that RPC range itself when the tile's
/// coarse pass finds too few matches (e.g. water, clouds). With strong relief each tile
/// thus searches only its own heights.
pub fn tile_height_range(
    images: &[InputImage],
    plan: &DsmPlan,
    tile_corners_lonlat: &[(f64, f64)],
    options: &DsmOptions,
) -> ((f64, f64), String) {
    if options.height_range_m.is_some() || plan.tiles.len() <= 1 {
        return (plan.height_range_m, "plan".into());
    }
    let validity = common_validity(images);
    let Some(&(i, j)) = plan.chosen_pairs().first() else {
        return (validity, "RPC validity heights (no pair)".into());
    };
    let search = lonlat_box(tile_corners_lonlat, validity);
    let own = coarse_points(
        &images[i],
        &images[j],
        &search,
        &options.rectify,
        COARSE_WINDOW_M,
    );
    let mut points = own.unwrap_or_default();
    let own_count = points.len();
    points.extend(
        plan.coarse_points
            .iter()
            .filter(|p| near_box(&search, p[0], p[1])),
    );
    if points.len() < 10 {
        return (
            validity,
            format!(
                "RPC validity heights ({} coarse points near the tile)",
                points.len()
            ),
        );
    }
    let (lo, _, hi) = height_summary(&points);
    let (range, margin) = height_range_with_margin(lo, hi);
    (
        range,
        format!(
            "tile coarse pass ({own_count} points) and the plan's ({} near the tile): {lo:.1}–{hi:.1} m, ±{margin:.0} m margin",
            points.len() - own_count
        ),
    )
}

/// Runs one tile: every chosen pair through rectify → match → triangulate → rasterise,
/// then fusion. `on_stage` is called as each stage of each pair finishes.
pub fn process_tile(
    images: &[InputImage],
    plan: &DsmPlan,
    tile: &TileSpec,
    matcher: &dyn Matcher,
    options: &DsmOptions,
    on_stage: &(dyn Fn(Stage) + Sync),
) -> Result<TileResult, DsmError> {
    let grid = &tile.work_grid;
    let corners = grid_outline_lonlat(grid)?;
    let (height_range_m, height_source) = tile_height_range(images, plan, &corners, options);
    let gbox = lonlat_box(&corners, height_range_m);
    let local_map = LocalProjection::fit(
        &CrsTransform::new("EPSG:4326", &grid.crs)?,
        &grid.crs,
        &gbox,
    )?;
    let mut timings: Vec<(Stage, Duration)> =
        Stage::ALL.iter().map(|&s| (s, Duration::ZERO)).collect();
    let mut add = |stage: Stage, since: Instant| {
        timings[Stage::ALL.iter().position(|&s| s == stage).unwrap_or(0)].1 += since.elapsed();
        on_stage(stage);
    };
    let mut dsms: Vec<RasterDsm> = Vec::new();
    let mut reports = Vec::new();
    let mut tri_cfg = options.triangulate;
    tri_cfg.start_height_m = 0.5 * (height_range_m.0 + height_range_m.1);
    let mut cloud = Vec::new();
    let overlap = tile.overlap_cells as i64;
    let core = grid.window(overlap, overlap, tile.width, tile.height);
    // Per pairwise DSM: its pair's id in the point cloud and its weight in the consensus.
    let mut dsm_pairs: Vec<(u16, f64)> = Vec::new();
    let chosen: Vec<_> = plan.pairs.chosen().collect();
    for (pair_index, assessment) in chosen.iter().enumerate() {
        let (i, j) = (assessment.reference, assessment.target);
        let pair_id = u16::try_from(pair_index + 1).unwrap_or(u16::MAX);
        let (reference, target) = (&images[i], &images[j]);
        let pair = format!("{} / {}", reference.name, target.name);
        let t0 = Instant::now();
        let mut t = rectifying_transforms(&reference.rpc, &target.rpc, &gbox, &options.rectify)
            .map_err(|error| DsmError::Rectify {
                pair: pair.clone(),
                error,
            })?;
        let sources = (
            read_source(reference, &t.reference, t.width, t.height)?,
            read_source(target, &t.target, t.width, t.height)?,
        );
        let (Some(src_ref), Some(src_tgt)) = sources else {
            // This pair does not see this tile: the others may.
            for s in [
                Stage::Rectify,
                Stage::Match,
                Stage::Triangulate,
                Stage::Rasterize,
            ] {
                add(s, Instant::now());
            }
            continue;
        };
        let (rect, pointing, sparse) = rectify_with(&src_ref, &src_tgt, &mut t, &options.rectify)
            .map_err(|error| DsmError::Rectify {
            pair: pair.clone(),
            error,
        })?;
        drop((src_ref, src_tgt));
        add(Stage::Rectify, t0);

        let t0 = Instant::now();
        let mut disparity =
            matcher
                .match_pair(&rect, t.disparity)
                .map_err(|error| DsmError::Match {
                    pair: pair.clone(),
                    error,
                })?;
        mask_disparities(&mut disparity, &rect);
        guided_median(
            &mut disparity,
            &rect.reference,
            &rect.reference_mask,
            &options.disparity_median,
        );
        if let Some(dir) = &options.keep_rectified {
            write_rectified_pair(dir, tile, (reference, target), &rect, &t, &disparity)?;
        }
        // The point cloud's intensities come from the rectified reference.
        let reference_pixels = options.keep_points.then_some(rect.reference);
        drop((rect.target, rect.reference_mask, rect.target_mask));
        add(Stage::Match, t0);

        let t0 = Instant::now();
        let (points, stats) = triangulate(
            &reference.rpc,
            &target.rpc,
            &t.without_pointing(pointing),
            &disparity,
            &tri_cfg,
        )
        .map_err(|e| DsmError::Triangulate {
            pair: pair.clone(),
            message: e.to_string(),
        })?;
        drop(disparity);
        add(Stage::Triangulate, t0);

        let t0 = Instant::now();
        let mut map_points: Vec<MapPoint> = points
            .iter()
            .map(|p| {
                let (x, y) = local_map.apply(p.lon_deg, p.lat_deg);
                MapPoint {
                    x,
                    y,
                    z: p.h_m,
                    weight: 1.0,
                }
            })
            .collect();
        let alignment = match alignment_anchor(&reports).map(|k| &dsms[k]) {
            Some(anchor) if options.fusion.align_pairs => {
                reference_ray_per_m(&reference.rpc, &gbox, &local_map)
                    .and_then(|ray| align_on_anchor(&mut map_points, anchor, ray))
            }
            _ => None,
        }
        .map(|(height_offset_m, points)| PairAlignment {
            anchor: false,
            height_offset_m,
            points,
        });
        if let Some(pixels) = &reference_pixels {
            cloud.extend(
                points
                    .iter()
                    .zip(&map_points)
                    .filter(|(_, m)| core.contains(m.x, m.y))
                    .map(|(p, m)| CloudPoint {
                        x: m.x,
                        y: m.y,
                        z_m: m.z,
                        intensity: intensity_of(
                            *pixels.get(p.reference_px[0] as usize, p.reference_px[1] as usize),
                            reference.value_bits,
                        ),
                        pair: pair_id,
                        confidence: p.confidence,
                        error_m: p.error_m,
                    }),
            );
        }
        drop((points, reference_pixels));
        let dsm = rasterize(&map_points, grid, &options.rasterize)?;
        add(Stage::Rasterize, t0);
        reports.push(PairTileReport {
            reference: reference.name.clone(),
            target: target.name.clone(),
            rectified_width: t.width,
            rectified_height: t.height,
            disparity_min_px: t.disparity.min_px,
            disparity_max_px: t.disparity.max_px,
            height_range_m,
            height_source: height_source.clone(),
            epipolar_residual_px: t.epipolar_residual_px,
            pointing,
            sparse_matches: sparse.len(),
            triangulation: stats,
            alignment,
            valid_cells: dsm.valid_cells(),
        });
        dsms.push(dsm);
        dsm_pairs.push((pair_id, stereo_weight(assessment.convergence_deg)));
    }
    if options.fusion.align_pairs {
        settle_heights(&mut dsms, &mut reports, &mut cloud, &dsm_pairs);
    }
    let t0 = Instant::now();
    let (elevation_m, confidence) = if dsms.is_empty() {
        (
            Image::filled(tile.width, tile.height, f32::NAN),
            Image::filled(tile.width, tile.height, 0.0),
        )
    } else {
        let fused = fuse(&dsms, &options.fusion)?;
        let confidence = fused.confidence(dsms.len());
        (crop(&fused.elevation_m, tile), crop(&confidence, tile))
    };
    add(Stage::Fuse, t0);
    Ok(TileResult {
        spec: tile.clone(),
        elevation_m,
        confidence,
        points: cloud,
        pairs: reports,
        timings,
    })
}

/// The pairwise DSM the others are aligned on: the first with enough valid cells.
fn alignment_anchor(reports: &[PairTileReport]) -> Option<usize> {
    reports
        .iter()
        .position(|r| r.valid_cells >= MIN_ALIGNMENT_POINTS)
}

/// Moves the anchor and the pairs aligned on it to their consensus ([`consensus_offset_m`]),
/// and reports each one's offset from it. The move is vertical: it is small beside the
/// offsets removed along the rays.
fn settle_heights(
    dsms: &mut [RasterDsm],
    reports: &mut [PairTileReport],
    cloud: &mut [CloudPoint],
    dsm_pairs: &[(u16, f64)],
) {
    let Some(anchor) = alignment_anchor(reports) else {
        return;
    };
    let above_anchor_m: Vec<Option<f64>> = (0..dsms.len())
        .map(|k| match &reports[k].alignment {
            _ if k == anchor => Some(0.0),
            Some(a) => Some(a.height_offset_m),
            None => None,
        })
        .collect();
    let weighted: Vec<(f64, f64)> = above_anchor_m
        .iter()
        .zip(dsm_pairs)
        .filter_map(|(offset, pair)| offset.map(|o| (o, pair.1)))
        .collect();
    if weighted.len() < 2 {
        return;
    }
    let consensus_m = consensus_offset_m(&weighted);
    for (k, offset_m) in above_anchor_m.iter().enumerate() {
        let Some(offset_m) = offset_m else {
            continue;
        };
        for v in &mut dsms[k].elevation_m.data {
            *v += consensus_m as f32;
        }
        let pair_id = dsm_pairs[k].0;
        for p in cloud.iter_mut().filter(|p| p.pair == pair_id) {
            p.z_m += consensus_m;
        }
        reports[k].alignment = Some(PairAlignment {
            anchor: k == anchor,
            height_offset_m: offset_m - consensus_m,
            points: reports[k].alignment.map_or(0, |a| a.points),
        });
    }
}

/// Horizontal move (grid CRS units) of the point of a reference pixel's ray as it rises 1 m,
/// at the centre of `gbox`: nearly constant over a tile.
fn reference_ray_per_m(
    camera: &Rpc,
    gbox: &GroundBox,
    local_map: &LocalProjection,
) -> Option<(f64, f64)> {
    let (lon, lat) = (
        0.5 * (gbox.lon_min_deg + gbox.lon_max_deg),
        0.5 * (gbox.lat_min_deg + gbox.lat_max_deg),
    );
    let h_m = 0.5 * (gbox.h_min_m + gbox.h_max_m);
    let (col, row) = camera.project(lon, lat, h_m);
    let low = camera.localize(col, row, h_m).ok()?;
    let high = camera.localize(col, row, h_m + 1.0).ok()?;
    let (x0, y0) = local_map.apply(low.0, low.1);
    let (x1, y1) = local_map.apply(high.0, high.1);
    let ray = (x1 - x0, y1 - y0);
    (ray.0.is_finite() && ray.1.is_finite()).then_some(ray)
}

/// The JSON that [`write_rectified_pair`] writes beside its four rasters.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RectifiedPairInfo {
    pub tile: usize,
    pub reference: String,
    pub target: String,
    pub width_px: usize,
    pub height_px: usize,
    /// The disparity range searched: `target column = reference column − d`.
    pub disparity_min_px: i32,
    pub disparity_max_px: i32,
    pub reference_image: String,
    pub target_image: String,
    /// The matched disparity (after the post-filter; NaN unmatched) and its confidence.
    pub disparity_image: String,
    pub confidence_image: String,
}

/// Writes a pair's rectified images (NaN outside the source images), the matched disparity
/// and its confidence as one-band Float32 TIFFs and the searched disparity range as JSON,
/// named `tileNNN_<reference>_<target>_*` in `dir` (created when missing): the matcher's
/// exact input and output, for inspection or for running another matcher on the same pair.
pub fn write_rectified_pair(
    dir: &Path,
    tile: &TileSpec,
    (reference, target): (&InputImage, &InputImage),
    rect: &RectifiedPair,
    transforms: &RectifyingTransforms,
    matched: &DisparityMap,
) -> Result<RectifiedPairInfo, DsmError> {
    let write_error = |path: &Path, message: String| DsmError::Write {
        path: path.display().to_string(),
        message,
    };
    std::fs::create_dir_all(dir).map_err(|e| write_error(dir, e.to_string()))?;
    let safe = |name: &str| -> String {
        let stem = Path::new(name).file_stem().and_then(|s| s.to_str());
        stem.unwrap_or(name)
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    };
    let stem = format!(
        "tile{:03}_{}_{}",
        tile.index,
        safe(&reference.name),
        safe(&target.name)
    );
    let masked = |image: &Image<f32>, mask: &Image<bool>| Image {
        width: image.width,
        height: image.height,
        data: image
            .data
            .iter()
            .zip(&mask.data)
            .map(|(&v, &inside)| if inside { v } else { f32::NAN })
            .collect(),
    };
    let images = [
        ("reference", &masked(&rect.reference, &rect.reference_mask)),
        ("target", &masked(&rect.target, &rect.target_mask)),
        ("disparity", &matched.disparity_px),
        ("confidence", &matched.confidence),
    ];
    for (which, image) in images {
        let path = dir.join(format!("{stem}_{which}.tif"));
        crate::gt::write_f32_tiff(&path, image).map_err(|e| write_error(&path, e.to_string()))?;
    }
    let info = RectifiedPairInfo {
        tile: tile.index,
        reference: reference.name.clone(),
        target: target.name.clone(),
        width_px: rect.reference.width,
        height_px: rect.reference.height,
        disparity_min_px: transforms.disparity.min_px,
        disparity_max_px: transforms.disparity.max_px,
        reference_image: format!("{stem}_reference.tif"),
        target_image: format!("{stem}_target.tif"),
        disparity_image: format!("{stem}_disparity.tif"),
        confidence_image: format!("{stem}_confidence.tif"),
    };
    let path = dir.join(format!("{stem}_pair.json"));
    let json = serde_json::to_vec_pretty(&info).map_err(|e| write_error(&path, e.to_string()))?;
    std::fs::write(&path, json).map_err(|e| write_error(&path, e.to_string()))?;
    Ok(info)
}

/// Computes the DSM of one given grid (e.g. a web map tile's EPSG:3857 pixel grid) from
/// the images: chooses the pairs that see it, runs every stage on the grid widened by
/// `overlap_cells` (so neighbouring grids match the same image content near their shared
/// edge) and returns the fused core. `Ok(None)` when no pair of images sees the grid.
pub fn compute_grid(
    images: &[InputImage],
    grid: &GridSpec,
    overlap_cells: usize,
    height_range_m: (f64, f64),
    matcher: &dyn Matcher,
    options: &DsmOptions,
) -> Result<Option<TileResult>, DsmError> {
    if images.len() < 2 {
        return Err(DsmError::TooFewImages(images.len()));
    }
    let (lo, hi) = height_range_m;
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err(DsmError::BadHeightRange(lo, hi));
    }
    grid.check()?;
    let to_lonlat = CrsTransform::new(&grid.crs, "EPSG:4326")?;
    let (w_m, h_m) = (
        grid.width as f64 * grid.pixel_size_m,
        grid.height as f64 * grid.pixel_size_m,
    );
    let aoi = counter_clockwise(
        [(0.0, 0.0), (w_m, 0.0), (w_m, h_m), (0.0, h_m)]
            .iter()
            .map(|&(dx, dy)| to_lonlat.apply(grid.origin_x + dx, grid.origin_y - dy))
            .collect::<Result<Vec<_>, _>>()?,
    );
    let views = match image_views(images, &aoi, height_range_m) {
        Ok(views) => views,
        Err(DsmError::AreaOutside(_)) => return Ok(None),
        Err(e) => return Err(e),
    };
    let pairs = select_pairs(&views, &options.pair_selection);
    for p in &pairs.pairs {
        tracing::debug!(
            "grid pair {} / {}: {}",
            p.reference_name,
            p.target_name,
            p.reason
        );
    }
    if pairs.chosen().next().is_none() {
        return Ok(None);
    }
    let overlap = overlap_cells as i64;
    let tile = TileSpec {
        index: 0,
        col0: 0,
        row0: 0,
        width: grid.width,
        height: grid.height,
        work_grid: grid.window(
            -overlap,
            -overlap,
            grid.width + 2 * overlap_cells,
            grid.height + 2 * overlap_cells,
        ),
        overlap_cells,
    };
    let plan = DsmPlan {
        grid: grid.clone(),
        aoi_lonlat: aoi,
        height_range_m,
        height_source: "given".into(),
        coarse_points: Vec::new(),
        pairs,
        tiles: vec![tile.clone()],
    };
    process_tile(images, &plan, &tile, matcher, options, &|_| {}).map(Some)
}

fn crop<T: Copy>(img: &Image<T>, tile: &TileSpec) -> Image<T> {
    let o = tile.overlap_cells;
    let mut data = Vec::with_capacity(tile.width * tile.height);
    for r in 0..tile.height {
        data.extend_from_slice(&img.row(r + o)[o..o + tile.width]);
    }
    Image {
        width: tile.width,
        height: tile.height,
        data,
    }
}

/// Disparities whose reference pixel or matched target pixel lies outside its image → NaN.
fn mask_disparities(map: &mut DisparityMap, pair: &crate::matching::RectifiedPair) {
    let w = map.disparity_px.width;
    for y in 0..map.disparity_px.height {
        for x in 0..w {
            let i = y * w + x;
            let d = map.disparity_px.data[i];
            if !d.is_finite() {
                continue;
            }
            let xt = (x as f32 - d).round();
            let ok = pair.reference_mask.data[i]
                && xt >= 0.0
                && (xt as usize) < w
                && pair.target_mask.data[y * w + xt as usize];
            if !ok {
                map.disparity_px.data[i] = f32::NAN;
                map.confidence.data[i] = 0.0;
            }
        }
    }
}

/// A map projection over a tile replaced by a quadratic in (lon, lat), fitted to PROJ on a
/// 7×7 lattice: millions of points transform in microseconds, to well under a millimetre.
struct LocalProjection {
    lon0: f64,
    lat0: f64,
    cx: [f64; 6],
    cy: [f64; 6],
}

impl LocalProjection {
    /// Largest accepted lattice residual (m).
    const MAX_RESIDUAL_M: f64 = 1e-3;

    fn basis(u: f64, v: f64) -> [f64; 6] {
        [1.0, u, v, u * u, u * v, v * v]
    }

    fn fit(transform: &CrsTransform, crs: &str, gbox: &GroundBox) -> Result<Self, DsmError> {
        let (lon0, lat0) = (
            0.5 * (gbox.lon_min_deg + gbox.lon_max_deg),
            0.5 * (gbox.lat_min_deg + gbox.lat_max_deg),
        );
        // A small margin: triangulated points may fall slightly outside the box.
        let (hw, hh) = (
            0.6 * (gbox.lon_max_deg - gbox.lon_min_deg),
            0.6 * (gbox.lat_max_deg - gbox.lat_min_deg),
        );
        let mut samples = Vec::new();
        for i in 0..7 {
            for j in 0..7 {
                let u = hw * (j as f64 / 3.0 - 1.0);
                let v = hh * (i as f64 / 3.0 - 1.0);
                let (x, y) = transform.apply(lon0 + u, lat0 + v)?;
                samples.push((u, v, x, y));
            }
        }
        let solve = |pick: fn(&(f64, f64, f64, f64)) -> f64| {
            let mut ata = [[0.0; 6]; 6];
            let mut atb = [0.0; 6];
            for s in &samples {
                let b = Self::basis(s.0 / hw, s.1 / hh);
                for r in 0..6 {
                    for c in 0..6 {
                        ata[r][c] += b[r] * b[c];
                    }
                    atb[r] += b[r] * pick(s);
                }
            }
            solve_dense(ata, atb)
        };
        let (Some(cx), Some(cy)) = (solve(|s| s.2), solve(|s| s.3)) else {
            return Err(DsmError::Projection {
                crs: crs.to_string(),
                residual_m: f64::NAN,
            });
        };
        // Fitted on normalised (u/hw, v/hh); rewritten for (u, v).
        let lp = LocalProjection {
            lon0,
            lat0,
            cx: scale_coeffs(cx, hw, hh),
            cy: scale_coeffs(cy, hw, hh),
        };
        let residual = samples
            .iter()
            .map(|s| {
                let (x, y) = lp.apply(lon0 + s.0, lat0 + s.1);
                (x - s.2).hypot(y - s.3)
            })
            .fold(0.0, f64::max);
        if residual.is_nan() || residual > Self::MAX_RESIDUAL_M {
            return Err(DsmError::Projection {
                crs: crs.to_string(),
                residual_m: residual,
            });
        }
        Ok(lp)
    }

    #[inline]
    fn apply(&self, lon: f64, lat: f64) -> (f64, f64) {
        let b = Self::basis(lon - self.lon0, lat - self.lat0);
        let dot = |c: &[f64; 6]| c.iter().zip(&b).map(|(a, b)| a * b).sum::<f64>();
        (dot(&self.cx), dot(&self.cy))
    }
}

/// Coefficients fitted on (u/hw, v/hh) rewritten for (u, v).
fn scale_coeffs(c: [f64; 6], hw: f64, hh: f64) -> [f64; 6] {
    [
        c[0],
        c[1] / hw,
        c[2] / hh,
        c[3] / (hw * hw),
        c[4] / (hw * hh),
        c[5] / (hh * hh),
    ]
}

/// Gaussian elimination with partial pivoting for a small dense system.
fn solve_dense<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let pivot = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in (col + 1)..N {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col];
            for (k, v) in a[row].iter_mut().enumerate().skip(col) {
                *v -= f * pivot_row[k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; N];
    for row in (0..N).rev() {
        let s: f64 = ((row + 1)..N).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Per-stage timings and counts of a whole run, for the report.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RunTotals {
    pub timings_s: Vec<(Stage, f64)>,
    pub disparities: usize,
    pub points: usize,
    pub dropped_error: usize,
    pub valid_cells: usize,
    /// Cells of the area (the grid's; `dsm --aoi` counts those inside its polygons).
    pub cells: usize,
}

impl RunTotals {
    pub fn add_tile(&mut self, tile: &TileResult) {
        if self.timings_s.is_empty() {
            self.timings_s = Stage::ALL.iter().map(|&s| (s, 0.0)).collect();
        }
        for (stage, d) in &tile.timings {
            if let Some(e) = self.timings_s.iter_mut().find(|e| e.0 == *stage) {
                e.1 += d.as_secs_f64();
            }
        }
        for p in &tile.pairs {
            self.disparities += p.triangulation.disparities;
            self.points += p.triangulation.points;
            self.dropped_error += p.triangulation.dropped_error;
        }
        self.valid_cells += tile
            .elevation_m
            .data
            .iter()
            .filter(|v| v.is_finite())
            .count();
        self.cells += tile.elevation_m.len();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The real Pléiades pair's images, or `None` (with a SKIP message) without ../shared.
    fn pleiades_pair() -> Option<Vec<InputImage>> {
        let Some(dir) = pleiades_dir() else {
            eprintln!("SKIP: ../shared/data/pleiades-s2p absent");
            return None;
        };
        Some(open_images(&[dir.join("pair/img_01.tif"), dir.join("pair/img_02.tif")]).unwrap())
    }

    pub(crate) fn pleiades_dir() -> Option<PathBuf> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/pleiades-s2p");
        let alt = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/pleiades-s2p");
        let from_env = std::env::var_os("DSMTILES_SHARED_DATA").map(PathBuf::from);
        from_env
            .into_iter()
            .chain([dir, alt])
            .find(|d| d.join("pair/img_01.tif").exists())
    }

    #[test]
    fn pyramid_levels_average_pixels_and_keep_the_camera() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ramp.tif");
        let (w, h) = (8usize, 6usize);
        let pixels: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        {
            let driver = gdal::DriverManager::get_driver_by_name("GTiff").unwrap();
            let ds = driver
                .create_with_band_type::<f32, _>(&path, w, h, 1)
                .unwrap();
            let mut buffer = gdal::raster::Buffer::new((w, h), pixels.clone());
            ds.rasterband(1)
                .unwrap()
                .write((0, 0), (w, h), &mut buffer)
                .unwrap();
        }
        let level = read_window_scaled(&path, (1, 1, 2, 2), 2).unwrap();
        // Level pixel (c, r) is the mean of file pixels [2c, 2c+2) × [2r, 2r+2).
        let mean = |c: usize, r: usize| {
            let at = |x: usize, y: usize| pixels[y * w + x];
            (at(2 * c, 2 * r)
                + at(2 * c + 1, 2 * r)
                + at(2 * c, 2 * r + 1)
                + at(2 * c + 1, 2 * r + 1))
                / 4.0
        };
        for (c, r) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            assert_eq!(*level.get(c, r), mean(c + 1, r + 1), "level pixel {c},{r}");
        }
        assert!(read_window_scaled(&path, (4, 0, 2, 2), 2).is_err());
    }

    #[test]
    fn a_pyramid_level_sees_the_ground_at_scaled_pixels() {
        let Some(dir) = pleiades_dir() else {
            eprintln!("SKIP: ../shared/data/pleiades-s2p absent");
            return;
        };
        let images =
            open_images(&[dir.join("pair/img_01.tif"), dir.join("pair/img_02.tif")]).unwrap();
        let full = &images[0];
        let quarter = full.pyramid_level(2).pyramid_level(2);
        assert_eq!(quarter.pyramid_scale, 4);
        assert_eq!(
            (quarter.width, quarter.height),
            (full.width / 4, full.height / 4)
        );
        let (lon, lat) = full.rpc.localize(500.0, 400.0, 2300.0).unwrap();
        let (c, r) = quarter.rpc.project(lon, lat, 2300.0);
        // GDAL pixel-corner convention: file pixel x is level pixel x / 4.
        assert!(
            (c - 125.0).abs() < 1e-6 && (r - 100.0).abs() < 1e-6,
            "{c} {r}"
        );
    }

    #[test]
    fn tiles_cover_the_grid_once_and_overlap_their_neighbours() {
        let grid = GridSpec {
            crs: "EPSG:32740".into(),
            origin_x: 1000.0,
            origin_y: 2000.0,
            pixel_size_m: 0.5,
            width: 700,
            height: 300,
        };
        let tiles = plan_tiles(&grid, 256, 16);
        assert_eq!(tiles.len(), 3 * 2);
        let mut hits = vec![0u8; grid.width * grid.height];
        for t in &tiles {
            for r in t.row0..t.row0 + t.height {
                for c in t.col0..t.col0 + t.width {
                    hits[r * grid.width + c] += 1;
                }
            }
            // The work grid is the core widened by the overlap, on the same cell lattice.
            assert_eq!(t.work_grid.width, t.width + 32);
            let (x, y) = t.work_grid.cell_center(16, 16);
            assert_eq!((x, y), grid.cell_center(t.col0, t.row0));
            let core = crop(
                &Image::filled(t.work_grid.width, t.work_grid.height, 1u8),
                t,
            );
            assert_eq!((core.width, core.height), (t.width, t.height));
        }
        assert!(hits.iter().all(|&h| h == 1));
    }

    #[test]
    fn local_projection_matches_proj_to_a_millimetre() {
        let gbox = GroundBox {
            lon_min_deg: 55.645,
            lon_max_deg: 55.655,
            lat_min_deg: -21.235,
            lat_max_deg: -21.225,
            h_min_m: 0.0,
            h_max_m: 1.0,
        };
        for crs in ["EPSG:32740", "EPSG:3857"] {
            let t = CrsTransform::new("EPSG:4326", crs).unwrap();
            let lp = LocalProjection::fit(&t, crs, &gbox).unwrap();
            for (lon, lat) in [(55.6461, -21.2312), (55.6543, -21.2268)] {
                let (x, y) = t.apply(lon, lat).unwrap();
                let (u, v) = lp.apply(lon, lat);
                assert!((x - u).hypot(y - v) < 1e-3, "{crs}: {x} {y} vs {u} {v}");
            }
        }
    }

    #[test]
    fn rectified_pleiades_pair_has_equal_rows_for_ground_points() {
        let Some(images) = pleiades_pair() else {
            return;
        };
        let poly = roi_polygon(&images[0], (150, 150, 700, 700), 2320.0).unwrap();
        let gbox = lonlat_box(&poly, (2250.0, 2400.0));
        let t = rectifying_transforms(
            &images[0].rpc,
            &images[1].rpc,
            &gbox,
            &RectifyConfig::default(),
        )
        .unwrap();
        let mut worst: f64 = 0.0;
        for k in 0..300 {
            let f = |s: f64| (s * 0.618_033_988_7 * (k as f64 + 1.0)).fract();
            let lon = gbox.lon_min_deg + f(1.0) * (gbox.lon_max_deg - gbox.lon_min_deg);
            let lat = gbox.lat_min_deg + f(1.3) * (gbox.lat_max_deg - gbox.lat_min_deg);
            let h = gbox.h_min_m + f(1.7) * (gbox.h_max_m - gbox.h_min_m);
            let (q1, q2) = crate::rectify::predicted_disparity(
                &images[0].rpc,
                &images[1].rpc,
                &t,
                lon,
                lat,
                h,
            );
            worst = worst.max((q1.1 - q2.1).abs());
        }
        eprintln!(
            "Pléiades pair: worst row difference {worst:.4} px, disparity {:?}",
            t.disparity
        );
        assert!(worst < 0.05, "row difference {worst} px");
    }

    #[test]
    fn coarse_pass_finds_the_pleiades_heights() {
        let Some(images) = pleiades_pair() else {
            return;
        };
        let p = plan(
            &images,
            Area::Roi {
                x: 150,
                y: 150,
                w: 700,
                h: 700,
            },
            &DsmOptions::default(),
        )
        .unwrap();
        eprintln!("{}", p.height_source);
        // s2p's DSM of this ROI spans ≈ 2270–2377 m (README of the data).
        assert!(
            p.height_range_m.0 < 2275.0 && p.height_range_m.1 > 2370.0,
            "{:?}",
            p.height_range_m
        );
        assert!(
            p.height_range_m.1 - p.height_range_m.0 < 400.0,
            "{:?}",
            p.height_range_m
        );
        assert_eq!(p.grid.crs, "EPSG:32740");
        assert_eq!(p.chosen_pairs(), vec![(0, 1)]);
    }

    #[test]
    fn coarse_pass_in_windows_pools_the_same_heights() {
        let Some(images) = pleiades_pair() else {
            return;
        };
        let poly = roi_polygon(&images[0], (150, 150, 700, 700), 2320.0).unwrap();
        let gbox = lonlat_box(&poly, common_validity(&images));
        let cfg = RectifyConfig::default();
        let one = estimate_heights_over(&images[0], &images[1], &gbox, &cfg, 1000.0).unwrap();
        // ≈ 350 m box in 150 m windows: 3×3 windows of 150 m.
        let many = estimate_heights_over(&images[0], &images[1], &gbox, &cfg, 150.0).unwrap();
        eprintln!("one window {one:?}, 3×3 windows {many:?}");
        // The range ends are what the disparity range is built from; the median moves with
        // how matches distribute over the windows.
        assert!((one.0 - many.0).abs() < 10.0, "{one:?} vs {many:?}");
        assert!((one.2 - many.2).abs() < 10.0, "{one:?} vs {many:?}");
        assert!(many.0 < many.1 && many.1 < many.2, "{many:?}");
    }

    #[test]
    fn robust_extremes_keep_a_tower_top_and_drop_isolated_mismatches() {
        // 600 ground heights 95–105 m, 6 matches on a tower top at 265 m, isolated
        // mismatches at 20 m and 400 m.
        let mut heights: Vec<f64> = (0..600).map(|i| 95.0 + (i % 101) as f64 * 0.1).collect();
        heights.extend([264.6, 264.9, 265.0, 265.2, 265.4, 265.5]);
        heights.extend([20.0, 400.0]);
        heights.sort_by(f64::total_cmp);
        let (low, high) = robust_height_extremes(&heights);
        assert_eq!((low, high), (95.0, 265.5));
        // What the 98th percentile would have kept: the ground only.
        let p98 = heights[((heights.len() - 1) as f64 * 0.98).round() as usize];
        assert!(p98 < 110.0, "{p98}");
        let ((lo_m, hi_m), margin) = height_range_with_margin(low, high);
        assert!(lo_m < 95.0 && hi_m > 265.5 + 20.0 && margin >= 20.0);
        // Nothing supported (too few matches): the percentiles.
        let sparse = [10.0, 50.0, 90.0];
        assert_eq!(robust_height_extremes(&sparse), (10.0, 90.0));
    }

    #[test]
    fn pleiades_tiles_get_their_own_height_ranges_containing_s2p() {
        let Some(images) = pleiades_pair() else {
            return;
        };
        let Some(dir) = pleiades_dir() else {
            return;
        };
        let s2p = crate::gt::read_lidar(&dir.join("pair/s2p_dsm.tif")).unwrap();
        let options = DsmOptions {
            tile_cells: 256,
            ..DsmOptions::default()
        };
        let area = Area::Roi {
            x: 150,
            y: 150,
            w: 700,
            h: 700,
        };
        let p = plan(&images, area, &options).unwrap();
        assert!(p.tiles.len() >= 4, "{} tiles", p.tiles.len());
        let mut widths = Vec::new();
        for tile in &p.tiles {
            let outline = grid_outline_lonlat(&tile.work_grid).unwrap();
            let ((lo, hi), source) = tile_height_range(&images, &p, &outline, &options);
            let inside = |lon: f64, lat: f64| {
                let (lons, lats): (Vec<f64>, Vec<f64>) = outline.iter().copied().unzip();
                let min = |v: &[f64]| v.iter().copied().fold(f64::MAX, f64::min);
                let max = |v: &[f64]| v.iter().copied().fold(f64::MIN, f64::max);
                lon >= min(&lons) && lon <= max(&lons) && lat >= min(&lats) && lat <= max(&lats)
            };
            let mut truth: Vec<f64> = (0..s2p.h_m.len())
                .filter(|&k| inside(s2p.lon_deg[k], s2p.lat_deg[k]))
                .map(|k| s2p.h_m[k])
                .collect();
            truth.sort_by(f64::total_cmp);
            eprintln!(
                "tile {}: {lo:.1}–{hi:.1} m ({source}); s2p {:.1}–{:.1} m over {} cells",
                tile.index,
                truth.first().unwrap_or(&f64::NAN),
                truth.last().unwrap_or(&f64::NAN),
                truth.len()
            );
            assert!(source.starts_with("tile coarse pass"), "{source}");
            if truth.len() > 1000 {
                let covered = truth.iter().filter(|&&h| h >= lo && h <= hi).count();
                let fraction = covered as f64 / truth.len() as f64;
                eprintln!(
                    "tile {}: {:.2} % of s2p's heights inside",
                    tile.index,
                    100.0 * fraction
                );
                assert!(
                    fraction >= 0.99,
                    "tile {}: {lo}–{hi} holds {fraction}",
                    tile.index
                );
            }
            widths.push(hi - lo);
        }
        let plan_width = p.height_range_m.1 - p.height_range_m.0;
        let narrower = widths.iter().filter(|&&w| w < plan_width).count();
        eprintln!(
            "plan range {:?}; tile widths {widths:.0?}",
            p.height_range_m
        );
        assert!(
            narrower >= 1,
            "no tile range narrower than the plan's {plan_width} m"
        );
    }

    #[test]
    fn bad_inputs_are_named() {
        let e = open_images(&[PathBuf::from("/nonexistent/a.tif")]).unwrap_err();
        assert!(matches!(e, DsmError::TooFewImages(1)));
        let e = open_images(&[
            PathBuf::from("/nonexistent/a.tif"),
            PathBuf::from("/nonexistent/b.tif"),
        ])
        .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/a.tif"), "{e}");
        let Some(images) = pleiades_pair() else {
            return;
        };
        let e = plan(
            &images,
            Area::Roi {
                x: 900,
                y: 0,
                w: 700,
                h: 10,
            },
            &DsmOptions::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("not inside"), "{e}");
        let far = Area::Bbox {
            lon0: 10.0,
            lat0: 10.0,
            lon1: 10.01,
            lat1: 10.01,
        };
        let opts = DsmOptions {
            height_range_m: Some((2250.0, 2400.0)),
            ..Default::default()
        };
        let e = plan(&images, far, &opts).unwrap_err();
        assert!(
            e.to_string().contains("outside") || e.to_string().contains("no usable"),
            "{e}"
        );
        let opts = DsmOptions {
            resolution_m: 0.0,
            height_range_m: Some((2250.0, 2400.0)),
            ..Default::default()
        };
        let e = plan(
            &images,
            Area::Roi {
                x: 150,
                y: 150,
                w: 700,
                h: 700,
            },
            &opts,
        )
        .unwrap_err();
        assert!(e.to_string().contains("absurd"), "{e}");
    }
}
