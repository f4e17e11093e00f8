"""Generator speed, and statistics of synthetic masks against the labelled dev sets.

    python bench/generate.py [--count 500] [--workers 2]

Prints masks per second (800x800, all workers; mixed also with one worker) and a table: waypoints
per image, row-pixel fraction, row spacing (spectral estimate, px) and row width (px), median
[10th - 90th percentile]; and "deep ends", the share of all lane ends that lie more than two row
spacings inside the outline (convex hull) of the rows: staggered and notched headlands.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from headland.edge.labelled import iter_folder
from headland.edge.spacing import row_spacing_px, row_width_px
from headland.models.generate import generate_folder

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def depth_in_spacings(mask: np.ndarray, waypoints: np.ndarray, spacing: float) -> np.ndarray:
    """How far each waypoint lies inside the convex hull of the row pixels, in row spacings."""
    ys, xs = np.nonzero(mask)
    hull = cv2.convexHull(np.stack([xs, ys], 1).astype(np.float32))
    return np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), True) for x, y in waypoints]) / spacing


def folder_stats(folder: Path) -> dict[str, np.ndarray]:
    stats = {"waypoints": [], "row fraction": [], "spacing px": [], "width px": [], "depth": []}
    for item in iter_folder(folder):
        spacing = row_spacing_px(item.mask)
        stats["waypoints"].append(len(item.waypoints))
        stats["row fraction"].append(item.mask.mean())
        stats["spacing px"].append(spacing)
        stats["width px"].append(row_width_px(item.mask))
        stats["depth"].extend(depth_in_spacings(item.mask, item.waypoints, spacing))
    return {k: np.array(v, float) for k, v in stats.items()}


def cell(values: np.ndarray, digits: int) -> str:
    lo, mid, hi = np.nanpercentile(values, [10, 50, 90])
    return f"{mid:.{digits}f} [{lo:.{digits}f}-{hi:.{digits}f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=500)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    sets: dict[str, Path] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("straight", "curved", "mixed"):
            out = Path(tmp) / kind
            start = time.perf_counter()
            generate_folder(out, kind, args.count, seed=1000, workers=args.workers)
            rate = args.count / (time.perf_counter() - start)
            print(f"{kind:8s}: {rate:6.1f} masks/s (800x800, {args.workers} workers, PNG + CSV written)")
            sets[f"ours-{kind}"] = out
        # The same mixed set in one process: how much the second core adds on this machine.
        start = time.perf_counter()
        generate_folder(Path(tmp) / "mixed-1", "mixed", args.count, seed=1000, workers=1)
        single = args.count / (time.perf_counter() - start)
        print(f"mixed   : {single:6.1f} masks/s with 1 worker ({args.workers} workers: {rate / single:.2f}x)")
        for name in ("synth-straight-dev", "synth-curved-dev", "real-straight-dev", "real-curved-dev"):
            if (SHARED / name).is_dir():
                sets[name] = SHARED / name

        header = (
            f"| {'set':20s} | {'masks':>5s} | {'waypoints':>15s} | {'row fraction':>19s} | "
            f"{'spacing px':>18s} | {'width px':>15s} | {'deep ends':>9s} |"
        )
        print()
        print(header)
        print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
        for name, folder in sets.items():
            s = folder_stats(folder)
            print(
                f"| {name:20s} | {len(s['waypoints']):5d} | {cell(s['waypoints'], 0):>15s} | "
                f"{cell(s['row fraction'], 3):>19s} | {cell(s['spacing px'], 1):>18s} | "
                f"{cell(s['width px'], 2):>15s} | {np.mean(s['depth'] > 2):9.3f} |"
            )


if __name__ == "__main__":
    main()
