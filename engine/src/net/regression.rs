//! Disparity regression: trilinear upsampling of a 1/4-resolution cost volume to
//! `D × H × W`, soft-argmin, and the confidence measures of the probability volume.
//!
//! Cost convention: the heads output a *cost* `C_d` (low = good match) and the regression
//! follows the paper's formula `D = Σ_d d · softmax(−C_d)`. The reference PSMNet code
//! applies `softmax(+x)` to its heads' output instead; the two are the same network with
//! the last convolution of every head negated (the heads' outputs are summed linearly).

use tch::{Kind, Tensor};

/// Upsamples `(B, 1, D/4, H/4, W/4)` to `(B, D, H, W)` (trilinear).
pub fn upsample_cost(cost: &Tensor, d: i64, h: i64, w: i64) -> Tensor {
    cost.upsample_trilinear3d([d, h, w], false, None, None, None)
        .squeeze_dim(1)
}

/// The probability of each disparity level, `softmax(−C)` along dim 1, in f32.
pub fn probability(cost: &Tensor) -> Tensor {
    cost.to_kind(Kind::Float).neg().softmax(1, Kind::Float)
}

/// Expected disparity `Σ_d d · p_d` of a probability volume `(B, D, H, W)` → `(B, H, W)`.
pub fn expected_disparity(prob: &Tensor) -> Tensor {
    let levels = prob.size()[1];
    let d = Tensor::arange(levels, (Kind::Float, prob.device())).view([1, levels, 1, 1]);
    (prob * d).sum_dim_intlist(1, false, Kind::Float)
}

/// Soft-argmin of a cost volume `(B, D, H, W)` → disparity `(B, H, W)`.
pub fn soft_argmin(cost: &Tensor) -> Tensor {
    expected_disparity(&probability(cost))
}

/// The regression of the final cost volume.
#[derive(Debug)]
pub struct Regression {
    /// `(B, H, W)` expected disparity in pixels, `0 <= d <= D − 1`.
    pub disparity: Tensor,
    /// `(B, H, W)` the largest probability of any level, in `(1/D, 1]`.
    pub peak_probability: Tensor,
    /// `(B, H, W)` Shannon entropy of the levels divided by `ln D`, in `[0, 1]`
    /// (0: all mass on one level; 1: uniform).
    pub entropy: Tensor,
    /// `(B, D, H, W)` the probability volume, when asked for.
    pub probability: Option<Tensor>,
}

/// Regresses disparity and confidences from a full-resolution cost volume `(B, D, H, W)`.
pub fn regress(cost: &Tensor, keep_volume: bool) -> Regression {
    let prob = probability(cost);
    let levels = prob.size()[1];
    let disparity = expected_disparity(&prob);
    let peak_probability = prob.amax([1], false);
    let entropy = -(&prob * prob.clamp_min(1e-12).log()).sum_dim_intlist(1, false, Kind::Float)
        / (levels.max(2) as f64).ln();
    Regression {
        disparity,
        peak_probability,
        entropy,
        probability: keep_volume.then_some(prob),
    }
}
