//! AVX2 kernels of the row refinement, for CPUs without AVX-512: the same results as the
//! plain loops of [`super`], bit for bit.

use std::arch::x86_64::*;

use super::{RowRefineParams, RowScratch, GRADIENT_HALF_WINDOW};

/// [`super::right_winners`]' levels (`scratch.right_level`, the same values wherever a valid
/// reference pixel matches) from running minima `cost << 16 | level` per reversed target
/// index (one `min` keeps the smaller cost, then the smaller level: the scalar loop's first
/// strict minimum, in any visiting order). The pixels are visited in eight interleaved
/// classes `x ≡ s (mod 8)`: pixel `x + 8` reads exactly the vectors pixel `x` wrote, one
/// vector along, which store forwarding serves; consecutive pixels would read misaligned
/// overlaps of pending stores and stall.
///
/// # Safety
/// The CPU must support AVX2.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn right_winners(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    width: usize,
) {
    let (stride, levels) = (params.stride, params.levels);
    assert!(
        stride.is_multiple_of(8)
            && levels <= stride
            && sums.len() >= width * stride
            && params.reference_valid.len() >= width
    );
    // Entry `width − 1 − x + k` holds level k of pixel x (reversed target index − min_d).
    let len = width + stride;
    scratch.right_packed.clear();
    scratch.right_packed.resize(len, u32::MAX);
    level_tags(&mut scratch.level_tags, stride, levels, u32::MAX);
    let (packed, tags) = (
        scratch.right_packed.as_mut_ptr(),
        scratch.level_tags.as_ptr(),
    );
    for class in 0..8.min(width) {
        for x in (class..width).step_by(8) {
            if !params.reference_valid[x] {
                continue;
            }
            let row = sums.as_ptr().wrapping_add(x * stride);
            let window = packed.wrapping_add(width - 1 - x);
            for v in (0..stride).step_by(8) {
                // SAFETY: x·stride + v + 8 ≤ sums.len(); width − 1 − x + v + 8 ≤ len; v + 8
                // ≤ stride for the tags.
                unsafe {
                    let costs =
                        _mm256_cvtepu16_epi32(_mm_loadu_si128(row.add(v) as *const __m128i));
                    let candidate = _mm256_or_si256(
                        _mm256_slli_epi32::<16>(costs),
                        _mm256_loadu_si256(tags.add(v) as *const __m256i),
                    );
                    let entry = window.add(v) as *mut __m256i;
                    _mm256_storeu_si256(
                        entry,
                        _mm256_min_epu32(_mm256_loadu_si256(entry), candidate),
                    );
                }
            }
        }
    }
    scratch.right_level.clear();
    scratch.right_level.extend((0..width as i64).map(|r| {
        let entry = r - params.min_disparity as i64;
        if (0..len as i64).contains(&entry) {
            scratch.right_packed[entry as usize] as u16
        } else {
            u16::MAX
        }
    }));
}

/// [`right_winners`] for sums below 512 and at most 128 levels per pixel (`stride ≤ 128`):
/// running minima `cost << 7 | level` in `u16`, 16 per instruction, the pixels visited in
/// sixteen interleaved classes (pixel `x + 16` reads exactly the vectors pixel `x` wrote, one
/// vector along). The same order as `cost << 16 | level` (smaller cost, then smaller level),
/// so the same levels.
///
/// # Safety
/// The CPU must support AVX2; every sum in `sums` is below 512.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn right_winners_narrow(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    width: usize,
) {
    let (stride, levels) = (params.stride, params.levels);
    assert!(
        stride.is_multiple_of(16)
            && levels <= stride
            && stride <= 128
            && sums.len() >= width * stride
            && params.reference_valid.len() >= width
    );
    // Entry `width − 1 − x + k` holds level k of pixel x (reversed target index − min_d).
    let len = width + stride;
    scratch.right_narrow.clear();
    scratch.right_narrow.resize(len, u16::MAX);
    level_tags(&mut scratch.narrow_tags, stride, levels, u16::MAX);
    let (packed, tags) = (
        scratch.right_narrow.as_mut_ptr(),
        scratch.narrow_tags.as_ptr(),
    );
    for class in 0..16.min(width) {
        for x in (class..width).step_by(16) {
            if !params.reference_valid[x] {
                continue;
            }
            let row = sums.as_ptr().wrapping_add(x * stride);
            let window = packed.wrapping_add(width - 1 - x);
            for v in (0..stride).step_by(16) {
                // SAFETY: x·stride + v + 16 ≤ sums.len(); width − 1 − x + v + 16 ≤ len; v + 16
                // ≤ stride for the tags.
                unsafe {
                    let costs = _mm256_loadu_si256(row.add(v) as *const __m256i);
                    let candidate = _mm256_or_si256(
                        _mm256_slli_epi16::<7>(costs),
                        _mm256_loadu_si256(tags.add(v) as *const __m256i),
                    );
                    let entry = window.add(v) as *mut __m256i;
                    _mm256_storeu_si256(
                        entry,
                        _mm256_min_epu16(_mm256_loadu_si256(entry), candidate),
                    );
                }
            }
        }
    }
    narrow_right_levels(scratch, params.min_disparity, width, len);
}

/// [`right_winners_narrow`] and [`winner`] of every pixel in one pass over the sums (each
/// key `sum << 7 | level` made once for both): the target pixels' levels in
/// `scratch.right_level`, every reference pixel's `(best level, best, second)` in
/// `scratch.minima`. `padding` as for [`winner`]. Returns `false` (nothing done) for strides
/// other than 32, 64, 96 and 128.
///
/// # Safety
/// The CPU must support AVX2; every sum in `sums` is below 512.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn winners_narrow(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    width: usize,
    padding: &[u16; 32],
) -> bool {
    // SAFETY: forwarded.
    unsafe {
        match params.stride {
            32 => winners_with::<2>(sums, params, scratch, width, padding),
            64 => winners_with::<4>(sums, params, scratch, width, padding),
            96 => winners_with::<6>(sums, params, scratch, width, padding),
            128 => winners_with::<8>(sums, params, scratch, width, padding),
            _ => return false,
        }
    }
    true
}

/// [`winners_narrow`] for a stride of `16·C` levels.
///
/// # Safety
/// As [`winners_narrow`].
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn winners_with<const C: usize>(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    width: usize,
    padding: &[u16; 32],
) {
    let stride = 16 * C;
    assert!(
        params.stride == stride
            && params.levels <= stride
            && sums.len() >= width * stride
            && params.reference_valid.len() >= width
    );
    let len = width + stride;
    scratch.right_narrow.clear();
    scratch.right_narrow.resize(len, u16::MAX);
    scratch.minima.clear();
    scratch.minima.resize(width, (0, 0, 0));
    let packed = scratch.right_narrow.as_mut_ptr();
    let load = |p: *const u16| {
        // SAFETY: every caller's `p + 16` lies inside its buffer.
        unsafe { _mm256_loadu_si256(p as *const __m256i) }
    };
    // The last 32 levels' padding: `NO_SUM << 7` for the winner (never wins, see [`winner`]),
    // all ones for the target pixels' minima (never smaller, see `level_tags`).
    let winner_pad =
        [0, 1].map(|i| _mm256_slli_epi16::<7>(load(padding.as_ptr().wrapping_add(16 * i))));
    let right_pad = [0, 1].map(|i| {
        _mm256_cmpgt_epi16(
            load(padding.as_ptr().wrapping_add(16 * i)),
            _mm256_setzero_si256(),
        )
    });
    let levels = LEVEL_NUMBERS.as_ptr();
    for class in 0..16.min(width) {
        for x in (class..width).step_by(16) {
            let row = sums.as_ptr().wrapping_add(x * stride);
            let window = packed.wrapping_add(width - 1 - x);
            let matched = params.reference_valid[x];
            let mut first = _mm256_set1_epi16(-1);
            let mut second = first;
            for c in 0..C {
                // SAFETY: x·stride + 16c + 16 ≤ sums.len(); width − 1 − x + 16c + 16 ≤ len;
                // 16c + 16 ≤ 128 level numbers.
                unsafe {
                    let key = _mm256_or_si256(
                        _mm256_slli_epi16::<7>(load(row.add(16 * c))),
                        load(levels.add(16 * c)),
                    );
                    let (winner_key, right_key) = if c + 2 >= C {
                        let i = c + 2 - C;
                        (
                            _mm256_or_si256(key, winner_pad[i]),
                            _mm256_or_si256(key, right_pad[i]),
                        )
                    } else {
                        (key, key)
                    };
                    second = _mm256_min_epu16(second, _mm256_max_epu16(first, winner_key));
                    first = _mm256_min_epu16(first, winner_key);
                    if matched {
                        let entry = window.add(16 * c) as *mut __m256i;
                        _mm256_storeu_si256(
                            entry,
                            _mm256_min_epu16(_mm256_loadu_si256(entry), right_key),
                        );
                    }
                }
            }
            scratch.minima[x] = winner_of_keys(first, second);
        }
    }
    narrow_right_levels(scratch, params.min_disparity, width, len);
}

/// Each target column's winning level from the packed keys `sum << 7 | level` of
/// `scratch.right_narrow` (`len` entries by reversed target index), `u16::MAX` where none.
fn narrow_right_levels(scratch: &mut RowScratch, min_disparity: i32, width: usize, len: usize) {
    scratch.right_level.clear();
    scratch.right_level.extend((0..width as i64).map(|r| {
        let entry = r - min_disparity as i64;
        if (0..len as i64).contains(&entry) {
            match scratch.right_narrow[entry as usize] {
                u16::MAX => u16::MAX,
                packed => packed & 0x7f,
            }
        } else {
            u16::MAX
        }
    }));
}

/// `0, 1, …, 127`.
const LEVEL_NUMBERS: [u16; 128] = {
    let mut t = [0u16; 128];
    let mut k = 0;
    while k < 128 {
        t[k] = k as u16;
        k += 1;
    }
    t
};

/// The first level with the smallest cost, that cost and the smallest cost more than one
/// level away (`u16::MAX` if none): [`super::first_minimum`] and [`super::second_minimum`]
/// of `costs[..levels]`.
///
/// # Safety
/// The CPU must support AVX2.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn minima(costs: &[u16], levels: usize) -> (usize, u16, u16) {
    assert!(costs.len().is_multiple_of(16) && (1..=costs.len()).contains(&levels));
    let chunks = levels.div_ceil(16);
    let lane = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    // All ones on the lanes of chunk c at or beyond `levels`.
    let padding = |c: usize| {
        let k = _mm256_add_epi16(lane, _mm256_set1_epi16((16 * c) as i16));
        let last = _mm256_set1_epi16((levels - 1) as i16);
        // k > levels − 1 (unsigned): max(k, last) ≠ last.
        _mm256_xor_si256(
            _mm256_cmpeq_epi16(_mm256_max_epu16(k, last), last),
            _mm256_set1_epi16(-1),
        )
    };
    let p = costs.as_ptr();
    let load = |c: usize| {
        // SAFETY: chunk c reads entries 16c..16c + 16 ≤ costs.len().
        let v = unsafe { _mm256_loadu_si256(p.add(16 * c) as *const __m256i) };
        if 16 * (c + 1) > levels {
            _mm256_or_si256(v, padding(c))
        } else {
            v
        }
    };
    let mut minimum = _mm256_set1_epi16(-1);
    for c in 0..chunks {
        minimum = _mm256_min_epu16(minimum, load(c));
    }
    let best = horizontal_min_u16(minimum);
    let target = _mm256_set1_epi16(best as i16);
    let mut best_level = usize::MAX;
    for c in (0..chunks).rev() {
        let hits = _mm256_movemask_epi8(_mm256_cmpeq_epi16(load(c), target)) as u32;
        let level = 16 * c + hits.trailing_zeros() as usize / 2;
        best_level = if hits != 0 { level } else { best_level };
    }
    let best_level = best_level.min(levels - 1);
    // Lanes whose level k has k − (best_level − 1) in 0..=2 (wrapping) are left out.
    let below = _mm256_set1_epi16((best_level as u16).wrapping_sub(1) as i16);
    let two = _mm256_set1_epi16(2);
    let mut second = _mm256_set1_epi16(-1);
    for c in 0..chunks {
        let k = _mm256_add_epi16(lane, _mm256_set1_epi16((16 * c) as i16));
        let distance = _mm256_sub_epi16(k, below);
        let near = _mm256_cmpeq_epi16(_mm256_min_epu16(distance, two), distance);
        second = _mm256_min_epu16(second, _mm256_or_si256(load(c), near));
    }
    (best_level, best, horizontal_min_u16(second))
}

/// Smallest of 16 `u16` lanes.
#[inline]
#[target_feature(enable = "avx2")]
fn horizontal_min_u16(v: __m256i) -> u16 {
    let x = _mm_min_epu16(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    _mm_extract_epi16::<0>(_mm_minpos_epu16(x)) as u16
}

/// Above every sum of the fast sweep (at most 2·255), below `i16::MAX` + 1: the padding
/// levels' sum in [`winner`].
pub(super) const NO_SUM: u16 = 0x7fff;

/// [`minima`] in one pass over a pixel's sums, for sums below 512 (the fast sweep's): per
/// lane (levels `≡ lane mod 16`) the smallest sum, its first level and the smallest sum at
/// the lane's other levels; a lane whose smallest sum sits next to the winner gives its
/// second smallest. `sums`: the pixel's `stride` entries (a multiple of 32); `padding`: the
/// last 32 levels' [`NO_SUM`] on the padding ones, else 0.
///
/// # Safety
/// The CPU must support AVX2; every sum is below 512.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn winner(sums: &[u16], padding: &[u16; 32]) -> (usize, u16, u16) {
    let stride = sums.len();
    assert!(stride.is_multiple_of(32) && stride >= 32);
    let (sums, padding) = (sums.as_ptr(), padding.as_ptr());
    // SAFETY: `stride` sums, 32 padding entries.
    unsafe {
        match stride {
            32 => return winner_narrow::<2>(sums, padding),
            64 => return winner_narrow::<4>(sums, padding),
            96 => return winner_narrow::<6>(sums, padding),
            128 => return winner_narrow::<8>(sums, padding),
            _ => {}
        }
    }
    // Per lane (levels ≡ lane mod 16) the smallest sum, its first level, and the smallest sum
    // at the lane's other levels (every sum ≤ 510 < 0x7fff: signed compares).
    let none = _mm256_set1_epi16(NO_SUM as i16);
    let (mut lane_min, mut lane_second, mut lane_level) = (none, none, _mm256_set1_epi16(-1));
    let mut level = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let sixteen = _mm256_set1_epi16(16);
    let mut o = 0;
    while o < stride {
        // SAFETY: o + 16 ≤ stride; the padding's o + 32 − stride + 16 ≤ 32.
        let mut v = unsafe { _mm256_loadu_si256(sums.add(o) as *const __m256i) };
        if o + 32 >= stride {
            // The padding levels (last chunk only) never win.
            v = _mm256_or_si256(v, unsafe {
                _mm256_loadu_si256(padding.add(o + 32 - stride) as *const __m256i)
            });
        }
        let smaller = _mm256_cmpgt_epi16(lane_min, v);
        lane_second = _mm256_min_epu16(lane_second, _mm256_max_epu16(lane_min, v));
        lane_min = _mm256_min_epu16(lane_min, v);
        lane_level = _mm256_blendv_epi8(lane_level, level, smaller);
        level = _mm256_add_epi16(level, sixteen);
        o += 16;
    }
    lane_minima(lane_min, lane_second, lane_level)
}

/// [`winner`] for `stride = 16·C ≤ 128`: per lane the two smallest keys `sum << 7 |
/// level` (levels below 128, sums below 512: one `u16`; the smaller sum, then the smaller
/// level, as the first minimum), the padding levels' keys (`0x7fff << 7 | level`) above every
/// real one.
///
/// # Safety
/// As [`winner`]; `sums` and `padding` hold `16·C` and 32 entries.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn winner_narrow<const C: usize>(
    sums: *const u16,
    padding: *const u16,
) -> (usize, u16, u16) {
    let mut first = _mm256_set1_epi16(-1);
    let mut second = first;
    for c in 0..C {
        // SAFETY: 16c + 16 ≤ stride = 16·C; the padding's 16(c + 2 − C) + 16 ≤ 32.
        unsafe {
            let mut v = _mm256_loadu_si256(sums.add(16 * c) as *const __m256i);
            if c + 2 >= C {
                // The padding levels (last 32 only) never win.
                let pad = padding.add(16 * (c + 2 - C)) as *const __m256i;
                v = _mm256_or_si256(v, _mm256_loadu_si256(pad));
            }
            let key = _mm256_or_si256(
                _mm256_slli_epi16::<7>(v),
                _mm256_loadu_si256(LEVEL_NUMBERS.as_ptr().add(16 * c) as *const __m256i),
            );
            second = _mm256_min_epu16(second, _mm256_max_epu16(first, key));
            first = _mm256_min_epu16(first, key);
        }
    }
    winner_of_keys(first, second)
}

/// The winner from the lanes' smallest and second smallest keys `sum << 7 | level`.
#[inline]
#[target_feature(enable = "avx2")]
fn winner_of_keys(first: __m256i, second: __m256i) -> (usize, u16, u16) {
    let best = horizontal_min_u16(first);
    let best_level = best & 0x7f;
    // Levels best − 1, best, best + 1 lie in three different lanes, one level in each; a lane
    // whose smallest key sits on one of them gives its second smallest (at another level).
    let below = _mm256_set1_epi16(best_level.wrapping_sub(1) as i16);
    let distance = _mm256_sub_epi16(_mm256_and_si256(first, _mm256_set1_epi16(0x7f)), below);
    let two = _mm256_set1_epi16(2);
    let near = _mm256_cmpeq_epi16(_mm256_min_epu16(distance, two), distance);
    let second = horizontal_min_u16(_mm256_blendv_epi8(first, second, near));
    // Padding keys are at least `NO_SUM << 7` (0xff80 in 16 bits).
    let second = if second >= NO_SUM << 7 {
        u16::MAX
    } else {
        second >> 7
    };
    (best_level as usize, best >> 7, second)
}

/// The pixel's minima from its lanes' (levels `≡ lane mod 16`): smallest sum, its first
/// level, smallest sum at the lane's other levels.
#[inline]
#[target_feature(enable = "avx2")]
fn lane_minima(lane_min: __m256i, lane_second: __m256i, lane_level: __m256i) -> (usize, u16, u16) {
    let best = horizontal_min_u16(lane_min);
    let best_v = _mm256_set1_epi16(best as i16);
    // The first level: the smallest of the lanes' first levels with the best sum.
    let other = _mm256_xor_si256(_mm256_cmpeq_epi16(lane_min, best_v), _mm256_set1_epi16(-1));
    let best_level = horizontal_min_u16(_mm256_or_si256(lane_level, other));
    // Levels best − 1, best, best + 1 lie in three different lanes, one level in each; a lane
    // whose smallest sum sits on one of them gives its second smallest (at another level).
    let below = _mm256_set1_epi16(best_level.wrapping_sub(1) as i16);
    let distance = _mm256_sub_epi16(lane_level, below);
    let two = _mm256_set1_epi16(2);
    let near = _mm256_cmpeq_epi16(_mm256_min_epu16(distance, two), distance);
    let second = horizontal_min_u16(_mm256_blendv_epi8(lane_min, lane_second, near));
    let second = if second >= NO_SUM { u16::MAX } else { second };
    (best_level as usize, best, second)
}

/// [`super::gradient_step`] of the pixels `xs` of row `params.y` (their disparities in and
/// out of `disparity`), 8 pixels per instruction: the window's samples gathered, summed per
/// pixel in the scalar step's order, so the bits are the same.
///
/// # Safety
/// The CPU must support AVX2; the image must have fewer than 2³¹ pixels.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn gradient_steps(
    params: &RowRefineParams<'_>,
    width: usize,
    xs: &[u32],
    disparity: &mut [f32],
) {
    let (_, hy) = GRADIENT_HALF_WINDOW;
    let y0 = params.y.saturating_sub(hy);
    let y1 = (params.y + hy + 1).min(params.height);
    assert!(
        params.reference.len() >= y1 * width
            && params.target.len() >= y1 * width
            && disparity.len() >= width
            && y1 * width < i32::MAX as usize
            && xs.iter().all(|&x| (x as usize) < width)
    );
    for group in xs.chunks(8) {
        let mut xv = [0i32; 8];
        let mut dv = [0.0f32; 8];
        for ((v, d), &x) in xv.iter_mut().zip(dv.iter_mut()).zip(group) {
            *v = x as i32;
            *d = disparity[x as usize];
        }
        // SAFETY: 8-entry arrays; the gathers read only pixels of lanes inside the window
        // (0 ≤ x + dx < width, 0 ≤ u + dx, u + dx + 1 < width) in rows y0..y1.
        let refined = unsafe {
            let x = _mm256_loadu_si256(xv.as_ptr() as *const __m256i);
            let d = _mm256_loadu_ps(dv.as_ptr());
            let lanes = _mm256_cmpgt_epi32(_mm256_set1_epi32(group.len() as i32), lane_numbers());
            // Pixels x₀ … x₀ + 7 read their reference samples with one (masked) load.
            let consecutive = group.len() == 8 && group[7] - group[0] == 7;
            gradient_group(params, width, (y0, y1), x, d, lanes, consecutive)
        };
        let mut out = [0.0f32; 8];
        // SAFETY: an 8-entry array.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), refined) };
        for (&x, &v) in group.iter().zip(&out) {
            disparity[x as usize] = v;
        }
    }
}

#[inline]
#[target_feature(enable = "avx2")]
fn lane_numbers() -> __m256i {
    _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7)
}

/// Reference samples `I(x + dx)` of the lanes `lanes` in the row starting at pixel `row`;
/// `consecutive`: `x` holds 8 consecutive pixels.
///
/// # Safety
/// The lanes' pixels lie inside the reference image.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn reference_at(
    params: &RowRefineParams<'_>,
    row: i32,
    x: __m256i,
    consecutive: bool,
    dx: i32,
    lanes: __m256,
) -> __m256 {
    let base = params.reference.as_ptr();
    // SAFETY: forwarded; masked-off lanes are not read (no fault either).
    unsafe {
        if consecutive {
            let x0 = _mm256_cvtsi256_si32(x);
            let at = base.wrapping_offset((row + x0 + dx) as isize);
            _mm256_maskload_ps(at, _mm256_castps_si256(lanes))
        } else {
            let index = _mm256_add_epi32(_mm256_set1_epi32(row + dx), x);
            _mm256_mask_i32gather_ps::<4>(_mm256_setzero_ps(), base, index, lanes)
        }
    }
}

/// `J(start + u[i] + e)` for e in 0..8 as vector e, lane i: one load per lane, transposed.
///
/// # Safety
/// The CPU must support AVX2; `base + start + u[i] .. + 8` lie inside one allocation.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn transposed_samples(base: *const f32, start: i32, u: &[i32; 8]) -> [__m256; 8] {
    // SAFETY: the caller's bounds.
    let v: [__m256; 8] =
        std::array::from_fn(|i| unsafe { _mm256_loadu_ps(base.offset((start + u[i]) as isize)) });
    // Pairs of lanes interleaved, then quadruples: s_e holds sample e of lanes 0–3 (low half)
    // and sample e + 4 of them (high half), s_{e+4} the same of lanes 4–7.
    let t: [__m256; 8] = std::array::from_fn(|i| {
        let (a, b) = (v[2 * (i / 2)], v[2 * (i / 2) + 1]);
        if i % 2 == 0 {
            _mm256_unpacklo_ps(a, b)
        } else {
            _mm256_unpackhi_ps(a, b)
        }
    });
    // t0 = lo(v0, v1), t1 = hi(v0, v1), t2 = lo(v2, v3), …
    let quad = |p: __m256, q: __m256, high: bool| {
        if high {
            _mm256_shuffle_ps::<0xee>(p, q)
        } else {
            _mm256_shuffle_ps::<0x44>(p, q)
        }
    };
    let s = [
        quad(t[0], t[2], false),
        quad(t[0], t[2], true),
        quad(t[1], t[3], false),
        quad(t[1], t[3], true),
        quad(t[4], t[6], false),
        quad(t[4], t[6], true),
        quad(t[5], t[7], false),
        quad(t[5], t[7], true),
    ];
    std::array::from_fn(|e| {
        if e < 4 {
            _mm256_permute2f128_ps::<0x20>(s[e], s[e + 4])
        } else {
            _mm256_permute2f128_ps::<0x31>(s[e - 4], s[e])
        }
    })
}

/// One Gauss–Newton step for the pixels `x` (lanes where `lanes` is all ones) of rows
/// `y0..y1` around `params.y`, from disparities `d`.
///
/// # Safety
/// As [`gradient_steps`], whose bounds it relies on.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn gradient_group(
    params: &RowRefineParams<'_>,
    width: usize,
    (y0, y1): (usize, usize),
    x: __m256i,
    d: __m256,
    lanes: __m256i,
    consecutive: bool,
) -> __m256 {
    let (hx, _) = GRADIENT_HALF_WINDOW;
    let w = _mm256_set1_epi32(width as i32);
    let one_i = _mm256_set1_epi32(1);
    let t = _mm256_sub_ps(_mm256_cvtepi32_ps(x), d);
    let t0 = _mm256_floor_ps(t);
    let fraction = _mm256_sub_ps(t, t0);
    let u = _mm256_cvttps_epi32(t0);
    let h = _mm256_set1_epi32(hx as i32);
    let zero = _mm256_setzero_si256();
    let dx_lo = _mm256_max_epi32(
        _mm256_sub_epi32(zero, h),
        _mm256_max_epi32(_mm256_sub_epi32(zero, x), _mm256_sub_epi32(zero, u)),
    );
    let dx_hi = _mm256_min_epi32(
        h,
        _mm256_min_epi32(
            _mm256_sub_epi32(_mm256_sub_epi32(w, x), one_i),
            _mm256_sub_epi32(_mm256_sub_epi32(w, u), _mm256_set1_epi32(2)),
        ),
    );
    // a ≤ b ⇔ !(a > b)
    let le = |a: __m256i, b: __m256i| _mm256_andnot_si256(_mm256_cmpgt_epi32(a, b), lanes);
    let active = le(dx_lo, dx_hi);
    let none = _mm256_setzero_ps();
    let (mut n, mut sum_r, mut sum_g, mut sum_rg, mut sum_gg) = (none, none, none, none, none);
    // The lanes whose window holds column offset dx.
    let window = |dx: i32| {
        let dxv = _mm256_set1_epi32(dx);
        _mm256_castsi256_ps(_mm256_and_si256(
            _mm256_and_si256(active, le(dx_lo, dxv)),
            le(dxv, dx_hi),
        ))
    };
    let (first, last) = (-(hx as i32), hx as i32);
    // The windows of dx = first..=last (the same in every row), then none.
    let windows: [__m256; 2 * GRADIENT_HALF_WINDOW.0 + 2] = std::array::from_fn(|i| {
        let dx = first + i as i32;
        if dx <= last {
            window(dx)
        } else {
            none
        }
    });
    // Where every active lane's 8 target samples from u − hx lie inside the image in every
    // row, they come by one load per lane and a transpose instead of gathers (the lanes of a
    // window read the same samples either way; the others are not summed). The inactive
    // lanes load an active lane's samples.
    let mut lane_u = [0i32; 8];
    // SAFETY: an 8-entry array.
    unsafe { _mm256_storeu_si256(lane_u.as_mut_ptr() as *mut __m256i, u) };
    let act = _mm256_movemask_ps(_mm256_castsi256_ps(active)) as u32;
    let loads = act != 0 && hx <= 3 && {
        let some = lane_u[act.trailing_zeros() as usize];
        for (i, lane) in lane_u.iter_mut().enumerate() {
            if act >> i & 1 == 0 {
                *lane = some;
            }
        }
        let (lo, hi) = (lane_u.iter().min(), lane_u.iter().max());
        let (lo, hi) = (*lo.unwrap_or(&0) as i64, *hi.unwrap_or(&0) as i64);
        (y0 * width) as i64 + lo - hx as i64 >= 0
            && ((y1 - 1) * width) as i64 + hi - hx as i64 + 8 <= params.target.len() as i64
    };
    for yy in y0..y1 {
        let row = (yy * width) as i32;
        let target_index = _mm256_add_epi32(_mm256_set1_epi32(row), u);
        // Target samples at u + e, e = dx and dx + 1: J(u + dx + 1) is the next column's
        // J(u + dx), gathered once for the lanes of either.
        let target_at = |e: i32, lanes: __m256| {
            let index = _mm256_add_epi32(target_index, _mm256_set1_epi32(e));
            // SAFETY: lanes of `lanes` index pixels of row yy (the caller's bounds).
            unsafe { _mm256_mask_i32gather_ps::<4>(none, params.target.as_ptr(), index, lanes) }
        };
        // SAFETY: `loads` checked that every lane's 8 samples lie inside the target image.
        let samples = loads.then(|| unsafe {
            transposed_samples(params.target.as_ptr(), row - hx as i32, &lane_u)
        });
        let sample = |e: i32| samples.as_ref().map(|t| t[(e + hx as i32) as usize]);
        let mut k = windows[0];
        let mut j0 = sample(first).unwrap_or_else(|| target_at(first, k));
        for dx in first..=last {
            let k_next = windows[(dx + 1 - first) as usize];
            let j1 = sample(dx + 1).unwrap_or_else(|| target_at(dx + 1, _mm256_or_ps(k, k_next)));
            let kf = k;
            // SAFETY: as above, for the reference row.
            let r_value = unsafe { reference_at(params, row, x, consecutive, dx, kf) };
            let g = _mm256_sub_ps(j1, j0);
            let r = _mm256_sub_ps(r_value, _mm256_add_ps(j0, _mm256_mul_ps(fraction, g)));
            let ok = _mm256_and_ps(kf, _mm256_cmp_ps::<_CMP_ORD_Q>(r, r));
            // The other lanes add +0.0 (r, g and their products zeroed), which leaves a sum
            // as it is: a sum from +0.0 is never −0.0. Where r is a number, so is g.
            let (r, g) = (_mm256_and_ps(r, ok), _mm256_and_ps(g, ok));
            n = _mm256_add_ps(n, _mm256_and_ps(_mm256_set1_ps(1.0), ok));
            sum_r = _mm256_add_ps(sum_r, r);
            sum_g = _mm256_add_ps(sum_g, g);
            sum_rg = _mm256_add_ps(sum_rg, _mm256_mul_ps(r, g));
            sum_gg = _mm256_add_ps(sum_gg, _mm256_mul_ps(g, g));
            (k, j0) = (k_next, j1);
        }
    }
    let curvature = _mm256_sub_ps(sum_gg, _mm256_div_ps(_mm256_mul_ps(sum_g, sum_g), n));
    let stepping = _mm256_and_ps(
        _mm256_and_ps(
            _mm256_castsi256_ps(active),
            _mm256_cmp_ps::<_CMP_GE_OQ>(n, _mm256_set1_ps(3.0)),
        ),
        _mm256_cmp_ps::<_CMP_GT_OQ>(curvature, _mm256_set1_ps(f32::EPSILON)),
    );
    let numerator = _mm256_sub_ps(sum_rg, _mm256_div_ps(_mm256_mul_ps(sum_r, sum_g), n));
    let step = _mm256_div_ps(_mm256_sub_ps(none, numerator), curvature);
    let step = _mm256_min_ps(
        _mm256_max_ps(step, _mm256_set1_ps(-0.5)),
        _mm256_set1_ps(0.5),
    );
    _mm256_blendv_ps(d, _mm256_add_ps(d, step), stepping)
}

/// The level numbers `0..levels` in `tags`, then `all_ones` (never smaller) on the padding
/// levels up to `stride`.
fn level_tags<T: Copy + TryFrom<usize>>(
    tags: &mut Vec<T>,
    stride: usize,
    levels: usize,
    all_ones: T,
) {
    tags.clear();
    tags.extend((0..stride).map(|k| {
        if k < levels {
            T::try_from(k).unwrap_or(all_ones)
        } else {
            all_ones
        }
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lane i of vector e is sample `start + u[i] + e`.
    #[test]
    fn transposed_samples_are_the_lanes_samples() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("SKIP: no AVX2");
            return;
        }
        let image: Vec<f32> = (0..200).map(|i| i as f32 * 1.5 - 7.0).collect();
        let u = [3, 0, 17, 17, 90, 41, 5, 150];
        let start = 20;
        // SAFETY: AVX2 checked; every lane reads 8 samples inside `image`.
        let vectors = unsafe { transposed_samples(image.as_ptr(), start, &u) };
        for (e, v) in vectors.iter().enumerate() {
            let mut lanes = [0.0f32; 8];
            // SAFETY: an 8-entry array.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *v) };
            for (i, &lane) in lanes.iter().enumerate() {
                assert_eq!(
                    lane,
                    image[(start + u[i]) as usize + e],
                    "sample {e}, lane {i}"
                );
            }
        }
    }
}
