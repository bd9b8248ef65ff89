"""Open a dsmtiles layer in real QGIS (headless), render it to a PNG, sample a point.

Usage: python3 render_layer.py SOURCE OUT_PNG LON LAT
SOURCE: a DSMTILES connection, or any GDAL source such as a layer's gdal_wms.xml URL.
Prints one JSON object: {"valid", "crs", "width", "height", "value", "png_bytes", "nonempty_pixels"}.
Needs QT_QPA_PLATFORM=offscreen, and for DSMTILES GDAL_DRIVER_PATH pointing at gdal_DSMTILES.so.
"""
import json
import sys

from qgis.core import (
    QgsApplication,
    QgsCoordinateReferenceSystem,
    QgsCoordinateTransform,
    QgsMapRendererParallelJob,
    QgsMapSettings,
    QgsPointXY,
    QgsProject,
    QgsRasterLayer,
)
from qgis.PyQt.QtCore import QSize
from qgis.PyQt.QtGui import QColor


def main():
    connection, out_png, lon, lat = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
    app = QgsApplication([], False)
    app.initQgis()
    layer = QgsRasterLayer(connection, "dsm", "gdal")
    result = {"valid": layer.isValid(), "error": layer.error().summary() if not layer.isValid() else ""}
    if layer.isValid():
        result["crs"] = layer.crs().authid()
        result["width"] = layer.width()
        result["height"] = layer.height()
        to_layer = QgsCoordinateTransform(
            QgsCoordinateReferenceSystem("EPSG:4326"), layer.crs(), QgsProject.instance()
        )
        point = to_layer.transform(QgsPointXY(lon, lat))
        value, ok = layer.dataProvider().sample(point, 1)
        result["value"] = value if ok else None

        settings = QgsMapSettings()
        settings.setLayers([layer])
        settings.setDestinationCrs(layer.crs())
        settings.setExtent(layer.extent())
        settings.setOutputSize(QSize(512, 512))
        settings.setBackgroundColor(QColor(255, 255, 255, 0))
        job = QgsMapRendererParallelJob(settings)
        job.start()
        job.waitForFinished()
        image = job.renderedImage()
        image.save(out_png, "PNG")
        nonempty = 0
        for y in range(0, image.height(), 4):
            for x in range(0, image.width(), 4):
                if QColor(image.pixel(x, y)).alpha() > 0:
                    nonempty += 1
        result["nonempty_pixels"] = nonempty
    print(json.dumps(result))
    app.exitQgis()


if __name__ == "__main__":
    main()
