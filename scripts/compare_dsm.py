#!/usr/bin/env python3
"""Differences of a DSM against a reference DSM (another pipeline's, not truth), on the
reference's grid. Usage: compare_dsm.py DSM.tif REFERENCE.tif NAME   (needs numpy, rasterio)"""
import sys
import numpy as np
import rasterio
from rasterio.warp import reproject, Resampling

dsm, reference, name = sys.argv[1:4]
r = rasterio.open(reference)
ref = r.read(1).astype(np.float32)
if r.nodata is not None and np.isfinite(r.nodata):
    ref[ref == r.nodata] = np.nan
o = rasterio.open(dsm)
ours = np.full(ref.shape, np.nan, np.float32)
reproject(o.read(1), ours, src_transform=o.transform, src_crs=o.crs, dst_transform=r.transform,
          dst_crs=r.crs, resampling=Resampling.nearest, src_nodata=np.nan, dst_nodata=np.nan)
vo, vr = np.isfinite(ours), np.isfinite(ref)
both = vo & vr
d = ours[both] - ref[both]
ad = np.abs(d)
print(f"{name}: valid ours {vo.sum()}, valid reference {vr.sum()}, ratio {vo.sum() / max(vr.sum(), 1):.3f}; "
      f"on {both.sum()} common cells median |diff| {np.median(ad):.3f} m, p90 {np.percentile(ad, 90):.3f} m, "
      f"|diff| < 1 m {100 * (ad < 1).mean():.1f} %")
