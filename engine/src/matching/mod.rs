//! Dense stereo matching of a rectified pair: the `Matcher` trait shared by SGM and the network.
//!
//! Disparity convention (everywhere in dsmtiles, as in the paper): a reference pixel
//! `(x, y)` matches the target pixel `(x - d, y)`, so `reference(x, y) ≈ target(x - d, y)`.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::image::{GrayImage, Image, Mask};

pub mod census;
pub mod guided_median;
pub mod refine;
pub mod sgm;

pub use guided_median::{guided_median, GuidedMedian};
pub use sgm::{SgmConfig, SgmMatcher};

/// Two epipolar-rectified images of the same size, with masks of the pixels that lie inside
/// their source images.
#[derive(Debug, Clone)]
pub struct RectifiedPair {
    pub reference: GrayImage,
    pub target: GrayImage,
    pub reference_mask: Mask,
    pub target_mask: Mask,
}

/// The disparities to search, in pixels, inclusive: `min_px <= d <= max_px`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DisparityRange {
    pub min_px: i32,
    pub max_px: i32,
}

impl DisparityRange {
    /// Number of disparity levels searched.
    pub fn levels(&self) -> usize {
        (self.max_px - self.min_px + 1).max(0) as usize
    }
}

/// A matcher's output on the reference image's grid.
#[derive(Debug, Clone)]
pub struct DisparityMap {
    /// Sub-pixel disparity; NaN where no reliable match was found.
    pub disparity_px: Image<f32>,
    /// Per-pixel confidence in [0, 1]; 0 where the disparity is NaN.
    pub confidence: Image<f32>,
}

#[derive(Debug, Error)]
pub enum MatchError {
    #[error(
        "reference is {ref_w}×{ref_h} but target is {tgt_w}×{tgt_h}: a rectified pair has one size"
    )]
    SizeMismatch {
        ref_w: usize,
        ref_h: usize,
        tgt_w: usize,
        tgt_h: usize,
    },
    #[error("empty disparity range [{min_px}, {max_px}]")]
    EmptyRange { min_px: i32, max_px: i32 },
    #[error("{matcher}: {message}")]
    Matcher { matcher: String, message: String },
}

/// A dense stereo matcher: rectified pair and disparity range in, disparity + confidence out.
pub trait Matcher: Send + Sync {
    /// Short name, as used on the command line (`sgm`, `net`).
    fn name(&self) -> &str;

    fn match_pair(
        &self,
        pair: &RectifiedPair,
        range: DisparityRange,
    ) -> Result<DisparityMap, MatchError>;
}

/// Checks common to every matcher.
pub fn validate_input(pair: &RectifiedPair, range: DisparityRange) -> Result<(), MatchError> {
    let (r, t) = (&pair.reference, &pair.target);
    if r.width != t.width || r.height != t.height {
        return Err(MatchError::SizeMismatch {
            ref_w: r.width,
            ref_h: r.height,
            tgt_w: t.width,
            tgt_h: t.height,
        });
    }
    if range.levels() == 0 {
        return Err(MatchError::EmptyRange {
            min_px: range.min_px,
            max_px: range.max_px,
        });
    }
    Ok(())
}

/// `pixels` (NaN invalid) mapped linearly from their 1st–99th percentile to 0–255, in the
/// buffer `out`.
pub(crate) fn normalised_intensity(pixels: &[f32], out: Vec<u8>) -> Vec<u8> {
    normalised_intensity_of(pixels.len(), || pixels.iter().copied(), out)
}

/// [`normalised_intensity`] of `pixels` with those outside `mask` taken as invalid.
pub(crate) fn masked_normalised_intensity(pixels: &[f32], mask: &[bool], out: Vec<u8>) -> Vec<u8> {
    let masked = || {
        pixels
            .iter()
            .zip(mask)
            .map(|(&p, &m)| if m { p } else { f32::NAN })
    };
    normalised_intensity_of(pixels.len().min(mask.len()), masked, out)
}

/// [`normalised_intensity`] of the `len` pixels that `pixels()` yields (each call from the
/// first).
#[inline(always)]
fn normalised_intensity_of<I: Iterator<Item = f32>>(
    len: usize,
    pixels: impl Fn() -> I,
    mut out: Vec<u8>,
) -> Vec<u8> {
    out.clear();
    let step = (len / 100_000).max(1);
    let mut sample: Vec<f32> = pixels().step_by(step).filter(|p| p.is_finite()).collect();
    if sample.is_empty() {
        out.resize(len, 0);
        return out;
    }
    // The two order statistics (as a sort would give them, in linear time).
    let (low_rank, high_rank) = (sample.len() / 100, (sample.len() * 99) / 100);
    let high = *sample.select_nth_unstable_by(high_rank, f32::total_cmp).1;
    let low = *sample[..=high_rank]
        .select_nth_unstable_by(low_rank, f32::total_cmp)
        .1;
    let scale = if high > low {
        255.0 / (high - low)
    } else {
        1.0
    };
    out.extend(pixels().map(|p| {
        if p.is_finite() {
            ((p - low) * scale).clamp(0.0, 255.0) as u8
        } else {
            0
        }
    }));
    out
}
