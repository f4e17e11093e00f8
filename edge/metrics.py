"""Waypoint-detection and row-clustering metrics of the ClusterWay paper.

Detection is scored by AP_r, the average precision at a matching radius of r pixels, pooled over all
images of a set. Clustering is scored per image by the adjusted accuracy 2*acc - 1 (0 = chance,
1 = perfect) and the clustering error (number of wrongly clustered predictions), then averaged over images.

Pure numpy, so the companion computer can score runs without torch or sklearn.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

AP_RADII: tuple[int, ...] = (2, 3, 4, 6, 8)
TABLE_COLUMNS: tuple[str, ...] = tuple(f"AP_{r}" for r in AP_RADII) + ("adj_acc", "clust_err")


@dataclass(frozen=True)
class ImageEval:
    """Ground truth and predictions for one image.

    ``gt_xy`` (G, 2) and ``pred_xy`` (P, 2) are pixel coordinates, ``gt_label`` (G,) and ``pred_label`` (P,)
    are row-cluster labels in {0, 1}, ``pred_conf`` (P,) are detection confidences. ``pred_label=None``
    leaves the image out of the clustering metrics.
    """

    gt_xy: np.ndarray
    gt_label: np.ndarray
    pred_xy: np.ndarray
    pred_conf: np.ndarray
    pred_label: np.ndarray | None = None


def _points(xy: np.ndarray) -> np.ndarray:
    # reshape keeps empty inputs given as [] or np.zeros(0) usable as (0, 2)
    return np.asarray(xy, dtype=float).reshape(-1, 2)


def _distances(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a_xy[:, None, :] - b_xy[None, :, :], axis=-1)


def match_predictions(gt_xy: np.ndarray, pred_xy: np.ndarray, radius: float) -> np.ndarray:
    """True-positive flag per prediction of one image, shape (P,), dtype bool.

    Each ground-truth point, taken in order of the distance to its nearest prediction (closest first),
    claims that nearest prediction if it lies within ``radius`` (inclusive) and is not claimed yet. A point
    whose nearest prediction is taken gets nothing: the paper's protocol has no fallback to the second
    nearest, even if that one is within ``radius``.
    """
    gt, pred = _points(gt_xy), _points(pred_xy)
    tp = np.zeros(len(pred), dtype=bool)
    if len(gt) == 0 or len(pred) == 0:
        return tp
    dist = _distances(gt, pred)
    nearest = dist.argmin(axis=1)
    nearest_dist = dist[np.arange(len(gt)), nearest]
    # a stable sort keeps the claim order, and so AP, reproducible when distances tie
    for g in np.argsort(nearest_dist, kind="stable"):
        if nearest_dist[g] <= radius and not tp[nearest[g]]:
            tp[nearest[g]] = True
    return tp


def average_precision(images: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], radius: float) -> float:
    """AP at ``radius`` over ``(gt_xy, pred_xy, pred_conf)`` triples, predictions pooled over all images.

    Pooled predictions are ranked by confidence (descending, ties in input order); with precision_i and
    recall_i at rank i (recall over all ground-truth points of all images),
    AP = sum_i (recall_i - recall_{i-1}) * precision_i, without interpolation.
    No predictions give 0.0; no ground truth at all also gives 0.0, since recall is undefined and a
    score of 1 for a set with nothing to find would flatter any detector.
    """
    n_gt = sum(len(_points(gt)) for gt, _, _ in images)
    flags = [match_predictions(gt, pred, radius) for gt, pred, _ in images]
    tp = np.concatenate([np.zeros(0, dtype=bool), *flags])
    conf = np.concatenate([np.zeros(0), *(np.asarray(c, dtype=float).reshape(-1) for _, _, c in images)])
    if len(conf) != len(tp):
        raise ValueError("each image needs one confidence per prediction")
    if n_gt == 0 or len(tp) == 0:
        return 0.0
    tp = tp[np.argsort(-conf, kind="stable")]
    cum_tp = np.cumsum(tp)
    precision = cum_tp / np.arange(1, len(tp) + 1)
    recall = cum_tp / n_gt
    return float(np.sum(np.diff(recall, prepend=0.0) * precision))


def clustering_scores(
    gt_xy: np.ndarray, gt_label: np.ndarray, pred_xy: np.ndarray, pred_label: np.ndarray
) -> tuple[float, int]:
    """(adjusted accuracy, clustering error) of one image.

    Each prediction takes the label of its nearest ground-truth point; acc is the agreement of the
    predicted labels with those, maximised over the two namings of the clusters (the network cannot know
    which row is "0"). Adjusted accuracy is 2*acc - 1 and the error is round((1 - acc) * P).

    An image without predictions is scored as chance, not as success: adjusted accuracy 0 and error G // 2,
    the worst error G detections could have (acc >= 0.5 always holds). Without ground truth there is nothing
    to cluster against, so that raises ValueError.
    """
    gt, pred = _points(gt_xy), _points(pred_xy)
    gt_label = np.asarray(gt_label).reshape(-1)
    pred_label = np.asarray(pred_label).reshape(-1)
    if len(gt) == 0:
        raise ValueError("clustering needs at least one ground-truth point")
    if len(gt_label) != len(gt) or len(pred_label) != len(pred):
        raise ValueError("need one label per point")
    if not (np.isin(gt_label, (0, 1)).all() and np.isin(pred_label, (0, 1)).all()):
        raise ValueError("cluster labels must be 0 or 1")
    if len(pred) == 0:
        return 0.0, len(gt) // 2
    target = gt_label[_distances(pred, gt).argmin(axis=1)]
    agree = float(np.mean(pred_label == target))
    acc = max(agree, 1.0 - agree)
    return 2.0 * acc - 1.0, round((1.0 - acc) * len(pred))


def evaluate(
    images: Sequence[ImageEval], cluster_min_conf: float = 0.4, radii: Sequence[float] = AP_RADII
) -> dict[str, float]:
    """All metrics of one image set: ``AP_<r>`` for r in ``radii``, ``adj_acc`` and ``clust_err``.

    AP uses every prediction given, so pass them at the paper's low confidence floor. Clustering uses only
    predictions with confidence >= ``cluster_min_conf`` (the paper's t_p = 0.4), scored per image and
    averaged over the images that have labels and ground truth; with no such image both are NaN.
    """
    triples = [(im.gt_xy, im.pred_xy, im.pred_conf) for im in images]
    out = {f"AP_{r:g}": average_precision(triples, r) for r in radii}
    adj, err = [], []
    for im in images:
        if im.pred_label is None or len(_points(im.gt_xy)) == 0:
            continue
        keep = np.asarray(im.pred_conf, dtype=float).reshape(-1) >= cluster_min_conf
        a, e = clustering_scores(
            im.gt_xy, im.gt_label, _points(im.pred_xy)[keep], np.asarray(im.pred_label).reshape(-1)[keep]
        )
        adj.append(a)
        err.append(e)
    out["adj_acc"] = float(np.mean(adj)) if adj else float("nan")
    out["clust_err"] = float(np.mean(err)) if err else float("nan")
    return out


def format_table(
    rows: Mapping[str, Sequence[Mapping[str, float]]], columns: Sequence[str] = TABLE_COLUMNS
) -> str:
    """Plain-text table: one row per name, one column per metric, cells "mean ± std" over the runs.

    The std is the population std (ddof=0), so a single run shows ± 0 rather than NaN. Clustering error
    gets 2 decimals, everything else 3, as in the paper's tables.
    """
    header = ["", *columns]
    body = []
    for name, runs in rows.items():
        cells = [name]
        for col in columns:
            values = np.array([run[col] for run in runs], dtype=float)
            digits = 2 if col == "clust_err" else 3
            cells.append(f"{values.mean():.{digits}f} ± {values.std():.{digits}f}")
        body.append(cells)
    widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in [header, *body]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
