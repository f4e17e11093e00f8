"""Rows -> lanes: the free strip between every two neighbouring rows, from headland to headland.

A lane is where two rows run side by side. From every row, rays go square to the row on both
sides; the first other row a ray meets is the neighbour on that side there. A stretch of a row
that sees the same neighbour is a lane, seen from both of its rows; its path is the middle between
the two centrelines, and it ends where the shorter row ends (or the two part). Lanes are then
ordered across the field by walking from row to neighbouring row, and turned so that neighbours
start on the same headland. The network's waypoints say which headland is which: each lane end
takes the label of the waypoint nearest it; ends that no waypoint marks are reported as inferred.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from headland.mission.lane_path import (
    clipped_flat,
    draw_polyline,
    end_direction,
    polyline_length,
    row_beside,
    rows_beside,
)
from headland.mission.rows import STEP_PX, Row, find_rows, row_pieces

RAY_STEP_PX = 1.0  # rows are drawn 3 px thick for the rays: a step of one cannot pass over one
NEAR_PX = (16.0, 40.0)  # rays look this far first, then this far
SAMPLE_EVERY = 2  # rays from every second centreline vertex (STEP_PX apart): about 4 px
REACH_SPACINGS = 6.0  # a neighbour further than this across is another block, not a lane
MIN_LANE_SPACINGS = 1.5  # shorter stretches side by side are row ends passing, not lanes ...
SHORT_LANE_SPACINGS = 0.75  # ... unless waypoints mark both ends of one at least this long
HOLE_SAMPLES = 3  # stretches of a row's view at most this many rays apart are next to each other
BLIND_SPACINGS = 4.0  # how long a lane may be wider than the reach and still be the same lane
RAYS_AT_ONCE = 1 << 15  # rays cast together, at most (their samples' memory)
MAX_SPACING_PX = 100.0  # rows further apart are blocks of a field, not its row spacing
SPACING_PIECES = 400  # the spacing is measured from this many of the longest row pieces at most
MARK_SPACINGS = 1.0  # a waypoint marks a lane end within this many spacings of it
STRIP_SPACINGS = 30.0  # longest free strip between two rows from a lane's end out to a headland
AT_END_SPACINGS = 0.25  # a waypoint this near a lane's end stands at it: the end is where the rows say
AHEAD_SPACINGS = (1.0, 3.0)  # one this far ahead of a lane's end, in its strip, draws it on
STRIP_HALF_SPACINGS = 0.4  # ... within this far of the lane's line: its strip, off the rows
FLANK_SPACINGS = 0.6  # ... and on as far as rows stand within this far on both sides


@dataclass(frozen=True)
class Lane:
    """The free strip between two neighbouring rows, from its headland-0 end to its headland-1 end."""

    index: int  # position across the field, 0 = one side of the field
    path_px: np.ndarray  # (N, 2) x, y down the middle, from the headland-0 end to the headland-1 end
    rows: tuple[int, int]  # the two rows it lies between

    @property
    def start_px(self) -> np.ndarray:
        return self.path_px[0]

    @property
    def end_px(self) -> np.ndarray:
        return self.path_px[-1]


@dataclass(frozen=True)
class LanePairing:
    lanes: list[Lane]
    unpaired_px: np.ndarray  # (M, 2) waypoints at a row end that mark no lane end: a lane not found
    spacing_px: float  # median distance between neighbouring rows
    completed: int = 0  # lanes with an end that no waypoint marks
    inferred_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # those ends
    rows: list[Row] = field(default_factory=list)  # the rows the lanes lie between (Lane.rows)
    stray_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # waypoints near no row end
    row_width_px: float = 0.0  # mean width of a row


@dataclass(frozen=True)
class FieldRows:
    """What the pixels alone tell of a field's lanes, before any waypoint: its rows, and the
    stretches between neighbouring rows (as ((row a, row b), middle path)). Found from the mask
    only, so the planner finds it while the network runs."""

    rows: list[Row]
    spacing_px: float  # median distance between neighbouring rows; NaN: no rows side by side
    row_width_px: float  # mean width of a row
    lane_paths: list[tuple[tuple[int, int], np.ndarray]]  # every lane, seen from both of its rows
    short_paths: list[tuple[tuple[int, int], np.ndarray]]  # too short to be a lane by length alone


def field_rows(mask: np.ndarray) -> FieldRows:
    """The rows of ``mask`` (bool, True = crop row) and the lanes between them, unnamed."""
    mask = np.asarray(mask, bool)
    pieces = row_pieces(mask)
    spacing = _spacing(find_rows(pieces, spacing_px=0.0), mask.shape)  # no gap bridged yet
    if not np.isfinite(spacing):
        return FieldRows([], spacing, pieces.width_px, [], [])
    rows = find_rows(pieces, spacing)
    paths, short = _lane_paths(rows, mask.shape, spacing)
    return FieldRows(rows, spacing, pieces.width_px, paths, short)


def find_lanes(
    mask: np.ndarray, xy: np.ndarray, labels: np.ndarray, found: FieldRows | None = None
) -> LanePairing:
    """Lanes of ``mask`` (bool, True = crop row), their headlands named by the waypoints;
    ``found``: ``field_rows(mask)``, when already known."""
    mask = np.asarray(mask, bool)
    xy = np.asarray(xy, float).reshape(-1, 2)
    found = field_rows(mask) if found is None else found
    rows, spacing = found.rows, found.spacing_px
    if not np.isfinite(spacing):
        return LanePairing([], xy, spacing)
    labels = np.asarray(labels)
    paths = found.lane_paths + _marked_at_both_ends(found.short_paths, found.lane_paths, xy, labels)
    lanes = _drawn_on_to_waypoints(_ordered(paths), xy, mask, spacing)
    pairing = _named_by_waypoints(lanes, xy, labels, spacing)
    # A waypoint that marks no lane end but stands at the mouth of a free strip between rows that
    # leads to no lane points at a lane the rows did not give; anywhere else it is a false detection.
    paths = cKDTree(np.concatenate([lane.path_px for lane in pairing.lanes])) if pairing.lanes else None
    lane_ends = (
        cKDTree([e for lane in pairing.lanes for e in (lane.start_px, lane.end_px)])
        if pairing.lanes
        else None
    )
    near = np.array(
        [_marks_a_lane_not_found(mask, q, rows, paths, lane_ends, spacing) for q in pairing.unpaired_px], bool
    )
    return replace(
        pairing,
        unpaired_px=pairing.unpaired_px[near],
        stray_px=pairing.unpaired_px[~near],
        rows=rows,
        row_width_px=found.row_width_px,
    )


def _marks_a_lane_not_found(
    mask, point: np.ndarray, rows: list[Row], lanes: cKDTree | None, lane_ends: cKDTree | None, spacing: float
) -> bool:
    """Whether ``point`` stands at the mouth of a free strip between rows that leads to no lane:
    within a spacing of a row end, and from there on into the field along that row the ground is
    free with rows on both sides, no lane's path comes near, and no lane begins further along the
    strip. (A detection at the end of the longer of two rows marks the lane that begins further in,
    at the shorter row's end, or at the end of a short row deep inside the field.)"""
    ends = [(row.points_px, row.points_px[0], row.points_px[min(3, len(row.points_px) - 1)]) for row in rows]
    ends += [
        (row.points_px[::-1], row.points_px[-1], row.points_px[max(-4, -len(row.points_px))]) for row in rows
    ]
    line, end, inner = min(ends, key=lambda e: float(np.linalg.norm(e[1] - point)))
    if np.linalg.norm(end - point) > MARK_SPACINGS * spacing:
        return False
    inward = (inner - end) / max(float(np.linalg.norm(inner - end)), 1e-9)
    across = np.array([-inward[1], inward[0]])
    h, w = mask.shape
    for t in np.linspace(0.5, 3.0, 6) * spacing:
        p = point + t * inward
        x, y = np.rint(p).astype(int)
        if not (0 <= x < w and 0 <= y < h) or mask[y, x]:
            return False
        # A lane is about a spacing wide: rows on both sides within three quarters of one.
        if not (row_beside(mask, p, across, 0.75 * spacing) and row_beside(mask, p, -across, 0.75 * spacing)):
            return False
        if lanes is not None and lanes.query(p)[0] < spacing / 2:
            return False
    return lane_ends is None or not _leads_to_a_lane(mask, line, point, lane_ends, spacing)


def _leads_to_a_lane(mask, line: np.ndarray, point: np.ndarray, lane_ends: cKDTree, spacing: float) -> bool:
    """Whether the free strip along ``line`` (a row's centreline from the end nearest ``point``
    inward), on ``point``'s side of it, reaches a lane's end before it meets a row or runs on
    STRIP_SPACINGS."""
    tangent = np.gradient(line, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    side = 1.0 if float((point - line[0]) @ normal[0]) >= 0 else -1.0
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    at = np.searchsorted(along, np.arange(0.0, min(along[-1], STRIP_SPACINGS * spacing), spacing / 2))
    h, w = mask.shape
    for q in line[at] + side * spacing / 2 * normal[at]:
        x, y = np.rint(q).astype(int)
        if not (0 <= x < w and 0 <= y < h) or mask[y, x]:
            return False
        if lane_ends.query(q)[0] < spacing / 2:  # in this strip, not the next one
            return True
    return False


def _spacing(pieces: list[Row], shape) -> float:
    """Median distance between neighbouring rows, from rays square to the rows' pieces."""
    if len(pieces) < 2:
        return float("nan")
    # The median needs no ray from every scrap of a big field: rays from its longest pieces.
    longest = sorted(range(len(pieces)), key=lambda k: -len(pieces[k].points_px))[:SPACING_PIECES]
    hits = _neighbours(pieces, shape, reach_px=MAX_SPACING_PX, every=4, sources=sorted(longest))
    d = np.concatenate([h[1][(h[0] >= 0) & np.isfinite(h[1])] for side in hits for h in side])
    return float(np.median(d)) if len(d) else float("nan")


def _normals(points: np.ndarray) -> np.ndarray:
    """Unit normals of a centreline, the tangent taken over four vertices: a row's end vertex is
    a pixel of the mask and a one-step tangent there can be 45 degrees off."""
    i = np.arange(len(points))
    tangent = points[np.minimum(i + 2, len(points) - 1)] - points[np.maximum(i - 2, 0)]
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    return np.stack([-tangent[:, 1], tangent[:, 0]], 1)


def _samples(row: Row, every: int) -> np.ndarray:
    """Indices of the centreline vertices rays leave from: every ``every``-th and the last."""
    n = len(row.points_px)
    return np.unique(np.concatenate([np.arange(0, n, every), [n - 1]]))


def _neighbours(rows: list[Row], shape, reach_px: float, every: int = SAMPLE_EVERY, sources=None):
    """Per row (of ``sources``, default all), per side (+normal, -normal): the neighbour row met by
    each ray (-1: none), the distance to that row's centreline (inf where the ray has passed that
    row's end and glances off its tip) and the nearest point of it."""
    h, w = shape
    ids = np.zeros((h + 2, w + 2), np.int32)  # a border of no row round the image, for rays off it
    for k, row in enumerate(rows):
        draw_polyline(ids, row.points_px, k + 1, 3, offset=1)
    ids[[0, -1], :] = ids[:, [0, -1]] = 0  # what a row drew past the image is not seen there
    sources = list(range(len(rows)) if sources is None else sources)
    if not sources:
        return []
    # The rays of every row at once, each knowing its own row (drawn as 1 + its index).
    at = [_samples(rows[k], every) for k in sources]
    origin = np.concatenate([rows[k].points_px[a] for k, a in zip(sources, at, strict=True)])
    normal = np.concatenate([_normals(rows[k].points_px)[a] for k, a in zip(sources, at, strict=True)])
    own = np.concatenate([np.full(len(a), k + 1) for k, a in zip(sources, at, strict=True)])
    split = np.cumsum([len(a) for a in at])[:-1]
    trees: dict[int, cKDTree] = {}
    sides = []
    for sign in (1.0, -1.0):
        # Most rays meet a row within a few row spacings; only the others go on, stage by stage
        # (each on from where the last stopped, on the same steps), to the reach.
        neighbour = np.full(len(origin), -1)
        start = 1.0
        for stop in (*(s for s in NEAR_PX if s < reach_px), reach_px):
            far = np.flatnonzero(neighbour < 0)
            if not len(far):
                break
            for chunk in np.array_split(far, max(1, len(far) // RAYS_AT_ONCE)):  # bounded memory
                neighbour[chunk] = _first_row_met(
                    ids, origin[chunk], sign * normal[chunk], own[chunk], start, stop
                )
            start = stop
        distance = np.full(len(origin), np.inf)
        across = np.zeros((len(origin), 2))
        met = np.flatnonzero(neighbour >= 0)
        met = met[np.argsort(neighbour[met], kind="stable")]
        for mine in np.split(met, np.flatnonzero(np.diff(neighbour[met])) + 1) if len(met) else []:
            j = int(neighbour[mine[0]])
            if j not in trees:
                trees[j] = cKDTree(rows[j].points_px)
            d, nearest = trees[j].query(origin[mine])
            distance[mine] = np.where(_beyond_ends(rows[j], origin[mine], nearest), np.inf, d)
            across[mine] = rows[j].points_px[nearest]
        sides.append((np.split(neighbour, split), np.split(distance, split), np.split(across, split)))
    return [[tuple(part[i] for part in side) for side in sides] for i in range(len(sources))]


def _first_row_met(
    ids: np.ndarray, origin, direction, own: np.ndarray, start_px: float, stop_px: float
) -> np.ndarray:
    """Index of the first row other than its ray's ``own`` (ids drawn 1-based, with a border of 0
    round the image) that each ray from ``origin`` along ``direction`` meets between ``start_px``
    and ``stop_px``; -1 for none."""
    t = np.arange(start_px, stop_px, RAY_STEP_PX)
    # Samples off the image read the border: clipped to it, one flat look-up each.
    x = np.rint(origin[:, 0, None] + t * direction[:, 0, None]).astype(np.intp) + 1
    y = np.rint(origin[:, 1, None] + t * direction[:, 1, None]).astype(np.intp) + 1
    seen = ids.ravel()[clipped_flat(x, y, ids.shape)]
    other = (seen > 0) & (seen != own[:, None])
    first = np.argmax(other, axis=1)
    rows = np.arange(len(origin))
    return np.where(other[rows, first], seen[rows, first] - 1, -1)


def _beyond_ends(row: Row, points: np.ndarray, nearest: np.ndarray) -> np.ndarray:
    """Which points lie beyond either end of ``row``: nearest to that end's vertex (``nearest``:
    each point's nearest vertex) and past the line square to the row there. (A row whose end
    hooks round has that line across the next row: beside the hook is not beyond it.)"""
    line = row.points_px
    back = min(3, len(line) - 1)
    out = np.zeros(len(points), bool)
    for end, inner, at in ((line[0], line[back], 0), (line[-1], line[-1 - back], len(line) - 1)):
        outward = (end - inner) / max(float(np.linalg.norm(end - inner)), 1e-9)
        out |= (nearest == at) & ((points - end) @ outward > 0)
    return out


def _runs(neighbour: np.ndarray, blind: int) -> list[tuple[int, int, int]]:
    """(neighbour, first, last) sample index of each stretch seeing one neighbour. Closed over:
    up to ``blind`` rays that meet no row (a lane wider than the reach there). A ray that meets
    another row ends the stretch, so a stray piece in a lane splits this row's view of it; the
    other row's view, merged with it in ``_lane_paths``, keeps the lane whole."""
    seeing = np.flatnonzero(neighbour >= 0)
    if not len(seeing):
        return []
    met = neighbour[seeing]
    # A stretch starts at its first ray, and again wherever the neighbour changes or more than
    # ``blind`` rays in a row see none.
    starts = np.flatnonzero(np.concatenate([[True], (met[1:] != met[:-1]) | (np.diff(seeing) - 1 > blind)]))
    ends = np.concatenate([starts[1:], [len(seeing)]]) - 1
    return [(int(met[a]), int(seeing[a]), int(seeing[b])) for a, b in zip(starts, ends, strict=True)]


def _lane_paths(rows: list[Row], shape, spacing: float):
    """((row a, row b), middle path) of every lane, seen from both of its rows; and of the
    stretches between two rows too short to be a lane by their length alone."""
    hits = _neighbours(rows, shape, REACH_SPACINGS * spacing)
    blind = int(np.ceil(BLIND_SPACINGS * spacing / (SAMPLE_EVERY * STEP_PX)))
    seen: dict[tuple[int, int, bool], list[np.ndarray]] = {}  # (row a, row b, long enough): views
    specks = {k for k, row in enumerate(rows) if row.length_px < spacing}  # a vine or two, a bush
    for k, row in enumerate(rows):
        at = _samples(row, SAMPLE_EVERY)
        for neighbour, distance, across in hits[k]:
            runs = _runs(neighbour, blind)
            for i, (j, first, last) in enumerate(runs):
                idx = np.arange(first, last + 1)
                idx = idx[(neighbour[idx] == j) & np.isfinite(distance[idx])]
                if len(idx) < 2 or _continues_past_rows(runs, i, distance, specks):
                    continue
                middle = (row.points_px[at[idx]] + across[idx]) / 2
                length = polyline_length(middle)
                if length >= SHORT_LANE_SPACINGS * spacing:
                    long = length >= MIN_LANE_SPACINGS * spacing
                    seen.setdefault((min(k, j), max(k, j), long), []).append(middle)
    lanes, short = [], []
    for (a, b, long), views in seen.items():
        if not long and (a, b, True) in seen:
            continue  # the short view of a lane: its end
        views.sort(key=polyline_length, reverse=True)
        main = views[0]
        # The other row's view of the same stretch: it reaches the shorter row's end exactly.
        others = [v for v in views[1:] if _overlaps(main, v, spacing)]
        if not others:
            continue  # seen from one row only: a ray glancing off a row end
        (lanes if long else short).append(((a, b), _merge(main, others)))
    return lanes, short


def _marked_at_both_ends(short, lanes, xy: np.ndarray, labels: np.ndarray) -> list:
    """The short stretches between two rows (a short end row's lane) with a waypoint of each
    headland at its two ends, nearer to them than to any lane's: the detector says it is a lane."""
    if not len(xy):
        return []
    lane_ends = np.array([p[[0, -1]] for _, p in lanes]).reshape(-1, 2)
    taken = cKDTree(lane_ends).query(xy)[0] if len(lane_ends) else np.full(len(xy), np.inf)
    found = []
    for pair, path in short:
        radius = polyline_length(path) / 2
        marks = []
        for end in (path[0], path[-1]):
            d = np.linalg.norm(xy - end, axis=1)
            marks.append({int(labels[i]) for i in np.flatnonzero((d < radius) & (d < taken))})
        if len(marks[0]) == len(marks[1]) == 1 and marks[0] != marks[1]:
            found.append((pair, path))
    return found


def _continues_past_rows(runs, i: int, distance: np.ndarray, specks: set[int]) -> bool:
    """Whether stretch ``i`` of a row's view begins or ends where a nearer row takes over: the
    strip beyond the end of rows that stood between (a notch, a staggered headland) is headland,
    not a lane of its own. A lane ends where its shorter row ends and the ray then meets nothing
    nearer, or only one of ``specks`` (rows shorter than a spacing: a vine left beyond a gap at a
    row end, a bush at the mouth of the lane)."""
    j, first, last = runs[i]
    here = distance[first : last + 1]
    here = here[np.isfinite(here)]
    if not len(here):
        return False
    for k in (i - 1, i + 1):
        if not 0 <= k < len(runs) or runs[k][0] == j or runs[k][0] in specks:
            continue
        _, b_first, b_last = runs[k]
        if (first - b_last if k < i else b_first - last) > HOLE_SAMPLES + 1:
            continue
        theirs = distance[b_first : b_last + 1]
        theirs = theirs[np.isfinite(theirs)]
        if not len(theirs):
            continue
        near, mine = (theirs[-1], here[0]) if k < i else (theirs[0], here[-1])
        if near < 0.75 * mine:
            return True
    return False


def _overlaps(main: np.ndarray, other: np.ndarray, spacing: float) -> bool:
    return bool(np.median(cKDTree(main).query(other)[0]) < spacing / 2)


def _merge(main: np.ndarray, others: list[np.ndarray]) -> np.ndarray:
    """The middles seen from both rows, ordered along ``main``."""
    points = np.concatenate([main, *others])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(main, axis=0), axis=1))])
    tangent = np.gradient(main, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    near = cKDTree(main).query(points)[1]
    along = s[near] + np.sum((points - main[near]) * tangent[near], axis=1)
    return points[np.argsort(along, kind="stable")]


def _ordered(paths: list[tuple[tuple[int, int], np.ndarray]]) -> list[Lane]:
    """Lanes numbered across the field, neighbours turned to start on the same headland.

    Rows and lanes form a graph (a lane joins its two rows); walking it depth first from an
    outermost row lists the rows across the field, block after block."""
    if not paths:
        return []
    graph: dict[int, list[int]] = {}
    for (a, b), _ in paths:
        graph.setdefault(a, []).append(b)
        graph.setdefault(b, []).append(a)
    position: dict[int, int] = {}
    for start in sorted(graph, key=lambda r: (len(graph[r]), r)):
        if start in position:
            continue
        stack = [start]
        while stack:
            r = stack.pop()
            if r in position:
                continue
            position[r] = len(position)
            stack += sorted((n for n in graph[r] if n not in position), reverse=True)
    paths = sorted(
        paths,
        key=lambda p: (min(position[p[0][0]], position[p[0][1]]), max(position[p[0][0]], position[p[0][1]])),
    )
    lanes, previous = [], None
    for k, (pair, path) in enumerate(paths):
        if previous is not None:
            same = np.linalg.norm(path[0] - previous[0]) + np.linalg.norm(path[-1] - previous[-1])
            flipped = np.linalg.norm(path[0] - previous[-1]) + np.linalg.norm(path[-1] - previous[0])
            if flipped < same:
                path = path[::-1]
        lanes.append(Lane(k, path, pair))
        previous = path
    return lanes


def _drawn_on_to_waypoints(lanes: list[Lane], xy: np.ndarray, mask: np.ndarray, spacing: float) -> list[Lane]:
    """Each lane end that no waypoint marks drawn on, straight, towards a waypoint that stands
    more than a spacing ahead of it in its strip and marks no other lane end, as far as rows still
    stand on both sides: where rows break up towards their ends (thin canopies, dead vines), the
    rows found end short of where the drawn rows do, and the waypoint marks where the lane does.
    (Nearer, the rows found are trusted: the network's waypoints stray by up to a spacing.)"""
    if not lanes or not len(xy):
        return lanes
    gap = int(np.ceil(spacing / 2))  # samples (1 px) along a row that may miss it: a vine or two
    near = AT_END_SPACINGS * spacing
    # Rows about half a spacing off on both sides: one lane's strip, not the wider one beyond a
    # short row's end, where two lanes' strips run together.
    flank = FLANK_SPACINGS * spacing
    ends = np.array([[lane.start_px, lane.end_px] for lane in lanes]).reshape(-1, 2)
    # A waypoint this near a lane end marks that end where it is, and draws no other lane on.
    marking = cKDTree(ends).query(xy)[0] <= near
    marked = cKDTree(xy).query(ends)[0] <= near
    drawn = []
    for k, lane in enumerate(lanes):
        path = lane.path_px
        for at_start in (True, False):
            if marked[2 * k + (0 if at_start else 1)]:
                continue
            end = path[0] if at_start else path[-1]
            outward = end_direction(path, at_start, spacing) * (-1.0 if at_start else 1.0)
            rel = xy - end
            ahead = rel @ outward
            across = np.abs(rel[:, 0] * outward[1] - rel[:, 1] * outward[0])
            # In the strip (off the rows a half spacing either side, a curved lane drifting off
            # the straight line on), and no more than 30 degrees off the way on.
            mine = ~marking & (ahead > AHEAD_SPACINGS[0] * spacing) & (ahead <= AHEAD_SPACINGS[1] * spacing)
            mine &= (across < STRIP_HALF_SPACINGS * spacing) & (across < np.tan(np.radians(30)) * ahead)
            if not mine.any():
                continue
            target = rel[mine][np.argmin(ahead[mine])]
            way = target / np.linalg.norm(target)
            steps = np.arange(1.0, float(np.linalg.norm(target)) + 1e-9, 1.0)
            normal = np.array([-way[1], way[0]])
            beside = np.array(
                [rows_beside(mask, end + t * way, np.array([normal, -normal]), flank) for t in steps]
            )
            # Each row goes on to its last pixel before a longer miss than a gap; the lane to the
            # shorter row's.
            last = min(_last_before_gap(beside[:, 0], gap), _last_before_gap(beside[:, 1], gap))
            if last < 0:
                continue
            more = end + steps[: last + 1, None] * way
            path = np.concatenate([more[::-1], path]) if at_start else np.concatenate([path, more])
        drawn.append(Lane(lane.index, path, lane.rows))
    return drawn


def _last_before_gap(hit: np.ndarray, gap: int) -> int:
    """The last index of ``hit`` that is True before a run of more than ``gap`` False; -1: none."""
    last = -1
    for i in np.flatnonzero(hit):
        if i - last - 1 > gap:
            break
        last = int(i)
    return last


def _named_by_waypoints(lanes: list[Lane], xy, labels, spacing: float) -> LanePairing:
    """Lanes turned so that their first end is on headland 0, by the waypoints' votes."""
    radius = MARK_SPACINGS * spacing
    ends = np.array([[lane.start_px, lane.end_px] for lane in lanes]).reshape(-1, 2)
    marked = np.zeros(len(ends), bool)
    votes = 0
    unpaired = []
    if len(ends) and len(xy):
        d, nearest = cKDTree(ends).query(xy)
        for p, label, di, e in zip(xy, labels, d, nearest, strict=True):
            if di > radius:
                unpaired.append(p)
                continue
            marked[e] = True
            votes += 1 if (e % 2) == int(label) else -1  # start ends (even) should be label 0
    else:
        unpaired = list(xy)
    if votes < 0:
        lanes = [Lane(lane.index, lane.path_px[::-1], lane.rows) for lane in lanes]
        marked = marked.reshape(-1, 2)[:, ::-1].reshape(-1)
        ends = ends.reshape(-1, 2, 2)[:, ::-1].reshape(-1, 2)
    lonely = ~marked.reshape(-1, 2)
    return LanePairing(
        lanes,
        np.array(unpaired).reshape(-1, 2),
        spacing,
        int(np.count_nonzero(lonely.any(axis=1))),
        ends[~marked].reshape(-1, 2),
    )


def lanes_to_skip(spacing_m: float, turning_radius_m: float) -> int:
    """Smallest lane jump k whose turn, two quarter circles and a straight, the rover can drive."""
    return max(1, int(np.ceil(2 * turning_radius_m / spacing_m - 1e-9)))


def lane_order(n: int, jump: int) -> list[int]:
    """An order that visits lanes 0..n-1 once each, with every move at least ``jump`` lanes long.

    jump 1 is the plain back-and-forth. For larger jumps the field is cut into blocks of 2*jump
    lanes, each visited as (j, 0, j+1, 1, ..., 2j-1, j-1): moves of j or j+1 lanes, and 2j+1 into
    the next block. The last block takes the leftover lanes, ordered by a small search.
    """
    if jump <= 1 or n <= 1:
        return list(range(n))
    if n <= jump:  # nothing is far enough: visit in order, the turns will be tight
        return list(range(n))
    block = 2 * jump
    order: list[int] = []
    full = n // block - (1 if n % block else 0)
    for b in range(max(full, 0)):
        base = b * block
        for i in range(jump):
            order += [base + jump + i, base + i]
    rest = list(range(len(order), n))
    tail = _search_order(rest, jump, order[-1] if order else None)
    return order + (tail if tail is not None else rest)


def _search_order(lanes: list[int], jump: int, previous: int | None) -> list[int] | None:
    """Depth-first search for an order of ``lanes`` with all moves >= jump (a few lanes only)."""

    def extend(path: list[int], left: set[int]) -> list[int] | None:
        if not left:
            return path
        last = path[-1] if path else previous
        for lane in sorted(left, key=lambda x: abs(x - last) if last is not None else x):
            if last is None or abs(lane - last) >= jump:
                found = extend(path + [lane], left - {lane})
                if found is not None:
                    return found
        return None

    return extend([], set(lanes))
