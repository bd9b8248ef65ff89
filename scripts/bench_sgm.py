"""Side-by-side throughput of dsmtiles' SGM matcher and OpenCV's StereoSGBM (SGBM_3WAY).

Writes a rectified test pair, then alternates timed runs of both matchers on it and prints
pixel-disparities per second (width · height · levels / time) for each and their ratio,
plus each one's accuracy against the known disparity. Run through scripts/bench-sgm.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np



def to_u8(image):
    low, high = np.percentile(image, [1, 99])
    return np.clip((image.astype(np.float64) - low) * 255.0 / max(high - low, 1e-9), 0, 255).astype(np.uint8)


def source_image(data, size):
    """A real Pléiades crop when the data is there, else a synthetic texture."""
    path = os.path.join(data, "pair", "img_01.tif")
    try:
        import tifffile

        full = tifffile.imread(path)
        # ROI of config.json (x=150, y=150, 700×700) plus room for the shifts.
        crop = full[150:150 + size, 150:150 + size + 160]
        return to_u8(crop), f"Pléiades img_01.tif crop at (150, 150), {size}×{size}"
    except (ImportError, OSError, FileNotFoundError):
        print(f"SKIP real data: {path} not readable; using a synthetic texture", file=sys.stderr)
        rng = np.random.default_rng(1)
        noise = rng.normal(size=(size, size + 160)).astype(np.float32)
        return to_u8(cv2.GaussianBlur(noise, (0, 0), 1.2)), f"synthetic blurred noise {size}×{size}"


def make_pair(source, size, levels):
    """Reference = source crop; target(u, y) = source(u + d_t(u, y), y) with a smooth disparity
    field plus a raised block (a building), all inside [8, levels − 8]. Returns the pair and
    the true disparity on the reference grid (NaN where occluded or unknown)."""
    h, w = size, size
    y, u = np.mgrid[0:h, 0:w].astype(np.float64)
    lo, hi = 8.0, levels - 8.0
    d_t = lo + (hi - lo) * (0.25 + 0.25 * u / w + 0.15 * np.sin(2 * np.pi * y / h))
    block = (u > 0.45 * w) & (u < 0.65 * w) & (y > 0.3 * h) & (y < 0.6 * h)
    d_t = np.where(block, np.minimum(d_t + 0.3 * (hi - lo), hi), d_t)
    map_x = (u + d_t).astype(np.float32)
    map_y = y.astype(np.float32)
    target = cv2.remap(source, map_x, map_y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    reference = source[:h, :w].copy()
    # Truth on the reference grid: x = u + d_t(u) where the mapping is unique and visible.
    truth = np.full((h, w), np.nan)
    for row in range(h):
        xs = u[row] + d_t[row]
        order = np.argsort(xs, kind="stable")
        # pixels seen by the target are those x hit by some u; interpolate d there
        visible_x = np.arange(w)
        monotone = np.all(np.diff(xs) > 0)
        if monotone:
            truth[row] = np.interp(visible_x, xs, d_t[row], left=np.nan, right=np.nan)
        else:
            truth[row] = np.interp(visible_x, xs[order], d_t[row][order], left=np.nan, right=np.nan)
    # Unsmooth jumps (block edges): leave 3 px around them out of the evaluation.
    jumps = np.zeros_like(block)
    jumps[:, 1:] |= np.abs(np.diff(truth, axis=1)) > 1.5
    jumps = cv2.dilate(jumps.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    truth[jumps] = np.nan
    return reference, target, truth


def rectified_pair(info_path):
    """A pair that `dsmtiles dsm --keep-rectified DIR` wrote: both images scaled to 8 bits by
    the same linear map (the reference's 1st–99th percentiles; NaN, outside the source images,
    as 0) and the searched disparity range widened to a multiple of 16 levels for OpenCV.
    No known disparity: the matchers' accuracy is then their agreement with each other."""
    import json

    import tifffile

    folder = os.path.dirname(os.path.abspath(info_path))
    with open(info_path) as f:
        info = json.load(f)
    reference, target = (tifffile.imread(os.path.join(folder, info[k])).astype(np.float64)
                         for k in ("reference_image", "target_image"))
    low, high = np.nanpercentile(reference, [1, 99])
    scale = lambda image: np.nan_to_num(
        np.clip((image - low) * 255.0 / max(high - low, 1e-9), 0, 255), nan=0.0).astype(np.uint8)
    searched = info["disparity_max_px"] - info["disparity_min_px"] + 1
    levels = -(-searched // 16) * 16
    min_px = info["disparity_min_px"] - (levels - searched) // 2
    description = (f"{info['reference']} / {info['target']} rectified by dsmtiles (tile {info['tile']}), "
                   f"searched {info['disparity_min_px']}…{info['disparity_max_px']} px, "
                   f"benchmarked {min_px}…{min_px + levels - 1} px")
    return scale(reference), scale(target), min_px, levels, description


def write_pgm(path, image):
    with open(path, "wb") as f:
        f.write(f"P5\n{image.shape[1]} {image.shape[0]}\n255\n".encode())
        f.write(np.ascontiguousarray(image, dtype=np.uint8).tobytes())


def accuracy(disparity, truth):
    known = np.isfinite(truth)
    found = known & np.isfinite(disparity)
    error = np.abs(disparity[found] - truth[found])
    return found.sum() / known.sum(), float(np.median(error)), float(np.mean(error < 1.0))


def opencv_sgbm(min_px, levels, threads, mode):
    cv2.setNumThreads(threads)
    block = 5
    sgbm = cv2.StereoSGBM_create(
        minDisparity=min_px,
        numDisparities=levels,
        blockSize=block,
        P1=8 * block * block,
        P2=32 * block * block,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=mode,
    )
    return sgbm


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runner", required=True, help="path of the sgm_bench example binary")
    parser.add_argument("--data", default=os.environ.get("DSMTILES_SHARED_DATA", "../shared/data/pleiades-s2p"),
                        help="pleiades-s2p data directory (default: $DSMTILES_SHARED_DATA or ../shared/data/pleiades-s2p)")
    parser.add_argument("--size", type=int, default=700)
    parser.add_argument("--levels", type=int, default=128, help="disparity levels (multiple of 16)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per matcher per round")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--with-hh", action="store_true", help="also time OpenCV's 8-path MODE_HH")
    parser.add_argument("--rectified", metavar="PAIR_JSON",
                        help="benchmark on a pair written by `dsmtiles dsm --keep-rectified DIR` "
                             "(its *_pair.json) instead of the warped crop; --size/--levels ignored")
    args = parser.parse_args()
    if args.levels % 16:
        sys.exit("--levels must be a multiple of 16 (OpenCV's numDisparities)")

    if args.rectified:
        reference, target, min_px, levels, description = rectified_pair(args.rectified)
        truth = None
    else:
        source, description = source_image(args.data, args.size)
        min_px, levels = 0, args.levels
        reference, target, truth = make_pair(source, args.size, levels)
    h, w = reference.shape
    work = tempfile.mkdtemp(prefix="bench-sgm-")
    ref_path, tgt_path = os.path.join(work, "reference.pgm"), os.path.join(work, "target.pgm")
    out_path = os.path.join(work, "dsmtiles.f32")
    write_pgm(ref_path, reference)
    write_pgm(tgt_path, target)

    opencv = [("OpenCV SGBM_3WAY (5 paths, bs 5)", cv2.STEREO_SGBM_MODE_SGBM_3WAY)]
    if args.with_hh:
        opencv.append(("OpenCV MODE_HH (8 paths, bs 5)", cv2.STEREO_SGBM_MODE_HH))
    matchers = [(name, opencv_sgbm(min_px, levels, args.threads, mode)) for name, mode in opencv]
    cv_ms = {name: [] for name, _ in matchers}
    # Process CPU time per run (all threads): on a VM whose host is busy, time stolen from
    # the guest shows in the wall time, not in the CPU time.
    cv_cpu_ms = {name: [] for name, _ in matchers}
    ours_cpu_ms = []
    cv_out = {}
    for name, sgbm in matchers:
        cv_out[name] = sgbm.compute(reference, target)  # warm-up
    ours_ms = []
    # Per round, the median of each matcher's runs: the paired ratios cancel the host's
    # slow drifts (a shared machine's speed changes by tens of percent within minutes).
    round_ms = {name: [] for name, _ in matchers}
    round_ms["ours"] = []
    for _ in range(args.rounds):
        for name, sgbm in matchers:
            for _ in range(args.repeats):
                start, start_cpu = time.perf_counter(), time.process_time()
                cv_out[name] = sgbm.compute(reference, target)
                cv_ms[name].append((time.perf_counter() - start) * 1e3)
                cv_cpu_ms[name].append((time.process_time() - start_cpu) * 1e3)
            round_ms[name].append(statistics.median(cv_ms[name][-args.repeats:]))
        result = subprocess.run(
            [args.runner, ref_path, tgt_path, str(min_px), str(min_px + levels - 1), str(args.repeats),
             str(args.threads), out_path],
            check=True, capture_output=True, text=True,
        )
        runs = [float(line.split()[1]) for line in result.stdout.splitlines() if line.startswith("run_ms")]
        ours_ms += runs
        ours_cpu_ms += [float(line.split()[1]) for line in result.stdout.splitlines() if line.startswith("cpu_ms")]
        round_ms["ours"].append(statistics.median(runs))

    ours = np.fromfile(out_path, dtype="<f4").reshape(h, w)
    work_pd = w * h * levels
    print(f"pair: {description}; {w}×{h}, {levels} levels ({work_pd / 1e6:.1f} M pixel-disparities), "
          f"{args.threads} threads, {len(ours_ms)} runs each, alternating")
    label = "dsmtiles sgm (8 paths, census 5×5)"
    if os.environ.get("SGM_CONFIG"):
        label = f"dsmtiles sgm {os.environ['SGM_CONFIG']}"
    rows = [(label, ours_ms, ours)]
    for name, _ in matchers:
        raw = cv_out[name]
        disparity = raw.astype(np.float64) / 16.0
        disparity[raw < (min_px - 0.5) * 16] = np.nan  # invalid: (minDisparity − 1)·16
        rows.append((name, cv_ms[name], disparity))
    for name, times, disp in rows:
        med = statistics.median(times)
        speed = f"{name:36s} median {med:7.1f} ms (min {min(times):6.1f}) {work_pd / (med / 1e3) / 1e9:6.3f} G pd/s"
        if truth is None:
            # Against the other matcher: no truth on a real pair.
            other = rows[1][2] if disp is ours else ours
            both = np.isfinite(disp) & np.isfinite(other)
            agree = np.mean(np.abs(disp[both] - other[both]) < 1.0)
            print(f"{speed} | valid {np.isfinite(disp).mean():.3f}, within 1 px of the other {agree:.3f}")
        else:
            valid, med_err, within1 = accuracy(disp, truth)
            print(f"{speed} | valid {valid:.3f}, median |err| {med_err:.3f} px, |err| < 1 px {within1:.3f}")
    ours_med = statistics.median(ours_ms)
    for name, _ in matchers:
        paired = sorted(c / o for c, o in zip(round_ms[name], round_ms["ours"]))
        low, high = np.percentile(paired, [25, 75])
        print(f"ratio dsmtiles / {name} throughput: {statistics.median(cv_ms[name]) / ours_med:.2f} "
              f"(medians of all runs); per round {statistics.median(paired):.2f} "
              f"(quartiles {low:.2f}–{high:.2f}, {len(paired)} rounds); "
              f"of the fastest runs {min(cv_ms[name]) / min(ours_ms):.2f}")
        print(f"CPU time per run (all threads), median: dsmtiles {statistics.median(ours_cpu_ms):.1f} ms, "
              f"{name} {statistics.median(cv_cpu_ms[name]):.1f} ms; throughput ratio per CPU second "
              f"{statistics.median(cv_cpu_ms[name]) / statistics.median(ours_cpu_ms):.2f}")
    print(f"opencv {cv2.__version__}")


if __name__ == "__main__":
    main()
