"""Score a torch model on labelled masks with the paper's protocol (AP_r, clustering)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch
from tqdm import tqdm

from headland.edge.clustering import split_by_embedding
from headland.edge.grid import decode
from headland.edge.labelled import LabelledMask
from headland.edge.metrics import ImageEval, evaluate
from headland.models.network import INPUT_MULTIPLE, WaypointNet

AP_MIN_CONFIDENCE = 0.01  # a low floor, so the precision-recall curve is complete
CLUSTER_MIN_CONFIDENCE = 0.4
SUPPRESSION_PX = 8.0


@torch.no_grad()
def predict(model: WaypointNet, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (N, 2), confidences (N,) and cluster labels (N,) for one bool mask (H, W)."""
    h, w = mask.shape
    padded = np.zeros(
        (-(-h // INPUT_MULTIPLE) * INPUT_MULTIPLE, -(-w // INPUT_MULTIPLE) * INPUT_MULTIPLE), np.float32
    )
    padded[:h, :w] = mask
    estimation, embedding = model(torch.from_numpy(padded)[None, None])
    return waypoints_from_outputs(estimation[0].numpy(), embedding[0].numpy())


def waypoints_from_outputs(
    estimation: np.ndarray, embedding: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode one image's outputs; only detections above the clustering floor get a K-means label."""
    found = decode(estimation, AP_MIN_CONFIDENCE, SUPPRESSION_PX)
    labels = np.zeros(len(found.xy), np.int64)
    strong = found.confidence >= CLUSTER_MIN_CONFIDENCE
    cells = found.cells[strong]
    labels[strong] = split_by_embedding(embedding[:, cells[:, 0], cells[:, 1]].T)
    return found.xy, found.confidence, labels


def evaluate_model(
    model: WaypointNet, masks: Iterable[LabelledMask], progress: bool = True
) -> dict[str, float]:
    """The paper's table row (AP_2..AP_8, adj_acc, clust_err) of ``model`` on ``masks``."""
    model.eval()
    results = []
    for item in tqdm(masks, desc="evaluating", unit="mask", disable=not progress, leave=False):
        xy, conf, labels = predict(model, item.mask)
        results.append(ImageEval(item.waypoints, item.labels, xy, conf, labels))
    return evaluate(results, cluster_min_conf=CLUSTER_MIN_CONFIDENCE)
