"""The trained model in the repository: it loads, and still finds the waypoints of labelled fields."""

from pathlib import Path

import pytest

from headland.edge.labelled import iter_folder, read_waypoints
from headland.models.evaluate import evaluate_model
from headland.models.network import parameter_count
from headland.models.train import load_weights

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "models" / "clusterway.pt"
DEV = ROOT.parent / "shared" / "data" / "synth-curved-dev"


def test_shipped_checkpoint_is_small_and_says_where_it_came_from():
    model, info = load_weights(CHECKPOINT)
    assert parameter_count(model) == 72_818
    assert CHECKPOINT.stat().st_size < 400_000
    assert info["generator_version"] and info["train_data"] and info["stage"] == 2


@pytest.mark.skipif(not DEV.is_dir(), reason="../shared/data is not beside the repository")
def test_shipped_checkpoint_reaches_ap8_on_twenty_fixed_curved_masks():
    names = sorted(read_waypoints(DEV))[:20]
    model, _ = load_weights(CHECKPOINT)
    scores = evaluate_model(model, iter_folder(DEV, names), progress=False)
    assert scores["AP_8"] >= 0.9, scores
