//! The concatenation cost volume at 1/4 resolution.

use tch::Tensor;

/// Builds `(B, 2C, levels, H, W)` from reference and target features `(B, C, H, W)`:
/// level `d` holds `[ref(x), target(x − d)]` for `x >= d` and zeros for `x < d` (no target
/// pixel there), i.e. the disparity convention `reference(x) ≈ target(x − d)`, `d >= 0`.
pub fn concat_volume(reference: &Tensor, target: &Tensor, levels: i64) -> Tensor {
    let w = reference.size().last().copied().unwrap_or(0);
    let slices: Vec<Tensor> = (0..levels)
        .map(|d| {
            if d == 0 {
                Tensor::cat(&[reference, target], 1)
            } else if d >= w {
                Tensor::cat(&[reference, target], 1).zeros_like()
            } else {
                let r = reference.narrow(3, d, w - d);
                let t = target.narrow(3, 0, w - d);
                Tensor::cat(&[r, t], 1).constant_pad_nd([d, 0])
            }
        })
        .collect();
    Tensor::stack(&slices, 2)
}
