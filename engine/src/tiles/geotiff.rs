//! In-memory single-band Float32 GeoTIFF tiles in EPSG:3857 (GDAL reads them directly):
//! ModelPixelScale + ModelTiepoint georeferencing, a GeoKeyDirectory naming EPSG:3857,
//! and `GDAL_NODATA = nan`. No mask band: nodata pixels are NaN. GDAL's metadata tag says
//! what the band holds (description, unit m, vertical reference), as the dsm rasters do.

use std::io::Cursor;

use thiserror::Error;
use tiff::decoder::{Decoder, DecodingResult};
use tiff::encoder::{colortype, Compression, DeflateLevel, TiffEncoder};
use tiff::tags::Tag;

use super::grid::PixelGrid;
use crate::height_reference::HeightReference;
use crate::image::Image;

#[derive(Debug, Error)]
pub enum GeoTiffError {
    #[error("heights are {width}×{height} but the tile grid is {grid_width}×{grid_height}")]
    Shape {
        width: usize,
        height: usize,
        grid_width: usize,
        grid_height: usize,
    },
    #[error("TIFF encoding failed: {0}")]
    Encode(#[source] tiff::TiffError),
    #[error("not a Float32 GeoTIFF tile: {0}")]
    Decode(String),
}

/// Compression of the tile's single strip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TiffCompression {
    Uncompressed,
    /// Deflate at its fastest level: ~2× smaller for smooth DSMs at little cost.
    #[default]
    Deflate,
}

const EPSG_WEB_MERCATOR: u16 = 3857;

/// TIFF tag GDAL_METADATA: GDAL's XML of dataset and band metadata.
const GDAL_METADATA_TAG: u16 = 42112;

/// What a tile's band holds, written into GDAL's metadata tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TileBand {
    /// Heights (m) from a vertical reference.
    Heights(HeightReference),
    /// Slope of the surface, degrees from horizontal.
    SlopeDeg,
    /// Direction the surface faces, degrees clockwise from north.
    AspectDeg,
    /// Confidence of the heights, 0 to 1.
    Confidence,
}

impl Default for TileBand {
    fn default() -> Self {
        Self::Heights(HeightReference::default())
    }
}

/// The band's description and unit (and the heights' vertical reference), in GDAL's XML.
fn band_metadata(band: TileBand) -> String {
    let (dataset_items, description, unit) = match band {
        TileBand::Heights(reference) => (
            format!(
                "<Item name=\"VERTICAL_REFERENCE\">{}</Item>",
                reference.vertical_reference()
            ),
            reference.description(),
            Some("m"),
        ),
        TileBand::SlopeDeg => (
            String::new(),
            "slope, degrees from horizontal",
            Some("degree"),
        ),
        TileBand::AspectDeg => (
            String::new(),
            "aspect, degrees clockwise from north (the direction downhill; nodata where flat)",
            Some("degree"),
        ),
        TileBand::Confidence => (
            String::new(),
            "confidence of the height, 0 (none) to 1 (every pair agrees, no spread)",
            None,
        ),
    };
    let unit = unit
        .map(|u| format!("<Item name=\"UNITTYPE\" sample=\"0\" role=\"unittype\">{u}</Item>"))
        .unwrap_or_default();
    format!(
        "<GDALMetadata>{dataset_items}\
         <Item name=\"DESCRIPTION\" sample=\"0\" role=\"description\">{description}</Item>\
         {unit}</GDALMetadata>"
    )
}

/// GeoKeyDirectory: version 1.1.0, three keys: projected model, pixel-is-area, EPSG:3857.
fn geo_key_directory() -> [u16; 16] {
    const GT_MODEL_TYPE: u16 = 1024;
    const GT_RASTER_TYPE: u16 = 1025;
    const PROJECTED_CS_TYPE: u16 = 3072;
    const MODEL_TYPE_PROJECTED: u16 = 1;
    const RASTER_PIXEL_IS_AREA: u16 = 1;
    [
        1,
        1,
        0,
        3, //
        GT_MODEL_TYPE,
        0,
        1,
        MODEL_TYPE_PROJECTED, //
        GT_RASTER_TYPE,
        0,
        1,
        RASTER_PIXEL_IS_AREA, //
        PROJECTED_CS_TYPE,
        0,
        1,
        EPSG_WEB_MERCATOR,
    ]
}

/// Encodes values (NaN = nodata) laid on `grid`, holding `band`, as a GeoTIFF.
pub fn encode_geotiff(
    heights: &Image<f32>,
    grid: &PixelGrid,
    band: TileBand,
    compression: TiffCompression,
) -> Result<Vec<u8>, GeoTiffError> {
    if heights.width != grid.width || heights.height != grid.height {
        return Err(GeoTiffError::Shape {
            width: heights.width,
            height: heights.height,
            grid_width: grid.width,
            grid_height: grid.height,
        });
    }
    let mut out = Cursor::new(Vec::with_capacity(heights.len() * 4 + 1024));
    {
        let compression = match compression {
            TiffCompression::Uncompressed => Compression::Uncompressed,
            TiffCompression::Deflate => Compression::Deflate(DeflateLevel::Fast),
        };
        let mut tiff = TiffEncoder::new(&mut out)
            .map_err(GeoTiffError::Encode)?
            .with_compression(compression);
        let mut image = tiff
            .new_image::<colortype::Gray32Float>(grid.width as u32, grid.height as u32)
            .map_err(GeoTiffError::Encode)?;
        // One strip for the whole tile: fewest tags, one deflate stream.
        image
            .rows_per_strip(grid.height as u32)
            .map_err(GeoTiffError::Encode)?;
        let dir = image.encoder();
        let scale = [grid.pixel_size_m, grid.pixel_size_m, 0.0];
        let tiepoint = [0.0, 0.0, 0.0, grid.origin_x_m, grid.origin_y_m, 0.0];
        dir.write_tag(Tag::ModelPixelScaleTag, &scale[..])
            .map_err(GeoTiffError::Encode)?;
        dir.write_tag(Tag::ModelTiepointTag, &tiepoint[..])
            .map_err(GeoTiffError::Encode)?;
        dir.write_tag(Tag::GeoKeyDirectoryTag, &geo_key_directory()[..])
            .map_err(GeoTiffError::Encode)?;
        dir.write_tag(
            Tag::Unknown(GDAL_METADATA_TAG),
            band_metadata(band).as_str(),
        )
        .map_err(GeoTiffError::Encode)?;
        dir.write_tag(Tag::GdalNodata, "nan")
            .map_err(GeoTiffError::Encode)?;
        image
            .write_data(&heights.data)
            .map_err(GeoTiffError::Encode)?;
    }
    Ok(out.into_inner())
}

/// A decoded tile: heights and the georeferencing read back from the tags.
#[derive(Debug, Clone)]
pub struct DecodedGeoTiff {
    pub heights: Image<f32>,
    pub pixel_scale: [f64; 3],
    pub tiepoint: [f64; 6],
    pub epsg: Option<u16>,
    pub nodata: Option<String>,
}

/// Reads back a tile written by [`encode_geotiff`] (or any single-band Float32 GeoTIFF strip image).
pub fn decode_geotiff(bytes: &[u8]) -> Result<DecodedGeoTiff, GeoTiffError> {
    let err = |e: tiff::TiffError| GeoTiffError::Decode(e.to_string());
    let mut decoder = Decoder::new(Cursor::new(bytes)).map_err(err)?;
    let (width, height) = decoder.dimensions().map_err(err)?;
    let scale = decoder
        .get_tag_f64_vec(Tag::ModelPixelScaleTag)
        .map_err(err)?;
    let tie = decoder
        .get_tag_f64_vec(Tag::ModelTiepointTag)
        .map_err(err)?;
    let keys = decoder
        .get_tag_u16_vec(Tag::GeoKeyDirectoryTag)
        .map_err(err)?;
    let nodata = decoder.get_tag_ascii_string(Tag::GdalNodata).ok();
    let data = match decoder.read_image().map_err(err)? {
        DecodingResult::F32(v) => v,
        _ => return Err(GeoTiffError::Decode("samples are not Float32".into())),
    };
    let (pixel_scale, tiepoint) = match (scale.as_slice(), tie.as_slice()) {
        (&[a, b, c], &[d, e, f, g, h, i]) => ([a, b, c], [d, e, f, g, h, i]),
        _ => {
            return Err(GeoTiffError::Decode(
                "malformed ModelPixelScale/ModelTiepoint".into(),
            ))
        }
    };
    let epsg = keys
        .chunks_exact(4)
        .skip(1)
        .find(|k| k[0] == 3072 && k[1] == 0)
        .map(|k| k[3]);
    let heights = Image::from_vec(width as usize, height as usize, data)
        .ok_or_else(|| GeoTiffError::Decode("sample count does not match the dimensions".into()))?;
    Ok(DecodedGeoTiff {
        heights,
        pixel_scale,
        tiepoint,
        epsg,
        nodata: nodata.map(|s| s.trim_end_matches('\0').to_string()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tiles::grid::{TileId, TileSize};

    fn sample_tile() -> (Image<f32>, PixelGrid) {
        let grid = TileId::new(15, 30_000, 18_000)
            .unwrap()
            .pixel_grid(TileSize::Standard);
        let mut heights = Image::filled(256, 256, 0.0f32);
        for row in 0..256 {
            for col in 0..256 {
                *heights.get_mut(col, row) = 100.0 + col as f32 * 0.25 - row as f32 * 0.125;
            }
        }
        *heights.get_mut(3, 4) = f32::NAN;
        (heights, grid)
    }

    #[test]
    fn round_trips_heights_and_georeferencing() {
        let (heights, grid) = sample_tile();
        for compression in [TiffCompression::Uncompressed, TiffCompression::Deflate] {
            let bytes = encode_geotiff(&heights, &grid, Default::default(), compression).unwrap();
            let back = decode_geotiff(&bytes).unwrap();
            assert_eq!(back.heights.width, 256);
            assert!(back.heights.get(3, 4).is_nan());
            for (a, b) in heights.data.iter().zip(&back.heights.data) {
                assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
            }
            assert_eq!(
                back.pixel_scale,
                [grid.pixel_size_m, grid.pixel_size_m, 0.0]
            );
            assert_eq!(back.tiepoint[3], grid.origin_x_m);
            assert_eq!(back.tiepoint[4], grid.origin_y_m);
            assert_eq!(back.epsg, Some(3857));
            assert_eq!(back.nodata.as_deref(), Some("nan"));
        }
    }

    #[test]
    fn wrong_shape_is_refused() {
        let (_, grid) = sample_tile();
        let small = Image::filled(10, 10, 1.0f32);
        let e = encode_geotiff(&small, &grid, Default::default(), TiffCompression::Deflate)
            .unwrap_err();
        assert!(e.to_string().contains("10×10"), "{e}");
    }

    /// GDAL itself reads the tile's georeferencing and nodata.
    #[cfg(feature = "gis")]
    #[test]
    fn gdal_opens_the_tile_with_its_georeferencing() {
        use gdal::Dataset;
        let (heights, grid) = sample_tile();
        let bytes = encode_geotiff(
            &heights,
            &grid,
            Default::default(),
            TiffCompression::Deflate,
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tile.tif");
        std::fs::write(&path, &bytes).unwrap();
        let ds = Dataset::open(&path).unwrap();
        let gt = ds.geo_transform().unwrap();
        let expected = grid.geo_transform();
        for i in 0..6 {
            assert!(
                (gt[i] - expected[i]).abs() < 1e-6,
                "geotransform {gt:?} vs {expected:?}"
            );
        }
        let srs = ds.spatial_ref().unwrap();
        assert_eq!(srs.auth_code().unwrap(), 3857);
        let band = ds.rasterband(1).unwrap();
        assert!(band.no_data_value().unwrap().is_nan());
        assert_eq!(ds.raster_count(), 1);
        let buf = band.read_band_as::<f32>().unwrap();
        assert_eq!(buf.data()[10], heights.data[10]);
        assert_eq!(band.unit(), "m");
    }

    #[cfg(feature = "gis")]
    #[test]
    fn gdal_reads_what_a_slope_tile_holds() {
        use gdal::Metadata;
        let (values, grid) = sample_tile();
        let bytes =
            encode_geotiff(&values, &grid, TileBand::SlopeDeg, TiffCompression::Deflate).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("slope.tif");
        std::fs::write(&path, &bytes).unwrap();
        let ds = gdal::Dataset::open(&path).unwrap();
        let band = ds.rasterband(1).unwrap();
        assert_eq!(band.unit(), "degree");
        assert_eq!(
            band.description().unwrap(),
            "slope, degrees from horizontal"
        );
        assert_eq!(ds.metadata_item("VERTICAL_REFERENCE", ""), None);
    }
}
