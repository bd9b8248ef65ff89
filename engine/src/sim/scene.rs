//! The scene: its configuration (what `dsmtiles sim` takes), the planned acquisitions
//! (dates, sun, satellite angles, one sensor model per view), the city, the truth rasters,
//! and `scene.json`, the complete description of all of it.

use std::sync::OnceLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::city::{
    class_code, City, CityConfig, Extent, GridSpec, HeightField, Marker, SceneState,
};
use super::render::{
    leaf_on, render_radiance, sun_position_deg, to_digital_numbers, Illumination, RenderConfig,
};
use super::sensor::{Pointing, SensorModel};
use super::SimError;
use crate::gis::CrsTransform;
use crate::image::Image;

/// Default scene centre: Saint-Denis, La Réunion (UTM 40S, EPSG:32740), the area of the
/// Pléiades pair in the shared data, so real and synthetic scenes share a CRS.
pub const DEFAULT_LON_DEG: f64 = 55.45;
pub const DEFAULT_LAT_DEG: f64 = -20.9;

/// Everything that determines a scene; the same config always gives the same bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    pub seed: u64,
    pub views: usize,
    /// Width and height of every view in pixels.
    pub size_px: usize,
    /// Ground sample distance of the truth rasters and (near nadir) of the views.
    pub gsd_m: f64,
    pub centre_lon_deg: f64,
    pub centre_lat_deg: f64,
    pub max_off_nadir_deg: f64,
    pub altitude_m: f64,
    pub year: i32,
    /// How the views were acquired: revisits on different dates, or one pass.
    pub acquisition: AcquisitionMode,
    pub city: CityConfig,
    pub render: RenderConfig,
}

/// How a scene's views were acquired.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AcquisitionMode {
    /// Revisits on different dates and times of day (sun, seasons and objects change).
    #[default]
    MultiDate,
    /// One pass of an agile satellite pointing fore, near nadir and aft along its track,
    /// seconds apart, as a Pléiades or WorldView stereo/tri-stereo product: the same sun,
    /// season and objects in every view.
    SamePass,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            views: 3,
            size_px: 1024,
            gsd_m: 0.5,
            centre_lon_deg: DEFAULT_LON_DEG,
            centre_lat_deg: DEFAULT_LAT_DEG,
            max_off_nadir_deg: 30.0,
            altitude_m: 694_000.0,
            year: 2025,
            acquisition: AcquisitionMode::MultiDate,
            city: CityConfig::default(),
            render: RenderConfig::default(),
        }
    }
}

impl SceneConfig {
    /// Rejects values no scene can be made from, naming the value.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |name: &str, value: String, why: &str| {
            Err(SimError::Config(format!("{name} = {value}: {why}")))
        };
        if !(1..=99).contains(&self.views) {
            return bad("views", self.views.to_string(), "must be 1 … 99");
        }
        if !(32..=8192).contains(&self.size_px) {
            return bad("size", self.size_px.to_string(), "must be 32 … 8192 pixels");
        }
        if !(self.gsd_m.is_finite() && (0.1..=10.0).contains(&self.gsd_m)) {
            return bad("gsd", self.gsd_m.to_string(), "must be 0.1 … 10 m");
        }
        if !(self.centre_lat_deg.is_finite() && self.centre_lat_deg.abs() <= 80.0) {
            return bad(
                "lat",
                self.centre_lat_deg.to_string(),
                "must be within ±80° (UTM)",
            );
        }
        if !(self.centre_lon_deg.is_finite() && self.centre_lon_deg.abs() <= 180.0) {
            return bad(
                "lon",
                self.centre_lon_deg.to_string(),
                "must be within ±180°",
            );
        }
        if !(0.0..=45.0).contains(&self.max_off_nadir_deg) {
            return bad(
                "max_off_nadir_deg",
                self.max_off_nadir_deg.to_string(),
                "must be 0 … 45°",
            );
        }
        if !(200_000.0..=40_000_000.0).contains(&self.altitude_m) {
            return bad(
                "altitude_m",
                self.altitude_m.to_string(),
                "must be 200 … 40000 km",
            );
        }
        if !(1..=8).contains(&self.render.supersample) {
            return bad(
                "render.supersample",
                self.render.supersample.to_string(),
                "must be 1 … 8",
            );
        }
        if !(8..=16).contains(&self.render.bits) {
            return bad(
                "render.bits",
                self.render.bits.to_string(),
                "must be 8 … 16",
            );
        }
        if !(0.0..=1000.0).contains(&self.city.max_tower_height_m) {
            return bad(
                "city.max_tower_height_m",
                self.city.max_tower_height_m.to_string(),
                "must be 0 … 1000 m",
            );
        }
        let cells = (self.size_px as f64 * 1.6).powi(2);
        if cells > 2.0e8 {
            return bad(
                "size",
                self.size_px.to_string(),
                "the truth grid would exceed 200 M cells",
            );
        }
        Ok(())
    }
}

/// The local UTM frame: the scene's local (x, y) is UTM (easting, northing) minus the centre.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeoFrame {
    pub epsg: u32,
    pub centre_e_m: f64,
    pub centre_n_m: f64,
}

impl GeoFrame {
    /// The UTM zone of (lon, lat), centre snapped to the GSD grid.
    pub fn for_centre(lon_deg: f64, lat_deg: f64, gsd_m: f64) -> Result<GeoFrame, SimError> {
        let zone = (((lon_deg + 180.0) / 6.0).floor() as u32).clamp(0, 59) + 1;
        let epsg = if lat_deg >= 0.0 {
            32600 + zone
        } else {
            32700 + zone
        };
        let (e, n) =
            CrsTransform::new("EPSG:4326", &format!("EPSG:{epsg}"))?.apply(lon_deg, lat_deg)?;
        Ok(GeoFrame {
            epsg,
            centre_e_m: (e / gsd_m).round() * gsd_m,
            centre_n_m: (n / gsd_m).round() * gsd_m,
        })
    }

    pub fn crs(&self) -> String {
        format!("EPSG:{}", self.epsg)
    }
}

/// Date, time and illumination of one acquisition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Acquisition {
    /// ISO 8601, UTC, e.g. `2025-03-14T06:47:12Z`.
    pub datetime_utc: String,
    pub day_of_year: u32,
    pub hour_utc: f64,
    pub sun_azimuth_deg: f64,
    pub sun_elevation_deg: f64,
    /// Vegetation leaf-on factor (1 = midsummer), drives canopy opacity and albedo.
    pub leaf_on: f64,
    /// Whether the changed buildings are in their "after" state.
    pub after_change: bool,
}

impl Acquisition {
    pub fn illumination(&self) -> Illumination {
        Illumination {
            sun_azimuth_deg: self.sun_azimuth_deg,
            sun_elevation_deg: self.sun_elevation_deg,
            leaf_on: self.leaf_on,
        }
    }

    /// TIFF's `YYYY:MM:DD HH:MM:SS`.
    pub fn tiff_datetime(&self) -> String {
        self.datetime_utc
            .replacen('-', ":", 2)
            .replace('T', " ")
            .trim_end_matches('Z')
            .to_string()
    }
}

/// One view: its file name, camera and acquisition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewPlan {
    pub index: usize,
    pub file: String,
    pub acquisition: Acquisition,
    pub sensor: SensorModel,
}

/// The truth rasters on the truth grid (north-up, UTM, `gsd_m`).
#[derive(Debug, Clone)]
pub struct Truth {
    pub grid: GridSpec,
    /// First-return surface: ground, buildings, tree canopy (no cars).
    pub dsm_m: Image<f32>,
    pub dtm_m: Image<f32>,
    pub class: Image<u8>,
}

impl Truth {
    /// Truth height of the cell containing local point (x, y); `None` outside the grid.
    pub fn height_at_local(&self, x_m: f64, y_m: f64) -> Option<f32> {
        let (gx, gy) = self.grid.to_grid(x_m, y_m);
        (gx >= 0.0
            && gy >= 0.0
            && (gx as usize) < self.grid.width
            && (gy as usize) < self.grid.height)
            .then(|| *self.dsm_m.get(gx as usize, gy as usize))
    }
}

/// A scene ready to render: planned views, the city and its truth grid.
#[derive(Debug)]
pub struct Scene {
    pub config: SceneConfig,
    pub frame: GeoFrame,
    pub city: City,
    pub truth_grid: GridSpec,
    pub views: Vec<ViewPlan>,
    truth: OnceLock<Truth>,
    ground: OnceLock<HeightField>,
}

fn date_from_day_of_year(year: i32, day_of_year: u32) -> (u32, u32) {
    let leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
    let lengths = [
        31,
        if leap { 29 } else { 28 },
        31,
        30,
        31,
        30,
        31,
        31,
        30,
        31,
        30,
        31,
    ];
    let mut day = day_of_year;
    for (m, &len) in lengths.iter().enumerate() {
        if day <= len {
            return (m as u32 + 1, day);
        }
        day -= len;
    }
    (12, 31)
}

impl Scene {
    /// Plans the scene for `config` (validated): views, extent, city. Cheap; rendering and
    /// the truth are computed on demand.
    pub fn new(config: SceneConfig) -> Result<Scene, SimError> {
        config.validate()?;
        let frame =
            GeoFrame::for_centre(config.centre_lon_deg, config.centre_lat_deg, config.gsd_m)?;
        let views = plan_views(&config);
        let truth_grid = truth_grid(&config, &views);
        let extent = Extent {
            x_min_m: truth_grid.x0_m,
            x_max_m: truth_grid.x0_m + truth_grid.width as f64 * truth_grid.gsd_m,
            y_min_m: truth_grid.y0_m - truth_grid.height as f64 * truth_grid.gsd_m,
            y_max_m: truth_grid.y0_m,
        };
        let city = City::generate(config.seed, &config.city, extent);
        Ok(Scene {
            config,
            frame,
            city,
            truth_grid,
            views,
            truth: OnceLock::new(),
            ground: OnceLock::new(),
        })
    }

    /// The truth: the city at the first date without transient objects.
    pub fn truth(&self) -> &Truth {
        self.truth.get_or_init(|| {
            let field = self
                .city
                .rasterize_on(self.ground().clone(), SceneState::TRUTH);
            let g = self.truth_grid;
            Truth {
                grid: g,
                dsm_m: Image {
                    width: g.width,
                    height: g.height,
                    data: field.surface_m(),
                },
                dtm_m: Image {
                    width: g.width,
                    height: g.height,
                    data: field.dtm_m,
                },
                class: Image {
                    width: g.width,
                    height: g.height,
                    data: field.class,
                },
            }
        })
    }

    /// The height field of the truth state (for exact correspondences, e.g. pair disparity
    /// truth with [`super::render::first_surface_point`]).
    pub fn truth_field(&self) -> HeightField {
        self.city
            .rasterize_on(self.ground().clone(), SceneState::TRUTH)
    }

    /// Truth surface height at UTM (easting, northing) in the scene's zone.
    pub fn truth_height_at(&self, e_m: f64, n_m: f64) -> Option<f64> {
        self.truth()
            .height_at_local(e_m - self.frame.centre_e_m, n_m - self.frame.centre_n_m)
            .map(f64::from)
    }

    /// The height field of view `k`'s acquisition (cars, changed buildings as on that date).
    pub fn view_field(&self, k: usize) -> HeightField {
        let state = SceneState {
            view: Some(k),
            after_change: self.views[k].acquisition.after_change,
        };
        self.city.rasterize_on(self.ground().clone(), state)
    }

    /// The bare ground on the truth grid, shared by the truth and every view.
    fn ground(&self) -> &HeightField {
        self.ground
            .get_or_init(|| self.city.ground(self.truth_grid))
    }

    /// Renders view `k` to DNs.
    pub fn render_view(&self, k: usize) -> Image<u16> {
        let field = self.view_field(k);
        let plan = &self.views[k];
        let radiance = render_radiance(
            &field,
            &plan.sensor,
            &plan.acquisition.illumination(),
            &self.config.render,
        );
        to_digital_numbers(
            &radiance,
            &self.config.render,
            self.config.seed ^ (k as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        )
    }

    /// Lowest and highest truth heights (the RPC fitting domain, scene.json's height range).
    pub fn height_range_m(&self) -> (f64, f64) {
        let dsm = &self.truth().dsm_m.data;
        let dtm = &self.truth().dtm_m.data;
        let lo = dtm.iter().cloned().fold(f32::INFINITY, f32::min) as f64;
        let hi = dsm.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
        (lo, hi)
    }

    /// UTM → local.
    pub fn to_local(&self, e_m: f64, n_m: f64) -> (f64, f64) {
        (e_m - self.frame.centre_e_m, n_m - self.frame.centre_n_m)
    }

    /// The GDAL geotransform of the truth rasters.
    pub fn truth_geotransform(&self) -> [f64; 6] {
        let g = self.truth_grid;
        [
            self.frame.centre_e_m + g.x0_m,
            g.gsd_m,
            0.0,
            self.frame.centre_n_m + g.y0_m,
            0.0,
            -g.gsd_m,
        ]
    }

    /// scene.json: everything about the scene.
    pub fn description(&self, rpc_fit: &[RpcFitSummary]) -> SceneDescription {
        let (h_min_m, h_max_m) = self.height_range_m();
        SceneDescription {
            generator: format!("dsmtiles sim {}", env!("CARGO_PKG_VERSION")),
            config: self.config.clone(),
            crs: self.frame.crs(),
            frame: self.frame.clone(),
            truth_grid: self.truth_grid,
            truth_geotransform: self.truth_geotransform(),
            height_range_m: [h_min_m, h_max_m],
            truth_state: "first-return surface (ground, buildings with roof details, tree canopy top) at the first view's date, without cars; the views see partly through canopy".into(),
            class_codes: class_code::TABLE
                .iter()
                .map(|&(c, n)| (c, n.to_string()))
                .collect(),
            pixel_convention: "GDAL: the centre of the top-left pixel is (0.5, 0.5)".into(),
            views: self.views.clone(),
            rpc_fit: rpc_fit.to_vec(),
            markers: self.city.markers.clone(),
        }
    }
}

/// How well a view's RPC reproduces its sensor model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RpcFitSummary {
    pub view: usize,
    pub max_residual_px: f64,
    pub rms_residual_px: f64,
    pub held_out_max_residual_px: f64,
}

/// The content of scene.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneDescription {
    pub generator: String,
    pub config: SceneConfig,
    pub crs: String,
    pub frame: GeoFrame,
    pub truth_grid: GridSpec,
    pub truth_geotransform: [f64; 6],
    pub height_range_m: [f64; 2],
    pub truth_state: String,
    pub class_codes: Vec<(u8, String)>,
    pub pixel_convention: String,
    pub views: Vec<ViewPlan>,
    pub rpc_fit: Vec<RpcFitSummary>,
    /// Painted targets of known position (local frame) for checking geometry.
    pub markers: Vec<Marker>,
}

fn plan_views(config: &SceneConfig) -> Vec<ViewPlan> {
    match config.acquisition {
        AcquisitionMode::MultiDate => plan_multi_date_views(config),
        AcquisitionMode::SamePass => plan_same_pass_views(config),
    }
}

fn plan_multi_date_views(config: &SceneConfig) -> Vec<ViewPlan> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(config.seed ^ 0x005e_ed0f_u64.wrapping_mul(0x1000_0001));
    let k = config.views;
    // Distinct revisit dates spread over the year, in order.
    let mut days: Vec<u32> = Vec::new();
    while days.len() < k {
        let d = rng.gen_range(1..=365u32);
        if days.iter().all(|&o| o.abs_diff(d) >= 12) || days.len() >= 30 {
            days.push(d);
        }
    }
    days.sort_unstable();
    let change_at = k.div_ceil(2).max(1);
    let az0: f64 = rng.gen_range(0.0..360.0);
    (0..k)
        .map(|index| {
            let day = days[index];
            // Sun-synchronous descending pass around 10:30 local solar time.
            let local_hour = rng.gen_range(10.0..11.25);
            let hour_utc = (local_hour - config.centre_lon_deg / 15.0).rem_euclid(24.0);
            let (sun_az, sun_el) =
                sun_position_deg(config.centre_lat_deg, config.centre_lon_deg, day, hour_utc);
            let max_on = config.max_off_nadir_deg;
            let off_nadir = if index == 0 {
                rng.gen_range(0.0..=max_on.min(12.0))
            } else {
                rng.gen_range(max_on.min(12.0)..=max_on)
            };
            let azimuth = (az0 + index as f64 * 360.0 / k as f64 + rng.gen_range(-25.0..25.0))
                .rem_euclid(360.0);
            let heading = 190.0 + rng.gen_range(-4.0..4.0);
            let pointing = pointing(config, off_nadir, azimuth, heading);
            let after_change = k > 1 && index >= change_at;
            let acquisition = acquisition_at(config, day, hour_utc, sun_az, sun_el, after_change);
            view_plan(config, index, &pointing, acquisition)
        })
        .collect()
}

/// Seconds between consecutive views of one pass (an agile satellite re-pointing fore to aft).
const SAME_PASS_VIEW_INTERVAL_S: f64 = 45.0;

/// Views of one pass: one date and sun, off-nadir angles spread evenly along the track from
/// fore (+half the largest angle) to aft (−half), a few degrees of roll between them.
fn plan_same_pass_views(config: &SceneConfig) -> Vec<ViewPlan> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(config.seed ^ 0x5a3e_9a55_u64.wrapping_mul(0x1000_0001));
    let k = config.views;
    let day = rng.gen_range(1..=365u32);
    let local_hour = rng.gen_range(10.0..11.25);
    let heading = 190.0 + rng.gen_range(-4.0..4.0);
    let half_span_deg = 0.5 * config.max_off_nadir_deg;
    (0..k)
        .map(|index| {
            let along = if k == 1 {
                0.0
            } else {
                half_span_deg * (1.0 - 2.0 * index as f64 / (k - 1) as f64)
            };
            let roll: f64 = rng.gen_range(-3.0..3.0);
            let off_nadir = along.hypot(roll).min(config.max_off_nadir_deg);
            let azimuth = satellite_azimuth_deg(heading, along, roll);
            let hour_utc = (local_hour - config.centre_lon_deg / 15.0
                + index as f64 * SAME_PASS_VIEW_INTERVAL_S / 3600.0)
                .rem_euclid(24.0);
            let (sun_az, sun_el) =
                sun_position_deg(config.centre_lat_deg, config.centre_lon_deg, day, hour_utc);
            let pointing = pointing(config, off_nadir, azimuth, heading);
            let acquisition = acquisition_at(config, day, hour_utc, sun_az, sun_el, false);
            view_plan(config, index, &pointing, acquisition)
        })
        .collect()
}

fn pointing(
    config: &SceneConfig,
    off_nadir_deg: f64,
    azimuth_deg: f64,
    heading_deg: f64,
) -> Pointing {
    Pointing {
        altitude_m: config.altitude_m,
        off_nadir_deg,
        satellite_azimuth_deg: azimuth_deg,
        flight_heading_deg: heading_deg,
    }
}

/// View `index` aimed at the scene centre on the ground.
fn view_plan(
    config: &SceneConfig,
    index: usize,
    pointing: &Pointing,
    acquisition: Acquisition,
) -> ViewPlan {
    let aim = [0.0, 0.0, config.city.ground_height_m];
    ViewPlan {
        index,
        file: format!("view_{index:02}.tif"),
        acquisition,
        sensor: SensorModel::new(config.size_px, config.size_px, config.gsd_m, pointing, aim),
    }
}

/// Azimuth of the satellite seen from the target, for a view tilted `along_deg` forward
/// (the satellite still behind the target on its track) and `roll_deg` to the right of it.
fn satellite_azimuth_deg(heading_deg: f64, along_deg: f64, roll_deg: f64) -> f64 {
    let (sin_h, cos_h) = heading_deg.to_radians().sin_cos();
    // Ground offsets of the satellite from the target: behind along the track, left across it.
    let east = -along_deg * sin_h - roll_deg * cos_h;
    let north = -along_deg * cos_h + roll_deg * sin_h;
    if east == 0.0 && north == 0.0 {
        return heading_deg.rem_euclid(360.0);
    }
    east.atan2(north).to_degrees().rem_euclid(360.0)
}

fn acquisition_at(
    config: &SceneConfig,
    day: u32,
    hour_utc: f64,
    sun_azimuth_deg: f64,
    sun_elevation_deg: f64,
    after_change: bool,
) -> Acquisition {
    let (month, dom) = date_from_day_of_year(config.year, day);
    let secs = (hour_utc * 3600.0).round() as u32;
    Acquisition {
        datetime_utc: format!(
            "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z",
            config.year,
            month,
            dom,
            secs / 3600,
            secs / 60 % 60,
            secs % 60
        ),
        day_of_year: day,
        hour_utc,
        sun_azimuth_deg,
        sun_elevation_deg,
        leaf_on: leaf_on(day, config.centre_lat_deg),
        after_change,
    }
}

/// The truth grid: covers every view's footprint (at ground level ± 20 m) with a margin,
/// aligned to multiples of the GSD.
fn truth_grid(config: &SceneConfig, views: &[ViewPlan]) -> GridSpec {
    let g = config.gsd_m;
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for view in views {
        for z in [
            config.city.ground_height_m - 20.0,
            config.city.ground_height_m + 20.0,
        ] {
            for p in view.sensor.footprint(z) {
                x0 = x0.min(p[0]);
                y0 = y0.min(p[1]);
                x1 = x1.max(p[0]);
                y1 = y1.max(p[1]);
            }
        }
    }
    let margin = 20.0;
    let (x0, y0) = (
        ((x0 - margin) / g).floor() * g,
        ((y0 - margin) / g).floor() * g,
    );
    let (x1, y1) = (
        ((x1 + margin) / g).ceil() * g,
        ((y1 + margin) / g).ceil() * g,
    );
    GridSpec {
        width: ((x1 - x0) / g).round() as usize,
        height: ((y1 - y0) / g).round() as usize,
        gsd_m: g,
        x0_m: x0,
        y0_m: y1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_differ_in_date_and_viewpoint_and_cover_the_truth() {
        let config = SceneConfig {
            size_px: 256,
            gsd_m: 1.0,
            views: 4,
            ..SceneConfig::default()
        };
        let scene = Scene::new(config).expect("scene");
        assert_eq!(scene.frame.epsg, 32740);
        let days: Vec<u32> = scene
            .views
            .iter()
            .map(|v| v.acquisition.day_of_year)
            .collect();
        assert!(days.windows(2).all(|w| w[0] < w[1]), "{days:?}");
        for v in &scene.views {
            assert!((0.0..=30.0).contains(&v.sensor.off_nadir_deg));
            assert!(
                v.acquisition.sun_elevation_deg > 20.0,
                "{:?}",
                v.acquisition
            );
            for p in v.sensor.footprint(scene.config.city.ground_height_m) {
                assert!(
                    scene.truth().height_at_local(p[0], p[1]).is_some(),
                    "footprint {p:?} outside the truth"
                );
            }
        }
        let spread = scene
            .views
            .iter()
            .map(|v| v.sensor.off_nadir_deg)
            .fold(0.0, f64::max);
        assert!(spread > 12.0);
        assert!(scene.views.iter().any(|v| v.acquisition.after_change));
        assert!(!scene.views[0].acquisition.after_change);
    }

    #[test]
    fn bad_config_is_rejected_by_name() {
        let err = Scene::new(SceneConfig {
            gsd_m: -1.0,
            ..SceneConfig::default()
        })
        .unwrap_err();
        assert!(err.to_string().contains("gsd"), "{err}");
        let err = Scene::new(SceneConfig {
            views: 0,
            ..SceneConfig::default()
        })
        .unwrap_err();
        assert!(err.to_string().contains("views"), "{err}");
    }
}
