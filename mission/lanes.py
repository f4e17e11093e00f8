"""Waypoints -> lanes: pair the two headlands' waypoints and order the lanes across the field."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from headland.mission.lane_path import row_beside, row_heading


@dataclass(frozen=True)
class Lane:
    """The free strip between two neighbouring rows, from its headland-0 end to its headland-1 end."""

    index: int  # position across the field, 0 = one side of the field
    start_px: np.ndarray  # (2,) x, y: the waypoint of cluster 0
    end_px: np.ndarray  # (2,) x, y: the waypoint of cluster 1


@dataclass(frozen=True)
class LanePairing:
    lanes: list[Lane]
    unpaired_px: np.ndarray  # (M, 2) waypoints left without a partner on the other headland
    spacing_px: float  # median distance between neighbouring lanes
    completed: int = 0  # lanes added by complete_lanes: the detector missed them
    inferred_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # their ends not detected
    gaps_left: int = 0  # gaps of two or more spacings between lanes that complete_lanes could not fill


def pair_lanes(xy: np.ndarray, labels: np.ndarray) -> LanePairing:
    """Pair each headland-0 waypoint with its headland-1 partner; lanes sorted across the field.

    Both headlands list the lanes in the same order across the field, so the two sides are sorted
    along the across-field direction and aligned. With a detection missing on one side, an
    order-keeping alignment skips the waypoint that fits no partner instead of shifting every pair.
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    a, b = xy[labels == 0], xy[labels == 1]
    if len(a) == 0 or len(b) == 0:
        return LanePairing([], xy, float("nan"))
    along = b.mean(axis=0) - a.mean(axis=0)
    along /= max(np.linalg.norm(along), 1e-9)
    across = np.array([-along[1], along[0]])
    a, b = a[np.argsort(a @ across)], b[np.argsort(b @ across)]
    pa, pb = a @ across, b @ across
    spacing = float(np.median(np.diff(np.concatenate([pa, pb])) if len(pa) < 2 else np.diff(pa)))
    if len(a) == len(b):
        pairs = [(i, i) for i in range(len(a))]
    else:
        pairs = _align(pa, pb, gap=spacing / 2)
        pairs = _align(pa, pb, gap=spacing / 2, shift=_shift_model(pa, pb, pairs))
    lanes = [Lane(k, a[i], b[j]) for k, (i, j) in enumerate(pairs)]
    used_a, used_b = {i for i, _ in pairs}, {j for _, j in pairs}
    unpaired = np.array(
        [p for i, p in enumerate(a) if i not in used_a] + [p for j, p in enumerate(b) if j not in used_b]
    ).reshape(-1, 2)
    return LanePairing(lanes, unpaired, abs(spacing))


def _shift_model(pa: np.ndarray, pb: np.ndarray, pairs: list[tuple[int, int]]):
    """Across-field offset of the headland-1 end against the headland-0 end, linear across the field."""
    if len(pairs) < 2:
        return None
    x = np.array([pa[i] for i, _ in pairs])
    d = np.array([pb[j] - pa[i] for i, j in pairs])
    return np.polyfit(x, d, 1)


def _align(pa: np.ndarray, pb: np.ndarray, gap: float, shift=None) -> list[tuple[int, int]]:
    """Order-keeping alignment of two sorted sides (edit distance with a gap cost)."""
    if shift is None:
        shift = (0.0, np.median(pb) - np.median(pa))
    expected = np.polyval(shift, pa)
    cost = np.abs(pb[None, :] - pa[:, None] - expected[:, None])
    n, m = cost.shape
    best = np.full((n + 1, m + 1), np.inf)
    best[0, :] = np.arange(m + 1) * gap
    best[:, 0] = np.arange(n + 1) * gap
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            best[i, j] = min(
                best[i - 1, j - 1] + cost[i - 1, j - 1], best[i - 1, j] + gap, best[i, j - 1] + gap
            )
    pairs, i, j = [], n, m
    while i > 0 and j > 0:
        if np.isclose(best[i, j], best[i - 1, j - 1] + cost[i - 1, j - 1]):
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
        elif np.isclose(best[i, j], best[i - 1, j] + gap):
            i -= 1
        else:
            j -= 1
    return pairs[::-1]


def lanes_between_rows(pairing: LanePairing, rows: np.ndarray) -> LanePairing:
    """Keep the lanes that have a crop row on both sides; the others' ends become unpaired.

    A detection beside the last row, or around a lone row, pairs up like a lane but has no second
    row to drive along.
    """
    kept, dropped = [], []
    for lane in pairing.lanes:
        both = _has_rows_both_sides(rows, lane.start_px, lane.end_px, pairing.spacing_px)
        (kept if both else dropped).append(lane)
    lanes = [Lane(k, lane.start_px, lane.end_px) for k, lane in enumerate(kept)]
    loose = [p for lane in dropped for p in (lane.start_px, lane.end_px)]
    unpaired = np.concatenate([pairing.unpaired_px, np.array(loose).reshape(-1, 2)])
    return LanePairing(lanes, unpaired, pairing.spacing_px)


def _has_rows_both_sides(rows: np.ndarray, start: np.ndarray, end: np.ndarray, spacing_px: float) -> bool:
    """Rows within 1.5 spacings on both sides, in two of three looks across the rows: a spacing
    inside each end, where both rows still run, and at the middle of the line between the ends
    (a gap in one row spoils one look only). Each look goes square to the rows there, which a
    bent lane's ends are not to the line between them."""
    length = float(np.linalg.norm(end - start))
    along = (end - start) / max(length, 1e-9)
    inset = min(spacing_px, length / 2)
    reach = 1.5 * spacing_px
    both = 0
    for p in (start + inset * along, (start + end) / 2, end - inset * along):
        heading = row_heading(rows, p, 2 * spacing_px, along)
        normal = np.array([-heading[1], heading[0]])
        both += row_beside(rows, p, normal, reach) and row_beside(rows, p, -normal, reach)
    return both >= 2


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
