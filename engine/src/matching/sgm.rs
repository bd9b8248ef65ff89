//! Semi-global matching (Hirschmüller 2008) with census costs.
//!
//! Pipeline: census signatures of both images → Hamming costs per row (`u8`) → cost
//! aggregation along 4 or 8 paths (`u16`, the path minimum subtracted at every step so
//! values stay below `bits + P2`) → winner-take-all, uniqueness, sub-pixel, left-right check
//! and confidence ([`super::refine`]) → speckle removal.
//!
//! ## Two passes, two threads, one volume
//! The paths that come from above (left→right, top-left, top, top-right) are aggregated by
//! a top-down pass, the others by the same code run bottom-up and right-to-left (the image
//! turned by 180°). Both passes run at the same time (rayon::join). Each row's partial sum
//! is parked in its slot (a row of one per-strip parking volume) by whichever pass reaches
//! the row first; the second pass adds its own and refines the row at once (disparity,
//! right-image winners for the left-right check, confidence).
//!
//! On x86-64 the passes are compiled twice more, for AVX2 and AVX-512 (runtime detection),
//! with the path recurrences of a pixel fused in one AVX2 kernel; elsewhere the portable
//! loops (auto-vectorised) run. Both give bit-identical results.
//!
//! With 4 or 8 paths, no MGM and `u8` path costs (the defaults) on a CPU with AVX2 (or
//! AVX-512BW, BITALG and VBMI), the passes run `sweep.rs` instead: same structure, the row
//! claimed before it is computed, the first pass's sum parked as one saturating byte per
//! level, 32 (64) levels per instruction (its scalar twin is the reference in tests).
//!
//! ## Memory
//! Per pass: a cost row (`W·D` bytes), a sum row (`2·W·D`), and the previous and current
//! rows of the vertical/diagonal paths (`6 × 2·W·(D+2)`): about 15·W·D bytes. The parked
//! partial sums, compressed to one byte per level (the excess over the pixel's minimum,
//! saturated at 255) plus two bytes per pixel, peak at about `W·D` bytes per row of the strip
//! being matched (both passes park rows until they meet in the middle), so a strip of `R`
//! rows holds about `W·R·D` bytes.
//! Images whose full volume exceeds [`SgmConfig::max_volume_mib`] are matched in horizontal
//! strips with [`SgmConfig::strip_overlap_rows`] rows of overlap on each side, keeping the
//! memory at `W·D·(strip + 2·overlap)` bytes plus the census signatures
//! (16 bytes per pixel) and the output (8 bytes per pixel).

use std::sync::Mutex;

use serde::{Deserialize, Serialize};

mod sweep;

use super::census::{census_transform_into, cost_row, CensusWindow};
use super::refine::{
    refine_row, remove_speckles_in, RowRefineParams, RowScratch, SpeckleBuffers, Subpixel,
};
use super::{
    masked_normalised_intensity, validate_input, DisparityMap, DisparityRange, MatchError, Matcher,
    RectifiedPair,
};
use crate::image::{Image, Mask};

/// Aggregation paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SgmPaths {
    /// Horizontal and vertical.
    Four,
    /// Horizontal, vertical and both diagonals.
    Eight,
    /// The eight above and the eight knight moves (±1, ±2), (±2, ±1) (Hirschmüller 2008).
    Sixteen,
}

/// Parameters of the SGM matcher. Costs are Hamming distances of census signatures
/// (`0..=bits`, 24 for the default 5×5 window); P1 and P2 are in the same units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SgmConfig {
    pub census_window: CensusWindow,
    pub paths: SgmPaths,
    /// MGM (Facciolo et al. 2015): each path's recurrence averages the smoothed costs of two
    /// neighbours, the previous pixel along the path and one across it, which spreads
    /// information in 2-D and reduces SGM's streaks. With 4 or 8 paths.
    pub mgm: bool,
    /// Penalty for a disparity change of one level between neighbours.
    pub p1: u16,
    /// Penalty for a larger disparity change (before edge adaptation), `p1 < p2 ≤ 4000`.
    pub p2: u16,
    /// Edge adaptation of P2: `P2' = max(P1 + 1, P2 / (1 + |ΔI| / ε))`, `|ΔI|` the intensity
    /// step along the path on the reference image normalised to 0–255 (1st–99th percentile).
    /// `0` keeps P2 constant.
    pub p2_edge_epsilon: f32,
    /// Minimum relative margin `(second − best) / second` of the aggregated cost between the
    /// best disparity and the best one more than a level away; below it the pixel is invalid.
    pub uniqueness: f32,
    /// Left-right check: largest difference in pixels between the reference disparity and the
    /// target's at the matched pixel; `None` disables the check.
    pub lr_max_diff_px: Option<u32>,
    /// Regions of similar disparity smaller than this are removed (`0` or `1` disables).
    pub speckle_min_region_px: usize,
    /// Largest disparity step between 4-neighbours of one speckle region.
    pub speckle_max_step_px: f32,
    pub subpixel: Subpixel,
    /// Largest aggregation volume (`W·rows·D` bytes) held at once; taller images are
    /// matched in overlapping strips.
    pub max_volume_mib: usize,
    /// Rows matched above and below each strip so paths enter it already settled.
    pub strip_overlap_rows: usize,
}

impl Default for SgmConfig {
    fn default() -> Self {
        Self {
            census_window: CensusWindow::default(),
            paths: SgmPaths::Eight,
            mgm: false,
            // Chosen on the Pléiades pair and synthetic seeds 1–3 (ACCURACY.md, 2026-12-18):
            // 24/100 against 6/48 lifted completeness by 1–12 points and the Pléiades
            // figures too. `bits + p2 ≤ 127` keeps the u8 path costs of the fast sweep.
            p1: 24,
            p2: 100,
            p2_edge_epsilon: 16.0,
            uniqueness: 0.02,
            lr_max_diff_px: Some(1),
            speckle_min_region_px: 60,
            speckle_max_step_px: 1.0,
            subpixel: Subpixel::Gradient,
            max_volume_mib: 256,
            strip_overlap_rows: 48,
        }
    }
}

/// Most disparity levels one match may search (the level index is stored as `u16`,
/// and the volume grows with it).
pub const MAX_LEVELS: usize = 4096;
/// Largest P2 for which eight aggregated paths cannot overflow `u16`.
pub const MAX_P2: u16 = 4000;

impl SgmConfig {
    /// `Err` with a message naming the first unusable parameter.
    pub fn validate(&self) -> Result<(), String> {
        self.census_window.validate()?;
        if self.p1 == 0 || self.p1 >= self.p2 || self.p2 > MAX_P2 {
            return Err(format!(
                "penalties p1 = {}, p2 = {}: need 0 < p1 < p2 ≤ {MAX_P2}",
                self.p1, self.p2
            ));
        }
        if !(self.p2_edge_epsilon >= 0.0 && self.p2_edge_epsilon.is_finite()) {
            return Err(format!(
                "p2_edge_epsilon = {}: must be a finite number ≥ 0",
                self.p2_edge_epsilon
            ));
        }
        if !(0.0..1.0).contains(&self.uniqueness) {
            return Err(format!(
                "uniqueness = {}: must lie in [0, 1)",
                self.uniqueness
            ));
        }
        if !(self.speckle_max_step_px >= 0.0 && self.speckle_max_step_px.is_finite()) {
            return Err(format!(
                "speckle_max_step_px = {}: must be a finite number ≥ 0",
                self.speckle_max_step_px
            ));
        }
        if self.mgm && self.paths == SgmPaths::Sixteen {
            return Err("mgm works with 4 or 8 paths, not 16".into());
        }
        if self.max_volume_mib == 0 {
            return Err("max_volume_mib = 0: need room for at least one strip".into());
        }
        Ok(())
    }

    /// Whether every path cost fits a `u8`: after the minimum subtraction a path cost is at
    /// most `bits + P2`, and the SIMD kernel adds two of them.
    fn fits_u8_paths(&self) -> bool {
        self.census_window.bits() + self.p2 as usize <= 127
    }

    /// The P2 actually used for each intensity step `|ΔI|` in 0..=255.
    fn p2_by_intensity_step(&self) -> [u16; 256] {
        let mut lut = [self.p2; 256];
        if self.p2_edge_epsilon > 0.0 {
            for (step, p2) in lut.iter_mut().enumerate() {
                let adapted = self.p2 as f32 / (1.0 + step as f32 / self.p2_edge_epsilon);
                *p2 = (adapted.round() as u16).max(self.p1 + 1);
            }
        }
        lut
    }
}

/// Census + semi-global matching, the classical matcher beside the network.
#[derive(Debug, Clone, Default)]
pub struct SgmMatcher {
    pub config: SgmConfig,
    spare: SpareVolume,
    prepared: Kept<PreparedPair>,
    speckles: Kept<SpeckleBuffers>,
}

impl SgmMatcher {
    pub fn new(config: SgmConfig) -> Self {
        Self {
            config,
            spare: SpareVolume::default(),
            prepared: Kept::default(),
            speckles: Kept::default(),
        }
    }
}

/// A value of this matcher's last match kept for its next one, so that its buffers' pages
/// stay mapped (each fresh page costs a page fault and its zeroing); clones share it.
struct Kept<T>(std::sync::Arc<Mutex<Option<T>>>);

impl<T> Clone for Kept<T> {
    fn clone(&self) -> Self {
        Self(self.0.clone())
    }
}

impl<T> Default for Kept<T> {
    fn default() -> Self {
        Self(Default::default())
    }
}

impl<T> std::fmt::Debug for Kept<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Kept")
    }
}

impl<T> Kept<T> {
    fn take(&self) -> Option<T> {
        self.0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .take()
    }

    fn keep(&self, value: T) {
        *self
            .0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(value);
    }
}

/// The parking volume of this matcher's last match, kept for its next one (zeroing fresh
/// pages for it took a tenth of a match); freed with the matcher. Clones share it.
#[derive(Clone, Default)]
struct SpareVolume(std::sync::Arc<Mutex<Option<Vec<u8>>>>);

impl std::fmt::Debug for SpareVolume {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SpareVolume")
    }
}

impl SpareVolume {
    /// A buffer of at least `bytes` for parked sums (contents unspecified: every row is
    /// written before it is read).
    fn take(&self, bytes: usize) -> Vec<u8> {
        let spare = self
            .0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .take();
        match spare {
            Some(volume) if volume.len() >= bytes && volume.len() <= 2 * bytes.max(1 << 20) => {
                volume
            }
            _ => parking_volume(bytes),
        }
    }

    fn keep(&self, volume: Vec<u8>) {
        *self
            .0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(volume);
    }
}

impl Matcher for SgmMatcher {
    fn name(&self) -> &str {
        "sgm"
    }

    fn match_pair(
        &self,
        pair: &RectifiedPair,
        range: DisparityRange,
    ) -> Result<DisparityMap, MatchError> {
        validate_input(pair, range)?;
        let fail = |message: String| MatchError::Matcher {
            matcher: "sgm".into(),
            message,
        };
        self.config.validate().map_err(fail)?;
        let (width, height) = (pair.reference.width, pair.reference.height);
        for (name, mask) in [
            ("reference_mask", &pair.reference_mask),
            ("target_mask", &pair.target_mask),
        ] {
            if mask.width != width || mask.height != height {
                return Err(fail(format!(
                    "{name} is {}×{} but the images are {width}×{height}",
                    mask.width, mask.height
                )));
            }
        }
        let levels = range.levels();
        if levels > MAX_LEVELS {
            return Err(fail(format!(
                "disparity range [{}, {}] has {levels} levels; at most {MAX_LEVELS} are supported",
                range.min_px, range.max_px
            )));
        }
        if width == 0 || height == 0 {
            return Ok(DisparityMap {
                disparity_px: Image::filled(width, height, f32::NAN),
                confidence: Image::filled(width, height, 0.0f32),
            });
        }
        let images = PreparedPair::new(pair, &self.config, self.prepared.take());
        let bytes_per_row = width * (levels.next_multiple_of(LANES) + 2);
        let budget_rows = (self.config.max_volume_mib << 20) / bytes_per_row;
        let strips = plan_strips(height, budget_rows, self.config.strip_overlap_rows);
        tracing::debug!(
            width,
            height,
            levels,
            strips = strips.len(),
            "sgm: matching {} pixel-disparities",
            width * height * levels
        );
        // The strips' kept rows partition 0..height in order.
        let mut kept_rows: Vec<RowResult> = Vec::with_capacity(height);
        for strip in &strips {
            let problem = StripProblem {
                images: &images,
                config: &self.config,
                rows: strip.computed.clone(),
                min_disparity: range.min_px,
                levels,
            };
            let rows = match_strip(&problem, &self.spare);
            kept_rows.extend(
                strip
                    .computed
                    .clone()
                    .zip(rows)
                    .filter(|(y, _)| strip.kept.contains(y))
                    .map(|(_, row)| row),
            );
        }
        let (disparity, confidence) = rayon::join(
            || {
                Image::from_vec(
                    width,
                    height,
                    joined_rows(&kept_rows, width, f32::NAN, |r| &r.0),
                )
            },
            || Image::from_vec(width, height, joined_rows(&kept_rows, width, 0.0, |r| &r.1)),
        );
        let (Some(mut disparity), Some(mut confidence)) = (disparity, confidence) else {
            return Err(fail(format!(
                "{} of {height} rows matched (strip plan)",
                kept_rows.len()
            )));
        };
        let mut speckles = self.speckles.take().unwrap_or_default();
        remove_speckles_in(
            &mut disparity.data,
            &mut confidence.data,
            (width, height),
            self.config.speckle_min_region_px,
            self.config.speckle_max_step_px,
            &mut speckles,
        );
        self.speckles.keep(speckles);
        self.prepared.keep(images);
        Ok(DisparityMap {
            disparity_px: disparity,
            confidence,
        })
    }
}

/// One image of `rows` (`missing` where a row was not matched), written in parallel: fresh
/// pages are faulted in by both threads, and nothing is written twice.
fn joined_rows(
    rows: &[RowResult],
    width: usize,
    missing: f32,
    part: impl Fn(&(Vec<f32>, Vec<f32>)) -> &Vec<f32> + Sync,
) -> Vec<f32> {
    use rayon::prelude::*;
    let mut data: Vec<f32> = Vec::with_capacity(rows.len() * width);
    data.spare_capacity_mut()[..rows.len() * width]
        .par_chunks_mut(width.max(1))
        .zip(rows)
        .for_each(|(out, row)| match row.as_ref().map(&part) {
            Some(values) if values.len() == out.len() => {
                for (o, &v) in out.iter_mut().zip(values) {
                    o.write(v);
                }
            }
            _ => {
                for o in out.iter_mut() {
                    o.write(missing);
                }
            }
        });
    // SAFETY: every one of the rows.len() · width entries was written above (each chunk
    // wholly, in either arm).
    unsafe { data.set_len(rows.len() * width) };
    data
}

/// Census signatures, validity and normalised intensity of both images.
#[derive(Default)]
struct PreparedPair {
    width: usize,
    height: usize,
    /// Pixels, NaN where invalid.
    reference: Vec<f32>,
    target: Vec<f32>,
    reference_signatures: Vec<u64>,
    target_signatures: Vec<u64>,
    reference_valid: Vec<bool>,
    target_valid: Vec<bool>,
    /// Reference intensity scaled to 0–255, for the edge adaptation of P2.
    reference_intensity: Vec<u8>,
}

impl PreparedPair {
    /// The pair prepared in the buffers of `reuse` (a previous match's) where given.
    fn new(pair: &RectifiedPair, config: &SgmConfig, reuse: Option<PreparedPair>) -> Self {
        let (width, height) = (pair.reference.width, pair.reference.height);
        let window = config.census_window;
        // Each image on its own (both at once with two threads).
        let prepare =
            |image: &crate::image::GrayImage,
             mask: &Mask,
             (mut valid, mut pixels, mut signatures): (Vec<bool>, Vec<f32>, Vec<u64>)| {
                valid.clear();
                valid.extend(
                    image
                        .data
                        .iter()
                        .zip(&mask.data)
                        .map(|(p, &m)| m && p.is_finite()),
                );
                pixels.clear();
                pixels.extend(
                    image
                        .data
                        .iter()
                        .zip(&valid)
                        .map(|(&p, &v)| if v { p } else { f32::NAN }),
                );
                census_transform_into(&pixels, width, height, window, &mut signatures);
                (valid, pixels, signatures)
            };
        let old = reuse.unwrap_or_default();
        let reference_buffers = (old.reference_valid, old.reference, old.reference_signatures);
        let target_buffers = (old.target_valid, old.target, old.target_signatures);
        let old_intensity = old.reference_intensity;
        // The intensity beside the census transforms, not after them (a serial tail).
        let (
            (
                (reference_valid, reference, reference_signatures),
                (target_valid, target, target_signatures),
            ),
            reference_intensity,
        ) = rayon::join(
            || {
                rayon::join(
                    || prepare(&pair.reference, &pair.reference_mask, reference_buffers),
                    || prepare(&pair.target, &pair.target_mask, target_buffers),
                )
            },
            || {
                masked_normalised_intensity(
                    &pair.reference.data,
                    &pair.reference_mask.data,
                    old_intensity,
                )
            },
        );
        Self {
            width,
            height,
            reference,
            target,
            reference_signatures,
            target_signatures,
            reference_valid,
            target_valid,
            reference_intensity,
        }
    }
}

/// Rows matched together (`computed`) and the rows of the result taken from them (`kept`).
#[derive(Debug, Clone, PartialEq)]
struct Strip {
    computed: std::ops::Range<usize>,
    kept: std::ops::Range<usize>,
}

fn plan_strips(height: usize, budget_rows: usize, overlap: usize) -> Vec<Strip> {
    if height <= budget_rows {
        return vec![Strip {
            computed: 0..height,
            kept: 0..height,
        }];
    }
    let core = budget_rows.saturating_sub(2 * overlap).max(16);
    (0..height)
        .step_by(core)
        .map(|start| {
            let end = (start + core).min(height);
            Strip {
                computed: start.saturating_sub(overlap)..(end + overlap).min(height),
                kept: start..end,
            }
        })
        .collect()
}

/// One strip of rows to match.
struct StripProblem<'a> {
    images: &'a PreparedPair,
    config: &'a SgmConfig,
    rows: std::ops::Range<usize>,
    min_disparity: i32,
    levels: usize,
}

/// A row's state between the two passes.
enum RowSlot<'a> {
    /// Reached by neither pass yet: the row's share of the strip's parking volume.
    Free(&'a mut [u8]),
    /// The first pass's partial sums, waiting for the second.
    Partial(ParkedRow<'a>),
    /// Refined: disparity and confidence.
    Done(Vec<f32>, Vec<f32>),
    /// Momentarily taken out of the slot.
    Taken,
}

type RowResult = Option<(Vec<f32>, Vec<f32>)>;

/// One pass's partial sums of a row, compressed to half the bytes: per pixel the minimum
/// (`u16`) and every level's excess over it saturated at 255 (`u8`). Levels within 255 of
/// the minimum, the only ones that can win, are exact.
struct ParkedRow<'a> {
    minima: Vec<u16>,
    excess: &'a mut [u8],
}

impl<'a> ParkedRow<'a> {
    #[inline(always)]
    fn park(sums: &[u16], stride: usize, excess: &'a mut [u8]) -> Self {
        let mut minima = Vec::with_capacity(sums.len() / stride);
        for (pixel, out) in sums
            .chunks_exact(stride)
            .zip(excess.chunks_exact_mut(stride))
        {
            let minimum = pixel.iter().copied().min().unwrap_or(0);
            minima.push(minimum);
            for (o, &s) in out.iter_mut().zip(pixel) {
                *o = (s - minimum).min(255) as u8;
            }
        }
        Self { minima, excess }
    }

    /// Adds the parked sums to `sums`.
    #[inline(always)]
    fn add_to(&self, sums: &mut [u16], stride: usize) {
        for ((pixel, excess), &minimum) in sums
            .chunks_exact_mut(stride)
            .zip(self.excess.chunks_exact(stride))
            .zip(&self.minima)
        {
            for (s, &e) in pixel.iter_mut().zip(excess) {
                *s += e as u16 + minimum;
            }
        }
    }
}

/// A zeroed buffer for the parked sums of a strip. Fresh zero pages, advised to be huge
/// pages on Linux: the volume is touched once per match, and 4 KiB page faults on it cost
/// more than the arithmetic.
fn parking_volume(bytes: usize) -> Vec<u8> {
    let volume = vec![0u8; bytes];
    #[cfg(target_os = "linux")]
    {
        const HUGE_PAGE: usize = 2 << 20;
        let start = volume.as_ptr() as usize;
        let aligned = start.next_multiple_of(HUGE_PAGE);
        let end = start + volume.len();
        if end >= aligned + HUGE_PAGE {
            let len = (end - aligned) / HUGE_PAGE * HUGE_PAGE;
            // SAFETY: advice about pages inside our own live allocation; it does not change
            // their contents. Failure (e.g. no THP support) is harmless and ignored.
            unsafe {
                libc::madvise(aligned as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
            }
        }
    }
    volume
}

/// Matches the rows of one strip; the result per row of `problem.rows`.
fn match_strip(problem: &StripProblem<'_>, spare: &SpareVolume) -> Vec<RowResult> {
    let row_bytes = problem.images.width * problem.levels.next_multiple_of(LANES);
    let bytes = problem.rows.len() * row_bytes;
    // 64 bytes more, so that the rows can start on a cache line (streaming stores).
    let mut volume = spare.take(bytes + 64);
    let start = volume.as_ptr().align_offset(64).min(64);
    let rows = &mut volume[start..start + bytes];
    let results = match sweep::Kernel::detect(problem.config) {
        Some(kernel) => sweep::match_strip_in(problem, rows, row_bytes, kernel),
        None => match_strip_in(problem, rows, row_bytes),
    };
    spare.keep(volume);
    results
}

fn match_strip_in(
    problem: &StripProblem<'_>,
    volume: &mut [u8],
    row_bytes: usize,
) -> Vec<RowResult> {
    let slots: Vec<Mutex<RowSlot>> = volume
        .chunks_exact_mut(row_bytes.max(1))
        .take(problem.rows.len())
        .map(|row| Mutex::new(RowSlot::Free(row)))
        .collect();
    rayon::join(
        || aggregate_pass(problem, false, &slots),
        || aggregate_pass(problem, true, &slots),
    );
    slots
        .into_iter()
        .map(|slot| {
            match slot
                .into_inner()
                .unwrap_or_else(|poisoned| poisoned.into_inner())
            {
                RowSlot::Done(d, c) => Some((d, c)),
                _ => None,
            }
        })
        .collect()
}

fn aggregate_pass(problem: &StripProblem<'_>, backward: bool, slots: &[Mutex<RowSlot>]) {
    let narrow = problem.config.fits_u8_paths();
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vpopcntdq")
        {
            // SAFETY: the CPU supports the features this copy was compiled for.
            unsafe { aggregate_pass_avx512(problem, backward, slots, narrow) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            // SAFETY: as above.
            unsafe { aggregate_pass_avx2(problem, backward, slots, narrow) };
            return;
        }
    }
    if narrow {
        aggregate_pass_with::<u8, false>(problem, backward, slots);
    } else {
        aggregate_pass_with::<u16, false>(problem, backward, slots);
    }
}

/// The pass compiled for AVX-512 (vector popcount, wider auto-vectorised loops), with the
/// AVX2 path kernels.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx2,popcnt")]
unsafe fn aggregate_pass_avx512(
    problem: &StripProblem<'_>,
    backward: bool,
    slots: &[Mutex<RowSlot>],
    narrow: bool,
) {
    if narrow {
        aggregate_pass_with::<u8, true>(problem, backward, slots)
    } else {
        aggregate_pass_with::<u16, true>(problem, backward, slots)
    }
}

/// The pass compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn aggregate_pass_avx2(
    problem: &StripProblem<'_>,
    backward: bool,
    slots: &[Mutex<RowSlot>],
    narrow: bool,
) {
    if narrow {
        aggregate_pass_with::<u8, true>(problem, backward, slots)
    } else {
        aggregate_pass_with::<u16, true>(problem, backward, slots)
    }
}

/// Levels processed together by the aggregation (one 256-bit vector of `u8` path costs);
/// the level count is rounded up to a multiple (extra levels get the invalid cost and are
/// never chosen) so every loop runs on whole vectors without remainders or alias checks.
pub(crate) const LANES: usize = 32;

/// Element of the path cost vectors `L_r(p, ·)`: `u8` when `bits + P2` fits (every path
/// cost is at most `bits + P2` after the minimum subtraction), `u16` otherwise.
trait PathCost: Copy + Send + Sync + 'static {
    /// Padding around each vector: above any path cost, `PAD + P1` still representable
    /// (saturating in the SIMD kernels).
    const PAD: Self;
    const ZERO: Self;
    fn widen(self) -> u16;
    fn narrow(value: u16) -> Self;

    /// All `N` path steps of one pixel and their sum, in one AVX2 sweep over the levels.
    /// Returns each path's minimum.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn fused_step_avx2<const N: usize>(
        cost: &[u8],
        previous: &[&[Self]],
        previous_min: &[u16],
        p1: u16,
        p2: &[u16],
        out: &mut [&mut [Self]],
        sum: &mut [u16],
        minima_out: &mut [u16],
    );
}

impl PathCost for u8 {
    const PAD: u8 = u8::MAX;
    const ZERO: u8 = 0;
    #[inline(always)]
    fn widen(self) -> u16 {
        self as u16
    }
    #[inline(always)]
    fn narrow(value: u16) -> u8 {
        value as u8
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn fused_step_avx2<const N: usize>(
        cost: &[u8],
        previous: &[&[u8]],
        previous_min: &[u16],
        p1: u16,
        p2: &[u16],
        out: &mut [&mut [u8]],
        sum: &mut [u16],
        minima_out: &mut [u16],
    ) {
        // SAFETY: forwarded from the caller.
        unsafe {
            fused_step_u8_avx2::<N>(cost, previous, previous_min, p1, p2, out, sum, minima_out)
        }
    }
}

impl PathCost for u16 {
    const PAD: u16 = 0x7fff;
    const ZERO: u16 = 0;
    #[inline(always)]
    fn widen(self) -> u16 {
        self
    }
    #[inline(always)]
    fn narrow(value: u16) -> u16 {
        value
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn fused_step_avx2<const N: usize>(
        cost: &[u8],
        previous: &[&[u16]],
        previous_min: &[u16],
        p1: u16,
        p2: &[u16],
        out: &mut [&mut [u16]],
        sum: &mut [u16],
        minima_out: &mut [u16],
    ) {
        // SAFETY: forwarded from the caller.
        unsafe {
            fused_step_u16_avx2::<N>(cost, previous, previous_min, p1, p2, out, sum, minima_out)
        }
    }
}

/// `count` vectors of `levels` zeros, each between two pads.
fn padded_vectors<E: PathCost>(count: usize, levels: usize) -> Vec<E> {
    let mut v = vec![E::ZERO; count * (levels + 2)];
    for chunk in v.chunks_exact_mut(levels + 2) {
        chunk[0] = E::PAD;
        chunk[levels + 1] = E::PAD;
    }
    v
}

/// `min(L(q, d), L(q, d±1) + P1, min L(q) + P2) − min L(q)` for the padded vector `previous`
/// of neighbour `q` at level `k`.
#[inline(always)]
fn smoothed<E: PathCost>(previous: &[E], k: usize, previous_min: u16, p1: u16, p2: u16) -> u16 {
    let (below, same, above) = (
        previous[k].widen(),
        previous[k + 1].widen(),
        previous[k + 2].widen(),
    );
    same.min(below + p1).min(above + p1).min(previous_min + p2) - previous_min
}

/// One step of one path at one pixel: `L(p, d) = C(p, d) + min(L(p−r, d), L(p−r, d±1) + P1,
/// min L(p−r) + P2) − min L(p−r)`; adds `L` to `sum` (or stores it when `FIRST`).
/// `previous` and `out` are padded vectors; `cost.len()` is a multiple of [`LANES`].
/// Returns `min_d L(p, d)`.
#[inline(always)]
fn path_step<E: PathCost, const FIRST: bool>(
    cost: &[u8],
    previous: &[E],
    previous_min: u16,
    p1: u16,
    p2: u16,
    out: &mut [E],
    sum: &mut [u16],
) -> u16 {
    let levels = cost.len();
    let previous = &previous[..levels + 2];
    let out = &mut out[1..levels + 1];
    let sum = &mut sum[..levels];
    let mut minimum = u16::MAX;
    for k in 0..levels {
        let l = cost[k] as u16 + smoothed(previous, k, previous_min, p1, p2);
        out[k] = E::narrow(l);
        if FIRST {
            sum[k] = l;
        } else {
            sum[k] += l;
        }
        minimum = minimum.min(l);
    }
    minimum
}

/// One MGM step (Facciolo et al. 2015): the smoothed previous costs of the path's two
/// causal neighbours `a` (along the path) and `b` (across it) averaged,
/// `L(p, d) = C(p, d) + ⌊(S_a(d) + S_b(d)) / 2⌋` with `S` as in [`path_step`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn mgm_step<E: PathCost, const FIRST: bool>(
    cost: &[u8],
    (previous_a, min_a, p2_a): (&[E], u16, u16),
    (previous_b, min_b, p2_b): (&[E], u16, u16),
    p1: u16,
    out: &mut [E],
    sum: &mut [u16],
) -> u16 {
    let levels = cost.len();
    let (previous_a, previous_b) = (&previous_a[..levels + 2], &previous_b[..levels + 2]);
    let out = &mut out[1..levels + 1];
    let sum = &mut sum[..levels];
    let mut minimum = u16::MAX;
    for k in 0..levels {
        let a = smoothed(previous_a, k, min_a, p1, p2_a);
        let b = smoothed(previous_b, k, min_b, p1, p2_b);
        let l = cost[k] as u16 + (a + b) / 2;
        out[k] = E::narrow(l);
        if FIRST {
            sum[k] = l;
        } else {
            sum[k] += l;
        }
        minimum = minimum.min(l);
    }
    minimum
}

/// Horizontal minimum of 16 `u16` lanes.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
fn horizontal_min_u16(m: std::arch::x86_64::__m256i) -> u16 {
    use std::arch::x86_64::*;
    let halves = _mm_min_epu16(_mm256_castsi256_si128(m), _mm256_extracti128_si256::<1>(m));
    _mm_extract_epi16::<0>(_mm_minpos_epu16(halves)) as u16
}

/// [`PathCost::fused_step_avx2`] on `u16` path costs, 16 levels at a time: the cost loaded
/// once, the sum kept in a register. (The auto-vectorised loops carry alias checks and
/// remainder loops that cost more than the arithmetic.)
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn fused_step_u16_avx2<const N: usize>(
    cost: &[u8],
    previous: &[&[u16]],
    previous_min: &[u16],
    p1: u16,
    p2: &[u16],
    out: &mut [&mut [u16]],
    sum: &mut [u16],
    minima_out: &mut [u16],
) {
    use std::arch::x86_64::*;
    let levels = cost.len();
    assert!(
        levels.is_multiple_of(16)
            && previous.len() >= N
            && out.len() >= N
            && previous_min.len() >= N
            && p2.len() >= N
            && sum.len() >= levels
            && minima_out.len() >= N
            && previous[..N].iter().all(|p| p.len() >= levels + 2)
            && out[..N].iter().all(|o| o.len() >= levels + 2)
    );
    let p1 = _mm256_set1_epi16(p1 as i16);
    let jump: [__m256i; N] =
        std::array::from_fn(|i| _mm256_set1_epi16(previous_min[i].wrapping_add(p2[i]) as i16));
    let subtract: [__m256i; N] = std::array::from_fn(|i| _mm256_set1_epi16(previous_min[i] as i16));
    let mut minimum = [_mm256_set1_epi16(-1); N];
    let pp: [*const u16; N] = std::array::from_fn(|i| previous[i].as_ptr());
    let op: [*mut u16; N] = std::array::from_fn(|i| out[i].as_mut_ptr());
    let (sp, cp) = (sum.as_mut_ptr(), cost.as_ptr());
    let mut o = 0;
    while o < levels {
        // SAFETY: o + 16 ≤ levels and every slice was checked to hold levels (+ 2) entries.
        unsafe {
            let c = _mm256_cvtepu8_epi16(_mm_loadu_si128(cp.add(o) as *const __m128i));
            let mut s = _mm256_setzero_si256();
            for i in 0..N {
                let below = _mm256_loadu_si256(pp[i].add(o) as *const __m256i);
                let same = _mm256_loadu_si256(pp[i].add(o + 1) as *const __m256i);
                let above = _mm256_loadu_si256(pp[i].add(o + 2) as *const __m256i);
                let smooth = _mm256_min_epu16(
                    _mm256_min_epu16(same, jump[i]),
                    _mm256_min_epu16(_mm256_add_epi16(below, p1), _mm256_add_epi16(above, p1)),
                );
                let l = _mm256_sub_epi16(_mm256_add_epi16(c, smooth), subtract[i]);
                _mm256_storeu_si256(op[i].add(o + 1) as *mut __m256i, l);
                minimum[i] = _mm256_min_epu16(minimum[i], l);
                s = _mm256_add_epi16(s, l);
            }
            _mm256_storeu_si256(sp.add(o) as *mut __m256i, s);
        }
        o += 16;
    }
    for (m, out) in minimum.into_iter().zip(minima_out.iter_mut()) {
        *out = horizontal_min_u16(m);
    }
}

/// [`PathCost::fused_step_avx2`] on `u8` path costs, 32 levels at a time: twice the levels
/// per instruction of the `u16` kernel. Exact because every path cost, `P1`/`P2` jump and
/// pair of paths stays ≤ 2·(bits + P2) ≤ 254 ([`SgmConfig::fits_u8_paths`]); the pads
/// saturate. Sums are widened to `u16` a pair of paths at a time.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn fused_step_u8_avx2<const N: usize>(
    cost: &[u8],
    previous: &[&[u8]],
    previous_min: &[u16],
    p1: u16,
    p2: &[u16],
    out: &mut [&mut [u8]],
    sum: &mut [u16],
    minima_out: &mut [u16],
) {
    use std::arch::x86_64::*;
    let levels = cost.len();
    assert!(
        levels.is_multiple_of(32)
            && N.is_multiple_of(2)
            && previous.len() >= N
            && out.len() >= N
            && previous_min.len() >= N
            && p2.len() >= N
            && sum.len() >= levels
            && minima_out.len() >= N
            && previous[..N].iter().all(|p| p.len() >= levels + 2)
            && out[..N].iter().all(|o| o.len() >= levels + 2)
    );
    let p1 = _mm256_set1_epi8(p1 as u8 as i8);
    let jump: [__m256i; N] =
        std::array::from_fn(|i| _mm256_set1_epi8((previous_min[i] + p2[i]).min(255) as u8 as i8));
    let subtract: [__m256i; N] =
        std::array::from_fn(|i| _mm256_set1_epi8(previous_min[i].min(255) as u8 as i8));
    let mut minimum = [_mm256_set1_epi8(-1); N];
    let pp: [*const u8; N] = std::array::from_fn(|i| previous[i].as_ptr());
    let op: [*mut u8; N] = std::array::from_fn(|i| out[i].as_mut_ptr());
    let (sp, cp) = (sum.as_mut_ptr(), cost.as_ptr());
    let mut o = 0;
    while o < levels {
        // SAFETY: o + 32 ≤ levels and every slice was checked to hold levels (+ 2) entries.
        unsafe {
            let c = _mm256_loadu_si256(cp.add(o) as *const __m256i);
            let (mut low, mut high) = (_mm256_setzero_si256(), _mm256_setzero_si256());
            let mut pair = _mm256_setzero_si256();
            for i in 0..N {
                let below = _mm256_loadu_si256(pp[i].add(o) as *const __m256i);
                let same = _mm256_loadu_si256(pp[i].add(o + 1) as *const __m256i);
                let above = _mm256_loadu_si256(pp[i].add(o + 2) as *const __m256i);
                let smooth = _mm256_min_epu8(
                    _mm256_min_epu8(same, jump[i]),
                    _mm256_min_epu8(_mm256_adds_epu8(below, p1), _mm256_adds_epu8(above, p1)),
                );
                let l = _mm256_sub_epi8(_mm256_add_epi8(c, smooth), subtract[i]);
                _mm256_storeu_si256(op[i].add(o + 1) as *mut __m256i, l);
                minimum[i] = _mm256_min_epu8(minimum[i], l);
                if i % 2 == 0 {
                    pair = l;
                } else {
                    let two = _mm256_add_epi8(pair, l);
                    low = _mm256_add_epi16(low, _mm256_cvtepu8_epi16(_mm256_castsi256_si128(two)));
                    high = _mm256_add_epi16(
                        high,
                        _mm256_cvtepu8_epi16(_mm256_extracti128_si256::<1>(two)),
                    );
                }
            }
            _mm256_storeu_si256(sp.add(o) as *mut __m256i, low);
            _mm256_storeu_si256(sp.add(o + 16) as *mut __m256i, high);
        }
        o += 32;
    }
    let zero = _mm256_setzero_si256();
    for (m, out) in minimum.into_iter().zip(minima_out.iter_mut()) {
        let widened =
            _mm256_min_epu16(_mm256_unpacklo_epi8(m, zero), _mm256_unpackhi_epi8(m, zero));
        *out = horizontal_min_u16(widened);
    }
}

/// Where a path's previous pixel lies in a pass, in scan coordinates (the backward pass is
/// the image turned by 180°): `scan_offset` pixels along the scan order of the row,
/// `rows_back` rows back (0: the same row, visited just before).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PathGeometry {
    scan_offset: isize,
    rows_back: usize,
}

const fn geometry(scan_offset: isize, rows_back: usize) -> PathGeometry {
    PathGeometry {
        scan_offset,
        rows_back,
    }
}

/// The paths one pass aggregates (the other pass runs the same ones from the opposite side):
/// horizontal, vertical, the two diagonals, then the four knight moves of 16 paths.
fn pass_paths(paths: SgmPaths) -> &'static [PathGeometry] {
    const ALL: [PathGeometry; 8] = [
        geometry(-1, 0),
        geometry(0, 1),
        geometry(-1, 1),
        geometry(1, 1),
        geometry(-2, 1),
        geometry(2, 1),
        geometry(-1, 2),
        geometry(1, 2),
    ];
    match paths {
        SgmPaths::Four => &ALL[..2],
        SgmPaths::Eight => &ALL[..4],
        SgmPaths::Sixteen => &ALL[..8],
    }
}

/// MGM's second neighbour of each path (`p − r⊥`, chosen on the side already scanned):
/// the horizontal path also looks at the row above, the vertical one at its left neighbour,
/// each diagonal at the other diagonal neighbour of the row above.
fn mgm_partner(path: PathGeometry) -> PathGeometry {
    match (path.scan_offset, path.rows_back) {
        (-1, 0) => geometry(0, 1),
        (0, 1) => geometry(-1, 0),
        (offset, 1) => geometry(-offset, 1),
        _ => path,
    }
}

/// A path's vectors of the last `ring` rows (`ring · width` padded vectors, row `t` of the
/// pass at slot `t % ring`) and their minima.
struct PathRows<E> {
    vectors: Vec<E>,
    minima: Vec<u16>,
}

/// Index (into a path's ring of rows) of the previous pixel `at` of scan pixel `scan_x`,
/// given the ring slot's first index of the row `at.rows_back` back (`None` before the
/// strip's first rows); `None` outside the row.
#[inline(always)]
fn neighbour_index(
    at: PathGeometry,
    scan_x: usize,
    row_base: Option<usize>,
    width: usize,
) -> Option<usize> {
    let x = scan_x as isize + at.scan_offset;
    if x < 0 || x >= width as isize {
        return None;
    }
    row_base.map(|base| base + x as usize)
}

/// The padded vector starting at `start` of a path buffer split around the vector being
/// written (`before` it, and `after` it from index `after_start`).
fn vector_at<'s, E>(
    before: &'s [E],
    after: &'s [E],
    after_start: usize,
    start: usize,
    padded: usize,
) -> &'s [E] {
    if start + padded <= before.len() {
        &before[start..start + padded]
    } else {
        &after[start - after_start..start - after_start + padded]
    }
}

/// Most paths one pass aggregates.
const MAX_PASS_PATHS: usize = 8;

#[inline(always)]
fn aggregate_pass_with<E: PathCost, const AVX2: bool>(
    problem: &StripProblem<'_>,
    backward: bool,
    slots: &[Mutex<RowSlot>],
) {
    let images = problem.images;
    let config = problem.config;
    let width = images.width;
    let levels = problem.levels;
    let stride = levels.next_multiple_of(LANES);
    let padded = stride + 2;
    let geometries = pass_paths(config.paths);
    let mgm = config.mgm;
    let ring = 1 + geometries.iter().map(|g| g.rows_back).max().unwrap_or(1);
    let p1 = config.p1;
    let p2_lut = config.p2_by_intensity_step();
    let p2_at = |a: u8, b: u8| p2_lut[a.abs_diff(b) as usize];
    let invalid_cost = config.census_window.bits() as u8;

    let mut cost = vec![0u8; width * stride];
    let mut sums = vec![0u16; width * stride];
    let mut paths: Vec<PathRows<E>> = geometries
        .iter()
        .map(|_| PathRows {
            vectors: padded_vectors(ring * width, stride),
            minima: vec![0u16; ring * width],
        })
        .collect();
    let zero = padded_vectors::<E>(1, stride);
    let mut scratch = RowScratch::default();

    let rows = problem.rows.clone();
    let image_y = |step: usize| {
        if backward {
            rows.end - 1 - step
        } else {
            rows.start + step
        }
    };
    let image_x = |scan_x: usize| {
        if backward {
            width - 1 - scan_x
        } else {
            scan_x
        }
    };
    // Reference intensities in scan order, ring-indexed like the path minima.
    let mut intensity_ring = vec![0u8; ring * width];
    let partners: Vec<PathGeometry> = geometries.iter().map(|&g| mgm_partner(g)).collect();
    for step in 0..rows.len() {
        let y = image_y(step);
        let row = y * width..(y + 1) * width;
        cost_row(
            &images.reference_signatures[row.clone()],
            &images.reference_valid[row.clone()],
            &images.target_signatures[row.clone()],
            &images.target_valid[row.clone()],
            problem.min_disparity,
            levels,
            stride,
            invalid_cost,
            &mut cost,
        );
        let here_base = (step % ring) * width;
        for scan_x in 0..width {
            intensity_ring[here_base + scan_x] =
                images.reference_intensity[row.start + image_x(scan_x)];
        }
        let row_base = |at: PathGeometry| {
            (step >= at.rows_back).then(|| ((step - at.rows_back) % ring) * width)
        };
        let bases: Vec<Option<usize>> = geometries.iter().map(|&g| row_base(g)).collect();
        let partner_bases: Vec<Option<usize>> = partners.iter().map(|&g| row_base(g)).collect();
        for scan_x in 0..width {
            let x = image_x(scan_x);
            let here = here_base + scan_x;
            let here_intensity = intensity_ring[here];
            let out_range = here * padded..(here + 1) * padded;
            let c = &cost[x * stride..(x + 1) * stride];
            let sum = &mut sums[x * stride..(x + 1) * stride];
            let mut previous: [&[E]; MAX_PASS_PATHS] = [&zero[..]; MAX_PASS_PATHS];
            let mut previous_min = [0u16; MAX_PASS_PATHS];
            let mut p2 = [p1 + 1; MAX_PASS_PATHS];
            let mut partner: [(&[E], u16, u16); MAX_PASS_PATHS] =
                [(&zero[..], 0, p1 + 1); MAX_PASS_PATHS];
            let mut out: [&mut [E]; MAX_PASS_PATHS] = std::array::from_fn(|_| &mut [][..]);
            for (j, path) in paths.iter_mut().enumerate() {
                let minima = &path.minima;
                let (before, rest) = path.vectors.split_at_mut(out_range.start);
                let (out_slice, after) = rest.split_at_mut(padded);
                let (before, after): (&[E], &[E]) = (before, after);
                let previous_of = |index: usize| {
                    (
                        vector_at(before, after, out_range.end, index * padded, padded),
                        minima[index],
                        p2_at(here_intensity, intensity_ring[index]),
                    )
                };
                if let Some(index) = neighbour_index(geometries[j], scan_x, bases[j], width) {
                    (previous[j], previous_min[j], p2[j]) = previous_of(index);
                }
                if mgm {
                    partner[j] = match neighbour_index(partners[j], scan_x, partner_bases[j], width)
                    {
                        Some(index) => previous_of(index),
                        None => (previous[j], previous_min[j], p2[j]),
                    };
                }
                out[j] = out_slice;
            }
            let n = geometries.len();
            let new_minima = if mgm {
                let mut found = [0u16; MAX_PASS_PATHS];
                for j in 0..n {
                    let along = (previous[j], previous_min[j], p2[j]);
                    let out_j = &mut *out[j];
                    found[j] = if j == 0 {
                        mgm_step::<E, true>(c, along, partner[j], p1, out_j, sum)
                    } else {
                        mgm_step::<E, false>(c, along, partner[j], p1, out_j, sum)
                    };
                }
                found
            } else {
                fused_steps::<E, AVX2>(n, c, &previous, &previous_min, p1, &p2, &mut out, sum)
            };
            for (path, &minimum) in paths.iter_mut().zip(&new_minima) {
                path.minima[here] = minimum;
            }
        }

        let slot = &slots[y - rows.start];
        let parked = {
            let mut guard = slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            match std::mem::replace(&mut *guard, RowSlot::Taken) {
                RowSlot::Partial(other) => Some(other),
                RowSlot::Free(excess) => {
                    *guard = RowSlot::Partial(ParkedRow::park(&sums, stride, excess));
                    None
                }
                // Each pass visits a row once, so nothing else can be here.
                other => {
                    *guard = other;
                    None
                }
            }
        };
        if let Some(other) = parked {
            // This pass came second: the row is complete.
            other.add_to(&mut sums, stride);
            drop(other);
            let params = RowRefineParams {
                y,
                reference: &images.reference,
                target: &images.target,
                height: images.height,
                levels,
                stride,
                min_disparity: problem.min_disparity,
                reference_valid: &images.reference_valid[row.clone()],
                target_valid: &images.target_valid[row.clone()],
                uniqueness: config.uniqueness,
                lr_max_diff_px: config.lr_max_diff_px,
                subpixel: config.subpixel,
                sums_below_512: false,
            };
            let mut disparity = vec![f32::NAN; width];
            let mut confidence = vec![0.0f32; width];
            refine_row::<{ super::refine::PLAIN }>(
                &sums,
                &params,
                &mut scratch,
                &mut disparity,
                &mut confidence,
            );
            *slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner()) =
                RowSlot::Done(disparity, confidence);
        }
    }
}

/// The `n` (2, 4 or 8) path steps of one pixel, summed into `sum`; each path's new minimum.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fused_steps<E: PathCost, const AVX2: bool>(
    n: usize,
    cost: &[u8],
    previous: &[&[E]; MAX_PASS_PATHS],
    previous_min: &[u16; MAX_PASS_PATHS],
    p1: u16,
    p2: &[u16; MAX_PASS_PATHS],
    out: &mut [&mut [E]; MAX_PASS_PATHS],
    sum: &mut [u16],
) -> [u16; MAX_PASS_PATHS] {
    let mut found = [0u16; MAX_PASS_PATHS];
    #[cfg(target_arch = "x86_64")]
    if AVX2 {
        // SAFETY: AVX2 kernels are only requested after detection.
        unsafe {
            match n {
                2 => E::fused_step_avx2::<2>(
                    cost,
                    previous,
                    previous_min,
                    p1,
                    p2,
                    out,
                    sum,
                    &mut found,
                ),
                4 => E::fused_step_avx2::<4>(
                    cost,
                    previous,
                    previous_min,
                    p1,
                    p2,
                    out,
                    sum,
                    &mut found,
                ),
                _ => E::fused_step_avx2::<8>(
                    cost,
                    previous,
                    previous_min,
                    p1,
                    p2,
                    out,
                    sum,
                    &mut found,
                ),
            }
        }
        return found;
    }
    for j in 0..n {
        found[j] = if j == 0 {
            path_step::<E, true>(
                cost,
                previous[j],
                previous_min[j],
                p1,
                p2[j],
                &mut *out[j],
                sum,
            )
        } else {
            path_step::<E, false>(
                cost,
                previous[j],
                previous_min[j],
                p1,
                p2[j],
                &mut *out[j],
                sum,
            )
        };
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Which compiled aggregation a test runs.
    #[derive(Debug, Clone, Copy)]
    enum Kernel {
        PortableU16,
        PortableU8,
        Avx2U16,
        Avx2U8,
    }

    /// Runs both passes one after the other with the given kernels.
    fn strip_rows(problem: &StripProblem<'_>, kernel: Kernel) -> Vec<RowResult> {
        let row_bytes = problem.images.width * problem.levels.next_multiple_of(LANES);
        let mut volume = vec![0u8; problem.rows.len() * row_bytes];
        let slots: Vec<Mutex<RowSlot>> = volume
            .chunks_exact_mut(row_bytes)
            .map(|row| Mutex::new(RowSlot::Free(row)))
            .collect();
        for backward in [false, true] {
            match kernel {
                Kernel::PortableU16 => aggregate_pass_with::<u16, false>(problem, backward, &slots),
                Kernel::PortableU8 => aggregate_pass_with::<u8, false>(problem, backward, &slots),
                Kernel::Avx2U16 => aggregate_pass_with::<u16, true>(problem, backward, &slots),
                Kernel::Avx2U8 => aggregate_pass_with::<u8, true>(problem, backward, &slots),
            }
        }
        slots
            .into_iter()
            .map(|slot| match slot.into_inner().unwrap() {
                RowSlot::Done(d, c) => Some((d, c)),
                _ => None,
            })
            .collect()
    }

    /// Noise reference, the target shifted by +3 px, a masked column in the target.
    pub(super) fn shifted_noise_pair(w: usize, h: usize) -> RectifiedPair {
        let mut state = 7u32;
        let mut noise = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 24) as f32
        };
        let reference: Vec<f32> = (0..w * h).map(|_| noise()).collect();
        let target: Vec<f32> = (0..w * h)
            .map(|i| reference[(i / w) * w + ((i % w) + 3).min(w - 1)])
            .collect();
        let mut target_mask = Image::filled(w, h, true);
        for y in 0..h {
            *target_mask.get_mut(20, y) = false;
        }
        RectifiedPair {
            reference: Image::from_vec(w, h, reference).unwrap(),
            target: Image::from_vec(w, h, target).unwrap(),
            reference_mask: Image::filled(w, h, true),
            target_mask,
        }
    }

    fn result_bits(rows: &[RowResult]) -> Vec<u32> {
        rows.iter()
            .flat_map(|r| {
                let (d, c) = r.as_ref().unwrap();
                d.iter().chain(c).map(|v| v.to_bits()).collect::<Vec<_>>()
            })
            .collect()
    }

    #[test]
    fn every_kernel_gives_the_same_bits() {
        let (w, h) = (61, 23);
        let pair = shifted_noise_pair(w, h);
        let simd = cfg!(target_arch = "x86_64") && {
            #[cfg(target_arch = "x86_64")]
            let found = std::arch::is_x86_feature_detected!("avx2");
            #[cfg(not(target_arch = "x86_64"))]
            let found = false;
            found
        };
        if !simd {
            eprintln!("SKIP (SIMD part): no AVX2 on this CPU; comparing the portable kernels only");
        }
        let options = [
            (SgmPaths::Eight, false),
            (SgmPaths::Four, false),
            (SgmPaths::Sixteen, false),
            (SgmPaths::Eight, true),
            (SgmPaths::Four, true),
        ];
        for (paths, mgm) in options {
            let config = SgmConfig {
                paths,
                mgm,
                ..SgmConfig::default()
            };
            assert!(config.fits_u8_paths());
            let images = PreparedPair::new(&pair, &config, None);
            // 21 levels: padded to 32, exercising the padding too
            let problem = StripProblem {
                images: &images,
                config: &config,
                rows: 0..h,
                min_disparity: -10,
                levels: 21,
            };
            let reference = strip_rows(&problem, Kernel::PortableU16);
            let mut kernels = vec![Kernel::PortableU8];
            if simd {
                kernels.extend([Kernel::Avx2U16, Kernel::Avx2U8]);
            }
            for kernel in kernels {
                let other = strip_rows(&problem, kernel);
                assert_eq!(
                    result_bits(&reference),
                    result_bits(&other),
                    "{paths:?} mgm {mgm} {kernel:?}"
                );
            }
            let found = reference
                .iter()
                .flat_map(|r| r.as_ref().unwrap().0.clone())
                .filter(|d| (d - 3.0).abs() < 0.5)
                .count();
            assert!(
                found > w * h / 2,
                "{paths:?} mgm {mgm}: only {found} pixels at 3 px"
            );
        }
    }

    #[test]
    fn large_p2_uses_u16_paths_and_matches() {
        let (w, h) = (61, 23);
        let pair = shifted_noise_pair(w, h);
        let config = SgmConfig {
            p2: 400,
            ..SgmConfig::default()
        };
        assert!(!config.fits_u8_paths());
        let result = SgmMatcher::new(config)
            .match_pair(
                &pair,
                DisparityRange {
                    min_px: -10,
                    max_px: 10,
                },
            )
            .unwrap();
        let found = result
            .disparity_px
            .data
            .iter()
            .filter(|d| (*d - 3.0).abs() < 0.5)
            .count();
        assert!(found > w * h / 2, "only {found} pixels at 3 px");
    }

    #[test]
    fn mgm_with_sixteen_paths_is_refused() {
        let config = SgmConfig {
            paths: SgmPaths::Sixteen,
            mgm: true,
            ..SgmConfig::default()
        };
        assert!(config.validate().unwrap_err().contains("mgm"));
    }

    #[test]
    fn strips_cover_every_row_once_with_overlap() {
        let strips = plan_strips(1000, 300, 50);
        let mut covered = vec![0; 1000];
        for s in &strips {
            assert!(s.computed.start <= s.kept.start && s.kept.end <= s.computed.end);
            assert!(s.computed.len() <= 300);
            for y in s.kept.clone() {
                covered[y] += 1;
            }
        }
        assert!(covered.iter().all(|&c| c == 1));
        assert_eq!(plan_strips(200, 300, 50).len(), 1);
    }

    #[test]
    fn p2_shrinks_at_edges_but_stays_above_p1() {
        let config = SgmConfig::default();
        let lut = config.p2_by_intensity_step();
        assert_eq!(lut[0], config.p2);
        assert!(lut[16] < lut[0] && lut[16] > config.p1);
        assert_eq!(lut[255], config.p1 + 1);
        let constant = SgmConfig {
            p2_edge_epsilon: 0.0,
            ..SgmConfig::default()
        };
        assert!(constant
            .p2_by_intensity_step()
            .iter()
            .all(|&p| p == constant.p2));
    }

    #[test]
    fn path_step_follows_the_recurrence() {
        let cost = [3u8, 0, 5, 7];
        let mut previous = padded_vectors::<u16>(1, 4);
        previous[1..5].copy_from_slice(&[10, 4, 20, 30]);
        // padded to LANES levels, the extra ones at the invalid cost
        let mut cost_lanes = [24u8; LANES];
        cost_lanes[..4].copy_from_slice(&cost);
        let mut previous_lanes = padded_vectors::<u16>(1, LANES);
        previous_lanes[1..5].copy_from_slice(&previous[1..5]);
        previous_lanes[5..LANES + 1].fill(40);
        let (mut out_lanes, mut sum) = (padded_vectors::<u16>(1, LANES), [100u16; LANES]);
        let min = path_step::<u16, false>(
            &cost_lanes,
            &previous_lanes,
            4,
            2,
            9,
            &mut out_lanes,
            &mut sum,
        );
        let out = &out_lanes[..6];
        // k0: min(10, 4+2, 13) = 6 → 3+6−4 = 5; k1: min(4, …) = 4 → 0; k2: min(20, 6, 13) = 6
        // → 5+6−4 = 7; k3: min(30, 22, 13) = 13 → 7+13−4 = 16
        assert_eq!(&out[1..5], &[5, 0, 7, 16]);
        assert_eq!(&sum[..4], &[105, 100, 107, 116]);
        assert_eq!(min, 0);
        assert_eq!((out_lanes[0], out_lanes[LANES + 1]), (u16::PAD, u16::PAD));
    }
}
