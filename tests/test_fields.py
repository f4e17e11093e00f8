"""The synthetic field generator: determinism, geometry of the ground truth, the CLI."""

import hashlib
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from headland.edge.grid import cell_of
from headland.edge.labelled import iter_folder
from headland.models.fields import (
    GENERATOR_VERSION,
    FieldConfig,
    _rows_keep_apart,
    generate_field,
    lane_ends,
)
from headland.models.generate import generate_folder


def test_same_seed_same_field_other_seed_other_field():
    a, b = generate_field(7, 3, "mixed"), generate_field(7, 3, "mixed")
    assert np.array_equal(a.mask, b.mask)
    assert np.array_equal(a.waypoints, b.waypoints)
    c = generate_field(8, 3, "mixed")
    assert not np.array_equal(a.mask, c.mask)


# Fields of series 2026, 0-5 straight and 0-5 curved: masks and waypoints to 0.01 px. Training
# caches are named by GENERATOR_VERSION, so a change that moves any field must bump it (and record
# the new fingerprint here); a speed-up must leave the fields as they are.
FINGERPRINTS = {"4": "31fe3fc86f2f0767"}


def test_the_fields_are_the_ones_recorded_for_this_generator_version():
    digest = hashlib.sha256()
    for kind in ("straight", "curved"):
        for index in range(6):
            f = generate_field(2026, index, kind)
            digest.update(np.packbits(f.mask).tobytes())
            digest.update(np.round(f.waypoints, 2).tobytes())
            digest.update(f.labels.tobytes())
    assert digest.hexdigest()[:16] == FINGERPRINTS[GENERATOR_VERSION]


def _narrowest_gap(rows):
    """Closest approach of neighbouring rows, every 3rd point, pair by pair: the rule's definition."""
    return min(
        np.min(np.linalg.norm(a[::3, None] - b[None, ::3], axis=2))
        for a, b in zip(rows[:-1], rows[1:], strict=True)
    )


def test_keeping_rows_apart_answers_as_checking_each_pair():
    # Three short rows 10 px apart, and a fourth that comes round their ends to pass 3 px from the
    # first: close to a row that is not its neighbour, which the one-search shortcut must not
    # mistake for a failure; then the same with it also too close to its neighbour.
    x = np.arange(0.0, 101.0)
    short = [np.stack([x, np.full_like(x, y)], 1) for y in (0.0, 10.0, 20.0)]
    around = np.concatenate(
        [
            np.stack([np.arange(0.0, 151.0), np.full(151, 30.0)], 1),
            np.stack([np.full(34, 150.0), np.arange(30.0, -4.0, -1.0)], 1),
            np.stack([np.arange(150.0, 49.0, -1.0), np.full(101, -3.0)], 1),
        ]
    )
    cases = [(short + [around], 5.0), (short + [around], 11.0)]
    for index in range(20):  # and generated curved fields, at gaps either side of their narrowest
        rows = generate_field(5, index, "curved").rows
        narrowest = _narrowest_gap(rows)
        cases += [(rows, narrowest * 0.99), (rows, narrowest * 1.01)]
    answers = [_rows_keep_apart(rows, gap) for rows, gap in cases]
    assert answers == [_narrowest_gap(rows) >= gap for rows, gap in cases]
    assert answers[:2] == [True, False]


@pytest.mark.parametrize("kind", ["straight", "curved"])
def test_ground_truth_geometry(kind):
    for index in range(25):
        f = generate_field(11, index, kind)
        n = len(f.rows)
        assert len(f.waypoints) == 2 * (n - 1)
        assert np.array_equal(f.labels, np.tile([0, 1], n - 1))  # start side, end side, lane by lane
        assert np.all((f.waypoints >= 0) & (f.waypoints < f.mask.shape[0]))
        assert len(np.unique(cell_of(f.waypoints), axis=0)) == len(f.waypoints)
        for lane, (a, b) in enumerate(zip(f.rows[:-1], f.rows[1:], strict=True)):
            for end, wp in zip((0, -1), f.waypoints[2 * lane : 2 * lane + 2], strict=True):
                # Between the two rows: the midpoint of a point of one row and a point of the other.
                mirrored = 2 * wp - a
                gap = cKDTree(b).query(mirrored)[0].min()
                assert gap < 1.0
                # At the lane's end: no farther from one of the two row ends than they are apart.
                ends_apart = np.linalg.norm(a[end] - b[end])
                assert min(np.linalg.norm(a[end] - wp), np.linalg.norm(b[end] - wp)) <= ends_apart / 2 + 1.0


def _lane_ends_inside_the_outline(f, spacings=2.0):
    """Share of lane ends more than ``spacings`` row spacings inside the convex hull of the rows."""
    hull = cv2.convexHull(np.concatenate(f.rows).astype(np.float32))
    depth = [cv2.pointPolygonTest(hull, (float(x), float(y)), True) for x, y in f.waypoints]
    return np.mean(np.array(depth) > spacings * f.spacing)


def test_ragged_fields_have_lane_ends_inside_their_outline():
    ragged, even = FieldConfig(ragged_prob=1.0), FieldConfig(ragged_prob=0.0)
    fields = {c: [generate_field(8, i, "mixed", c) for i in range(30)] for c in (ragged, even)}
    deep = {c: np.mean([_lane_ends_inside_the_outline(f) for f in fields[c]]) for c in fields}
    assert deep[ragged] > 0.15 and deep[even] < 0.05  # real dev masks: 0.16-0.20
    # No row is cut to a stub: what is left is at least two end distances long (points 1 px apart).
    assert min(len(r) for f in fields[ragged] for r in f.rows) >= 2 * ragged.min_end_distance


def test_rows_are_drawn_where_the_centrelines_run():
    f = generate_field(3, 0, "curved")
    points = np.rint(np.concatenate(f.rows)).astype(int)
    hit = f.mask[points[:, 1], points[:, 0]]
    assert hit.mean() > 0.97  # the rest are holes
    assert hit.mean() < 1.0 or f.mask.mean() > 0
    assert 0.01 < f.mask.mean() < 0.3


def test_curved_and_straight_fields_differ_in_shape():
    bends = []
    for kind in ("straight", "curved"):
        fields = [generate_field(5, i, kind) for i in range(10)]
        # Largest distance of a row's middle from the chord through its ends.
        dev = []
        for f in fields:
            r = f.rows[len(f.rows) // 2]
            chord = r[-1] - r[0]
            normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
            dev.append(np.max(np.abs((r - r[0]) @ normal)))
        bends.append(np.median(dev))
    assert bends[0] < 2.0 < bends[1]


def test_folder_in_the_shared_data_format(tmp_path):
    generate_folder(tmp_path, "mixed", 6, seed=4, workers=2)
    items = list(iter_folder(tmp_path))
    assert [it.name for it in items] == sorted(f"img{i}" for i in range(6))
    direct = generate_field(4, 2, "mixed")
    item = next(it for it in items if it.name == "img2")
    assert np.array_equal(item.mask, direct.mask)
    assert np.allclose(item.waypoints, direct.waypoints, atol=0.01)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--kind", "spiral", "--count", "2"], "unknown field kind 'spiral'"),
        (["--count", "0"], "must be at least 1"),
        (["--count", "two"], "not a whole number"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, args, message):
    run = subprocess.run(
        [sys.executable, "-m", "headland.edge.cli", "generate", *args, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2
    assert message in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1
    assert "Traceback" not in run.stderr


def test_cli_unwritable_out_dir(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    run = subprocess.run(
        [sys.executable, "-m", "headland.edge.cli", "generate", "--count", "1", "--out", str(blocker / "x")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2
    assert "cannot create output folder" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


def test_the_shorter_row_ends_the_lane_even_when_its_last_step_is_tiny():
    # Row b stops 50 px before row a; its last resampled step is 0.1 px and jitter swapped the two
    # points, so its nearest point to a's end is the last but one. The lane still ends at b's end.
    a = np.stack([np.arange(0.0, 201.0), np.zeros(201)], 1)
    b = np.stack([np.arange(0.0, 151.0), np.full(151, 20.0)], 1)
    b = np.concatenate([b, [[150.1, 20.0]]])[[*range(150), 151, 150]]
    waypoints, labels = lane_ends([a, b])
    assert list(labels) == [0, 1]
    assert np.allclose(waypoints[1], [150.0, 10.0], atol=0.2)  # midway from b's end to row a
