"""Render an XYZ tile layer in real QGIS (headless) over an area, as a user's XYZ connection.

Usage: python3 render_xyz.py URL_TEMPLATE ZMIN ZMAX WEST SOUTH EAST NORTH OUT_PNG
Prints one JSON object: {"valid", "error", "opaque_pixels", "grey_levels", "sampled"}.
Needs QT_QPA_PLATFORM=offscreen.
"""
import json
import sys
from urllib.parse import quote

from qgis.core import (
    QgsApplication,
    QgsCoordinateReferenceSystem,
    QgsCoordinateTransform,
    QgsMapRendererParallelJob,
    QgsMapSettings,
    QgsProject,
    QgsRasterLayer,
    QgsRectangle,
)
from qgis.PyQt.QtCore import QSize
from qgis.PyQt.QtGui import QColor


def main():
    url, zmin, zmax = sys.argv[1], sys.argv[2], sys.argv[3]
    west, south, east, north = (float(v) for v in sys.argv[4:8])
    out_png = sys.argv[8]
    app = QgsApplication([], False)
    app.initQgis()
    source = f"type=xyz&url={quote(url, safe=':/{}')}&zmin={zmin}&zmax={zmax}"
    layer = QgsRasterLayer(source, "hillshade", "wms")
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
                colour = QColor(image.pixel(x, y))
                if colour.alpha() > 0:
                    opaque += 1
                    greys.add(colour.red())
        result.update(opaque_pixels=opaque, grey_levels=len(greys), sampled=sampled)
    print(json.dumps(result))
    app.exitQgis()


if __name__ == "__main__":
    main()
