//! Elevation encoded in RGB PNG tiles, as web maps read them:
//! - Mapbox Terrain-RGB: h = −10000 + (R·65536 + G·256 + B)·0.1 (0.1 m steps),
//! - Terrarium:         h = R·256 + G + B/256 − 32768 (1/256 m steps).
//!
//! Heights are rounded to the nearest step (not truncated) and clamped to the range the
//! encoding holds. Nodata pixels (NaN) get a configurable height — never (0,0,0), which
//! would decode as −10000 m (Terrain-RGB) or −32768 m (Terrarium) cliffs.

use thiserror::Error;

use crate::image::Image;

#[derive(Debug, Error)]
pub enum PngError {
    #[error("PNG encoding failed: {0}")]
    Encode(#[from] png::EncodingError),
    #[error("PNG decoding failed: {0}")]
    Decode(#[from] png::DecodingError),
    #[error("PNG is not 8-bit RGB: {0}")]
    Format(String),
    #[error("nodata height {0} is not a finite number")]
    NodataHeight(f32),
}

/// Which RGB elevation encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RgbEncoding {
    TerrainRgb,
    Terrarium,
}

const MAX_CODE: f64 = 16_777_215.0; // 2^24 − 1

impl RgbEncoding {
    /// Height step between consecutive codes (m).
    pub fn precision_m(self) -> f64 {
        match self {
            Self::TerrainRgb => 0.1,
            Self::Terrarium => 1.0 / 256.0,
        }
    }

    /// The 24-bit code of a height, rounded to the nearest step and clamped.
    fn code(self, height_m: f64) -> u32 {
        let code = match self {
            Self::TerrainRgb => ((height_m + 10_000.0) * 10.0).round(),
            Self::Terrarium => ((height_m + 32_768.0) * 256.0).round(),
        };
        code.clamp(0.0, MAX_CODE) as u32
    }

    pub fn encode_height(self, height_m: f64) -> [u8; 3] {
        let c = self.code(height_m);
        [(c >> 16) as u8, (c >> 8) as u8, c as u8]
    }

    pub fn decode_height(self, rgb: [u8; 3]) -> f64 {
        let [r, g, b] = rgb.map(f64::from);
        match self {
            Self::TerrainRgb => -10_000.0 + (r * 65_536.0 + g * 256.0 + b) * 0.1,
            Self::Terrarium => r * 256.0 + g + b / 256.0 - 32_768.0,
        }
    }

    /// TileJSON `encoding` value.
    pub fn tilejson_name(self) -> &'static str {
        match self {
            Self::TerrainRgb => "mapbox",
            Self::Terrarium => "terrarium",
        }
    }
}

/// Encodes heights as an RGB PNG; NaN pixels get `nodata_height_m`.
pub fn encode_png(
    heights: &Image<f32>,
    encoding: RgbEncoding,
    nodata_height_m: f32,
) -> Result<Vec<u8>, PngError> {
    if !nodata_height_m.is_finite() {
        return Err(PngError::NodataHeight(nodata_height_m));
    }
    let nodata_rgb = encoding.encode_height(nodata_height_m as f64);
    let mut rgb = Vec::with_capacity(heights.len() * 3);
    for &h in &heights.data {
        let px = if h.is_finite() {
            encoding.encode_height(h as f64)
        } else {
            nodata_rgb
        };
        rgb.extend_from_slice(&px);
    }
    write_png(heights.width, heights.height, png::ColorType::Rgb, &rgb)
}

/// An 8-bit PNG of `pixels` (row-major, `color`'s channels each), fast compression.
pub(crate) fn write_png(
    width: usize,
    height: usize,
    color: png::ColorType,
    pixels: &[u8],
) -> Result<Vec<u8>, PngError> {
    let mut out = Vec::with_capacity(pixels.len() / 2);
    {
        let mut encoder = png::Encoder::new(&mut out, width as u32, height as u32);
        encoder.set_color(color);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(pixels)?;
        writer.finish()?;
    }
    Ok(out)
}

/// Decodes an RGB PNG written by [`encode_png`] into heights (no nodata interpretation).
pub fn decode_png(bytes: &[u8], encoding: RgbEncoding) -> Result<Image<f32>, PngError> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info()?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| PngError::Format("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf)?;
    if info.color_type != png::ColorType::Rgb || info.bit_depth != png::BitDepth::Eight {
        return Err(PngError::Format(format!(
            "{:?} {:?}",
            info.color_type, info.bit_depth
        )));
    }
    let data: Vec<f32> = buf[..info.buffer_size()]
        .chunks_exact(3)
        .map(|p| encoding.decode_height([p[0], p[1], p[2]]) as f32)
        .collect();
    Image::from_vec(info.width as usize, info.height as usize, data)
        .ok_or_else(|| PngError::Format("pixel count does not match the dimensions".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terrain_rgb_matches_the_published_formula() {
        // Mapbox's documentation: 0 m ↔ code 100000 = (1, 134, 160).
        assert_eq!(RgbEncoding::TerrainRgb.encode_height(0.0), [1, 134, 160]);
        // Terrarium: 0 m ↔ 32768·256 = (128, 0, 0).
        assert_eq!(RgbEncoding::Terrarium.encode_height(0.0), [128, 0, 0]);
    }

    #[test]
    fn encoding_rounds_instead_of_truncating() {
        // 12.36 m lies 0.06 above 12.3 and 0.04 below 12.4: rounding gives 12.4.
        let h = RgbEncoding::TerrainRgb.decode_height(RgbEncoding::TerrainRgb.encode_height(12.36));
        assert!((h - 12.4).abs() < 1e-9, "{h}");
        let h = RgbEncoding::TerrainRgb.decode_height(RgbEncoding::TerrainRgb.encode_height(-3.26));
        assert!((h + 3.3).abs() < 1e-9, "{h}");
    }

    #[test]
    fn round_trip_error_is_within_half_a_step() {
        for enc in [RgbEncoding::TerrainRgb, RgbEncoding::Terrarium] {
            let mut h = -420.0;
            while h < 8_848.0 {
                let back = enc.decode_height(enc.encode_height(h));
                assert!(
                    (back - h).abs() <= enc.precision_m() / 2.0 + 1e-9,
                    "{enc:?} {h} -> {back}"
                );
                h += 0.0137;
            }
        }
    }

    #[test]
    fn out_of_range_heights_clamp() {
        assert_eq!(RgbEncoding::TerrainRgb.encode_height(-20_000.0), [0, 0, 0]);
        assert_eq!(
            RgbEncoding::TerrainRgb.encode_height(2.0e6),
            [255, 255, 255]
        );
    }

    #[test]
    fn png_round_trip_with_nodata() {
        let mut heights = Image::filled(256, 256, 0.0f32);
        for (i, h) in heights.data.iter_mut().enumerate() {
            *h = 50.0 + (i % 977) as f32 * 0.731;
        }
        heights.data[17] = f32::NAN;
        for enc in [RgbEncoding::TerrainRgb, RgbEncoding::Terrarium] {
            let bytes = encode_png(&heights, enc, 0.0).unwrap();
            let back = decode_png(&bytes, enc).unwrap();
            assert_eq!((back.width, back.height), (256, 256));
            assert_eq!(back.data[17], 0.0, "nodata decodes to the nodata height");
            for (i, (a, b)) in heights.data.iter().zip(&back.data).enumerate() {
                if i != 17 {
                    assert!(
                        ((a - b) as f64).abs() <= enc.precision_m() / 2.0 + 1e-4,
                        "{a} vs {b}"
                    );
                }
            }
        }
        assert!(encode_png(&heights, RgbEncoding::TerrainRgb, f32::NAN).is_err());
    }

    #[test]
    fn nodata_is_never_black_by_default_height() {
        assert_ne!(RgbEncoding::TerrainRgb.encode_height(0.0), [0, 0, 0]);
        assert_ne!(RgbEncoding::Terrarium.encode_height(0.0), [0, 0, 0]);
    }
}
