"""Waypoints <-> output grid: exact round trip, collisions, suppression."""

import numpy as np

from headland.edge.grid import CELL, NO_CLUSTER, decode, encode, suppress
from headland.models.fields import generate_field


def test_round_trip_every_waypoint_of_100_fields():
    worst = 0.0
    for index in range(100):
        f = generate_field(21, index, "mixed")
        target = encode(f.waypoints, f.labels, f.mask.shape)
        assert target.estimation.shape == (3, 100, 100)
        assert np.all(np.abs(target.estimation[1:]) <= 1.0)  # reachable by tanh's range
        found = decode(target.estimation, min_confidence=0.5, suppression_px=0)
        assert len(found.xy) == len(f.waypoints)
        d = np.linalg.norm(f.waypoints[:, None] - found.xy[None], axis=2).min(axis=1)
        worst = max(worst, d.max())
        cl = target.cluster[found.cells[:, 0], found.cells[:, 1]]
        nearest = np.linalg.norm(found.xy[:, None] - f.waypoints[None], axis=2).argmin(axis=1)
        assert np.array_equal(cl, f.labels[nearest])
    assert worst < 0.5


def test_cell_edges_and_the_pixel_centre_convention():
    xy = np.array([[0.0, 0.0], [7.0, 60.0], [7.49, 20.0], [-0.5, 40.0], [799.0, 799.0]])  # one per cell
    target = encode(xy, np.zeros(len(xy), int), (800, 800))
    found = decode(target.estimation, 0.5, 0)
    got = found.xy[np.lexsort((found.xy[:, 0], found.xy[:, 1]))]
    want = xy[np.lexsort((xy[:, 0], xy[:, 1]))]
    assert np.allclose(got, want, atol=1e-5)
    assert target.estimation[0, 0, 0] == 1 and target.estimation[0, 99, 99] == 1


def test_points_outside_the_mask_are_dropped_and_empty_is_empty():
    target = encode(np.array([[900.0, 10.0], [-5.0, 4.0]]), np.array([0, 1]), (800, 800))
    assert target.estimation[0].sum() == 0
    assert np.all(target.cluster == NO_CLUSTER)
    assert len(decode(target.estimation).xy) == 0


def test_confidence_threshold_and_suppression():
    est = np.zeros((3, 4, 4), np.float32)
    est[0, 0, 0], est[0, 0, 1], est[0, 2, 2], est[0, 3, 3] = 0.9, 0.8, 0.5, 0.3
    found = decode(est, min_confidence=0.4, suppression_px=8.0)
    # Cells (0,0) and (0,1) are 8 px apart: exactly t_sup, so both stay; (3,3) is under t_p.
    assert len(found.xy) == 3
    assert np.allclose(found.confidence, [0.9, 0.8, 0.5])
    found = decode(est, min_confidence=0.4, suppression_px=8.5)
    assert np.allclose(found.confidence, [0.9, 0.5])


def test_suppression_keeps_the_strongest_of_a_chain():
    # a-b and b-c are within radius, a-c is not: greedy keeps a, drops b, keeps c.
    xy = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])
    assert list(suppress(xy, 6.0)) == [0, 2]
    assert CELL == 8


def sklearn_suppress(xy: np.ndarray, radius: float) -> list[int]:
    """The former suppression, on sklearn's radius neighbours: the reference for the cKDTree one."""
    from sklearn.neighbors import NearestNeighbors

    near = (
        NearestNeighbors(radius=radius)
        .fit(xy)
        .radius_neighbors(xy, radius=np.nextafter(radius, 0), return_distance=False)
    )
    dropped, kept = np.zeros(len(xy), bool), []
    for i in range(len(xy)):
        if not dropped[i]:
            kept.append(i)
            dropped[near[i]] = True
    return kept


def test_suppression_matches_sklearns_radius_neighbours():
    rng = np.random.default_rng(3)
    for index in range(60):
        n = int(rng.integers(1, 400))
        if index % 2:  # on the lattice of cell centres: many pairs exactly 8 px apart
            xy = (rng.integers(0, 30, (n, 2)) * CELL + 3.5).astype(float)
        else:
            xy = rng.uniform(0, 200, (n, 2))
        for radius in (6.0, 8.0, 8.5):
            assert list(suppress(xy, radius)) == sklearn_suppress(xy, radius)
