//! Hillshade tiles: grey PNG any web map or QGIS XYZ layer shows as it is. Horn's 3×3
//! gradient and a Lambertian sun, by default at azimuth 315°, altitude 45° — what `gdaldem
//! hillshade` computes (also with its `-az`, `-alt` and `-z`), so a tile matches gdaldem's
//! output on the same heights. Each tile is shaded with a one-pixel ring of its neighbours'
//! heights, so tile edges do not show.

use super::terrain_rgb::{write_png, PngError};
use crate::image::Image;

pub const SUN_AZIMUTH_DEG: f64 = 315.0;
pub const SUN_ALTITUDE_DEG: f64 = 45.0;

/// How a hillshade is lit: the sun's direction and the heights' vertical exaggeration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Where the sun is, degrees clockwise from north.
    pub azimuth_deg: f64,
    /// How high the sun is, degrees above the horizon.
    pub altitude_deg: f64,
    /// Heights are multiplied by it (gdaldem's `-z`): above 1 for subtle relief.
    pub z_factor: f64,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            azimuth_deg: SUN_AZIMUTH_DEG,
            altitude_deg: SUN_ALTITUDE_DEG,
            z_factor: 1.0,
        }
    }
}

/// Grey levels of the inner (w − 2) × (h − 2) pixels of `padded` (heights, NaN = nodata),
/// whose pixels measure `pixel_size_m` on the ground, lit by the default sun: 1 (facing away
/// from the sun) to 255 (facing it), 0 where any height of the 3×3 window is missing.
pub fn hillshade(padded: &Image<f32>, pixel_size_m: f64) -> Image<u8> {
    hillshade_lit(padded, pixel_size_m, &Lighting::default())
}

/// [`hillshade`] under `lighting`.
pub fn hillshade_lit(padded: &Image<f32>, pixel_size_m: f64, lighting: &Lighting) -> Image<u8> {
    let az = lighting.azimuth_deg.to_radians();
    let alt = lighting.altitude_deg.to_radians();
    let (sin_az, cos_az) = az.sin_cos();
    let z = lighting.z_factor;
    map_gradients(padded, pixel_size_m, 0u8, |[east, north]| {
        let (east, north) = (east * z, north * z);
        let lit = (alt.sin() - alt.cos() * (east * sin_az + north * cos_az))
            / (1.0 + east * east + north * north).sqrt();
        if lit <= 0.0 {
            1
        } else {
            (1.0 + 254.0 * lit).round() as u8
        }
    })
}

/// `each` of the Horn gradient (rise per metre towards east and north) of every inner pixel
/// of `padded`, `missing` where any height of its 3×3 window is missing: what gdaldem's
/// hillshade and slope start from.
pub(crate) fn map_gradients<T: Copy>(
    padded: &Image<f32>,
    pixel_size_m: f64,
    missing: T,
    mut each: impl FnMut([f64; 2]) -> T,
) -> Image<T> {
    let (w, h) = (
        padded.width.saturating_sub(2),
        padded.height.saturating_sub(2),
    );
    let mut out = Image::filled(w, h, missing);
    for row in 0..h {
        for col in 0..w {
            let z = |dc: usize, dr: usize| *padded.get(col + dc, row + dr) as f64;
            let window = [
                [z(0, 0), z(1, 0), z(2, 0)],
                [z(0, 1), z(1, 1), z(2, 1)],
                [z(0, 2), z(1, 2), z(2, 2)],
            ];
            if window.iter().flatten().any(|v| !v.is_finite()) {
                continue;
            }
            let [[a, b, c], [d, _, f], [g, hh, i]] = window;
            let east = ((c + 2.0 * f + i) - (a + 2.0 * d + g)) / (8.0 * pixel_size_m);
            let north = ((a + 2.0 * b + c) - (g + 2.0 * hh + i)) / (8.0 * pixel_size_m);
            *out.get_mut(col, row) = each([east, north]);
        }
    }
    out
}

/// A grey + alpha PNG of a hillshade: level 0 (nodata) transparent, the others opaque.
pub fn encode_hillshade_png(shade: &Image<u8>) -> Result<Vec<u8>, PngError> {
    let pixels: Vec<u8> = shade
        .data
        .iter()
        .flat_map(|&v| [v, if v == 0 { 0 } else { 255 }])
        .collect();
    write_png(
        shade.width,
        shade.height,
        png::ColorType::GrayscaleAlpha,
        &pixels,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plane rising `rise` metres per pixel towards (east, north), with a ring.
    fn plane(east: f32, north: f32) -> Image<f32> {
        let data = (0..25)
            .map(|k| east * (k % 5) as f32 - north * (k / 5) as f32)
            .collect();
        Image::from_vec(5, 5, data).unwrap()
    }

    #[test]
    fn flat_ground_gets_the_suns_altitude_and_slopes_towards_the_sun_are_brighter() {
        let flat = hillshade(&plane(0.0, 0.0), 1.0);
        let expected = (1.0 + 254.0 * SUN_ALTITUDE_DEG.to_radians().sin()).round() as u8;
        assert!(flat.data.iter().all(|&v| v == expected), "{:?}", flat.data);
        // The sun is in the north-west: a slope falling towards it faces it.
        let facing = hillshade(&plane(0.5, -0.5), 1.0);
        let away = hillshade(&plane(-0.5, 0.5), 1.0);
        assert!(facing.data[0] > expected && away.data[0] < expected);
        assert_eq!(facing.width, 3);
    }

    #[test]
    fn the_sun_can_move_and_the_relief_be_exaggerated() {
        let slope_east = plane(0.5, 0.0);
        let default = hillshade(&slope_east, 1.0).data[0];
        // A sun in the east lights a slope rising towards the east less than one in the west.
        let from = |azimuth_deg| Lighting {
            azimuth_deg,
            ..Default::default()
        };
        let east_sun = hillshade_lit(&slope_east, 1.0, &from(90.0)).data[0];
        let west_sun = hillshade_lit(&slope_east, 1.0, &from(270.0)).data[0];
        assert!(
            east_sun < default && default < west_sun,
            "{east_sun} {default} {west_sun}"
        );
        // Twice the relief: as a slope twice as steep.
        let doubled = Lighting {
            z_factor: 2.0,
            ..Default::default()
        };
        assert_eq!(
            hillshade_lit(&slope_east, 1.0, &doubled).data,
            hillshade(&plane(1.0, 0.0), 1.0).data
        );
    }

    #[test]
    fn a_missing_height_in_the_window_leaves_the_pixel_transparent() {
        let mut heights = plane(0.0, 0.0);
        *heights.get_mut(0, 0) = f32::NAN;
        let shade = hillshade(&heights, 1.0);
        assert_eq!(*shade.get(0, 0), 0);
        assert_ne!(*shade.get(1, 1), 0);
        let png = encode_hillshade_png(&shade).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(png))
            .read_info()
            .unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        reader.next_frame(&mut buf).unwrap();
        assert_eq!(&buf[..2], &[0, 0], "nodata is transparent");
        assert_eq!(buf[3], 255, "data is opaque");
    }
}
