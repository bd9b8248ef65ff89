"""What the QGIS test scripts share: render layers to a PNG and count the drawn pixels."""
from qgis.core import QgsMapRendererParallelJob, QgsMapSettings
from qgis.PyQt.QtCore import QSize
from qgis.PyQt.QtGui import QColor


def render(layer, crs, extent, out_png, size_px=512):
    """Renders `layer` over `extent` (in `crs`) on a transparent background; the image."""
    settings = QgsMapSettings()
    settings.setLayers([layer])
    settings.setDestinationCrs(crs)
    settings.setExtent(extent)
    settings.setOutputSize(QSize(size_px, size_px))
    settings.setBackgroundColor(QColor(255, 255, 255, 0))
    job = QgsMapRendererParallelJob(settings)
    job.start()
    job.waitForFinished()
    image = job.renderedImage()
    image.save(out_png, "PNG")
    return image


def sampled_colours(image, step_px=4):
    """The colours of every `step_px`-th pixel in both directions, alpha included."""
    for y in range(0, image.height(), step_px):
        for x in range(0, image.width(), step_px):
            # QColor(QRgb) would drop the alpha.
            yield QColor.fromRgba(image.pixel(x, y))
