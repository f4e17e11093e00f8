"""Time of each stage of `headland plan`, and the turn overhead of adjacent and skip lane orders.

    python bench/plan.py [--model models/clusterway.onnx] [--example-runs 1] [--example-only]

The bundled example runs the whole job with the model (when given and present), each run in a
process of its own as ``headland plan`` does (first-use costs of GDAL, PROJ and onnxruntime
included; the model's loading is not a stage); with several runs, the median of each stage follows.
The generated fields of 10, 50 and 200 rows (200 rows on a 3200 px canvas) use their ground-truth
waypoints, so the figures are those of the geometry, not of the network. Rows 2.8 m apart; rover
1.0 m wide.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from headland.edge.georef import Georef, write_geotiff
from headland.edge.plan import DEFAULT_MODEL, model_detector, plan_mask, surveyed
from headland.mission.lanes import find_lanes
from headland.mission.route import plan_route
from headland.mission.rover import RoverConfig
from headland.models.fields import FieldConfig, generate_field

ROOT = Path(__file__).resolve().parents[1]
SPACING_M = 2.8
STAGES = ("read_mask", "rows_and_waypoints", "lanes", "route", "geodesy", "mission", "write")
HEADS = ("read", "rows+wpts", "lanes", "route", "geodesy", "mission", "write")
IN_PARALLEL = ("waypoints", "rows")  # the two jobs of rows_and_waypoints, each on its own


def field_with_rows(rows: int):
    size = 800 if rows <= 50 else 3200
    cfg = FieldConfig(size=size, border=size // 20, rows=(rows, rows), quad_border_prob=0.0)
    for index in range(50):
        field = generate_field(7, index, "straight", cfg)
        if len(field.rows) == rows:
            return field
    raise RuntimeError(f"no straight field of {rows} rows in 50 draws")


def print_stages(name: str, timings: dict, in_parallel: dict) -> None:
    cells = " ".join(f"{timings.get(s, float('nan')) * 1000:9.1f}" for s in STAGES)
    total = sum(timings.values()) * 1000
    alongside = " ".join(f"{in_parallel.get(s, float('nan')) * 1000:9.1f}" for s in IN_PARALLEL)
    print(f"{name:28s} {cells} {total:9.1f}   {alongside}")


def example_child(model: Path, out: Path) -> None:
    """One plan of the bundled example in this (fresh) process: its stage times as one JSON line."""
    from headland.edge.inference import WaypointModel

    detect = model_detector(WaypointModel(model, threads=1))
    result = plan_mask(ROOT / "examples" / "vineyard.tif", out, detect)
    print(json.dumps([result.timings_s, result.report["in_parallel_s"]]))


def example_runs(model: Path, runs: int, tmp: Path) -> None:
    per_run = []
    for index in range(runs):
        done = subprocess.run(
            [sys.executable, __file__, "--example-child", str(model), str(tmp / f"example{index}")],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        per_run.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print_stages(f"example (model, 1 thread){' #' + str(index + 1) if runs > 1 else ''}", *per_run[-1])
    if runs > 1:
        print_stages(
            "example, median of runs",
            {s: statistics.median(stages[s] for stages, _ in per_run) for s in STAGES},
            {s: statistics.median(jobs[s] for _, jobs in per_run) for s in IN_PARALLEL},
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--example-runs", type=int, default=1, help="plans of the example, one process each")
    parser.add_argument("--example-only", action="store_true", help="stop after the example")
    parser.add_argument("--example-child", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.example_child:
        example_child(*args.example_child)
        return

    print("stage times, ms (one after the other; then the two jobs of rows+wpts, each on its own)")
    print(
        f"{'field':28s} " + " ".join(f"{s:>9s}" for s in HEADS) + f" {'total':>9s}   "
        + " ".join(f"{s:>9s}" for s in IN_PARALLEL)
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.model.is_file():
            example_runs(args.model, args.example_runs, tmp)
        if args.example_only:
            return
        for rows in (10, 50, 200):
            field = field_with_rows(rows)
            gsd = SPACING_M / field.spacing
            path = tmp / f"rows{rows}.tif"
            write_geotiff(path, field.mask, Georef((gsd, 0, 400000.0, 0, -gsd, 5000000.0), "EPSG:32632"))
            result = plan_mask(path, tmp / f"rows{rows}", surveyed(field.waypoints, field.labels))
            print_stages(
                f"{rows} rows ({field.mask.shape[0]} px, truth)",
                result.timings_s,
                result.report["in_parallel_s"],
            )

        print("\nturn overhead: route length / sum of lane lengths - 1")
        print(
            f"{'field':14s} {'order':>22s} {'lane jump':>9s} {'lanes m':>9s} {'route m':>9s} {'overhead':>9s}"
        )
        for rows in (10, 50):
            field = field_with_rows(rows)
            m_per_px = SPACING_M / field.spacing
            pairing = find_lanes(field.mask, field.waypoints, field.labels)
            for radius in (1.2, 1.5, 3.0):
                rover = RoverConfig(turning_radius_m=radius)
                start = time.perf_counter()
                route = plan_route(field.mask, pairing, m_per_px, rover)
                lanes, total = route.length_m(("lane",)), route.length_m()
                order = "adjacent" if route.lane_jump == 1 else f"skip (R {radius} m)"
                print(
                    f"{rows:3d} rows      {order:>22s} {route.lane_jump:9d} {lanes:9.0f} {total:9.0f} "
                    f"{total / lanes - 1:9.1%}   ({time.perf_counter() - start:.2f} s, checks "
                    f"{'pass' if route.passed else 'FAIL'})"
                )
    print(f"\nrow spacing {SPACING_M} m; lane jump 1 when 2 R <= spacing")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
