"""The synthetic field generator: determinism, geometry of the ground truth, the CLI."""

import subprocess
import sys

import numpy as np
import pytest

from headland.edge.grid import cell_of
from headland.edge.labelled import iter_folder
from headland.models.fields import generate_field, lane_ends
from headland.models.generate import generate_folder


def test_same_seed_same_field_other_seed_other_field():
    a, b = generate_field(7, 3, "mixed"), generate_field(7, 3, "mixed")
    assert np.array_equal(a.mask, b.mask)
    assert np.array_equal(a.waypoints, b.waypoints)
    c = generate_field(8, 3, "mixed")
    assert not np.array_equal(a.mask, c.mask)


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
                gap = np.min(np.linalg.norm(mirrored[:, None] - b[None], axis=2))
                assert gap < 1.0
                # At the lane's end: no farther from one of the two row ends than they are apart.
                ends_apart = np.linalg.norm(a[end] - b[end])
                assert min(np.linalg.norm(a[end] - wp), np.linalg.norm(b[end] - wp)) <= ends_apart / 2 + 1.0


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
