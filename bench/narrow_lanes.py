"""Lanes the plan calls narrower than the rover: is the width it gives right?

    python bench/narrow_lanes.py [--sets real-curved-dev real-straight-dev]

Every real dev mask is planned with its labelled lane ends (default rover, 0.15 m/px). For each lane
that ``rover_fits_lanes`` names, the width it reports (between the rows' smoothed outlines, down the
lane and along its ways in and out) is set beside the mask's own pixels: at every point of the
lane's legs, the free run of pixels on the line across it (row pixel to row pixel), and the
narrowest of those along the legs. The pixels see every vine
that sticks out, the outline smooths along the row, so the pixels give the same or less. A lane whose
pixel width is the rover's or more would be a false alarm.
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

import numpy as np

from headland.edge.labelled import read_mask_png, read_waypoints
from headland.edge.plan import plan_mask, surveyed
from headland.mission.lane_path import densify
from headland.mission.lane_score import pixel_width_px
from headland.mission.rover import RoverConfig

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
GSD_M = 0.15


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=["real-curved-dev", "real-straight-dev"])
    args = parser.parse_args()
    rover_m = RoverConfig().width_m
    print(f"{'field':22s} {'lane':>4s} {'reported m':>10s} {'pixels m':>8s}")
    diffs, alarms, lanes = [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        for set_name in args.sets:
            folder = DATA / set_name
            for name, (xy, labels) in sorted(read_waypoints(folder).items()):
                rows = read_mask_png(folder / f"{name}.png")
                result = plan_mask(
                    folder / f"{name}.png", Path(tmp) / name, surveyed(xy, labels), gsd_m=GSD_M
                )
                check = result.route.checks["rover_fits_lanes"]
                if check.passed:
                    continue
                reach = result.report["row_spacing"]["px"]
                for lane in map(int, re.findall(r"lane (\d+)", check.detail)):
                    legs = [leg.points_px for leg in result.route.legs if leg.lane == lane]
                    pixels = min(pixel_width_px(rows, densify(p, 1.0), reach) for p in legs) * GSD_M
                    reported = result.route.lane_width_m[lane]
                    lanes += 1
                    diffs.append(reported - pixels)
                    if pixels >= rover_m:
                        alarms.append(f"{set_name}/{name} lane {lane}")
                    print(f"{set_name[5:]:>9s}/{name:12s} {lane:4d} {reported:10.2f} {pixels:8.2f}")
    d = np.array(diffs)
    print(
        f"\n{lanes} lanes named narrower than the rover ({rover_m:.2f} m); reported - pixels: "
        f"median {np.median(d):+.2f} m, range {d.min():+.2f} .. {d.max():+.2f} m"
    )
    print(
        f"pixel width the rover's or more (a false alarm): {len(alarms)}"
        + (f" ({', '.join(alarms)})" if alarms else "")
    )


if __name__ == "__main__":
    main()
