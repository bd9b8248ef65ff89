//! Intensity-guided weighted median of a disparity map: removes matching noise and moves
//! depth steps towards the reference image's intensity edges.
//!
//! Each valid pixel whose window (`radius_px`, sampled every `stride_px`) holds disparities
//! spanning more than `min_step_px` takes the weighted median of the window's valid
//! disparities, each weighted by a Gaussian of its distance and of its intensity difference
//! to the pixel: neighbours on the pixel's side of an intensity edge dominate. The median
//! keeps sub-pixel disparities that are already consistent (it picks one of them rather than
//! averaging), does not blur steps into ramps, and fills nothing: invalid pixels stay
//! invalid. Applied by the stereo pipeline to every matcher's output (ACCURACY.md: on the
//! Pléiades pair and the synthetic scenes it lowers the median error and raises the share
//! within 1 m).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{normalised_intensity, DisparityMap};
use crate::image::{GrayImage, Mask};

/// Parameters of [`guided_median`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuidedMedian {
    /// Half-size of the square window, pixels; 0 disables the filter.
    pub radius_px: usize,
    /// The window is sampled every `stride_px` pixels (rows and columns), centre included.
    pub stride_px: usize,
    /// σ of the intensity weights, on the reference intensity scaled to 0–255 (1st–99th
    /// percentile).
    pub intensity_sigma: f32,
    /// σ of the distance weights, pixels.
    pub distance_sigma_px: f32,
    /// Pixels whose window's disparities span at most this are left as they are.
    pub min_step_px: f32,
}

impl Default for GuidedMedian {
    /// 25 samples over 9×9 pixels (chosen on the Pléiades pair and synthetic scenes,
    /// ACCURACY.md, 2026-12-18).
    fn default() -> Self {
        Self {
            radius_px: 4,
            stride_px: 2,
            intensity_sigma: 12.0,
            distance_sigma_px: 3.0,
            min_step_px: 1.0,
        }
    }
}

impl GuidedMedian {
    /// No filtering.
    pub fn off() -> Self {
        Self {
            radius_px: 0,
            ..Self::default()
        }
    }

    /// `Err` naming the first unusable parameter.
    pub fn validate(&self) -> Result<(), String> {
        if self.radius_px > 32 {
            return Err(format!(
                "disparity median radius {} px is too large (at most 32)",
                self.radius_px
            ));
        }
        if self.stride_px == 0 {
            return Err("disparity median stride must be ≥ 1 px".into());
        }
        for (name, value) in [
            ("intensity σ", self.intensity_sigma),
            ("distance σ", self.distance_sigma_px),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(format!("disparity median {name} must be > 0, got {value}"));
            }
        }
        if !(self.min_step_px.is_finite() && self.min_step_px >= 0.0) {
            return Err(format!(
                "disparity median minimum step must be ≥ 0 px, got {}",
                self.min_step_px
            ));
        }
        Ok(())
    }
}

/// Filters `map`'s disparities in place, guided by the rectified `reference` (pixels outside
/// `reference_mask` do not count for the intensity scale). Confidences are kept. Returns how
/// many disparities changed.
pub fn guided_median(
    map: &mut DisparityMap,
    reference: &GrayImage,
    reference_mask: &Mask,
    params: &GuidedMedian,
) -> usize {
    let (width, height) = (map.disparity_px.width, map.disparity_px.height);
    assert_eq!((reference.width, reference.height), (width, height));
    if params.radius_px == 0 {
        return 0;
    }
    let pixels: Vec<f32> = reference
        .data
        .iter()
        .zip(&reference_mask.data)
        .map(|(&p, &inside)| if inside { p } else { f32::NAN })
        .collect();
    let intensity = normalised_intensity(&pixels, Vec::new());
    filter_disparity(
        &mut map.disparity_px.data,
        &intensity,
        (width, height),
        params,
    )
}

/// Filters `disparity_px` (row-major, `width × height`, NaN invalid) in place, guided by
/// `intensity` (the reference image on 0–255). Returns how many pixels changed.
pub fn filter_disparity(
    disparity_px: &mut [f32],
    intensity: &[u8],
    (width, height): (usize, usize),
    params: &GuidedMedian,
) -> usize {
    assert_eq!(disparity_px.len(), width * height);
    assert_eq!(intensity.len(), width * height);
    if params.radius_px == 0 || width == 0 || height == 0 {
        return 0;
    }
    let filter = Filter::new(params, width);
    let source = disparity_px.to_vec();
    let image = Guide {
        disparity: &source,
        intensity,
        width,
        height,
    };
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    disparity_px
        .par_chunks_mut(width)
        .enumerate()
        .map(|(y, row)| {
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: AVX2 was detected.
                return unsafe { filter_row_avx2(&filter, &image, y, row) };
            }
            filter_row(&filter, &image, y, row)
        })
        .sum()
}

/// The disparity being filtered and its guide image.
struct Guide<'a> {
    disparity: &'a [f32],
    intensity: &'a [u8],
    width: usize,
    height: usize,
}

/// The window's samples and weights.
struct Filter {
    radius: usize,
    /// `(dy, dx, distance weight)` of each sample.
    offsets: Vec<(isize, isize, f32)>,
    /// `offsets` as index steps in the row-major image.
    steps: Vec<isize>,
    /// Weight of an intensity difference 0..=255.
    intensity_weight: [f32; 256],
    min_step_px: f32,
}

impl Filter {
    fn new(params: &GuidedMedian, width: usize) -> Self {
        let radius = params.radius_px as isize;
        let stride = params.stride_px.max(1);
        let sigma = params.distance_sigma_px;
        // Multiples of the stride, so the centre is always a sample.
        let reach = radius / stride as isize;
        let along = move || (-reach..=reach).map(move |k| k * stride as isize);
        let offsets: Vec<(isize, isize, f32)> = along()
            .flat_map(|dy| along().map(move |dx| (dy, dx)))
            .map(|(dy, dx)| {
                let d2 = (dx * dx + dy * dy) as f32;
                (dy, dx, (-0.5 * d2 / (sigma * sigma)).exp())
            })
            .collect();
        let steps = offsets
            .iter()
            .map(|&(dy, dx, _)| dy * width as isize + dx)
            .collect();
        let intensity_weight = std::array::from_fn(|di| {
            let x = di as f32 / params.intensity_sigma;
            (-0.5 * x * x).exp()
        });
        Self {
            radius: params.radius_px,
            offsets,
            steps,
            intensity_weight,
            min_step_px: params.min_step_px,
        }
    }
}

const LANES: usize = 8;

/// Most samples per window for the eight-pixel path (wider windows take the per-pixel one).
const MAX_SAMPLES: usize = 49;

/// [`filter_row`] with eight pixels at a time in AVX2 lanes where the window fits.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn filter_row_avx2(filter: &Filter, image: &Guide<'_>, y: usize, row: &mut [f32]) -> usize {
    let (width, r) = (image.width, filter.radius);
    let lanes_fit = y >= r
        && y + r < image.height
        && width >= 2 * r + LANES
        && filter.steps.len() <= MAX_SAMPLES;
    if !lanes_fit {
        return filter_row(filter, image, y, row);
    }
    let mut changed = 0;
    let mut samples = Vec::with_capacity(filter.offsets.len());
    let mut x = 0;
    while x < r {
        changed += filter_pixel(filter, image, (x, y), &mut samples, &mut row[x]) as usize;
        x += 1;
    }
    while x + LANES <= width - r {
        changed += filter_lanes_avx2(filter, image, x, y, &mut row[x..x + LANES]);
        x += LANES;
    }
    while x < width {
        changed += filter_pixel(filter, image, (x, y), &mut samples, &mut row[x]) as usize;
        x += 1;
    }
    changed
}

/// Filters row `y` into `row` pixel by pixel; returns how many pixels changed.
fn filter_row(filter: &Filter, image: &Guide<'_>, y: usize, row: &mut [f32]) -> usize {
    let mut samples = Vec::with_capacity(filter.offsets.len());
    (0..image.width)
        .map(|x| filter_pixel(filter, image, (x, y), &mut samples, &mut row[x]) as usize)
        .sum()
}

/// Eight pixels `x..x + 8` of row `y`, whose windows lie inside the image. The same
/// arithmetic in the same order as [`filter_pixel`], so the results are bit-identical.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn filter_lanes_avx2(
    filter: &Filter,
    image: &Guide<'_>,
    x: usize,
    y: usize,
    out: &mut [f32],
) -> usize {
    use std::arch::x86_64::*;
    let n = filter.steps.len();
    let centre = y * image.width + x;
    let mut value = [_mm256_setzero_ps(); MAX_SAMPLES];
    let mut weight = [_mm256_setzero_ps(); MAX_SAMPLES];
    let infinity = _mm256_set1_ps(f32::INFINITY);
    let minus_infinity = _mm256_set1_ps(f32::NEG_INFINITY);
    let own = _mm256_loadu_ps(image.disparity[centre..centre + LANES].as_ptr());
    let own_intensity = intensity_lanes(&image.intensity[centre..centre + LANES]);
    let (mut lo, mut hi) = (own, own);
    let mut total = _mm256_setzero_ps();
    for k in 0..n {
        let q = (centre as isize + filter.steps[k]) as usize;
        let d = _mm256_loadu_ps(image.disparity[q..q + LANES].as_ptr());
        let valid = _mm256_cmp_ps::<_CMP_ORD_Q>(d, d);
        let di = _mm256_abs_epi32(_mm256_sub_epi32(
            intensity_lanes(&image.intensity[q..q + LANES]),
            own_intensity,
        ));
        let iw = _mm256_i32gather_ps::<4>(filter.intensity_weight.as_ptr(), di);
        let w = _mm256_and_ps(
            _mm256_mul_ps(_mm256_set1_ps(filter.offsets[k].2), iw),
            valid,
        );
        let v = _mm256_blendv_ps(infinity, d, valid);
        value[k] = v;
        weight[k] = w;
        total = _mm256_add_ps(total, w);
        lo = _mm256_min_ps(lo, v);
        hi = _mm256_max_ps(hi, _mm256_blendv_ps(minus_infinity, d, valid));
    }
    let half = _mm256_mul_ps(total, _mm256_set1_ps(0.5));
    let mut median = minus_infinity;
    for i in 0..n {
        let vi = value[i];
        let mut below = _mm256_setzero_ps();
        for j in 0..n {
            let vj = value[j];
            // Equal values are ordered by sample index: exactly one sample is the median.
            let before = if j < i {
                _mm256_cmp_ps::<_CMP_LE_OQ>(vj, vi)
            } else {
                _mm256_cmp_ps::<_CMP_LT_OQ>(vj, vi)
            };
            below = _mm256_add_ps(below, _mm256_and_ps(before, weight[j]));
        }
        let hit = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_LT_OQ>(below, half),
            _mm256_cmp_ps::<_CMP_GE_OQ>(_mm256_add_ps(below, weight[i]), half),
        );
        median = _mm256_max_ps(median, _mm256_blendv_ps(minus_infinity, vi, hit));
    }
    let mut lanes = [[0f32; LANES]; 4];
    for (dst, src) in lanes.iter_mut().zip([own, lo, hi, median]) {
        _mm256_storeu_ps(dst.as_mut_ptr(), src);
    }
    let [own, lo, hi, median] = lanes;
    let mut changed = 0;
    for l in 0..LANES {
        if decide(
            own[l],
            lo[l],
            hi[l],
            median[l],
            filter.min_step_px,
            &mut out[l],
        ) {
            changed += 1;
        }
    }
    changed
}

/// Eight intensities widened to `i32` lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn intensity_lanes(bytes: &[u8]) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    let eight = u64::from_le_bytes(bytes[..LANES].try_into().expect("eight bytes"));
    _mm256_cvtepu8_epi32(_mm_cvtsi64_si128(eight as i64))
}

/// Writes the median where the pixel is valid, its window spans a step and the median
/// differs; returns whether it did.
fn decide(own: f32, lo: f32, hi: f32, median: f32, min_step_px: f32, out: &mut f32) -> bool {
    let filtered = !own.is_nan() && hi - lo > min_step_px && median.is_finite();
    if filtered && median != own {
        *out = median;
        return true;
    }
    false
}

/// One pixel, with its window clipped to the image. Returns whether it changed.
fn filter_pixel(
    filter: &Filter,
    image: &Guide<'_>,
    (x, y): (usize, usize),
    samples: &mut Vec<(f32, f32)>,
    out: &mut f32,
) -> bool {
    let own = image.disparity[y * image.width + x];
    if own.is_nan() {
        return false;
    }
    let own_intensity = image.intensity[y * image.width + x] as i32;
    samples.clear();
    let (mut lo, mut hi) = (own, own);
    for &(dy, dx, w) in &filter.offsets {
        let (qy, qx) = (y as isize + dy, x as isize + dx);
        if qy < 0 || qx < 0 || qy >= image.height as isize || qx >= image.width as isize {
            continue;
        }
        let q = qy as usize * image.width + qx as usize;
        let d = image.disparity[q];
        if d.is_nan() {
            continue;
        }
        lo = lo.min(d);
        hi = hi.max(d);
        let di = (image.intensity[q] as i32 - own_intensity).unsigned_abs() as usize;
        samples.push((d, w * filter.intensity_weight[di]));
    }
    let median = weighted_median(samples);
    decide(own, lo, hi, median, filter.min_step_px, out)
}

/// The weighted median: the sample with less than half the total weight below it (equal
/// values ordered by index) and at least half with its own. NaN for no samples. Windows of
/// the eight-pixel path's size are ranked exactly as it ranks them (the same sums in the same
/// order); wider ones are sorted.
fn weighted_median(samples: &mut [(f32, f32)]) -> f32 {
    let half = 0.5 * samples.iter().fold(0.0f32, |sum, s| sum + s.1);
    if samples.len() > MAX_SAMPLES {
        samples.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut below = 0.0f32;
        for &(value, weight) in samples.iter() {
            if below + weight >= half && weight > 0.0 {
                return value;
            }
            below += weight;
        }
        return f32::NAN;
    }
    let mut median = f32::NEG_INFINITY;
    for (i, &(vi, wi)) in samples.iter().enumerate() {
        let below = samples
            .iter()
            .enumerate()
            .fold(0.0f32, |sum, (j, &(vj, wj))| {
                let before = if j < i { vj <= vi } else { j > i && vj < vi };
                sum + if before { wj } else { 0.0 }
            });
        if below < half && below + wi >= half {
            median = median.max(vi);
        }
    }
    if median.is_finite() {
        median
    } else {
        f32::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Image;

    /// A deterministic pseudo-random sequence in [0, 1).
    fn uniform(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 40) as f32 / (1u64 << 24) as f32
    }

    #[test]
    fn eight_pixel_lanes_give_the_per_pixel_bits() {
        let (w, h) = (61, 23);
        let mut seed = 7;
        // Steps, noise, NaN patches and repeated values (ties).
        let disparity: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let u = uniform(&mut seed);
                if u < 0.08 || (x > 40 && y < 5) {
                    f32::NAN
                } else if u < 0.2 {
                    10.0
                } else {
                    10.0 + if x > 25 { 6.0 } else { 0.0 } + (u * 4.0).floor() * 0.25
                }
            })
            .collect();
        let intensity: Vec<u8> = (0..w * h)
            .map(|_| (uniform(&mut seed) * 255.0) as u8)
            .collect();
        for (radius, stride) in [(4, 2), (2, 1), (3, 1), (1, 1), (4, 1)] {
            let params = GuidedMedian {
                radius_px: radius,
                stride_px: stride,
                ..GuidedMedian::default()
            };
            let filter = Filter::new(&params, w);
            let image = Guide {
                disparity: &disparity,
                intensity: &intensity,
                width: w,
                height: h,
            };
            let mut fast = disparity.clone();
            filter_disparity(&mut fast, &intensity, (w, h), &params);
            let mut scalar = disparity.clone();
            for (y, row) in scalar.chunks_mut(w).enumerate() {
                filter_row(&filter, &image, y, row);
            }
            let same = fast
                .iter()
                .zip(&scalar)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(
                same,
                "radius {radius} stride {stride}: lanes differ from pixels"
            );
            assert!(
                fast != disparity,
                "radius {radius} stride {stride}: nothing filtered"
            );
        }
    }

    /// Bright roof (intensity 200, disparity 20) left of column 30, dark ground (60, disparity
    /// 10) right of it; the matcher fattened the roof 2 px into the ground.
    fn fattened_step(w: usize, h: usize) -> (Vec<u8>, Vec<f32>) {
        let intensity = (0..w * h)
            .map(|i| if i % w < 30 { 200 } else { 60 })
            .collect();
        let disparity = (0..w * h)
            .map(|i| if i % w < 32 { 20.0 } else { 10.0 })
            .collect();
        (intensity, disparity)
    }

    #[test]
    fn a_fattened_step_moves_to_the_intensity_edge() {
        let (w, h) = (64, 32);
        let (intensity, mut disparity) = fattened_step(w, h);
        let changed =
            filter_disparity(&mut disparity, &intensity, (w, h), &GuidedMedian::default());
        assert!(changed > 0);
        for y in 6..h - 6 {
            let row = &disparity[y * w..(y + 1) * w];
            assert_eq!(row[29], 20.0, "row {y}: the roof's last column stays roof");
            assert_eq!(row[30], 10.0, "row {y}: the fattened columns become ground");
            assert_eq!(row[31], 10.0, "row {y}");
        }
    }

    #[test]
    fn wide_windows_take_the_sorting_path_and_agree() {
        // 21×21 samples: more than the eight-pixel path holds; same step as above.
        let (w, h) = (64, 48);
        let (intensity, mut disparity) = fattened_step(w, h);
        let params = GuidedMedian {
            radius_px: 10,
            stride_px: 1,
            ..GuidedMedian::default()
        };
        filter_disparity(&mut disparity, &intensity, (w, h), &params);
        for y in 12..h - 12 {
            let row = &disparity[y * w..(y + 1) * w];
            assert_eq!((row[29], row[30], row[31]), (20.0, 10.0, 10.0), "row {y}");
        }
    }

    #[test]
    fn noise_shrinks_and_invalid_pixels_stay_invalid() {
        let (w, h) = (48, 48);
        let mut seed = 3;
        let truth = |x: usize| 15.0 + 0.05 * x as f32;
        // One surface of even brightness: every neighbour counts.
        let intensity: Vec<u8> = (0..w * h)
            .map(|_| 120 + (uniform(&mut seed) * 6.0) as u8)
            .collect();
        let noisy: Vec<f32> = (0..w * h)
            .map(|i| {
                let u = uniform(&mut seed);
                if i % 11 == 0 {
                    f32::NAN
                } else if u < 0.05 {
                    truth(i % w) + 8.0 // a wrong match
                } else {
                    truth(i % w) + (u - 0.5) * 1.2
                }
            })
            .collect();
        let mut filtered = noisy.clone();
        filter_disparity(&mut filtered, &intensity, (w, h), &GuidedMedian::default());
        let error = |d: &[f32]| {
            let mut e: Vec<f32> = d
                .iter()
                .enumerate()
                .filter(|(_, v)| v.is_finite())
                .map(|(i, v)| (v - truth(i % w)).abs())
                .collect();
            e.sort_by(f32::total_cmp);
            (e[e.len() / 2], e.iter().filter(|&&v| v > 4.0).count())
        };
        let (before, wrong_before) = error(&noisy);
        let (after, wrong_after) = error(&filtered);
        assert!(after < 0.6 * before, "median error {before} → {after}");
        assert!(
            wrong_after * 4 < wrong_before,
            "wrong {wrong_before} → {wrong_after}"
        );
        for (a, b) in noisy.iter().zip(&filtered) {
            assert_eq!(a.is_nan(), b.is_nan(), "validity must not change");
        }
    }

    #[test]
    fn off_leaves_the_map_alone_and_bad_parameters_are_named() {
        let reference = Image::filled(16, 16, 1.0f32);
        let mask = Image::filled(16, 16, true);
        let mut map = DisparityMap {
            disparity_px: Image::from_vec(16, 16, (0..256).map(|i| i as f32).collect()).unwrap(),
            confidence: Image::filled(16, 16, 1.0),
        };
        let before = map.disparity_px.data.clone();
        assert_eq!(
            guided_median(&mut map, &reference, &mask, &GuidedMedian::off()),
            0
        );
        assert_eq!(map.disparity_px.data, before);
        for (bad, name) in [
            (
                GuidedMedian {
                    radius_px: 40,
                    ..GuidedMedian::default()
                },
                "radius",
            ),
            (
                GuidedMedian {
                    stride_px: 0,
                    ..GuidedMedian::default()
                },
                "stride",
            ),
            (
                GuidedMedian {
                    intensity_sigma: 0.0,
                    ..GuidedMedian::default()
                },
                "intensity σ",
            ),
            (
                GuidedMedian {
                    min_step_px: f32::NAN,
                    ..GuidedMedian::default()
                },
                "minimum step",
            ),
        ] {
            let message = bad.validate().unwrap_err();
            assert!(message.contains(name), "{message}");
        }
        assert!(GuidedMedian::default().validate().is_ok());
    }
}
