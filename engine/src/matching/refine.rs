//! From aggregated costs to a disparity map: winner-take-all with a uniqueness test,
//! sub-pixel interpolation, the left-right consistency check, a confidence per pixel,
//! and removal of small disparity regions (speckles).

use serde::{Deserialize, Serialize};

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
}

/// Scratch buffers reused from row to row (right-image winner-take-all).
#[derive(Default)]
pub(crate) struct RowScratch {
    right_best: Vec<u16>,
    right_level: Vec<u16>,
    /// `0, 1, 2, …`: the level numbers, zipped with the costs so the update vectorises.
    level_numbers: Vec<u16>,
}

/// Disparity and confidence of one reference row from its aggregated costs
/// `sums[x·stride + k]` (disparity `min_disparity + k`).
#[inline(always)]
pub(crate) fn refine_row(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    disparity_out: &mut [f32],
    confidence_out: &mut [f32],
) {
    let levels = params.levels;
    let width = disparity_out.len();
    if params.lr_max_diff_px.is_some() {
        right_winners(sums, params, scratch, width);
    }
    for x in 0..width {
        disparity_out[x] = f32::NAN;
        confidence_out[x] = 0.0;
        if !params.reference_valid[x] {
            continue;
        }
        let costs = &sums[x * params.stride..x * params.stride + levels];
        let (best_level, best) = first_minimum(costs);
        let u = x as i64 - params.min_disparity as i64 - best_level as i64;
        if u < 0 || u >= width as i64 || !params.target_valid[u as usize] {
            continue;
        }
        let second = second_minimum(costs, best_level);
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
        let mut disparity = (params.min_disparity as i64 + best_level as i64) as f32 + offset;
        if params.subpixel == Subpixel::Gradient {
            disparity = gradient_step(params, width, x, disparity);
        }
        disparity_out[x] = disparity;
        confidence_out[x] = (margin / FULL_CONFIDENCE_MARGIN).min(1.0) * lr_factor;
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
            if r.is_finite() {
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
    if min_region_px <= 1 || width == 0 || height == 0 {
        return 0;
    }
    const UNLABELLED: u32 = u32::MAX;
    let mut label = vec![UNLABELLED; width * height];
    let mut region_small: Vec<bool> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    let mut members: Vec<usize> = Vec::new();
    let mut removed = 0;
    for start in 0..width * height {
        if label[start] != UNLABELLED || disparity[start].is_nan() {
            continue;
        }
        let id = region_small.len() as u32;
        label[start] = id;
        stack.push(start);
        members.clear();
        while let Some(p) = stack.pop() {
            members.push(p);
            let (x, y) = (p % width, p / width);
            let d = disparity[p];
            let mut visit = |q: usize| {
                if label[q] == UNLABELLED
                    && !disparity[q].is_nan()
                    && (disparity[q] - d).abs() <= max_step_px
                {
                    label[q] = id;
                    stack.push(q);
                }
            };
            if x > 0 {
                visit(p - 1);
            }
            if x + 1 < width {
                visit(p + 1);
            }
            if y > 0 {
                visit(p - width);
            }
            if y + 1 < height {
                visit(p + width);
            }
        }
        let small = members.len() < min_region_px;
        region_small.push(small);
        if small {
            for &p in &members {
                disparity[p] = f32::NAN;
                confidence[p] = 0.0;
            }
            removed += members.len();
        }
    }
    removed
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
