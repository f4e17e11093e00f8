"""Rows as the rover meets them: a centreline and a canopy edge on each side, smoothed along the row.

The edge of a row in a mask is ragged by a pixel or two (leaves, the drawing, the resampling);
measured pixel by pixel, a rover centred in a lane 1.3 m wide seems to scrape every third vine.
Here each row is its centreline and, on each side, how far the row reaches out from it: measured
square to the row at every vertex, then the running median over a stretch of about one row
spacing. A vine that stands out for a metre or more stays; a single stray pixel does not.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import median_filter
from scipy.spatial import cKDTree

from headland.mission.lane_path import clipped_flat, densify
from headland.mission.rows import Row

SAMPLE_PX = 1.0  # spacing of the edge points along each row
RAY_STEP_PX = 0.5  # step of the rays that measure a row's reach from its centreline
EDGE_PRECISION_PX = RAY_STEP_PX / 2  # a row edge is known to within half a ray step
REACH_ROW_WIDTHS = 1.5  # how far out from the centreline a row's edge is looked for, in row widths
RASTER_ERROR_PX = 2.0  # distances to the drawn outline are this close to the exact ones
CENTRED_PX = 0.5  # a point moved less than this is in the middle: the nearest edge points stay
CENTRED_RESIDUAL_PX = 0.1  # ... to within this (a second pass moves 99 % of points by < 0.07 px)
STRAY_PX = 2.0  # row pixels reaching this far past every row's outline are row the rows lost


class RowOutline:
    """The edges of a field's rows as points every SAMPLE_PX, with the outline also drawn in pixels.

    Exact distances come from the edge points; the drawing bounds them cheaply, so that only
    points about as far from a row as asked need an exact look."""

    def __init__(self, rows: list[Row], mask: np.ndarray, row_width_px: float, window_px: float, pad_px: int):
        """``pad_px``: how far past the mask the outline is drawn (the headlands)."""
        mask = np.asarray(mask, bool)
        reach_px = REACH_ROW_WIDTHS * max(row_width_px, 2.0)
        size = max(int(window_px / SAMPLE_PX) | 1, 1)
        h, w = mask.shape
        self._pad = pad_px
        canvas = np.ones((h + 2 * pad_px, w + 2 * pad_px), np.uint8)
        bordered = np.pad(mask, 1)  # rays that leave the image read its off-row border
        self._bordered, self._window_px = bordered, window_px
        edges, owner = [], []
        for k, row in enumerate(rows):
            # The centreline was drawn on to the row's ends; the rounded ends of the outline
            # reach there from half a row width back.
            line = densify(row.points_px, SAMPLE_PX)
            trim = int(round(row_width_px / 2 / SAMPLE_PX))
            if len(line) > 2 * trim + 2:
                line = line[trim : len(line) - trim]
            if len(line) < 2:
                continue
            tangent = np.gradient(line, axis=0)
            tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
            normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
            left, right = (
                median_filter(_extent(bordered, line, sign * normal, reach_px), size=size, mode="nearest")
                for sign in (1.0, -1.0)
            )
            edge = _edge(line, tangent, normal, left, right)
            edges.append(edge)
            owner.append(np.full(len(edge), k))
            cv2.fillPoly(canvas, [np.rint(edge * 8 + self._pad * 8).astype(np.int32)], 0, cv2.LINE_8, 3)
        # Pixel centre to the nearest outline pixel's centre: the edge is half a pixel nearer.
        self.coarse_px = _distance_to_outline(canvas) - 0.5
        stray = _stray_pixels(mask, canvas, self.coarse_px, pad_px)
        if len(stray):
            # Obstacles all the same (a row's end its skeleton lost, a bush): the checks and the
            # ways round must see every row pixel a rover would meet, not only the rows found.
            canvas[stray[:, 1] + pad_px, stray[:, 0] + pad_px] = 0
            self.coarse_px = _distance_to_outline(canvas) - 0.5
            edges.append(_pixel_outline(stray))
            owner.append(np.full(len(edges[-1]), len(rows)))  # after every row: no row's own
        self.edge_px = np.concatenate(edges) if edges else np.zeros((0, 2))
        self._owner = np.concatenate(owner) if owner else np.zeros(0, int)
        self._tree = cKDTree(self.edge_px) if len(self.edge_px) else None
        self._row_trees: dict[int, tuple[cKDTree, np.ndarray] | None] = {}
        self._inside = canvas == 0
        self._inside[[0, -1], :] = self._inside[:, [0, -1]] = False
        self._ringed = np.full((canvas.shape[0] + 2, canvas.shape[1] + 2), np.inf, np.float32)
        self._ringed[1:-1, 1:-1] = self.coarse_px  # with a ring of inf round it: off the drawing
        self.origin_px = np.array([-pad_px, -pad_px], float)  # mask pixel of the drawing's (0, 0)

    def clearance(
        self, points_px: np.ndarray, row: int | None = None, within_px: float = np.inf
    ) -> np.ndarray:
        """Distance (px) from each point to the nearest row edge, negative inside a row; to the
        edge of row ``row`` alone when given. Where only nearer edges matter, ``within_px``: inf
        for points further than that (a nearest-point search that stops there is cheaper)."""
        return self._signed(points_px, row, within_px)[0]

    def coarse_clearance(self, points_px: np.ndarray) -> np.ndarray:
        """``clearance`` as the drawn outline gives it, within RASTER_ERROR_PX: for choosing a
        way rather than checking it; inf off the drawing."""
        # Off the drawing every point reads the ring of inf round it.
        xy = np.rint(np.asarray(points_px, float).reshape(-1, 2) + self._pad).astype(np.intp) + 1
        return self._ringed.ravel()[clipped_flat(xy[:, 0], xy[:, 1], self._ringed.shape)].astype(float)

    def clearance_below(self, points_px: np.ndarray, distance_px: float) -> np.ndarray:
        """``clearance`` where a point is nearer than ``distance_px`` to a row edge, inf where it
        is further: everything ``touches`` and ``least_clearance`` tell up to that distance, from
        one look."""
        points = np.asarray(points_px, float).reshape(-1, 2)
        out = np.full(len(points), np.inf)
        look = self.coarse_clearance(points) < distance_px + RASTER_ERROR_PX
        if look.any():
            out[look] = self.clearance(points[look], within_px=distance_px)
        return out

    def touches(self, points_px: np.ndarray, distance_px: float) -> bool:
        """Whether any point lies closer than ``distance_px`` (> 0) to a row edge: a path that
        surely does is told without an exact look. (Inside a row the drawing reads -0.5 px at any
        depth: how deep a path runs into a row is ``least_clearance``'s to tell.)"""
        points = np.asarray(points_px, float).reshape(-1, 2)
        coarse = self.coarse_clearance(points)
        if np.any(coarse < distance_px - RASTER_ERROR_PX):  # as touches_surely, on the same look-up
            return True
        look = coarse < distance_px + RASTER_ERROR_PX
        return bool(look.any() and np.any(self.clearance(points[look], within_px=distance_px) < distance_px))

    def touches_surely(self, points_px: np.ndarray, distance_px: float) -> bool:
        """Whether the drawn outline alone shows a point closer than ``distance_px`` to a row edge."""
        return bool(np.any(self.coarse_clearance(points_px) < distance_px - RASTER_ERROR_PX))

    def least_clearance(self, points_px: np.ndarray) -> float:
        """The smallest distance from any of the points to a row edge."""
        points = np.asarray(points_px, float).reshape(-1, 2)
        if not len(points):
            return float("inf")
        coarse = self.coarse_clearance(points)
        look = coarse <= coarse.min() + 2 * RASTER_ERROR_PX
        # The point the drawing puts nearest is within RASTER_ERROR_PX of that: so is the least.
        return float(self.clearance(points[look], within_px=coarse.min() + RASTER_ERROR_PX).min())

    def centred(
        self, path_px: np.ndarray, rows: tuple[int, int], max_shift_px: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``path_px`` moved across, point by point, to the middle of the free strip between
        ``rows``: rows of different widths, or a canopy fuller on one side, leave the middle
        between the two centrelines off the middle of the strip. Points that do not lie between
        the two rows (past a row end) stay. And the strip's width across each point of ``path_px``
        as given (the same wherever across the strip the point lies), from the same looks."""
        path = np.asarray(path_px, float).copy()
        moving = np.arange(len(path))
        width = None
        for _ in range(3):  # each pass only for the points the last one still moved
            da, db, toward_a, between, gap = self._across(path[moving], rows)
            if width is None:
                width = gap
            shift = np.clip((da - db) / 2, -max_shift_px, max_shift_px)
            ok = between & np.isfinite(shift) & (da > 0) & (db > 0)  # where the rows touch, no middle
            path[moving[ok]] += shift[ok, None] * toward_a[ok]
            moving = moving[ok & (np.abs(shift) > CENTRED_PX)]
            if not len(moving):
                break
        return path, width

    def free_width(self, points_px: np.ndarray, rows: tuple[int, int]) -> np.ndarray:
        """Width (px) of the free strip between ``rows`` across each point; inf where the point
        does not lie between them (past a row end, out in the headland)."""
        _, _, _, between, gap = self._across(np.asarray(points_px, float).reshape(-1, 2), rows)
        return np.where(between, gap, np.inf)

    def gap_width(self, points_px: np.ndarray, up_to_px: float) -> np.ndarray:
        """Width (px) of the free gap across each point between whichever two rows lie on
        either side of it (a way out between other rows than its lane's); inf where the gap is
        wider than ``up_to_px`` or open on one side."""
        points = np.asarray(points_px, float).reshape(-1, 2)
        width = np.full(len(points), np.inf)
        look = np.flatnonzero(self.coarse_clearance(points) < up_to_px + RASTER_ERROR_PX)
        if not len(look):
            return width
        d, at = self._nearest_edge(points[look], None)
        away = -_unit(at - points[look])
        # The other row: the first point of the drawn outline straight away from the nearest edge.
        t = np.arange(RAY_STEP_PX, up_to_px + RASTER_ERROR_PX, RAY_STEP_PX)
        ray = points[look, None, :] + t[None, :, None] * away[:, None, :]
        hit = self.coarse_clearance(ray.reshape(-1, 2)).reshape(ray.shape[:2]) <= 0
        met = hit.any(axis=1) & (d > 0)
        if met.any():
            first = ray[met, np.argmax(hit[met], axis=1)]
            _, other = self._nearest_edge(first, None)
            width[look[met]] = d[met] + np.linalg.norm(other - points[look[met]], axis=1)
        return width

    def _across(self, points: np.ndarray, rows: tuple[int, int]):
        """Distances to the two rows' edges, the way to the first, whether the point lies between
        them (the two nearest edge points on opposite sides of it), and the gap between the two
        edges across the point."""
        inside = self._inside_a_row(points)  # the same for both rows' looks
        (da, at_a), (db, at_b) = (self._nearest_edge(points, row, inside=inside) for row in rows)
        toward_a, toward_b = _unit(at_a - points), _unit(at_b - points)
        facing = np.sum(toward_a * toward_b, 1)
        # Inside a row both distances read negative (the drawing does not tell whose row). Inside
        # one of the two, both edges lie on one side: the gap is their difference, not their sum.
        gap = np.where((da < 0) & (db < 0) & (facing > 0), np.abs(da - db), da + db)
        # Where the two outlines overlap over free ground (canopies that nearly meet, each outline
        # reaching on into the other row), the gap is the run of free pixels across.
        overlap = np.flatnonzero(gap <= 0)
        if len(overlap):
            run = self._free_run(points[overlap], toward_a[overlap])
            gap[overlap] = np.where(run > 0, run, gap[overlap])
        return da, db, toward_a, facing < -0.7, gap

    def _free_run(self, points: np.ndarray, across: np.ndarray) -> np.ndarray:
        """Length (px, pixel edge to pixel edge) of the run of free pixels through each point
        along its ``across`` direction, up to a row spacing each way; 0 on a row pixel."""
        t = np.arange(0.0, self._window_px + RAY_STEP_PX, RAY_STEP_PX)
        run = np.zeros(len(points))
        for sign in (1.0, -1.0):
            x = np.rint(points[:, 0, None] + sign * t * across[:, 0, None]).astype(np.intp) + 1
            y = np.rint(points[:, 1, None] + sign * t * across[:, 1, None]).astype(np.intp) + 1
            row = self._bordered.ravel()[clipped_flat(x, y, self._bordered.shape)]
            first = np.where(row.any(axis=1), np.argmax(row, axis=1), len(t) - 1)
            run = np.where(first == 0, -np.inf, run + t[first] - RAY_STEP_PX / 2)
        return np.maximum(run, 0.0)

    def kept_off(
        self, path_px: np.ndarray, distance_px: float, below_px: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """``path_px`` with each point that comes closer than ``distance_px`` to a row edge pushed
        straight away from it by what it lacks, where that leaves it no nearer to any other row;
        and ``clearance_below`` of the path returned, up to ``below_px`` (at least ``distance_px``),
        from the same looks."""
        below_px = max(below_px, distance_px)
        path = np.asarray(path_px, float).copy()
        clear = np.full(len(path), np.inf)
        # Only points the drawn outline puts about that near need an exact look.
        look = np.flatnonzero(self.coarse_clearance(path) < below_px + RASTER_ERROR_PX)
        for _ in range(2):
            d, at = self._nearest_edge(path[look], None, below_px)
            clear[look] = d
            near = (d < distance_px) & (d > 0)
            if not near.any():
                break
            d, at, near = d[near], at[near], look[near]
            pushed = path[near] + (distance_px - d + 0.01)[:, None] * _unit(path[near] - at)
            now = self.clearance(pushed, within_px=below_px)
            better = now > d
            path[near[better]] = pushed[better]
            clear[near[better]] = now[better]
            # A point that stayed would stay again: only the points pushed are looked at again.
            look = near[better]
        return path, clear

    def _nearest_edge(
        self,
        points_px: np.ndarray,
        row: int | None,
        within_px: float = np.inf,
        inside: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance to the nearest edge point (of ``row`` alone when given), and that point;
        inf and NaN for a point outside every row further than ``within_px`` from any."""
        d, i, edge = self._signed(points_px, row, within_px, inside)
        at = np.full((len(d), 2), np.nan)
        found = i < len(edge)
        at[found] = edge[i[found]]
        return d, at

    def _signed(
        self, points_px: np.ndarray, row: int | None, within_px: float, inside: np.ndarray | None = None
    ):
        """``_nearest_edge``'s distances, with the index of each nearest point into the edge points
        searched (their count where none is within ``within_px``) and those points. ``inside``:
        ``_inside_a_row`` of the points, where the caller has it already."""
        points = np.asarray(points_px, float).reshape(-1, 2)
        if row is None:
            found = (self._tree, self.edge_px) if self._tree is not None else None
        else:
            if row not in self._row_trees:
                # Rows' points lie in row order: a slice, not a scan of the whole field's.
                lo, hi = np.searchsorted(self._owner, [row, row + 1])
                mine = self.edge_px[lo:hi]
                self._row_trees[row] = (cKDTree(mine), mine) if len(mine) else None
            found = self._row_trees[row]
        if found is None or not len(points):
            return np.full(len(points), np.inf), np.zeros(len(points), int), np.zeros((0, 2))
        tree, edge = found
        d, i = tree.query(points, distance_upper_bound=within_px)
        inside = self._inside_a_row(points) if inside is None else inside
        # Inside a row is nearer than anything outside: its depth is always looked up.
        deep = np.flatnonzero(inside & (i == len(edge)))
        if len(deep):
            d[deep], i[deep] = tree.query(points[deep])
        return np.where(inside, -d, d), i, edge

    def _inside_a_row(self, points: np.ndarray) -> np.ndarray:
        """Whether each point lies on a row, as the drawn outline has it."""
        # The drawing's border is never inside a row: a point off the drawing reads it.
        xy = np.rint(points + self._pad).astype(np.intp)
        return self._inside.ravel()[clipped_flat(xy[:, 0], xy[:, 1], self._inside.shape)]


def _edge(line, tangent, normal, left, right) -> np.ndarray:
    """The closed outline of one row: its left edge, a half circle round the far end, the right
    edge back and a half circle round the near end, points about SAMPLE_PX apart."""
    caps = []
    for end, along, reach in (
        (-1, tangent[-1], (left[-1], right[-1])),
        (0, -tangent[0], (left[0], right[0])),
    ):
        radius = max(max(reach), 0.0)
        n = max(int(np.ceil(np.pi * radius / SAMPLE_PX)), 1)
        side = np.array([-along[1], along[0]])  # left of the way out of the row
        angle = np.linspace(0.0, np.pi, n + 1)[1:-1]
        caps.append(line[end] + radius * (np.cos(angle)[:, None] * side + np.sin(angle)[:, None] * along))
    return np.concatenate(
        [line + left[:, None] * normal, caps[0], (line - right[:, None] * normal)[::-1], caps[1]]
    )


def _distance_to_outline(canvas: np.ndarray) -> np.ndarray:
    """Distance (px, float32) from each pixel centre of ``canvas`` to the nearest 0 pixel's centre.

    OpenCV's exact transform rounds its square roots loosely, and not the same way from one call
    to the next in a long-lived process: a daemon would plan the same mask one way or another (a
    tie between two ways out of a lane, broken by that last bit). The true distance is the root of
    a whole number of px², which its figure gives back exactly (up to 2,048 px, far beyond
    any clearance asked): rooted again, it is the same every time.
    """
    d = cv2.distanceTransform(canvas, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    np.multiply(d, d, out=d)
    np.rint(d, out=d)
    return np.sqrt(d, out=d)


def _stray_pixels(mask: np.ndarray, canvas: np.ndarray, coarse_px: np.ndarray, pad_px: int) -> np.ndarray:
    """(N, 2) x, y of the row pixels outside every drawn outline in pieces that reach STRAY_PX
    or more past it: not a ragged edge the smoothing left out, but row no row accounts for."""
    h, w = mask.shape
    inner = (slice(pad_px, pad_px + h), slice(pad_px, pad_px + w))
    left = mask & (canvas[inner] != 0)
    far = left & (coarse_px[inner] >= STRAY_PX)
    if not far.any():
        return np.zeros((0, 2), int)
    _, piece = cv2.connectedComponents(left.astype(np.uint8), connectivity=8)
    keep = np.isin(piece, np.unique(piece[far]))
    y, x = np.nonzero(keep)
    return np.stack([x, y], 1)


def _pixel_outline(pixels: np.ndarray) -> np.ndarray:
    """Points on the edges of these pixels (corners and mid-sides), for exact distances to them:
    from 2 px away, the nearest of them is within 0.02 px of the nearest point of the pixels."""
    offsets = np.array([(dx, dy) for dx in (-0.5, 0.0, 0.5) for dy in (-0.5, 0.0, 0.5) if dx or dy])
    return np.unique((pixels[:, None, :] + offsets[None]).reshape(-1, 2), axis=0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)


def _extent(bordered: np.ndarray, line: np.ndarray, direction: np.ndarray, reach_px: float) -> np.ndarray:
    """How far (px, to the pixel edge) row pixels run on from each centreline point along
    ``direction``: the row's half width on that side. ``bordered``: the mask with a one-pixel
    border of ground round it."""
    t = np.arange(0.0, reach_px + RAY_STEP_PX, RAY_STEP_PX)
    # Most rays leave the row within its half width: the first half of the samples, then the
    # rest for the rays still on it.
    near = (len(t) + 1) // 2
    gone = _first_off_row(bordered, line, direction, t[:near])
    on = np.flatnonzero(gone < 0)
    if len(on) and near < len(t):
        further = _first_off_row(bordered, line[on], direction[on], t[near:])
        gone[on] = np.where(further < 0, -1, further + near)
    gone = np.where(gone < 0, len(t) - 1, gone)
    return t[gone] - RAY_STEP_PX / 2


def _first_off_row(
    bordered: np.ndarray, line: np.ndarray, direction: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Index into ``t`` of each ray's first sample off the row, -1 where every one is on it. The
    centreline point itself (t = 0) counts as on, even where the skeleton was drawn on past the
    row end."""
    # Samples off the image all read its border: clipped to it, one flat look-up each.
    x = np.rint(line[:, 0, None] + t * direction[:, 0, None]).astype(np.intp) + 1
    y = np.rint(line[:, 1, None] + t * direction[:, 1, None]).astype(np.intp) + 1
    row = bordered.ravel()[clipped_flat(x, y, bordered.shape)]
    row[:, t == 0.0] = True
    return np.where(row.all(axis=1), -1, np.argmin(row, axis=1))
