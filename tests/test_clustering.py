"""The headland split: the numpy 2-means gives sklearn's KMeans labels, numbering included."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import KMeans

from headland.edge.clustering import SEED, split_by_embedding, split_by_position, two_means


def sklearn_labels(points: np.ndarray) -> np.ndarray:
    return KMeans(n_clusters=2, n_init=4, random_state=SEED).fit_predict(points)


def point_sets():
    """Embedding-like and position-like sets: separated, overlapping, duplicated, tiny."""
    rng = np.random.default_rng(14)
    for index in range(300):
        n = int(rng.integers(2, 120))
        dim = (2, 3, 3, 16)[index % 4]
        kind = index % 5
        if kind == 0:  # two well-separated headlands
            centres = rng.normal(size=(2, dim)) * 3
            points = centres[rng.integers(0, 2, n)] + rng.normal(scale=0.3, size=(n, dim))
        elif kind == 1:  # one blob: the split is arbitrary, starts disagree
            points = rng.normal(size=(n, dim))
        elif kind == 2:  # few distinct values, many duplicates
            points = rng.integers(0, 3, size=(n, dim)).astype(float)
        elif kind == 3:  # unit vectors, as the embeddings are
            points = rng.normal(size=(n, dim)) + rng.normal(size=dim)
            points /= np.linalg.norm(points, axis=1, keepdims=True)
        else:  # pixel positions of two headlands of a field
            points = np.concatenate(
                [rng.uniform(0, 800, (n, 1)), rng.integers(0, 2, (n, 1)) * 600 + rng.normal(100, 20, (n, 1))],
                axis=1,
            )
        yield points


def test_two_means_gives_sklearns_labels():
    sets = list(point_sets())
    differing = [i for i, p in enumerate(sets) if not np.array_equal(two_means(p), sklearn_labels(p))]
    assert differing == []


@pytest.mark.parametrize("n", [0, 1])
def test_fewer_than_two_waypoints_get_label_zero(n):
    assert split_by_embedding(np.ones((n, 3))).tolist() == [0] * n
    assert split_by_position(np.ones((n, 2))).tolist() == [0] * n


def test_identical_points_are_not_split():
    assert two_means(np.ones((5, 3))).tolist() == [0] * 5


def test_two_headlands_are_split_apart():
    rng = np.random.default_rng(0)
    top = rng.normal((0, 1, 0), 0.05, (20, 3))
    bottom = rng.normal((0, -1, 0), 0.05, (20, 3))
    labels = split_by_embedding(np.concatenate([top, bottom]))
    assert len(set(labels[:20])) == 1 and len(set(labels[20:])) == 1 and labels[0] != labels[20]
