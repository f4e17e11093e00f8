"""How well a driven track followed the planned route: cross-track error per leg kind, how close the
rover's centre came to a row, which lanes were driven.

Everything is measured in mask pixels (the route's own frame) and reported in metres. A fix is
compared with the leg whose waypoint the autopilot was driving to (MISSION_CURRENT) and the legs on
either side of it, so a rover that cuts across to another lane shows as far off, not as near that
other lane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from headland.mission.route import Route

LANE_DRIVEN_M = 0.5  # a lane vertex counts as driven when the track passes this close
LANE_DRIVEN_SHARE = 0.9  # ... and a lane is driven when this share of its vertices is
KINDS = ("lane", "entry", "exit", "turn")


@dataclass
class TrackScore:
    cross_track_m: dict[str, np.ndarray]  # per leg kind, one value per fix
    row_distance_m: float  # least distance from the rover's centre to a row pixel's centre
    lane_share: dict[int, float]  # per lane (index): share of its vertices the track passed near
    fixes: int

    @property
    def lanes_driven(self) -> list[int]:
        return sorted(lane for lane, share in self.lane_share.items() if share >= LANE_DRIVEN_SHARE)

    def figures(self, kind: str) -> tuple[float, float, float]:
        """Median, p95 and max cross-track error (m) of one leg kind (NaN when no fix has it)."""
        errors = self.cross_track_m.get(kind, np.empty(0))
        if not len(errors):
            return (float("nan"),) * 3
        return float(np.median(errors)), float(np.percentile(errors, 95)), float(errors.max())


def _segment_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest segment of the polyline (px)."""
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    rel = points[:, None, :] - a[None]
    t = np.clip(np.sum(rel * ab[None], axis=2) / length2[None], 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - nearest, axis=2), axis=1)


def score_track(route: Route, rows: np.ndarray, track_px: np.ndarray, current_leg: np.ndarray) -> TrackScore:
    """Score fixes ``track_px`` (N, 2) against ``route``; ``current_leg[i]`` is the leg index the
    autopilot was driving at fix i (from MISSION_CURRENT; see mission_items.item_legs)."""
    m = route.m_per_px
    legs = route.legs
    errors: dict[str, list[np.ndarray]] = {kind: [] for kind in KINDS}
    for index in np.unique(current_leg):
        near = np.concatenate(
            [legs[i].points_px for i in range(max(index - 1, 0), min(index + 2, len(legs)))]
        )
        mine = current_leg == index
        # The legs share their end points: the concatenation is one polyline through all three.
        errors[legs[index].kind].append(_segment_distance(track_px[mine], near) * m)
    cross_track = {k: np.concatenate(v) if v else np.empty(0) for k, v in errors.items()}

    row_xy = np.argwhere(rows)[:, ::-1].astype(float)
    row_distance, _ = cKDTree(row_xy).query(track_px)

    track = cKDTree(track_px)
    share = {}
    for leg in legs:
        if leg.kind == "lane":
            # The vertices, as the issue counts them: the simplified lane path has them where it
            # bends and at both ends, where a rover coming out of a turn is still settling.
            distance, _ = track.query(leg.points_px)
            share[leg.lane] = float(np.mean(distance * m <= LANE_DRIVEN_M))
    return TrackScore(cross_track, float(row_distance.min()) * m, share, len(track_px))
