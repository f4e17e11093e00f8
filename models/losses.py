"""The two training losses of ClusterWay: weighted squared error and contrastive clustering."""

from __future__ import annotations

import torch
import torch.nn.functional as F

WAYPOINT_WEIGHT = 0.7  # lambda of the paper: waypoint cells are about 1% of all cells


def estimation_loss(
    pred: torch.Tensor, target: torch.Tensor, weight: float = WAYPOINT_WEIGHT, probability: str = "squared"
) -> torch.Tensor:
    """Squared error over the 3 channels of every cell, ``weight`` on waypoint cells, 1 - weight elsewhere.

    pred, target: (B, 3, h, w); channel 0 of the target is 1 at waypoint cells, 0 elsewhere.
    ``probability="bce"`` scores channel 0 with binary cross-entropy instead (same cell weights): the
    squared error's gradient through the sigmoid vanishes as the probability nears 0, which is where
    every cell starts once the 99% empty cells have pushed it down, so waypoints are learnt late.
    """
    is_waypoint = target[:, :1]
    cell_weight = is_waypoint * weight + (1 - is_waypoint) * (1 - weight)
    error = (pred - target).square()
    if probability == "bce":
        p = pred[:, :1].clamp(1e-7, 1 - 1e-7)
        bce = -(target[:, :1] * torch.log(p) + (1 - target[:, :1]) * torch.log(1 - p))
        error = torch.cat([bce, error[:, 1:]], dim=1)
    elif probability != "squared":
        raise ValueError(f"probability loss must be squared or bce, not {probability!r}")
    return (cell_weight * error).sum(dim=1).mean()


def contrastive_loss(embedding: torch.Tensor, cluster: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of sigmoid(cosine similarity) against "same headland", per image.

    embedding: (B, D, h, w); cluster: (B, h, w) long, 0 / 1 at waypoint cells, -1 elsewhere.
    Every labelled cell is paired with every other labelled cell of the same image; the loss is the
    mean over pairs within an image, then over the images that have at least one pair.
    """
    b, d = embedding.shape[:2]
    flat_label = cluster.reshape(b, -1)
    labelled = flat_label >= 0
    count = labelled.sum(dim=1)
    n = int(count.max()) if b else 0
    if n < 2:
        return embedding.sum() * 0.0
    # Gather each image's labelled cells to the front (padded to n) so all images go at once.
    order = torch.argsort(labelled.to(torch.int8), dim=1, descending=True, stable=True)[:, :n]
    feats = torch.gather(embedding.reshape(b, d, -1), 2, order[:, None, :].expand(b, d, n))
    feats = F.normalize(feats.transpose(1, 2), dim=2)  # (B, n, D)
    labels = torch.gather(flat_label, 1, order)
    valid = torch.arange(n, device=cluster.device)[None, :] < count[:, None]
    cosine = feats @ feats.transpose(1, 2)
    same = (labels[:, :, None] == labels[:, None, :]).to(cosine.dtype)
    pair = valid[:, :, None] & valid[:, None, :] & ~torch.eye(n, dtype=torch.bool, device=cluster.device)
    bce = F.binary_cross_entropy_with_logits(cosine, same, reduction="none")
    pairs_per_image = pair.sum(dim=(1, 2))
    per_image = (bce * pair).sum(dim=(1, 2)) / pairs_per_image.clamp(min=1)
    has_pairs = pairs_per_image > 0
    return per_image[has_pairs].mean()
