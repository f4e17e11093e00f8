"""Waypoints refined by the lanes of the mask: the headland split (``mission.headland_split``)
and the positions of the waypoints at lane mouths (``mission.lane_mouths``), from one search for
the lanes. This is what ``headland evaluate`` scores as method ``lanes``, its default."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from headland.edge.grid import NO_CLUSTER
from headland.edge.inference import Waypoints
from headland.mission.headland_split import split_on_lanes
from headland.mission.lane_mouths import refine_positions
from headland.mission.lanes import find_lanes

METHOD = "lanes"


def refine_on_lanes(found: Waypoints, mask: np.ndarray) -> Waypoints:
    """``found`` (the network's split: labels 0 / 1 at t_p, NO_CLUSTER below) with the labels made
    consistent with the lanes of ``mask`` (bool, True = row) and the strongest waypoint at each
    lane end moved onto its mouth. The lanes are found from the waypoints at t_p, as the planner does."""
    strong = found.label != NO_CLUSTER
    xy, labels = found.xy[strong], found.label[strong]
    pairing = find_lanes(np.asarray(mask) != 0, xy, labels)
    label = found.label.copy()
    label[strong] = split_on_lanes(pairing, xy, labels, np.ones(len(xy))).labels
    h, w = np.shape(mask)
    moved = np.clip(refine_positions(pairing, found.xy, found.confidence), 0.0, (w - 1, h - 1))
    return replace(found, xy=moved, label=label, method=METHOD)
