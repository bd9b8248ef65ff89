#!/usr/bin/env python3
"""Error of a `dsmtiles dtm` terrain and nDSM against a `dsmtiles sim` scene's truth DTM.
Usage: accuracy_dtm.py DTM.tif NDSM.tif SCENE_DIR LABEL   (needs numpy, rasterio)
Prints one Markdown table row: the DTM's median |error| and share within 1 m on the cells
the DTM covers, per class, and the nDSM's on building cells (truth: DSM − DTM)."""
import sys, numpy as np, rasterio
from rasterio.warp import reproject, Resampling

dtm_path, ndsm_path, scene, label = sys.argv[1:5]
ref = rasterio.open(f'{scene}/truth_dtm.tif')
truth_dtm = ref.read(1)
truth_dsm = rasterio.open(f'{scene}/truth_dsm.tif').read(1)
cls = rasterio.open(f'{scene}/truth_class.tif').read(1)


def on_truth_grid(path):
    src = rasterio.open(path)
    out = np.full(truth_dtm.shape, np.nan, np.float32)
    reproject(src.read(1), out, src_transform=src.transform, src_crs=src.crs,
              dst_transform=ref.transform, dst_crs=ref.crs, resampling=Resampling.nearest,
              src_nodata=np.nan, dst_nodata=np.nan)
    return out


dtm, ndsm = on_truth_grid(dtm_path), on_truth_grid(ndsm_path)
err = np.abs(dtm - truth_dtm)
cells = []
for name, mask in [('all', np.ones_like(cls, bool)), ('ground', cls == 2),
                   ('building', cls == 6), ('tree', cls == 5)]:
    m = mask & np.isfinite(err)
    cells.append(f'{np.median(err[m]):.2f} m / {100 * (err[m] < 1).mean():.1f} %')
b = (cls == 6) & np.isfinite(ndsm)
height_err = np.abs(ndsm[b] - (truth_dsm - truth_dtm)[b])
cells.append(f'{np.median(height_err):.2f} m / {100 * (height_err < 1).mean():.1f} %')
print(f'| {label} | ' + ' | '.join(cells) + ' |')
