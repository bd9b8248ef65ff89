//! A layer computed lazily from overlapping images with RPCs: every tile runs the stereo
//! pipeline (pairs → rectify → match → triangulate → rasterise → fuse) straight into the
//! tile's own EPSG:3857 pixel grid, on the image pyramid level matching the tile's
//! resolution, so a tile costs about the same at any served zoom.

use std::path::{Path, PathBuf};

use engine::dsm::{self, Area, DsmOptions, InputImage};
use engine::image::Image;
use engine::matching::Matcher;
use engine::rasterize::GridSpec;
use engine::tiles::grid::{lonlat_to_mercator, zoom_for_gsd};
use engine::tiles::{LonLatBounds, TileId, TileSize};
use gdal::Metadata;
use serde::{Deserialize, Serialize};

use crate::compute::Device;
use crate::matcher_factory::{DeviceMatcher, MatcherSpec};
use crate::raster_source::fnv1a64;
use crate::sgm_settings::SgmSettings;
use crate::source::{SourceError, SourceMetadata, TileData, TileSource};

/// Processing settings of an images layer (the `[layer.pipeline]` table of the config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSettings {
    /// Dense matcher: `sgm` or `net` (the paper's network; needs `weights`).
    pub matcher: String,
    /// The net matcher's safetensors weights, with the network config `net.json` beside
    /// them (as `dsmtiles train` writes them); relative to the config file.
    pub weights: Option<PathBuf>,
    /// Devices of the net matcher: `cpu` (default), `cuda` (every GPU) or `cuda:0,1`. On
    /// CUDA the compute pool runs one worker per GPU, each with its own model replica.
    pub device: Option<String>,
    /// Stereo pairs fused per tile (the best by viewing geometry among those seeing it).
    pub pairs_per_tile: usize,
    /// Tile pixels matched and rasterised around each tile, so neighbours agree at the seam.
    pub overlap_px: usize,
    /// Served resolution (m): the ground sample distance of the images when absent. The
    /// layer's maxzoom is where 256 px tiles reach it.
    pub resolution_m: Option<f64>,
    /// Scene heights `[min, max]` (m above the ellipsoid); a coarse pass finds them when absent.
    pub height_range_m: Option<[f64; 2]>,
    /// Image pyramid levels below full resolution (each halves the image); zooms needing
    /// coarser imagery than the last level are refused.
    pub pyramid_levels: u8,
    /// Lowest zoom computed from the images; default: the native zoom minus `pyramid_levels`.
    pub min_compute_zoom: Option<u8>,
    /// Zooms below `min_compute_zoom` built by down-sampling their four children,
    /// recursively (3: a tile costs at most 4³ = 64 computed tiles); lower zooms are refused.
    pub zooms_from_children: u8,
    /// Rasterisation radius and Gaussian σ, in pixels of the image pyramid level a tile is
    /// computed from (so the same ground footprint at every zoom and tile size).
    pub radius_px: f64,
    pub sigma_px: f64,
    /// SGM parameters (the `[layer.pipeline.sgm]` table; keys as `dsmtiles dsm --sgm`).
    pub sgm: SgmSettings,
}

impl Default for PipelineSettings {
    fn default() -> Self {
        Self {
            matcher: "sgm".into(),
            weights: None,
            device: None,
            pairs_per_tile: 3,
            overlap_px: 16,
            resolution_m: None,
            height_range_m: None,
            pyramid_levels: 3,
            min_compute_zoom: None,
            zooms_from_children: 3,
            radius_px: 2.0,
            sigma_px: 1.0,
            sgm: SgmSettings::default(),
        }
    }
}

pub struct PipelineSource {
    /// `levels[k]`: the images at 1/2^k resolution.
    levels: Vec<Vec<InputImage>>,
    /// Image values orthophoto tiles show black and white.
    display_range: (f32, f32),
    height_range_m: (f64, f64),
    image_gsd_m: f64,
    native_zoom: u8,
    min_compute_zoom: u8,
    zooms_from_children: u8,
    overlap_px: usize,
    options: DsmOptions,
    /// One matcher per CUDA ordinal the layer runs on, or one (`None`) on CPU.
    matchers: Vec<DeviceMatcher>,
    cuda_ordinals: Vec<usize>,
    metadata: SourceMetadata,
}

fn input(message: String) -> SourceError {
    SourceError::Input(message)
}

impl PipelineSource {
    /// Opens the images (a directory, a glob like `scene/view_*.tif`, or a list of files),
    /// reads their RPCs and finds the scene's height range and coverage.
    /// A STAC ItemCollection, Item or Catalog (`.json`) names the images through its items'
    /// assets, and its `datetime`, `view:*` and `platform` override what the files say.
    pub fn open(location: &Path, settings: &PipelineSettings) -> Result<Self, SourceError> {
        let label = location.display().to_string();
        if is_stac(location) {
            let items = crate::stac::read_items(location).map_err(input)?;
            let (paths, acquisitions): (Vec<_>, Vec<_>) =
                items.into_iter().map(|i| (i.image, i.acquisition)).unzip();
            return Self::from_paths(&paths, &acquisitions, settings, &label);
        }
        let paths = image_paths(location)?;
        Self::from_paths(&paths, &[], settings, &label)
    }

    /// `acquisitions[k]` (when given) overrides the acquisition metadata of `paths[k]`
    /// field by field.
    pub fn from_paths(
        paths: &[PathBuf],
        acquisitions: &[engine::camera::Acquisition],
        settings: &PipelineSettings,
        label: &str,
    ) -> Result<Self, SourceError> {
        let spec = MatcherSpec::new(
            &settings.matcher,
            settings.weights.as_deref(),
            settings.device.as_deref(),
            &settings.sgm,
        )
        .map_err(|e| input(format!("{e:#}")))?;
        let matchers = spec
            .build_per_device()
            .map_err(|e| input(format!("{e:#}")))?;
        let matcher_identity = spec.identity().map_err(|e| input(format!("{e:#}")))?;
        if settings.pairs_per_tile == 0 {
            return Err(input("pairs_per_tile must be at least 1".into()));
        }
        let mut images = dsm::open_images(paths).map_err(|e| input(e.to_string()))?;
        for (image, given) in images.iter_mut().zip(acquisitions) {
            crate::stac::override_acquisition(&mut image.acquisition, given);
        }
        let mut options = DsmOptions::default();
        options.pair_selection.max_pairs = settings.pairs_per_tile;
        // A tile at the edge of the coverage is partly seen: any pair seeing some of it helps.
        options.pair_selection.min_overlap = 0.02;
        options.rasterize.radius_px = settings.radius_px;
        options.rasterize.sigma_px = Some(settings.sigma_px);
        let (height_range_m, height_source) = match settings.height_range_m {
            Some([lo, hi]) if lo.is_finite() && hi.is_finite() && lo < hi => {
                ((lo, hi), "given".to_string())
            }
            Some([lo, hi]) => {
                return Err(input(format!(
                    "height_range_m [{lo}, {hi}] is invalid: need finite min < max"
                )))
            }
            None => coarse_height_range(&images, &options)?,
        };
        options.height_range_m = Some(height_range_m);
        let image_gsd_m = images
            .iter()
            .map(|im| ground_sample_distance_m(im, 0.5 * (height_range_m.0 + height_range_m.1)))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        let served_gsd_m = settings.resolution_m.unwrap_or(image_gsd_m);
        if !(served_gsd_m.is_finite() && served_gsd_m > 0.0) {
            return Err(input(format!(
                "resolution_m {served_gsd_m} is invalid: need a positive number of metres"
            )));
        }
        let bounds = stereo_coverage(&images, height_range_m)?;
        let lat = 0.5 * (bounds.south_deg + bounds.north_deg);
        let native_zoom = zoom_for_gsd(served_gsd_m, lat, 256).map_err(|e| input(e.to_string()))?;
        let levels: Vec<Vec<InputImage>> = (0..=settings.pyramid_levels.min(8))
            .map(|k| {
                images
                    .iter()
                    .map(|im| im.pyramid_level(1 << k))
                    .collect::<Vec<_>>()
            })
            .take_while(|level| level.iter().all(|im| im.width >= 64 && im.height >= 64))
            .collect();
        let coarsest = native_zoom.saturating_sub(levels.len().saturating_sub(1) as u8);
        let min_compute_zoom = settings
            .min_compute_zoom
            .unwrap_or(coarsest)
            .min(native_zoom);
        let version = version_string(paths, settings, &matcher_identity, height_range_m)?;
        let names: Vec<String> = images.iter().map(|im| im.name.clone()).collect();
        let metadata = SourceMetadata {
            bounds,
            native_gsd_m: served_gsd_m,
            height_range_m: Some((height_range_m.0 as f32, height_range_m.1 as f32)),
            version,
            description: format!(
                "stereo from {} images in {label} ({}), {}{} up to {} pairs per tile, {:.2} m, heights {:.0}–{:.0} m ({height_source})",
                images.len(),
                names.join(", "),
                settings.matcher,
                match settings.sgm.summary() {
                    set if set.is_empty() => String::new(),
                    set => format!(" ({set})"),
                },
                settings.pairs_per_tile,
                served_gsd_m,
                height_range_m.0,
                height_range_m.1,
            ),
        };
        let display_range = engine::ortho::display_range(&images)
            .map_err(|e| input(format!("reading the images' values: {e}")))?;
        Ok(Self {
            levels,
            display_range,
            height_range_m,
            image_gsd_m,
            native_zoom,
            min_compute_zoom,
            zooms_from_children: settings.zooms_from_children,
            overlap_px: settings.overlap_px,
            options,
            matchers,
            cuda_ordinals: spec.cuda_ordinals(),
            metadata,
        })
    }

    /// The zoom whose 256 px tiles reach the served resolution.
    pub fn native_zoom(&self) -> u8 {
        self.native_zoom
    }

    /// The cells of `grid` inside the layer's coverage: first column, first row and the
    /// sub-grid; `None` when they do not meet.
    fn covered_window(&self, grid: &GridSpec) -> Option<(usize, usize, GridSpec)> {
        let b = self.metadata.bounds;
        let (x0, y0) = lonlat_to_mercator(b.west_deg, b.south_deg).ok()?;
        let (x1, y1) = lonlat_to_mercator(b.east_deg, b.north_deg).ok()?;
        let (cx0, ry1) = grid.to_cell(x0, y0);
        let (cx1, ry0) = grid.to_cell(x1, y1);
        let c0 = cx0.floor().max(0.0) as usize;
        let r0 = ry0.floor().max(0.0) as usize;
        let c1 = (cx1.ceil().max(0.0) as usize).min(grid.width);
        let r1 = (ry1.ceil().max(0.0) as usize).min(grid.height);
        if c0 >= c1 || r0 >= r1 {
            return None;
        }
        let sub = grid.window(c0 as i64, r0 as i64, c1 - c0, r1 - r0);
        Some((c0, r0, sub))
    }

    /// The matcher of a compute worker: its GPU's replica, else the first matcher.
    fn matcher_for(&self, device: &Device) -> &dyn Matcher {
        let ordinal = match device {
            Device::Cuda { ordinal } => Some(*ordinal),
            Device::Cpu { .. } => None,
        };
        self.matchers
            .iter()
            .find(|(o, _)| ordinal.is_some() && *o == ordinal)
            .unwrap_or(&self.matchers[0])
            .1
            .as_ref()
    }

    /// The pyramid level (0 = full resolution) a tile grid of this ground pixel size uses.
    fn level_for(&self, ground_pixel_m: f64) -> usize {
        let ratio = ground_pixel_m / self.image_gsd_m;
        let k = if ratio > 1.0 {
            ratio.log2().floor() as usize
        } else {
            0
        };
        k.min(self.levels.len() - 1)
    }
}

impl TileSource for PipelineSource {
    fn images(&self) -> &[InputImage] {
        self.levels.first().map(Vec::as_slice).unwrap_or(&[])
    }

    fn image_display_range(&self) -> Option<(f32, f32)> {
        Some(self.display_range)
    }

    fn metadata(&self) -> &SourceMetadata {
        &self.metadata
    }

    fn min_compute_zoom(&self) -> u8 {
        self.min_compute_zoom
    }

    fn zooms_from_children(&self) -> u8 {
        self.zooms_from_children
    }

    fn cuda_ordinals(&self) -> Vec<usize> {
        self.cuda_ordinals.clone()
    }

    fn compute_tile(&self, tile: TileId, size: TileSize) -> Result<Option<TileData>, SourceError> {
        self.compute_tile_on(tile, size, &Device::Cpu { worker: 0 })
    }

    fn compute_tile_on(
        &self,
        tile: TileId,
        size: TileSize,
        device: &Device,
    ) -> Result<Option<TileData>, SourceError> {
        if tile.z < self.min_compute_zoom {
            return Err(input(format!(
                "zoom {} is below this layer's lowest computed zoom {}",
                tile.z, self.min_compute_zoom
            )));
        }
        if !tile.lonlat_bounds().intersects(&self.metadata.bounds) {
            return Ok(None);
        }
        let pixels = tile.pixel_grid(size);
        let grid = pixels.grid_spec();
        let b = tile.lonlat_bounds();
        let cos_lat = (0.5 * (b.south_deg + b.north_deg)).to_radians().cos();
        let ground_pixel_m = pixels.pixel_size_m * cos_lat;
        let level = self.level_for(ground_pixel_m);
        // Tile cells finer than the level's pixels would leave holes between the points.
        let cells_per_image_px = (self.image_gsd_m * (1 << level) as f64 / ground_pixel_m).max(1.0);
        let mut options = self.options.clone();
        options.rasterize.radius_px *= cells_per_image_px;
        options.rasterize.sigma_px = options.rasterize.sigma_px.map(|s| s * cells_per_image_px);
        // Only the part of the tile inside the coverage is computed: the rest is no data, and
        // the RPCs are not valid far outside the images.
        let Some((c0, r0, sub)) = self.covered_window(&grid) else {
            return Ok(None);
        };
        let started = std::time::Instant::now();
        let result = dsm::compute_grid(
            &self.levels[level],
            &sub,
            self.overlap_px,
            self.height_range_m,
            self.matcher_for(device),
            &options,
        )
        .map_err(|e| SourceError::Compute {
            tile,
            message: e.to_string(),
        })?;
        let Some(result) = result else {
            return Ok(None);
        };
        tracing::debug!(
            %tile,
            level,
            pairs = result.pairs.len(),
            seconds = started.elapsed().as_secs_f64(),
            timings = ?result.timings,
            "tile computed from images"
        );
        if result.elevation_m.data.iter().all(|v| v.is_nan()) {
            return Ok(None);
        }
        let mut heights = Image::filled(grid.width, grid.height, f32::NAN);
        let mut confidence = Image::filled(grid.width, grid.height, f32::NAN);
        for r in 0..sub.height {
            for c in 0..sub.width {
                let h = *result.elevation_m.get(c, r);
                if h.is_finite() {
                    let i = (r0 + r) * grid.width + c0 + c;
                    heights.data[i] = h;
                    confidence.data[i] = *result.confidence.get(c, r);
                }
            }
        }
        Ok(Some(TileData {
            heights,
            confidence,
            stage_timings: result.timings,
        }))
    }
}

/// Whether a raster carries an RPC camera (an image to match) rather than being a DSM.
pub fn has_rpc(path: &Path) -> bool {
    gdal::Dataset::open(path)
        .ok()
        .and_then(|ds| ds.metadata_domain("RPC"))
        .is_some_and(|items| !items.is_empty())
}

/// The images named on a command line, each argument an image file, a directory of images
/// with RPCs, a file-name glob, or a STAC document (whose acquisition metadata overrides
/// the files'), in the order given (a directory's or glob's files sorted by name).
pub fn open_image_arguments(arguments: &[PathBuf]) -> anyhow::Result<Vec<dsm::InputImage>> {
    open_image_arguments_with(arguments, dsm::open_images)
}

/// [`open_image_arguments`] that accepts a single image.
pub fn open_any_image_arguments(arguments: &[PathBuf]) -> anyhow::Result<Vec<dsm::InputImage>> {
    open_image_arguments_with(arguments, |paths| {
        paths.iter().map(|path| dsm::open_image(path)).collect()
    })
}

fn open_image_arguments_with(
    arguments: &[PathBuf],
    open: impl Fn(&[PathBuf]) -> Result<Vec<dsm::InputImage>, dsm::DsmError>,
) -> anyhow::Result<Vec<dsm::InputImage>> {
    let mut paths = Vec::new();
    let mut acquisitions = Vec::new();
    for argument in arguments {
        if is_stac(argument) {
            for item in crate::stac::read_items(argument).map_err(anyhow::Error::msg)? {
                paths.push(item.image);
                acquisitions.push(Some(item.acquisition));
            }
        } else if argument.is_dir() || is_glob(argument) {
            let found = images_in(argument)?;
            if found.is_empty() {
                anyhow::bail!("'{}' holds no images with RPCs", argument.display());
            }
            for path in found {
                paths.push(path);
                acquisitions.push(None);
            }
        } else {
            paths.push(argument.clone());
            acquisitions.push(None);
        }
    }
    let mut images = open(&paths)?;
    for (image, given) in images.iter_mut().zip(&acquisitions) {
        if let Some(given) = given {
            crate::stac::override_acquisition(&mut image.acquisition, given);
        }
    }
    Ok(images)
}

/// Whether a layer path names a set of images: a directory, a glob, a STAC JSON, or an
/// image with RPCs.
pub fn is_image_set(path: &Path) -> bool {
    path.is_dir() || is_glob(path) || is_stac(path) || (path.is_file() && has_rpc(path))
}

fn is_stac(path: &Path) -> bool {
    path.is_file()
        && path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

fn is_glob(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|n| n.to_string_lossy().contains(['*', '?']))
}

/// The image files of a layer: a directory's rasters with RPCs, or a file-name glob's
/// matches (`*` and `?` in the last component), sorted by name; at least two.
pub fn image_paths(location: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let paths = images_in(location)?;
    if paths.len() < 2 {
        return Err(input(format!(
            "{} holds {} image(s) with RPCs; stereo needs at least two",
            location.display(),
            paths.len()
        )));
    }
    Ok(paths)
}

/// A directory's rasters with RPCs, or a glob's matches, sorted by name (maybe none).
fn images_in(location: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let (dir, pattern) = if location.is_dir() {
        (location.to_path_buf(), None)
    } else if is_glob(location) {
        let dir = location
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let pattern = location
            .file_name()
            .map(|n| n.to_string_lossy().into_owned());
        (dir, pattern)
    } else if location.is_file() {
        return Ok(vec![location.to_path_buf()]);
    } else {
        return Err(input(format!("{} does not exist", location.display())));
    };
    let entries =
        std::fs::read_dir(&dir).map_err(|e| input(format!("listing {}: {e}", dir.display())))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .filter(|p| {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            match &pattern {
                Some(pattern) => glob_match(pattern, &name),
                None => {
                    let lower = name.to_ascii_lowercase();
                    (lower.ends_with(".tif") || lower.ends_with(".tiff")) && has_rpc(p)
                }
            }
        })
        .collect();
    paths.sort();
    Ok(paths)
}

/// `*` (any run) and `?` (one character) matching of a whole file name.
fn glob_match(pattern: &str, name: &str) -> bool {
    let (p, n): (Vec<char>, Vec<char>) = (pattern.chars().collect(), name.chars().collect());
    let (mut pi, mut ni, mut star, mut mark) = (0, 0, None, 0);
    while ni < n.len() {
        if pi < p.len() && (p[pi] == '?' || p[pi] == n[ni]) {
            pi += 1;
            ni += 1;
        } else if pi < p.len() && p[pi] == '*' {
            star = Some(pi);
            mark = ni;
            pi += 1;
        } else if let Some(s) = star {
            pi = s + 1;
            mark += 1;
            ni = mark;
        } else {
            return false;
        }
    }
    p[pi..].iter().all(|&c| c == '*')
}

/// The scene's heights from the pipeline's coarse pass over the central part of the first
/// image (sparse matches over the RPC validity heights, with a margin).
fn coarse_height_range(
    images: &[InputImage],
    options: &DsmOptions,
) -> Result<((f64, f64), String), SourceError> {
    let first = &images[0];
    let area = Area::Roi {
        x: first.width / 8,
        y: first.height / 8,
        w: (first.width * 3 / 4).max(1),
        h: (first.height * 3 / 4).max(1),
    };
    let plan = dsm::plan(images, area, options).map_err(|e| {
        input(format!(
            "estimating the scene's heights: {e} (set height_range_m in the layer's pipeline settings)"
        ))
    })?;
    Ok((plan.height_range_m, "coarse pass".into()))
}

/// Metres on the ground between neighbouring pixels at the image centre (mean of both axes).
fn ground_sample_distance_m(image: &InputImage, h_m: f64) -> Result<f64, SourceError> {
    let (c, r) = (0.5 * image.width as f64, 0.5 * image.height as f64);
    let at = |c: f64, r: f64| {
        image
            .rpc
            .localize(c, r, h_m)
            .map_err(|e| input(format!("{}: {e}", image.path.display())))
    };
    let p0 = at(c, r)?;
    let (px, py) = (at(c + 10.0, r)?, at(c, r + 10.0)?);
    let (mx, my) = engine::ground_camera::metres_per_degree(p0.1);
    let dist = |p: (f64, f64)| ((p.0 - p0.0) * mx).hypot((p.1 - p0.1) * my) / 10.0;
    Ok(0.5 * (dist(px) + dist(py)))
}

/// Where at least two images see the ground at every height of the range: the union over
/// pairs of the intersection of their footprint boxes.
fn stereo_coverage(
    images: &[InputImage],
    heights_m: (f64, f64),
) -> Result<LonLatBounds, SourceError> {
    let footprints: Vec<[f64; 4]> = images
        .iter()
        .map(|im| footprint(im, heights_m))
        .collect::<Result<_, _>>()?;
    let mut union: Option<[f64; 4]> = None;
    for i in 0..footprints.len() {
        for j in i + 1..footprints.len() {
            let (a, b) = (footprints[i], footprints[j]);
            let both = [
                a[0].max(b[0]),
                a[1].max(b[1]),
                a[2].min(b[2]),
                a[3].min(b[3]),
            ];
            if both[0] < both[2] && both[1] < both[3] {
                union = Some(match union {
                    None => both,
                    Some(u) => [
                        u[0].min(both[0]),
                        u[1].min(both[1]),
                        u[2].max(both[2]),
                        u[3].max(both[3]),
                    ],
                });
            }
        }
    }
    let u = union.ok_or_else(|| input("no two images overlap on the ground".into()))?;
    LonLatBounds::new(u[0], u[1], u[2], u[3]).map_err(|e| input(e.to_string()))
}

/// West, south, east, north of what an image sees at both ends of the height range.
fn footprint(image: &InputImage, heights_m: (f64, f64)) -> Result<[f64; 4], SourceError> {
    let (w, h) = (image.width as f64, image.height as f64);
    let mut boxes = Vec::new();
    for h_m in [heights_m.0, heights_m.1] {
        let mut b = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        for k in 0..=8 {
            let t = k as f64 / 8.0;
            for (c, r) in [(t * w, 0.0), (t * w, h), (0.0, t * h), (w, t * h)] {
                let (lon, lat) = image
                    .rpc
                    .localize(c, r, h_m)
                    .map_err(|e| input(format!("{}: {e}", image.path.display())))?;
                b = [b[0].min(lon), b[1].min(lat), b[2].max(lon), b[3].max(lat)];
            }
        }
        boxes.push(b);
    }
    let (a, b) = (boxes[0], boxes[1]);
    Ok([
        a[0].max(b[0]),
        a[1].max(b[1]),
        a[2].min(b[2]),
        a[3].min(b[3]),
    ])
}

/// Changes with any image file (path, size, modification time) or setting.
fn version_string(
    paths: &[PathBuf],
    settings: &PipelineSettings,
    matcher_identity: &str,
    height_range_m: (f64, f64),
) -> Result<String, SourceError> {
    let mut key = String::new();
    for path in paths {
        let meta =
            std::fs::metadata(path).map_err(|e| input(format!("{}: {e}", path.display())))?;
        let modified = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let canonical = path.canonicalize().unwrap_or_else(|_| path.clone());
        key.push_str(&format!(
            "{}|{}|{modified}\n",
            canonical.display(),
            meta.len()
        ));
    }
    key.push_str(&format!(
        "{settings:?}|{matcher_identity}|{height_range_m:?}|engine {}",
        env!("CARGO_PKG_VERSION")
    ));
    Ok(format!("images-{:016x}", fnv1a64(key.as_bytes())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs_match_whole_file_names() {
        assert!(glob_match("view_*.tif", "view_00.tif"));
        assert!(glob_match("view_??.tif", "view_01.tif"));
        assert!(!glob_match("view_*.tif", "truth_dsm.tif"));
        assert!(!glob_match("view_?.tif", "view_00.tif"));
        assert!(glob_match("*", "anything"));
        assert!(!glob_match("*.tif", "a.tif.aux.xml"));
    }

    #[test]
    fn missing_or_lonely_images_are_named() {
        let e = image_paths(Path::new("/nonexistent/dir")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dir"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let e = image_paths(&dir.path().join("view_*.tif")).unwrap_err();
        assert!(e.to_string().contains("at least two"), "{e}");
    }
}
