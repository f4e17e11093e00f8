"""The headland split refined by the lanes of the mask: what the planner makes of the network's split.

The network's embedding, split by K-means, names each waypoint's headland on its own. The mask
says more: the lanes found in it (``mission.lanes.find_lanes``) run from one headland to the other,
so the two ends of one lane face opposite headlands, and two lanes side by side (sharing a row)
start on the same headland. Lanes joined that way form a block whose ends fall into two sides
known from geometry alone; only which side is headland 0 is left to the network, and the block's
waypoints vote on it. Each waypoint that marks a lane end (within a row spacing of it) then takes
its side; waypoints that mark no lane end keep the network's label.

Which lanes count as side by side is judged from their ends only: two neighbouring lanes pair
their ends far better one way than the other. Lanes that share a row but lie end to end along it
(two blocks of rows one behind the other) pair their ends about equally well both ways: no side
is carried across such a link, each block votes for itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from headland.mission.lanes import MARK_SPACINGS, Lane, LanePairing, find_lanes

# Two lanes sharing a row are side by side when pairing their ends the other way round is at
# least this many times longer: parallel neighbours pair at about a spacing, against a lane length.
SIDE_BY_SIDE_RATIO = 2.0
# Neighbouring mouths along one headland: lane ends this many spacings apart or nearer, opening
# the same way (a missed lane between two found ones leaves their mouths two spacings apart).
MOUTH_SPACINGS = 2.5
MOUTH_ANGLE_DEG = 30.0


@dataclass(frozen=True)
class LaneSplit:
    """Labels of the waypoints and how they came about."""

    labels: np.ndarray  # (N,) 0 / 1
    end_of: np.ndarray  # (N,) index 2 * lane + (0 start, 1 end) of the lane end marked, -1 none
    block_of_lane: np.ndarray  # (L,) block index of each lane
    side_of_end: np.ndarray  # (2 L,) headland 0 / 1 of each lane end after the vote
    pairing: LanePairing


def split_by_lanes(
    mask: np.ndarray, xy: np.ndarray, labels: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """Headland labels 0 / 1 of waypoints ``xy`` (N, 2 px) on ``mask`` (bool, True = row), from the
    network's ``labels`` made consistent with the mask's lanes (see the module docstring).
    ``weights`` (N,) weigh each waypoint's vote (default 1)."""
    return lane_split(mask, xy, labels, weights).labels


def lane_split(
    mask: np.ndarray, xy: np.ndarray, labels: np.ndarray, weights: np.ndarray | None = None
) -> LaneSplit:
    xy = np.asarray(xy, float).reshape(-1, 2)
    labels = np.asarray(labels, np.int64).reshape(-1)
    weights = np.ones(len(xy)) if weights is None else np.asarray(weights, float).reshape(-1)
    pairing = find_lanes(np.asarray(mask, bool), xy, labels)
    return split_on_lanes(pairing, xy, labels, weights)


def split_on_lanes(
    pairing: LanePairing, xy: np.ndarray, labels: np.ndarray, weights: np.ndarray
) -> LaneSplit:
    """The split of ``lane_split`` on lanes already found."""
    lanes = pairing.lanes
    out = labels.copy()
    end_of = np.full(len(xy), -1, np.int64)
    if not lanes or len(xy) == 0:
        none = np.zeros(len(lanes), np.int64)
        return LaneSplit(out, end_of, none, np.repeat(none, 2), pairing)
    ends = np.array([[lane.start_px, lane.end_px] for lane in lanes]).reshape(-1, 2)
    d, nearest = cKDTree(ends).query(xy)
    marks = d <= MARK_SPACINGS * pairing.spacing_px
    end_of[marks] = nearest[marks]

    flip, block = _orientations(lanes, pairing.spacing_px)
    # side of each lane end before the vote: start 0, end 1, turned where the lane is flipped
    side = (np.arange(2 * len(lanes)) % 2) ^ np.repeat(flip, 2)
    # per block: does the network call the side-0 ends headland 0 (positive) or headland 1?
    votes = np.zeros(block.max() + 1)
    marked = np.flatnonzero(marks)
    agree = np.where(side[end_of[marked]] == labels[marked], 1.0, -1.0)
    np.add.at(votes, block[end_of[marked] // 2], agree * weights[marked])
    turned = votes < 0
    side_of_end = side ^ np.repeat(turned[block], 2)
    out[marked] = side_of_end[end_of[marked]]
    return LaneSplit(out, end_of, block, side_of_end, pairing)


def _orientations(lanes: list[Lane], spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """(flip, block) per lane: whether the lane runs the other way from its block's first lane,
    and the block it belongs to. Links are followed clearest first (a spanning tree), so one
    doubtful link cannot turn a block that clearer ones hold: side-by-side lanes by how much
    better their ends pair one way, then neighbouring mouths, nearest first."""
    n = len(lanes)
    by_row: dict[int, list[int]] = {}
    for k, lane in enumerate(lanes):
        for r in lane.rows:
            by_row.setdefault(r, []).append(k)
    links = []  # (order, a, b, flipped)
    for members in by_row.values():
        for i, a in enumerate(members):
            for b in members[i + 1 :]:
                sa, ea = lanes[a].start_px, lanes[a].end_px
                sb, eb = lanes[b].start_px, lanes[b].end_px
                same = np.linalg.norm(sa - sb) + np.linalg.norm(ea - eb)
                crossed = np.linalg.norm(sa - eb) + np.linalg.norm(ea - sb)
                short, long_ = sorted((same, crossed))
                if long_ >= SIDE_BY_SIDE_RATIO * max(short, 1e-9):
                    links.append((-long_ / max(short, 1e-9), a, b, bool(crossed < same)))
    links.sort()
    links += _mouth_links(lanes, spacing)
    # Kruskal, carrying the relative flip through a union-find with parity
    parent = list(range(n))
    parity = [False] * n  # flip relative to parent

    def find(k: int) -> tuple[int, bool]:
        flipped = False
        while parent[k] != k:
            flipped ^= parity[k]
            k = parent[k]
        return k, flipped

    for _, a, b, flipped in links:
        (ra, fa), (rb, fb) = find(a), find(b)
        if ra != rb:
            parent[rb] = ra
            parity[rb] = fa ^ fb ^ flipped
    roots = [find(k) for k in range(n)]
    _, block = np.unique([r for r, _ in roots], return_inverse=True)
    return np.array([f for _, f in roots], np.int64), block.astype(np.int64)


def _mouth_links(lanes: list[Lane], spacing: float) -> list[tuple[float, int, int, bool]]:
    """(distance, a, b, flipped): lane ends within MOUTH_SPACINGS of each other that open the
    same way (outward directions within MOUTH_ANGLE_DEG) face the same headland; nearest first."""
    ends, outward = [], []
    for lane in lanes:
        path = lane.path_px
        # the direction a mouth opens: from a spacing inside the lane (at most its middle) to its end
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        back = min(spacing, s[-1] / 2)
        inner = (path[np.searchsorted(s, back)], path[np.searchsorted(s, s[-1] - back)])
        for end, inside in zip((path[0], path[-1]), inner, strict=True):
            ends.append(end)
            v = end - inside
            outward.append(v / max(float(np.linalg.norm(v)), 1e-9))
    ends, outward = np.array(ends), np.array(outward)
    cos_min = np.cos(np.radians(MOUTH_ANGLE_DEG))
    links = []
    for i, j in cKDTree(ends).query_pairs(MOUTH_SPACINGS * spacing):
        a, b = i // 2, j // 2
        if a == b or outward[i] @ outward[j] < cos_min:
            continue
        links.append((float(np.linalg.norm(ends[i] - ends[j])), a, b, bool((i % 2) != (j % 2))))
    return sorted(links)
