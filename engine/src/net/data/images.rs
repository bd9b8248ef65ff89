//! Image files as grayscale `f32`: PNG (8/16-bit gray, RGB, RGBA), single-band TIFF, PFM.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use super::super::NetError;
use crate::image::{GrayImage, Image};

fn open(path: &Path) -> Result<File, NetError> {
    File::open(path).map_err(|source| NetError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Raw PNG samples as `f32` (16-bit samples as 0..65535), with the channel count.
pub fn read_png_raw(path: &Path) -> Result<(usize, usize, usize, Vec<f32>), NetError> {
    let bad = |m: String| NetError::data(path.display(), m);
    let mut decoder = png::Decoder::new(BufReader::new(open(path)?));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder
        .read_info()
        .map_err(|e| bad(format!("not a readable PNG: {e}")))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| bad("PNG too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(format!("corrupt PNG data: {e}")))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let channels = info.color_type.samples();
    let values: Vec<f32> = match info.bit_depth {
        png::BitDepth::Sixteen => buf[..info.buffer_size()]
            .chunks_exact(2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]) as f32)
            .collect(),
        png::BitDepth::Eight => buf[..info.buffer_size()]
            .iter()
            .map(|&b| b as f32)
            .collect(),
        other => return Err(bad(format!("unsupported PNG bit depth {other:?}"))),
    };
    if values.len() != w * h * channels {
        return Err(bad(format!(
            "PNG holds {} samples, expected {}",
            values.len(),
            w * h * channels
        )));
    }
    Ok((w, h, channels, values))
}

/// Grayscale from `channels` interleaved samples (ITU-R BT.601 luma for colour; alpha dropped).
pub fn to_gray(w: usize, h: usize, channels: usize, values: &[f32]) -> GrayImage {
    let data = match channels {
        1 | 2 => values.chunks_exact(channels).map(|p| p[0]).collect(),
        _ => values
            .chunks_exact(channels)
            .map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2])
            .collect(),
    };
    Image {
        width: w,
        height: h,
        data,
    }
}

pub fn read_png_gray(path: &Path) -> Result<GrayImage, NetError> {
    let (w, h, c, v) = read_png_raw(path)?;
    Ok(to_gray(w, h, c, &v))
}

/// A single-band TIFF (any integer or float sample type) as `f32`.
pub fn read_tiff_gray(path: &Path) -> Result<GrayImage, NetError> {
    use tiff::decoder::{Decoder, DecodingResult};
    let bad = |m: String| NetError::data(path.display(), m);
    let mut decoder = Decoder::new(BufReader::new(open(path)?))
        .map_err(|e| bad(format!("not a readable TIFF: {e}")))?;
    let (w, h) = decoder
        .dimensions()
        .map_err(|e| bad(format!("TIFF without dimensions: {e}")))?;
    let data: Vec<f32> = match decoder
        .read_image()
        .map_err(|e| bad(format!("corrupt TIFF data: {e}")))?
    {
        DecodingResult::U8(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::U16(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::I16(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::U32(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::I32(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        _ => return Err(bad("unsupported TIFF sample type".into())),
    };
    let (w, h) = (w as usize, h as usize);
    if data.len() != w * h {
        return Err(bad(format!(
            "TIFF holds {} samples for {w}×{h}: only single-band images are supported",
            data.len()
        )));
    }
    Ok(Image {
        width: w,
        height: h,
        data,
    })
}

/// A PFM image (`Pf` one channel or `PF` three channels, first channel kept), rows stored
/// bottom to top as the format says; negative scale = little endian.
pub fn read_pfm(path: &Path) -> Result<Image<f32>, NetError> {
    let bad = |m: String| NetError::data(path.display(), m);
    let mut bytes = vec![];
    open(path)?
        .read_to_end(&mut bytes)
        .map_err(|source| NetError::Io {
            path: path.display().to_string(),
            source,
        })?;
    // Header: three whitespace-separated tokens after the magic, then one whitespace byte.
    let mut tokens = vec![];
    let mut pos = 0;
    while tokens.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err(bad("truncated PFM header".into()));
        }
        tokens.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    pos += 1;
    let channels = match tokens[0].as_str() {
        "Pf" => 1,
        "PF" => 3,
        m => return Err(bad(format!("not a PFM file (magic {m:?})"))),
    };
    let parse = |t: &str| {
        t.parse::<usize>()
            .map_err(|_| bad(format!("bad PFM size {t:?}")))
    };
    let (w, h) = (parse(&tokens[1])?, parse(&tokens[2])?);
    let scale: f64 = tokens[3]
        .parse()
        .map_err(|_| bad(format!("bad PFM scale {:?}", tokens[3])))?;
    let need = w * h * channels * 4;
    let body = bytes.get(pos..pos + need).ok_or_else(|| {
        bad(format!(
            "PFM data truncated: {} of {need} bytes",
            bytes.len().saturating_sub(pos)
        ))
    })?;
    let little = scale < 0.0;
    let mut data = vec![0f32; w * h];
    for row in 0..h {
        for col in 0..w {
            let k = ((row * w + col) * channels) * 4;
            let b = [body[k], body[k + 1], body[k + 2], body[k + 3]];
            let v = if little {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
            data[(h - 1 - row) * w + col] = v;
        }
    }
    Ok(Image {
        width: w,
        height: h,
        data,
    })
}
