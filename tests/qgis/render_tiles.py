"""Render a tiled web layer in real QGIS (headless) over an area, as a user's XYZ or WMTS
connection makes it: a source URI of QGIS's "wms" provider.

Usage: python3 render_tiles.py SOURCE_URI WEST SOUTH EAST NORTH OUT_PNG [vectortile]
  XYZ:  type=xyz&url=http://HOST/layers/L/tiles/{z}/{x}/{y}.hillshade.png&zmin=13&zmax=19
  WMTS: crs=EPSG:3857&format=image/png&layers=L&styles=hillshade&tileMatrixSet=WebMercatorQuad&url=http://HOST/wmts/1.0.0/WMTSCapabilities.xml
  with "vectortile": an XYZ source of Mapbox Vector Tiles (QGIS's vector tile layer, its
  default style)
Prints one JSON object: {"valid", "error", "opaque_pixels", "grey_levels", "sampled"}.
Needs QT_QPA_PLATFORM=offscreen.
"""
import json
import sys

from qgis.core import (
    QgsApplication,
    QgsCoordinateReferenceSystem,
    QgsCoordinateTransform,
    QgsProject,
    QgsRasterLayer,
    QgsRectangle,
    QgsVectorTileLayer,
)

from rendering import render, sampled_colours


def main():
    source = sys.argv[1]
    west, south, east, north = (float(v) for v in sys.argv[2:6])
    out_png = sys.argv[6]
    app = QgsApplication([], False)
    app.initQgis()
    if sys.argv[7:8] == ["vectortile"]:
        layer = QgsVectorTileLayer(source, "tiles")
    else:
        layer = QgsRasterLayer(source, "tiles", "wms")
    result = {"valid": layer.isValid(), "error": "" if layer.isValid() else layer.error().summary()}
    if layer.isValid():
        mercator = QgsCoordinateReferenceSystem("EPSG:3857")
        to_mercator = QgsCoordinateTransform(
            QgsCoordinateReferenceSystem("EPSG:4326"), mercator, QgsProject.instance()
        )
        extent = to_mercator.transformBoundingBox(QgsRectangle(west, south, east, north))
        image = render(layer, mercator, extent, out_png)
        opaque, sampled, greys = 0, 0, set()
        for colour in sampled_colours(image):
            sampled += 1
            if colour.alpha() > 0:
                opaque += 1
                greys.add(colour.red())
        result.update(opaque_pixels=opaque, grey_levels=len(greys), sampled=sampled)
    print(json.dumps(result))
    app.exitQgis()


if __name__ == "__main__":
    main()
