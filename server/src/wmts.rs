//! OGC WMTS 1.0.0 capabilities (RESTful) of the layers' hillshade and slope tiles (and the
//! orthophoto tiles of layers computed from images), so that WMTS
//! clients — ArcGIS, QGIS, OpenLayers, GDAL's WMTS driver — find every layer with its
//! extent, zooms and tile URL. WebMercatorQuad, the XYZ tiles' own grid.

use engine::tiles::grid::{tile_range, ORIGIN_SHIFT_M};
use engine::tiles::{LonLatBounds, TileError};

use crate::gdal_wms::xml_escape;

pub const TILE_MATRIX_SET: &str = "WebMercatorQuad";
/// Scale denominator of zoom 0 (OGC's 0.28 mm pixel), halved at each zoom.
const ZOOM0_SCALE_DENOMINATOR: f64 = 559_082_264.028_717_8;

/// What the capabilities need to know of a layer.
#[derive(Debug, Clone)]
pub struct WmtsLayer<'a> {
    pub name: &'a str,
    pub description: &'a str,
    pub bounds: &'a LonLatBounds,
    pub min_zoom: u8,
    pub max_zoom: u8,
    /// Whether the layer has orthophoto tiles (style `ortho`): layers computed from images.
    pub ortho: bool,
}

fn tile_matrix(z: u8) -> String {
    let n = 1u64 << z;
    format!(
        "<TileMatrix><ows:Identifier>{z}</ows:Identifier>\
         <ScaleDenominator>{}</ScaleDenominator>\
         <TopLeftCorner>{} {}</TopLeftCorner>\
         <TileWidth>256</TileWidth><TileHeight>256</TileHeight>\
         <MatrixWidth>{n}</MatrixWidth><MatrixHeight>{n}</MatrixHeight></TileMatrix>",
        ZOOM0_SCALE_DENOMINATOR / n as f64,
        -ORIGIN_SHIFT_M,
        ORIGIN_SHIFT_M,
    )
}

fn layer_contents(service_url: &str, layer: &WmtsLayer) -> Result<String, TileError> {
    let mut limits = String::new();
    for z in layer.min_zoom..=layer.max_zoom {
        let (cols, rows) = tile_range(layer.bounds, z)?;
        limits.push_str(&format!(
            "<TileMatrixLimits><TileMatrix>{z}</TileMatrix>\
             <MinTileRow>{}</MinTileRow><MaxTileRow>{}</MaxTileRow>\
             <MinTileCol>{}</MinTileCol><MaxTileCol>{}</MaxTileCol></TileMatrixLimits>",
            rows.start(),
            rows.end(),
            cols.start(),
            cols.end()
        ));
    }
    let b = layer.bounds;
    let name = xml_escape(layer.name);
    let (title, ortho_style) = if layer.ortho {
        (
            "hillshade, slope, orthophoto",
            "<Style><ows:Identifier>ortho</ows:Identifier></Style>",
        )
    } else {
        ("hillshade, slope", "")
    };
    Ok(format!(
        "<Layer><ows:Title>{name} ({title})</ows:Title>\
         <ows:Abstract>{}</ows:Abstract>\
         <ows:WGS84BoundingBox><ows:LowerCorner>{} {}</ows:LowerCorner>\
         <ows:UpperCorner>{} {}</ows:UpperCorner></ows:WGS84BoundingBox>\
         <ows:Identifier>{name}</ows:Identifier>\
         <Style isDefault=\"true\"><ows:Identifier>hillshade</ows:Identifier></Style>\
         <Style><ows:Identifier>slope</ows:Identifier></Style>{ortho_style}\
         <Format>image/png</Format>\
         <TileMatrixSetLink><TileMatrixSet>{TILE_MATRIX_SET}</TileMatrixSet>\
         <TileMatrixSetLimits>{limits}</TileMatrixSetLimits></TileMatrixSetLink>\
         <ResourceURL format=\"image/png\" resourceType=\"tile\" \
         template=\"{}/layers/{name}/tiles/{{TileMatrix}}/{{TileCol}}/{{TileRow}}.{{Style}}.png\"/>\
         </Layer>",
        xml_escape(layer.description),
        b.west_deg,
        b.south_deg,
        b.east_deg,
        b.north_deg,
        xml_escape(service_url),
    ))
}

/// The capabilities document of `layers`, served from `service_url` (no trailing slash).
pub fn capabilities(service_url: &str, layers: &[WmtsLayer]) -> Result<String, TileError> {
    let contents = layers
        .iter()
        .map(|l| layer_contents(service_url, l))
        .collect::<Result<String, _>>()?;
    let max_zoom = layers.iter().map(|l| l.max_zoom).max().unwrap_or(0);
    let matrices: String = (0..=max_zoom).map(tile_matrix).collect();
    Ok(format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
         <Capabilities xmlns=\"http://www.opengis.net/wmts/1.0\" \
         xmlns:ows=\"http://www.opengis.net/ows/1.1\" \
         xmlns:xlink=\"http://www.w3.org/1999/xlink\" version=\"1.0.0\">\
         <ows:ServiceIdentification><ows:Title>dsmtiles</ows:Title>\
         <ows:Abstract>Hillshades and slopes of Digital Surface Models from satellite stereo \
         (styles hillshade and slope; ortho, the true orthophoto, for layers computed from \
         images); the heights \
         themselves are Float32 GeoTIFF tiles of the same grid (see /openapi.json).</ows:Abstract>\
         <ows:ServiceType>OGC WMTS</ows:ServiceType>\
         <ows:ServiceTypeVersion>1.0.0</ows:ServiceTypeVersion></ows:ServiceIdentification>\
         <Contents>{contents}<TileMatrixSet><ows:Identifier>{TILE_MATRIX_SET}</ows:Identifier>\
         <ows:SupportedCRS>urn:ogc:def:crs:EPSG::3857</ows:SupportedCRS>\
         <WellKnownScaleSet>urn:ogc:def:wkss:OGC:1.0:GoogleMapsCompatible</WellKnownScaleSet>\
         {matrices}</TileMatrixSet></Contents>\
         <ServiceMetadataURL xlink:href=\"{}/wmts/1.0.0/WMTSCapabilities.xml\"/></Capabilities>\n",
        xml_escape(service_url),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capabilities_parse_and_name_each_layer_with_its_zooms_and_tile_url() {
        let bounds = LonLatBounds::new(55.44, -20.91, 55.46, -20.89).unwrap();
        let layers = [WmtsLayer {
            name: "demo",
            description: "a <test> & more",
            bounds: &bounds,
            min_zoom: 13,
            max_zoom: 19,
            ortho: false,
        }];
        let xml = capabilities("http://h:1", &layers).unwrap();
        let doc = roxmltree::Document::parse(&xml).unwrap();
        let limits: Vec<_> = doc
            .descendants()
            .filter(|n| n.has_tag_name("TileMatrixLimits"))
            .collect();
        assert_eq!(limits.len(), 7);
        let matrices = doc
            .descendants()
            .filter(|n| n.has_tag_name("TileMatrix") && n.children().any(|c| c.is_element()))
            .count();
        assert_eq!(matrices, 20, "zooms 0 to 19");
        let url = doc
            .descendants()
            .find(|n| n.has_tag_name("ResourceURL"))
            .and_then(|n| n.attribute("template"))
            .unwrap();
        assert_eq!(
            url,
            "http://h:1/layers/demo/tiles/{TileMatrix}/{TileCol}/{TileRow}.{Style}.png"
        );
        assert!(xml.contains("a &lt;test&gt; &amp; more"));
        let styles = |xml: &str| -> Vec<String> {
            let doc = roxmltree::Document::parse(xml).unwrap();
            doc.descendants()
                .filter(|n| n.has_tag_name("Style"))
                .filter_map(|n| n.children().find(|c| c.has_tag_name("Identifier")))
                .filter_map(|n| n.text().map(str::to_string))
                .collect()
        };
        assert_eq!(styles(&xml), ["hillshade", "slope"]);
        let images = [WmtsLayer {
            ortho: true,
            ..layers[0].clone()
        }];
        let xml = capabilities("http://h:1", &images).unwrap();
        assert_eq!(styles(&xml), ["hillshade", "slope", "ortho"]);
    }
}
