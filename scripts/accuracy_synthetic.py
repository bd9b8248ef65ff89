#!/usr/bin/env python3
"""Per-class error of a dsmtiles DSM against a `dsmtiles sim` scene truth.
Usage: accuracy_synthetic.py DSM.tif SCENE_DIR   (needs numpy, rasterio)"""
import sys, json, subprocess, numpy as np, rasterio
from rasterio.warp import reproject, Resampling
dsm, scene = sys.argv[1], sys.argv[2]
t = rasterio.open(f'{scene}/truth_dsm.tif'); truth = t.read(1)
cls = rasterio.open(f'{scene}/truth_class.tif').read(1)
o = rasterio.open(dsm)
ours = np.full(truth.shape, np.nan, np.float32)
reproject(o.read(1), ours, src_transform=o.transform, src_crs=o.crs, dst_transform=t.transform, dst_crs=t.crs,
          resampling=Resampling.nearest, src_nodata=np.nan, dst_nodata=np.nan)
# Only the part of the truth our area covers (the ROI's footprint): cells inside our DSM's extent.

reproject(np.ones(o.shape, np.float32), inside := np.zeros(truth.shape, np.float32), src_transform=o.transform, src_crs=o.crs,
          dst_transform=t.transform, dst_crs=t.crs, resampling=Resampling.nearest, dst_nodata=0)
cover = inside > 0
# Facade edges: building cells within 1 m of a non-building cell.
from numpy.lib.stride_tricks import sliding_window_view
b = cls == 6
pad = np.pad(b, 2, constant_values=False)
win = sliding_window_view(pad, (5, 5))
edge = b & ~win.all(axis=(2, 3))
classes = {'all': np.ones_like(b), 'ground': cls == 2, 'roof': b & ~edge, 'facade edges': edge, 'trees': cls == 5}
err = np.abs(ours - truth)
for name, m in classes.items():
    m = m & cover & np.isfinite(truth)
    n = m.sum()
    if n == 0: continue
    e = err[m]
    valid = np.isfinite(e)
    print(f'{name:13s} cells {n:7d}  median|err| {np.nanmedian(e):.3f} m  completeness(<1 m) {100*np.mean(valid & (np.nan_to_num(e, nan=9e9) < 1)):.1f}%  valid {100*valid.mean():.1f}%')
