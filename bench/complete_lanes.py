"""Lane completion on generated fields: lanes recovered when the detector misses some, lanes invented.

    python bench/complete_lanes.py [--fields 30] [--missed 0.125]

Ground-truth waypoints of straight and curved fields (series 300), with even headlands and with
ragged ones (every field with runs of rows cut short). Per field, both ends of a random share of
the lanes (outermost ones included) are dropped; the pairing, ``lanes_between_rows`` and
``complete_lanes`` then run as in ``headland plan``. Prints lanes dropped, lanes still missing,
completed lanes whose ends lie more than half a spacing from the true ends, and, on the fields
whose detections were all there, lanes added (invented) and gaps reported that are none (false
gaps: the route check ``no_lane_missed`` fails on them).
"""

from __future__ import annotations

import argparse

import numpy as np

from headland.mission.lane_completion import complete_lanes
from headland.mission.lanes import lanes_between_rows, pair_lanes
from headland.models.fields import FieldConfig, generate_field


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fields", type=int, default=30, help="fields per kind")
    parser.add_argument("--missed", type=float, default=0.125, help="share of lanes dropped per field")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    columns = ("count", "dropped", "missing", "off", "invented", "false gaps")
    print(f"{'fields':16s} " + " ".join(f"{c:>{max(len(c), 5)}s}" for c in columns))
    for kind, headland in [(k, h) for h in ("even", "ragged") for k in ("straight", "curved")]:
        cfg = FieldConfig(ragged_prob=0.0 if headland == "even" else 1.0)
        dropped = missing = off = invented = false_gaps = 0
        for index in range(args.fields):
            field = generate_field(300, index, kind, cfg)
            n = len(field.rows) - 1
            whole = complete_lanes(
                lanes_between_rows(pair_lanes(field.waypoints, field.labels), field.mask), field.mask
            )
            invented += max(len(whole.lanes) - n, 0)
            false_gaps += whole.gaps_left

            lost = rng.choice(n, max(1, round(n * args.missed)), replace=False)
            kept = np.ones(len(field.waypoints), bool)
            kept[np.concatenate([2 * lost, 2 * lost + 1])] = False
            pairing = lanes_between_rows(pair_lanes(field.waypoints[kept], field.labels[kept]), field.mask)
            completed = complete_lanes(pairing, field.mask)
            dropped += len(lost)
            missing += max(n - len(completed.lanes), 0)
            starts, ends = field.waypoints[0::2], field.waypoints[1::2]
            for lane in completed.lanes:
                distance = np.maximum(
                    np.linalg.norm(starts - lane.start_px, axis=1), np.linalg.norm(ends - lane.end_px, axis=1)
                )
                off += int(distance.min() > 0.5 * pairing.spacing_px)
        name = f"{kind}, {headland}"
        print(
            f"{name:16s} {args.fields:5d} {dropped:7d} {missing:7d} {off:4d} {invented:8d} {false_gaps:10d}"
        )


if __name__ == "__main__":
    main()
