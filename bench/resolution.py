"""The bundled example at other pixel sizes, each planned with `headland plan` (issue 18):

    python bench/resolution.py [--scales 0.6 1 2 5 8 20] [--keep DIR]

Coarser pixels by area averaging (a pixel is row when rows cover half of it), finer by repeating
pixels; the same georeference and field. Every variant is written as a tiled, DEFLATE-compressed
GeoTIFF (20x is 16,000 x 16,000 px, written strip by strip). Each is planned in its own process
(the CLI, shipped model, one thread) and compared with the original's plan: lanes matched on the
ground (a lane's middle within 1 m of the original lane at the same place in the route: lanes are
2.8 m apart), route length, the checks that differ from the original's, the stage times of
report.json, wall time and the process's peak memory (max RSS).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import Resampling

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the plan reader, shared with the tests

from gdal_masks import EXAMPLE, PlannedField, planned_field, write_scaled  # noqa: E402

STAGES = ("read_mask", "rows_and_waypoints", "lanes", "route", "write")


# `headland plan` that tells its peak memory as it exits: the high-water mark of its own address
# space (VmHWM). A child's ru_maxrss would count the pages of this process it was forked from.
_PLAN = """
import atexit, sys
from headland.edge.cli import main
def peak():
    status = open("/proc/self/status").read()
    print("peak_kb", status.split("VmHWM:")[1].split()[0], file=sys.stderr)
atexit.register(peak)
sys.argv = ["headland", *sys.argv[1:]]
sys.exit(main())
"""


def plan(mask: Path, out: Path, timeout_s: float = 600) -> tuple[int, float, float, str]:
    """`headland plan MASK --out OUT` in its own process: exit code, wall s, peak memory MB, output."""
    log = out.parent / f"{out.name}.log"
    start = time.perf_counter()
    with log.open("w") as f:
        try:
            code = subprocess.run(
                [sys.executable, "-c", _PLAN, "plan", str(mask), "--out", str(out)],
                stdout=f, stderr=subprocess.STDOUT, check=False, timeout=timeout_s,
            ).returncode  # fmt: skip
        except subprocess.TimeoutExpired:
            code = -9
            f.write(f"stopped after {timeout_s:g} s\n")
    wall = time.perf_counter() - start
    text = log.read_text()
    peak = [line.split()[1] for line in text.splitlines() if line.startswith("peak_kb")]
    return code, wall, int(peak[-1]) / 1024 if peak else float("nan"), text


def _distance_to_polyline(point: np.ndarray, line: np.ndarray) -> float:
    a, b = line[:-1], line[1:]
    t = np.clip(np.einsum("ij,ij->i", point - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
    return float(np.hypot(*(a + t[:, None] * (b - a) - point).T).min())


def same_lanes_in_order(original: PlannedField, variant: PlannedField) -> tuple[int, float]:
    """How many of the variant's lanes lie (middle within 1 m) on the original's lane of the same
    place in the route (all of them when the lanes and their order are the same), and the largest
    distance of a lane's middle from the original's lane, cm (how far positions moved)."""
    offsets = [
        _distance_to_polyline(lane[len(lane) // 2], reference)
        for lane, reference in zip(variant.lanes, original.lanes, strict=False)
    ]
    return sum(d < 1.0 for d in offsets), 100 * max(offsets, default=float("nan"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[0.6, 1, 2, 5, 8, 20])
    parser.add_argument(
        "--overview-scales", type=float, nargs="*", default=[20],
        help="these scales once more with internal overviews (2-32, nearest: gdaladdo's default)",
    )  # fmt: skip
    parser.add_argument("--timeout-s", type=float, default=600, help="stop a plan that runs longer")
    parser.add_argument("--keep", type=Path, help="write the masks and plans here (default: a temp dir)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        code, wall, rss, _ = plan(EXAMPLE, work / "original")
        original = planned_field(work / "original")
        checks0 = json.loads((work / "original" / "report.json").read_text())["checks"]
        print(f"original: {len(original.lanes)} lanes, route {original.length_m:.1f} m, exit {code}")
        head = f"{'scale':>5} {'pixel cm':>8} {'canvas':>13} {'work px':>9} {'lanes':>8} {'route m':>8}"
        head += f" {'ratio':>6}"
        cells = " ".join(f"{s[:6]:>6}" for s in STAGES)
        print(f"{head} {'exit':>4} {cells} {'wall s':>6} {'peak MB':>7}  checks (vs the original's)")
        runs = [(s, False) for s in args.scales] + [(s, True) for s in args.overview_scales]
        for scale, overviews in runs:
            name = f"x{scale:g}" + ("-overviews" if overviews else "")
            start = time.perf_counter()
            mask = write_scaled(scale, work / f"{name}.tif")
            if overviews:
                with rasterio.open(mask, "r+") as dst:
                    dst.build_overviews([2, 4, 8, 16, 32], Resampling.nearest)
            written = time.perf_counter() - start
            with rasterio.open(mask) as s:
                width, height, pixel_cm = s.width, s.height, s.transform.a * 100
            out = work / name
            code, wall, rss, log = plan(mask, out, args.timeout_s)
            label = f"{scale:g}" + ("+ov" if overviews else "")
            if code == 2 or not (out / "report.json").is_file():
                said = " ".join(line for line in log.splitlines() if not line.startswith("peak_kb"))
                print(f"{label:>5} {pixel_cm:>8.2f} {f'{width} x {height}':>13} refused ({code}): {said}")
                continue
            report = json.loads((out / "report.json").read_text())
            variant = planned_field(out)
            same, offset_cm = same_lanes_in_order(original, variant)
            diff = [
                f"{k} {'ok' if c['passed'] else 'FAIL'}"
                for k, c in report["checks"].items()
                if checks0.get(k, {}).get("passed") != c["passed"]
            ]
            work_px = "x".join(map(str, report.get("working_resolution", {}).get("shape_px", ["-"])))
            times = " ".join(f"{report['timings_s'].get(s, float('nan')):>6.2f}" for s in STAGES)
            print(
                f"{label:>5} {pixel_cm:>8.2f} {f'{width} x {height}':>13} {work_px:>9} "
                f"{f'{same}/{len(variant.lanes)}':>8} {variant.length_m:>8.1f} "
                f"{variant.length_m / original.length_m:>6.3f} {code:>4} {times} {wall:>6.1f} {rss:>7.0f}  "
                f"{', '.join(diff) or 'same'}   (lane middles within {offset_cm:.0f} cm; mask written in "
                f"{written:.1f} s)"
            )


if __name__ == "__main__":
    main()
