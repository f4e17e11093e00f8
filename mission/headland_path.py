"""Ways through the headland where no Dubins turn fits: a lane that opens into a notch of the field,
onto the side of another block, or between rows of very different lengths.

The free ground (the rover's half width off every row edge, inside the fence) is laid on a grid
of cells; the way is the cheapest path over it from a turning radius out of one lane to a turning
radius before the next, cells near a row costing more so that the way keeps to the middle of a
passage. The rover then drives it as a chain of Dubins paths through poses along it.
"""

from __future__ import annotations

import math
from functools import cached_property

import cv2
import numpy as np
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from headland.mission.dubins import dubins_paths
from headland.mission.lane_path import densify, pixel_graph, resample, smooth

MARGIN_PX = 0.5  # the grid keeps this much more than the half width off the drawn rows


class HeadlandGrid:
    """Free cells of the headland and the graph between them, built once per field."""

    def __init__(self, clearance: np.ndarray, origin_px: np.ndarray, half_width_px: float, fence: np.ndarray):
        """``clearance``: distance to the nearest row edge per pixel of a canvas whose pixel (0, 0)
        lies at mask pixel ``origin_px``."""
        self.cell = max(1, int(round(0.75 * half_width_px)))
        self.origin = np.asarray(origin_px, float)
        small = clearance[:: self.cell, :: self.cell]
        h, w = small.shape
        inside = np.zeros((h, w), np.uint8)
        cv2.fillPoly(inside, [np.rint((fence - self.origin) / self.cell).astype(np.int32)], 1)
        inside = cv2.erode(inside, np.ones((3, 3), np.uint8))  # cells cut by the fence line are out
        free = (small >= half_width_px + MARGIN_PX) & inside.astype(bool)
        # Near a row a step costs up to twice its length: the way keeps to the middle.
        self.graph, self.xy = pixel_graph(free, 1.0 + half_width_px / np.maximum(small, half_width_px))

    def way(self, start_px: np.ndarray, goal_px: np.ndarray) -> np.ndarray | None:
        """The cheapest way (mask px) from the free cell nearest ``start_px`` to the one nearest
        ``goal_px``; None where the two are not joined by free ground."""
        if not len(self.xy):
            return None
        a, b = self._nearest(start_px), self._nearest(goal_px)
        # A way round the end of a block may be a few times the straight distance; the search
        # stops there first, and goes on over the whole headland only if it found nothing.
        straight = float(np.linalg.norm(self.xy[a] - self.xy[b]))
        for limit in (4.0 * straight + 50.0, np.inf):
            _, previous = dijkstra(
                self.graph, directed=False, indices=a, return_predecessors=True, limit=limit
            )
            if b == a or previous[b] >= 0:
                break
        else:
            return None
        path = [b]
        while path[-1] != a:
            path.append(int(previous[path[-1]]))
        return self.xy[path[::-1]] * self.cell + self.origin

    def _nearest(self, point_px: np.ndarray) -> int:
        return int(self._tree.query((np.asarray(point_px, float) - self.origin) / self.cell)[1])

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.xy)


def headland_way(
    grid: HeadlandGrid, exit_pose, entry_pose, radius_px: float, step_px: float, blocked
) -> np.ndarray | None:
    """A way from a lane's exit (point, heading) to the next lane's entry through the headland,
    that ``blocked`` (a path -> bool: over a row, out of the fence) lets through; None if none is.

    The grid's way, smoothed, gives poses every few turning radii; consecutive poses are joined
    by the shortest Dubins path that is not blocked, so that the rover can drive every bend. Where
    no such chain fits (a passage too tight to turn in), the smoothed way itself, bends and all.
    """
    (p0, h0), (p1, h1) = exit_pose, entry_pose
    out, into = p0 + radius_px * h0, p1 - radius_px * h1
    middle = grid.way(out, into)
    if middle is None:
        return None
    way = densify(np.concatenate([[p0], [out], middle, [into], [p1]]), grid.cell)
    guide = smooth(way, 2 * radius_px / grid.cell)
    for every in (3.0, 2.0, 5.0, 1.5):
        chain = _dubins_chain(guide, (p0, h0), (p1, h1), every * radius_px, radius_px, step_px, blocked)
        if chain is not None:
            return chain
    for window in (2 * radius_px, radius_px, radius_px / 2, 0.0):
        smoothed = smooth(way, window / grid.cell) if window else way
        if not blocked(smoothed):
            return resample(smoothed, step_px)
    return None


def _dubins_chain(guide, start, goal, every_px: float, radius_px: float, step_px: float, blocked):
    """Dubins paths through poses every ``every_px`` along ``guide``, headed along it; where one
    is blocked, through a pose half way between as well (a tight bend), a few times over."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(guide, axis=0), axis=1))])
    count = max(int(s[-1] // every_px), 1)
    ats = np.linspace(0.0, s[-1], count + 1)

    def pose(at: float):
        if at <= 0.0:
            return start
        if at >= s[-1]:
            return goal
        k = min(max(int(np.searchsorted(s, at)), 1), len(guide) - 1)
        ahead = guide[min(k + 2, len(guide) - 1)] - guide[max(k - 2, 0)]
        return guide[k], ahead / max(float(np.linalg.norm(ahead)), 1e-9)

    def join(a_at: float, b_at: float, depth: int) -> np.ndarray | None:
        (a, ha), (b, hb) = pose(a_at), pose(b_at)
        for path in dubins_paths(
            (a[0], a[1], math.atan2(ha[1], ha[0])), (b[0], b[1], math.atan2(hb[1], hb[0])), radius_px
        ):
            points = path.sample(step_px)[:, :2]
            if not blocked(points):
                return points
        if depth == 0 or b_at - a_at < radius_px:
            return None
        middle = (a_at + b_at) / 2
        first, second = join(a_at, middle, depth - 1), None
        if first is not None:
            second = join(middle, b_at, depth - 1)
        return None if second is None else np.concatenate([first, second[1:]])

    pieces = []
    for a_at, b_at in zip(ats[:-1], ats[1:], strict=True):
        piece = join(a_at, b_at, depth=2)
        if piece is None:
            return None
        pieces.append(piece if not pieces else piece[1:])
    return np.concatenate(pieces)
