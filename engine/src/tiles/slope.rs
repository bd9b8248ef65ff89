//! Slope and aspect tiles: the steepness of the surface in degrees from horizontal and the
//! direction it faces, from Horn's 3×3 gradient as `gdaldem slope` and `gdaldem aspect`
//! compute them, as Float32 values for analysis or (slope) coloured for display. Like the
//! hillshade, each tile is computed with a one-pixel ring of its neighbours' heights, so
//! tile edges do not show.

use super::hillshade::map_gradients;
use super::terrain_rgb::{write_png, PngError};
use crate::image::Image;

/// The display ramp: slope (degrees) and colour, interpolated linearly between stops.
/// Light for flat ground, dark for walls (a magma-like ramp, readable by colour-blind
/// users and in grey).
pub const SLOPE_COLOUR_STOPS: [(f32, [u8; 3]); 7] = [
    (0.0, [252, 253, 191]),
    (5.0, [254, 176, 120]),
    (15.0, [241, 96, 93]),
    (30.0, [183, 55, 121]),
    (45.0, [114, 31, 129]),
    (60.0, [44, 17, 95]),
    (90.0, [0, 0, 4]),
];

/// Slope (degrees, 0–90) of the inner (w − 2) × (h − 2) pixels of `padded` (heights, NaN =
/// nodata) whose pixels measure `pixel_size_m` on the ground; NaN where any height of the
/// 3×3 window is missing.
pub fn slope_deg(padded: &Image<f32>, pixel_size_m: f64) -> Image<f32> {
    map_gradients(padded, pixel_size_m, f32::NAN, |[east, north]| {
        east.hypot(north).atan().to_degrees() as f32
    })
}

/// Aspect (degrees clockwise from north, 0 ≤ a < 360: the compass direction the slope
/// faces, downhill) of the inner pixels of `padded`, as [`slope_deg`]'s; NaN where the
/// surface is flat (no direction) or any height of the window is missing, as gdaldem's
/// nodata.
pub fn aspect_deg(padded: &Image<f32>, pixel_size_m: f64) -> Image<f32> {
    map_gradients(padded, pixel_size_m, f32::NAN, |[east, north]| {
        if east == 0.0 && north == 0.0 {
            return f32::NAN;
        }
        // Downhill is against the gradient: towards (−east, −north).
        let azimuth = (-east).atan2(-north).to_degrees();
        let azimuth = if azimuth < 0.0 {
            azimuth + 360.0
        } else {
            azimuth
        };
        (azimuth as f32) % 360.0
    })
}

/// The ramp's colour of a slope (degrees); slopes beyond the last stop take its colour.
pub fn slope_colour(slope_deg: f32) -> [u8; 3] {
    let stops = &SLOPE_COLOUR_STOPS;
    let upper = stops
        .iter()
        .position(|&(deg, _)| slope_deg <= deg)
        .unwrap_or(stops.len() - 1)
        .max(1);
    let ((d0, c0), (d1, c1)) = (stops[upper - 1], stops[upper]);
    let f = ((slope_deg - d0) / (d1 - d0)).clamp(0.0, 1.0);
    [0, 1, 2].map(|k| (c0[k] as f32 + (c1[k] as f32 - c0[k] as f32) * f).round() as u8)
}

/// An RGBA PNG of slopes in the ramp's colours: opaque, transparent where NaN.
pub fn encode_slope_png(slope_deg: &Image<f32>) -> Result<Vec<u8>, PngError> {
    let pixels: Vec<u8> = slope_deg
        .data
        .iter()
        .flat_map(|&deg| {
            if deg.is_nan() {
                [0; 4]
            } else {
                let [r, g, b] = slope_colour(deg);
                [r, g, b, 255]
            }
        })
        .collect();
    write_png(
        slope_deg.width,
        slope_deg.height,
        png::ColorType::Rgba,
        &pixels,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plane rising `east` metres per pixel towards the east, 4 × 4 with its ring.
    fn ramp(east: f32) -> Image<f32> {
        Image::from_vec(4, 4, (0..16).map(|k| east * (k % 4) as f32).collect()).unwrap()
    }

    #[test]
    fn a_plane_rising_one_metre_per_metre_slopes_45_degrees() {
        let slope = slope_deg(&ramp(2.0), 2.0);
        assert_eq!((slope.width, slope.height), (2, 2));
        assert!(
            slope.data.iter().all(|&d| (d - 45.0).abs() < 1e-4),
            "{slope:?}"
        );
        let flat = slope_deg(&ramp(0.0), 0.5);
        assert!(flat.data.iter().all(|&d| d == 0.0));
    }

    #[test]
    fn aspect_is_the_compass_direction_downhill_and_none_where_flat() {
        // Rising towards the east: it faces west.
        let west = aspect_deg(&ramp(1.0), 1.0);
        assert!(
            west.data.iter().all(|&a| (a - 270.0).abs() < 1e-4),
            "{west:?}"
        );
        let east = aspect_deg(&ramp(-1.0), 1.0);
        assert!(
            east.data.iter().all(|&a| (a - 90.0).abs() < 1e-4),
            "{east:?}"
        );
        // Rows run south: heights growing down the rows rise towards the south, facing north.
        let rising_south =
            Image::from_vec(4, 4, (0..16).map(|k| (k / 4) as f32).collect()).unwrap();
        let north = aspect_deg(&rising_south, 1.0);
        assert!(north.data.iter().all(|&a| a.abs() < 1e-4), "{north:?}");
        assert!(aspect_deg(&ramp(0.0), 1.0).data.iter().all(|a| a.is_nan()));
    }

    #[test]
    fn a_missing_height_leaves_its_windows_without_slope() {
        let mut heights = ramp(1.0);
        *heights.get_mut(0, 0) = f32::NAN;
        let slope = slope_deg(&heights, 1.0);
        assert!(slope.get(0, 0).is_nan());
        assert!(slope.get(1, 1).is_finite());
    }

    #[test]
    fn colours_follow_the_stops_and_interpolate_between_them() {
        for (deg, colour) in SLOPE_COLOUR_STOPS {
            assert_eq!(slope_colour(deg), colour);
        }
        let (c5, c15) = (SLOPE_COLOUR_STOPS[1].1, SLOPE_COLOUR_STOPS[2].1);
        let mid = slope_colour(10.0);
        for k in 0..3 {
            let expected = (c5[k] as f32 + c15[k] as f32) / 2.0;
            assert!((mid[k] as f32 - expected).abs() <= 0.5, "{mid:?}");
        }
        assert_eq!(slope_colour(-1.0), SLOPE_COLOUR_STOPS[0].1);
        assert_eq!(slope_colour(95.0), SLOPE_COLOUR_STOPS[6].1);
    }

    #[test]
    fn the_png_is_transparent_where_there_is_no_slope() {
        let slope = Image::from_vec(2, 1, vec![f32::NAN, 30.0]).unwrap();
        let png = encode_slope_png(&slope).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(png))
            .read_info()
            .unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        reader.next_frame(&mut buf).unwrap();
        assert_eq!(&buf[..8], &[0, 0, 0, 0, 183, 55, 121, 255]);
    }
}
