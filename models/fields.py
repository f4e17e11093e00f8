"""Synthetic crop fields: occupancy masks of straight and curved rows with ground-truth waypoints.

The recipe follows the ClusterWay generator (``shared/reference/model.md``): n rows at a random
heading inside a field border, rows clipped or shortened, optionally bent into a Bezier curve,
drawn as chains of small discs with holes, then a small zoom-out. Beyond the paper, runs of
neighbouring rows are cut short for the staggered and notched headlands of real fields. Every
random draw comes from one ``numpy.random.Generator`` seeded per field, so a (seed, index) pair
always gives the same field.

Ground truth: for each pair of adjacent rows and each end of the field, the lane entry is the
midpoint between the end of the shorter row and the nearest point of its neighbour. That gives
N = 2(n - 1) waypoints, listed lane by lane as (start side, end side), labels 0 and 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from headland.edge.grid import cell_of

# 4: runs of rows cut short (ragged headlands); 3: lane ends where a row's last step is tiny.
GENERATOR_VERSION = "4"
KINDS = ("straight", "curved", "mixed")


@dataclass(frozen=True)
class FieldConfig:
    """Knobs of the generator; the defaults are the paper's constants except where noted."""

    size: int = 800
    border: int = 40
    rows: tuple[int, int] = (10, 50)
    min_spacing: float = 12.0
    quad_border_prob: float = 0.75
    min_quad_area: float = 0.4 * 720**2
    min_end_distance: float = 10.0
    curve_offset: int = 100
    # Realism knobs (not in the paper). Real hand-drawn rows have ragged ends and some fields bend
    # in an S. Disc radii drawn from 1..1.7 and rounded give rows 3.4 px wide (bench/generate.py),
    # as the dev masks measure (3.1-3.4 px); the paper's 1..2 gives 3.9 px.
    row_radius: tuple[float, float] = (1.0, 1.7)
    end_jitter: float = 2.0
    point_jitter: float = 0.3
    s_curve_prob: float = 0.25
    hole_prob: float = 0.001
    hole_length: tuple[int, int] = (3, 6)
    zoom: tuple[float, float] = (0.9, 1.0)
    # Real headlands are staggered or notched: 16-20% of the lane ends of the real dev masks lie more
    # than 2 row spacings inside the outline (convex hull) of the rows, against 1-3% of fields from
    # the paper's recipe (bench/generate.py, "deep ends"). These three give 15-17%.
    ragged_prob: float = 0.6
    ragged_runs: int = 3  # up to this many runs of neighbouring rows cut short, at each end
    ragged_depth: tuple[float, float] = (0.05, 0.4)  # how far a run is cut in, of the canvas size


@dataclass
class Field:
    """One synthetic field: the mask, the row centrelines and the labelled lane ends."""

    mask: np.ndarray  # bool (H, W), True = crop row
    rows: list[np.ndarray]  # centreline of each row, (M, 2) x, y px, start -> end, before holes
    waypoints: np.ndarray  # (N, 2) x, y px
    labels: np.ndarray  # (N,) 0 = start headland, 1 = end headland
    curved: bool
    spacing: float  # nominal inter-row distance, px
    extra: dict = field(default_factory=dict)


class _Rejected(Exception):
    """The drawn geometry breaks a rule of the recipe; draw again."""


def generate_field(seed: int, index: int = 0, kind: str = "mixed", cfg: FieldConfig = FieldConfig()) -> Field:
    """Generate field number ``index`` of the series ``seed``; deterministic in both."""
    if kind not in KINDS:
        raise ValueError(f"unknown field kind {kind!r}; expected one of {', '.join(KINDS)}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    curved = kind == "curved" or (kind == "mixed" and rng.random() < 0.5)
    for _ in range(1000):
        try:
            return _draw(rng, curved, cfg)
        except _Rejected:
            continue
    raise RuntimeError(f"no valid field after 1000 draws (seed {seed}, index {index})")


def _draw(rng: np.random.Generator, curved: bool, cfg: FieldConfig) -> Field:
    size = cfg.size
    polygon = _field_border(rng, cfg)
    centre = np.array([size / 2, size / 2])
    heading = rng.uniform(0, np.pi)
    along = np.array([np.cos(heading), np.sin(heading)])
    across = np.array([-along[1], along[0]])

    n = int(rng.integers(cfg.rows[0], cfg.rows[1] + 1))
    entry, exit_ = _line_spans(centre[None], across, polygon)[0]
    half_width = min(exit_, -entry)  # from the centre to the nearer border, across the rows
    q_max = 2 * (half_width - 5) / (n - 0.3)
    if q_max <= cfg.min_spacing:
        spacing = cfg.min_spacing
        n = int(2 * (half_width - 5) / spacing + 0.3)
        if n < 2:
            raise _Rejected
    else:
        spacing = rng.uniform(cfg.min_spacing, q_max)
    offsets = (np.arange(n) - (n - 1) / 2) * spacing + rng.uniform(-spacing / 5, spacing / 5, n)

    # Where each row's line enters and leaves the field, in distance along the heading.
    spans = _line_spans(centre + offsets[:, None] * across, along, polygon)
    mode = rng.choice(3, p=[0.3, 0.3, 0.4])
    factor = rng.uniform(0.25, 1.0)
    if mode == 1:  # shortened about their own middle: the headland follows a shrunken border
        mid, half = spans.mean(1), (spans[:, 1] - spans[:, 0]) / 2 * factor
        spans = np.stack([mid - half, mid + half], 1)
    elif mode == 2:  # clipped: a straight headland across the rows
        spans = np.clip(spans, -factor * 400, factor * 400)
    spans = spans + rng.uniform(-cfg.end_jitter, cfg.end_jitter, spans.shape)
    if np.any(spans[:, 1] - spans[:, 0] < 4 * cfg.min_end_distance):
        raise _Rejected

    starts = centre + offsets[:, None] * across + spans[:, :1] * along
    ends = centre + offsets[:, None] * across + spans[:, 1:] * along
    for side in (starts, ends):
        if np.min(np.linalg.norm(np.diff(side, axis=0), axis=1)) < cfg.min_end_distance:
            raise _Rejected

    rows = _bent_rows(rng, starts, ends, polygon, cfg) if curved else None
    if rows is None:
        curved = False
        rows = _resample(np.stack([starts, ends], axis=1))

    if curved and not _rows_keep_apart(rows, 0.5 * spacing):
        raise _Rejected  # bent rows of unequal length can close in on, or cross, their neighbour
    if rng.random() < cfg.ragged_prob:
        rows = _cut_short(rng, rows, cfg)
    zoom = rng.uniform(*cfg.zoom)
    shift = rng.uniform(0, (1 - zoom) * size, 2)
    rows = [r * zoom + shift for r in rows]
    rows = [r + rng.normal(0, cfg.point_jitter, r.shape) for r in rows]
    waypoints, labels = lane_ends(rows)
    if not np.all((waypoints >= 0) & (waypoints < size - 0.5)):
        raise _Rejected
    if len(np.unique(cell_of(waypoints), axis=0)) < len(waypoints):  # one waypoint per grid cell
        raise _Rejected
    mask = _rasterise(rng, rows, cfg)
    return Field(mask, rows, waypoints, labels, curved, spacing * zoom)


def lane_ends(rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth waypoints of rows ordered across the field, each running start -> end.

    At each end of a lane the shorter of its two rows decides where the lane begins: the waypoint
    is the midpoint between that row's end and the nearest point of the other row.
    """
    n = len(rows)
    length = np.array([len(r) for r in rows])
    stack = np.full((n, length.max(), 2), np.inf)  # all rows at once; padding is never the nearest
    for padded, row in zip(stack, rows, strict=True):
        padded[: len(row)] = row
    firsts, lasts = stack[:, 0], stack[np.arange(n), length - 1]
    left, right = np.arange(n - 1), np.arange(1, n)  # the two rows of each lane

    per_side = []
    for ends in (firsts, lasts):
        nearest = _nearest_indices(stack[right], ends[left])
        on_right = stack[right, nearest]
        # The neighbour stops first when its nearest point is its end; within 2 px, because the
        # last resampled step can be a fraction of a pixel and the point jitter reorders it.
        to_end = np.minimum(
            np.linalg.norm(on_right - firsts[right], axis=1), np.linalg.norm(on_right - lasts[right], axis=1)
        )
        stops_first = to_end <= 2
        inner, other = np.where(stops_first, right, left), np.where(stops_first, left, right)
        nearest = _nearest_indices(stack[other], ends[inner])
        per_side.append((ends[inner] + stack[other, nearest]) / 2)
    waypoints = np.stack(per_side, axis=1).reshape(-1, 2)  # lane by lane: start side, end side
    return waypoints, np.tile(np.array([0, 1], dtype=np.int64), n - 1)


def _nearest_indices(polylines: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Index of the point of each (padded) polyline nearest to the matching point."""
    offset = polylines - points[:, None]
    return np.argmin(offset[..., 0] ** 2 + offset[..., 1] ** 2, axis=1)


def _field_border(rng: np.random.Generator, cfg: FieldConfig) -> np.ndarray:
    lo, hi = cfg.border, cfg.size - cfg.border
    frame = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], dtype=float)
    if rng.random() >= cfg.quad_border_prob:
        return frame
    while True:  # one vertex on each side of the frame, big enough to hold a field
        u = rng.uniform(lo, hi, 4)
        quad = np.array([[u[0], lo], [hi, u[1]], [u[2], hi], [lo, u[3]]])
        if cv2.contourArea(quad.astype(np.float32)) > cfg.min_quad_area:
            return quad


def _line_spans(origins: np.ndarray, direction: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(entry, exit) distances of each line origins[i] + s*direction through a convex polygon."""
    edge = np.roll(polygon, -1, axis=0) - polygon
    rel = polygon[None] - origins[:, None]  # (lines, edges, 2)
    denom = direction[0] * edge[:, 1] - direction[1] * edge[:, 0]
    crossing = np.abs(denom) >= 1e-12  # edges parallel to the lines never cross them
    denom = np.where(crossing, denom, 1.0)
    s = (rel[..., 0] * edge[:, 1] - rel[..., 1] * edge[:, 0]) / denom
    u = (rel[..., 0] * direction[1] - rel[..., 1] * direction[0]) / denom
    hit = crossing & (u >= -1e-9) & (u <= 1 + 1e-9)
    if np.any(hit.sum(axis=1) < 2):
        raise _Rejected
    return np.stack([np.where(hit, s, np.inf).min(axis=1), np.where(hit, s, -np.inf).max(axis=1)], axis=1)


def _bent_rows(rng, starts, ends, polygon, cfg: FieldConfig) -> list[np.ndarray] | None:
    """Bezier rows sharing one control offset; None when 100 draws all leave the field."""
    t = np.linspace(0, 1, 64)[:, None]
    s, e = starts[:, None], ends[:, None]  # (rows, 1, 2) against t (64, 1): all rows at once
    s_curve = rng.random() < cfg.s_curve_prob
    for _ in range(100):
        offset = rng.integers(-cfg.curve_offset, cfg.curve_offset + 1, 2).astype(float)
        if s_curve:  # cubic with opposite offsets: the S bends real fields show
            c1, c2 = s + (e - s) / 3 + offset, s + 2 * (e - s) / 3 - offset
            curves = (1 - t) ** 3 * s + 3 * t * (1 - t) ** 2 * c1 + 3 * t**2 * (1 - t) * c2 + t**3 * e
        else:
            c = (s + e) / 2 + offset
            curves = (1 - t) ** 2 * s + 2 * t * (1 - t) * c + t**2 * e
        if _inside_convex(curves.reshape(-1, 2), polygon, margin=cfg.end_jitter + 1):
            return _resample(curves)
    return None


def _inside_convex(points: np.ndarray, polygon: np.ndarray, margin: float) -> bool:
    """Whether all points lie inside the convex polygon (either winding), up to ``margin`` px."""
    nxt = np.roll(polygon, -1, axis=0)
    winding = np.sign(np.sum(polygon[:, 0] * nxt[:, 1] - nxt[:, 0] * polygon[:, 1]))
    edges = nxt - polygon
    rel = points[:, None, :] - polygon[None]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    inward_distance = winding * cross / np.linalg.norm(edges, axis=1)
    return bool(np.all(inward_distance >= -margin))


def _cut_short(rng: np.random.Generator, rows: list[np.ndarray], cfg: FieldConfig) -> list[np.ndarray]:
    """Runs of neighbouring rows cut short at one end by the same depth: staggered headlands and
    notched outlines (a corner left out, a missing block of vines), as real fields have them."""
    n = len(rows)
    cut = np.zeros((n, 2), int)  # points removed at the start and at the end of each row
    for side in (0, 1):
        for _ in range(rng.integers(0, cfg.ragged_runs + 1)):
            first, count = rng.integers(0, n), rng.integers(1, max(n // 2, 1) + 1)
            depth = int(rng.uniform(*cfg.ragged_depth) * cfg.size)  # points are 1 px apart
            cut[first : first + count, side] = np.maximum(cut[first : first + count, side], depth)
    kept = []
    for row, (start, end) in zip(rows, cut, strict=True):
        if len(row) - start - end < 2 * cfg.min_end_distance:  # too little left: leave it whole
            start, end = 0, 0
        kept.append(row[start : len(row) - end])
    return kept


def _rows_keep_apart(rows: list[np.ndarray], min_gap: float) -> bool:
    """Whether every pair of neighbouring rows stays at least ``min_gap`` px apart (every 3rd point).

    Neighbours alternate in parity, so one search of the even rows' points among the odd rows'
    answers for all pairs at once: a close point in a neighbouring row fails the field, none at all
    passes it. Only where the closest is a row further off (rows that cross) is each pair looked at.
    """
    points = [r[::3] for r in rows]
    row_of = np.repeat(np.arange(len(rows)), [len(p) for p in points])
    points = np.concatenate(points)
    odd = row_of % 2 == 1
    tree = cKDTree(points[odd], balanced_tree=False, compact_nodes=False)  # quicker to build
    distance, hit = tree.query(points[~odd], distance_upper_bound=min_gap)
    close = distance < min_gap
    apart = np.abs(row_of[~odd][close] - row_of[odd][hit[close]])
    if np.any(apart == 1):
        return False
    if not np.any(close):
        return True
    pairs = zip(rows[:-1], rows[1:], strict=True)
    return all(cKDTree(b[::3]).query(a[::3])[0].min() >= min_gap for a, b in pairs)


def _resample(polylines: np.ndarray, step: float = 1.0) -> list[np.ndarray]:
    """Points every ``step`` px along each polyline of a (rows, points, 2) stack, ends included."""
    seg = np.linalg.norm(np.diff(polylines, axis=1), axis=2)
    arcs = np.concatenate([np.zeros((len(polylines), 1)), np.cumsum(seg, axis=1)], axis=1)
    rows = []
    for line, arc in zip(polylines, arcs, strict=True):
        s = np.linspace(0, arc[-1], max(int(np.ceil(arc[-1] / step)) + 1, 2))
        rows.append(np.stack([np.interp(s, arc, line[:, 0]), np.interp(s, arc, line[:, 1])], 1))
    return rows


def _rasterise(rng: np.random.Generator, rows: list[np.ndarray], cfg: FieldConfig) -> np.ndarray:
    """Draw every row as a chain of discs, one dilation per disc radius (fast: no per-disc calls)."""
    alive = np.ones(sum(len(r) for r in rows), bool)
    start = 0
    for r in rows:  # holes: a few points at a time, never running on into the next row
        end = start + len(r)
        for i in start + np.flatnonzero(rng.random(len(r)) < cfg.hole_prob):
            length = rng.integers(cfg.hole_length[0], cfg.hole_length[1] + 1)
            alive[i : min(i + length, end)] = False
        start = end
    points = np.concatenate(rows)[alive]
    radii = np.rint(rng.uniform(*cfg.row_radius, len(points))).astype(int)
    xy = np.rint(points).astype(int)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < cfg.size) & (xy[:, 1] >= 0) & (xy[:, 1] < cfg.size)
    pixel = xy[:, 1] * cfg.size + xy[:, 0]
    mask = np.zeros((cfg.size, cfg.size), np.uint8)
    for radius in np.unique(radii):
        centres = np.zeros_like(mask)
        centres.ravel()[pixel[inside & (radii == radius)]] = 1
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        mask |= cv2.dilate(centres, disc)
    return mask.view(bool)
