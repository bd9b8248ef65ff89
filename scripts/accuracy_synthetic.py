#!/usr/bin/env python3
"""Per-class error of a DSM against a `dsmtiles sim` scene truth.
Usage: accuracy_synthetic.py DSM.tif SCENE_DIR [--footprint X,Y,W,H]   (needs numpy, rasterio)

Scored cells: the truth cells inside DSM.tif's extent, or with --footprint the truth cells
inside that pixel rectangle of view_00 projected to the ground through its RPC at the scene's
median height (so that DSMs of different extents, e.g. another pipeline's, are scored on the
same cells)."""
import argparse
import numpy as np, rasterio
from numpy.lib.stride_tricks import sliding_window_view
from rasterio.features import rasterize
from rasterio.transform import RPCTransformer
from rasterio.warp import reproject, transform as warp_points, Resampling

args = argparse.ArgumentParser()
args.add_argument('dsm')
args.add_argument('scene')
args.add_argument('--footprint', help='X,Y,W,H in view_00 pixels')
args = args.parse_args()

t = rasterio.open(f'{args.scene}/truth_dsm.tif'); truth = t.read(1)
cls = rasterio.open(f'{args.scene}/truth_class.tif').read(1)
o = rasterio.open(args.dsm)
ours = np.full(truth.shape, np.nan, np.float32)
reproject(o.read(1), ours, src_transform=o.transform, src_crs=o.crs, dst_transform=t.transform, dst_crs=t.crs,
          resampling=Resampling.nearest, src_nodata=np.nan, dst_nodata=np.nan)


def footprint(x, y, w, h):
    view = rasterio.open(f'{args.scene}/view_00.tif')
    height_m = float(np.nanmedian(truth))
    cols, rows = [x, x + w, x + w, x], [y, y, y + h, y + h]
    with RPCTransformer(view.rpcs) as to_ground:
        lon, lat = to_ground.xy(rows, cols, zs=[height_m] * 4, offset='ul')
    east, north = warp_points('EPSG:4326', t.crs, lon, lat)
    ring = list(zip(east, north))
    polygon = {'type': 'Polygon', 'coordinates': [ring + ring[:1]]}
    return rasterize([(polygon, 1)], out_shape=truth.shape, transform=t.transform) > 0


if args.footprint:
    cover = footprint(*map(float, args.footprint.split(',')))
else:
    # The part of the truth the DSM covers: cells inside its extent.
    inside = np.zeros(truth.shape, np.float32)
    reproject(np.ones(o.shape, np.float32), inside, src_transform=o.transform, src_crs=o.crs,
              dst_transform=t.transform, dst_crs=t.crs, resampling=Resampling.nearest, dst_nodata=0)
    cover = inside > 0
# Facade edges: building cells within 1 m of a non-building cell.
b = cls == 6
edge = b & ~sliding_window_view(np.pad(b, 2, constant_values=False), (5, 5)).all(axis=(2, 3))
classes = {'all': np.ones_like(b), 'ground': cls == 2, 'roof': b & ~edge, 'facade edges': edge, 'trees': cls == 5}
err = np.abs(ours - truth)
for name, m in classes.items():
    m = m & cover & np.isfinite(truth)
    n = m.sum()
    if n == 0: continue
    e = err[m]
    valid = np.isfinite(e)
    print(f'{name:13s} cells {n:7d}  median|err| {np.nanmedian(e):.3f} m  completeness(<1 m) {100*np.mean(valid & (np.nan_to_num(e, nan=9e9) < 1)):.1f}%  valid {100*valid.mean():.1f}%')
