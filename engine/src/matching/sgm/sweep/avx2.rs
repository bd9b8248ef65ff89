//! The sweep's kernels for CPUs with AVX2 but without AVX-512: 32 levels per instruction,
//! the same bits as [`super::pixel_scalar`] and [`super::cost_row_scalar`].
//!
//! AVX2 has no byte popcount, so the matching costs come from nibble planes of the target
//! signatures: for a fixed reference nibble `n`, `popcount(n ^ t)` is a 16-entry table of
//! the target nibble `t`, which `VPSHUFB` looks up for 32 levels at once.

use std::arch::x86_64::*;

/// `popcount(n ^ t)` at byte `t` (and `16 + t`: both 128-bit lanes) of row `n`.
static NIBBLE_DISTANCES: [[u8; 32]; 16] = {
    let mut table = [[0u8; 32]; 16];
    let mut n = 0;
    while n < 16 {
        let mut t = 0;
        while t < 32 {
            table[n][t] = ((n ^ (t % 16)) as u8).count_ones() as u8;
            t += 1;
        }
        n += 1;
    }
    table
};

/// [`super::cost_row_scalar`] from nibble planes (`planes` as [`super::fill_planes`]
/// fills them with 4 bits per plane), for `plane_count` nibble planes.
///
/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn cost_row(
    reference: &[u64],
    reference_valid: &[bool],
    planes: &[u8],
    plane_len: usize,
    plane_count: usize,
    invalid: &[u8],
    tail: &[u8],
    stride: usize,
    out: &mut [u8],
) {
    macro_rules! with {
        ($np:literal) => {
            // SAFETY: forwarded.
            unsafe {
                cost_row_with::<$np>(
                    reference,
                    reference_valid,
                    planes,
                    plane_len,
                    invalid,
                    tail,
                    stride,
                    out,
                )
            }
        };
    }
    match plane_count {
        ..=2 => with!(2),
        3..=4 => with!(4),
        5..=6 => with!(6),
        7..=8 => with!(8),
        9..=10 => with!(10),
        11..=12 => with!(12),
        13..=14 => with!(14),
        _ => with!(16),
    }
}

/// [`cost_row`] for `NP` nibble planes.
///
/// # Safety
/// As [`cost_row`].
#[inline]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn cost_row_with<const NP: usize>(
    reference: &[u64],
    reference_valid: &[bool],
    planes: &[u8],
    plane_len: usize,
    invalid: &[u8],
    tail: &[u8],
    stride: usize,
    out: &mut [u8],
) {
    let width = reference.len();
    assert!(
        stride.is_multiple_of(32)
            && reference_valid.len() >= width
            && out.len() >= width * stride
            && planes.len() >= NP * plane_len
            && invalid.len() >= plane_len
            && plane_len >= width + stride
            && tail.len() >= stride
    );
    let (pp, ip, tp) = (planes.as_ptr(), invalid.as_ptr(), tail.as_ptr());
    let load = |p: *const u8| {
        // SAFETY: every caller's `p + 32` lies inside its buffer (bounds above).
        unsafe { _mm256_loadu_si256(p as *const __m256i) }
    };
    for x in 0..width {
        let dst = out.as_mut_ptr().wrapping_add(x * stride);
        if !reference_valid[x] {
            out[x * stride..(x + 1) * stride].copy_from_slice(&tail[..stride]);
            continue;
        }
        let first = width - 1 - x;
        let tables: [__m256i; NP] = std::array::from_fn(|n| {
            let nibble = (reference[x] >> (4 * (n % 16))) as usize & 15;
            load(NIBBLE_DISTANCES[nibble].as_ptr())
        });
        let mut o = 0;
        while o < stride {
            // SAFETY: first + o + 32 ≤ first + stride ≤ plane_len in every plane, o + 32 ≤
            // stride for `tail` and this pixel's `dst`.
            unsafe {
                let mut distance = _mm256_setzero_si256();
                for (n, &table) in tables.iter().enumerate() {
                    let t = load(pp.add(n * plane_len + first + o));
                    distance = _mm256_add_epi8(distance, _mm256_shuffle_epi8(table, t));
                }
                let flagged = _mm256_max_epu8(distance, load(ip.add(first + o)));
                let cost = _mm256_max_epu8(flagged, load(tp.add(o)));
                _mm256_storeu_si256(dst.add(o) as *mut __m256i, cost);
            }
            o += 32;
        }
    }
}

/// [`super::pixel_scalar`], 32 levels per instruction (`cost.len()` a multiple of 32).
///
/// `stream`: park with streaming stores (`parked` 32-byte aligned).
///
/// # Safety
/// As [`super::pixel_scalar`]; the CPU must support AVX2.
#[inline]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn pixel<const N: usize, const FINISH: bool>(
    cost: &[u8],
    previous: &[*const u8; N],
    previous_min: &[u8; N],
    p1: u8,
    p2: &[u8; N],
    out: &[*mut u8; N],
    parked: &mut [u8],
    sums: &mut [u16],
    stream: bool,
    finish: &mut Winner,
) -> [u8; N] {
    let stride = cost.len();
    assert!(
        stride.is_multiple_of(32)
            && parked.len() >= stride
            && sums.len() >= stride
            && N <= 4
            && (!stream || parked.as_ptr().align_offset(32) == 0)
            && (!FINISH || finish.padding.len() >= 32)
    );
    let p1 = _mm256_set1_epi8(p1 as i8);
    let jump: [__m256i; N] =
        std::array::from_fn(|i| _mm256_set1_epi8(previous_min[i].saturating_add(p2[i]) as i8));
    let subtract: [__m256i; N] = std::array::from_fn(|i| _mm256_set1_epi8(previous_min[i] as i8));
    let mut minimum = [_mm256_set1_epi8(-1); N];
    let (cp, fp, sp) = (cost.as_ptr(), parked.as_mut_ptr(), sums.as_mut_ptr());
    let pads = _mm256_set1_epi8(-1);
    let load = |p: *const u8| {
        // SAFETY: the caller's bounds (32 entries from `p` inside a vector).
        unsafe { _mm256_loadu_si256(p as *const __m256i) }
    };
    let mut h_before = pads;
    // The horizontal vector holds stride.next_multiple_of(64) ≥ 32 entries.
    let mut h_same = load(previous[0]);
    let mut o = 0;
    while o < stride {
        // SAFETY: o + 32 ≤ stride (+ 2 for the padded vectors), as the caller guarantees.
        unsafe {
            let c = load(cp.add(o));
            let h_next = if o + 32 < stride {
                load(previous[0].add(o + 32))
            } else {
                pads
            };
            let mut pairs = [_mm256_setzero_si256(); 2];
            for i in 0..N {
                let (neighbours, same) = if i == 0 {
                    // The vector just written (the previous pixel), shifted by a lane in
                    // registers: misaligned loads of a pending store would stall.
                    let below = _mm256_alignr_epi8::<15>(
                        h_same,
                        _mm256_permute2x128_si256::<0x03>(h_same, h_before),
                    );
                    let above = _mm256_alignr_epi8::<1>(
                        _mm256_permute2x128_si256::<0x21>(h_same, h_next),
                        h_same,
                    );
                    (_mm256_min_epu8(below, above), h_same)
                } else {
                    let p = previous[i].add(o);
                    (_mm256_min_epu8(load(p), load(p.add(2))), load(p.add(1)))
                };
                // min(b + P1, a + P1) = min(b, a) + P1 (saturating: monotonic).
                let smooth = _mm256_min_epu8(
                    _mm256_min_epu8(same, jump[i]),
                    _mm256_adds_epu8(neighbours, p1),
                );
                let l = _mm256_sub_epi8(_mm256_add_epi8(c, smooth), subtract[i]);
                let at = if i == 0 { o } else { o + 1 };
                _mm256_storeu_si256(out[i].add(at) as *mut __m256i, l);
                minimum[i] = _mm256_min_epu8(minimum[i], l);
                pairs[i / 2] = if i % 2 == 0 {
                    l
                } else {
                    _mm256_add_epi8(pairs[i / 2], l)
                };
            }
            let own = if N > 2 {
                _mm256_adds_epu8(pairs[0], pairs[1])
            } else {
                pairs[0]
            };
            if FINISH {
                let widen = |v: __m128i| _mm256_cvtepu8_epi16(v);
                let low = _mm256_add_epi16(
                    widen(_mm_loadu_si128(fp.add(o) as *const __m128i)),
                    widen(_mm256_castsi256_si128(own)),
                );
                let high = _mm256_add_epi16(
                    widen(_mm_loadu_si128(fp.add(o + 16) as *const __m128i)),
                    widen(_mm256_extracti128_si256::<1>(own)),
                );
                _mm256_storeu_si256(sp.add(o) as *mut __m256i, low);
                _mm256_storeu_si256(sp.add(o + 16) as *mut __m256i, high);
            } else if stream {
                _mm256_stream_si256(fp.add(o) as *mut __m256i, own);
            } else {
                _mm256_storeu_si256(fp.add(o) as *mut __m256i, own);
            }
            (h_before, h_same) = (h_same, h_next);
        }
        o += 32;
    }
    if FINISH {
        // SAFETY: `sums` holds `stride` entries, `padding` 32.
        finish.minima = unsafe { winner_of(sp, stride, finish.padding.as_ptr()) };
    }
    let m: [__m256i; 4] = std::array::from_fn(|i| minimum[if N == 4 { i } else { i % N }]);
    let found = horizontal_min4_u8(m);
    std::array::from_fn(|i| found[i])
}

/// Above every completed sum (at most 2·255), below `i16::MAX` + 1: the padding levels'
/// sum in the lane minima of [`pixel`].
const NO_SUM: u16 = 0x7fff;

/// What the completing pass's [`pixel`] finds besides the sums.
pub(in crate::matching::sgm) struct Winner<'a> {
    /// [`NO_SUM`] on the padding levels of a pixel's last 32-level chunk, else 0.
    pub padding: &'a [u16],
    /// The winner-take-all of the pixel's sums: the first level with the smallest sum, that
    /// sum and the smallest sum more than one level away (`u16::MAX` if none), as the
    /// refinement's `first_minimum` and `second_minimum` find them.
    pub minima: (usize, u16, u16),
}

/// [`Winner::minima`] of the `stride` sums at `sums` (just written: in L1), `padding` the
/// last 32 levels' [`Winner::padding`].
///
/// # Safety
/// `sums` and `padding` hold `stride` and 32 entries; the CPU must support AVX2.
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn winner_of(
    sums: *const u16,
    stride: usize,
    padding: *const u16,
) -> (usize, u16, u16) {
    // SAFETY: forwarded.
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

/// [`winner_of`] for `stride = 16·C ≤ 128`: per lane the two smallest keys `sum << 7 |
/// level` (levels below 128, sums below 512: one `u16`; the smaller sum, then the smaller
/// level, as the first minimum), the padding levels' keys (`0x7fff << 7 | level`) above every
/// real one.
///
/// # Safety
/// As [`winner_of`].
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn winner_narrow<const C: usize>(
    sums: *const u16,
    padding: *const u16,
) -> (usize, u16, u16) {
    const LEVELS: [u16; 128] = {
        let mut t = [0u16; 128];
        let mut k = 0;
        while k < 128 {
            t[k] = k as u16;
            k += 1;
        }
        t
    };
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
                _mm256_loadu_si256(LEVELS.as_ptr().add(16 * c) as *const __m256i),
            );
            second = _mm256_min_epu16(second, _mm256_max_epu16(first, key));
            first = _mm256_min_epu16(first, key);
        }
    }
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

/// Smallest of 16 `u16` lanes.
#[inline]
#[target_feature(enable = "avx2")]
fn horizontal_min_u16(v: __m256i) -> u16 {
    let x = _mm_min_epu16(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    _mm_extract_epi16::<0>(_mm_minpos_epu16(x)) as u16
}

/// The smallest of the 32 `u8` lanes of each of four vectors.
#[inline]
#[target_feature(enable = "avx2")]
fn horizontal_min4_u8(m: [__m256i; 4]) -> [u8; 4] {
    let half =
        |v: __m256i| _mm_min_epu8(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    let [a, b, c, d] = m.map(half);
    // Quadwords [a0 a1] [b0 b1] → [a b] with each side's two quadwords reduced, then dwords.
    let ab = _mm_min_epu8(_mm_unpacklo_epi64(a, b), _mm_unpackhi_epi64(a, b));
    let cd = _mm_min_epu8(_mm_unpacklo_epi64(c, d), _mm_unpackhi_epi64(c, d));
    // ab = [A0 A1 B0 B1], cd = [C0 C1 D0 D1] (dwords) → [A C B D], each reduced.
    let (low, high) = (_mm_unpacklo_epi32(ab, cd), _mm_unpackhi_epi32(ab, cd));
    let mut v = _mm_min_epu8(_mm_unpacklo_epi64(low, high), _mm_unpackhi_epi64(low, high));
    v = _mm_min_epu8(v, _mm_srli_epi32::<16>(v));
    v = _mm_min_epu8(v, _mm_srli_epi32::<8>(v));
    // Byte 0 of each dword, in the order A, B, C, D.
    let gather = _mm_setr_epi8(0, 8, 4, 12, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1);
    (_mm_cvtsi128_si32(_mm_shuffle_epi8(v, gather)) as u32).to_le_bytes()
}
