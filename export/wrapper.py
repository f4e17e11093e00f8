"""The export-only face of the waypoint network, in the manner of segment-anything's ``SamOnnxModel``.

Training code never sees this module. It fixes what the ONNX file promises the edge: one mask in,
named ``mask`` (1, 1, H, W) float32 with H and W any multiples of 16, and the two outputs named
``estimation`` and ``embedding`` on the 8 px grid; and it runs the exp-form Mish, the form that
onnxruntime executes quickly on small CPUs (``shared/reference/edge.md``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torch.export import Dim

from headland.models.network import INPUT_MULTIPLE, WaypointNet
from headland.models.train import load_weights


class WaypointNetOnnx(nn.Module):
    """A trained ``WaypointNet`` prepared for ``torch.onnx.export``: fixed batch, dynamic H and W."""

    def __init__(self, net: WaypointNet):
        super().__init__()
        self.net = net.eval()

    @classmethod
    def from_checkpoint(cls, checkpoint: Path, exp_mish: bool = True) -> tuple[WaypointNetOnnx, dict]:
        """The wrapped network and the checkpoint's ``info``; ``exp_mish=False`` keeps ``nn.Mish``
        (the benchmark's comparison point)."""
        net, info = load_weights(checkpoint, export_safe_mish=exp_mish)
        return cls(net), info

    @property
    def embedding_dim(self) -> int:
        return self.net.cfg.embedding_dim

    def forward(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(mask)

    @staticmethod
    def example_input() -> torch.Tensor:
        # Small on purpose: tracing cost grows with the size, and every size traces the same graph.
        return torch.zeros(1, 1, 8 * INPUT_MULTIPLE, 8 * INPUT_MULTIPLE)

    @staticmethod
    def dynamic_shapes() -> dict[str, dict[int, object]]:
        """H and W as multiples of 16, the only sizes at which the skip connection lines up."""
        rows, cols = Dim("rows16", min=1), Dim("cols16", min=1)
        return {"mask": {2: INPUT_MULTIPLE * rows, 3: INPUT_MULTIPLE * cols}}
