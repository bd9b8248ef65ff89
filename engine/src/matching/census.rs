//! Census transform and Hamming matching costs.
//!
//! A pixel's census signature has one bit per window neighbour, set where the neighbour is
//! darker than the centre. Invalid pixels (masked or NaN) never set a bit, and the matching
//! cost of a reference pixel against a target pixel is the Hamming distance of their
//! signatures: a `u8` in `0..=bits`.

use serde::{Deserialize, Serialize};

/// Census window, `width × height` pixels, both odd, with at most 64 comparison bits
/// (`width·height − 1 ≤ 64`: 5×5, 7×7, 9×7 …).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CensusWindow {
    pub width: usize,
    pub height: usize,
}

impl Default for CensusWindow {
    fn default() -> Self {
        Self {
            width: 5,
            height: 5,
        }
    }
}

impl CensusWindow {
    /// Number of comparison bits in a signature (the largest possible cost).
    pub fn bits(&self) -> usize {
        self.width * self.height - 1
    }

    /// `Err` with a message naming the problem when the window is unusable.
    pub fn validate(&self) -> Result<(), String> {
        let (w, h) = (self.width, self.height);
        if w < 3 || h < 3 || w % 2 == 0 || h % 2 == 0 {
            return Err(format!(
                "census window {w}×{h}: width and height must be odd and at least 3"
            ));
        }
        if w * h - 1 > 64 {
            return Err(format!(
                "census window {w}×{h} has {} comparison bits; at most 64 fit a signature (e.g. 9×7)",
                w * h - 1
            ));
        }
        Ok(())
    }
}

/// Census signatures of a row-major `width × height` image whose invalid pixels are NaN.
/// Borders replicate the edge pixels.
pub fn census_transform(
    pixels: &[f32],
    width: usize,
    height: usize,
    window: CensusWindow,
) -> Vec<u64> {
    let mut signatures = Vec::new();
    census_transform_into(pixels, width, height, window, &mut signatures);
    signatures
}

/// [`census_transform`] into `signatures` (resized to `width·height`, its memory reused).
pub fn census_transform_into(
    pixels: &[f32],
    width: usize,
    height: usize,
    window: CensusWindow,
    signatures: &mut Vec<u64>,
) {
    use rayon::prelude::*;
    // Every signature is written (the rows start from zero themselves): no zeroing here
    // where the buffer already has the size.
    signatures.resize(width * height, 0);
    if width == 0 || height == 0 {
        return;
    }
    let rx = window.width / 2;
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    signatures.par_chunks_mut(width).enumerate().for_each_init(
        || vec![0.0f32; width + 2 * rx],
        |padded, (y, out)| {
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: AVX2 was detected.
                unsafe { census_row_avx2(pixels, width, height, window, y, padded, out) };
                return;
            }
            out.fill(0);
            census_row(pixels, width, height, window, y, padded, out);
        },
    );
}

/// [`census_row`] compiled for AVX2 (the comparisons and bit updates vectorise 8 pixels wide).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn census_row_avx2(
    pixels: &[f32],
    width: usize,
    height: usize,
    window: CensusWindow,
    y: usize,
    padded: &mut [f32],
    out: &mut [u64],
) {
    if window.bits() > 32 {
        out.fill(0);
        return census_row(pixels, width, height, window, y, padded, out);
    }
    match (window.width, window.height) {
        // SAFETY (both): AVX2 as the caller guarantees.
        (5, 5) => unsafe { census_row_narrow::<5, 5>(pixels, width, height, y, out) },
        (w, h) => unsafe { census_row_narrow_any(pixels, (width, height), (w, h), y, out) },
    }
}

/// [`census_row_narrow_any`] for a `W × H` window known at compile time (the loops unroll).
///
/// # Safety
/// As [`census_row_narrow_any`].
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn census_row_narrow<const W: usize, const H: usize>(
    pixels: &[f32],
    width: usize,
    height: usize,
    y: usize,
    out: &mut [u64],
) {
    // SAFETY: forwarded.
    unsafe { census_row_narrow_any(pixels, (width, height), (W, H), y, out) }
}

/// The signatures of row `y` for a window of at most 32 bits, 8 pixels per instruction
/// where the window lies inside the row (the bits in the scalar code's order: the first
/// neighbour ends in bit 0), one at a time near the ends (edge pixels replicated).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn census_row_narrow_any(
    pixels: &[f32],
    (width, height): (usize, usize),
    (window_width, window_height): (usize, usize),
    y: usize,
    out: &mut [u64],
) {
    use std::arch::x86_64::*;
    let (rx, ry) = (window_width / 2, window_height / 2);
    assert!(
        pixels.len() >= width * height
            && out.len() >= width
            && y < height
            && window_width * window_height <= 33
    );
    let row_start = |dy: usize| (y + dy).saturating_sub(ry).min(height - 1) * width;
    let centre = y * width;
    // Pixels x with x − rx ≥ 0 and x + rx < width, 8 at a time.
    let mut x0 = rx;
    while x0 + 8 + rx <= width {
        // SAFETY: every neighbour index row_start(dy) + x0 − rx + dx + 8 ≤ row_start(dy) +
        // width; out holds width entries.
        unsafe {
            let p = pixels.as_ptr();
            let c = _mm256_loadu_ps(p.add(centre + x0));
            let mut signature = _mm256_setzero_si256();
            // Last neighbour first: each shifts the earlier ones up a bit.
            for dy in (0..window_height).rev() {
                let row = p.add(row_start(dy) + x0 - rx);
                for dx in (0..window_width).rev() {
                    if dy == ry && dx == rx {
                        continue;
                    }
                    // n < c, false for NaN (as the scalar comparison); all ones is −1.
                    let darker = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_loadu_ps(row.add(dx)), c);
                    signature = _mm256_sub_epi32(
                        _mm256_add_epi32(signature, signature),
                        _mm256_castps_si256(darker),
                    );
                }
            }
            let o = out.as_mut_ptr().add(x0) as *mut __m256i;
            _mm256_storeu_si256(o, _mm256_cvtepu32_epi64(_mm256_castsi256_si128(signature)));
            _mm256_storeu_si256(
                o.add(1),
                _mm256_cvtepu32_epi64(_mm256_extracti128_si256::<1>(signature)),
            );
        }
        x0 += 8;
    }
    for x in (0..rx.min(width)).chain(x0.max(rx.min(width))..width) {
        let c = pixels[centre + x];
        let mut signature = 0u64;
        let mut bit = 0;
        for dy in 0..window_height {
            let row = &pixels[row_start(dy)..row_start(dy) + width];
            for dx in 0..window_width {
                if dy == ry && dx == rx {
                    continue;
                }
                let n = row[(x + dx).saturating_sub(rx).min(width - 1)];
                signature |= ((n < c) as u64) << bit;
                bit += 1;
            }
        }
        out[x] = signature;
    }
}

/// The signatures of row `y`; `padded` holds `width + window.width − 1` entries.
#[inline(always)]
fn census_row(
    pixels: &[f32],
    width: usize,
    height: usize,
    window: CensusWindow,
    y: usize,
    padded: &mut [f32],
    out: &mut [u64],
) {
    let (rx, ry) = (window.width / 2, window.height / 2);
    let centre = &pixels[y * width..(y + 1) * width];
    // Up to 32 bits accumulate in `u32` lanes (twice as many per instruction).
    let narrow = window.bits() <= 32;
    let mut low = vec![0u32; if narrow { width } else { 0 }];
    let mut bit = 0u32;
    for dy in -(ry as isize)..=(ry as isize) {
        let row_index = (y as isize + dy).clamp(0, height as isize - 1) as usize;
        let row = &pixels[row_index * width..(row_index + 1) * width];
        padded[..rx].fill(row[0]);
        padded[rx..rx + width].copy_from_slice(row);
        padded[rx + width..].fill(row[width - 1]);
        for dx in 0..window.width {
            if dy == 0 && dx == rx {
                continue;
            }
            let neighbours = &padded[dx..dx + width];
            // NaN compares false: invalid neighbours and centres set no bit.
            if narrow {
                for ((signature, &n), &c) in low.iter_mut().zip(neighbours).zip(centre) {
                    *signature |= ((n < c) as u32) << bit;
                }
            } else {
                for ((signature, &n), &c) in out.iter_mut().zip(neighbours).zip(centre) {
                    *signature |= ((n < c) as u64) << bit;
                }
            }
            bit += 1;
        }
    }
    if narrow {
        for (o, &l) in out.iter_mut().zip(&low) {
            *o = l as u64;
        }
    }
}

/// Matching costs of one reference row against the same target row, for every
/// reference pixel `x` and disparity `d = min_disparity + k`, `k < levels`:
/// `out[x·levels + k]`, the Hamming distance to target pixel `x − d`.
///
/// Target pixels outside the image or invalid give `invalid_cost`; invalid reference
/// pixels get cost 0 at every disparity (aggregation passes through them unchanged).
/// Each pixel's costs occupy `stride ≥ levels` entries, the extra ones `invalid_cost`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn cost_row(
    reference: &[u64],
    reference_valid: &[bool],
    target: &[u64],
    target_valid: &[bool],
    min_disparity: i32,
    levels: usize,
    stride: usize,
    invalid_cost: u8,
    out: &mut [u8],
) {
    // Census windows of up to 33 pixels (5×5) fit 32-bit signatures: twice the Hamming
    // distances per vector instruction.
    let narrow = reference.iter().chain(target).all(|&s| s >> 32 == 0);
    let costs = RowCosts {
        reference,
        reference_valid,
        min_disparity,
        levels,
        stride,
        invalid_cost,
    };
    if narrow {
        costs.compute::<u32>(target, target_valid, out);
    } else {
        costs.compute::<u64>(target, target_valid, out);
    }
}

/// A census signature stored in `Self` (`u32` when the window has at most 32 bits).
trait Signature: Copy {
    fn from_u64(signature: u64) -> Self;
    fn hamming(self, other: Self) -> u8;
}

impl Signature for u32 {
    #[inline(always)]
    fn from_u64(signature: u64) -> Self {
        signature as u32
    }
    #[inline(always)]
    fn hamming(self, other: Self) -> u8 {
        (self ^ other).count_ones() as u8
    }
}

impl Signature for u64 {
    #[inline(always)]
    fn from_u64(signature: u64) -> Self {
        signature
    }
    #[inline(always)]
    fn hamming(self, other: Self) -> u8 {
        (self ^ other).count_ones() as u8
    }
}

/// The arguments of [`cost_row`] other than the target row and the output.
struct RowCosts<'a> {
    reference: &'a [u64],
    reference_valid: &'a [bool],
    min_disparity: i32,
    levels: usize,
    stride: usize,
    invalid_cost: u8,
}

impl RowCosts<'_> {
    #[inline(always)]
    fn compute<S: Signature>(&self, target: &[u64], target_valid: &[bool], out: &mut [u8]) {
        let (levels, invalid_cost) = (self.levels, self.invalid_cost);
        let width = self.reference.len();
        // The target row reversed, so that one pixel's levels read it forwards: level k of
        // pixel x is target column u0 − k, reversed index width − 1 − u0 + k.
        let reversed: Vec<S> = target.iter().rev().map(|&t| S::from_u64(t)).collect();
        let valid_reversed: Vec<bool> = target_valid.iter().rev().copied().collect();
        for (x, padded_costs) in out.chunks_exact_mut(self.stride).enumerate().take(width) {
            let (costs, padding) = padded_costs.split_at_mut(levels);
            padding.fill(invalid_cost);
            if !self.reference_valid[x] {
                costs.fill(0);
                continue;
            }
            // Target column for level k is u0 − k; valid levels have 0 ≤ u0 − k < width.
            let u0 = x as i64 - self.min_disparity as i64;
            let k_lo = (u0 - width as i64 + 1).clamp(0, levels as i64) as usize;
            let k_hi = (u0 + 1).clamp(0, levels as i64) as usize; // exclusive
            costs[..k_lo].fill(invalid_cost);
            costs[k_hi.max(k_lo)..].fill(invalid_cost);
            if k_hi <= k_lo {
                continue;
            }
            let r = S::from_u64(self.reference[x]);
            let first = (width as i64 - 1 - u0 + k_lo as i64) as usize;
            let n = k_hi - k_lo;
            for ((cost, &t), &v) in costs[k_lo..k_hi]
                .iter_mut()
                .zip(&reversed[first..first + n])
                .zip(&valid_reversed[first..first + n])
            {
                *cost = if v { r.hamming(t) } else { invalid_cost };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_validation_names_the_problem() {
        assert!(CensusWindow::default().validate().is_ok());
        assert!(CensusWindow {
            width: 9,
            height: 7
        }
        .validate()
        .is_ok());
        let even = CensusWindow {
            width: 4,
            height: 5,
        };
        assert!(even.validate().unwrap_err().contains("odd"));
        let big = CensusWindow {
            width: 9,
            height: 9,
        };
        assert!(big.validate().unwrap_err().contains("80 comparison bits"));
    }

    /// The transform as the plain row loop computes it.
    fn scalar_census(
        pixels: &[f32],
        width: usize,
        height: usize,
        window: CensusWindow,
    ) -> Vec<u64> {
        let mut out = vec![0u64; width * height];
        let mut padded = vec![0.0f32; width + window.width - 1];
        for (y, row) in out.chunks_exact_mut(width).enumerate() {
            census_row(pixels, width, height, window, y, &mut padded, row);
        }
        out
    }

    #[test]
    fn the_vector_rows_match_the_plain_loop() {
        // Ties, NaNs, rows shorter and longer than a vector plus the window.
        for (width, height) in [(3, 4), (12, 5), (29, 9), (64, 3)] {
            let pixels: Vec<f32> = (0..width * height)
                .map(|i| match (i * 7919) % 23 {
                    0 => f32::NAN,
                    v => (v % 9) as f32,
                })
                .collect();
            for (w, h) in [(5, 5), (3, 3), (9, 3), (7, 5), (9, 7)] {
                let window = CensusWindow {
                    width: w,
                    height: h,
                };
                assert_eq!(
                    census_transform(&pixels, width, height, window),
                    scalar_census(&pixels, width, height, window),
                    "{width}×{height}, window {w}×{h}"
                );
            }
        }
    }

    #[test]
    fn census_bits_follow_neighbour_order() {
        // 3×3 image, 3×3 window: the centre pixel's bits are its 8 neighbours in row order.
        let pixels = [1.0, 9.0, 2.0, 9.0, 5.0, 9.0, 3.0, f32::NAN, 4.0];
        let window = CensusWindow {
            width: 3,
            height: 3,
        };
        let signatures = census_transform(&pixels, 3, 3, window);
        // darker than 5: offsets 0 (1.0), 2 (2.0), 5 (3.0), 7 (4.0); NaN sets nothing.
        assert_eq!(signatures[4], 0b1010_0101);
        // A NaN centre compares false with everything.
        assert_eq!(signatures[7], 0);
    }

    #[test]
    fn costs_are_hamming_distances_and_invalid_outside() {
        let reference = [0b1111u64, 0b0000, 0b1010];
        let target = [0b0000u64, 0b1111, 0b1011];
        let valid = [true, true, true];
        let mut out = [0u8; 3 * 3];
        // levels d = -1, 0, 1
        cost_row(&reference, &valid, &target, &valid, -1, 3, 3, 99, &mut out);
        // x = 0: u = 1 (d = -1), 0 (d = 0), -1 (outside)
        assert_eq!(&out[0..3], &[0, 4, 99]);
        // x = 1: u = 2, 1, 0
        assert_eq!(&out[3..6], &[3, 4, 0]);
        // x = 2: u = 3 (outside), 2, 1
        assert_eq!(&out[6..9], &[99, 1, 2]);
        let target_valid = [true, false, true];
        cost_row(
            &reference,
            &valid,
            &target,
            &target_valid,
            -1,
            3,
            3,
            99,
            &mut out,
        );
        assert_eq!(&out[3..6], &[3, 99, 0]);
        let reference_valid = [true, false, true];
        cost_row(
            &reference,
            &reference_valid,
            &target,
            &valid,
            -1,
            3,
            3,
            99,
            &mut out,
        );
        assert_eq!(&out[3..6], &[0, 0, 0]);
        // Padded to 4 entries per pixel: the extra one holds the invalid cost.
        let mut padded = [0u8; 3 * 4];
        cost_row(
            &reference,
            &valid,
            &target,
            &valid,
            -1,
            3,
            4,
            99,
            &mut padded,
        );
        assert_eq!(&padded[4..8], &[3, 4, 0, 99]);
    }
}
