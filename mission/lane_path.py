"""The path inside each lane: down the middle of the free strip between its two rows.

Curved rows rule out a straight line from one lane end to the other. The middles of all lanes at
once are the skeleton of the free ground near the rows (the points equidistant from two rows);
each lane's path is the cheapest skeleton path between its two ends, where skeleton pixels far
from any row (outside the field, across a headland) cost more. The path is then smoothed over
ragged row edges and simplified to few vertices within a tolerance.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

BAND_SPACINGS = 1.5  # the skeleton is taken over free ground within this many spacings of a row
CENTRED = 0.6  # skeleton pixels further than this many spacings from a row are not lane middles
OFF_CENTRE_COST = 10.0


def thin(image: np.ndarray) -> np.ndarray:
    """One-pixel-wide skeleton of a bool image (Zhang-Suen thinning, vectorised)."""
    img = np.pad(image.astype(np.uint8), 1)
    while True:
        changed = False
        for first in (True, False):
            p = img
            n = [
                p[:-2, 1:-1],
                p[:-2, 2:],
                p[1:-1, 2:],
                p[2:, 2:],
                p[2:, 1:-1],
                p[2:, :-2],
                p[1:-1, :-2],
                p[:-2, :-2],
            ]
            count = sum(x.astype(np.int8) for x in n)
            ring = n + [n[0]]
            transitions = sum(((ring[i] == 0) & (ring[i + 1] == 1)).astype(np.int8) for i in range(8))
            p2, p4, p6, p8 = n[0], n[2], n[4], n[6]
            if first:
                side = ((p2 & p4 & p6) == 0) & ((p4 & p6 & p8) == 0)
            else:
                side = ((p2 & p4 & p8) == 0) & ((p2 & p6 & p8) == 0)
            kill = (p[1:-1, 1:-1] == 1) & (count >= 2) & (count <= 6) & (transitions == 1) & side
            if kill.any():
                img[1:-1, 1:-1][kill] = 0
                changed = True
        if not changed:
            return img[1:-1, 1:-1].astype(bool)


class LaneMiddles:
    """The skeleton of the free ground between rows, as a weighted graph for lane paths."""

    def __init__(self, rows: np.ndarray, spacing_px: float):
        self.rows = np.asarray(rows, bool)
        self.spacing_px = spacing_px
        free = (~self.rows).astype(np.uint8)
        distance = cv2.distanceTransform(free, cv2.DIST_L2, 5)
        skeleton = thin((free > 0) & (distance <= BAND_SPACINGS * spacing_px))
        ys, xs = np.nonzero(skeleton)
        self.xy = np.stack([xs, ys], 1).astype(float)
        index = np.full(skeleton.shape, -1, np.int64)
        index[ys, xs] = np.arange(len(xs))
        penalty = 1 + OFF_CENTRE_COST * np.maximum(0, distance[ys, xs] / spacing_px - CENTRED)
        src, dst, weight = [], [], []
        h, w = skeleton.shape
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            ny, nx = ys + dy, xs + dx
            ok = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
            j = np.full(len(xs), -1)
            j[ok] = index[ny[ok], nx[ok]]
            ok = j >= 0
            i = np.flatnonzero(ok)
            src.append(i)
            dst.append(j[ok])
            weight.append(np.hypot(dx, dy) * (penalty[i] + penalty[j[ok]]) / 2)
        n = len(xs)
        src, dst, weight = np.concatenate(src), np.concatenate(dst), np.concatenate(weight)
        # Both directions stored once: an undirected search would convert the graph on every call.
        self.graph = coo_matrix(
            (np.concatenate([weight, weight]), (np.concatenate([src, dst]), np.concatenate([dst, src]))),
            shape=(n, n),
        ).tocsr()
        self.tree = cKDTree(self.xy)

    def nearest(self, point: np.ndarray, candidates: int = 50) -> int:
        """The skeleton pixel nearest ``point`` that it sees without a row between them.

        Beyond a row end the skeleton of the next lane can be nearer than this lane's own; a lane
        path that joined it would cut across the row."""
        distance, near = self.tree.query(point, k=min(candidates, len(self.xy)))
        for d, i in zip(np.atleast_1d(distance), np.atleast_1d(near), strict=True):
            steps = int(np.ceil(d / 0.5)) + 1
            xy = np.rint(np.linspace(point, self.xy[i], steps)).astype(int)
            inside = (
                (xy[:, 0] >= 0)
                & (xy[:, 0] < self.rows.shape[1])
                & (xy[:, 1] >= 0)
                & (xy[:, 1] < self.rows.shape[0])
            )
            if not self.rows[xy[inside, 1], xy[inside, 0]].any():
                return int(i)
        return int(np.atleast_1d(near)[0])

    def paths(self, ends: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """Skeleton paths (N, 2) px for each (start, end) pair, lane ends included.

        One search per lane, cut off at a cost a lane path hardly ever needs (1.25 times the distance
        between its ends plus four spacings): a search from every lane at once over the whole field
        holds a row of the size of the skeleton per lane, gigabytes on a 200-row field."""
        if len(self.xy) == 0:
            return [np.stack([a, b]) for a, b in ends]
        out = []
        for a, b in ends:
            source, target = self.nearest(a), self.nearest(b)
            chain = None
            for limit in (1.25 * float(np.linalg.norm(b - a)) + 4 * self.spacing_px, np.inf):
                _, predecessors = dijkstra(
                    self.graph, directed=True, indices=source, return_predecessors=True, limit=limit
                )
                chain = self._chain(predecessors, source, target)
                if chain is not None:
                    break
            if chain is None:  # no skeleton path joins the two ends: fall back to the straight line
                out.append(np.stack([a, b]))
            else:
                out.append(np.concatenate([[a], self.xy[chain], [b]]))
        return out

    @staticmethod
    def _chain(predecessors: np.ndarray, source: int, target: int) -> list[int] | None:
        node, chain = target, []
        while node >= 0 and node != source:
            chain.append(node)
            node = predecessors[node]
        return None if node < 0 else [source, *chain[::-1]]


def smooth(points: np.ndarray, window_px: float) -> np.ndarray:
    """Moving average along the path over about ``window_px``; the two ends stay where they are."""
    if len(points) < 3:
        return points
    k = max(int(window_px) | 1, 3)
    half = k // 2
    padded = np.concatenate([np.repeat(points[:1], half, 0), points, np.repeat(points[-1:], half, 0)])
    kernel = np.ones(k) / k
    out = np.stack([np.convolve(padded[:, d], kernel, mode="valid") for d in (0, 1)], 1)
    out[0], out[-1] = points[0], points[-1]
    return out


def simplify(points: np.ndarray, tolerance_px: float) -> np.ndarray:
    """Fewest vertices within ``tolerance_px`` of the path (Douglas-Peucker), ends kept exactly."""
    if len(points) <= 2:
        return np.asarray(points, float)
    approx = cv2.approxPolyDP(np.asarray(points, np.float32).reshape(-1, 1, 2), float(tolerance_px), False)
    out = approx.reshape(-1, 2).astype(float)
    out[0], out[-1] = points[0], points[-1]
    return out


def end_direction(points: np.ndarray, at_start: bool, span_px: float) -> np.ndarray:
    """Unit heading of the path over its first (or last) ``span_px``, pointing along the path."""
    pts = points if at_start else points[::-1]
    far = np.linalg.norm(pts - pts[0], axis=1)
    i = int(np.argmax(far >= span_px)) if np.any(far >= span_px) else len(pts) - 1
    v = pts[i] - pts[0]
    v = v / max(float(np.linalg.norm(v)), 1e-12)
    return v if at_start else -v


def row_beside(rows: np.ndarray, origin: np.ndarray, direction: np.ndarray, reach: float) -> bool:
    """Whether a row pixel lies within ``reach`` px of ``origin`` along ``direction``."""
    t = np.arange(1.0, reach, 0.5)
    xy = np.rint(origin + t[:, None] * direction).astype(int)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < rows.shape[1]) & (xy[:, 1] >= 0) & (xy[:, 1] < rows.shape[0])
    return bool(np.any(rows[xy[inside, 1], xy[inside, 0]]))


def headland_point(
    rows: np.ndarray,
    lane_end: np.ndarray,
    outward: np.ndarray,
    spacing_px: float,
    extra_px: float,
    max_px: float,
) -> np.ndarray:
    """Where the rover is out of the rows beyond a lane end: the start / end of a headland turn.

    A lane end lies at the end of the shorter of its two rows; the other may reach further. The
    rover drives on straight until no row is beside it on either side, then ``extra_px`` more.
    """
    normal = np.array([-outward[1], outward[0]])
    for t in np.arange(0.0, max_px + 1e-9, 1.0):
        p = lane_end + t * outward
        if not row_beside(rows, p, normal, spacing_px) and not row_beside(rows, p, -normal, spacing_px):
            return lane_end + min(t + extra_px, max_px) * outward
    return lane_end + max_px * outward


def row_heading(rows: np.ndarray, point: np.ndarray, radius: float, rough: np.ndarray) -> np.ndarray:
    """The direction of the rows around ``point`` (the sign of ``rough``), from the structure
    tensor of the mask: row edges turn their gradients across the rows. ``rough`` where the window
    holds no rows or the rows' direction is far from it. A bent lane leaves the line between its
    ends; its rows do not."""
    r = int(np.ceil(radius))
    x, y = np.rint(point).astype(int)
    window = rows[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1].astype(np.float32)
    if window.size == 0 or not window.any():
        return rough
    gx, gy = cv2.Sobel(window, cv2.CV_32F, 1, 0), cv2.Sobel(window, cv2.CV_32F, 0, 1)
    tensor = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]], float)
    across = np.linalg.eigh(tensor)[1][:, 1]  # the strongest gradient direction
    along = np.array([-across[1], across[0]])
    if abs(along @ rough) < 0.85:  # over 30 degrees off the lane's own line: a row end, not rows
        return rough
    return along if along @ rough >= 0 else -along


def row_distance(rows: np.ndarray, origin: np.ndarray, direction: np.ndarray, reach: float) -> float | None:
    """Distance to the first row pixel along ``direction``, None beyond ``reach``."""
    t = np.arange(0.5, reach, 0.5)
    xy = np.rint(origin + t[:, None] * direction).astype(int)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < rows.shape[1]) & (xy[:, 1] >= 0) & (xy[:, 1] < rows.shape[0])
    hit = np.zeros(len(t), bool)
    hit[inside] = rows[xy[inside, 1], xy[inside, 0]]
    return float(t[np.argmax(hit)]) if hit.any() else None
