"""Open a vector source in real QGIS (headless) as a user's "Add Vector Layer" does: the
"ogr" provider, here with a URL.

Usage: python3 open_vector.py SOURCE
Prints one JSON object: {"valid", "error", "features", "fields", "crs", "extent",
"geometry_type", "values"} where "values" are the first field's values, in order.
Needs QT_QPA_PLATFORM=offscreen.
"""
import json
import sys

from qgis.core import QgsApplication, QgsVectorLayer, QgsWkbTypes


def main():
    app = QgsApplication([], False)
    app.initQgis()
    layer = QgsVectorLayer(sys.argv[1], "vector", "ogr")
    result = {"valid": layer.isValid()}
    if layer.isValid():
        fields = layer.fields()
        extent = layer.extent()
        result.update(
            features=layer.featureCount(),
            fields={f.name(): f.typeName() for f in fields},
            crs=layer.crs().authid(),
            extent=[extent.xMinimum(), extent.yMinimum(), extent.xMaximum(), extent.yMaximum()],
            geometry_type=QgsWkbTypes.displayString(layer.wkbType()),
            values=[f.attributes()[0] for f in layer.getFeatures()],
        )
    else:
        result["error"] = layer.dataProvider().error().summary() if layer.dataProvider() else ""
    print(json.dumps(result))
    app.exitQgis()


main()
