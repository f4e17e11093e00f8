import csv
import math
from pathlib import Path

import numpy as np
import pytest

from headland.edge.metrics import (
    AP_RADII,
    ImageEval,
    average_precision,
    clustering_scores,
    evaluate,
    format_table,
    match_predictions,
)

DATA = Path(__file__).parents[2] / "shared" / "data"


def _grid_image(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    # two rows of points 40 px apart, far more than any radius, so matches are unambiguous
    rng = np.random.default_rng(seed)
    xs = np.arange(0, 400, 40, dtype=float)
    gt_xy = np.concatenate(
        [np.stack([xs, np.full_like(xs, 100.0)], 1), np.stack([xs, np.full_like(xs, 160.0)], 1)]
    )
    gt_label = np.repeat([0, 1], len(xs))
    return gt_xy + rng.uniform(-1, 1, gt_xy.shape), gt_label


def _self_eval(shift=(0.0, 0.0), swap=False) -> dict[str, float]:
    images = []
    for seed in range(3):
        gt_xy, gt_label = _grid_image(seed)
        conf = np.linspace(0.9, 0.5, len(gt_xy))
        pred_label = 1 - gt_label if swap else gt_label
        images.append(ImageEval(gt_xy, gt_label, gt_xy + np.asarray(shift), conf, pred_label))
    return evaluate(images)


def test_ground_truth_against_itself_is_perfect():
    scores = _self_eval()
    for r in AP_RADII:
        assert scores[f"AP_{r}"] == pytest.approx(1.0)
    assert scores["adj_acc"] == pytest.approx(1.0)
    assert scores["clust_err"] == 0.0


def test_swapped_cluster_names_are_still_perfect():
    scores = _self_eval(swap=True)
    assert scores["adj_acc"] == pytest.approx(1.0)
    assert scores["clust_err"] == 0.0


def test_axis_shift_of_3_5_px_matches_from_radius_4():
    scores = _self_eval(shift=(3.5, 0.0))
    assert [scores[f"AP_{r}"] for r in AP_RADII] == pytest.approx([0, 0, 1, 1, 1])


def test_diagonal_shift_uses_euclidean_distance():
    # (3, 3) is 4.24 px away: within 6 but not 4, though each coordinate differs by only 3
    scores = _self_eval(shift=(3.0, 3.0))
    assert [scores[f"AP_{r}"] for r in AP_RADII] == pytest.approx([0, 0, 0, 1, 1])


def test_empty_predictions_give_zero():
    gt_xy, gt_label = _grid_image()
    assert not match_predictions(gt_xy, np.zeros((0, 2)), 8).any()
    assert average_precision([(gt_xy, np.zeros((0, 2)), np.zeros(0))], 8) == 0.0
    scores = evaluate([ImageEval(gt_xy, gt_label, np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int))])
    assert all(scores[f"AP_{r}"] == 0.0 for r in AP_RADII)
    # no detections is chance, and the error is the worst G detections could have made
    assert scores["adj_acc"] == 0.0
    assert scores["clust_err"] == len(gt_xy) // 2


def test_no_ground_truth_gives_zero_ap():
    assert average_precision([(np.zeros((0, 2)), np.array([[1.0, 1.0]]), np.array([0.9]))], 8) == 0.0


def test_hand_checked_ap():
    gt = np.array([[0.0, 0.0], [10.0, 0.0]])
    pred = np.array([[0.5, 0.0], [50.0, 50.0], [10.0, 1.0]])
    conf = np.array([0.9, 0.8, 0.7])
    # ranks: TP (P=1, R=1/2), FP (P=1/2, R=1/2), TP (P=2/3, R=1)
    # AP = 1/2 * 1 + 0 * 1/2 + 1/2 * 2/3 = 5/6
    assert match_predictions(gt, pred, 2).tolist() == [True, False, True]
    assert average_precision([(gt, pred, conf)], 2) == pytest.approx(5 / 6)
    # the TP at rank 3 is 1 px off, so at r=0.75 only rank 1 counts: AP = 1/2 * 1
    assert average_precision([(gt, pred, conf)], 0.75) == pytest.approx(0.5)


def test_predictions_are_pooled_over_images_not_averaged():
    one = (np.array([[0.0, 0.0]]), np.array([[0.0, 0.0]]), np.array([0.5]))
    two = (np.array([[0.0, 0.0]]), np.array([[0.0, 0.0], [20.0, 20.0]]), np.array([0.9, 0.7]))
    # pooled ranks: 0.9 TP (P=1, R=1/2), 0.7 FP, 0.5 TP (P=2/3, R=1) -> 5/6; per-image mean would be 1
    assert average_precision([one, two], 4) == pytest.approx(5 / 6)


def test_no_fallback_to_second_nearest_prediction():
    gt = np.array([[0.0, 0.0], [2.0, 0.0]])
    pred = np.array([[0.8, 0.0], [4.0, 0.0]])
    # both points are nearest to pred 0; point 0 is closer (0.8 < 1.2) and claims it, and point 1 gets
    # nothing although pred 1 is only 2 px away
    assert match_predictions(gt, pred, 3).tolist() == [True, False]
    assert average_precision([(gt, pred, np.array([0.9, 0.8]))], 3) == pytest.approx(0.5)


def test_one_wrong_label_out_of_four():
    gt = np.array([[0.0, 0.0], [0.0, 50.0], [50.0, 0.0], [50.0, 50.0]])
    adj, err = clustering_scores(gt, np.array([0, 0, 1, 1]), gt + 1.0, np.array([0, 0, 1, 0]))
    assert adj == pytest.approx(0.5)  # acc = max(3/4, 1/4)
    assert err == 1


def test_cluster_min_conf_selects_predictions():
    gt = np.array([[0.0, 0.0], [50.0, 0.0]])
    labels = np.array([0, 1])
    pred = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 1.0]])
    # the wrong label sits on the low-confidence prediction, so only the floor decides if it counts
    image = ImageEval(gt, labels, pred, np.array([0.9, 0.9, 0.2]), np.array([0, 1, 0]))
    assert evaluate([image])["adj_acc"] == pytest.approx(1.0)
    low = evaluate([image], cluster_min_conf=0.1)
    assert low["adj_acc"] == pytest.approx(1 / 3)
    assert low["clust_err"] == 1.0


def test_unlabelled_images_skip_clustering():
    gt_xy, gt_label = _grid_image()
    scores = evaluate([ImageEval(gt_xy, gt_label, gt_xy, np.ones(len(gt_xy)))])
    assert scores["AP_2"] == pytest.approx(1.0)
    assert math.isnan(scores["adj_acc"]) and math.isnan(scores["clust_err"])


def _read_waypoints(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    points: dict[str, list[tuple[float, float, int]]] = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            points.setdefault(row["N_img"], []).append(
                (float(row["x_wp"]), float(row["y_wp"]), int(row["class"]))
            )
    return [(np.array(p)[:, :2], np.array(p)[:, 2].astype(int)) for p in points.values()]


def test_jittered_real_ground_truth_ap_grows_with_radius():
    path = DATA / "real-straight-dev" / "waypoints.csv"
    if not path.exists():
        pytest.skip(f"labelled data not found at {path}")
    rng = np.random.default_rng(0)
    images = [
        ImageEval(xy, label, xy + rng.normal(0, 2, xy.shape), rng.uniform(0.05, 1, len(xy)), label)
        for xy, label in _read_waypoints(path)
    ]
    assert len(images) > 1
    scores = evaluate(images)
    aps = [scores[f"AP_{r}"] for r in AP_RADII]
    assert aps == sorted(aps)
    assert aps[-1] > aps[0]
    assert 0 < aps[0] < 1
    assert scores["adj_acc"] > 0.9


def test_format_table():
    run = {**{f"AP_{r}": 0.5 for r in AP_RADII}, "adj_acc": 0.9, "clust_err": 1.25}
    rows = {"real-straight": [run, {**run, "AP_2": 0.7}], "synth-curved": [run]}
    table = format_table(rows)
    lines = table.splitlines()
    assert len(lines) == 2 + len(rows)  # header, rule, one line per name
    assert "±" in table
    assert "0.600 ± 0.100" in lines[2]  # population std of (0.5, 0.7)
    assert "1.25 ± 0.00" in lines[3]
    assert lines[3].startswith("synth-curved")
