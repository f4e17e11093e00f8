"""The headland split refined by the mask's lanes (mission.headland_split, method "lanes")."""

from pathlib import Path

import numpy as np
import pytest

from headland.edge.evaluate import DEFAULT_METHOD, evaluate_folder
from headland.edge.inference import METHODS, WaypointModel
from headland.edge.labelled import iter_folder
from headland.edge.metrics import clustering_scores, evaluate
from headland.mission.headland_split import lane_split, split_by_lanes
from headland.mission.lane_mouths import refine_positions
from headland.mission.lanes import find_lanes

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
MODEL = ROOT / "models" / "clusterway.onnx"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is not beside the repository")


def _accuracy(labels: np.ndarray, truth: np.ndarray) -> float:
    agree = float(np.mean(labels == truth))
    return max(agree, 1 - agree)


def _two_blocks() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two blocks of straight rows, one above the other, with a headland between them; the true
    lane ends (x, y px) and headland labels: each block's top ends 0, bottom ends 1."""
    mask = np.zeros((400, 300), bool)
    xy, labels = [], []
    for top, bottom in ((30, 170), (230, 370)):
        xs = np.arange(40, 261, 20)
        for x in xs:
            mask[top : bottom + 1, x - 1 : x + 2] = True
        for x in xs[:-1] + 10:
            xy += [(x, top), (x, bottom)]
            labels += [0, 1]
    return mask, np.array(xy, float), np.array(labels)


def test_wrong_labels_are_outvoted_within_a_block():
    mask, xy, truth = _two_blocks()
    noisy = truth.copy()
    noisy[[0, 3, 6, 9, 25, 26]] ^= 1  # a few of each block's ends named wrong
    split = lane_split(mask, xy, noisy)
    assert len(split.pairing.lanes) == 22
    np.testing.assert_array_equal(split.labels, truth)
    # the two ends of one lane face opposite headlands
    ends = split.side_of_end.reshape(-1, 2)
    assert (ends[:, 0] != ends[:, 1]).all()


def test_each_block_follows_its_own_waypoints():
    """The blocks share no row and their facing mouths open toward each other: nothing in the
    mask says how one block's headlands name the other's, so each block takes its waypoints' word."""
    mask, xy, truth = _two_blocks()
    lower = np.arange(len(xy)) >= len(xy) // 2
    named = np.where(lower, 1 - truth, truth)  # the network calls the lower block the other way
    split = lane_split(mask, xy, named)
    assert split.block_of_lane.max() == 1
    np.testing.assert_array_equal(split.labels, named)


def test_waypoints_off_every_lane_end_keep_their_label():
    mask, xy, truth = _two_blocks()
    stray = np.array([[150.0, 200.0], [5.0, 5.0]])
    labels = split_by_lanes(mask, np.vstack([xy, stray]), np.concatenate([1 - truth, [1, 0]]))
    assert labels[-2:].tolist() == [1, 0]
    assert _accuracy(labels[:-2], truth) == 1.0
    assert split_by_lanes(mask, np.zeros((0, 2)), np.zeros(0, int)).shape == (0,)
    assert split_by_lanes(np.zeros((50, 50), bool), xy[:3], truth[:3]).tolist() == truth[:3].tolist()


@needs_data
@pytest.mark.parametrize("folder", ["real-curved-dev", "real-straight-dev"])
def test_a_third_of_the_labels_flipped_on_real_fields_are_put_right(folder):
    """The labelled lane ends of real fields, 30 % of their labels flipped at random: the lanes of
    the mask put (nearly) all of them right."""
    rng = np.random.default_rng(15)
    accuracy = []
    for item in iter_folder(DATA / folder):
        noisy = item.labels ^ (rng.random(len(item.labels)) < 0.3)
        accuracy.append(_accuracy(split_by_lanes(item.mask, item.waypoints, noisy), item.labels))
    assert np.mean(accuracy) >= 0.99, accuracy
    assert np.mean(np.array(accuracy) == 1.0) >= 0.85, accuracy


@needs_data
def test_lanes_is_the_default_and_beats_the_network_alone_on_real_curved_fields():
    assert DEFAULT_METHOD == "lanes" and "lanes" in METHODS and "contrastive" in METHODS
    model = WaypointModel(MODEL, threads=1)
    folder = DATA / "real-curved-dev"
    scores = {}
    for method in ("lanes", "contrastive"):
        results = evaluate_folder(model, folder, method, progress=False)
        scores[method] = evaluate([r.image for r in results], cluster_min_conf=model.info.t_p)
        # every mask: the refined split is never worse than the raw one by more than one waypoint
        if method == "lanes":
            lanes_err = [r.scores["clust_err"] for r in results]
        else:
            raw_err = [r.scores["clust_err"] for r in results]
    assert scores["lanes"]["adj_acc"] >= 0.95 and scores["lanes"]["clust_err"] <= 1.0, scores
    assert scores["lanes"]["adj_acc"] > scores["contrastive"]["adj_acc"], scores
    assert all(a <= b + 1 for a, b in zip(lanes_err, raw_err, strict=True))
    # the waypoints at lane ends moved onto the mouths the mask shows: closer to the labels
    assert scores["lanes"]["AP_2"] >= scores["contrastive"]["AP_2"] + 0.1, scores
    assert scores["lanes"]["AP_4"] > scores["contrastive"]["AP_4"], scores
    assert scores["lanes"]["AP_8"] >= scores["contrastive"]["AP_8"], scores


def test_clustering_scores_see_a_lane_consistent_split_as_perfect():
    mask, xy, truth = _two_blocks()
    adj, err = clustering_scores(xy, truth, xy, split_by_lanes(mask, xy, truth))
    assert adj == 1.0 and err == 0


def test_the_strongest_waypoint_at_a_lane_end_moves_onto_its_mouth():
    """Lane ends of the two blocks (the middle between two rows at their ends), the network's
    guesses off by 3 px across and 2 px along: across the lane the mask puts them right, along
    it they move halfway to the lane's end."""
    mask, xy, truth = _two_blocks()
    pairing = find_lanes(mask, xy, truth)
    outward = np.where(truth[:, None] == 0, [0.0, -1.0], [0.0, 1.0])  # top ends open up
    guess = xy + [3.0, 0.0] + 2.0 * outward
    weak = xy[:1] + [2.0, 2.0]  # a weaker detection at the first lane end
    moved = refine_positions(pairing, np.vstack([guess, weak]), np.r_[np.full(len(xy), 0.9), 0.2])
    np.testing.assert_allclose(moved[-1], weak[0])  # a lane end has one waypoint: the strongest
    moved = moved[:-1]
    across = np.abs(moved[:, 0] - xy[:, 0])
    assert across.max() < 0.5, across
    along = np.abs(moved[:, 1] - xy[:, 1])
    assert along.max() < 1.6 and along.mean() < np.abs(guess[:, 1] - xy[:, 1]).mean() - 0.5, along
    # off every lane end: as given
    far = np.array([[150.0, 200.0]])
    np.testing.assert_array_equal(refine_positions(pairing, far, np.ones(1)), far)


def test_headland_evaluate_defaults_to_lanes_and_keeps_the_raw_split():
    from headland.edge.cli import build_parser

    args = build_parser().parse_args(["evaluate", "--model", "m.onnx", "--data", "d"])
    assert args.method == "lanes" == DEFAULT_METHOD
    raw = build_parser().parse_args(
        ["evaluate", "--model", "m.onnx", "--data", "d", "--method", "contrastive"]
    )
    assert raw.method == "contrastive" and "contrastive" in METHODS
