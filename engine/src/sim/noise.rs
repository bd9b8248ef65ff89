//! Deterministic hash-based noise: textures, terrain undulation, canopy roughness.
//!
//! Pure functions of (seed, position), so every cell can be evaluated in parallel and
//! the result does not depend on evaluation order or thread count.

/// SplitMix64 finaliser: a well-mixed 64-bit hash.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A hash of a seed and an integer lattice point, uniform in [0, 1).
#[inline]
pub fn lattice_unit(seed: u64, x: i64, y: i64) -> f64 {
    let h = mix64(seed ^ mix64((x as u64).wrapping_mul(0x9E37_79B9) ^ mix64(y as u64)));
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1] with unit lattice spacing.
pub fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (ix, iy) = (x0 as i64, y0 as i64);
    let v00 = lattice_unit(seed, ix, iy);
    let v10 = lattice_unit(seed, ix + 1, iy);
    let v01 = lattice_unit(seed, ix, iy + 1);
    let v11 = lattice_unit(seed, ix + 1, iy + 1);
    let top = v00 + (v10 - v00) * sx;
    let bottom = v01 + (v11 - v01) * sx;
    top + (bottom - top) * sy
}

/// Fractal sum of `octaves` value-noise layers, the first with wavelength `wavelength_m`;
/// in [0, 1].
pub fn fbm(seed: u64, x_m: f64, y_m: f64, wavelength_m: f64, octaves: u32) -> f64 {
    let mut sum = 0.0;
    let mut amplitude = 1.0;
    let mut total = 0.0;
    let mut frequency = 1.0 / wavelength_m;
    for octave in 0..octaves {
        let s = seed.wrapping_add(u64::from(octave).wrapping_mul(0x632B_E59B_D9B4_E019));
        sum += amplitude * value_noise(s, x_m * frequency, y_m * frequency);
        total += amplitude;
        amplitude *= 0.5;
        frequency *= 2.0;
    }
    sum / total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_seed_dependent() {
        let a: Vec<f64> = (0..200)
            .map(|i| fbm(7, i as f64 * 0.37, 3.1, 10.0, 4))
            .collect();
        let b: Vec<f64> = (0..200)
            .map(|i| fbm(7, i as f64 * 0.37, 3.1, 10.0, 4))
            .collect();
        let c: Vec<f64> = (0..200)
            .map(|i| fbm(8, i as f64 * 0.37, 3.1, 10.0, 4))
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|v| (0.0..=1.0).contains(v)));
        let spread =
            a.iter().cloned().fold(f64::MIN, f64::max) - a.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 0.2, "noise too flat: {spread}");
    }
}
