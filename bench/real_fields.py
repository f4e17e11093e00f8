"""Plans on the real dev masks: right or wrong, against the labelled lanes, and what the checks said.

    python bench/real_fields.py [--sets real-curved-dev real-straight-dev] [--out DIR] [--only labels]

Every mask of ``../shared/data/real-*-dev`` is planned as ``headland plan MASK --gsd 0.15`` does
(default rover: 1.0 m wide, 1.5 m turning radius), once with the labelled lane ends in place of the
network and once with the shipped model. "Right" is ``headland.mission.lane_score``: every labelled
lane driven once by a lane leg whose ends lie within max(8 px, half the spacing) of its labelled
ends, no invented lane leg, no leg 1.5 px or more over row pixels. Per set and source it prints
fields right, labelled lanes driven, invented lane legs, legs over a row, plans that said every
check passed but are wrong, right plans that reported a failed check other than a lane narrower
than the rover, plans with such a lane (``rover_fits_lanes`` names it and its free width), and
the route stage time (lanes + route, one thread). ``--out`` keeps each plan's folder
(preview.png, report.json).
"""

from __future__ import annotations

import argparse
import os

# One core, as the figures are quoted: set before numpy / OpenCV load their thread pools.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from headland.edge.labelled import read_mask_png, read_waypoints  # noqa: E402
from headland.edge.plan import DEFAULT_MODEL, PlanError, model_detector, plan_mask, surveyed  # noqa: E402
from headland.mission.lane_score import score_route  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
GSD_M = 0.15


def run_set(folder: Path, source: str, out: Path, detect_model) -> dict:
    truth = read_waypoints(folder)
    figures = dict(
        fields=0,
        right=0,
        labelled=0,
        driven=0,
        invented=0,
        over_row=0,
        said_ok_wrong=0,
        right_said_failed=0,
        too_narrow=0,
        errors=0,
    )
    times, wrong = [], []
    for name, (xy, labels) in tqdm(sorted(truth.items()), desc=f"{folder.name} ({source})", leave=False):
        figures["fields"] += 1
        detect = surveyed(xy, labels) if source == "labels" else detect_model
        try:
            result = plan_mask(folder / f"{name}.png", out / folder.name / source / name, detect, gsd_m=GSD_M)
        except PlanError as err:
            figures["errors"] += 1
            figures["labelled"] += len(xy) // 2
            wrong.append(f"{name} (no plan: {err})")
            continue
        score = score_route(result.legs_in_file_px(), read_mask_png(folder / f"{name}.png"), xy, labels)
        figures["labelled"] += score.labelled
        figures["driven"] += score.driven
        figures["invented"] += score.invented
        figures["over_row"] += score.over_row
        figures["right"] += score.right
        figures["said_ok_wrong"] += result.passed and not score.right
        failed = [k for k, c in result.route.checks.items() if not c.passed]
        # A lane narrower than the rover is the truth about the field, named in rover_fits_lanes.
        figures["too_narrow"] += "rover_fits_lanes" in failed
        figures["right_said_failed"] += score.right and bool(set(failed) - {"rover_fits_lanes"})
        times.append(result.timings_s.get("lanes", 0.0) + result.timings_s.get("route", 0.0))
        if not score.right:
            wrong.append(
                f"{name} ({score.driven}/{score.labelled} driven, {score.invented} invented, "
                f"{score.over_row} over a row)"
            )
        elif set(failed) - {"rover_fits_lanes"}:
            wrong.append(f"{name} (right, said failed: {', '.join(failed)})")
    figures["times"] = times
    figures["wrong"] = wrong
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=["real-curved-dev", "real-straight-dev"])
    parser.add_argument("--only", choices=["labels", "model"], help="one source of lane ends only")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--out", type=Path, help="keep the plans (preview.png, report.json) here")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    sources = [args.only] if args.only else ["labels", "model"]
    detect_model = None
    if "model" in sources:
        from headland.edge.inference import WaypointModel

        detect_model = model_detector(WaypointModel(args.model, threads=1))

    header = (
        f"{'set':18s} {'ends from':9s} {'right':>7s} {'lanes driven':>14s} {'invented':>8s} "
        f"{'over row':>8s} {'ok, wrong':>9s} {'right, failed':>13s} {'too narrow':>10s} "
        f"{'route s med':>11s} {'max':>6s}"
    )
    lines, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        for set_name in args.sets:
            for source in sources:
                f = run_set(DATA / set_name, source, out, detect_model)
                t = np.array(f["times"]) if f["times"] else np.array([np.nan])
                lines.append(
                    f"{set_name:18s} {source:9s} {f['right']:3d}/{f['fields']:<3d} "
                    f"{f['driven']:4d}/{f['labelled']:<4d}{f['driven'] / max(f['labelled'], 1):5.0%} "
                    f"{f['invented']:8d} {f['over_row']:8d} {f['said_ok_wrong']:9d} "
                    f"{f['right_said_failed']:13d} {f['too_narrow']:10d} {np.median(t):11.2f} {t.max():6.2f}"
                )
                notes.append(f"{set_name} ({source}): " + ("; ".join(f["wrong"]) or "all right, all passed"))
    print(header)
    print("\n".join(lines))
    print()
    print("\n".join(notes))


if __name__ == "__main__":
    main()
