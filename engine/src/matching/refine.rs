//! From aggregated costs to a disparity map: winner-take-all with a uniqueness test,
//! sub-pixel interpolation, the left-right consistency check, a confidence per pixel,
//! and removal of small disparity regions (speckles).

use serde::{Deserialize, Serialize};

#[cfg(target_arch = "x86_64")]
mod avx2;

/// The instructions [`refine_row`]'s kernels use (a const parameter): plain loops, AVX2,
/// AVX-512.
pub(crate) const PLAIN: u8 = 0;
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) const AVX2: u8 = 1;
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) const AVX512: u8 = 2;

/// How the winning integer disparity is refined to sub-pixel precision from the aggregated
/// costs of its two neighbours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Subpixel {
    /// Integer disparities.
    Off,
    /// Parabola through the three costs.
    Parabola,
    /// Equiangular ("V") fit: two lines of opposite slope; less pixel-locking than the
    /// parabola on census costs.
    Equiangular,
    /// The equiangular estimate refined by one Gauss–Newton step on the zero-mean intensity
    /// difference over a 5×3 window (target linearly interpolated). Census and aggregated
    /// costs lock disparities towards whole pixels; the intensities do not.
    Gradient,
}

/// Half width and half height of the window of [`Subpixel::Gradient`].
const GRADIENT_HALF_WINDOW: (usize, usize) = (2, 1);

/// A margin `(second − best) / second` at or above this gives full confidence.
const FULL_CONFIDENCE_MARGIN: f32 = 0.25;

/// What the row refinement needs to know besides the costs.
pub(crate) struct RowRefineParams<'a> {
    /// Row refined, and both whole images (NaN invalid) for [`Subpixel::Gradient`].
    pub y: usize,
    pub reference: &'a [f32],
    pub target: &'a [f32],
    pub height: usize,
    pub levels: usize,
    /// Entries per pixel in the cost rows (`≥ levels`).
    pub stride: usize,
    pub min_disparity: i32,
    pub reference_valid: &'a [bool],
    pub target_valid: &'a [bool],
    pub uniqueness: f32,
    pub lr_max_diff_px: Option<u32>,
    pub subpixel: Subpixel,
    /// Every sum is below 512 (the fast sweep's: two saturated bytes), which narrower
    /// kernels use.
    pub sums_below_512: bool,
}

/// Scratch buffers reused from row to row (right-image winner-take-all).
#[derive(Default)]
pub(crate) struct RowScratch {
    right_best: Vec<u16>,
    right_level: Vec<u16>,
    /// `0, 1, 2, …`: the level numbers, zipped with the costs so the update vectorises.
    level_numbers: Vec<u16>,
    /// The row's matched pixels, for the gradient step.
    matched: Vec<u32>,
    /// Per pixel: best level, its cost, the second minimum.
    minima: Vec<(usize, u16, u16)>,
    /// AVX2: the target pixels' running minima (`cost << 16 | level`) and the level tags.
    right_packed: Vec<u32>,
    level_tags: Vec<u32>,
    /// The same as `cost << 7 | level` in `u16` (sums below 512, at most 128 levels).
    right_narrow: Vec<u16>,
    narrow_tags: Vec<u16>,
}

/// Disparity and confidence of one reference row from its aggregated costs
/// `sums[x·stride + k]` (disparity `min_disparity + k`).
///
/// `ISA`: the winner-take-all and the gradient step run [`AVX2`] or [`AVX512`] kernels (the
/// caller must have checked AVX2, or AVX-512F/BW/VL); same results as the plain loops, bit
/// for bit.
#[inline(always)]
pub(crate) fn refine_row<const ISA: u8>(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    disparity_out: &mut [f32],
    confidence_out: &mut [f32],
) {
    let levels = params.levels;
    let width = disparity_out.len();
    // The last 32 levels of a pixel: which are padding (`stride` is a multiple of 32 where
    // it is used).
    #[cfg(target_arch = "x86_64")]
    let padding: [u16; 32] = std::array::from_fn(|i| {
        if params.stride + i < 32 + levels {
            0
        } else {
            avx2::NO_SUM
        }
    });
    // Both winner-take-alls in one pass where the fast sweep's sums allow it.
    #[cfg(target_arch = "x86_64")]
    let both = ISA == AVX2
        && params.lr_max_diff_px.is_some()
        && params.sums_below_512
        // SAFETY: the caller checked AVX2 and vouches for the sums.
        && unsafe { avx2::winners_narrow(sums, params, scratch, width, &padding) };
    #[cfg(not(target_arch = "x86_64"))]
    let both = false;
    if params.lr_max_diff_px.is_some() && !both {
        #[cfg(target_arch = "x86_64")]
        let done = match ISA {
            // SAFETY: the caller of `refine_row::<ISA>` checked the CPU features.
            AVX512 => unsafe { right_winners_avx512(sums, params, scratch, width) },
            AVX2 if params.sums_below_512
                && params.stride.is_multiple_of(16)
                && params.stride <= 128 =>
            {
                // SAFETY: as above; the caller vouches for the sums.
                unsafe { avx2::right_winners_narrow(sums, params, scratch, width) };
                true
            }
            AVX2 if params.stride.is_multiple_of(8) => {
                // SAFETY: as above.
                unsafe { avx2::right_winners(sums, params, scratch, width) };
                true
            }
            _ => false,
        };
        #[cfg(not(target_arch = "x86_64"))]
        let done = false;
        if !done {
            right_winners(sums, params, scratch, width);
        }
    }
    scratch.matched.clear();
    // The winner-take-all of every pixel first, in a loop without the decisions' branches.
    let unfound = if both { 0..0 } else { 0..width };
    if !both {
        scratch.minima.clear();
    }
    for x in unfound {
        let costs = &sums[x * params.stride..x * params.stride + levels];
        #[cfg(target_arch = "x86_64")]
        let found = if ISA == AVX512 {
            // SAFETY: the caller checked the CPU features; `sums` holds `stride` entries
            // per pixel, a multiple of 32.
            unsafe { minima_avx512(&sums[x * params.stride..(x + 1) * params.stride], levels) }
        } else if ISA == AVX2 && params.sums_below_512 && params.stride.is_multiple_of(32) {
            // SAFETY: the caller checked AVX2 and vouches for the sums.
            unsafe { avx2::winner(&sums[x * params.stride..(x + 1) * params.stride], &padding) }
        } else if ISA == AVX2 && params.stride.is_multiple_of(16) {
            // SAFETY: as above.
            unsafe { avx2::minima(&sums[x * params.stride..(x + 1) * params.stride], levels) }
        } else {
            let (best_level, best) = first_minimum(costs);
            (best_level, best, second_minimum(costs, best_level))
        };
        #[cfg(not(target_arch = "x86_64"))]
        let found = {
            let (best_level, best) = first_minimum(costs);
            (best_level, best, second_minimum(costs, best_level))
        };
        scratch.minima.push(found);
    }
    for x in 0..width {
        disparity_out[x] = f32::NAN;
        confidence_out[x] = 0.0;
        if !params.reference_valid[x] {
            continue;
        }
        let costs = &sums[x * params.stride..x * params.stride + levels];
        let (best_level, best, second) = scratch.minima[x];
        let u = x as i64 - params.min_disparity as i64 - best_level as i64;
        if u < 0 || u >= width as i64 || !params.target_valid[u as usize] {
            continue;
        }
        let margin = if second == u16::MAX {
            1.0 // a single level: nothing competes
        } else {
            (second as f32 - best as f32) / (second as f32).max(1.0)
        };
        if margin < params.uniqueness {
            continue;
        }
        let mut lr_factor = 1.0;
        if let Some(max_diff) = params.lr_max_diff_px {
            let right_level = scratch.right_level[width - 1 - u as usize];
            let diff = (right_level as i64 - best_level as i64).unsigned_abs();
            if diff > max_diff as u64 {
                continue;
            }
            lr_factor = 1.0 - diff as f32 / (max_diff as f32 + 1.0);
        }
        let offset = subpixel_offset(costs, best_level, params.subpixel);
        disparity_out[x] = (params.min_disparity as i64 + best_level as i64) as f32 + offset;
        confidence_out[x] = (margin / FULL_CONFIDENCE_MARGIN).min(1.0) * lr_factor;
        scratch.matched.push(x as u32);
    }
    // The gradient steps in a loop of their own: no branches of the search between them,
    // so that consecutive steps overlap.
    if params.subpixel == Subpixel::Gradient {
        #[cfg(target_arch = "x86_64")]
        if ISA != PLAIN && params.height * width < i32::MAX as usize {
            // SAFETY: the caller of `refine_row::<ISA>` checked the CPU features.
            unsafe {
                if ISA == AVX512 {
                    gradient_steps_avx512(params, width, &scratch.matched, disparity_out);
                } else {
                    avx2::gradient_steps(params, width, &scratch.matched, disparity_out);
                }
            }
            return;
        }
        for &x in &scratch.matched {
            let x = x as usize;
            disparity_out[x] = gradient_step(params, width, x, disparity_out[x]);
        }
    }
}

/// Winner-take-all for the target image from the same costs: target pixel `u` is matched
/// by reference pixel `x = u + d`. Stored by reversed index `width − 1 − u`, so that one
/// reference pixel's levels map to a contiguous, increasing run (vectorisable).
#[inline(always)]
fn right_winners(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    width: usize,
) {
    let levels = params.levels;
    scratch.right_best.clear();
    scratch.right_best.resize(width, u16::MAX);
    scratch.right_level.clear();
    scratch.right_level.resize(width, 0);
    if scratch.level_numbers.len() < levels {
        scratch.level_numbers = (0..levels as u16).collect();
    }
    for x in 0..width {
        if !params.reference_valid[x] {
            continue;
        }
        let u0 = x as i64 - params.min_disparity as i64;
        let k_lo = (u0 - width as i64 + 1).clamp(0, levels as i64) as usize;
        let k_hi = (u0 + 1).clamp(0, levels as i64) as usize;
        if k_hi <= k_lo {
            continue;
        }
        let r0 = (width as i64 - 1 - u0 + k_lo as i64) as usize;
        let n = k_hi - k_lo;
        let costs = &sums[x * params.stride + k_lo..x * params.stride + k_hi];
        let best = &mut scratch.right_best[r0..r0 + n];
        let level = &mut scratch.right_level[r0..r0 + n];
        let numbers = &scratch.level_numbers[k_lo..k_hi];
        for (((b, l), &c), &k) in best
            .iter_mut()
            .zip(level.iter_mut())
            .zip(costs)
            .zip(numbers)
        {
            let better = c < *b;
            *b = if better { c } else { *b };
            *l = if better { k } else { *l };
        }
    }
}

/// [`right_winners`]' levels (`scratch.right_level`, the same values wherever a valid
/// reference pixel matches) with the target pixels' running minima kept in registers:
/// a window of `stride` entries, entry `j` at reference pixel `x` for reversed target index
/// `width − 1 − x + min_disparity + j`, holding `cost << 16 | level` (one `min` keeps the
/// smaller cost, then the smaller level, as the scalar loop's first strict minimum does),
/// shifted by one entry from pixel to pixel; the entry leaving it is final. Target indices
/// outside the row are computed and dropped. Returns `false` (nothing done) for strides
/// other than 32, 64, 96 and 128.
///
/// # Safety
/// The CPU must support AVX-512F and AVX-512BW.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx2")]
unsafe fn right_winners_avx512(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    width: usize,
) -> bool {
    // SAFETY: forwarded.
    unsafe {
        match params.stride {
            32 => right_winners_window::<2>(sums, params, scratch, width),
            64 => right_winners_window::<4>(sums, params, scratch, width),
            96 => right_winners_window::<6>(sums, params, scratch, width),
            128 => right_winners_window::<8>(sums, params, scratch, width),
            _ => return false,
        }
    }
    true
}

/// [`right_winners_avx512`] with a window of `V` vectors of 16 entries (`stride = 16·V`).
///
/// # Safety
/// As [`right_winners_avx512`].
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx2")]
unsafe fn right_winners_window<const V: usize>(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    width: usize,
) {
    use std::arch::x86_64::*;
    let stride = 16 * V;
    let levels = params.levels;
    assert!(params.stride == stride && levels <= stride && sums.len() >= width * stride);
    scratch.right_level.clear();
    scratch.right_level.resize(width, 0);
    let none = _mm512_set1_epi32(-1);
    // cost << 16 | level for the real levels, all ones (never smaller) for the padding.
    let level: [__m512i; V] = std::array::from_fn(|v| {
        let lanes = _mm512_add_epi32(
            _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0),
            _mm512_set1_epi32(16 * v as i32),
        );
        let real = _mm512_cmplt_epi32_mask(lanes, _mm512_set1_epi32(levels as i32));
        _mm512_mask_mov_epi32(none, real, lanes)
    });
    let mut window = [none; V];
    // Reversed target index of entry j at pixel x: base(x) + j, base(x) = width − 1 − x + min_d.
    let base = |x: usize| width as i64 - 1 - x as i64 + params.min_disparity as i64;
    let mut emit = |r: i64, packed: u32| {
        if (0..width as i64).contains(&r) {
            scratch.right_level[r as usize] = packed as u16;
        }
    };
    for x in 0..width {
        if params.reference_valid[x] {
            let row = sums.as_ptr().wrapping_add(x * stride);
            for v in 0..V {
                // SAFETY: x·stride + 16v + 16 ≤ sums.len() (asserted above).
                let costs = unsafe { _mm256_loadu_si256(row.add(16 * v) as *const __m256i) };
                let packed = _mm512_or_si512(
                    _mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(costs)),
                    level[v],
                );
                window[v] = _mm512_min_epu32(window[v], packed);
            }
        }
        // The last entry leaves the window: no later pixel reaches its target index.
        let last = _mm_extract_epi32::<3>(_mm512_extracti32x4_epi32::<3>(window[V - 1]));
        emit(base(x) + stride as i64 - 1, last as u32);
        for v in (1..V).rev() {
            window[v] = _mm512_alignr_epi32::<15>(window[v], window[v - 1]);
        }
        window[0] = _mm512_alignr_epi32::<15>(window[0], none);
    }
    // After the last pixel, entry j (from 1: the shift put a fresh entry at 0) is final.
    let mut rest = [0u32; 16];
    for (v, w) in window.iter().enumerate() {
        _mm512_storeu_si512(rest.as_mut_ptr() as *mut __m512i, *w);
        for (lane, &packed) in rest.iter().enumerate() {
            emit(base(width) + (16 * v + lane) as i64, packed);
        }
    }
}

/// The first level with the smallest cost, and that cost.
#[inline(always)]
fn first_minimum(costs: &[u16]) -> (usize, u16) {
    let best = costs.iter().copied().min().unwrap_or(u16::MAX);
    // Find the chunk holding it with branch-free (vectorised) tests, then the level.
    const CHUNK: usize = 32;
    for (c, chunk) in costs.chunks(CHUNK).enumerate() {
        if chunk.iter().fold(false, |hit, &v| hit | (v == best)) {
            let within = chunk.iter().position(|&v| v == best).unwrap_or(0);
            return (c * CHUNK + within, best);
        }
    }
    (0, best)
}

/// The smallest cost more than one level away from `best_level` (`u16::MAX` if none).
#[inline(always)]
fn second_minimum(costs: &[u16], best_level: usize) -> u16 {
    let below = costs[..best_level.saturating_sub(1)].iter().copied().min();
    let above = costs
        .get(best_level + 2..)
        .and_then(|rest| rest.iter().copied().min());
    below.unwrap_or(u16::MAX).min(above.unwrap_or(u16::MAX))
}

/// [`first_minimum`] and [`second_minimum`] of `costs[..levels]` in one AVX-512 sweep (three
/// passes over the pixel's costs in L1): `(best level, best, second)`.
///
/// # Safety
/// The CPU must support AVX-512F, AVX-512BW and AVX-512VL.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
unsafe fn minima_avx512(costs: &[u16], levels: usize) -> (usize, u16, u16) {
    use std::arch::x86_64::*;
    assert!(costs.len().is_multiple_of(32) && (1..=costs.len()).contains(&levels));
    let chunks = levels.div_ceil(32);
    let lanes = |c: usize| -> u32 {
        let n = levels - 32 * c;
        if n >= 32 {
            u32::MAX
        } else {
            (1u32 << n) - 1
        }
    };
    let p = costs.as_ptr();
    // SAFETY: chunk c reads entries 32c..32c + 32 ≤ costs.len().
    let load = |c: usize| unsafe { _mm512_loadu_si512(p.add(32 * c) as *const __m512i) };
    let mut minimum = _mm512_set1_epi16(-1);
    for c in 0..chunks {
        minimum = _mm512_mask_min_epu16(minimum, lanes(c), minimum, load(c));
    }
    let best = horizontal_min_u16(minimum);
    let target = _mm512_set1_epi16(best as i16);
    // The first chunk holding the minimum (branch-free over the chunks), then its lane.
    let mut best_level = usize::MAX;
    for c in (0..chunks).rev() {
        let hits = _mm512_cmpeq_epi16_mask(load(c), target) & lanes(c);
        let level = 32 * c + hits.trailing_zeros() as usize;
        best_level = if hits != 0 { level } else { best_level };
    }
    let best_level = best_level.min(levels - 1);
    // The second minimum skips best_level − 1 ..= best_level + 1: lanes whose level k has
    // k − (best_level − 1) in 0..=2 (wrapping).
    const LANE: [u16; 32] = {
        let mut t = [0u16; 32];
        let mut i = 0;
        while i < 32 {
            t[i] = i as u16;
            i += 1;
        }
        t
    };
    // SAFETY: a 32-entry table.
    let lane = unsafe { _mm512_loadu_si512(LANE.as_ptr() as *const __m512i) };
    let below = _mm512_set1_epi16((best_level as u16).wrapping_sub(1) as i16);
    let two = _mm512_set1_epi16(2);
    let mut second = _mm512_set1_epi16(-1);
    for c in 0..chunks {
        let k = _mm512_add_epi16(lane, _mm512_set1_epi16((32 * c) as i16));
        let near = _mm512_cmple_epu16_mask(_mm512_sub_epi16(k, below), two);
        second = _mm512_mask_min_epu16(second, lanes(c) & !near, second, load(c));
    }
    (best_level, best, horizontal_min_u16(second))
}

/// Smallest of 32 `u16` lanes.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx2")]
fn horizontal_min_u16(v: std::arch::x86_64::__m512i) -> u16 {
    use std::arch::x86_64::*;
    let y = _mm256_min_epu16(_mm512_castsi512_si256(v), _mm512_extracti64x4_epi64::<1>(v));
    let x = _mm_min_epu16(_mm256_castsi256_si128(y), _mm256_extracti128_si256::<1>(y));
    _mm_extract_epi16::<0>(_mm_minpos_epu16(x)) as u16
}

/// Sub-pixel offset in (−0.5, 0.5) of the cost minimum around `level`.
#[inline(always)]
fn subpixel_offset(costs: &[u16], level: usize, mode: Subpixel) -> f32 {
    if level == 0 || level + 1 >= costs.len() {
        return 0.0;
    }
    let (before, at, after) = (
        costs[level - 1] as f32,
        costs[level] as f32,
        costs[level + 1] as f32,
    );
    let offset = match mode {
        Subpixel::Off => return 0.0,
        Subpixel::Parabola => {
            let curvature = before - 2.0 * at + after;
            if curvature <= 0.0 {
                return 0.0;
            }
            (before - after) / (2.0 * curvature)
        }
        Subpixel::Equiangular | Subpixel::Gradient => {
            let rise = (before - at).max(after - at);
            if rise <= 0.0 {
                return 0.0;
            }
            (before - after) / (2.0 * rise)
        }
    };
    offset.clamp(-0.5, 0.5)
}

/// One Gauss–Newton step from disparity `d` at reference pixel `(x, params.y)` minimising
/// `Σ (I(p) − J(p − d) − mean difference)²` over the window, the step clamped to ±0.5 px.
#[inline(always)]
fn gradient_step(params: &RowRefineParams<'_>, width: usize, x: usize, d: f32) -> f32 {
    let (hx, hy) = GRADIENT_HALF_WINDOW;
    // Every window pixel xx samples the target at xx − d: the same cell offset and fraction.
    let t = x as f32 - d;
    let t0 = t.floor();
    let fraction = t - t0;
    let u_of_x = t0 as i64; // target cell of the centre column
                            // columns xx = x + dx with 0 ≤ xx < width and 0 ≤ u_of_x + dx, u_of_x + dx + 1 < width
    let dx_lo = (-(hx as i64)).max(-(x as i64)).max(-u_of_x);
    let dx_hi = (hx as i64)
        .min(width as i64 - 1 - x as i64)
        .min(width as i64 - 2 - u_of_x);
    if dx_hi < dx_lo {
        return d;
    }
    let columns = (dx_hi - dx_lo + 1) as usize;
    let x_start = (x as i64 + dx_lo) as usize;
    let u_start = (u_of_x + dx_lo) as usize;
    let (mut n, mut sum_r, mut sum_g, mut sum_rg, mut sum_gg) = (0.0f32, 0.0, 0.0, 0.0, 0.0);
    let y0 = params.y.saturating_sub(hy);
    let y1 = (params.y + hy + 1).min(params.height);
    for yy in y0..y1 {
        let row = yy * width;
        let reference = &params.reference[row + x_start..row + x_start + columns];
        let target = &params.target[row + u_start..row + u_start + columns + 1];
        for (i, &r_value) in reference.iter().enumerate() {
            let (j0, j1) = (target[i], target[i + 1]);
            let g = j1 - j0;
            let r = r_value - (j0 + fraction * g);
            // NaN (an invalid pixel) drops the sample.
            if !r.is_nan() {
                n += 1.0;
                sum_r += r;
                sum_g += g;
                sum_rg += r * g;
                sum_gg += g * g;
            }
        }
    }
    if n < 3.0 {
        return d;
    }
    let curvature = sum_gg - sum_g * sum_g / n;
    if curvature <= f32::EPSILON {
        return d;
    }
    // r(d + δ) ≈ r(d) + g·δ (J is sampled at p − d): δ = −Σ(r − r̄)g / Σ(g − ḡ)².
    let step = -(sum_rg - sum_r * sum_g / n) / curvature;
    d + step.clamp(-0.5, 0.5)
}

/// [`gradient_step`] of the pixels `xs` of row `params.y` (their disparities in and out of
/// `disparity`), 16 pixels per instruction: the window's samples gathered, summed per pixel
/// in the same order as the scalar step, so the bits are the same.
///
/// # Safety
/// The CPU must support AVX-512F; the image must have fewer than 2³¹ pixels.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512vl,avx2")]
unsafe fn gradient_steps_avx512(
    params: &RowRefineParams<'_>,
    width: usize,
    xs: &[u32],
    disparity: &mut [f32],
) {
    use std::arch::x86_64::*;
    let (hx, hy) = GRADIENT_HALF_WINDOW;
    let y0 = params.y.saturating_sub(hy);
    let y1 = (params.y + hy + 1).min(params.height);
    assert!(
        params.reference.len() >= y1 * width
            && params.target.len() >= y1 * width
            && disparity.len() >= width
            && y1 * width < i32::MAX as usize
            && xs.iter().all(|&x| (x as usize) < width)
    );
    let w = _mm512_set1_epi32(width as i32);
    let one = _mm512_set1_ps(1.0);
    for group in xs.chunks(16) {
        let lanes: __mmask16 = ((1u32 << group.len()) - 1) as __mmask16;
        let mut xv = [0i32; 16];
        for (v, &x) in xv.iter_mut().zip(group) {
            *v = x as i32;
        }
        // SAFETY: 16-entry arrays; gathers read only the active lanes' pixels, inside the
        // rows y0..y1 (checked bounds: 0 ≤ x + dx < width, 0 ≤ u + dx, u + dx + 1 < width).
        unsafe {
            let x = _mm512_loadu_si512(xv.as_ptr() as *const __m512i);
            let d =
                _mm512_mask_i32gather_ps::<4>(_mm512_setzero_ps(), lanes, x, disparity.as_ptr());
            let t = _mm512_sub_ps(_mm512_cvtepi32_ps(x), d);
            let t0 = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(t);
            let fraction = _mm512_sub_ps(t, t0);
            let u = _mm512_cvttps_epi32(t0);
            let h = _mm512_set1_epi32(hx as i32);
            let zero = _mm512_setzero_si512();
            let dx_lo = _mm512_max_epi32(
                _mm512_sub_epi32(zero, h),
                _mm512_max_epi32(_mm512_sub_epi32(zero, x), _mm512_sub_epi32(zero, u)),
            );
            let dx_hi = _mm512_min_epi32(
                h,
                _mm512_min_epi32(
                    _mm512_sub_epi32(_mm512_sub_epi32(w, x), _mm512_set1_epi32(1)),
                    _mm512_sub_epi32(_mm512_sub_epi32(w, u), _mm512_set1_epi32(2)),
                ),
            );
            let active = lanes & _mm512_cmple_epi32_mask(dx_lo, dx_hi);
            let (mut n, mut sum_r, mut sum_g, mut sum_rg, mut sum_gg) = (
                _mm512_setzero_ps(),
                _mm512_setzero_ps(),
                _mm512_setzero_ps(),
                _mm512_setzero_ps(),
                _mm512_setzero_ps(),
            );
            for yy in y0..y1 {
                let row = _mm512_set1_epi32((yy * width) as i32);
                let reference_index = _mm512_add_epi32(row, x);
                let target_index = _mm512_add_epi32(row, u);
                for dx in -(hx as i32)..=(hx as i32) {
                    let dxv = _mm512_set1_epi32(dx);
                    let k = active
                        & _mm512_cmple_epi32_mask(dx_lo, dxv)
                        & _mm512_cmple_epi32_mask(dxv, dx_hi);
                    let ri = _mm512_add_epi32(reference_index, dxv);
                    let ti = _mm512_add_epi32(target_index, dxv);
                    let none = _mm512_setzero_ps();
                    let r_value =
                        _mm512_mask_i32gather_ps::<4>(none, k, ri, params.reference.as_ptr());
                    let j0 = _mm512_mask_i32gather_ps::<4>(none, k, ti, params.target.as_ptr());
                    let j1 = _mm512_mask_i32gather_ps::<4>(
                        none,
                        k,
                        _mm512_add_epi32(ti, _mm512_set1_epi32(1)),
                        params.target.as_ptr(),
                    );
                    let g = _mm512_sub_ps(j1, j0);
                    let r = _mm512_sub_ps(r_value, _mm512_add_ps(j0, _mm512_mul_ps(fraction, g)));
                    let ok = k & _mm512_cmp_ps_mask::<_CMP_ORD_Q>(r, r);
                    n = _mm512_mask_add_ps(n, ok, n, one);
                    sum_r = _mm512_mask_add_ps(sum_r, ok, sum_r, r);
                    sum_g = _mm512_mask_add_ps(sum_g, ok, sum_g, g);
                    sum_rg = _mm512_mask_add_ps(sum_rg, ok, sum_rg, _mm512_mul_ps(r, g));
                    sum_gg = _mm512_mask_add_ps(sum_gg, ok, sum_gg, _mm512_mul_ps(g, g));
                }
            }
            let curvature = _mm512_sub_ps(sum_gg, _mm512_div_ps(_mm512_mul_ps(sum_g, sum_g), n));
            let stepping = active
                & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(n, _mm512_set1_ps(3.0))
                & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(curvature, _mm512_set1_ps(f32::EPSILON));
            let numerator = _mm512_sub_ps(sum_rg, _mm512_div_ps(_mm512_mul_ps(sum_r, sum_g), n));
            let step = _mm512_div_ps(_mm512_sub_ps(_mm512_setzero_ps(), numerator), curvature);
            let step = _mm512_min_ps(
                _mm512_max_ps(step, _mm512_set1_ps(-0.5)),
                _mm512_set1_ps(0.5),
            );
            let refined = _mm512_mask_add_ps(d, stepping, d, step);
            let mut out = [0.0f32; 16];
            _mm512_storeu_ps(out.as_mut_ptr(), refined);
            for (&x, &v) in group.iter().zip(&out) {
                disparity[x as usize] = v;
            }
        }
    }
}

/// Invalidates (NaN, confidence 0) every 4-connected region of fewer than
/// `min_region_px` pixels, neighbours belonging to one region when their disparities
/// differ by at most `max_step_px`. Returns the number of pixels removed.
pub fn remove_speckles(
    disparity: &mut [f32],
    confidence: &mut [f32],
    width: usize,
    height: usize,
    min_region_px: usize,
    max_step_px: f32,
) -> usize {
    let mut buffers = SpeckleBuffers::default();
    remove_speckles_in(
        disparity,
        confidence,
        (width, height),
        min_region_px,
        max_step_px,
        &mut buffers,
    )
}

/// The union-find forest and region sizes of [`remove_speckles`], kept between calls so
/// that their pages stay mapped.
#[derive(Default)]
pub(crate) struct SpeckleBuffers {
    parent: Vec<u32>,
    size: Vec<u32>,
}

/// [`remove_speckles`] in `buffers`.
pub(crate) fn remove_speckles_in(
    disparity: &mut [f32],
    confidence: &mut [f32],
    (width, height): (usize, usize),
    min_region_px: usize,
    max_step_px: f32,
    buffers: &mut SpeckleBuffers,
) -> usize {
    if min_region_px <= 1 || width == 0 || height == 0 {
        return 0;
    }
    use rayon::prelude::*;
    // Union-find (each pixel joined to its left and upper neighbours): the same regions as
    // a flood fill from every pixel. Bands of rows are joined, flattened and counted in
    // parallel, then the seams between them joined (their roots' sizes added); then every
    // pixel finds its root and small regions go, in parallel again.
    let n = width * height;
    let cap = min_region_px.min(u32::MAX as usize) as u32;
    let (parent, size) = (&mut buffers.parent, &mut buffers.size);
    // Every entry is written below before it is read.
    parent.resize(n, 0);
    size.resize(n, 0);
    let joined = |a: f32, b: f32| (a - b).abs() <= max_step_px; // false for NaN
    let band_rows = height
        .div_ceil(4 * rayon::current_num_threads().max(1))
        .max(16);
    let disparity_ref: &[f32] = disparity;
    parent
        .par_chunks_mut(band_rows * width)
        .zip(size.par_chunks_mut(band_rows * width))
        .enumerate()
        .for_each(|(band, (local, local_size))| {
            // `local` holds the band's parents; its pixels' global indices start at `first`.
            let first = band * band_rows * width;
            let rows = local.len() / width;
            for (i, p) in local.iter_mut().enumerate() {
                *p = (first + i) as u32;
            }
            local_size.fill(0);
            for y in 0..rows {
                for x in 0..width {
                    let p = first + y * width + x;
                    let d = disparity_ref[p];
                    if d.is_nan() {
                        continue;
                    }
                    // Nothing links to `p` before it is visited (links point to smaller
                    // indices), so it is still its own root: joining it to the left
                    // neighbour is one find, and its root is known for the upper one.
                    let mut root = p as u32;
                    if x > 0 && joined(d, disparity_ref[p - 1]) {
                        root = find_in(local, first, (p - 1) as u32);
                        local[p - first] = root;
                    }
                    if y > 0 && joined(d, disparity_ref[p - width]) {
                        let up = find_in(local, first, (p - width) as u32);
                        if up < root {
                            local[root as usize - first] = up;
                        } else if root < up {
                            local[up as usize - first] = root;
                        }
                    }
                }
            }
            // Links point to smaller indices inside the band, so one pass in index order
            // turns each parent into its root, and the sizes come with it (saturating at
            // the minimum: only "small or not" matters).
            for i in 0..local.len() {
                let root = local[local[i] as usize - first];
                local[i] = root;
                if !disparity_ref[first + i].is_nan() {
                    let count = &mut local_size[root as usize - first];
                    *count = (*count + 1).min(cap);
                }
            }
        });
    for seam in (band_rows..height).step_by(band_rows) {
        for x in 0..width {
            let p = seam * width + x;
            if joined(disparity[p], disparity[p - width]) {
                let (a, b) = (
                    find_in(parent, 0, p as u32),
                    find_in(parent, 0, (p - width) as u32),
                );
                let (keep, link) = (a.min(b), a.max(b));
                if keep != link {
                    parent[link as usize] = keep;
                    size[keep as usize] = (size[keep as usize] + size[link as usize]).min(cap);
                }
            }
        }
    }
    let (parent, size): (&[u32], &[u32]) = (parent, size);
    let root_of = |p: usize| {
        let mut r = parent[p];
        while parent[r as usize] != r {
            r = parent[r as usize];
        }
        r
    };
    disparity
        .par_iter_mut()
        .zip(confidence.par_iter_mut())
        .enumerate()
        .map(|(p, (d, c))| {
            if !d.is_nan() && (size[root_of(p) as usize] as usize) < min_region_px {
                *d = f32::NAN;
                *c = 0.0;
                1
            } else {
                0
            }
        })
        .sum()
}

/// The root of `p` in a union-find forest whose entries for global indices `first..` are
/// `parent` (`parent[i]` for pixel `first + i`; every link stays inside), halving the path.
#[inline(always)]
fn find_in(parent: &mut [u32], first: usize, mut p: u32) -> u32 {
    loop {
        let up = parent[p as usize - first];
        if up == p {
            return p;
        }
        let grand = parent[up as usize - first];
        parent[p as usize - first] = grand;
        p = grand;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subpixel_fits_recover_symmetric_offsets() {
        // V-shaped costs with the true minimum at 2.25: 40·|k − 2.25|
        let costs: Vec<u16> = (0..5)
            .map(|k| (40.0 * (k as f32 - 2.25).abs()).round() as u16)
            .collect();
        let v = subpixel_offset(&costs, 2, Subpixel::Equiangular);
        assert!((v - 0.25).abs() < 0.02, "equiangular offset {v}");
        // Parabola 10·(k − 1.8)²
        let costs: Vec<u16> = (0..5)
            .map(|k| (10.0 * (k as f32 - 1.8).powi(2) * 10.0).round() as u16)
            .collect();
        let p = subpixel_offset(&costs, 2, Subpixel::Parabola);
        assert!((p + 0.2).abs() < 0.02, "parabola offset {p}");
        assert_eq!(subpixel_offset(&costs, 0, Subpixel::Parabola), 0.0);
        assert_eq!(subpixel_offset(&costs, 2, Subpixel::Off), 0.0);
    }

    #[test]
    fn second_minimum_skips_the_neighbours_of_the_best() {
        let costs = [9, 3, 1, 2, 7, 5];
        assert_eq!(first_minimum(&costs), (2, 1));
        assert_eq!(second_minimum(&costs, 2), 5);
        assert_eq!(second_minimum(&[4, 1, 3], 1), u16::MAX);
    }

    /// The AVX2 one-pass winner-take-all of sums below 512 is [`first_minimum`] and
    /// [`second_minimum`], ties and padding levels included.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_winner_is_the_first_and_second_minimum() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("SKIP: no AVX2");
            return;
        }
        let mut state = 7u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        for levels in [
            1usize, 2, 3, 15, 16, 17, 21, 32, 33, 64, 65, 96, 100, 128, 129, 150,
        ] {
            let stride = levels.next_multiple_of(32);
            let padding: [u16; 32] = std::array::from_fn(|i| {
                if stride + i < 32 + levels {
                    0
                } else {
                    avx2::NO_SUM
                }
            });
            for trial in 0..400 {
                // Few distinct values (many ties), or the whole range below 512.
                let range = [3, 20, 512][trial % 3];
                let mut sums: Vec<u16> = (0..stride).map(|_| (next() % range) as u16).collect();
                if trial % 7 == 0 {
                    // Padding levels below every real sum must not count.
                    sums[levels..].fill(0);
                }
                let (best_level, best) = first_minimum(&sums[..levels]);
                let expected = (
                    best_level,
                    best,
                    second_minimum(&sums[..levels], best_level),
                );
                // SAFETY: AVX2 checked; every sum is below 512.
                let found = unsafe { avx2::winner(&sums, &padding) };
                assert_eq!(found, expected, "{levels} levels, trial {trial}: {sums:?}");
            }
        }
    }

    /// Regions by flood fill, the plain definition the union-find must agree with.
    fn flood_fill_small(disparity: &[f32], w: usize, h: usize, min: usize, step: f32) -> Vec<bool> {
        let mut seen = vec![false; w * h];
        let mut small = vec![false; w * h];
        for start in 0..w * h {
            if seen[start] || disparity[start].is_nan() {
                continue;
            }
            seen[start] = true;
            let (mut stack, mut members) = (vec![start], vec![]);
            while let Some(p) = stack.pop() {
                members.push(p);
                let (x, y) = (p % w, p / w);
                let mut near = vec![];
                if x > 0 {
                    near.push(p - 1);
                }
                if x + 1 < w {
                    near.push(p + 1);
                }
                if y > 0 {
                    near.push(p - w);
                }
                if y + 1 < h {
                    near.push(p + w);
                }
                for q in near {
                    if !seen[q] && (disparity[q] - disparity[p]).abs() <= step {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
            if members.len() < min {
                for p in members {
                    small[p] = true;
                }
            }
        }
        small
    }

    #[test]
    fn speckle_bands_give_the_flood_fill_regions() {
        // Tall enough for several bands; blocky random disparities with holes.
        let (w, h) = (37, 203);
        let mut state = 99u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 16
        };
        let disparity: Vec<f32> = (0..w * h)
            .map(|_| match next() % 8 {
                0 => f32::NAN,
                v => (v % 3) as f32 * 1.5,
            })
            .collect();
        for min in [2, 5, 40] {
            let expected = flood_fill_small(&disparity, w, h, min, 1.0);
            let mut d = disparity.clone();
            let mut c = vec![1.0f32; w * h];
            let removed = remove_speckles(&mut d, &mut c, w, h, min, 1.0);
            assert_eq!(
                removed,
                expected.iter().filter(|&&s| s).count(),
                "min {min}"
            );
            for p in 0..w * h {
                let gone = !disparity[p].is_nan() && d[p].is_nan();
                assert_eq!(gone, expected[p], "min {min}, pixel {p}");
            }
        }
    }

    #[test]
    fn speckles_smaller_than_the_minimum_are_removed() {
        let (w, h) = (8, 6);
        let mut disparity = vec![5.0f32; w * h];
        // a 2×2 island at 20 px and one lone pixel at -3 px
        for (x, y) in [(2, 2), (3, 2), (2, 3), (3, 3)] {
            disparity[y * w + x] = 20.0;
        }
        disparity[w + 6] = -3.0;
        let mut confidence = vec![1.0f32; w * h];
        let removed = remove_speckles(&mut disparity, &mut confidence, w, h, 5, 1.0);
        assert_eq!(removed, 5);
        assert!(disparity[2 * w + 2].is_nan() && disparity[w + 6].is_nan());
        assert_eq!(confidence[2 * w + 3], 0.0);
        assert_eq!(disparity[0], 5.0);
        assert_eq!(disparity.iter().filter(|d| d.is_nan()).count(), 5);
        // a region of exactly the minimum size is kept
        let mut disparity2 = disparity.clone();
        for (x, y) in [(2, 2), (3, 2), (2, 3), (3, 3)] {
            disparity2[y * w + x] = 20.0;
        }
        let removed = remove_speckles(&mut disparity2, &mut confidence, w, h, 4, 1.0);
        assert_eq!(removed, 0);
    }
}
