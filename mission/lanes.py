"""Waypoints -> lanes: pair the two headlands' waypoints and order the lanes across the field."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from headland.mission.lane_path import row_beside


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
        heading = _row_heading(rows, p, 2 * spacing_px, along)
        normal = np.array([-heading[1], heading[0]])
        both += row_beside(rows, p, normal, reach) and row_beside(rows, p, -normal, reach)
    return both >= 2


def complete_lanes(pairing: LanePairing, rows: np.ndarray) -> LanePairing:
    """Add the lanes the detector missed, found from the lanes around them and the rows.

    Neighbouring lanes lie one spacing apart; a gap of two or more spacings holds lanes without
    detections, and one more lane may lie beyond either outermost lane. Each candidate's ends are
    interpolated (or extrapolated) from its neighbours' ends, replaced by an unpaired detection
    within half a spacing where there is one, else slid along the lane to where its rows end. A
    candidate is kept when it has rows on both sides, as ``lanes_between_rows`` asks of any lane.
    """
    lanes, spacing = pairing.lanes, pairing.spacing_px
    if len(lanes) < 2 or not np.isfinite(spacing) or spacing <= 0:
        return pairing
    loose = [p for p in pairing.unpaired_px]
    ends = [(lane.start_px, lane.end_px) for lane in lanes]
    out, completed, gaps_left = [ends[0]], 0, 0
    for (s0, e0), (s1, e1) in zip(ends[:-1], ends[1:], strict=True):
        steps = int(np.floor(_across_gap(s0, e0, s1, e1) / spacing + 0.35))
        for k in range(1, steps):
            candidate = _candidate(
                rows, s0 + (s1 - s0) * k / steps, e0 + (e1 - e0) * k / steps, loose, spacing
            )
            if candidate is None:
                gaps_left += 1
            else:
                out.append(candidate)
                completed += 1
        out.append((s1, e1))
    for inner, outer in ((1, 0), (-2, -1)):  # lanes beyond the outermost ones, while rows are there
        while True:
            (si, ei), (so, eo) = out[inner], out[outer]
            candidate = _candidate(rows, 2 * so - si, 2 * eo - ei, loose, spacing)
            if candidate is None or not _beside(candidate, (so, eo), spacing):
                break
            out.insert(0 if outer == 0 else len(out), candidate)
            completed += 1
    if not completed and not gaps_left:
        return pairing
    unpaired = np.array(loose).reshape(-1, 2)
    new_lanes = [Lane(k, s, e) for k, (s, e) in enumerate(out)]
    detected = np.concatenate([pairing.unpaired_px, np.array([p for e in ends for p in e])])
    inferred = [
        p for e in out for p in e if not np.any(np.all(np.isclose(detected, p, rtol=0, atol=1e-9), axis=1))
    ]
    return LanePairing(
        new_lanes,
        unpaired,
        spacing,
        pairing.completed + completed,
        np.array(inferred).reshape(-1, 2),
        gaps_left,
    )


def _beside(candidate, neighbour, spacing: float) -> bool:
    """Whether a lane found beyond ``neighbour`` runs alongside it: same heading, both ends about a
    spacing across and at most the mouth search (four spacings) along: not back across the field,
    not folded onto itself."""
    (s, e), (sn, en) = candidate, neighbour
    heading, neighbour_heading = e - s, en - sn
    cos = heading @ neighbour_heading / max(np.linalg.norm(heading) * np.linalg.norm(neighbour_heading), 1e-9)
    near = [float(np.linalg.norm(a - b)) for a, b in ((s, sn), (e, en))]
    return bool(cos > 0.9 and all(0.5 * spacing <= d <= 4.5 * spacing for d in near))


def _across_gap(s0: np.ndarray, e0: np.ndarray, s1: np.ndarray, e1: np.ndarray) -> float:
    """Distance between two lanes across them, the mean of their two ends."""
    along = (e0 - s0) + (e1 - s1)
    normal = np.array([-along[1], along[0]]) / max(float(np.linalg.norm(along)), 1e-9)
    return (abs(float((s1 - s0) @ normal)) + abs(float((e1 - e0) @ normal))) / 2


def _candidate(rows, start, end, loose: list[np.ndarray], spacing: float):
    """Ends of a lane guessed at (start, end), or None where no lane opens near both guesses."""
    along = (end - start) / max(float(np.linalg.norm(end - start)), 1e-9)
    mouths = _lane_mouth(rows, start, -along, spacing), _lane_mouth(rows, end, along, spacing)
    if mouths[0] is None or mouths[1] is None:
        return None
    claimed = [_claim(loose, mouth, spacing / 2) for mouth in mouths]
    return tuple(c if c is not None else m for c, m in zip(claimed, mouths, strict=True))


def _lane_mouth(
    rows: np.ndarray, guess: np.ndarray, outward: np.ndarray, spacing: float
) -> np.ndarray | None:
    """Where the lane through ``guess`` opens into the headland: walking out from four spacings
    inside the guess to two beyond it, the last point with a row within a spacing on both sides
    (6 px without one end it: row holes are shorter). A slanted headland puts neighbouring lane
    ends a spacing or more apart along the lanes. None where no such point is: no lane there."""
    across_guess = np.array([-outward[1], outward[0]])
    outward = _row_heading(rows, guess, 2 * spacing, outward)
    normal = np.array([-outward[1], outward[0]])
    last, outside = None, 0
    for t in np.arange(-4 * spacing, 2 * spacing + 1e-9, 1.0):
        p = guess + t * outward
        if row_beside(rows, p, normal, spacing) and row_beside(rows, p, -normal, spacing):
            last, outside = t, 0
        elif last is not None:
            outside += 1
            if outside >= 6:
                break
    if last is None:
        return None
    # Centre it between the two rows, measured half a spacing inside where both rows still run.
    inside = guess + (last - spacing / 2) * outward
    left, right = _row_distance(rows, inside, normal, spacing), _row_distance(rows, inside, -normal, spacing)
    shift = (left - right) / 2 if left is not None and right is not None else 0.0
    mouth = guess + last * outward + shift * normal
    # Neighbours place a lane well across the field; a mouth far off that line is another lane's.
    return mouth if abs(float((mouth - guess) @ across_guess)) <= spacing / 2 else None


def _row_heading(rows: np.ndarray, point: np.ndarray, radius: float, rough: np.ndarray) -> np.ndarray:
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


def _row_distance(rows: np.ndarray, origin: np.ndarray, direction: np.ndarray, reach: float) -> float | None:
    """Distance to the first row pixel along ``direction``, None beyond ``reach``."""
    t = np.arange(0.5, reach, 0.5)
    xy = np.rint(origin + t[:, None] * direction).astype(int)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < rows.shape[1]) & (xy[:, 1] >= 0) & (xy[:, 1] < rows.shape[0])
    hit = np.zeros(len(t), bool)
    hit[inside] = rows[xy[inside, 1], xy[inside, 0]]
    return float(t[np.argmax(hit)]) if hit.any() else None


def _claim(loose: list[np.ndarray], point: np.ndarray, radius: float) -> np.ndarray | None:
    """The unpaired detection nearest ``point`` within ``radius``, taken out of ``loose``."""
    if not loose:
        return None
    d = [float(np.linalg.norm(p - point)) for p in loose]
    i = int(np.argmin(d))
    return loose.pop(i) if d[i] <= radius else None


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
