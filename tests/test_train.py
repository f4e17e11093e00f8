"""Training: a short run learns, and a resumed run continues exactly where it stopped."""

import csv
from dataclasses import replace

import numpy as np
import pytest
import torch

from headland.models.losses import estimation_loss
from headland.models.network import WaypointNet
from headland.models.train import FieldBank, TrainConfig, field_folder, load_weights, train


def _config(tmp_path, run: str, **kw) -> TrainConfig:
    base = TrainConfig(
        run_dir=str(tmp_path / run),
        cache_dir=str(tmp_path / "cache"),
        train_count=12,
        val_count=2,
        stage1_steps=30,
        stage2_steps=0,
        batch=4,
        crop=64,  # tiny 64x64 fields cut around the headlands
        val_every=1000,
        threads=1,
    )
    return replace(base, **kw)


def _losses(run_dir) -> dict[int, float]:
    with open(run_dir / "log.csv") as f:
        return {int(r["step"]): float(r["loss"]) for r in csv.DictReader(f)}


def test_thirty_steps_on_tiny_fields_lower_the_loss(tmp_path):
    cfg = _config(tmp_path, "run", lr=1e-3)
    train(cfg)
    assert len(_losses(tmp_path / "run")) == 30
    # The same fixed batch of 64x64 crops, scored by the initial and by the trained network.
    bank = FieldBank(field_folder(cfg, "train"))
    x, target, _ = bank.sample(np.random.default_rng(123), 16, 64, headland_prob=1.0)
    torch.manual_seed(cfg.seed)
    before = WaypointNet()
    after, info = load_weights(tmp_path / "run" / "best_stage1.pt")
    with torch.no_grad():
        loss_before = float(estimation_loss(before(x)[0], target))
        loss_after = float(estimation_loss(after(x)[0], target))
    assert loss_after < 0.7 * loss_before
    assert info["stage"] == 1 and "val_estimation_loss" in info


@pytest.mark.parametrize("stage1_steps, stage2_steps", [(12, 0), (4, 8)])
def test_resume_reproduces_the_uninterrupted_run(tmp_path, stage1_steps, stage2_steps):
    steps = dict(stage1_steps=stage1_steps, stage2_steps=stage2_steps, crop=64)
    train(_config(tmp_path, "straight", **steps))
    train(_config(tmp_path, "resumed", budget_steps=7, **steps))
    assert max(_losses(tmp_path / "resumed")) == 7
    train(_config(tmp_path, "resumed", **steps))
    straight, resumed = _losses(tmp_path / "straight"), _losses(tmp_path / "resumed")
    assert sorted(resumed) == list(range(1, 13))
    for step in range(8, 13):
        assert resumed[step] == pytest.approx(straight[step], rel=1e-5, abs=1e-7)
