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
    signatures.clear();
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
    census_row(pixels, width, height, window, y, padded, out)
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
