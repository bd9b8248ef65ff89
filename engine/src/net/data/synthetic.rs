//! Random-dot stereo scenes with exact disparity: a sloped ground plane with box-shaped
//! "buildings" (constant disparity), textured by value noise so every pixel is matchable.

use serde::{Deserialize, Serialize};

use super::{StereoSample, StereoSource};
use crate::image::Image;
use crate::net::NetError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticSpec {
    /// Number of scenes (sample `i` uses seed `seed + i`).
    pub count: usize,
    pub seed: u64,
    pub width: usize,
    pub height: usize,
    /// Ground disparity lies in `[min_disparity, max_disparity / 2]`, buildings up to
    /// `max_disparity - 1`.
    pub min_disparity: f32,
    pub max_disparity: f32,
    pub buildings: usize,
}

impl Default for SyntheticSpec {
    fn default() -> Self {
        Self {
            count: 1000,
            seed: 1,
            width: 512,
            height: 256,
            min_disparity: 2.0,
            max_disparity: 64.0,
            buildings: 6,
        }
    }
}

/// SplitMix64: a small deterministic generator (scenes must not depend on a crate's RNG).
#[derive(Debug, Clone)]
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

/// Texture value at continuous column `x` of row `y`: linear interpolation of per-pixel
/// random values (so a sub-pixel shift is well defined).
fn texture_at(noise: &[f32], w: usize, x: f32, y: usize) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let x0 = x.floor() as usize;
    let x1 = (x0 + 1).min(w - 1);
    let t = x - x0 as f32;
    noise[y * w + x0] * (1.0 - t) + noise[y * w + x1] * t
}

/// One scene: the disparity map first, then the left image sampled from the right one's
/// texture at `x − d` (so `left(x) = right(x − d)` holds exactly, occlusions aside).
pub fn scene(spec: &SyntheticSpec, seed: u64) -> StereoSample {
    let (w, h) = (spec.width, spec.height);
    let mut rng = SplitMix(seed);
    let ground_max = (spec.max_disparity / 2.0).max(spec.min_disparity);
    let base = spec.min_disparity + rng.unit() * (ground_max - spec.min_disparity);
    let slope_x = (rng.unit() - 0.5) * 0.02;
    let slope_y = (rng.unit() - 0.5) * 0.02;
    let mut disparity = Image::filled(w, h, 0.0f32);
    for y in 0..h {
        for x in 0..w {
            let d = base + slope_x * x as f32 + slope_y * y as f32;
            *disparity.get_mut(x, y) = d.clamp(spec.min_disparity, ground_max);
        }
    }
    for _ in 0..spec.buildings {
        let bw = 8 + rng.below(w / 4);
        let bh = 8 + rng.below(h / 4);
        let (x0, y0) = (rng.below(w), rng.below(h));
        let d = ground_max + rng.unit() * (spec.max_disparity - 1.0 - ground_max);
        for y in y0..(y0 + bh).min(h) {
            for x in x0..(x0 + bw).min(w) {
                *disparity.get_mut(x, y) = d;
            }
        }
    }
    // Right image: smoothed random dots. Left: right at x − d.
    let noise: Vec<f32> = (0..w * h).map(|_| rng.unit() * 255.0).collect();
    let right = Image {
        width: w,
        height: h,
        data: noise.clone(),
    };
    let mut left = Image::filled(w, h, 0.0f32);
    for y in 0..h {
        for x in 0..w {
            let xs = x as f32 - disparity.get(x, y);
            *left.get_mut(x, y) = texture_at(&noise, w, xs, y);
            if xs < 0.0 {
                // No right pixel: no ground truth there.
                *disparity.get_mut(x, y) = f32::NAN;
            }
        }
    }
    StereoSample {
        left,
        right,
        disparity,
    }
}

#[derive(Debug)]
pub struct SyntheticSource {
    spec: SyntheticSpec,
}

impl SyntheticSource {
    pub fn new(spec: SyntheticSpec) -> Result<Self, NetError> {
        if spec.count == 0 || spec.width < 16 || spec.height < 16 {
            return Err(NetError::InvalidConfig(format!(
                "synthetic source needs count >= 1 and at least 16×16 pixels (got {} of {}×{})",
                spec.count, spec.width, spec.height
            )));
        }
        if !(spec.min_disparity >= 0.0 && spec.max_disparity > spec.min_disparity + 1.0) {
            return Err(NetError::InvalidConfig(format!(
                "synthetic disparities [{}, {}) are not a valid range",
                spec.min_disparity, spec.max_disparity
            )));
        }
        Ok(Self { spec })
    }
}

impl StereoSource for SyntheticSource {
    fn name(&self) -> String {
        format!("synthetic:seed{}", self.spec.seed)
    }
    fn len(&self) -> usize {
        self.spec.count
    }
    fn load(&self, index: usize) -> Result<StereoSample, NetError> {
        Ok(scene(&self.spec, self.spec.seed.wrapping_add(index as u64)))
    }
}
