"""The ClusterWay waypoint network: one pass gives waypoint estimates and a clustering embedding.

Layer stack of ``shared/reference/model.md`` (72,818 parameters): a 7x7 stem, three residual
reduction modules with CBAM attention (400 -> 200 -> 100 -> 50 for an 800x800 mask), a transposed
convolution back to 100x100 joined with the second module's output, then two heads on the shared
features. H and W must be multiples of 16 so that the skip connection lines up.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

INPUT_MULTIPLE = 16


@dataclass(frozen=True)
class NetworkConfig:
    channels: int = 16
    kernel: int = 5
    embedding_dim: int = 3  # D of the paper
    # exp-only Mish for export: onnxruntime's Softplus kernel is slow on small CPUs (edge.md).
    export_safe_mish: bool = False


class ExpMish(nn.Module):
    """Mish written with exp only: x * n / (n + 2), n = e (e + 2), e = exp(x).

    Equal to x * tanh(softplus(x)); exp is capped at 20 where the ratio is already 1 in float32.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e = torch.exp(torch.clamp(x, max=20.0))
        n = e * (e + 2)
        return x * n / (n + 2)


def _mish(cfg: NetworkConfig) -> nn.Module:
    return ExpMish() if cfg.export_safe_mish else nn.Mish()


def _conv(cin: int, cout: int, k: int, stride: int = 1, bias: bool = True) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=bias)


class ChannelAttention(nn.Module):
    """CBAM channel gate: average- and max-pooled descriptors through one shared MLP."""

    def __init__(self, channels: int, reduction: int = 8):
        super().__init__()
        hidden = channels // reduction
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(), nn.Linear(hidden, channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = self.mlp(x.mean(dim=(2, 3))) + self.mlp(x.amax(dim=(2, 3)))
        return x * torch.sigmoid(gate)[:, :, None, None]


class SpatialAttention(nn.Module):
    """CBAM spatial gate: a 7x7 conv over the per-pixel channel mean and max."""

    def __init__(self):
        super().__init__()
        self.conv = _conv(2, 1, 7, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return x * torch.sigmoid(self.conv(pooled))


class ResidualReduction(nn.Module):
    """Conv + CBAM with a residual add, then halve the resolution by two strided convs summed."""

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        c, k = cfg.channels, cfg.kernel
        self.conv = _conv(c, c, k)
        self.act = _mish(cfg)
        self.channel_gate = ChannelAttention(c)
        self.spatial_gate = SpatialAttention()
        self.reduce_wide = _conv(c, c, k, stride=2)
        self.reduce_point = _conv(c, c, 1, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.spatial_gate(self.channel_gate(self.act(self.conv(x)))) + x
        return self.act(self.reduce_wide(y)) + self.act(self.reduce_point(y))


class WaypointNet(nn.Module):
    """Mask (B, 1, H, W) -> estimation (B, 3, H/8, W/8) and embedding (B, D, H/8, W/8).

    Estimation channels: waypoint probability (sigmoid), x and y offset from the cell centre in
    half cells (tanh). The embedding is linear; inference L2-normalises it before K-means.
    """

    def __init__(self, cfg: NetworkConfig = NetworkConfig()):
        super().__init__()
        self.cfg = cfg
        c, k = cfg.channels, cfg.kernel
        self.stem = nn.Sequential(_conv(1, c, 7, stride=2), _mish(cfg))
        self.down1 = ResidualReduction(cfg)
        self.down2 = ResidualReduction(cfg)
        self.down3 = ResidualReduction(cfg)
        self.up = nn.ConvTranspose2d(c, c, k, stride=2, padding=k // 2, output_padding=1)
        self.fuse = _conv(2 * c, c, k)
        self.act = _mish(cfg)
        self.estimation_head = _conv(c, 3, 1)
        self.clustering_head = nn.Sequential(
            _conv(c, c, k), _mish(cfg), _conv(c, c, k), _mish(cfg), _conv(c, cfg.embedding_dim, 1)
        )

    def features(self, mask: torch.Tensor) -> torch.Tensor:
        skip = self.down2(self.down1(self.stem(mask)))
        up = self.act(self.up(self.down3(skip)))
        return self.act(self.fuse(torch.cat([up, skip], dim=1)))

    def forward(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        shared = self.features(mask)
        raw = self.estimation_head(shared)
        estimation = torch.cat([torch.sigmoid(raw[:, :1]), torch.tanh(raw[:, 1:])], dim=1)
        return estimation, self.clustering_head(shared)

    def backbone_parameters(self) -> list[nn.Parameter]:
        """Stage 1 trains these; stage 2 freezes them and trains the clustering head alone."""
        return [p for name, p in self.named_parameters() if not name.startswith("clustering_head.")]


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def check_input_size(height: int, width: int) -> None:
    if height % INPUT_MULTIPLE or width % INPUT_MULTIPLE:
        raise ValueError(f"mask of {height}x{width} px: both sides must be multiples of {INPUT_MULTIPLE}")
