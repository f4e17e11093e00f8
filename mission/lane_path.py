"""Path helpers: length, samples along it, smoothing and simplifying, its heading at the ends, rows
beside it."""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

THREAD_STEP_PX = 0.25  # a path is looked at for row pixels every quarter pixel, as lane_score does
ROW_COST = 1000.0  # a step over a row pixel costs as much as this many over free ground


def polyline_length(points: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))) if len(points) > 1 else 0.0


def densify(points: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` or less along the polyline, its vertices included."""
    return densify_at(points, step)[0]


def densify_at(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """``densify``, and where each vertex of ``points`` is among the points returned."""
    if len(points) < 2:
        return points, np.arange(len(points))
    points = np.asarray(points, float)
    segment = points[1:] - points[:-1]
    n = np.maximum(np.ceil(np.sqrt((segment * segment).sum(axis=1)) / step).astype(int), 1)
    if len(n) == n.sum():  # dense already (a path the planner made at that step)
        return points, np.arange(len(points))
    which = np.repeat(np.arange(len(segment)), n)
    starts = np.cumsum(n) - n
    fraction = (np.arange(n.sum()) - np.repeat(starts, n)) / np.repeat(n, n)
    dense = np.concatenate([points[which] + fraction[:, None] * segment[which], points[-1:]])
    return dense, np.concatenate([starts, [len(dense) - 1]])


def resample(points: np.ndarray, step: float) -> np.ndarray:
    """Vertices evenly spaced about ``step`` apart along the polyline, both ends kept."""
    if len(points) < 2:
        return points
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    at = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / step)) + 1, 2))
    return np.stack([np.interp(at, s, points[:, d]) for d in (0, 1)], 1)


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


def clipped_flat(x: np.ndarray, y: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Flat indices into an image of ``shape`` (h, w) of the pixels (x, y), each clipped to the
    image: a pixel off it reads the nearest edge pixel (a border the caller keeps empty)."""
    h, w = shape
    return np.minimum(np.maximum(y, 0), h - 1) * w + np.minimum(np.maximum(x, 0), w - 1)


def draw_polyline(
    canvas: np.ndarray, points_px: np.ndarray, value: int, thickness: int = 1, offset: int = 0
) -> None:
    """Draw the polyline through ``points_px``, rounded to pixels and moved by ``offset`` px, onto
    ``canvas``. Only the vertices where it turns are drawn through: a run of equal steps (a skeleton
    chain's straight stretch) gives the same pixels as one segment, and a thick pen rounds every
    vertex it passes at its own cost."""
    line = np.rint(points_px).astype(np.int32) + offset
    keep = np.ones(len(line), bool)
    step = np.diff(line, axis=0)
    keep[1:-1] = np.any(step[1:] != step[:-1], axis=1)
    cv2.polylines(canvas, [line[keep].reshape(-1, 1, 2)], False, value, thickness)


def on_a_row(rows: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Whether each pixel (x, y) is a row pixel of ``rows``; past the mask's edge no row is known."""
    h, w = rows.shape
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    return rows.ravel()[clipped_flat(x, y, rows.shape)] & inside


def row_beside(rows: np.ndarray, origin: np.ndarray, direction: np.ndarray, reach: float) -> bool:
    """Whether a row pixel lies within ``reach`` px of ``origin`` along ``direction``."""
    return bool(rows_beside(rows, origin, np.asarray(direction, float)[None], reach)[0])


def rows_beside(rows: np.ndarray, origin: np.ndarray, directions: np.ndarray, reach: float) -> np.ndarray:
    """``row_beside`` for each of ``directions`` (K, 2) from the one ``origin``."""
    t = np.arange(1.0, reach, 0.5)
    xy = np.rint(origin + t[None, :, None] * directions[:, None, :]).astype(np.intp)
    return on_a_row(rows, xy[..., 0], xy[..., 1]).any(axis=1)


def threaded(rows: np.ndarray, points: np.ndarray, corridor_px: float) -> np.ndarray:
    """The polyline, each stretch of it over row pixels led instead, pixel centre to pixel centre,
    the way beside it (within ``corridor_px``) that runs over the fewest row pixels, where that is
    fewer: where two rows touch but for a pixel-wide gap, the way between them; where they touch,
    across where they touch least."""
    points = np.asarray(points, float)
    dense, own = densify_at(points, THREAD_STEP_PX)
    on_row = _on_rows(rows, dense)
    on_row[[0, -1]] = False  # the ends are where the leg meets the next: they stay
    if not on_row.any():
        return points
    out, done = [], 0
    for first, last in _stretches(on_row, gap=int(2 * corridor_px / THREAD_STEP_PX)):
        a, b = first - 1, last + 1  # free samples either side
        way = _least_row_way(rows, dense[a : b + 1], corridor_px)
        if np.count_nonzero(_on_rows(rows, densify(way, THREAD_STEP_PX))) >= np.count_nonzero(on_row[a:b]):
            continue
        out += [points[(own >= done) & (own < a)], dense[a : a + 1], way, dense[b : b + 1]]
        done = b + 1
    out.append(points[own >= done])
    return np.concatenate(out)


def _on_rows(rows: np.ndarray, points: np.ndarray) -> np.ndarray:
    x, y = np.rint(points).astype(np.intp).T
    return on_a_row(rows, x, y)


def _stretches(on: np.ndarray, gap: int) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in ``on``, runs less than ``gap`` apart joined."""
    idx = np.flatnonzero(on)
    breaks = np.flatnonzero(np.diff(idx) > gap)
    return list(zip(idx[np.r_[0, breaks + 1]], idx[np.r_[breaks, len(idx) - 1]], strict=True))


def _least_row_way(rows: np.ndarray, stretch: np.ndarray, corridor_px: float) -> np.ndarray:
    """Centres of the 8-connected chain of pixels within ``corridor_px`` of the polyline
    ``stretch``, from the pixel under its first point to the one under its last, that runs over
    the fewest row pixels, and of those the shortest."""
    h, w = rows.shape
    reach = int(np.ceil(corridor_px)) + 1
    # The corridor's box, on the mask; and on past its edge as far as the stretch itself goes there
    # (a way out beyond the mask's edge, where rows run to it), on ground no row is known on.
    first, last = np.floor(stretch.min(axis=0)).astype(int), np.ceil(stretch.max(axis=0)).astype(int)
    lo = np.minimum(np.maximum(first - reach, 0), first)
    hi = np.maximum(np.minimum(last + reach + 1, [w, h]), last + 1)
    near = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
    cv2.polylines(near, [np.rint(stretch - lo).astype(np.int32)], False, 1, int(2 * corridor_px) | 1)
    start, goal = (np.rint(stretch[[0, -1]]).astype(int) - lo)[:, ::-1]
    near[tuple(start)] = near[tuple(goal)] = 1
    corridor = near.astype(bool)
    on_row = np.zeros(near.shape, bool)
    (x0, y0), (x1, y1) = np.maximum(lo, 0), np.minimum(hi, [w, h])
    if x1 > x0 and y1 > y0:
        on_row[y0 - lo[1] : y1 - lo[1], x0 - lo[0] : x1 - lo[0]] = rows[y0:y1, x0:x1]
    graph, xy = pixel_graph(corridor, 1.0 + ROW_COST * on_row)
    # A pixel's node: how many corridor pixels come before it in np.nonzero's (row-major) order.
    a, b = (int(np.count_nonzero(corridor.ravel()[: y * corridor.shape[1] + x])) for y, x in (start, goal))
    _, previous = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
    chain = [b]
    while chain[-1] != a:
        chain.append(previous[chain[-1]])
    return xy[chain[::-1]].astype(float) + lo


def pixel_graph(pixels: np.ndarray, cost_per_px: np.ndarray | float = 1.0) -> tuple[csr_matrix, np.ndarray]:
    """The 8-connected graph of the True pixels of ``pixels``, nodes in ``np.nonzero`` order, a
    step costing its length times the mean of its two pixels' ``cost_per_px`` (an image, or one
    figure for all); and each node's (x, y)."""
    ys, xs = np.nonzero(pixels)
    h, w = pixels.shape
    index = np.full((h, w), -1, np.int64)
    index[ys, xs] = np.arange(len(xs))
    cost = np.broadcast_to(np.asarray(cost_per_px), (h, w))[ys, xs]
    src, dst, weight = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ny, nx = ys + dy, xs + dx
        ok = (ny < h) & (nx >= 0) & (nx < w)
        j = np.full(len(xs), -1)
        j[ok] = index[ny[ok], nx[ok]]
        i = np.flatnonzero(j >= 0)
        src.append(i)
        dst.append(j[i])
        weight.append(math.hypot(dx, dy) * (cost[i] + cost[j[i]]) / 2)
    n = len(xs)
    graph = coo_matrix((np.concatenate(weight), (np.concatenate(src), np.concatenate(dst))), shape=(n, n))
    return graph.tocsr(), np.stack([xs, ys], 1)
