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
//! is parked in a per-row slot by whichever pass reaches the row first; the second pass
//! adds its own, and refines the row at once (disparity, right-image winners for the
//! left-right check, confidence), then frees the parked buffer.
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

use super::census::{census_transform, cost_row, CensusWindow};
use super::refine::{refine_row, remove_speckles, RowRefineParams, RowScratch, Subpixel};
use super::{validate_input, DisparityMap, DisparityRange, MatchError, Matcher, RectifiedPair};
use crate::image::Image;

/// Aggregation paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SgmPaths {
    /// Horizontal and vertical.
    Four,
    /// Horizontal, vertical and both diagonals.
    Eight,
}

/// Parameters of the SGM matcher. Costs are Hamming distances of census signatures
/// (`0..=bits`, 24 for the default 5×5 window); P1 and P2 are in the same units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SgmConfig {
    pub census_window: CensusWindow,
    pub paths: SgmPaths,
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
            p1: 6,
            p2: 48,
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
        if self.max_volume_mib == 0 {
            return Err("max_volume_mib = 0: need room for at least one strip".into());
        }
        Ok(())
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
}

impl SgmMatcher {
    pub fn new(config: SgmConfig) -> Self {
        Self { config }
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
        let mut disparity = Image::filled(width, height, f32::NAN);
        let mut confidence = Image::filled(width, height, 0.0f32);
        if width == 0 || height == 0 {
            return Ok(DisparityMap {
                disparity_px: disparity,
                confidence,
            });
        }
        let images = PreparedPair::new(pair, &self.config);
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
        for strip in &strips {
            let problem = StripProblem {
                images: &images,
                config: &self.config,
                rows: strip.computed.clone(),
                min_disparity: range.min_px,
                levels,
            };
            let rows = match_strip(&problem);
            for (y, row) in strip.computed.clone().zip(rows) {
                if strip.kept.contains(&y) {
                    if let Some((d, c)) = row {
                        disparity.data[y * width..(y + 1) * width].copy_from_slice(&d);
                        confidence.data[y * width..(y + 1) * width].copy_from_slice(&c);
                    }
                }
            }
        }
        remove_speckles(
            &mut disparity.data,
            &mut confidence.data,
            width,
            height,
            self.config.speckle_min_region_px,
            self.config.speckle_max_step_px,
        );
        Ok(DisparityMap {
            disparity_px: disparity,
            confidence,
        })
    }
}

/// Census signatures, validity and normalised intensity of both images.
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
    fn new(pair: &RectifiedPair, config: &SgmConfig) -> Self {
        let (width, height) = (pair.reference.width, pair.reference.height);
        let valid = |pixels: &[f32], mask: &[bool]| -> Vec<bool> {
            pixels
                .iter()
                .zip(mask)
                .map(|(p, &m)| m && p.is_finite())
                .collect()
        };
        let reference_valid = valid(&pair.reference.data, &pair.reference_mask.data);
        let target_valid = valid(&pair.target.data, &pair.target_mask.data);
        let masked = |pixels: &[f32], valid: &[bool]| -> Vec<f32> {
            pixels
                .iter()
                .zip(valid)
                .map(|(&p, &v)| if v { p } else { f32::NAN })
                .collect()
        };
        let reference = masked(&pair.reference.data, &reference_valid);
        let target = masked(&pair.target.data, &target_valid);
        let window = config.census_window;
        let (reference_signatures, target_signatures) = rayon::join(
            || census_transform(&reference, width, height, window),
            || census_transform(&target, width, height, window),
        );
        let reference_intensity = normalised_intensity(&reference);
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

/// `pixels` (NaN invalid) mapped linearly from their 1st–99th percentile to 0–255.
fn normalised_intensity(pixels: &[f32]) -> Vec<u8> {
    let step = (pixels.len() / 100_000).max(1);
    let mut sample: Vec<f32> = pixels
        .iter()
        .step_by(step)
        .copied()
        .filter(|p| p.is_finite())
        .collect();
    if sample.is_empty() {
        return vec![0; pixels.len()];
    }
    sample.sort_unstable_by(f32::total_cmp);
    let low = sample[sample.len() / 100];
    let high = sample[(sample.len() * 99) / 100];
    let scale = if high > low {
        255.0 / (high - low)
    } else {
        1.0
    };
    pixels
        .iter()
        .map(|&p| {
            if p.is_finite() {
                ((p - low) * scale).clamp(0.0, 255.0) as u8
            } else {
                0
            }
        })
        .collect()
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
enum RowSlot {
    Empty,
    /// The first pass's partial sums, waiting for the second.
    Partial(ParkedRow),
    /// Refined: disparity and confidence.
    Done(Vec<f32>, Vec<f32>),
}

type RowResult = Option<(Vec<f32>, Vec<f32>)>;

/// One pass's partial sums of a row, compressed to half the bytes: per pixel the minimum
/// (`u16`) and every level's excess over it saturated at 255 (`u8`). Levels within 255 of
/// the minimum, the only ones that can win, are exact.
#[derive(Default)]
struct ParkedRow {
    minima: Vec<u16>,
    excess: Vec<u8>,
}

impl ParkedRow {
    #[inline(always)]
    fn park(&mut self, sums: &[u16], stride: usize) {
        self.minima.clear();
        self.excess.clear();
        self.excess.reserve(sums.len());
        let out = &mut self.excess.spare_capacity_mut()[..sums.len()];
        for (pixel, out) in sums.chunks_exact(stride).zip(out.chunks_exact_mut(stride)) {
            let minimum = pixel.iter().copied().min().unwrap_or(0);
            self.minima.push(minimum);
            for (o, &s) in out.iter_mut().zip(pixel) {
                o.write((s - minimum).min(255) as u8);
            }
        }
        // SAFETY: the loop above wrote all sums.len() entries (chunks cover the whole row,
        // whose length is a multiple of stride).
        unsafe { self.excess.set_len(sums.len()) };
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

/// Matches the rows of one strip; the result per row of `problem.rows`.
fn match_strip(problem: &StripProblem<'_>) -> Vec<RowResult> {
    let slots: Vec<Mutex<RowSlot>> = problem
        .rows
        .clone()
        .map(|_| Mutex::new(RowSlot::Empty))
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
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vpopcntdq")
        {
            // SAFETY: the CPU supports the features this copy was compiled for.
            unsafe { aggregate_pass_avx512(problem, backward, slots) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            // SAFETY: as above.
            unsafe { aggregate_pass_avx2(problem, backward, slots) };
            return;
        }
    }
    aggregate_pass_portable::<false>(problem, backward, slots);
}

/// The portable code compiled for AVX-512 (32 `u16` lanes, vector popcount).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx2,popcnt")]
unsafe fn aggregate_pass_avx512(
    problem: &StripProblem<'_>,
    backward: bool,
    slots: &[Mutex<RowSlot>],
) {
    aggregate_pass_portable::<true>(problem, backward, slots)
}

/// The portable code compiled for AVX2 (16 `u16` lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn aggregate_pass_avx2(
    problem: &StripProblem<'_>,
    backward: bool,
    slots: &[Mutex<RowSlot>],
) {
    aggregate_pass_portable::<true>(problem, backward, slots)
}

/// Padding value around each path vector: larger than any aggregated cost, small enough
/// that adding P1 cannot overflow.
const PAD: u16 = 0x7fff;

/// `count` vectors of `levels` zeros, each between two pads.
fn padded_vectors(count: usize, levels: usize) -> Vec<u16> {
    let mut v = vec![0u16; count * (levels + 2)];
    for chunk in v.chunks_exact_mut(levels + 2) {
        chunk[0] = PAD;
        chunk[levels + 1] = PAD;
    }
    v
}

/// Levels processed together by the aggregation (one 256-bit vector of `u16`); the level
/// count is rounded up to a multiple (extra levels get the invalid cost and are never
/// chosen) so every loop runs on whole vectors without remainders or alias checks.
pub(crate) const LANES: usize = 16;

/// One step of one path at one pixel: `L(p, d) = C(p, d) + min(L(p−r, d), L(p−r, d±1) + P1,
/// min L(p−r) + P2) − min L(p−r)`; adds `L` to `sum` (or stores it when `FIRST`).
/// `previous` and `out` are padded vectors; `cost.len()` is a multiple of [`LANES`].
/// Returns `min_d L(p, d)`.
#[inline(always)]
fn path_step<const FIRST: bool>(
    cost: &[u8],
    previous: &[u16],
    previous_min: u16,
    p1: u16,
    p2: u16,
    out: &mut [u16],
    sum: &mut [u16],
) -> u16 {
    let levels = cost.len();
    let below = &previous[..levels];
    let same = &previous[1..levels + 1];
    let above = &previous[2..levels + 2];
    let out = &mut out[1..levels + 1];
    let sum = &mut sum[..levels];
    let jump = previous_min + p2;
    let mut minimum = u16::MAX;
    for k in 0..levels {
        let smooth = same[k].min(below[k] + p1).min(above[k] + p1).min(jump);
        let l = cost[k] as u16 + smooth - previous_min;
        out[k] = l;
        if FIRST {
            sum[k] = l;
        } else {
            sum[k] += l;
        }
        minimum = minimum.min(l);
    }
    minimum
}

/// [`path_step`] with AVX2 intrinsics, 16 levels at a time (the auto-vectorised loop
/// carries alias checks and remainder loops that cost more than the arithmetic).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn path_step_avx2<const FIRST: bool>(
    cost: &[u8],
    previous: &[u16],
    previous_min: u16,
    p1: u16,
    p2: u16,
    out: &mut [u16],
    sum: &mut [u16],
) -> u16 {
    use std::arch::x86_64::*;
    let levels = cost.len();
    assert!(
        levels % LANES == 0
            && previous.len() >= levels + 2
            && out.len() >= levels + 2
            && sum.len() >= levels
    );
    let p1 = _mm256_set1_epi16(p1 as i16);
    let jump = _mm256_set1_epi16(previous_min.wrapping_add(p2) as i16);
    let subtract = _mm256_set1_epi16(previous_min as i16);
    let mut minimum = _mm256_set1_epi16(-1);
    let (pp, op, sp, cp) = (
        previous.as_ptr(),
        out.as_mut_ptr(),
        sum.as_mut_ptr(),
        cost.as_ptr(),
    );
    let mut o = 0;
    while o < levels {
        // SAFETY: o + 16 ≤ levels and the slices were checked to hold levels + 2 entries.
        unsafe {
            let below = _mm256_loadu_si256(pp.add(o) as *const __m256i);
            let same = _mm256_loadu_si256(pp.add(o + 1) as *const __m256i);
            let above = _mm256_loadu_si256(pp.add(o + 2) as *const __m256i);
            let c = _mm256_cvtepu8_epi16(_mm_loadu_si128(cp.add(o) as *const __m128i));
            let smooth = _mm256_min_epu16(
                _mm256_min_epu16(same, jump),
                _mm256_min_epu16(_mm256_add_epi16(below, p1), _mm256_add_epi16(above, p1)),
            );
            let l = _mm256_sub_epi16(_mm256_add_epi16(c, smooth), subtract);
            _mm256_storeu_si256(op.add(o + 1) as *mut __m256i, l);
            let s = if FIRST {
                l
            } else {
                _mm256_add_epi16(_mm256_loadu_si256(sp.add(o) as *const __m256i), l)
            };
            _mm256_storeu_si256(sp.add(o) as *mut __m256i, s);
            minimum = _mm256_min_epu16(minimum, l);
        }
        o += LANES;
    }
    let halves = _mm_min_epu16(
        _mm256_castsi256_si128(minimum),
        _mm256_extracti128_si256::<1>(minimum),
    );
    _mm_extract_epi16::<0>(_mm_minpos_epu16(halves)) as u16
}

/// [`path_step`], through AVX2 intrinsics when `AVX2` (only set where the CPU has it).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn path_step_dispatch<const FIRST: bool, const AVX2: bool>(
    cost: &[u8],
    previous: &[u16],
    previous_min: u16,
    p1: u16,
    p2: u16,
    out: &mut [u16],
    sum: &mut [u16],
) -> u16 {
    #[cfg(target_arch = "x86_64")]
    if AVX2 {
        // SAFETY: AVX2 is only requested by the passes compiled for it after detection.
        return unsafe { path_step_avx2::<FIRST>(cost, previous, previous_min, p1, p2, out, sum) };
    }
    path_step::<FIRST>(cost, previous, previous_min, p1, p2, out, sum)
}

#[inline(always)]
fn aggregate_pass_portable<const AVX2: bool>(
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
    let diagonals = config.paths == SgmPaths::Eight;
    let p1 = config.p1;
    let p2_lut = config.p2_by_intensity_step();
    let p2_at = |a: u8, b: u8| p2_lut[a.abs_diff(b) as usize];
    let invalid_cost = config.census_window.bits() as u8;

    let mut cost = vec![0u8; width * stride];
    let mut sums = vec![0u16; width * stride];
    let mut spare: Option<ParkedRow> = None;
    let path_rows = |enabled: bool| {
        if enabled {
            padded_vectors(width, stride)
        } else {
            Vec::new()
        }
    };
    // Vertical path and the two diagonals (from x−1 and x+1 of the previous row).
    let (mut vertical, mut vertical_next) = (path_rows(true), path_rows(true));
    let (mut from_minus, mut from_minus_next) = (path_rows(diagonals), path_rows(diagonals));
    let (mut from_plus, mut from_plus_next) = (path_rows(diagonals), path_rows(diagonals));
    let mut minima = vec![[0u16; 3]; width];
    let mut minima_next = vec![[0u16; 3]; width];
    let (mut horizontal, mut horizontal_next) =
        (padded_vectors(1, stride), padded_vectors(1, stride));
    let zero = padded_vectors(1, stride);
    let mut scratch = RowScratch::default();

    let rows = problem.rows.clone();
    for step in 0..rows.len() {
        let (y, y_previous) = if backward {
            let y = rows.end - 1 - step;
            (y, if step == 0 { y } else { y + 1 })
        } else {
            let y = rows.start + step;
            (y, if step == 0 { y } else { y - 1 })
        };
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
        let intensity = &images.reference_intensity[row.clone()];
        let intensity_previous =
            &images.reference_intensity[y_previous * width..(y_previous + 1) * width];

        horizontal.copy_from_slice(&zero);
        let mut horizontal_min = 0u16;
        for i in 0..width {
            let x = if backward { width - 1 - i } else { i };
            let x_before = if i == 0 {
                x
            } else if backward {
                x + 1
            } else {
                x - 1
            };
            let c = &cost[x * stride..(x + 1) * stride];
            let sum = &mut sums[x * stride..(x + 1) * stride];
            let p2 = p2_at(intensity[x], intensity[x_before]);
            horizontal_min = path_step_dispatch::<true, AVX2>(
                c,
                &horizontal,
                horizontal_min,
                p1,
                p2,
                &mut horizontal_next,
                sum,
            );
            std::mem::swap(&mut horizontal, &mut horizontal_next);

            let here = x * padded..(x + 1) * padded;
            let p2 = p2_at(intensity[x], intensity_previous[x]);
            minima_next[x][0] = path_step_dispatch::<false, AVX2>(
                c,
                &vertical[here.clone()],
                minima[x][0],
                p1,
                p2,
                &mut vertical_next[here.clone()],
                sum,
            );
            if diagonals {
                let (previous, previous_min, p2) = if x > 0 {
                    (
                        &from_minus[here.start - padded..here.start],
                        minima[x - 1][1],
                        p2_at(intensity[x], intensity_previous[x - 1]),
                    )
                } else {
                    (&zero[..], 0, p1 + 1)
                };
                minima_next[x][1] = path_step_dispatch::<false, AVX2>(
                    c,
                    previous,
                    previous_min,
                    p1,
                    p2,
                    &mut from_minus_next[here.clone()],
                    sum,
                );
                let (previous, previous_min, p2) = if x + 1 < width {
                    (
                        &from_plus[here.end..here.end + padded],
                        minima[x + 1][2],
                        p2_at(intensity[x], intensity_previous[x + 1]),
                    )
                } else {
                    (&zero[..], 0, p1 + 1)
                };
                minima_next[x][2] = path_step_dispatch::<false, AVX2>(
                    c,
                    previous,
                    previous_min,
                    p1,
                    p2,
                    &mut from_plus_next[here.clone()],
                    sum,
                );
            }
        }
        std::mem::swap(&mut vertical, &mut vertical_next);
        std::mem::swap(&mut from_minus, &mut from_minus_next);
        std::mem::swap(&mut from_plus, &mut from_plus_next);
        std::mem::swap(&mut minima, &mut minima_next);

        let slot = &slots[y - rows.start];
        let parked = {
            let mut guard = slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            match std::mem::replace(&mut *guard, RowSlot::Empty) {
                RowSlot::Partial(other) => Some(other),
                _ => {
                    let mut parked = spare.take().unwrap_or_default();
                    parked.park(&sums, stride);
                    *guard = RowSlot::Partial(parked);
                    None
                }
            }
        };
        if let Some(other) = parked {
            // This pass came second: the row is complete.
            other.add_to(&mut sums, stride);
            spare = Some(other);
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
            };
            let mut disparity = vec![f32::NAN; width];
            let mut confidence = vec![0.0f32; width];
            refine_row(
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let mut previous = padded_vectors(1, 4);
        previous[1..5].copy_from_slice(&[10, 4, 20, 30]);
        // padded to LANES levels, the extra ones at the invalid cost
        let mut cost_lanes = [24u8; LANES];
        cost_lanes[..4].copy_from_slice(&cost);
        let mut previous_lanes = padded_vectors(1, LANES);
        previous_lanes[1..5].copy_from_slice(&previous[1..5]);
        previous_lanes[5..LANES + 1].fill(40);
        let (mut out_lanes, mut sum) = (padded_vectors(1, LANES), [100u16; LANES]);
        let min = path_step::<false>(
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
        assert_eq!((out_lanes[0], out_lanes[LANES + 1]), (PAD, PAD));
    }
}
