//! The fast aggregation of 4 and 8 paths with `u8` path costs (the defaults), for CPUs with
//! AVX-512BW, BITALG and VBMI or with AVX2 (`avx2.rs`); [`Kernel::Scalar`] is its plain
//! reference, bit for bit.
//!
//! Same two passes as the general code (top-down and bottom-up, run at the same time, each
//! aggregating half the paths), with less work around the recurrences:
//! - a pass claims each row before computing it, so it knows whether it comes first (it
//!   *parks* its partial sum) or second (it adds the parked one and refines the row);
//! - the first pass parks the sum of its paths directly as a saturating `u8` per level
//!   (no `u16` sum row, no per-pixel minimum): with `bits + P2 ≤ 127` every path cost is at
//!   most `bits + P2`, so two paths fit a byte exactly and four saturate only far above the
//!   pixel's minimum (sum ≥ 255, against a best level that is typically below 100);
//! - the second pass saturates its own paths' sum to a byte the same way and adds the two
//!   into the `u16` row the refinement reads: `sat(A) + sat(B)` does not depend on which pass
//!   parked (the passes race for rows), so the output is the same in every run and with any
//!   number of threads;
//! - matching costs come from byte planes of the target signatures (`VPOPCNTB`, 64 levels per
//!   instruction), the recurrences run 64 levels per instruction, and the previous pixels of
//!   the paths are plain rows with zero sentinels at both ends (no per-pixel bookkeeping).

use std::sync::Mutex;

use super::{RowResult, SgmPaths, StripProblem, LANES};
// `sweep_with`'s kernel choice as a const parameter, the same numbers as the refinement's.
use crate::matching::refine::PLAIN as SCALAR;
use crate::matching::refine::{refine_row, RowRefineParams, RowScratch, AVX2, AVX512};

#[cfg(target_arch = "x86_64")]
mod avx2;

/// Which compiled kernels run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kernel {
    /// Plain loops: the reference the SIMD kernels are checked against.
    #[cfg_attr(not(test), allow(dead_code))]
    Scalar,
    /// AVX-512BW + BITALG + VBMI, 64 levels per instruction.
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// AVX2, 32 levels per instruction.
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Kernel {
    /// The fastest kernel for `config` on this CPU, if this aggregation applies to it
    /// (4 or 8 paths, no MGM, `u8` path costs, an AVX2 CPU).
    pub(super) fn detect(config: &super::SgmConfig) -> Option<Kernel> {
        if config.mgm
            || !matches!(config.paths, SgmPaths::Four | SgmPaths::Eight)
            || !config.fits_u8_paths()
        {
            return None;
        }
        Self::simd().last().copied()
    }

    /// The SIMD kernels this CPU can run, fastest last.
    pub(super) fn simd() -> Vec<Kernel> {
        #[allow(unused_mut)]
        let mut found = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                found.push(Kernel::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("avx512bitalg")
                && std::arch::is_x86_feature_detected!("avx512vbmi")
            {
                found.push(Kernel::Avx512);
            }
        }
        found
    }
}

/// A row's state between the two passes.
enum Slot<'a> {
    /// Reached by neither pass: the row's share of the parking volume.
    Free(&'a mut [u8]),
    /// Being computed by the first pass.
    Parking,
    /// The first pass's sums, one byte per level.
    Parked(&'a mut [u8]),
    /// Being completed by the second pass.
    Finishing,
    /// Refined: disparity and confidence.
    Done(Vec<f32>, Vec<f32>),
}

/// Matches the rows of `problem` with both passes; `volume` holds `row_bytes` per row.
pub(super) fn match_strip_in(
    problem: &StripProblem<'_>,
    volume: &mut [u8],
    row_bytes: usize,
    kernel: Kernel,
) -> Vec<RowResult> {
    let slots: Vec<Mutex<Slot>> = volume
        .chunks_exact_mut(row_bytes.max(1))
        .take(problem.rows.len())
        .map(|row| Mutex::new(Slot::Free(row)))
        .collect();
    rayon::join(
        || sweep(problem, false, &slots, kernel),
        || sweep(problem, true, &slots, kernel),
    );
    slots
        .into_iter()
        .map(
            |slot| match slot.into_inner().unwrap_or_else(|p| p.into_inner()) {
                Slot::Done(d, c) => Some((d, c)),
                _ => None,
            },
        )
        .collect()
}

fn sweep(problem: &StripProblem<'_>, backward: bool, slots: &[Mutex<Slot>], kernel: Kernel) {
    match kernel {
        Kernel::Scalar => sweep_with::<SCALAR>(problem, backward, slots),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx512` is only chosen after detecting these features.
        Kernel::Avx512 => unsafe { sweep_avx512(problem, backward, slots) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only chosen after detecting AVX2.
        Kernel::Avx2 => unsafe { sweep_avx2(problem, backward, slots) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vbmi,avx512bitalg,avx2,popcnt")]
unsafe fn sweep_avx512(problem: &StripProblem<'_>, backward: bool, slots: &[Mutex<Slot>]) {
    sweep_with::<AVX512>(problem, backward, slots)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn sweep_avx2(problem: &StripProblem<'_>, backward: bool, slots: &[Mutex<Slot>]) {
    sweep_with::<AVX2>(problem, backward, slots)
}

/// `count` path vectors of `stride` zeros, each between two pads (255: above any path cost,
/// saturating when `P1` is added).
fn padded_vectors(count: usize, stride: usize) -> Vec<u8> {
    let mut v = vec![0u8; count * (stride + 2)];
    for chunk in v.chunks_exact_mut(stride + 2) {
        chunk[0] = u8::MAX;
        chunk[stride + 1] = u8::MAX;
    }
    v
}

/// The horizontal path's three vectors (the zero vector before a row's first pixel, then
/// two alternating slots), `stride.next_multiple_of(64)` entries each, the entries from
/// `stride` on 255 (the pad above the last level).
fn horizontal_vectors(stride: usize) -> Vec<u8> {
    let hq = horizontal_len(stride);
    let mut v = vec![u8::MAX; 3 * hq];
    for chunk in v.chunks_exact_mut(hq) {
        chunk[..stride].fill(0);
    }
    v
}

/// Entries per horizontal vector: whole 64-entry vectors, and at least 32 pads above the
/// last level, so that a kernel may read a chunk past `stride`.
fn horizontal_len(stride: usize) -> usize {
    stride.next_multiple_of(64) + 64
}

/// Locks a slot, recovering from a poisoned lock (the state is always consistent).
fn lock<'m, 'a>(slot: &'m Mutex<Slot<'a>>) -> std::sync::MutexGuard<'m, Slot<'a>> {
    slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Per-pass buffers and constants.
struct Pass {
    width: usize,
    stride: usize,
    /// Padded vector length, `stride + 2`.
    q: usize,
    p1: u8,
    p2_lut: [u8; 256],
    /// The table is constant from entry `16 · p2_tables` on.
    p2_tables: usize,
    /// Scan-x offsets of the paths that come from the previous row (vertical, diagonals).
    row_offsets: &'static [isize],
}

#[inline(always)]
fn sweep_with<const K: u8>(problem: &StripProblem<'_>, backward: bool, slots: &[Mutex<Slot>]) {
    let images = problem.images;
    let config = problem.config;
    let width = images.width;
    let levels = problem.levels;
    let stride = levels.next_multiple_of(LANES);
    let eight = config.paths == SgmPaths::Eight;
    let p2_lut = config.p2_by_intensity_step().map(|p| p.min(255) as u8);
    let pass = Pass {
        width,
        stride,
        q: stride + 2,
        p1: config.p1 as u8,
        p2_lut,
        p2_tables: (0..=16)
            .find(|&t| {
                p2_lut[(16 * t).min(255)..]
                    .iter()
                    .all(|&p| p == p2_lut[255])
            })
            .unwrap_or(16),
        row_offsets: if eight { &[0, -1, 1] } else { &[0] },
    };
    let bits = config.census_window.bits();
    let invalid_cost = bits as u8;
    // AVX2 looks costs up by nibbles (no byte popcount).
    let plane_bits = if K == AVX2 { 4 } else { 8 };
    // The AVX2 kernel reads nibble planes in pairs; the extra plane of an odd count holds the
    // signatures' zero bits above `bits` and adds nothing to a cost.
    let plane_count = match K {
        AVX2 => bits.div_ceil(plane_bits).next_multiple_of(2),
        _ => bits.div_ceil(plane_bits),
    };
    // Target signatures of the row, reversed and one byte plane per 8 (or 4) bits, so that
    // the levels of one reference pixel read them forwards: level k of pixel x is entry
    // `width − 1 − x + k`, target column `width − 1 − min_disparity − entry`.
    let plane_len = width + stride + 64;
    let mut planes = vec![0u8; plane_count * plane_len];
    let mut invalid = vec![0u8; plane_len];
    // 0 for real levels, the invalid cost for the padding up to `stride`.
    let tail: Vec<u8> = (0..stride + 64)
        .map(|k| if k < levels { 0 } else { invalid_cost })
        .collect();
    let mut cost = Skewed::<u8>::zeroed(width * stride, 6);
    let mut sums = Skewed::<u16>::zeroed(width * stride, 7);
    let zero = padded_vectors(1, stride);
    let mut horizontal = horizontal_vectors(stride);
    let row_paths = pass.row_offsets.len();
    let mut previous_rows: Vec<Skewed<u8>> =
        (0..row_paths).map(|j| path_row(width, stride, j)).collect();
    let mut current_rows: Vec<Skewed<u8>> = (0..row_paths)
        .map(|j| path_row(width, stride, row_paths + j))
        .collect();
    let mut previous_minima = vec![vec![0u8; width + 2]; row_paths];
    let mut current_minima = previous_minima.clone();
    let mut scratch = RowScratch::default();
    let mut p2_rows = vec![0u8; (row_paths + 1) * width];
    let mut p2_intensity = vec![0u8; 2 * width + 2];

    let rows = problem.rows.clone();
    let image_y = |step: usize| {
        if backward {
            rows.end - 1 - step
        } else {
            rows.start + step
        }
    };
    for step in 0..rows.len() {
        let y = image_y(step);
        let row = y * width..(y + 1) * width;
        fill_planes::<K>(
            &images.target_signatures[row.clone()],
            &images.target_valid[row.clone()],
            problem.min_disparity,
            (plane_count, plane_bits),
            invalid_cost,
            &mut planes,
            &mut invalid,
        );
        let reference_signatures = &images.reference_signatures[row.clone()];
        let reference_valid = &images.reference_valid[row.clone()];
        // SAFETY: `sweep_with::<K>` runs inside the function compiled for kernel K.
        unsafe {
            cost_row_for::<K>(
                reference_signatures,
                reference_valid,
                &planes,
                plane_len,
                plane_count,
                &invalid,
                &tail,
                stride,
                cost.as_mut_slice(),
            );
        }

        // Claim the row: first pass to reach it parks, second completes.
        let slot = &slots[y - rows.start];
        let (parked, finish): (&mut [u8], bool) = loop {
            let mut guard = lock(slot);
            match std::mem::replace(&mut *guard, Slot::Parking) {
                Slot::Free(buffer) => break (buffer, false),
                Slot::Parked(buffer) => {
                    *guard = Slot::Finishing;
                    break (buffer, true);
                }
                Slot::Parking => {
                    // The other pass is computing this row right now (where they meet).
                    drop(guard);
                    std::thread::yield_now();
                }
                other => {
                    // Each pass visits a row once, so this cannot happen; should it, the
                    // rows this pass has not completed stay unmatched (NaN).
                    *guard = other;
                    return;
                }
            }
        };

        let intensity = &images.reference_intensity;
        let previous_y = (step > 0).then(|| image_y(step - 1));
        let buffers = RowBuffers {
            cost: cost.as_slice(),
            zero: &zero,
            horizontal: &mut horizontal,
            previous_rows: &previous_rows,
            current_rows: &mut current_rows,
            previous_minima: &previous_minima,
            current_minima: &mut current_minima,
            parked: &mut *parked,
            sums: sums.as_mut_slice(),
            here_intensity: &intensity[row.clone()],
            previous_intensity: previous_y.map(|py| &intensity[py * width..(py + 1) * width]),
            p2: &mut p2_rows,
            p2_intensity: &mut p2_intensity,
            backward,
        };
        // SAFETY: as above.
        unsafe { aggregate_row_for::<K>(eight, finish, &pass, buffers) };
        std::mem::swap(&mut previous_rows, &mut current_rows);
        std::mem::swap(&mut previous_minima, &mut current_minima);

        if !finish {
            #[cfg(target_arch = "x86_64")]
            if K != SCALAR {
                // Streaming stores are weakly ordered: make them visible before the row is.
                // SAFETY: SSE is part of x86-64.
                unsafe { std::arch::x86_64::_mm_sfence() };
            }
            *lock(slot) = Slot::Parked(parked);
            continue;
        }
        let params = RowRefineParams {
            y,
            reference: &images.reference,
            target: &images.target,
            height: images.height,
            levels,
            stride,
            min_disparity: problem.min_disparity,
            reference_valid,
            target_valid: &images.target_valid[row.clone()],
            uniqueness: config.uniqueness,
            lr_max_diff_px: config.lr_max_diff_px,
            subpixel: config.subpixel,
            // sat(A) + sat(B) ≤ 510.
            sums_below_512: true,
        };
        let mut disparity = vec![f32::NAN; width];
        let mut confidence = vec![0.0f32; width];
        // SAFETY: as above.
        unsafe {
            refine_row_for::<K>(
                sums.as_slice(),
                &params,
                &mut scratch,
                &mut disparity,
                &mut confidence,
            )
        };
        *lock(slot) = Slot::Done(disparity, confidence);
    }
}

/// [`cost_row_scalar`] with kernel `K`'s instructions (its planes: 4 bits per entry for
/// AVX2, else 8).
///
/// # Safety
/// The CPU must support kernel `K`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn cost_row_for<const K: u8>(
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
    #[cfg(target_arch = "x86_64")]
    // SAFETY: forwarded.
    unsafe {
        if K == AVX512 {
            return cost_row_avx512(
                reference,
                reference_valid,
                planes,
                plane_len,
                plane_count,
                invalid,
                tail,
                stride,
                out,
            );
        }
        if K == AVX2 {
            return avx2::cost_row(
                reference,
                reference_valid,
                planes,
                plane_len,
                plane_count,
                invalid,
                tail,
                stride,
                out,
            );
        }
    }
    cost_row_scalar(
        reference,
        reference_valid,
        planes,
        plane_len,
        plane_count,
        invalid,
        tail,
        stride,
        out,
    );
}

/// [`aggregate_row`] for 8 (`eight`) or 4 paths with kernel `K`.
///
/// # Safety
/// The CPU must support kernel `K`.
#[inline(always)]
unsafe fn aggregate_row_for<const K: u8>(
    eight: bool,
    finish: bool,
    pass: &Pass,
    buffers: RowBuffers<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: forwarded.
    unsafe {
        if K == AVX512 {
            return match (eight, finish) {
                (true, false) => aggregate_row_avx512::<4, false>(pass, buffers),
                (true, true) => aggregate_row_avx512::<4, true>(pass, buffers),
                (false, false) => aggregate_row_avx512::<2, false>(pass, buffers),
                (false, true) => aggregate_row_avx512::<2, true>(pass, buffers),
            };
        }
        if K == AVX2 {
            return match (eight, finish) {
                (true, false) => aggregate_row_avx2::<4, false>(pass, buffers),
                (true, true) => aggregate_row_avx2::<4, true>(pass, buffers),
                (false, false) => aggregate_row_avx2::<2, false>(pass, buffers),
                (false, true) => aggregate_row_avx2::<2, true>(pass, buffers),
            };
        }
    }
    match (eight, finish) {
        (true, false) => aggregate_row::<SCALAR, 4, false>(pass, buffers),
        (true, true) => aggregate_row::<SCALAR, 4, true>(pass, buffers),
        (false, false) => aggregate_row::<SCALAR, 2, false>(pass, buffers),
        (false, true) => aggregate_row::<SCALAR, 2, true>(pass, buffers),
    }
}

/// [`refine_row`] with kernel `K`'s instructions.
///
/// # Safety
/// The CPU must support kernel `K`.
#[inline(always)]
unsafe fn refine_row_for<const K: u8>(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    disparity: &mut [f32],
    confidence: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: forwarded.
    unsafe {
        if K == AVX512 {
            return refine_row_avx512(sums, params, scratch, disparity, confidence);
        }
        if K == AVX2 {
            return refine_row_avx2(sums, params, scratch, disparity, confidence);
        }
    }
    refine_row::<SCALAR>(sums, params, scratch, disparity, confidence);
}

/// [`aggregate_row`] with the AVX-512 kernels (a function of its own: one row is plenty of
/// work per call, and profiles show it apart).
///
/// # Safety
/// The CPU must support the features below.
#[cfg(target_arch = "x86_64")]
#[inline(never)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vbmi,avx512bitalg,avx2,popcnt")]
unsafe fn aggregate_row_avx512<const N: usize, const FINISH: bool>(
    pass: &Pass,
    buffers: RowBuffers<'_>,
) {
    aggregate_row::<AVX512, N, FINISH>(pass, buffers)
}

/// [`aggregate_row`] with the AVX2 kernels.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[inline(never)]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn aggregate_row_avx2<const N: usize, const FINISH: bool>(
    pass: &Pass,
    buffers: RowBuffers<'_>,
) {
    aggregate_row::<AVX2, N, FINISH>(pass, buffers)
}

/// [`refine_row`] with the AVX2 kernels.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[inline(never)]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn refine_row_avx2(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    disparity: &mut [f32],
    confidence: &mut [f32],
) {
    refine_row::<AVX2>(sums, params, scratch, disparity, confidence)
}

/// [`refine_row`] with the AVX-512 kernels.
///
/// # Safety
/// The CPU must support the features below.
#[cfg(target_arch = "x86_64")]
#[inline(never)]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vbmi,avx512bitalg,avx2,popcnt")]
unsafe fn refine_row_avx512(
    sums: &[u16],
    params: &RowRefineParams<'_>,
    scratch: &mut RowScratch,
    disparity: &mut [f32],
    confidence: &mut [f32],
) {
    refine_row::<AVX512>(sums, params, scratch, disparity, confidence)
}

/// The target row's signatures as reversed planes of `plane_bits` (8 or 4) bits per entry
/// (see [`sweep_with`]); entries
/// outside the row or invalid get signature 0 and `invalid[entry] = invalid_cost`, which
/// the cost takes as its maximum (a Hamming distance is at most `bits`). Inlined: compiled
/// with the calling kernel's instructions.
#[inline(always)]
fn fill_planes<const K: u8>(
    target: &[u64],
    target_valid: &[bool],
    min_disparity: i32,
    (plane_count, plane_bits): (usize, usize),
    invalid_cost: u8,
    planes: &mut [u8],
    invalid: &mut [u8],
) {
    let plane_mask = (1u64 << plane_bits) - 1;
    let width = target.len() as i64;
    let plane_len = invalid.len();
    invalid.fill(invalid_cost);
    planes[..plane_count * plane_len].fill(0);
    // Entries inside the target row: u = width − 1 − min_disparity − entry in 0..width.
    let first = (-(min_disparity as i64)).clamp(0, plane_len as i64) as usize;
    let last = (width - 1 - min_disparity as i64).clamp(-1, plane_len as i64 - 1);
    let count = (last + 1 - first as i64).max(0) as usize;
    if count == 0 {
        return;
    }
    // The target pixels of entries first..=last, in entry order (plane by plane: the loops
    // vectorise).
    let u_high = (width - 1 - min_disparity as i64 - first as i64) as usize;
    let u_low = u_high + 1 - count;
    let row = target[u_low..=u_high]
        .iter()
        .rev()
        .zip(target_valid[u_low..=u_high].iter().rev());
    for (flag, (_, &valid)) in invalid[first..first + count].iter_mut().zip(row) {
        *flag = if valid { 0 } else { invalid_cost };
    }
    // Blocks of the entries' signatures (0 where invalid), then each plane's bits of them.
    const BLOCK: usize = 64;
    let mut block = [0u64; BLOCK];
    for start in (0..count).step_by(BLOCK) {
        let n = BLOCK.min(count - start);
        let (high, low) = (u_high - start, u_high + 1 - start - n);
        let entries = target[low..=high]
            .iter()
            .rev()
            .zip(target_valid[low..=high].iter().rev());
        for (b, (&signature, &valid)) in block.iter_mut().zip(entries) {
            *b = if valid { signature } else { 0 };
        }
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if K == AVX2 && plane_bits == 4 && plane_count <= 8 {
            // Nibble planes of signatures of at most 32 bits, 32 entries at a time.
            while done + 32 <= n {
                let at = first + start + done;
                let chunk: &[u64; 32] = block[done..done + 32].try_into().expect("32 entries");
                // SAFETY: `K == AVX2` runs inside the function compiled for AVX2 (see
                // `sweep_with`).
                unsafe { avx2::nibble_planes(chunk, planes, plane_len, plane_count, at) };
                done += 32;
            }
        }
        for p in 0..plane_count {
            let shift = plane_bits * p;
            let at = p * plane_len + first + start;
            for (entry, &signature) in planes[at + done..at + n].iter_mut().zip(&block[done..n]) {
                *entry = ((signature >> shift) & plane_mask) as u8;
            }
        }
    }
}

/// Matching costs of a reference row, `out[x·stride + k]` for level `k`: the Hamming
/// distance to the target pixel of level `k`, the invalid cost outside the target row, at
/// invalid target pixels and on the padding levels; 0 (then the padding) at invalid
/// reference pixels. Same values as [`super::cost_row`].
#[allow(clippy::too_many_arguments)]
fn cost_row_scalar(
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
    let width = reference.len();
    for (x, costs) in out.chunks_exact_mut(stride).enumerate().take(width) {
        if !reference_valid[x] {
            costs.copy_from_slice(&tail[..stride]);
            continue;
        }
        let first = width - 1 - x;
        for (k, cost) in costs.iter_mut().enumerate() {
            let mut distance = 0u8;
            for p in 0..plane_count {
                let r = (reference[x] >> (8 * p)) as u8;
                distance += (r ^ planes[p * plane_len + first + k]).count_ones() as u8;
            }
            *cost = distance.max(invalid[first + k]).max(tail[k]);
        }
    }
}

/// [`cost_row_scalar`], 64 levels per instruction.
///
/// # Safety
/// The CPU must support AVX-512F, AVX-512BW and AVX-512BITALG.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg")]
#[allow(clippy::too_many_arguments)]
unsafe fn cost_row_avx512(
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
                if stride.is_multiple_of(64) {
                    cost_row_avx512_with::<$np, true>(
                        reference,
                        reference_valid,
                        planes,
                        plane_len,
                        invalid,
                        tail,
                        stride,
                        out,
                    )
                } else {
                    cost_row_avx512_with::<$np, false>(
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
            }
        };
    }
    match plane_count {
        1 => with!(1),
        2 => with!(2),
        3 => with!(3),
        4 => with!(4),
        5 => with!(5),
        6 => with!(6),
        7 => with!(7),
        _ => with!(8),
    }
}

/// [`cost_row_avx512`] for `NP` byte planes.
///
/// # Safety
/// As [`cost_row_avx512`].
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg")]
#[allow(clippy::too_many_arguments)]
unsafe fn cost_row_avx512_with<const NP: usize, const FULL: bool>(
    reference: &[u64],
    reference_valid: &[bool],
    planes: &[u8],
    plane_len: usize,
    invalid: &[u8],
    tail: &[u8],
    stride: usize,
    out: &mut [u8],
) {
    use std::arch::x86_64::*;
    let width = reference.len();
    assert!(
        reference_valid.len() >= width
            && out.len() >= width * stride
            && planes.len() >= NP * plane_len
            && invalid.len() >= plane_len
            && plane_len >= width + stride
            && tail.len() >= stride
    );
    let (pp, ip, tp) = (planes.as_ptr(), invalid.as_ptr(), tail.as_ptr());
    for x in 0..width {
        let dst = out.as_mut_ptr().wrapping_add(x * stride);
        let first = width - 1 - x;
        let valid = reference_valid[x];
        let r: [__m512i; NP] =
            std::array::from_fn(|p| _mm512_set1_epi8((reference[x] >> (8 * (p % 8))) as i8));
        let mut o = 0;
        while o < stride {
            let m = chunk_mask(stride - o);
            // SAFETY: first + o + 64 ≤ plane_len within each plane for the lanes of `m`
            // (first + stride ≤ plane_len), o + lanes ≤ stride for `tail` and `dst`.
            unsafe {
                let load = |p: *const u8| {
                    if FULL {
                        _mm512_loadu_si512(p as *const __m512i)
                    } else {
                        _mm512_maskz_loadu_epi8(m, p as *const i8)
                    }
                };
                let padding = load(tp.add(o));
                let cost = if valid {
                    let mut distance = _mm512_setzero_si512();
                    for (p, &rp) in r.iter().enumerate() {
                        let t = load(pp.add(p * plane_len + first + o));
                        distance =
                            _mm512_add_epi8(distance, _mm512_popcnt_epi8(_mm512_xor_si512(t, rp)));
                    }
                    let flag = load(ip.add(first + o));
                    _mm512_max_epu8(_mm512_max_epu8(distance, flag), padding)
                } else {
                    padding
                };
                if FULL {
                    _mm512_storeu_si512(dst.add(o) as *mut __m512i, cost);
                } else {
                    _mm512_mask_storeu_epi8(dst.add(o) as *mut i8, m, cost);
                }
            }
            o += 64;
        }
    }
}

/// Lanes of a 64-level chunk with `remaining` levels left.
#[inline(always)]
fn chunk_mask(remaining: usize) -> u64 {
    if remaining >= 64 {
        u64::MAX
    } else {
        (1u64 << remaining) - 1
    }
}

/// A buffer of `len` entries starting at `512·slot` bytes modulo 4 KiB (slots 0–7): a
/// pass's buffers at distinct offsets of a page. Large allocations start at the same offset
/// of a page, and a load from one buffer would then look (4K aliasing) like a store to
/// another at the same index and wait for it: +40 % aggregation time with the row-back
/// paths' rows.
struct Skewed<T> {
    data: Vec<T>,
    skew: usize,
}

impl<T: Copy + Default> Skewed<T> {
    fn zeroed(len: usize, slot: usize) -> Self {
        let size = std::mem::size_of::<T>();
        let data = vec![T::default(); len + 4096 / size];
        let want = (512 * slot) % 4096;
        let skew = (want + 4096 - data.as_ptr() as usize % 4096) % 4096 / size;
        Self { data, skew }
    }

    fn as_slice(&self) -> &[T] {
        &self.data[self.skew..]
    }

    fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data[self.skew..]
    }
}

/// A row-back path's padded vectors of one row (`width + 2`, zero sentinels at both ends)
/// at page offset slot `slot` (see [`Skewed`]).
fn path_row(width: usize, stride: usize, slot: usize) -> Skewed<u8> {
    let vectors = padded_vectors(width + 2, stride);
    let mut row = Skewed::zeroed(vectors.len(), slot);
    row.as_mut_slice()[..vectors.len()].copy_from_slice(&vectors);
    row
}

/// What [`aggregate_row`] reads and writes.
struct RowBuffers<'b> {
    cost: &'b [u8],
    zero: &'b [u8],
    /// The horizontal path's vectors of the last two pixels.
    horizontal: &'b mut [u8],
    /// The row-back paths' vectors of the previous and current rows, `width + 2` padded
    /// vectors each (zero sentinels at both ends), and their minima.
    previous_rows: &'b [Skewed<u8>],
    current_rows: &'b mut [Skewed<u8>],
    previous_minima: &'b [Vec<u8>],
    current_minima: &'b mut [Vec<u8>],
    /// The row's parked sums (`u8` per level, by image column).
    parked: &'b mut [u8],
    /// The completed row's sums (second pass only), by image column.
    sums: &'b mut [u16],
    here_intensity: &'b [u8],
    previous_intensity: Option<&'b [u8]>,
    /// Scratch for the paths' P2 along the row, `N · width` entries, and for the row's and
    /// the previous row's intensities in scan order, `2 · width + 2`.
    p2: &'b mut [u8],
    p2_intensity: &'b mut [u8],
    backward: bool,
}

impl RowBuffers<'_> {
    /// Whether the parked row can be written with streaming stores (whole, aligned cache
    /// lines): it is read back by the other pass long after, so caching it only evicts
    /// the rows being worked on. `vector`: the kernel's vector bytes.
    fn streams(&self, stride: usize, vector: usize) -> bool {
        stride.is_multiple_of(vector) && self.parked.as_ptr().align_offset(vector) == 0
    }
}

/// The `N` path steps of every pixel of a row (horizontal, then the row-back paths in
/// `pass.row_offsets` order). `FINISH`: add the parked sums and write the row's `u16` sums;
/// otherwise park this pass's sums.
#[inline(always)]
fn aggregate_row<const K: u8, const N: usize, const FINISH: bool>(pass: &Pass, b: RowBuffers<'_>) {
    if b.backward {
        aggregate_row_in::<K, N, FINISH, true>(pass, b)
    } else {
        aggregate_row_in::<K, N, FINISH, false>(pass, b)
    }
}

/// The row-back paths' scan-x offsets, `ROW_OFFSETS[..N - 1]` (the vertical path, then the
/// diagonals from the previous and the next scan position).
const ROW_OFFSETS: [isize; 3] = [0, -1, 1];

/// Each path's P2 at every scan position of the row, `p2[j·width + scan_x]` (path 0 the
/// horizontal one): the edge-adapted P2 of the intensity step from the path's previous
/// pixel, `P1 + 1` where there is none (the row's first pixel, the image's first row, a
/// previous pixel outside the row: there the previous vector is the zero sentinel, on which
/// any P2 gives the same step). One pass over the row instead of lookups between the
/// recurrences.
fn fill_p2_rows<const K: u8, const N: usize, const BACKWARD: bool>(
    pass: &Pass,
    b: &mut RowBuffers<'_>,
) {
    let width = pass.width;
    let default = pass.p1 + 1;
    // The row and the one above in scan order, the latter between two pads.
    let (here, above) = b.p2_intensity.split_at_mut(width);
    let above = &mut above[..width + 2];
    let in_scan_order = |row: &[u8], out: &mut [u8]| {
        if BACKWARD {
            for (o, &v) in out.iter_mut().zip(row[..width].iter().rev()) {
                *o = v;
            }
        } else {
            out.copy_from_slice(&row[..width]);
        }
    };
    in_scan_order(b.here_intensity, here);
    let (horizontal, row_back) = b.p2[..N * width].split_at_mut(width);
    horizontal[0] = default;
    // Intensity steps first (a loop that vectorises), then the table.
    for ((p, &h), &before) in horizontal[1..].iter_mut().zip(&here[1..]).zip(&*here) {
        *p = h.abs_diff(before);
    }
    look_up::<K>(pass, &mut horizontal[1..]);
    let Some(above_row) = b.previous_intensity else {
        row_back.fill(default);
        return;
    };
    in_scan_order(above_row, &mut above[1..=width]);
    for (p2, &offset) in row_back.chunks_exact_mut(width).zip(&ROW_OFFSETS) {
        let from = &above[(offset + 1) as usize..];
        for ((p, &h), &a) in p2.iter_mut().zip(&*here).zip(from) {
            *p = h.abs_diff(a);
        }
        look_up::<K>(pass, p2);
        // The previous pixel of the row's first (−1) or last (+1) scan position lies
        // outside the row.
        match offset {
            -1 => p2[0] = default,
            1 => p2[width - 1] = default,
            _ => {}
        }
    }
}

/// `values[i] = pass.p2_lut[values[i]]`: with AVX2, 32 at a time from the table's first
/// `16 · p2_tables` entries (`VPSHUFB`, 16 entries per lookup; the rest is constant).
#[inline(always)]
fn look_up<const K: u8>(pass: &Pass, values: &mut [u8]) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if K == AVX2 && pass.p2_tables <= 8 {
        // SAFETY: `K == AVX2` runs inside the function compiled for AVX2.
        done = unsafe { avx2::look_up(&pass.p2_lut, pass.p2_tables, values) };
    }
    for v in &mut values[done..] {
        *v = pass.p2_lut[*v as usize];
    }
}

/// [`aggregate_row`] for one scan direction.
#[inline(always)]
fn aggregate_row_in<const K: u8, const N: usize, const FINISH: bool, const BACKWARD: bool>(
    pass: &Pass,
    mut b: RowBuffers<'_>,
) {
    let (width, stride, q) = (pass.width, pass.stride, pass.q);
    let hq = horizontal_len(stride);
    assert!(
        (2..=4).contains(&N)
            && N - 1 == pass.row_offsets.len()
            && pass.row_offsets == &ROW_OFFSETS[..N - 1]
            && b.cost.len() >= width * stride
            && b.parked.len() >= width * stride
            && b.sums.len() >= width * stride
            && b.zero.len() >= q
            && b.horizontal.len() >= 3 * hq
            && b.here_intensity.len() >= width
            && b.previous_intensity.is_none_or(|p| p.len() >= width)
            && b.p2.len() >= N * width
            && b.p2_intensity.len() >= 2 * width + 2
            && b.previous_rows.len() >= N - 1
            && b.current_rows.len() >= N - 1
            && b.previous_minima.len() >= N - 1
            && b.current_minima.len() >= N - 1
            && b.previous_rows[..N - 1]
                .iter()
                .chain(b.current_rows[..N - 1].iter())
                .all(|r| r.as_slice().len() >= (width + 2) * q)
            && b.previous_minima[..N - 1]
                .iter()
                .chain(b.current_minima[..N - 1].iter())
                .all(|m| m.len() >= width + 2)
    );
    fill_p2_rows::<K, N, BACKWARD>(pass, &mut b);
    let horizontal = b.horizontal.as_mut_ptr();
    // Row-back path j's previous vectors and minima, shifted so that scan position
    // `scan_x` reads index `scan_x` (padded index `scan_x + offset + 1`).
    let previous_rows: [*const u8; N] = std::array::from_fn(|j| {
        let row = b.previous_rows[j.min(N - 2)].as_slice().as_ptr();
        row.wrapping_offset((ROW_OFFSETS[j.min(N - 2)] + 1) * q as isize)
    });
    let previous_minima: [*const u8; N] = std::array::from_fn(|j| {
        let minima = b.previous_minima[j.min(N - 2)].as_ptr();
        minima.wrapping_offset(ROW_OFFSETS[j.min(N - 2)] + 1)
    });
    let current_rows: [*mut u8; N] = {
        let mut rows = b.current_rows.iter_mut();
        std::array::from_fn(|_| {
            rows.next()
                .map_or(std::ptr::null_mut(), |r| r.as_mut_slice().as_mut_ptr())
        })
    };
    let current_minima: [*mut u8; N] = {
        let mut minima = b.current_minima.iter_mut();
        std::array::from_fn(|_| {
            minima
                .next()
                .map_or(std::ptr::null_mut(), |m| m.as_mut_ptr())
        })
    };
    let p2_rows = b.p2.as_ptr();
    // Streaming stores for the parked sums on AVX-512 only: on the AVX2-only AMD EPYC of
    // BENCHMARKS.md plain stores made the whole match 6 % faster.
    let stream = !FINISH && K == AVX512 && b.streams(stride, 64);
    #[cfg(target_arch = "x86_64")]
    if K == AVX2 {
        let r = avx2::Row {
            width,
            stride,
            q,
            hq,
            p1: pass.p1,
            cost: b.cost.as_ptr(),
            parked: b.parked.as_mut_ptr(),
            sums: b.sums.as_mut_ptr(),
            horizontal,
            previous: std::array::from_fn(|j| previous_rows[j.min(N - 2)]),
            current: std::array::from_fn(|j| current_rows[j.min(N - 2)]),
            previous_minima: std::array::from_fn(|j| previous_minima[j.min(N - 2)]),
            current_minima: std::array::from_fn(|j| current_minima[j.min(N - 2)]),
            p2: p2_rows,
        };
        // SAFETY: `K == AVX2` runs inside the function compiled for AVX2; the buffers are
        // laid out as `avx2::Row` says (checked above), `stride` a multiple of 32 (the
        // kernel's `LANES`).
        unsafe { avx2::row::<N, FINISH, BACKWARD>(&r) };
        return;
    }
    let full = stride.is_multiple_of(64);
    let mut horizontal_min = 0u8;
    for scan_x in 0..width {
        let x = if BACKWARD { width - 1 - scan_x } else { scan_x };
        let mut previous = [b.zero.as_ptr(); N];
        let mut previous_min = [0u8; N];
        let mut p2 = [0u8; N];
        let mut out = [std::ptr::null_mut::<u8>(); N];
        // Horizontal: the pixel just before in scan order (the zero vector, slot 0, before
        // the first).
        previous[0] = if scan_x > 0 {
            horizontal.wrapping_add((1 + ((scan_x - 1) & 1)) * hq)
        } else {
            horizontal
        };
        previous_min[0] = horizontal_min;
        out[0] = horizontal.wrapping_add((1 + (scan_x & 1)) * hq);
        // SAFETY: scan_x < width; the p2 rows hold N·width entries, the minima rows
        // width + 2 (padded index scan_x + offset + 1 ≤ width + 1), all checked above.
        unsafe {
            p2[0] = *p2_rows.add(scan_x);
            for j in 1..N {
                previous[j] = previous_rows[j - 1].wrapping_add(scan_x * q);
                previous_min[j] = *previous_minima[j - 1].add(scan_x);
                p2[j] = *p2_rows.add(j * width + scan_x);
                out[j] = current_rows[j - 1].wrapping_add((scan_x + 1) * q);
            }
        }
        if FINISH && scan_x + PREFETCH_AHEAD < width {
            // The parked sums come from far away (the other pass wrote them rows ago).
            let ahead_x = if BACKWARD {
                x - PREFETCH_AHEAD
            } else {
                x + PREFETCH_AHEAD
            };
            let ahead = b.parked.as_ptr().wrapping_add(ahead_x * stride);
            for line in (0..stride).step_by(64) {
                prefetch(ahead.wrapping_add(line));
            }
        }
        let at = x * stride..(x + 1) * stride;
        // SAFETY: x < width; cost, parked and sums hold width · stride entries (checked).
        let (cost, parked, sums) = unsafe {
            (
                b.cost.get_unchecked(at.clone()),
                b.parked.get_unchecked_mut(at.clone()),
                b.sums.get_unchecked_mut(at),
            )
        };
        // SAFETY: every row-back `previous` and `out` pointer is a padded vector of
        // `q = stride + 2` entries inside its buffer (checked above: rows of `width + 2`
        // vectors, indices 0..=width + 1; the zero vector), the horizontal ones vectors of
        // `hq` entries (three checked above); `out` never aliases a `previous` (other
        // horizontal slot, other row buffer).
        let minima = unsafe {
            if K == AVX512 {
                #[cfg(target_arch = "x86_64")]
                {
                    if full {
                        pixel_avx512::<N, FINISH, true>(
                            cost,
                            &previous,
                            &previous_min,
                            pass.p1,
                            &p2,
                            &out,
                            parked,
                            sums,
                            stream,
                        )
                    } else {
                        pixel_avx512::<N, FINISH, false>(
                            cost,
                            &previous,
                            &previous_min,
                            pass.p1,
                            &p2,
                            &out,
                            parked,
                            sums,
                            stream,
                        )
                    }
                }
                #[cfg(not(target_arch = "x86_64"))]
                unreachable!()
            } else {
                pixel_scalar::<N, FINISH>(
                    cost,
                    &previous,
                    &previous_min,
                    pass.p1,
                    &p2,
                    &out,
                    parked,
                    sums,
                )
            }
        };
        horizontal_min = minima[0];
        for j in 1..N {
            // SAFETY: scan_x + 1 ≤ width < width + 2, the minima rows' length (checked).
            unsafe { *current_minima[j - 1].add(scan_x + 1) = minima[j] };
        }
    }
}
/// Pixels ahead of the current one whose parked sums are prefetched.
const PREFETCH_AHEAD: usize = 6;

#[inline(always)]
fn prefetch(p: *const u8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint; it never faults.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// The `N` path steps of one pixel: `L(p, d) = C(p, d) + min(L(q, d), L(q, d ± 1) + P1,
/// min L(q) + P2) − min L(q)` for each path's previous pixel `q` (padded vector
/// `previous[i]`, data from index 1), written to `out[i]` (same layout); the paths' sum,
/// pairs of paths added in `u8` (exact: each path cost ≤ bits + P2 ≤ 127), then the pairs
/// with saturation, parked as a `u8` or, with `FINISH`, added to the parked one into `sums`. Returns each
/// path's minimum. Every padded vector holds `cost.len() + 2` entries.
///
/// # Safety
/// `previous[i]` and `out[i]` (i < N) point to padded vectors of `cost.len() + 2` entries,
/// no `out` overlapping any other vector read or written here.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn pixel_scalar<const N: usize, const FINISH: bool>(
    cost: &[u8],
    previous: &[*const u8; N],
    previous_min: &[u8; N],
    p1: u8,
    p2: &[u8; N],
    out: &[*mut u8; N],
    parked: &mut [u8],
    sums: &mut [u16],
) -> [u8; N] {
    let stride = cost.len();
    // SAFETY: forwarded from the caller.
    let jump: [u8; N] = std::array::from_fn(|i| previous_min[i].saturating_add(p2[i]));
    let mut minima = [u8::MAX; N];
    for k in 0..stride {
        let c = cost[k];
        let mut pairs = [0u8; 4];
        for i in 0..N {
            // SAFETY: the caller's vectors: path 0 (horizontal) holds its data from index
            // 0 (255 below level 0 and above the last level), the others are padded.
            let (below, same, above) = unsafe {
                if i == 0 {
                    let p = previous[0];
                    let below = if k == 0 { u8::MAX } else { *p.add(k - 1) };
                    let above = if k + 1 < stride {
                        *p.add(k + 1)
                    } else {
                        u8::MAX
                    };
                    (below, *p.add(k), above)
                } else {
                    let p = previous[i];
                    (*p.add(k), *p.add(k + 1), *p.add(k + 2))
                }
            };
            let smooth = same
                .min(jump[i])
                .min(below.saturating_add(p1))
                .min(above.saturating_add(p1));
            let l = c.wrapping_add(smooth).wrapping_sub(previous_min[i]);
            // SAFETY: as above.
            unsafe { *out[i].add(if i == 0 { k } else { k + 1 }) = l };
            minima[i] = minima[i].min(l);
            pairs[i / 2] = pairs[i / 2].wrapping_add(l);
        }
        let mut own = 0u8;
        for pair in &pairs[..N.div_ceil(2)] {
            own = own.saturating_add(*pair);
        }
        if FINISH {
            sums[k] = parked[k] as u16 + own as u16;
        } else {
            parked[k] = own;
        }
    }
    minima
}

/// [`pixel_scalar`], 64 levels per instruction.
///
/// `stream`: park with streaming stores (`parked` 64-byte aligned, `stride.is_multiple_of(64)`).
///
/// # Safety
/// As [`pixel_scalar`]; the CPU must support AVX-512F and AVX-512BW.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vbmi,avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn pixel_avx512<const N: usize, const FINISH: bool, const FULL: bool>(
    cost: &[u8],
    previous: &[*const u8; N],
    previous_min: &[u8; N],
    p1: u8,
    p2: &[u8; N],
    out: &[*mut u8; N],
    parked: &mut [u8],
    sums: &mut [u16],
    stream: bool,
) -> [u8; N] {
    use std::arch::x86_64::*;
    let stride = cost.len();
    assert!(
        parked.len() >= stride
            && sums.len() >= stride
            && N <= 4
            && (!stream || (stride.is_multiple_of(64) && parked.as_ptr().align_offset(64) == 0))
            && (!FULL || stride.is_multiple_of(64))
    );
    let p1 = _mm512_set1_epi8(p1 as i8);
    let jump: [__m512i; N] =
        std::array::from_fn(|i| _mm512_set1_epi8(previous_min[i].saturating_add(p2[i]) as i8));
    let subtract: [__m512i; N] = std::array::from_fn(|i| _mm512_set1_epi8(previous_min[i] as i8));
    let mut minimum = [_mm512_set1_epi8(-1); N];
    let (cp, fp, sp) = (cost.as_ptr(), parked.as_mut_ptr(), sums.as_mut_ptr());
    let pads = _mm512_set1_epi8(-1);
    // Masked loads take an ALU slot as well: whole chunks load plainly (`FULL`:
    // `stride % 64 == 0`).
    let load = |m: u64, p: *const u8| {
        // SAFETY: the caller's bounds (lanes of `m` inside the vectors).
        unsafe {
            if FULL {
                _mm512_loadu_si512(p as *const __m512i)
            } else {
                _mm512_maskz_loadu_epi8(m, p as *const i8)
            }
        }
    };
    // Lane i takes lane i − 1 (lane 0: the previous chunk's lane 63), or lane i + 1 (lane
    // 63: the next chunk's lane 0).
    const BELOW: [u8; 64] = {
        let mut t = [0u8; 64];
        let mut i = 1;
        while i < 64 {
            t[i] = i as u8 - 1;
            i += 1;
        }
        t[0] = 64 + 63;
        t
    };
    const ABOVE: [u8; 64] = {
        let mut t = [0u8; 64];
        let mut i = 0;
        while i < 63 {
            t[i] = i as u8 + 1;
            i += 1;
        }
        t[63] = 64;
        t
    };
    // SAFETY: 64-byte tables.
    let (shift_below, shift_above) = unsafe {
        (
            _mm512_loadu_si512(BELOW.as_ptr() as *const __m512i),
            _mm512_loadu_si512(ABOVE.as_ptr() as *const __m512i),
        )
    };
    let mut h_before = pads;
    // SAFETY: the horizontal vector holds stride.next_multiple_of(64) ≥ 64 entries.
    let mut h_same = unsafe { _mm512_loadu_si512(previous[0] as *const __m512i) };
    let mut o = 0;
    while o < stride {
        let m = chunk_mask(stride - o);
        // SAFETY: lanes of `m` lie below `stride` (+ 2 for the padded vectors), as the
        // caller guarantees.
        unsafe {
            let c = load(m, cp.add(o));
            let mut pairs = [_mm512_setzero_si512(); 2];
            let h_next = if o + 64 < stride {
                _mm512_loadu_si512(previous[0].add(o + 64) as *const __m512i)
            } else {
                pads
            };
            for i in 0..N {
                let (below, same, above) = if i == 0 {
                    // The vector just written (the previous pixel): whole aligned chunks,
                    // shifted by a lane in registers (misaligned loads of a pending store
                    // would stall on store forwarding).
                    (
                        _mm512_permutex2var_epi8(h_same, shift_below, h_before),
                        h_same,
                        _mm512_permutex2var_epi8(h_same, shift_above, h_next),
                    )
                } else {
                    let p = previous[i].add(o);
                    (load(m, p), load(m, p.add(1)), load(m, p.add(2)))
                };
                // min(b + P1, a + P1) = min(b, a) + P1 (saturating: monotonic).
                let smooth = _mm512_min_epu8(
                    _mm512_min_epu8(same, jump[i]),
                    _mm512_adds_epu8(_mm512_min_epu8(below, above), p1),
                );
                let l = _mm512_sub_epi8(_mm512_add_epi8(c, smooth), subtract[i]);
                if i == 0 {
                    _mm512_storeu_si512(
                        out[0].add(o) as *mut __m512i,
                        _mm512_mask_blend_epi8(m, pads, l),
                    );
                } else if FULL {
                    _mm512_storeu_si512(out[i].add(o + 1) as *mut __m512i, l);
                } else {
                    _mm512_mask_storeu_epi8(out[i].add(o + 1) as *mut i8, m, l);
                }
                minimum[i] = if FULL {
                    _mm512_min_epu8(minimum[i], l)
                } else {
                    _mm512_mask_min_epu8(minimum[i], m, minimum[i], l)
                };
                pairs[i / 2] = if i % 2 == 0 {
                    l
                } else {
                    _mm512_add_epi8(pairs[i / 2], l)
                };
            }
            let own = if N > 2 {
                _mm512_adds_epu8(pairs[0], pairs[1])
            } else {
                pairs[0]
            };
            if FINISH {
                let f = load(m, fp.add(o));
                let widen_low = |v: __m512i| _mm512_cvtepu8_epi16(_mm512_castsi512_si256(v));
                let widen_high =
                    |v: __m512i| _mm512_cvtepu8_epi16(_mm512_extracti64x4_epi64::<1>(v));
                let low = _mm512_add_epi16(widen_low(f), widen_low(own));
                let high = _mm512_add_epi16(widen_high(f), widen_high(own));
                if FULL {
                    _mm512_storeu_si512(sp.add(o) as *mut __m512i, low);
                    _mm512_storeu_si512(sp.add(o + 32) as *mut __m512i, high);
                } else {
                    _mm512_mask_storeu_epi16(sp.add(o) as *mut i16, m as u32, low);
                    _mm512_mask_storeu_epi16(sp.add(o + 32) as *mut i16, (m >> 32) as u32, high);
                }
            } else if stream {
                _mm512_stream_si512(fp.add(o) as *mut __m512i, own);
            } else if FULL {
                _mm512_storeu_si512(fp.add(o) as *mut __m512i, own);
            } else {
                _mm512_mask_storeu_epi8(fp.add(o) as *mut i8, m, own);
            }
            (h_before, h_same) = (h_same, h_next);
        }
        o += 64;
    }
    // All paths' minima in one reduction (four vectors packed in one).
    let m: [__m512i; 4] = std::array::from_fn(|i| minimum[if N == 4 { i } else { i % N }]);
    let found = horizontal_min4_u8(m);
    std::array::from_fn(|i| found[i])
}

/// The smallest of the 64 `u8` lanes of each of four vectors.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
fn horizontal_min4_u8(m: [std::arch::x86_64::__m512i; 4]) -> [u8; 4] {
    use std::arch::x86_64::*;
    // 128-bit blocks: [a0 a1 b0 b1] ∧ [a2 a3 b2 b3], then [ab0 ab2 cd0 cd2] ∧ [ab1 ab3 cd1 cd3]
    // holds each vector's four blocks reduced to one, in blocks 0..4.
    let pair = |a: __m512i, b: __m512i| {
        _mm512_min_epu8(
            _mm512_shuffle_i64x2::<0b01_00_01_00>(a, b),
            _mm512_shuffle_i64x2::<0b11_10_11_10>(a, b),
        )
    };
    let (ab, cd) = (pair(m[0], m[1]), pair(m[2], m[3]));
    let mut v = _mm512_min_epu8(
        _mm512_shuffle_i64x2::<0b10_00_10_00>(ab, cd),
        _mm512_shuffle_i64x2::<0b11_01_11_01>(ab, cd),
    );
    v = _mm512_min_epu8(v, _mm512_bsrli_epi128::<8>(v));
    v = _mm512_min_epu8(v, _mm512_bsrli_epi128::<4>(v));
    v = _mm512_min_epu8(v, _mm512_bsrli_epi128::<2>(v));
    v = _mm512_min_epu8(v, _mm512_bsrli_epi128::<1>(v));
    // Bytes 0, 16, 32, 48 to the bottom.
    let gather = _mm512_set_epi32(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x30_20_10_00);
    let bytes = _mm_cvtsi128_si32(_mm512_castsi512_si128(_mm512_permutexvar_epi8(gather, v)));
    (bytes as u32).to_le_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn p2_lookups_by_nibble_tables_match_the_table() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("SKIP: no AVX2");
            return;
        }
        for (p1, p2, epsilon) in [
            (24, 100, 16.0),
            (6, 48, 16.0),
            (8, 120, 4.0),
            (2, 90, 200.0),
        ] {
            let config = SgmConfig {
                p1,
                p2,
                p2_edge_epsilon: epsilon,
                ..SgmConfig::default()
            };
            let p2_lut = config.p2_by_intensity_step().map(|p| p.min(255) as u8);
            let p2_tables = (0..=16)
                .find(|&t| {
                    p2_lut[(16 * t).min(255)..]
                        .iter()
                        .all(|&p| p == p2_lut[255])
                })
                .unwrap_or(16);
            let pass = Pass {
                width: 1,
                stride: 32,
                q: 34,
                p1: p1 as u8,
                p2_lut,
                p2_tables,
                row_offsets: &[0],
            };
            // Every step twice, and a tail that is not a whole vector.
            let steps: Vec<u8> = (0..300).map(|i| (i * 37 % 256) as u8).collect();
            let mut looked_up = steps.clone();
            look_up::<AVX2>(&pass, &mut looked_up);
            let expected: Vec<u8> = steps.iter().map(|&d| p2_lut[d as usize]).collect();
            assert_eq!(
                looked_up, expected,
                "P1 {p1}, P2 {p2}, ε {epsilon}: {p2_tables} tables"
            );
        }
    }
    use crate::matching::sgm::tests::shifted_noise_pair;
    use crate::matching::sgm::{PreparedPair, SgmConfig};

    fn run(problem: &StripProblem<'_>, kernel: Option<Kernel>) -> Vec<RowResult> {
        let row_bytes = problem.images.width * problem.levels.next_multiple_of(LANES);
        let mut volume = vec![0u8; problem.rows.len() * row_bytes];
        match kernel {
            Some(kernel) => match_strip_in(problem, &mut volume, row_bytes, kernel),
            None => super::super::match_strip_in(problem, &mut volume, row_bytes),
        }
    }

    fn bits(rows: &[RowResult]) -> Vec<u32> {
        rows.iter()
            .flat_map(|r| {
                let (d, c) = r.as_ref().unwrap();
                d.iter().chain(c).map(|v| v.to_bits()).collect::<Vec<_>>()
            })
            .collect()
    }

    /// Strips (a volume budget far below the image's) give the whole image's matches.
    #[test]
    fn strips_match_like_the_whole_image() {
        use crate::matching::{DisparityRange, Matcher};
        let (w, h) = (300, 150);
        let pair = shifted_noise_pair(w, h);
        let range = DisparityRange {
            min_px: -60,
            max_px: 67,
        };
        let whole = super::super::SgmMatcher::new(SgmConfig::default())
            .match_pair(&pair, range)
            .unwrap();
        let strips = super::super::SgmMatcher::new(SgmConfig {
            max_volume_mib: 1,
            ..SgmConfig::default()
        })
        .match_pair(&pair, range)
        .unwrap();
        let (a, b) = (&whole.disparity_px.data, &strips.disparity_px.data);
        let same = a
            .iter()
            .zip(b)
            .filter(|(p, q)| p.to_bits() == q.to_bits())
            .count();
        assert!(same * 100 >= a.len() * 99, "{same} of {} as whole", a.len());
        let found = b.iter().filter(|d| (*d - 3.0).abs() < 0.5).count();
        assert!(found > w * h / 2, "{found} at 3 px");
    }

    /// One pixel's four paths of each pass: every path `previous_level_cost` at all levels
    /// (minimum 0), matching cost 24: each path costs `24 + min(previous, P2)`.
    fn pass_sums<const FINISH: bool>(previous_level_cost: u8, parked: &mut [u8]) -> Vec<u16> {
        let stride = 64;
        let cost = vec![24u8; stride];
        let previous: Vec<Vec<u8>> = (0..4)
            .map(|_| vec![previous_level_cost; stride + 2])
            .collect();
        let mut out: Vec<Vec<u8>> = (0..4).map(|_| vec![0u8; stride + 2]).collect();
        let previous_ptr: [*const u8; 4] = std::array::from_fn(|i| previous[i].as_ptr());
        let out_ptr: [*mut u8; 4] = std::array::from_fn(|i| out[i].as_mut_ptr());
        let mut sums = vec![0u16; stride];
        // SAFETY: every vector holds stride + 2 entries and none overlaps another.
        unsafe {
            pixel_scalar::<4, FINISH>(
                &cost,
                &previous_ptr,
                &[0; 4],
                24,
                &[100; 4],
                &out_ptr,
                parked,
                &mut sums,
            );
        }
        sums
    }

    /// The passes race for rows, so the sum must not depend on which of them parked: here
    /// one pass's four paths cost 124 each (their byte sum saturates), the other's 24.
    #[test]
    fn a_row_sums_the_same_whichever_pass_parks_it() {
        let (high, low) = (100, 0);
        let mut parked = vec![0u8; 64];
        pass_sums::<false>(high, &mut parked);
        let high_parked = pass_sums::<true>(low, &mut parked);
        pass_sums::<false>(low, &mut parked);
        let low_parked = pass_sums::<true>(high, &mut parked);
        assert_eq!(high_parked, low_parked);
        assert_eq!(high_parked[0], 255 + 96);
    }

    /// The SIMD kernels give the scalar reference's bits with other census windows (other
    /// plane counts: 2, 12, 16, 9 and 5 nibbles). One thread, as the reference is compared row by
    /// row in the same pass order.
    #[test]
    fn simd_kernels_match_the_scalar_reference_for_other_windows() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        pool.install(other_windows_match);
    }

    fn other_windows_match() {
        use crate::matching::census::CensusWindow;
        let (w, h) = (47, 19);
        let pair = shifted_noise_pair(w, h);
        // 7×5 and 7×3: an odd number of nibble planes (9 and 5).
        for (width, height) in [(3, 3), (7, 7), (9, 7), (7, 5), (7, 3)] {
            let config = SgmConfig {
                census_window: CensusWindow { width, height },
                p2: 40,
                ..SgmConfig::default()
            };
            assert!(config.fits_u8_paths());
            let images = PreparedPair::new(&pair, &config, None);
            let problem = StripProblem {
                images: &images,
                config: &config,
                rows: 0..h,
                min_disparity: -20,
                levels: 40,
            };
            let reference = run(&problem, Some(Kernel::Scalar));
            for kernel in Kernel::simd() {
                assert_eq!(
                    bits(&reference),
                    bits(&run(&problem, Some(kernel))),
                    "census {width}×{height} {kernel:?}"
                );
            }
        }
    }

    /// The SIMD kernels give the scalar reference's bits, and both agree with the general
    /// aggregation (which parks exact sums) on all but a few pixels.
    #[test]
    fn simd_kernels_match_the_scalar_reference() {
        let (w, h) = (61, 23);
        let pair = shifted_noise_pair(w, h);
        let simd = Kernel::simd();
        if simd.is_empty() {
            eprintln!("SKIP (SIMD part): no AVX2; checking the scalar kernel only");
        }
        for paths in [SgmPaths::Eight, SgmPaths::Four] {
            let config = SgmConfig {
                paths,
                ..SgmConfig::default()
            };
            let images = PreparedPair::new(&pair, &config, None);
            // strides 32, 64, 128 (two chunks) and 160 (a half chunk last)
            for (min_disparity, levels) in [(-10, 21), (-30, 64), (-50, 100), (-60, 150)] {
                let problem = StripProblem {
                    images: &images,
                    config: &config,
                    rows: 0..h,
                    min_disparity,
                    levels,
                };
                let reference = run(&problem, Some(Kernel::Scalar));
                for &kernel in &simd {
                    assert_eq!(
                        bits(&reference),
                        bits(&run(&problem, Some(kernel))),
                        "{paths:?} {levels} levels {kernel:?}"
                    );
                }
                let general = run(&problem, None);
                let disparities = |rows: &[RowResult]| -> Vec<f32> {
                    rows.iter()
                        .flat_map(|r| r.as_ref().unwrap().0.clone())
                        .collect()
                };
                let (a, b) = (disparities(&reference), disparities(&general));
                let same = a
                    .iter()
                    .zip(&b)
                    .filter(|(p, q)| p.to_bits() == q.to_bits())
                    .count();
                assert!(
                    same * 100 >= a.len() * 99,
                    "{paths:?} {levels} levels: {same} of {} as the general code",
                    a.len()
                );
                let found = a.iter().filter(|d| (*d - 3.0).abs() < 0.5).count();
                assert!(found > w * h / 2, "{paths:?} {levels}: {found} at 3 px");
            }
        }
    }
}
