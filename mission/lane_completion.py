"""Lanes the detector missed, completed from the lanes around them and the rows of the mask.

A field's lanes lie about one spacing apart. Where the network misses both ends of a lane, the
pairing shows a gap of two spacings, or the outermost lane has a row beyond it; the mouths of the
missing lane are then found on the mask, so that the route still covers every lane. The route
checks report how many lanes were completed and any gap that could not be filled.
"""

from __future__ import annotations

import numpy as np

from headland.mission.lane_path import row_beside, row_distance, row_heading
from headland.mission.lanes import Lane, LanePairing


def complete_lanes(pairing: LanePairing, rows: np.ndarray) -> LanePairing:
    """Add the lanes the detector missed, found from the lanes around them and the rows.

    Neighbouring lanes lie one spacing apart; a gap of two or more spacings holds lanes without
    detections, and one more lane may lie beyond either outermost lane. Each candidate's ends are
    interpolated (or extrapolated) from its neighbours' ends and slid along the rows to where the
    lane opens into the headland; an unpaired detection within half a spacing of that mouth takes
    its place. A candidate is kept when both its mouths are found (rows on both sides), and beyond
    the outermost lanes only while it runs alongside its neighbour.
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
    outward = row_heading(rows, guess, 2 * spacing, outward)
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
    left, right = row_distance(rows, inside, normal, spacing), row_distance(rows, inside, -normal, spacing)
    shift = (left - right) / 2 if left is not None and right is not None else 0.0
    mouth = guess + last * outward + shift * normal
    # Neighbours place a lane well across the field; a mouth far off that line is another lane's.
    return mouth if abs(float((mouth - guess) @ across_guess)) <= spacing / 2 else None


def _claim(loose: list[np.ndarray], point: np.ndarray, radius: float) -> np.ndarray | None:
    """The unpaired detection nearest ``point`` within ``radius``, taken out of ``loose``."""
    if not loose:
        return None
    d = [float(np.linalg.norm(p - point)) for p in loose]
    i = int(np.argmin(d))
    return loose.pop(i) if d[i] <= radius else None
