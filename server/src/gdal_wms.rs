//! A layer as a GDAL WMS service description (`<GDAL_WMS>`, TMS mini-driver over the
//! layer's Float32 GeoTIFF tiles), so GDAL's own WMS driver — in every GDAL tool and in
//! QGIS — reads the heights without the DSMTILES plugin.
//!
//! The raster covers the layer's tiles at its max zoom, aligned to the tiles of the coarsest
//! overview (the first zoom down where the layer spans at most 2×2 tiles, not below the
//! lowest served zoom), as the DSMTILES driver lays out its dataset: GDAL's WMS driver finds
//! an overview's tile as `(TileX >> level) + block`, which is exact only on that alignment.

use engine::tiles::grid::{resolution_m, tile_range, ORIGIN_SHIFT_M};
use engine::tiles::{LonLatBounds, TileError};

const TILE_PX: u64 = 256;
/// The coarsest overview spans at most this many tiles each way (a small layer straddling a
/// tile corner needs 2 at every zoom).
const COARSEST_OVERVIEW_TILES: u32 = 2;

/// What the description needs to know of a layer.
#[derive(Debug, Clone)]
pub struct WmsLayer<'a> {
    /// `{base}/layers/{name}` without a trailing slash.
    pub layer_url: &'a str,
    pub bounds: &'a LonLatBounds,
    pub min_zoom: u8,
    pub max_zoom: u8,
    /// Parallel tile requests GDAL may make.
    pub max_connections: usize,
    /// The tiles' file suffix: `tif` (heights) or `confidence.tif`.
    pub tile_suffix: &'a str,
    /// Appended to every tile URL, e.g. `?heights=egm96`.
    pub tile_query: &'a str,
}

/// The tiles of the full-resolution level and how many overviews lie below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layout {
    x0: u64,
    y0: u64,
    tiles_x: u64,
    tiles_y: u64,
    overviews: u8,
}

fn layout(bounds: &LonLatBounds, min_zoom: u8, max_zoom: u8) -> Result<Layout, TileError> {
    let min_zoom = min_zoom.min(max_zoom);
    let mut coarsest = max_zoom;
    let mut range = tile_range(bounds, max_zoom)?;
    for zoom in (min_zoom..=max_zoom).rev() {
        coarsest = zoom;
        range = tile_range(bounds, zoom)?;
        let (xs, ys) = &range;
        let fits =
            |r: &std::ops::RangeInclusive<u32>| r.end() - r.start() < COARSEST_OVERVIEW_TILES;
        if fits(xs) && fits(ys) {
            break;
        }
    }
    let scale = 1u64 << (max_zoom - coarsest);
    let (xs, ys) = range;
    Ok(Layout {
        x0: u64::from(*xs.start()) * scale,
        y0: u64::from(*ys.start()) * scale,
        tiles_x: u64::from(xs.end() - xs.start() + 1) * scale,
        tiles_y: u64::from(ys.end() - ys.start() + 1) * scale,
        overviews: max_zoom - coarsest,
    })
}

/// The `<GDAL_WMS>` document of a layer.
pub fn service_description(layer: &WmsLayer) -> Result<String, TileError> {
    let l = layout(layer.bounds, layer.min_zoom, layer.max_zoom)?;
    let res_m = resolution_m(layer.max_zoom, TILE_PX as usize);
    let tile_m = res_m * TILE_PX as f64;
    let ulx = -ORIGIN_SHIFT_M + l.x0 as f64 * tile_m;
    let uly = ORIGIN_SHIFT_M - l.y0 as f64 * tile_m;
    let lrx = ulx + l.tiles_x as f64 * tile_m;
    let lry = uly - l.tiles_y as f64 * tile_m;
    let url = xml_escape(&format!(
        "{}/tiles/${{z}}/${{x}}/${{y}}.{}{}",
        layer.layer_url, layer.tile_suffix, layer.tile_query
    ));
    Ok(format!(
        r#"<GDAL_WMS>
  <Service name="TMS">
    <ServerUrl>{url}</ServerUrl>
  </Service>
  <DataWindow>
    <UpperLeftX>{ulx}</UpperLeftX>
    <UpperLeftY>{uly}</UpperLeftY>
    <LowerRightX>{lrx}</LowerRightX>
    <LowerRightY>{lry}</LowerRightY>
    <SizeX>{sx}</SizeX>
    <SizeY>{sy}</SizeY>
    <TileLevel>{z}</TileLevel>
    <TileX>{x0}</TileX>
    <TileY>{y0}</TileY>
    <YOrigin>top</YOrigin>
  </DataWindow>
  <Projection>EPSG:3857</Projection>
  <BlockSizeX>{TILE_PX}</BlockSizeX>
  <BlockSizeY>{TILE_PX}</BlockSizeY>
  <BandsCount>1</BandsCount>
  <DataType>Float32</DataType>
  <DataValues NoData="nan"/>
  <OverviewCount>{overviews}</OverviewCount>
  <ZeroBlockHttpCodes>204</ZeroBlockHttpCodes>
  <MaxConnections>{conns}</MaxConnections>
</GDAL_WMS>
"#,
        sx = l.tiles_x * TILE_PX,
        sy = l.tiles_y * TILE_PX,
        z = layer.max_zoom,
        x0 = l.x0,
        y0 = l.y0,
        overviews = l.overviews,
        conns = layer.max_connections.max(1),
    ))
}

pub(crate) fn xml_escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds() -> LonLatBounds {
        LonLatBounds::new(55.4466, -20.9032, 55.4534, -20.8968).unwrap()
    }

    #[test]
    fn full_level_is_aligned_to_the_coarsest_overview() {
        let l = layout(&bounds(), 0, 19).unwrap();
        let k = l.overviews;
        let scale = 1u64 << k;
        assert!(k > 0);
        assert_eq!(l.x0 % scale, 0);
        assert_eq!(l.y0 % scale, 0);
        assert!(l.tiles_x / scale <= 2 && l.tiles_y / scale <= 2);
        // Every level covers the layer.
        let (xs, ys) = tile_range(&bounds(), 19).unwrap();
        assert!(l.x0 <= u64::from(*xs.start()) && u64::from(*xs.end()) < l.x0 + l.tiles_x);
        assert!(l.y0 <= u64::from(*ys.start()) && u64::from(*ys.end()) < l.y0 + l.tiles_y);
    }

    #[test]
    fn overviews_stop_at_the_lowest_served_zoom() {
        let l = layout(&bounds(), 18, 19).unwrap();
        assert_eq!(l.overviews, 1);
        let l = layout(&bounds(), 19, 19).unwrap();
        assert_eq!(l.overviews, 0);
    }

    #[test]
    fn description_names_the_tif_tiles_and_escapes_the_url() {
        let xml = service_description(&WmsLayer {
            layer_url: "http://h:1/layers/a&b",
            bounds: &bounds(),
            min_zoom: 0,
            max_zoom: 19,
            max_connections: 4,
            tile_suffix: "tif",
            tile_query: "",
        })
        .unwrap();
        assert!(xml
            .contains("<ServerUrl>http://h:1/layers/a&amp;b/tiles/${z}/${x}/${y}.tif</ServerUrl>"));
        assert!(xml.contains("<DataType>Float32</DataType>"));
        assert!(xml.contains("<TileLevel>19</TileLevel>"));
        roxmltree::Document::parse(&xml).expect("well-formed XML");
    }
}
