"""Crop rows as curves: the centreline of every row of a mask, gaps along the row bridged.

A row drawn in a mask is a band a few pixels wide. Its skeleton, split where branches meet, gives
row pieces as ordered pixel chains; pieces are then joined end to end where one continues the
other along the row direction (a missing vine, a break in the drawing, two rows touching at a
point), so that a gap in a row does not open a lane into the next one. A row end is drawn on to
its last vine beyond a missing one, and a vine left between two gaps is part of its row.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from headland.mission.lane_path import (
    clipped_flat,
    draw_polyline,
    pixel_graph,
    polyline_length,
    resample,
    row_beside,
    smooth,
)

STEP_PX = 2.0  # spacing of the centreline vertices
MIN_PIECE_PX = 4.0  # skeleton branches shorter than this are spurs of a blobby row end
TANGENT_PX = 10.0  # how far back from a piece end its direction is measured
MAX_GAP_SPACINGS = 2.5  # longest gap along a row that is still the same row
MAX_FLANKED_GAP_SPACINGS = 8.0  # ... and where a row runs on beside the gap
MAX_OFFSET_SPACINGS = 0.3  # how far across the row direction the far side of a gap may lie
JUNCTION_PX = 4.0  # gaps this short (or as wide as the row) are junctions split apart: only the
# directions must agree
DRAWN_ON_SPACINGS = 2.0  # a row end is drawn on at most this far where the drawn row goes on
END_CRACK_PX = 1.5  # ... across gaps this wide, or as wide as the row,
END_CRACK_SPACINGS = 0.6  # ... or this many spacings: the last vine of a row beyond a missing one
LOST_PX = 1.5  # row pixels this much further from the skeleton than the row is wide: a lost band
LOST_ROW_WIDTHS = 2.0  # ... if its own skeleton is this long
_NEAR = np.ones((7, 7), np.uint8)  # "near a pixel": within 3 px


@dataclass(frozen=True)
class Row:
    """One crop row: its centreline from one end to the other, vertices about STEP_PX apart."""

    points_px: np.ndarray  # (N, 2) x, y

    @property
    def length_px(self) -> float:
        return polyline_length(self.points_px)


def thin(image: np.ndarray) -> np.ndarray:
    """One-pixel-wide skeleton of a bool image: Zhang-Suen thinning, and Guo-Hall's where that
    wiped a band out.

    Zhang-Suen keeps a ragged row's skeleton free of spurs, but deletes a band that thins to a
    two-pixel staircase entirely: a row drawn at 45 degrees four or six pixels across has no
    skeleton at all, and real rows near 45 degrees lose stretches of theirs (28 on the straight
    real dev masks; on img7 seen at 0.9x, a row's last 30 px, and the lanes beside it ended
    short with every check passed). Guo and Hall's conditions (1989) keep such a band's middle
    but sprout a spur at every stray pixel of an edge: they are used only on the row pixels that
    Zhang-Suen left far from any skeleton."""
    mask = np.asarray(image, bool)
    skeleton = _thinned(mask, _ZHANG_SUEN)
    # Far from the skeleton: further than the row is wide anywhere near the pixel.
    off = cv2.distanceTransform((~skeleton).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_3)
    half_width = cv2.dilate(cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_3), _NEAR)
    lost = mask & (off > half_width + LOST_PX)
    if not lost.any():
        return skeleton
    band = mask & cv2.dilate(lost.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    found = _thinned(band, _GUO_HALL)
    # A stretch of row, not the blunt end of one that the skeleton stops a little short of: at
    # least LOST_ROW_WIDTHS row widths long (a row's width: its pixels per skeleton pixel).
    width = np.count_nonzero(mask) / max(np.count_nonzero(skeleton | found), 1)
    # (Each piece's size counted from its own pixels: OpenCV's statistics of every piece took
    # eight times as long as finding the pieces.)
    _, piece = cv2.connectedComponents(found.astype(np.uint8), connectivity=8)
    long_enough = np.flatnonzero(np.bincount(piece[found]) >= LOST_ROW_WIDTHS * width)
    return skeleton | (np.isin(piece, long_enough[long_enough > 0]) & found)


def _thinned(image: np.ndarray, tables: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Parallel thinning by two sub-passes, each deleting the pixels its table marks.

    Works on the list of foreground pixels, not the whole canvas: a field of thin rows has few
    of them, and each pass looks its eight neighbours up as one code in a table."""
    img = np.pad(np.asarray(image, bool), 1).astype(np.uint8)
    w = img.shape[1]
    flat = img.ravel()
    ring = np.array([-w, -w + 1, 1, w + 1, w, w - 1, -1, -w - 1])  # N, NE, E, SE, S, SW, W, NW
    alive = np.flatnonzero(flat)
    while True:
        changed = False
        for table in tables:
            code = np.zeros(len(alive), np.uint8)
            for bit, offset in enumerate(ring):
                code |= flat[alive + offset] << bit
            kill = alive[table[code]]
            if len(kill):
                flat[kill] = 0
                changed = True
        alive = alive[flat[alive] == 1]
        if not changed:
            return img[1:-1, 1:-1].astype(bool)


def _ring_bits() -> list[np.ndarray]:
    """For each of the 256 neighbourhood codes (bit i = ring neighbour i, clockwise from north),
    the eight neighbours' values."""
    codes = np.arange(256)
    return [(codes >> i) & 1 for i in range(8)]


def _zhang_suen(first: bool) -> np.ndarray:
    """Whether the centre pixel goes in the first or the second sub-pass of Zhang-Suen."""
    n = _ring_bits()
    count = sum(n)
    p2, p4, p6, p8 = n[0], n[2], n[4], n[6]
    if first:
        side = ((p2 & p4 & p6) == 0) & ((p4 & p6 & p8) == 0)
    else:
        side = ((p2 & p4 & p8) == 0) & ((p2 & p6 & p8) == 0)
    return (count >= 2) & (count <= 6) & (_crossings(n) == 1) & side


def _guo_hall(first: bool) -> np.ndarray:
    """Whether the centre pixel goes in the first or the second sub-pass of Guo-Hall."""
    north, ne, east, se, south, sw, west, nw = _ring_bits()
    # The set ring pixels are one 8-connected piece: removing the centre keeps the rest joined.
    pieces = (
        ((1 - north) & (ne | east))
        + ((1 - east) & (se | south))
        + ((1 - south) & (sw | west))
        + ((1 - west) & (nw | north))
    )
    # Ring pairs holding a set pixel, paired either way round: 2-3 is the edge of a band, not a
    # line end (1) nor inside it (4).
    pairs = np.minimum(
        (nw | north) + (ne | east) + (se | south) + (sw | west),
        (north | ne) + (east | se) + (south | sw) + (west | nw),
    )
    # Each sub-pass peels its own two sides of the band.
    side = ((south | sw | (1 - nw)) & west) if first else ((north | ne | (1 - se)) & east)
    return (pieces == 1) & (pairs >= 2) & (pairs <= 3) & (side == 0)


def _ring(p: np.ndarray) -> list[np.ndarray]:
    """The eight neighbours of every inner pixel of a padded image, clockwise from north."""
    return [
        p[:-2, 1:-1],
        p[:-2, 2:],
        p[1:-1, 2:],
        p[2:, 2:],
        p[2:, 1:-1],
        p[2:, :-2],
        p[1:-1, :-2],
        p[:-2, :-2],
    ]


def _crossings(n: list[np.ndarray]) -> np.ndarray:
    """0 -> 1 transitions around the ring: 1 at a line end, 2 along a line, 3 or more at a junction
    (a staircase of diagonal steps counts 2, where a plain neighbour count says 3)."""
    ring = n + [n[0]]
    return sum(((ring[i] == 0) & (ring[i + 1] == 1)).astype(np.int8) for i in range(8))


_ZHANG_SUEN = (_zhang_suen(first=True), _zhang_suen(first=False))
_GUO_HALL = (_guo_hall(first=True), _guo_hall(first=False))


@dataclass(frozen=True)
class RowPieces:
    """The skeleton of a mask's rows, cut where branches meet: found once, joined for any spacing."""

    chains: list[np.ndarray]  # ordered (N, 2) x, y pixel chains
    width_px: float  # mean row width: row pixels per skeleton pixel
    mask: np.ndarray  # the rows they were found in (bool)


def row_pieces(mask: np.ndarray) -> RowPieces:
    """The row pieces of ``mask`` (bool, True = crop row)."""
    mask = np.asarray(mask, bool)
    chains = _pieces(mask)
    return RowPieces(chains, float(np.count_nonzero(mask)) / max(sum(len(c) for c in chains), 1), mask)


def find_rows(pieces: RowPieces, spacing_px: float) -> list[Row]:
    """The rows as centrelines, longest first; 0 for ``spacing_px`` gives the pieces unjoined.

    ``spacing_px`` (the distance between neighbouring rows) sets how long a gap along a row may be,
    how far across the row its far side may lie, and how wide a missing vine's gap before a row's
    last vine is."""
    chains = pieces.chains
    # Nearer to a row's centreline than a row width (and than a third of a spacing, where rows
    # stand close) is on that row.
    within = min(pieces.width_px, spacing_px / 3)
    owner = None  # pieces unjoined (no spacing): none lies along another, no gap is a missing vine
    if spacing_px > 0:
        chains = [np.concatenate(c) for c in _bridge(chains, spacing_px, pieces.mask, pieces.width_px)]
        # Once more over the chains: a piece of a vine or two between gaps has no direction of its
        # own to join by, but once joined to the row it continues on one side, its chain has.
        chains = [np.concatenate(c) for c in _bridge(chains, spacing_px, pieces.mask, pieces.width_px)]
        owner = np.zeros(pieces.mask.shape, np.int32)  # 1 + the chain of each row's pixels
        for k, chain in enumerate(chains):
            if polyline_length(chain) >= spacing_px:
                draw_polyline(owner, chain, k + 1, 2 * int(round(within)) + 1)
    half = pieces.width_px / 2
    reach = max(DRAWN_ON_SPACINGS * spacing_px, half)
    crack = max(END_CRACK_PX, pieces.width_px)
    missing = END_CRACK_SPACINGS * spacing_px
    rows = [
        Row(_resample(_lengthened(chain, pieces.mask, half, reach, crack, missing, owner, k + 1), STEP_PX))
        for k, chain in enumerate(chains)
    ]
    if owner is None:
        return sorted((r for r in rows if len(r.points_px) >= 2), key=lambda r: -r.length_px)
    return _off_longer_rows(rows, chains, pieces.mask.shape, within)


def _off_longer_rows(rows: list[Row], chains: list[np.ndarray], shape, within_px: float) -> list[Row]:
    """The rows, longest first, less those whose pixel chain lies all along a longer row, within
    ``within_px`` of it: a vine left between two gaps, its skeleton too short to join by, once the
    row is bridged across it, or the last vine of a row drawn on across a missing one. (Left in,
    the rays that find the lanes would meet it in place of the row.)"""
    drawn = np.zeros(shape, np.uint8)
    kept = []
    for k in sorted(
        (k for k, r in enumerate(rows) if len(r.points_px) >= 2), key=lambda k: -rows[k].length_px
    ):
        xy = np.rint(chains[k]).astype(int)
        if kept and drawn[xy[:, 1], xy[:, 0]].all():
            continue
        kept.append(rows[k])
        draw_polyline(drawn, rows[k].points_px, 1, 2 * int(round(within_px)) + 1)
    return kept


def _pieces(mask: np.ndarray) -> list[np.ndarray]:
    """Skeleton branches as ordered (N, 2) x, y pixel chains; junctions cut out."""
    skeleton = thin(mask)
    padded = np.pad(skeleton.astype(np.uint8), 1)
    junction = skeleton & (_crossings(_ring(padded)) >= 3)
    if junction.any():
        skeleton &= ~cv2.dilate(junction.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    if not skeleton.any():
        return []
    graph, xy = pixel_graph(skeleton)
    n = len(xy)
    count, label = connected_components(graph, directed=False)
    # Each step is stored once, from its first pixel: a node's steps are its row's and its column's.
    degree = np.diff(graph.indptr) + np.bincount(graph.indices, minlength=n)
    # Nodes of one branch made contiguous, so that each branch is a slice.
    order = np.argsort(label, kind="stable")
    bounds = np.searchsorted(label[order], np.arange(count + 1))
    graph = graph[order][:, order]
    points = xy.astype(float)[order]
    degree = degree[order]
    spans = [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b - a >= MIN_PIECE_PX]
    if not spans:
        return []
    # Two sweeps, all branches at once (no path joins two): the far end of each branch from any of
    # its ends, then everything by distance from it.
    ends = [a + int(np.argmin(degree[a:b])) for a, b in spans]
    reach = _finite(dijkstra(graph, directed=False, indices=ends, min_only=True))
    fars = [a + int(np.argmax(reach[a:b])) for a, b in spans]
    distance = _finite(dijkstra(graph, directed=False, indices=fars, min_only=True))
    pieces = []
    for a, b in spans:
        if distance[a:b].max() < MIN_PIECE_PX:
            continue
        pieces.append(points[a:b][np.argsort(distance[a:b], kind="stable")])
    return pieces


def _finite(d: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(d), d, -1.0)


def _end_pose(chain: np.ndarray, at_start: bool, back_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A chain end and the unit direction pointing out of the chain there; ``back_px``: the point
    that far back from the end (at most a third of the chain) and the direction there."""
    pts = chain if at_start else chain[::-1]
    # Only the first stretch of a long row counts: measured there when it reaches far enough.
    reach = max(3 * back_px, back_px + TANGENT_PX)
    head = pts[: 2 * int(reach) + 8]
    along = np.sqrt(np.square(head - head[0]).sum(axis=1))
    furthest = along.max()
    if furthest < reach and len(head) < len(pts):
        along = np.sqrt(np.square(pts - pts[0]).sum(axis=1))
        furthest = along.max()
    else:
        pts = head
    back = min(back_px, furthest / 3)
    end = pts[int(np.argmax(along >= back))]
    inner = pts[int(np.argmax(along >= min(back + TANGENT_PX, furthest)))]
    out = end - inner
    return end, out / max(float(np.linalg.norm(out)), 1e-9)


def _bridge(
    pieces: list[np.ndarray], spacing_px: float, mask: np.ndarray, width_px: float
) -> list[list[np.ndarray]]:
    """Join pieces end to end where one continues the other; chains of oriented pieces.

    A gap of up to MAX_GAP_SPACINGS is a few missing vines. A longer one is still a gap in the
    row, not its end, where a neighbouring row runs on beside it: a bay of dead vines inside the
    block, or the point of a notch, which the lanes on either side pass through."""
    ends = []  # (piece, at_start, point, outward)
    # The skeleton of a row cut across at a slant (a vine missing at one side of the row) bends
    # into the corner of the cut over its last row width: where one piece continues the other is
    # told by their lines from a row width back.
    lines = []  # (point, outward) a row width back
    for i, piece in enumerate(pieces):
        for at_start in (True, False):
            ends.append((i, at_start, *_end_pose(piece, at_start)))
            lines.append(_end_pose(piece, at_start, width_px))
    if not ends:
        return []
    xy = np.array([e[2] for e in ends])
    out = np.array([e[3] for e in ends])
    back = np.array([p for p, _ in lines])
    line_out = np.array([u for _, u in lines])
    piece = np.array([e[0] for e in ends])
    pairs = cKDTree(xy).query_pairs(MAX_FLANKED_GAP_SPACINGS * spacing_px, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    keep = piece[a] != piece[b]
    a, b = a[keep], b[keep]
    d = np.linalg.norm(xy[b] - xy[a], axis=1)
    # Cutting a junction out of a wide row leaves a wider gap: about the row's width.
    junction_px = max(JUNCTION_PX, width_px)
    junction = (d <= junction_px) & (-np.sum(out[a] * out[b], axis=1) > np.cos(np.radians(45)))
    # One continues the other, told from the ends, or from a row width back where the cut slants.
    gap = xy[b] - xy[a]
    along_ends = _continues(out[a], out[b], gap / np.maximum(d, 1e-9)[:, None]) & (
        np.abs(_across(out[a], gap)) <= MAX_OFFSET_SPACINGS * spacing_px
    )
    gap = back[b] - back[a]
    middle = (back[a] + back[b]) / 2  # how far apart the two lines run across the middle of the gap
    offset = np.abs(_across(line_out[a], middle - back[a]) + _across(line_out[b], middle - back[b]))
    along_lines = _continues(
        line_out[a], line_out[b], gap / np.maximum(np.linalg.norm(gap, axis=1), 1e-9)[:, None]
    ) & (offset <= MAX_OFFSET_SPACINGS * spacing_px)
    along = (d > junction_px) & (along_ends | along_lines)
    # 1: the two pieces continue one another
    facing = np.where(
        along_ends, -np.sum(out[a] * out[b], axis=1), -np.sum(line_out[a] * line_out[b], axis=1)
    )
    links = [(float(d[k]), int(a[k]), int(b[k])) for k in np.flatnonzero(junction)]
    short = along & (d <= MAX_GAP_SPACINGS * spacing_px)
    links += [(float(d[k] * (2 - facing[k])), int(a[k]), int(b[k])) for k in np.flatnonzero(short)]
    # A long gap is bridged where a row runs beside it all along; a bridged gap is a row beside
    # the next one, so that the gaps of a notch's point, which shrink row by row, bridge in turn.
    rows = mask.astype(np.uint8)
    width = max(int(round(width_px)), 1)
    # A long gap runs along its row: one across another row joins a scrap to the wrong row.
    pending = list(np.flatnonzero(along & ~short))
    if pending:
        centrelines = np.zeros(mask.shape, np.int32)
        for k, chain in enumerate(pieces):
            if polyline_length(chain) >= spacing_px:
                draw_polyline(centrelines, chain, k + 1)
        pending = [
            k
            for k in pending
            if not _crosses_a_row(xy[a[k]], xy[b[k]], centrelines, (piece[a[k]], piece[b[k]]))
        ]
    while pending:
        bridged = [k for k in pending if _flanked(rows, xy[a[k]], xy[b[k]], spacing_px)]
        if not bridged:
            break
        for k in bridged:
            links.append((float(d[k] * (2 - facing[k])), int(a[k]), int(b[k])))
            cv2.line(
                rows, tuple(np.rint(xy[a[k]]).astype(int)), tuple(np.rint(xy[b[k]]).astype(int)), 1, width
            )
        pending = [k for k in pending if k not in bridged]
    partner: dict[int, int] = {}
    group = list(range(len(pieces)))

    def root(i: int) -> int:
        while group[i] != i:
            group[i] = group[group[i]]
            i = group[i]
        return i

    for _, a, b in sorted(links):
        if a in partner or b in partner:
            continue
        ra, rb = root(ends[a][0]), root(ends[b][0])
        if ra == rb:  # would close a loop
            continue
        partner[a], partner[b] = b, a
        group[ra] = rb
    chains, seen = [], set()
    for i in range(len(pieces)):
        if i in seen:
            continue
        # Walk to one end of this chain, then along it.
        start_piece, start_end = i, 2 * i
        visited = {i}
        while start_end in partner:
            other = partner[start_end]
            piece = ends[other][0]
            if piece in visited:
                break
            visited.add(piece)
            start_piece = piece
            start_end = 2 * piece + (1 if ends[other][1] else 0)  # the far end of that piece
        chain, piece, entry = [], start_piece, start_end
        while True:
            seen.add(piece)
            forward = ends[entry][1]  # entered at the piece's first point: keep its order
            chain.append(pieces[piece] if forward else pieces[piece][::-1])
            exit_end = 2 * piece + (1 if forward else 0)
            if exit_end not in partner:
                break
            other = partner[exit_end]
            piece, entry = ends[other][0], other
            if piece in seen:
                break
        chains.append(chain)
    return chains


def _continues(out_a: np.ndarray, out_b: np.ndarray, gap: np.ndarray) -> np.ndarray:
    """Whether each end b lies ahead of end a, within 30 degrees of both ends' outward directions
    (``gap``: unit vectors from a to b)."""
    return (np.sum(out_a * gap, axis=1) > np.cos(np.radians(30))) & (
        -np.sum(out_b * gap, axis=1) > np.cos(np.radians(30))
    )


def _across(direction: np.ndarray, v: np.ndarray) -> np.ndarray:
    """How far each ``v`` reaches to the left of its ``direction`` (both (N, 2))."""
    return direction[:, 0] * v[:, 1] - direction[:, 1] * v[:, 0]


def _crosses_a_row(p: np.ndarray, q: np.ndarray, centrelines: np.ndarray, ends_of: tuple[int, int]) -> bool:
    """Whether the straight gap from ``p`` to ``q`` passes within a pixel of the centreline of a row
    other than the two it joins (``centrelines``: 1 + each row's piece index, drawn; ``ends_of``:
    the two pieces' indices)."""
    length = float(np.linalg.norm(q - p))
    at = p + np.arange(0.0, length, 0.5)[:, None] * (q - p) / max(length, 1e-9)
    x, y = np.floor(at).astype(np.intp).T
    h, w = centrelines.shape
    x, y = np.clip(x, 0, w - 2), np.clip(y, 0, h - 2)
    seen = np.concatenate([centrelines[y + dy, x + dx] for dy in (0, 1) for dx in (0, 1)])
    return bool(np.any((seen != 0) & (seen != ends_of[0] + 1) & (seen != ends_of[1] + 1)))


def _flanked(mask: np.ndarray, a: np.ndarray, b: np.ndarray, spacing_px: float) -> bool:
    """Whether a neighbouring row (a row within 1.5 spacings) lies on one side of the straight
    gap from ``a`` to ``b``, all along it (every half spacing)."""
    gap = b - a
    length = float(np.linalg.norm(gap))
    along = gap / length
    across = np.array([-along[1], along[0]])
    samples = [a + t * along for t in np.arange(spacing_px / 2, length, spacing_px / 2)]
    return any(
        all(row_beside(mask, p, side, 1.5 * spacing_px) for p in samples) for side in (across, -across)
    )


def _lengthened(
    chain: np.ndarray,
    mask: np.ndarray,
    at_least_px: float,
    at_most_px: float,
    crack_px: float,
    gap_px: float = 0.0,
    owner: np.ndarray | None = None,
    own: int = 0,
) -> np.ndarray:
    """The chain drawn on at both ends as far as the drawn row goes on straight ahead (or along
    the row's line, where the end bent into a slanted cut), across cracks up to ``crack_px``
    wide: thinning stops half a row width short of the end of a row, and where the ends of
    neighbouring rows run together in the drawing, at the junction, short of where the rows end;
    a row's last vine may be drawn just apart. Across gaps up to ``gap_px`` as well, onto row
    pixels that no other row's chain owns (``owner``: 1 + the chain of each row's pixels;
    ``own``: this chain's): the last vine of a row beyond a missing one."""
    if len(chain) < 2:
        return chain
    if at_most_px <= at_least_px:  # nothing to look for beyond the least it is drawn on by
        (a, out_a), (b, out_b) = _end_pose(chain, True), _end_pose(chain, False)
        return np.concatenate([[a + at_least_px * out_a], chain, [b + at_least_px * out_b]])
    step = 0.5
    t = np.arange(step, at_most_px, step)
    crack = int(np.ceil(crack_px / step)) + 1  # samples off the row a crack spans, either rounding
    gap = int(np.ceil(gap_px / step)) + 1
    vine = int(np.ceil(2 * at_least_px / step))  # samples along a vine: a row width
    # Per end, two rays: the end's own way, and the row's line from a row width back. Where the
    # row was cut at a slant (a missing vine), the skeleton bends into the cut over its last row
    # width, and its end sits in the corner of the cut: the vines beyond lie along that line. A
    # vine there is at least as long as the row is wide (a speck beyond a gap is no vine of the
    # row). Only a vine the end's own way missed, beyond a gap, moves the end: not the last pixel
    # or two of a straight end.
    poses = [
        _end_pose(chain, at_start, back) for at_start in (True, False) for back in (0.0, 2 * at_least_px)
    ]
    starts, ways = np.array([p for p, _ in poses]), np.array([u for _, u in poses])
    reach = _reach_along(mask, starts, ways, t, crack, gap, owner, own, np.array([0, vine, 0, vine]))
    ends = []
    for k in (0, 2):
        drawn = starts[k] + max(at_least_px, reach[k]) * ways[k]
        further = starts[k + 1] + reach[k + 1] * ways[k + 1]
        ends.append(further if float((further - drawn) @ ways[k + 1]) > crack_px else drawn)
    return np.concatenate([[ends[0]], chain, [ends[1]]])


def _reach_along(
    mask: np.ndarray,
    starts: np.ndarray,
    ways: np.ndarray,
    t: np.ndarray,
    crack: int,
    gap: int,
    owner: np.ndarray | None,
    own: int,
    vines: np.ndarray,
) -> np.ndarray:
    """How far the drawn row goes on from each of ``starts`` along its unit ``ways`` (samples
    ``t``), from run to run of row pixels across ``crack`` samples off the row, or ``gap`` where
    they lead to no other row's pixels; what lies beyond a gap counts once it is ``vines``
    samples long."""
    h, w = mask.shape
    xy = np.rint(starts[:, None, :] + t[None, :, None] * ways[:, None, :]).astype(np.intp)
    on = (xy[..., 0] >= 0) & (xy[..., 0] < w) & (xy[..., 1] >= 0) & (xy[..., 1] < h)
    at = clipped_flat(xy[..., 0], xy[..., 1], mask.shape)
    row = np.logical_and(on, mask.ravel()[at])
    foreign = np.zeros(row.shape, bool)
    if owner is not None:
        whose = owner.ravel()[at]
        foreign = on & (whose != 0) & (whose != own)
    # Runs of row pixels along each ray: where each begins and ends.
    padded = np.pad(row, ((0, 0), (1, 1)))
    ray, first = np.nonzero(padded[:, 1:-1] & ~padded[:, :-2])
    final = np.nonzero(padded[:, 1:-1] & ~padded[:, 2:])[1]
    runs: list[list[tuple[int, int]]] = [[] for _ in range(len(starts))]
    for k, a, b in zip(ray.tolist(), first.tolist(), final.tolist(), strict=True):
        runs[k].append((a, b))
    reach = np.zeros(len(starts))
    for k, along in enumerate(runs):
        # On from run to run of row pixels along the ray, across cracks (the row's last vine, or
        # a bush, drawn just apart) and gaps of a missing vine that lead to no other row.
        last, beyond = -1, None  # beyond: where what lies past the last gap began
        for a, b in along:
            off = a - last - 1  # samples off the row before this run
            if off > crack:
                if off > gap or foreign[k, a : b + 1].any():
                    break
                beyond = a
            last = b
            if beyond is None or b - beyond + 1 >= vines[k]:
                reach[k] = float(t[b])
    return reach


def _resample(points: np.ndarray, step_px: float) -> np.ndarray:
    """Vertices every ``step_px`` along a pixel chain, smoothed over the pixel staircase."""
    return points if len(points) < 3 else resample(smooth(points, 5), step_px)
