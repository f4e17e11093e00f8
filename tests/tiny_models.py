"""Small checkpoints for the export and inference tests (no training)."""

from pathlib import Path

import torch

from headland.models.network import WaypointNet
from headland.models.train import save_weights


def tiny_checkpoint(path: Path, info: dict) -> Path:
    """Random weights with sharpened heads: untrained nets answer every cell alike, so confidences
    would not straddle t_p and a parity check that cannot tell cells apart would pass a broken export."""
    torch.manual_seed(0)
    net = WaypointNet()
    with torch.no_grad():
        net.estimation_head.weight[0] *= 300
        net.estimation_head.bias[0] = -7.6
        net.clustering_head[-1].weight *= 100
    save_weights(path, net, info)
    return path
