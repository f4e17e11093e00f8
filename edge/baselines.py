"""The DeepWay headland split, the geometric baseline the ClusterWay paper compares against.

DeepWay groups waypoints without learned embeddings: DBSCAN on positions finds chains of
waypoints along each headland, its radius adapted when the result looks degenerate, and the chains
are then merged into two headlands by where they sit along the rows, whose heading comes from a
probabilistic Hough transform of the mask. (The naive K-means on positions is
``edge.clustering.split_by_position``.)
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from sklearn.cluster import DBSCAN

EPS_PX = 40.0  # DeepWay's DBSCAN radius
EPS_STEP_PX = 5.0
EPS_RANGE_PX = (10.0, 120.0)
# Hough settings for rows drawn 2-4 px wide on an 800 px field: segments of 40 px or more.
HOUGH_THRESHOLD = 40
HOUGH_MIN_LENGTH_PX = 40
HOUGH_MAX_GAP_PX = 10


def row_angle(mask: np.ndarray) -> float | None:
    """Dominant row heading in [0, pi) radians (x = column, y = row), or None without line segments.

    Segments vote with their length on the doubled angle, so headings near 0 and near pi agree.
    """
    segments = cv2.HoughLinesP(
        np.asarray(mask, np.uint8) * 255, 1, math.pi / 180, HOUGH_THRESHOLD,
        minLineLength=HOUGH_MIN_LENGTH_PX, maxLineGap=HOUGH_MAX_GAP_PX,
    )  # fmt: skip
    # OpenCV 4 returns (N, 1, 4) or None, OpenCV 5 (N, 4), possibly (0, 4).
    if segments is None or segments.size == 0:
        return None
    x0, y0, x1, y1 = segments.reshape(-1, 4).T.astype(np.float64)
    length = np.hypot(x1 - x0, y1 - y0)
    doubled = 2 * np.arctan2(y1 - y0, x1 - x0)
    return float(np.arctan2((length * np.sin(doubled)).sum(), (length * np.cos(doubled)).sum()) / 2 % math.pi)


def _degeneracy(labels: np.ndarray) -> int:
    """-1: too few clusters (headlands joined), +1: fragmented (the two largest hold under half), 0: fine."""
    sizes = np.sort(np.bincount(labels))[::-1]
    if len(sizes) < 2:
        return -1
    return 1 if sizes[:2].sum() < 0.5 * labels.size else 0


def adaptive_dbscan(xy: np.ndarray, eps: float = EPS_PX) -> np.ndarray:
    """DBSCAN cluster ids, the radius moved by 5 px until the clusters stop looking degenerate.

    Every point belongs to a cluster (min_samples 1). The search stops at the range ends or when it
    would turn back, keeping the last result.
    """
    direction = 0
    while True:
        labels = DBSCAN(eps=eps, min_samples=1).fit_predict(xy)
        verdict = _degeneracy(labels)
        step = verdict  # too few clusters: shrink the radius; fragmented: grow it
        if (
            verdict == 0
            or step == -direction
            or not EPS_RANGE_PX[0] <= eps + step * EPS_STEP_PX <= EPS_RANGE_PX[1]
        ):
            return labels
        direction = step
        eps += step * EPS_STEP_PX


def merge_along_rows(groups: np.ndarray, along: np.ndarray) -> np.ndarray:
    """Two headlands from clusters: cut the clusters, ordered by their mean position along the rows,
    at the widest gap. A headland runs across the rows, so its pieces share that position.
    """
    ids = np.unique(groups)
    if len(ids) < 2:  # one chain: cut the points themselves
        groups, ids = np.arange(len(along)), np.arange(len(along))
    centre = np.array([along[groups == i].mean() for i in ids])
    order = np.argsort(centre, kind="stable")
    cut = int(np.argmax(np.diff(centre[order])))
    far_side = set(ids[order[cut + 1 :]].tolist())
    return np.array([g in far_side for g in groups], np.int64)


def deepway_split(xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Labels 0 / 1 for waypoints ``xy`` (N, 2) of ``mask`` (H, W): DBSCAN, then the geometric merge."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if len(np.unique(xy, axis=0)) < 2:
        return np.zeros(len(xy), np.int64)
    angle = row_angle(mask)
    if angle is None:
        # No straight stretch of row to measure: take the rows across the waypoints' main spread,
        # which runs along the headlands.
        _, _, axes = np.linalg.svd(xy - xy.mean(axis=0), full_matrices=False)
        heading = np.array([-axes[0, 1], axes[0, 0]])
    else:
        heading = np.array([math.cos(angle), math.sin(angle)])
    return merge_along_rows(adaptive_dbscan(xy), xy @ heading)
