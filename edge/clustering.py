"""Split detected waypoints into the two headlands."""

from __future__ import annotations

import numpy as np
from sklearn.cluster import KMeans

SEED = 0  # fixed so that the same mask always gives the same split


def split_by_embedding(embeddings: np.ndarray) -> np.ndarray:
    """Labels 0 / 1 from 2-centroid K-means on L2-normalised embeddings (ClusterWay).

    Fewer than two waypoints cannot be split: every one gets label 0.
    """
    embeddings = np.asarray(embeddings, np.float64)
    if len(embeddings) < 2:
        return np.zeros(len(embeddings), np.int64)
    unit = embeddings / np.maximum(np.linalg.norm(embeddings, axis=1, keepdims=True), 1e-12)
    return _two_means(unit)


def split_by_position(xy: np.ndarray) -> np.ndarray:
    """Labels from 2-centroid K-means on image positions: the paper's naive baseline."""
    xy = np.asarray(xy, np.float64)
    if len(xy) < 2:
        return np.zeros(len(xy), np.int64)
    return _two_means(xy)


def _two_means(points: np.ndarray) -> np.ndarray:
    if len(np.unique(points, axis=0)) < 2:
        return np.zeros(len(points), np.int64)
    return KMeans(n_clusters=2, n_init=4, random_state=SEED).fit_predict(points).astype(np.int64)
