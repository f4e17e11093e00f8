"""Waypoint positions refined by the lanes of the mask: where a lane's mouth lies.

A labelled waypoint is the middle of a lane's mouth: between the end of one row and the nearest
point of the row beside it. The network places it from an 8 px cell and an offset; the mask holds
two more facts about it. Across the lane it lies on the lane's middle line, which the mask gives
to a fraction of a pixel (the middle between the two rows' centrelines, ``mission.lanes``). Along
the lane it lies where the lane ends, which the mask gives as well as the network does (both
miss by about a pixel, the mask's end a little outward). So the waypoint that marks a lane end is
put on the lane's middle line, halfway between the network's and the mask's place along it; no
constant is fitted to labelled fields.

Only the strongest waypoint at each lane end is moved: a lane end has one waypoint, and weaker
detections beside it stay where the network put them, as the false ones they are (moving them
onto the same spot would let a weak one take the match of the strong one).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from headland.mission.lanes import MARK_SPACINGS, LanePairing


def lane_end_frames(pairing: LanePairing) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ends, centres, outward), each (2 L, 2): per lane end (start, end of each lane), its point,
    the centre of the lane's middle line over the last spacing before it (at most half the lane)
    and the unit direction of that line, pointing out of the lane."""
    ends, centres, outward = [], [], []
    spacing = pairing.spacing_px
    for lane in pairing.lanes:
        path = lane.path_px
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        back = min(spacing, s[-1] / 2)
        for end, near in ((path[0], s <= back), (path[-1], s >= s[-1] - back)):
            points = path[near] if near.sum() >= 2 else path
            centre = points.mean(axis=0)
            direction = np.linalg.svd(points - centre, full_matrices=False)[2][0]
            if (end - centre) @ direction < 0:
                direction = -direction
            ends.append(end)
            centres.append(centre)
            outward.append(direction)
    return np.array(ends).reshape(-1, 2), np.array(centres).reshape(-1, 2), np.array(outward).reshape(-1, 2)


def refine_positions(pairing: LanePairing, xy: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """Positions (N, 2 px) of waypoints ``xy`` with the strongest one at each lane end (within
    MARK_SPACINGS row spacings of it) moved onto the lane's middle line, halfway between its own
    place along the lane and the lane's end; every other waypoint as given."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    out = xy.copy()
    if not pairing.lanes or len(xy) == 0:
        return out
    ends, centres, outward = lane_end_frames(pairing)
    distance, nearest = cKDTree(ends).query(xy)
    taken: set[int] = set()
    for i in np.argsort(-np.asarray(confidence, float).reshape(-1), kind="stable"):
        e = int(nearest[i])
        if distance[i] > MARK_SPACINGS * pairing.spacing_px or e in taken:
            continue
        taken.add(e)
        along_network = (xy[i] - centres[e]) @ outward[e]
        along_mask = (ends[e] - centres[e]) @ outward[e]
        out[i] = centres[e] + 0.5 * (along_network + along_mask) * outward[e]
    return out
