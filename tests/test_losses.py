"""The training losses: the weighted squared error and the contrastive clustering loss."""

import itertools
import math

import torch

from headland.models.losses import contrastive_loss, estimation_loss


def _slow_contrastive(embedding, cluster):
    """The definition, pair by pair: BCE(sigmoid(cos(f_i, f_j)), same) averaged per image."""
    per_image = []
    for emb, lab in zip(embedding, cluster, strict=True):
        cells = [(i, j) for i in range(lab.shape[0]) for j in range(lab.shape[1]) if lab[i, j] >= 0]
        terms = []
        for a, b in itertools.permutations(cells, 2):
            fa, fb = emb[:, a[0], a[1]], emb[:, b[0], b[1]]
            cos = float(fa @ fb / (fa.norm() * fb.norm()))
            p = 1 / (1 + math.exp(-cos))
            same = float(lab[a] == lab[b])
            terms.append(-(same * math.log(p) + (1 - same) * math.log(1 - p)))
        if terms:
            per_image.append(sum(terms) / len(terms))
    return sum(per_image) / len(per_image)


def _random_case(seed):
    g = torch.Generator().manual_seed(seed)
    embedding = torch.randn(3, 3, 5, 5, generator=g)
    cluster = torch.full((3, 5, 5), -1)
    cluster[0, 0, 0], cluster[0, 1, 3], cluster[0, 4, 4], cluster[0, 2, 2] = 0, 1, 1, 0
    cluster[1, 3, 1], cluster[1, 0, 4] = 1, 0  # one pair
    cluster[2, 2, 2] = 1  # a lone waypoint: no pair, left out
    return embedding, cluster


def test_contrastive_matches_the_slow_reference():
    for seed in range(3):
        embedding, cluster = _random_case(seed)
        fast = float(contrastive_loss(embedding, cluster))
        assert abs(fast - _slow_contrastive(embedding, cluster)) < 1e-5


def test_contrastive_is_invariant_to_swapping_the_labels():
    embedding, cluster = _random_case(4)
    swapped = torch.where(cluster >= 0, 1 - cluster, cluster)
    assert torch.isclose(contrastive_loss(embedding, cluster), contrastive_loss(embedding, swapped))


def test_contrastive_rewards_separated_embeddings():
    cluster = torch.full((1, 4, 4), -1)
    cluster[0, 0, :] = torch.tensor([0, 0, 1, 1])
    separated = torch.zeros(1, 3, 4, 4)
    separated[0, 0, 0, :2], separated[0, 0, 0, 2:] = 1.0, -1.0
    mixed = torch.zeros(1, 3, 4, 4)
    mixed[0, 0, 0, :] = torch.tensor([1.0, -1.0, 1.0, -1.0])
    assert contrastive_loss(separated, cluster) < contrastive_loss(mixed, cluster)


def test_contrastive_without_pairs_is_zero_and_differentiable():
    embedding = torch.randn(2, 3, 4, 4, requires_grad=True)
    loss = contrastive_loss(embedding, torch.full((2, 4, 4), -1))
    loss.backward()
    assert loss.item() == 0.0


def test_estimation_loss_weights_waypoint_cells():
    target = torch.zeros(1, 3, 2, 2)
    target[0, :, 0, 0] = torch.tensor([1.0, 0.5, -0.5])
    pred = torch.zeros(1, 3, 2, 2)
    # Waypoint cell: 0.7 * (1 + 0.25 + 0.25); the three empty cells are exact. Mean over 4 cells.
    assert torch.isclose(estimation_loss(pred, target), torch.tensor(0.7 * 1.5 / 4))
    pred[0, 0, 1, 1] = 0.5  # a false alarm on an empty cell costs 0.3 * 0.25
    assert torch.isclose(estimation_loss(pred, target), torch.tensor((0.7 * 1.5 + 0.3 * 0.25) / 4))


def test_bce_probability_keeps_pulling_a_missed_waypoint_up():
    target = torch.zeros(1, 3, 1, 2)
    target[0, 0, 0, 0] = 1.0  # a waypoint cell the network scores at 0.001
    pred = torch.zeros(1, 3, 1, 2)
    pred[0, 0, 0, 0] = 0.001
    grads = {}
    for kind in ("squared", "bce"):
        logit = torch.logit(pred[:, :1]).clone().requires_grad_(True)
        full = torch.cat([torch.sigmoid(logit), pred[:, 1:]], dim=1)
        estimation_loss(full, target, probability=kind).backward()
        grads[kind] = -logit.grad[0, 0, 0, 0].item()
    # Through the sigmoid the squared error barely moves the logit; cross-entropy moves it ~500x more.
    assert grads["bce"] > 100 * grads["squared"] > 0
