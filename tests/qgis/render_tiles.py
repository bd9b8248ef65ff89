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
    QgsMapRendererParallelJob,
    QgsMapSettings,
    QgsProject,
    QgsRasterLayer,
    QgsRectangle,
    QgsVectorTileLayer,
)
from qgis.PyQt.QtCore import QSize
from qgis.PyQt.QtGui import QColor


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
        settings = QgsMapSettings()
        settings.setLayers([layer])
        settings.setDestinationCrs(mercator)
        settings.setExtent(extent)
        settings.setOutputSize(QSize(512, 512))
        settings.setBackgroundColor(QColor(255, 255, 255, 0))
        job = QgsMapRendererParallelJob(settings)
        job.start()
        job.waitForFinished()
        image = job.renderedImage()
        image.save(out_png, "PNG")
        opaque, sampled, greys = 0, 0, set()
        for y in range(0, image.height(), 4):
            for x in range(0, image.width(), 4):
                sampled += 1
                # QColor(QRgb) would drop the alpha.
                colour = QColor.fromRgba(image.pixel(x, y))
                if colour.alpha() > 0:
                    opaque += 1
                    greys.add(colour.red())
        result.update(opaque_pixels=opaque, grey_levels=len(greys), sampled=sampled)
    print(json.dumps(result))
    app.exitQgis()


if __name__ == "__main__":
    main()
