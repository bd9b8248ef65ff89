//! Comparing a DSM with a reference elevation model on the reference's grid: statistics of
//! the height differences as DEM validation reports them (bias, NMAD, RMSE, percentiles of
//! |Δh|, shares within tolerances), and the shift between the two by Nuth & Kääb's
//! co-registration (2011, "Co-registration and bias corrections of satellite elevation data
//! sets for quantifying glacier thickness change", The Cryosphere 5).

use serde::Serialize;
use thiserror::Error;

use crate::image::Image;
use crate::rectify::median;
use crate::tiles::hillshade::map_gradients;

/// NMAD = this × the median absolute deviation: the standard deviation for normal errors.
const NMAD_SCALE: f64 = 1.4826;

/// Statistics of the signed differences DSM − reference (m) over a set of cells.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct DifferenceStats {
    pub mean_m: f64,
    pub median_m: f64,
    pub std_m: f64,
    pub rmse_m: f64,
    /// Normalised median absolute deviation: a spread that outliers do not inflate.
    pub nmad_m: f64,
    pub min_m: f64,
    pub max_m: f64,
    pub abs_median_m: f64,
    pub abs_p90_m: f64,
    pub abs_p95_m: f64,
    pub abs_p99_m: f64,
}

/// The share of cells whose |difference| is below `within_m`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct Tolerance {
    pub within_m: f64,
    /// Of the cells where both have a height.
    pub share_of_common: f64,
    /// Of the reference's cells (the DSM's completeness at this tolerance: a cell the DSM
    /// leaves empty counts as a miss).
    pub share_of_reference: f64,
}

/// How a DSM compares with the reference over a set of cells of the reference's grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct Comparison {
    /// Cells where the reference has a height.
    pub reference_cells: usize,
    /// Cells where the DSM has a height.
    pub dsm_cells: usize,
    /// Cells where both have one: what the differences are computed on.
    pub common_cells: usize,
    /// `dsm_cells / reference_cells`.
    pub valid_ratio: f64,
    /// `None` without common cells.
    pub difference: Option<DifferenceStats>,
    pub tolerances: Vec<Tolerance>,
}

/// Tolerances must be positive metres, at least one.
pub fn check_tolerances(within_m: &[f64]) -> Result<(), String> {
    if within_m.is_empty() {
        return Err("give at least one tolerance (m)".into());
    }
    match within_m.iter().find(|t| !(t.is_finite() && **t > 0.0)) {
        Some(bad) => Err(format!(
            "{bad} is not a tolerance; give positive metres, e.g. 0.5,1,2"
        )),
        None => Ok(()),
    }
}

/// Compares `dsm` with `reference` (same grid, NaN = no height) on the cells `select` keeps.
pub fn compare(
    dsm: &[f32],
    reference: &[f32],
    select: impl Fn(usize) -> bool,
    tolerances_m: &[f64],
) -> Comparison {
    let (mut reference_cells, mut dsm_cells) = (0usize, 0usize);
    let mut differences = Vec::new();
    for (i, (&d, &r)) in dsm.iter().zip(reference).enumerate() {
        if !select(i) {
            continue;
        }
        reference_cells += r.is_finite() as usize;
        dsm_cells += d.is_finite() as usize;
        if d.is_finite() && r.is_finite() {
            differences.push(d as f64 - r as f64);
        }
    }
    let mut abs: Vec<f64> = differences.iter().map(|d| d.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let tolerances = tolerances_m
        .iter()
        .map(|&within_m| {
            let inside = abs.partition_point(|&a| a < within_m);
            Tolerance {
                within_m,
                share_of_common: share(inside, abs.len()),
                share_of_reference: share(inside, reference_cells),
            }
        })
        .collect();
    Comparison {
        reference_cells,
        dsm_cells,
        common_cells: differences.len(),
        valid_ratio: share(dsm_cells, reference_cells),
        difference: difference_stats(differences, &abs),
        tolerances,
    }
}

fn share(part: usize, whole: usize) -> f64 {
    if whole == 0 {
        0.0
    } else {
        part as f64 / whole as f64
    }
}

/// Statistics of `differences`, `abs_sorted` being their absolute values in order.
fn difference_stats(mut differences: Vec<f64>, abs_sorted: &[f64]) -> Option<DifferenceStats> {
    let n = differences.len();
    if n == 0 {
        return None;
    }
    let mean = differences.iter().sum::<f64>() / n as f64;
    let variance = differences.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n as f64;
    let rmse = (differences.iter().map(|d| d * d).sum::<f64>() / n as f64).sqrt();
    differences.sort_by(f64::total_cmp);
    let median = percentile_of_sorted(&differences, 50.0);
    Some(DifferenceStats {
        mean_m: mean,
        median_m: median,
        std_m: variance.sqrt(),
        rmse_m: rmse,
        nmad_m: nmad_about(&differences, median),
        min_m: differences[0],
        max_m: differences[n - 1],
        abs_median_m: percentile_of_sorted(abs_sorted, 50.0),
        abs_p90_m: percentile_of_sorted(abs_sorted, 90.0),
        abs_p95_m: percentile_of_sorted(abs_sorted, 95.0),
        abs_p99_m: percentile_of_sorted(abs_sorted, 99.0),
    })
}

/// The `p`-th percentile of sorted values, interpolated linearly between the two nearest
/// ranks (numpy's default, so figures agree with the usual scripts).
pub fn percentile_of_sorted(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = p / 100.0 * (sorted.len() - 1) as f64;
    let (lower, upper) = (rank.floor() as usize, rank.ceil() as usize);
    sorted[lower] + (sorted[upper] - sorted[lower]) * (rank - lower as f64)
}

/// NMAD of `dsm − reference` over the cells `select` keeps.
fn nmad_of_differences(
    dsm: &Image<f32>,
    reference: &Image<f32>,
    select: impl Fn(usize) -> bool,
) -> f64 {
    median_and_nmad(dsm, reference, select).1
}

/// Median and NMAD of `dsm − reference` over the cells `select` keeps.
fn median_and_nmad(
    dsm: &Image<f32>,
    reference: &Image<f32>,
    select: impl Fn(usize) -> bool,
) -> (f64, f64) {
    let mut d = differences(dsm, reference, select);
    let centre = median(&mut d);
    (centre, nmad_about(&d, centre))
}

fn nmad_about(values: &[f64], centre: f64) -> f64 {
    let mut deviations: Vec<f64> = values.iter().map(|v| (v - centre).abs()).collect();
    NMAD_SCALE * median(&mut deviations)
}

/// The ASPRS LAS name of a class code (what LiDAR classifications and `dsmtiles sim`'s
/// `truth_class.tif` hold), `None` for codes without a standard meaning.
pub fn las_class_name(code: u8) -> Option<&'static str> {
    Some(match code {
        0 => "never classified",
        1 => "unclassified",
        2 => "ground",
        3 => "low vegetation",
        4 => "medium vegetation",
        5 => "high vegetation",
        6 => "building",
        7 => "low point (noise)",
        9 => "water",
        10 => "rail",
        11 => "road surface",
        13 => "wire guard",
        14 => "wire conductor",
        15 => "transmission tower",
        17 => "bridge deck",
        18 => "high noise",
        _ => return None,
    })
}

/// A horizontal and vertical shift of a DSM against the reference (m): the DSM's surface
/// lies `east_m`, `north_m` and `up_m` from the reference's, so `DSM(p + (east, north)) −
/// up` is the reference's height at `p`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Shift {
    pub east_m: f64,
    pub north_m: f64,
    pub up_m: f64,
}

/// What the co-registration found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Coregistration {
    /// The horizontal part is zero when `horizontal_found` is false.
    pub shift: Shift,
    /// Whether a horizontal shift lowered the NMAD of the differences; if none did, the
    /// data do not determine one and only the vertical bias is removed.
    pub horizontal_found: bool,
    pub iterations: usize,
    /// NMAD of the differences before and after the shift is removed (m), over all the
    /// cells compared.
    pub nmad_before_m: f64,
    pub nmad_after_m: f64,
    /// The same over the sloping cells only: what decides whether a shift is kept (on flat
    /// cells a shift changes nothing but the smoothing of sub-cell resampling, so the NMAD
    /// over all cells may rise a little while this one falls).
    pub sloping_nmad_before_m: f64,
    pub sloping_nmad_after_m: f64,
    /// Sloping cells the horizontal shift was fitted on (in the last iteration).
    pub cells_used: usize,
    /// The horizontal shift the fit arrived at when it was not applied because it raised
    /// the NMAD over all cells (what that NMAD would have been, m); `None` otherwise.
    pub rejected: Option<RejectedShift>,
}

/// A horizontal shift that lowered the sloping cells' spread but raised that of all cells.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RejectedShift {
    pub east_m: f64,
    pub north_m: f64,
    pub sloping_nmad_m: f64,
    pub nmad_m: f64,
}

#[derive(Debug, Error, PartialEq)]
pub enum CoregistrationError {
    #[error(
        "too little sloping ground to co-register: {cells} cells where both have a height \
         and the reference slopes between {min_slope_deg}° and {max_slope_deg}° (at least \
         {needed} needed, facing at least {min_directions} directions)"
    )]
    TooFlat {
        cells: usize,
        needed: usize,
        min_directions: usize,
        min_slope_deg: f64,
        max_slope_deg: f64,
    },
    #[error("resampling the DSM: {0}")]
    Resample(String),
}

/// Nuth & Kääb's iteration: on a slope of aspect ψ and gradient tan α, a horizontal shift s
/// makes the difference dh satisfy dh / tan α = s_east · sin ψ + s_north · cos ψ (+ c); the
/// shift is fitted to the median of dh / tan α per aspect sector, removed, and the fit
/// repeated until it moves less than `tolerance_m`.
#[derive(Debug, Clone)]
pub struct NuthKaab {
    pub max_iterations: usize,
    pub tolerance_m: f64,
    /// Cells flatter than this carry no horizontal information (and divide by ~0).
    pub min_slope_deg: f64,
    /// Walls: their slope on a grid is a matter of the cell size.
    pub max_slope_deg: f64,
}

impl Default for NuthKaab {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            tolerance_m: 0.005,
            min_slope_deg: 3.0,
            max_slope_deg: 85.0,
        }
    }
}

/// Differences further than this many NMADs from their median are outliers.
const OUTLIER_NMADS: f64 = 3.0;
/// Floor of that NMAD, so that two near-identical surfaces keep their slopes.
const MIN_NMAD_M: f64 = 0.05;

/// A step may raise the NMAD by this fraction (the smoothing of sub-cell resampling).
const NMAD_RISE_TOLERATED: f64 = 0.02;

/// Aspect sectors the medians are taken in.
const SECTORS: usize = 36;
/// A sector's median needs this many cells to count.
const MIN_CELLS_PER_SECTOR: usize = 20;
/// The three unknowns need sectors facing at least this many directions.
const MIN_SECTORS: usize = 6;

/// The reference's slope (tan α) and aspect (ψ, radians) per cell, NaN where not usable.
struct Terrain {
    tan_slope: Vec<f64>,
    aspect_rad: Vec<f64>,
}

impl Terrain {
    /// From one pass of Horn's gradient (as `gdaldem slope` and `aspect` take it).
    fn of(reference: &Image<f32>, cell_m: f64, settings: &NuthKaab) -> Self {
        let gradients = map_gradients(&pad_with_nan(reference), cell_m, [f64::NAN; 2], |g| g);
        let usable =
            settings.min_slope_deg.to_radians().tan()..=settings.max_slope_deg.to_radians().tan();
        let (tan_slope, aspect_rad) = gradients
            .data
            .iter()
            .map(|&[east, north]| {
                let tan = east.hypot(north);
                if !usable.contains(&tan) {
                    return (f64::NAN, f64::NAN);
                }
                // Downhill is against the gradient; clockwise from north.
                (tan, (-east).atan2(-north).rem_euclid(std::f64::consts::TAU))
            })
            .unzip();
        Self {
            tan_slope,
            aspect_rad,
        }
    }
}

fn pad_with_nan(image: &Image<f32>) -> Image<f32> {
    let mut padded = Image::filled(image.width + 2, image.height + 2, f32::NAN);
    for (row, line) in image.rows().enumerate() {
        let start = padded.index(1, row + 1);
        padded.data[start..start + image.width].copy_from_slice(line);
    }
    padded
}

impl NuthKaab {
    /// Finds the DSM's shift against `reference` (cells of `cell_m` ground metres).
    /// `dsm_at(east_m, north_m)` gives the DSM on the reference's grid sampled at every
    /// cell centre moved by that much (NaN where it has no height); `select` keeps the
    /// cells to use (e.g. stable ground).
    pub fn coregister(
        &self,
        reference: &Image<f32>,
        cell_m: f64,
        select: impl Fn(usize) -> bool,
        mut dsm_at: impl FnMut(f64, f64) -> Result<Image<f32>, String>,
    ) -> Result<Coregistration, CoregistrationError> {
        let terrain = Terrain::of(reference, cell_m, self);
        let mut dsm = dsm_at(0.0, 0.0).map_err(CoregistrationError::Resample)?;
        // On flat cells a horizontal shift changes nothing: the spread that tells whether
        // a step helps is the sloping cells'.
        let sloping = |i: usize| select(i) && terrain.tan_slope[i].is_finite();
        let sloping_nmad_before_m = nmad_of_differences(&dsm, reference, sloping);
        let (unshifted_up_m, nmad_before_m) = median_and_nmad(&dsm, reference, &select);
        let (mut east_m, mut north_m) = (0.0, 0.0);
        let mut iterations = 0;
        let mut cells_used = 0;
        let mut nmad_m = sloping_nmad_before_m;
        while iterations < self.max_iterations {
            iterations += 1;
            let fit = self.fit_step(&dsm, reference, &terrain, &select)?;
            let moved = dsm_at(east_m + fit.east_m, north_m + fit.north_m)
                .map_err(CoregistrationError::Resample)?;
            let moved_nmad_m = nmad_of_differences(&moved, reference, sloping);
            cells_used = fit.cells;
            // A step that spreads the differences is no improvement (a divergence): the
            // previous shift stands. Resampling at a fraction of a cell smooths the surface
            // a little, hence the tolerance.
            if moved_nmad_m > nmad_m * (1.0 + NMAD_RISE_TOLERATED) {
                break;
            }
            (dsm, nmad_m) = (moved, moved_nmad_m);
            east_m += fit.east_m;
            north_m += fit.north_m;
            if fit.east_m.hypot(fit.north_m) < self.tolerance_m {
                break;
            }
        }
        // Where no shift lowers the spread the data do not determine one (flat ground, or
        // differences that are not a shift): none is applied. Nor where it lowers the sloping
        // cells' spread but raises that of all cells: removing a real shift does not make
        // the comparison as a whole worse (seen: 0.65 m for a 0.3 % fall on the slopes and
        // a 2 % rise over all cells, on a DSM whose difference was a 2 m height offset).
        let sloping_fell = nmad_m < sloping_nmad_before_m;
        let (shifted_up_m, shifted_nmad_m) = if sloping_fell {
            median_and_nmad(&dsm, reference, &select)
        } else {
            (unshifted_up_m, nmad_before_m)
        };
        let horizontal_found = sloping_fell && shifted_nmad_m <= nmad_before_m;
        let rejected = (sloping_fell && !horizontal_found).then_some(RejectedShift {
            east_m,
            north_m,
            sloping_nmad_m: nmad_m,
            nmad_m: shifted_nmad_m,
        });
        let (up_m, nmad_after_m) = if horizontal_found {
            (shifted_up_m, shifted_nmad_m)
        } else {
            (east_m, north_m, nmad_m) = (0.0, 0.0, sloping_nmad_before_m);
            (unshifted_up_m, nmad_before_m)
        };
        Ok(Coregistration {
            shift: Shift {
                east_m,
                north_m,
                up_m,
            },
            horizontal_found,
            iterations,
            nmad_before_m,
            nmad_after_m,
            sloping_nmad_before_m,
            sloping_nmad_after_m: nmad_m,
            cells_used,
            rejected,
        })
    }

    /// One fit of the residual horizontal shift of `dsm` against the reference.
    fn fit_step(
        &self,
        dsm: &Image<f32>,
        reference: &Image<f32>,
        terrain: &Terrain,
        select: impl Fn(usize) -> bool,
    ) -> Result<StepFit, CoregistrationError> {
        let mut all = differences(dsm, reference, &select);
        let bias = median(&mut all);
        // y = dh / tan α per cell and its aspect sector.
        let mut samples: Vec<(usize, f64)> = Vec::new();
        for i in 0..reference.data.len() {
            let (d, r) = (dsm.data[i], reference.data[i]);
            let tan = terrain.tan_slope[i];
            let aspect = terrain.aspect_rad[i];
            let usable = d.is_finite() && r.is_finite() && tan.is_finite() && aspect.is_finite();
            if !(usable && select(i)) {
                continue;
            }
            let sector =
                ((aspect / std::f64::consts::TAU * SECTORS as f64) as usize).min(SECTORS - 1);
            samples.push((sector, (d as f64 - r as f64 - bias) / tan));
        }
        // A shift moves y by at most its length; changes, trees and misread walls move it
        // further and are left out.
        let mut ys: Vec<f64> = samples.iter().map(|s| s.1).collect();
        let centre = median(&mut ys);
        let outlier_m = OUTLIER_NMADS * nmad_about(&ys, centre).max(MIN_NMAD_M);
        let mut sectors: Vec<Vec<f64>> = vec![Vec::new(); SECTORS];
        let mut cells = 0;
        for (sector, y) in samples {
            if (y - centre).abs() <= outlier_m {
                sectors[sector].push(y);
                cells += 1;
            }
        }
        // Least squares of median(y) = east · sin ψ + north · cos ψ + c over the sectors.
        let mut normal = [[0.0f64; 3]; 3];
        let mut rhs = [0.0f64; 3];
        let mut used_sectors = 0;
        for (k, values) in sectors.iter_mut().enumerate() {
            if values.len() < MIN_CELLS_PER_SECTOR {
                continue;
            }
            used_sectors += 1;
            let psi = (k as f64 + 0.5) / SECTORS as f64 * std::f64::consts::TAU;
            let basis = [psi.sin(), psi.cos(), 1.0];
            let y = median(values);
            for a in 0..3 {
                rhs[a] += basis[a] * y;
                for b in 0..3 {
                    normal[a][b] += basis[a] * basis[b];
                }
            }
        }
        let needed = MIN_CELLS_PER_SECTOR * MIN_SECTORS;
        let solution = (used_sectors >= MIN_SECTORS)
            .then(|| crate::rectify::solve3(normal, rhs))
            .flatten();
        match solution {
            Some([east_m, north_m, _]) if cells >= needed => Ok(StepFit {
                east_m,
                north_m,
                cells,
            }),
            _ => Err(CoregistrationError::TooFlat {
                cells,
                needed,
                min_directions: MIN_SECTORS,
                min_slope_deg: self.min_slope_deg,
                max_slope_deg: self.max_slope_deg,
            }),
        }
    }
}

struct StepFit {
    east_m: f64,
    north_m: f64,
    cells: usize,
}

fn differences(
    dsm: &Image<f32>,
    reference: &Image<f32>,
    select: impl Fn(usize) -> bool,
) -> Vec<f64> {
    dsm.data
        .iter()
        .zip(&reference.data)
        .enumerate()
        .filter(|&(i, (d, r))| select(i) && d.is_finite() && r.is_finite())
        .map(|(_, (&d, &r))| d as f64 - r as f64)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_as_numpy() {
        let sorted = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile_of_sorted(&sorted, 50.0), 2.5);
        assert!((percentile_of_sorted(&sorted, 90.0) - 3.7).abs() < 1e-12);
        assert_eq!(percentile_of_sorted(&sorted, 0.0), 1.0);
        assert_eq!(percentile_of_sorted(&sorted, 100.0), 4.0);
    }

    #[test]
    fn statistics_of_known_differences() {
        let reference = [10.0f32, 10.0, 10.0, 10.0, f32::NAN, 10.0];
        let dsm = [10.5f32, 9.0, 12.0, f32::NAN, 11.0, 10.0];
        let c = compare(&dsm, &reference, |_| true, &[0.75, 5.0]);
        assert_eq!((c.reference_cells, c.dsm_cells, c.common_cells), (5, 5, 4));
        let d = c.difference.unwrap();
        // Differences 0.5, −1, 2, 0.
        assert!((d.mean_m - 0.375).abs() < 1e-9);
        assert!((d.median_m - 0.25).abs() < 1e-9);
        assert_eq!((d.min_m, d.max_m), (-1.0, 2.0));
        assert!((d.rmse_m - (5.25f64 / 4.0).sqrt()).abs() < 1e-9);
        assert!((d.abs_median_m - 0.75).abs() < 1e-9);
        // |d − 0.25|: 0.25, 1.25, 1.75, 0.25 → median 0.75.
        assert!((d.nmad_m - NMAD_SCALE * 0.75).abs() < 1e-9);
        assert_eq!(c.tolerances[0].share_of_common, 0.5);
        assert_eq!(c.tolerances[0].share_of_reference, 0.4);
        assert_eq!(c.tolerances[1].share_of_common, 1.0);
    }

    #[test]
    fn no_common_cells_gives_no_statistics() {
        let c = compare(&[f32::NAN, 1.0], &[1.0, f32::NAN], |_| true, &[1.0]);
        assert_eq!(c.common_cells, 0);
        assert!(c.difference.is_none());
        assert_eq!(c.tolerances[0].share_of_reference, 0.0);
    }

    /// A smooth hill with ridges in every direction, height at ground position (m).
    fn hills(x_m: f64, y_m: f64) -> f64 {
        30.0 * (x_m / 40.0).sin() * (y_m / 55.0).cos()
            + 0.2 * x_m
            + 10.0 * (x_m / 17.0 + y_m / 23.0).sin()
    }

    /// North-up grid of 1 m cells, row 0 at the north: cell (col, row) centre at
    /// (col + 0.5, −(row + 0.5)).
    fn sampled(size: usize, east_m: f64, north_m: f64, up_m: f64) -> Image<f32> {
        let mut image = Image::filled(size, size, 0.0f32);
        for row in 0..size {
            for col in 0..size {
                let (x, y) = (col as f64 + 0.5 + east_m, -(row as f64 + 0.5) + north_m);
                *image.get_mut(col, row) = (hills(x, y) + up_m) as f32;
            }
        }
        image
    }

    #[test]
    fn nuth_kaab_recovers_a_known_shift() {
        // The DSM is the reference moved 2.3 m east, 1.1 m south and 0.8 m up.
        let (east, north, up) = (2.3, -1.1, 0.8);
        let size = 200;
        let reference = sampled(size, 0.0, 0.0, 0.0);
        let found = NuthKaab::default()
            .coregister(
                &reference,
                1.0,
                |_| true,
                |e, n| Ok(sampled(size, e - east, n - north, up)),
            )
            .unwrap();
        let s = found.shift;
        assert!((s.east_m - east).abs() < 0.02, "{s:?}");
        assert!((s.north_m - north).abs() < 0.02, "{s:?}");
        assert!((s.up_m - up).abs() < 0.02, "{s:?}");
        assert!(
            found.nmad_after_m < 0.05 && found.nmad_before_m > 1.0,
            "{found:?}"
        );
        assert!(
            found.horizontal_found && found.rejected.is_none(),
            "{found:?}"
        );
    }

    #[test]
    fn flat_ground_cannot_be_coregistered() {
        let flat = Image::filled(50, 50, 100.0f32);
        let error = NuthKaab::default()
            .coregister(&flat, 1.0, |_| true, |_, _| Ok(flat.clone()))
            .unwrap_err();
        assert!(
            matches!(error, CoregistrationError::TooFlat { cells: 0, .. }),
            "{error}"
        );
    }
}
