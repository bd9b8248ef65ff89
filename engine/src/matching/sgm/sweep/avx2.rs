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
    // Without padding levels (`levels == stride`) the tail adds nothing.
    let padded = tail[..stride].iter().any(|&t| t != 0);
    macro_rules! call {
        ($np:literal, $padded:literal) => {
            // SAFETY: forwarded.
            unsafe {
                cost_row_with::<$np, $padded>(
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
    macro_rules! with {
        ($np:literal) => {
            if padded {
                call!($np, true)
            } else {
                call!($np, false)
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

/// [`cost_row`] for `NP` nibble planes; `PADDED`: some of `tail[..stride]` are not 0.
///
/// # Safety
/// As [`cost_row`].
#[inline]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn cost_row_with<const NP: usize, const PADDED: bool>(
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
                let cost = if PADDED {
                    _mm256_max_epu8(flagged, load(tp.add(o)))
                } else {
                    flagged
                };
                _mm256_storeu_si256(dst.add(o) as *mut __m256i, cost);
            }
            o += 32;
        }
    }
}

/// Nibble planes 0..`plane_count` (at most 8: signatures of at most 32 bits) of 32
/// signatures: `planes[p·plane_len + at + e] = (signatures[e] >> 4p) & 15`.
///
/// # Safety
/// The CPU must support AVX2.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn nibble_planes(
    signatures: &[u64; 32],
    planes: &mut [u8],
    plane_len: usize,
    plane_count: usize,
    at: usize,
) {
    assert!(
        plane_count <= 8
            && at + 32 <= plane_len
            && planes.len() >= plane_count.saturating_sub(1) * plane_len + at + 32
    );
    let load = |i: usize| {
        // SAFETY: 4 of the 32 entries from 4i.
        unsafe { _mm256_loadu_si256(signatures.as_ptr().add(4 * i) as *const __m256i) }
    };
    // The low halves of 8 signatures in order, per vector: entries 8i..8i + 8.
    let low_halves = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);
    let packed: [__m256i; 4] = std::array::from_fn(|i| {
        let a = _mm256_permutevar8x32_epi32(load(2 * i), low_halves);
        let b = _mm256_permutevar8x32_epi32(load(2 * i + 1), low_halves);
        _mm256_permute2x128_si256::<0x20>(a, b)
    });
    // Per 128-bit lane (4 entries), dword k = byte k of each entry.
    let by_byte = _mm256_setr_epi8(
        0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15, 0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10,
        14, 3, 7, 11, 15,
    );
    let [a0, a1, a2, a3] = packed.map(|v| _mm256_shuffle_epi8(v, by_byte));
    // Per lane: [a0.k, a1.k, a2.k, a3.k] for byte k, 4-entry groups in lane order
    // (lane 0: groups 0, 2, 4, 6; lane 1: 1, 3, 5, 7), put in order by the permutation.
    let (l01, h01) = (_mm256_unpacklo_epi32(a0, a1), _mm256_unpackhi_epi32(a0, a1));
    let (l23, h23) = (_mm256_unpacklo_epi32(a2, a3), _mm256_unpackhi_epi32(a2, a3));
    let in_order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    let bytes = [
        _mm256_unpacklo_epi64(l01, l23),
        _mm256_unpackhi_epi64(l01, l23),
        _mm256_unpacklo_epi64(h01, h23),
        _mm256_unpackhi_epi64(h01, h23),
    ]
    .map(|v| _mm256_permutevar8x32_epi32(v, in_order));
    let nibble = _mm256_set1_epi8(15);
    for p in 0..plane_count {
        let byte = bytes[p / 2];
        let plane = if p % 2 == 0 {
            _mm256_and_si256(byte, nibble)
        } else {
            _mm256_and_si256(_mm256_srli_epi16::<4>(byte), nibble)
        };
        // SAFETY: p·plane_len + at + 32 ≤ planes.len() (checked above).
        unsafe {
            _mm256_storeu_si256(
                planes.as_mut_ptr().add(p * plane_len + at) as *mut __m256i,
                plane,
            )
        };
    }
}

/// `values[i] = table[values[i]]` for the first multiple of 32 values, `table` constant from
/// entry `16 · tables` on (`tables ≤ 8`); returns how many were done.
///
/// # Safety
/// The CPU must support AVX2.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn look_up(table: &[u8; 256], tables: usize, values: &mut [u8]) -> usize {
    assert!(tables <= 8);
    let rest = _mm256_set1_epi8(table[255] as i8);
    // Entries 16t..16t + 16 in both 128-bit lanes.
    let parts: [__m256i; 8] = std::array::from_fn(|t| {
        // SAFETY: 16t + 16 ≤ 128 ≤ 256 entries.
        unsafe {
            _mm256_broadcastsi128_si256(_mm_loadu_si128(
                table.as_ptr().add(16 * t) as *const __m128i
            ))
        }
    });
    let nibble = _mm256_set1_epi8(15);
    let full = values.len() / 32 * 32;
    for at in (0..full).step_by(32) {
        // SAFETY: at + 32 ≤ values.len().
        unsafe {
            let p = values.as_mut_ptr().add(at) as *mut __m256i;
            let v = _mm256_loadu_si256(p);
            let high = _mm256_and_si256(_mm256_srli_epi16::<4>(v), nibble);
            let low = _mm256_and_si256(v, nibble);
            let mut out = rest;
            for (t, &part) in parts.iter().enumerate().take(tables) {
                let here = _mm256_cmpeq_epi8(high, _mm256_set1_epi8(t as i8));
                out = _mm256_blendv_epi8(out, _mm256_shuffle_epi8(part, low), here);
            }
            _mm256_storeu_si256(p, out);
        }
    }
    full
}

/// A row of [`row`]'s work as raw pointers, laid out as `super::aggregate_row_in` checks:
/// at scan position `s` (image column `x`), the cost, parked and sums vectors of `x` at
/// `x·stride`; the horizontal path's three slots of `hq` entries (slot 0 the zero vector,
/// entries from `stride` on 255, `hq ≥ stride + 32`); row-back path `j`'s previous vector
/// at `previous[j] + s·q`, its minimum at `previous_minima[j] + s`, its new vector at
/// `current[j] + (s + 1)·q` and minimum at `current_minima[j] + s + 1`; its P2 at
/// `p2 + j·width + s` (path 0 the horizontal one).
pub(super) struct Row {
    pub width: usize,
    pub stride: usize,
    pub q: usize,
    pub hq: usize,
    pub p1: u8,
    pub cost: *const u8,
    pub parked: *mut u8,
    pub sums: *mut u16,
    pub horizontal: *mut u8,
    pub previous: [*const u8; 3],
    pub current: [*mut u8; 3],
    pub previous_minima: [*const u8; 3],
    pub current_minima: [*mut u8; 3],
    pub p2: *const u8,
}

/// The `N` path steps of every pixel of a row, the same as [`super::pixel_scalar`] for each
/// in turn, 32 levels per instruction, with the setup between pixels kept to pointer
/// arithmetic (and the parked sums written with plain stores).
///
/// # Safety
/// The CPU must support AVX2; `r` must describe buffers as [`Row`] says, `stride` a
/// multiple of 32.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn row<const N: usize, const FINISH: bool, const BACKWARD: bool>(r: &Row) {
    let (width, stride, q, hq) = (r.width, r.stride, r.q, r.hq);
    assert!((2..=4).contains(&N) && stride.is_multiple_of(32) && hq >= stride + 32);
    let p1 = _mm256_set1_epi8(r.p1 as i8);
    let pads = _mm256_set1_epi8(-1);
    let load = |p: *const u8| {
        // SAFETY: the caller's layout (32 entries from `p` inside a vector).
        unsafe { _mm256_loadu_si256(p as *const __m256i) }
    };
    let mut horizontal_min = 0u8;
    for s in 0..width {
        let x = if BACKWARD { width - 1 - s } else { s };
        // SAFETY (the whole pixel): the caller's layout.
        unsafe {
            let h_previous = if s == 0 {
                r.horizontal as *const u8
            } else {
                r.horizontal.add((1 + ((s - 1) & 1)) * hq)
            };
            let h_out = r.horizontal.add((1 + (s & 1)) * hq);
            let mut previous_min = [horizontal_min; N];
            let mut p2 = [*r.p2.add(s); N];
            let mut previous = [std::ptr::null::<u8>(); N];
            let mut out = [std::ptr::null_mut::<u8>(); N];
            for j in 1..N {
                previous_min[j] = *r.previous_minima[j - 1].add(s);
                p2[j] = *r.p2.add(j * width + s);
                previous[j] = r.previous[j - 1].add(s * q);
                out[j] = r.current[j - 1].add((s + 1) * q);
            }
            let jump: [__m256i; N] = std::array::from_fn(|i| {
                _mm256_set1_epi8(previous_min[i].saturating_add(p2[i]) as i8)
            });
            let subtract: [__m256i; N] =
                std::array::from_fn(|i| _mm256_set1_epi8(previous_min[i] as i8));
            if FINISH && s + super::PREFETCH_AHEAD < width {
                // The parked sums come from far away (the other pass wrote them rows ago).
                let ahead = if BACKWARD {
                    x - super::PREFETCH_AHEAD
                } else {
                    x + super::PREFETCH_AHEAD
                };
                let at = r.parked.add(ahead * stride) as *const i8;
                let mut line = 0;
                while line < stride {
                    _mm_prefetch::<_MM_HINT_T0>(at.add(line));
                    line += 64;
                }
            }
            let (cp, fp, sp) = (
                r.cost.add(x * stride),
                r.parked.add(x * stride),
                r.sums.add(x * stride),
            );
            let mut minimum = [pads; N];
            let mut h_before = pads;
            let mut h_same = load(h_previous);
            let mut o = 0;
            while o < stride {
                let c = load(cp.add(o));
                // Entries from `stride` on are pads (hq ≥ stride + 32).
                let h_next = load(h_previous.add(o + 32));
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
                    if i == 0 {
                        _mm256_storeu_si256(h_out.add(o) as *mut __m256i, l);
                    } else {
                        _mm256_storeu_si256(out[i].add(o + 1) as *mut __m256i, l);
                    }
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
                } else {
                    _mm256_storeu_si256(fp.add(o) as *mut __m256i, own);
                }
                (h_before, h_same) = (h_same, h_next);
                o += 32;
            }
            let m: [__m256i; 4] = std::array::from_fn(|i| minimum[if N == 4 { i } else { i % N }]);
            let found = horizontal_min4_u8(m);
            horizontal_min = found[0];
            for (j, &min) in found.iter().enumerate().take(N).skip(1) {
                *r.current_minima[j - 1].add(s + 1) = min;
            }
        }
    }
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
