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
    QgsPointXY,
    QgsProject,
    QgsRasterLayer,
)

from rendering import render, sampled_colours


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

        image = render(layer, layer.crs(), layer.extent(), out_png)
        result["nonempty_pixels"] = sum(1 for c in sampled_colours(image) if c.alpha() > 0)
    print(json.dumps(result))
    app.exitQgis()


if __name__ == "__main__":
    main()
