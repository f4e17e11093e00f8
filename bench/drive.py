"""The bundled example planned, uploaded to ArduPilot Rover SITL and driven in AUTO to the end.

Prints the cross-track error to the planned route per leg kind (median, p95, max), the closest the
rover's centre came to a row pixel, the lanes driven, simulated and wall time, and the upload time.
Run: .venv/bin/python bench/drive.py [--rover rover.toml] [--speedup 10] [--set NAME=VALUE ...]
(needs ../shared/sitl/; a few minutes of wall time at speedup 10)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from headland.edge.georef import GeoTransformer
from headland.edge.inference import WaypointModel
from headland.edge.mask_io import read_mask
from headland.edge.plan import DEFAULT_MODEL, model_detector, plan_mask
from headland.mission.autopilot import recommended_params
from headland.mission.mavlink.testing.ardupilot import unavailable_reason
from headland.mission.mavlink.testing.drive import drive_route
from headland.mission.rover import load_autopilot_params, load_rover_config
from headland.mission.track_score import KINDS, LANE_DRIVEN_M, LANE_DRIVEN_SHARE

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "vineyard.tif"


def _assignment(text: str) -> tuple[str, float]:
    name, _, value = text.partition("=")
    return name.strip().upper(), float(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mask", type=Path, default=EXAMPLE)
    parser.add_argument(
        "--rover", type=Path, help="rover TOML ([rover] and [autopilot] tables; default: the default rover)"
    )
    parser.add_argument("--speedup", type=float, default=10.0)
    parser.add_argument(
        "--set",
        type=_assignment,
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="autopilot parameters on top of the rover file's [autopilot] table",
    )
    parser.add_argument(
        "--sitl-defaults",
        action="store_true",
        help="leave the autopilot at the SITL defaults (no [autopilot] table, no recommended values)",
    )
    parser.add_argument(
        "--save-track", type=Path, metavar="FILE.npz", help="the fixes and mission items driven"
    )
    parser.add_argument("--verbose", action="store_true", help="print the autopilot's messages as it drives")
    args = parser.parse_args()
    reason = unavailable_reason()
    if reason:
        raise SystemExit(reason)
    rover = load_rover_config(args.rover)
    # The rover file's [autopilot] table, else what the plan needs (mission/autopilot.py).
    autopilot = load_autopilot_params(args.rover) or recommended_params(rover)
    autopilot = {} if args.sitl_defaults else autopilot
    autopilot.update(dict(args.set))
    with tempfile.TemporaryDirectory() as out:
        plan = plan_mask(args.mask, Path(out) / "plan", model_detector(WaypointModel(DEFAULT_MODEL)), rover)
    mask = read_mask(args.mask)
    geo = GeoTransformer(mask.georef)
    result = drive_route(
        plan.route, mask.rows, geo.pixel_to_lonlat, geo.lonlat_to_pixel, rover, autopilot,
        speedup=args.speedup, report=(lambda text: print(text, file=sys.stderr)) if args.verbose else None,
    )  # fmt: skip
    run, score = result.drive, result.score
    if args.save_track:
        np.savez(args.save_track, fixes=np.array(run.fixes), current=np.array(run.current))
    print(f"autopilot parameters set: {autopilot or 'none (SITL defaults)'}")
    print(
        f"upload: {result.mission_items} mission items + {result.fence_items} fence vertices, "
        f"verified by read-back, {result.upload_s:.2f} s"
    )
    print(
        f"drive: {'mission complete' if run.complete else 'NOT complete'}, {score.fixes} fixes, "
        f"simulated {run.sim_s:.0f} s, wall {run.wall_s:.0f} s (x{run.sim_s / max(run.wall_s, 1e-9):.1f})"
    )
    if not run.complete:
        print("  the autopilot's last messages: " + " | ".join(run.texts[-5:]))
    print(f"{'cross-track m':<14} {'median':>7} {'p95':>7} {'max':>7} {'fixes':>6}")
    for kind in KINDS:
        median, p95, worst = score.figures(kind)
        print(f"{kind:<14} {median:>7.3f} {p95:>7.3f} {worst:>7.3f} {len(score.cross_track_m[kind]):>6}")
    print(
        f"closest approach of the rover's centre to a row pixel: {score.row_distance_m:.3f} m "
        f"(half the rover's width: {rover.width_m / 2:.2f} m)"
    )
    driven = score.lanes_driven
    print(
        f"lanes driven (track within {LANE_DRIVEN_M} m of >= {LANE_DRIVEN_SHARE:.0%} of its vertices): "
        f"{len(driven)} of {len(score.lane_share)}"
    )
    worst_lanes = sorted(score.lane_share.items(), key=lambda kv: kv[1])[:5]
    print("  least followed lanes: " + ", ".join(f"{lane}: {share:.0%}" for lane, share in worst_lanes))


if __name__ == "__main__":
    main()
