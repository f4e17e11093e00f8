"""Waypoints <-> the network's output grid, both ways (numpy only: the edge decodes with it).

The mask is cut into cells of ``CELL`` = 8 px. A cell that holds a waypoint carries probability 1
and the waypoint's offset from the cell centre in units of half a cell, which tanh can reach.

Coordinates follow ``waypoints.csv``: x = column, y = row, and an integer value is the centre of
that pixel. Cell j then covers x in [8j - 0.5, 8j + 7.5) and its centre lies at 8j + 3.5, so every
position inside a cell encodes to an offset in [-1, 1) and decodes back exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

CELL = 8
HALF = CELL / 2
# Channels of the estimation output: waypoint probability, x offset, y offset.
PROB, DX, DY = 0, 1, 2
NO_CLUSTER = -1


@dataclass
class GridTargets:
    """Training targets of one mask."""

    estimation: np.ndarray  # (3, H/8, W/8) float32: probability, x offset, y offset
    cluster: np.ndarray  # (H/8, W/8) int64: 0 / 1 at waypoint cells, NO_CLUSTER elsewhere


def cell_of(xy: np.ndarray) -> np.ndarray:
    """Cell (column, row) index of each position."""
    return np.floor((np.asarray(xy, float) + 0.5) / CELL).astype(np.int64)


def encode(xy: np.ndarray, labels: np.ndarray, shape: tuple[int, int]) -> GridTargets:
    """Targets for waypoints ``xy`` (N, 2) with cluster ``labels`` on a mask of ``shape`` (H, W) px.

    Waypoints outside the mask are dropped. Where two share a cell the later one wins, as a cell can
    hold one waypoint (about 1% of waypoints in the real dev sets).
    """
    rows, cols = shape[0] // CELL, shape[1] // CELL
    estimation = np.zeros((3, rows, cols), np.float32)
    cluster = np.full((rows, cols), NO_CLUSTER, np.int64)
    xy = np.asarray(xy, float).reshape(-1, 2)
    cells = cell_of(xy)
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < cols) & (cells[:, 1] >= 0) & (cells[:, 1] < rows)
    xy, cells, labels = xy[inside], cells[inside], np.asarray(labels)[inside]
    offsets = (xy + 0.5 - cells * CELL - HALF) / HALF
    cj, ci = cells[:, 0], cells[:, 1]
    estimation[PROB, ci, cj] = 1.0
    estimation[DX, ci, cj] = offsets[:, 0]
    estimation[DY, ci, cj] = offsets[:, 1]
    cluster[ci, cj] = labels
    return GridTargets(estimation, cluster)


@dataclass
class Detections:
    """Waypoints decoded from one estimation output, strongest first."""

    xy: np.ndarray  # (N, 2) float px
    confidence: np.ndarray  # (N,)
    cells: np.ndarray  # (N, 2) int (row, column) of the cell each came from


def decode(estimation: np.ndarray, min_confidence: float = 0.4, suppression_px: float = 8.0) -> Detections:
    """Cells at or above ``min_confidence`` -> positions, then keep the strongest of each group.

    Suppression walks the detections in decreasing confidence and drops every one within
    ``suppression_px`` of a detection already kept (t_sup of the paper).
    """
    prob = estimation[PROB]
    ci, cj = np.nonzero(prob >= min_confidence)
    confidence = prob[ci, cj].astype(np.float64)
    order = np.argsort(-confidence, kind="stable")
    ci, cj, confidence = ci[order], cj[order], confidence[order]
    xy = np.stack(
        [
            cj * CELL + HALF - 0.5 + estimation[DX, ci, cj] * HALF,
            ci * CELL + HALF - 0.5 + estimation[DY, ci, cj] * HALF,
        ],
        axis=1,
    ).astype(np.float64)
    keep = suppress(xy, suppression_px)
    return Detections(xy[keep], confidence[keep], np.stack([ci, cj], 1)[keep])


def suppress(xy_by_confidence: np.ndarray, radius: float) -> np.ndarray:
    """Indices of the points kept by greedy suppression; input sorted by decreasing confidence."""
    n = len(xy_by_confidence)
    if n == 0 or radius <= 0:
        return np.arange(n)
    # Strictly within the radius, so two waypoints exactly t_sup apart both survive.
    near = cKDTree(xy_by_confidence).query_ball_point(xy_by_confidence, r=np.nextafter(radius, 0))
    dropped = np.zeros(n, bool)
    kept = []
    for i in range(n):
        if dropped[i]:
            continue
        kept.append(i)
        dropped[near[i]] = True
    return np.array(kept, dtype=np.int64)
