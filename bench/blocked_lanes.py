"""Labelled lanes that no plan can drive: no free path along them in the mask as drawn.

    python bench/blocked_lanes.py [--sets real-straight-dev] [--over-px 1.5]

For every labelled lane of a straight-row set, the cheapest 8-connected path from one labelled end
to the other through a corridor half a row spacing either side of the straight line between them,
where a row pixel costs its length and a free pixel almost nothing. Its cost is how far any route
along that lane must run over row pixels. A lane at or above ``--over-px`` (the scoring's 1.5 px)
cannot be driven "right" (``headland.mission.lane_score``), however the planner finds the lanes:
there the drawing runs the rows together across the whole lane. Straight sets only: a curved
lane leaves the straight corridor.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from headland.edge.labelled import read_mask_png, read_waypoints
from headland.mission.lane_score import OVER_ROW_PX, labelled_lanes

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FREE_COST = 0.01  # per pixel of free ground: a path keeps to it wherever it can


def over_rows_px(rows: np.ndarray, a: np.ndarray, b: np.ndarray, half_px: float) -> float:
    """Least length (px) over row pixels of an 8-connected path from ``a`` to ``b`` that stays
    within ``half_px`` of the straight line between them."""
    lo = np.floor(np.minimum(a, b) - half_px).astype(int).clip(0)
    hi = np.minimum(np.ceil(np.maximum(a, b) + half_px).astype(int), np.array(rows.shape[::-1]) - 1)
    ys, xs = np.mgrid[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]
    along = (b - a) / np.linalg.norm(b - a)
    inside = np.abs((xs - a[0]) * along[1] - (ys - a[1]) * along[0]) <= half_px
    weight = np.where(rows[ys, xs], 1.0, FREE_COST)
    h, w = ys.shape
    index = np.arange(h * w).reshape(h, w)
    src, dst, cost = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        y0, y1 = 0, h - dy
        x0, x1 = max(0, -dx), w - max(0, dx)
        i = index[y0:y1, x0:x1]
        j = index[y0 + dy : y1 + dy, x0 + dx : x1 + dx]
        ok = inside.ravel()[i.ravel()] & inside.ravel()[j.ravel()]
        src.append(i.ravel()[ok])
        dst.append(j.ravel()[ok])
        cost.append(np.hypot(dx, dy) * (weight.ravel()[i.ravel()[ok]] + weight.ravel()[j.ravel()[ok]]) / 2)
    graph = coo_matrix((np.concatenate(cost), (np.concatenate(src), np.concatenate(dst))), shape=(h * w,) * 2)
    start = index[int(round(a[1])) - lo[1], int(round(a[0])) - lo[0]]
    goal = index[int(round(b[1])) - lo[1], int(round(b[0])) - lo[0]]
    total = dijkstra(graph.tocsr(), directed=False, indices=start)[goal]
    return float(total - FREE_COST * np.linalg.norm(b - a))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=["real-straight-dev"])
    parser.add_argument("--over-px", type=float, default=OVER_ROW_PX)
    args = parser.parse_args()
    for set_name in args.sets:
        for name, (xy, labels) in sorted(read_waypoints(DATA / set_name).items()):
            lanes = labelled_lanes(xy, labels)
            starts = lanes[:, 0]
            d = np.linalg.norm(starts[:, None] - starts[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            spacing = float(np.median(d.min(axis=1)))
            rows = read_mask_png(DATA / set_name / f"{name}.png")
            over = np.array([over_rows_px(rows, a, b, spacing / 2) for a, b in lanes])
            blocked = np.flatnonzero(over >= args.over_px)
            detail = ", ".join(f"lane {k} ({over[k]:.1f} px)" for k in blocked)
            line = f"{set_name} {name}: {len(lanes)} lanes, {len(blocked)} with no free path"
            print(line + (f": {detail}" if detail else ""))


if __name__ == "__main__":
    main()
