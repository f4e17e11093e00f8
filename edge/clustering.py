"""Split detected waypoints into the two headlands.

The split is 2-centroid K-means (k-means++ seeding, 4 starts, seed 0, Lloyd iterations), written
in numpy for two centroids. It follows scikit-learn's ``KMeans(n_clusters=2, n_init=4,
random_state=0)`` step for step (same random draws, same tie rules, same choice among starts), so
the labels, their numbering included, are the ones sklearn gives: ``tests/test_clustering.py``
compares the two. Written out because sklearn's OpenMP threads cost 1.4 ms on ~50 points on an
idle core and up to 50 ms on a busy one, and importing sklearn costs about 1 s of start-up on a
small board.
"""

from __future__ import annotations

import numpy as np

SEED = 0  # fixed so that the same mask always gives the same split
STARTS = 4  # k-means++ starts; the best by inertia is kept
MAX_ITER = 300
TOL = 1e-4  # relative to the mean variance of the points, as sklearn's tol


def split_by_embedding(embeddings: np.ndarray) -> np.ndarray:
    """Labels 0 / 1 from 2-centroid K-means on L2-normalised embeddings (ClusterWay).

    Fewer than two waypoints cannot be split: every one gets label 0.
    """
    embeddings = np.asarray(embeddings, np.float64)
    if len(embeddings) < 2:
        return np.zeros(len(embeddings), np.int64)
    unit = embeddings / np.maximum(np.linalg.norm(embeddings, axis=1, keepdims=True), 1e-12)
    return two_means(unit)


def split_by_position(xy: np.ndarray) -> np.ndarray:
    """Labels from 2-centroid K-means on image positions: the paper's naive baseline."""
    xy = np.asarray(xy, np.float64)
    if len(xy) < 2:
        return np.zeros(len(xy), np.int64)
    return two_means(xy)


def two_means(points: np.ndarray) -> np.ndarray:
    """Labels 0 / 1 of 2-centroid K-means on ``points`` (N, D); all 0 when fewer than 2 distinct."""
    points = np.array(points, np.float64)  # a copy: centred in place below
    if len(np.unique(points, axis=0)) < 2:
        return np.zeros(len(points), np.int64)
    tol = float(np.mean(np.var(points, axis=0))) * TOL
    points -= points.mean(axis=0)  # centred, as sklearn does, for accurate distances
    norms = np.einsum("ij,ij->i", points, points)
    random = np.random.RandomState(SEED)
    best_labels, best_inertia = None, None
    for _ in range(STARTS):
        labels, inertia = _lloyd(points, _seeds(points, norms, random), tol)
        # A start replaces the best only with a lower inertia AND another partition (sklearn's
        # rule: the same partition with rounding noise keeps the first start's numbering).
        if best_inertia is None or (inertia < best_inertia and not _same_partition(labels, best_labels)):
            best_labels, best_inertia = labels, inertia
    return best_labels.astype(np.int64)


def _sq_distances(centre: np.ndarray, points: np.ndarray, norms: np.ndarray) -> np.ndarray:
    """Squared distances (C, N) of centres (C, D) to points, expanded as sklearn computes them."""
    d = -2 * (centre @ points.T)
    d += np.einsum("ij,ij->i", centre, centre)[:, None]
    d += norms[None, :]
    return np.maximum(d, 0, out=d)


def _seeds(points: np.ndarray, norms: np.ndarray, random: np.random.RandomState) -> np.ndarray:
    """k-means++ for two centres with sklearn's draws: 2 + int(log 2) = 2 candidates for the second."""
    n = len(points)
    weight = np.ones(n)
    first = random.choice(n, p=weight / weight.sum())
    closest = _sq_distances(points[first][None], points, norms)[0]
    potential = closest @ weight
    draws = random.uniform(size=2) * potential
    candidates = np.searchsorted(np.cumsum(weight * closest), draws)
    np.clip(candidates, None, n - 1, out=candidates)
    to_candidates = np.minimum(closest, _sq_distances(points[candidates], points, norms))
    second = candidates[np.argmin(to_candidates @ weight)]
    return points[[first, second]].copy()


def _assign(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    # |c|^2 - 2 x.c per point and centre; a tie goes to centre 0.
    d = np.einsum("ij,ij->i", centres, centres)[None, :] - 2 * (points @ centres.T)
    return (d[:, 1] < d[:, 0]).astype(np.int32)


def _means(points: np.ndarray, labels: np.ndarray, centres: np.ndarray) -> np.ndarray:
    new = centres.copy()
    for j in (0, 1):
        members = labels == j
        count = int(members.sum())
        # With two centres neither cluster empties (a centre is the mean of its points, on its own
        # side of the bisector); sklearn would move an empty one, this keeps it in place.
        if count:
            new[j] = points[members].sum(axis=0) * (1.0 / count)
    return new


def _lloyd(points: np.ndarray, centres: np.ndarray, tol: float) -> tuple[np.ndarray, float]:
    """Lloyd iterations until the labels repeat or the centres move by tol or less (squared)."""
    labels_old = np.full(len(points), -1, np.int32)
    strict = False
    for _ in range(MAX_ITER):
        labels = _assign(points, centres)
        new = _means(points, labels, centres)
        shift = float((np.sqrt(((new - centres) ** 2).sum(axis=1)) ** 2).sum())
        centres = new
        if np.array_equal(labels, labels_old):
            strict = True
            break
        if shift <= tol:
            break
        labels_old = labels
    if not strict:
        labels = _assign(points, centres)  # labels that match the final centres
    inertia = float(((points - centres[labels]) ** 2).sum())
    return labels, inertia


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Two 0 / 1 labellings that split the points the same way, numbering aside."""
    return bool(np.array_equal(a, b) or np.array_equal(a, 1 - b))


def split_by_lanes(xy: np.ndarray, embeddings: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The embedding split made consistent with the lanes of ``mask`` (``mission.headland_split``):
    the split the planner acts on."""
    from headland.mission.headland_split import split_by_lanes as refine  # scipy, cv2: only when used

    return refine(mask, xy, split_by_embedding(embeddings))
