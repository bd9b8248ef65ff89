//! The contact sheet: every view (contrast-stretched) beside the hillshaded truth DSM and
//! the class map, tiled into one grayscale PNG so a person can see the scene at a glance.

use std::path::Path;

use super::city::class_code;
use super::SimError;
use crate::image::Image;

/// Side of one tile of the sheet, pixels.
pub const TILE_PX: usize = 512;
const GAP_PX: usize = 8;

/// Box-filter resample of `image` into a `TILE_PX` square (aspect kept, centred).
fn fit_tile(image: &Image<f32>) -> Image<f32> {
    let scale = (image.width.max(image.height) as f64 / TILE_PX as f64).max(1e-9);
    let mut tile = Image::filled(TILE_PX, TILE_PX, 0.0f32);
    let (w, h) = (
        (image.width as f64 / scale) as usize,
        (image.height as f64 / scale) as usize,
    );
    let (ox, oy) = (
        (TILE_PX - w.min(TILE_PX)) / 2,
        (TILE_PX - h.min(TILE_PX)) / 2,
    );
    for ty in 0..h.min(TILE_PX) {
        for tx in 0..w.min(TILE_PX) {
            let (x0, y0) = ((tx as f64 * scale) as usize, (ty as f64 * scale) as usize);
            let (x1, y1) = (
                (((tx + 1) as f64 * scale) as usize).clamp(x0 + 1, image.width),
                (((ty + 1) as f64 * scale) as usize).clamp(y0 + 1, image.height),
            );
            let mut sum = 0.0;
            for y in y0..y1 {
                sum += image.row(y)[x0..x1].iter().sum::<f32>();
            }
            *tile.get_mut(tx + ox, ty + oy) = sum / ((x1 - x0) * (y1 - y0)) as f32;
        }
    }
    tile
}

/// Percentile stretch of DNs to [0, 1].
pub fn stretch(view: &Image<u16>) -> Image<f32> {
    let mut sorted = view.data.clone();
    sorted.sort_unstable();
    let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q) as usize] as f32;
    let (lo, hi) = (at(0.005), at(0.995).max(at(0.005) + 1.0));
    Image {
        width: view.width,
        height: view.height,
        data: view
            .data
            .iter()
            .map(|&v| ((v as f32 - lo) / (hi - lo)).clamp(0.0, 1.0).powf(0.8))
            .collect(),
    }
}

/// Hillshade (sun from the north-west, 45°) modulated by height, in [0, 1].
pub fn hillshade(dsm: &Image<f32>, gsd_m: f64) -> Image<f32> {
    let (w, h) = (dsm.width, dsm.height);
    let lo = dsm.data.iter().cloned().fold(f32::INFINITY, f32::min);
    let hi = dsm
        .data
        .iter()
        .cloned()
        .fold(f32::NEG_INFINITY, f32::max)
        .max(lo + 1.0);
    let (az, el) = (315f64.to_radians(), 45f64.to_radians());
    let sun = [az.sin() * el.cos(), az.cos() * el.cos(), el.sin()];
    let mut out = Image::filled(w, h, 0.0f32);
    for y in 0..h {
        for x in 0..w {
            let z = |xx: usize, yy: usize| *dsm.get(xx.min(w - 1), yy.min(h - 1)) as f64;
            let dzdx = (z(x + 1, y) - z(x.saturating_sub(1), y)) / (2.0 * gsd_m);
            let dzdy = (z(x, y.saturating_sub(1)) - z(x, y + 1)) / (2.0 * gsd_m);
            let norm = (dzdx * dzdx + dzdy * dzdy + 1.0).sqrt();
            let shade = ((-dzdx * sun[0] - dzdy * sun[1] + sun[2]) / norm).max(0.0);
            let height = ((*dsm.get(x, y) - lo) / (hi - lo)) as f64;
            *out.get_mut(x, y) = (shade * (0.45 + 0.55 * height.sqrt())) as f32;
        }
    }
    out
}

/// Class map as gray levels: water dark, ground mid, trees, buildings bright.
pub fn class_shades(class: &Image<u8>) -> Image<f32> {
    Image {
        width: class.width,
        height: class.height,
        data: class
            .data
            .iter()
            .map(|&c| match c {
                class_code::WATER => 0.05,
                class_code::GROUND => 0.35,
                class_code::TREE => 0.6,
                class_code::BUILDING => 0.95,
                _ => 0.0,
            })
            .collect(),
    }
}

/// Writes the tiles (row-major, up to 3 per row) as one 8-bit grayscale PNG.
pub fn write_contact_sheet(path: &Path, tiles: &[Image<f32>]) -> Result<(), SimError> {
    let cols = tiles.len().clamp(1, 3);
    let rows = tiles.len().div_ceil(cols).max(1);
    let width = cols * TILE_PX + (cols + 1) * GAP_PX;
    let height = rows * TILE_PX + (rows + 1) * GAP_PX;
    let mut sheet = vec![24u8; width * height];
    for (n, tile) in tiles.iter().enumerate() {
        let tile = fit_tile(tile);
        let (ox, oy) = (
            GAP_PX + (n % cols) * (TILE_PX + GAP_PX),
            GAP_PX + (n / cols) * (TILE_PX + GAP_PX),
        );
        for y in 0..TILE_PX {
            for x in 0..TILE_PX {
                sheet[(oy + y) * width + ox + x] =
                    (tile.get(x, y).clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
    }
    let err = |e: &dyn std::fmt::Display| SimError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let file = std::fs::File::create(path).map_err(|e| err(&e))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| err(&e))?;
    writer.write_image_data(&sheet).map_err(|e| err(&e))?;
    writer.finish().map_err(|e| err(&e))?;
    Ok(())
}
