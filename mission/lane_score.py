"""Is a planned route right? Its lane legs against the labelled lanes of a field, and its legs
against the row pixels of the mask.

A labelled lane is a consecutive pair of rows of ``waypoints.csv`` (class 0 end, class 1 end).
The route is right when every labelled lane is driven by exactly one lane leg whose two ends lie
within max(8 px, half the row spacing) of the lane's two labelled ends, no lane leg matches no
labelled lane (an invented lane), and no leg runs 1.5 px or more over row pixels.

``pixel_width_px`` is the mask's own say on how wide a lane is, to set beside the plan's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headland.mission.lane_path import densify

MIN_TOLERANCE_PX = 8.0
OVER_ROW_PX = 1.5
STEP_PX = 0.25


@dataclass(frozen=True)
class RouteScore:
    labelled: int  # labelled lanes
    driven: int  # labelled lanes driven by exactly one matching lane leg
    invented: int  # lane legs that match no labelled lane
    over_row: int  # legs (any kind) that run OVER_ROW_PX or more over row pixels

    @property
    def right(self) -> bool:
        return self.driven == self.labelled and self.invented == 0 and self.over_row == 0


def labelled_lanes(xy: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(L, 2, 2) lanes of a field's labelled rows, taken two by two in file order."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) % 2:
        raise ValueError(f"{len(xy)} labelled waypoints: lanes come in pairs")
    return xy.reshape(-1, 2, 2)


def tolerance_px(lanes: np.ndarray) -> float:
    """max(8 px, half the row spacing), the spacing being the median distance between the labelled
    headland-0 ends of neighbouring lanes (nearest neighbour, so file order does not matter)."""
    if len(lanes) < 2:
        return MIN_TOLERANCE_PX
    starts = lanes[:, 0]
    d = np.linalg.norm(starts[:, None] - starts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return max(MIN_TOLERANCE_PX, float(np.median(d.min(axis=1))) / 2)


def px_over_rows(rows: np.ndarray, points_px: np.ndarray) -> float:
    """Length (px) of the polyline that lies over row pixels, sampled every STEP_PX."""
    points = np.asarray(points_px, float)
    if len(points) < 2:
        return 0.0
    # The last vertex is left out: it is where the next leg starts.
    samples = np.rint(densify(points, STEP_PX)[:-1]).astype(int)
    h, w = rows.shape
    inside = (samples[:, 0] >= 0) & (samples[:, 0] < w) & (samples[:, 1] >= 0) & (samples[:, 1] < h)
    return float(np.count_nonzero(rows[samples[inside, 1], samples[inside, 0]])) * STEP_PX


def pixel_width_px(rows: np.ndarray, points_px: np.ndarray, reach_px: float) -> float:
    """Narrowest, along the path, of the free run of pixels on the line across each of its points
    (from the first row pixel on one side to the first on the other; ``reach_px`` where open)."""
    along = np.gradient(points_px, axis=0)
    along /= np.maximum(np.linalg.norm(along, axis=1, keepdims=True), 1e-9)
    across = np.stack([-along[:, 1], along[:, 0]], 1)
    t = np.arange(0.0, reach_px, 0.25)
    h, w = rows.shape
    run = []
    for sign in (1.0, -1.0):
        q = np.rint(points_px[:, None] + sign * t[None, :, None] * across[:, None]).astype(int)
        inside = (q[..., 0] >= 0) & (q[..., 0] < w) & (q[..., 1] >= 0) & (q[..., 1] < h)
        row = np.zeros(q.shape[:2], bool)
        row[inside] = rows[q[inside][:, 1], q[inside][:, 0]]
        run.append(np.where(row.any(axis=1), t[np.argmax(row, axis=1)], reach_px))
    return float((run[0] + run[1]).min())


def match_lanes(ends: np.ndarray, lanes: np.ndarray, tol: float) -> np.ndarray:
    """For each (start, end) pair of ``ends`` (M, 2, 2), the labelled lane whose two ends both lie
    within ``tol`` of it, either way round, the nearest such (-1: none)."""
    ends = np.asarray(ends, float).reshape(-1, 2, 2)
    if len(lanes) == 0:
        return np.full(len(ends), -1)
    forward = np.linalg.norm(lanes[None] - ends[:, None], axis=3).max(axis=2)
    backward = np.linalg.norm(lanes[None] - ends[:, None, ::-1], axis=3).max(axis=2)
    distance = np.minimum(forward, backward)
    nearest = np.argmin(distance, axis=1)
    return np.where(distance[np.arange(len(ends)), nearest] <= tol, nearest, -1)


def score_route(legs, rows: np.ndarray, xy: np.ndarray, labels: np.ndarray) -> RouteScore:
    """Score ``legs`` (objects with ``kind`` and ``points_px``) against a field's labelled lanes."""
    lanes = labelled_lanes(xy, labels)
    driven = [leg.points_px[[0, -1]] for leg in legs if leg.kind == "lane"]
    matched = match_lanes(np.array(driven).reshape(-1, 2, 2), lanes, tolerance_px(lanes))
    matches = np.bincount(matched[matched >= 0], minlength=len(lanes))
    over = sum(px_over_rows(rows, leg.points_px) >= OVER_ROW_PX for leg in legs)
    return RouteScore(len(lanes), int(np.sum(matches == 1)), int(np.sum(matched < 0)), int(over))
