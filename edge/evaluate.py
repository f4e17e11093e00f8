"""``headland evaluate``: score an exported model on a labelled folder with the paper's protocol.

Writes to the output folder: ``table.txt`` (the paper's table row: AP_2..AP_8, adjusted accuracy,
clustering error), ``images.csv`` (one line per mask) and ``worst.png`` (the masks with the most
mistakes: the mask, its ground truth and the predictions coloured by headland). The clustering
method can be swapped for the baselines, so one command fills every row of the comparison.

The default method, ``lanes``, is the split the planner acts on: the network's embedding split made
consistent with the lanes found in the mask (``mission.headland_split``). ``contrastive`` is the
network's raw split (K-means on the embeddings), ``kmeans`` and ``dbscan`` the paper's baselines.
"""

from __future__ import annotations

import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from headland.edge.inference import METHODS, GridOutputs, WaypointModel, Waypoints
from headland.edge.labelled import LabelledMask, iter_folder, read_waypoints
from headland.edge.lane_split import METHOD as LANES
from headland.edge.lane_split import refine_on_lanes
from headland.edge.metrics import ImageEval, evaluate, format_table, match_predictions

# The split the planner uses, waypoint positions from the mask's lanes; "contrastive": the network's own.
DEFAULT_METHOD = LANES
EXIT_BAD_INPUT = 2  # as the headland command's usage errors
AP_MIN_CONFIDENCE = 0.01  # detections kept for the precision-recall curve, as models.evaluate
MATCH_PX = 4.0  # radius of the per-image missed / false counts
WORST_LISTED = 5
WORST_DRAWN = 4
PANEL_PX = 400
# BGR: headland 0 orange, headland 1 blue, as in the paper's figures
COLOURS = {0: (0, 140, 255), 1: (200, 90, 0)}


@dataclass(frozen=True)
class ImageResult:
    """One mask's outcome: what the table pools, and the counts an operator reads."""

    name: str
    image: ImageEval
    scores: dict[str, float]  # the table's metrics on this mask alone
    detections: int  # at or above t_p
    missed: int  # ground-truth waypoints with no detection (>= t_p) within MATCH_PX
    false: int  # detections (>= t_p) that match no ground-truth waypoint
    ms: float  # network + decoding + clustering

    @property
    def mistakes(self) -> float:
        err = self.scores["clust_err"]
        return self.missed + self.false + (0.0 if np.isnan(err) else err)


def score_mask(model: WaypointModel, item: LabelledMask, method: str = DEFAULT_METHOD) -> ImageResult:
    started = time.perf_counter()
    found = _detect(model, item.mask, method)
    return score_found(model, item, found, (time.perf_counter() - started) * 1000)


def score_methods(model: WaypointModel, item: LabelledMask, methods: list[str]) -> dict[str, ImageResult]:
    """``score_mask`` for each of ``methods``, the network run once (ms: its pass plus the split)."""
    started = time.perf_counter()
    outputs = model.forward(item.mask)
    forward_ms = (time.perf_counter() - started) * 1000
    out = {}
    for method in methods:
        started = time.perf_counter()
        found = _detect(model, item.mask, method, outputs)
        out[method] = score_found(model, item, found, forward_ms + (time.perf_counter() - started) * 1000)
    return out


def _detect(
    model: WaypointModel, mask: np.ndarray, method: str, outputs: GridOutputs | None = None
) -> Waypoints:
    """Waypoints down to the AP floor, split by ``method`` (the network run unless ``outputs`` are
    given); ``lanes`` also moves the waypoints at lane ends onto the mouths the mask shows
    (``edge.lane_split``)."""
    split = "contrastive" if method == LANES else method
    if outputs is None:
        found = model.detect(mask, split, min_confidence=AP_MIN_CONFIDENCE)
    else:
        found = model.waypoints(outputs, mask, split, min_confidence=AP_MIN_CONFIDENCE)
    return refine_on_lanes(found, mask) if method == LANES else found


def score_found(model: WaypointModel, item: LabelledMask, found, ms: float) -> ImageResult:
    image = ImageEval(item.waypoints, item.labels, found.xy, found.confidence, found.label)
    strong = found.confidence >= model.info.t_p
    hits = match_predictions(item.waypoints, found.xy[strong], MATCH_PX)
    return ImageResult(
        item.name, image, evaluate([image], cluster_min_conf=model.info.t_p), detections=int(strong.sum()),
        missed=len(item.waypoints) - int(hits.sum()), false=int((~hits).sum()), ms=ms,
    )  # fmt: skip


def evaluate_folder(
    model: WaypointModel, folder: Path, method: str = DEFAULT_METHOD, progress: bool = True
) -> list[ImageResult]:
    """Every labelled mask of ``folder`` through ``model`` with the headland split ``method``."""
    total = len(list(Path(folder).glob("*.png")))
    masks = tqdm(iter_folder(folder), total=total, desc=f"evaluating {Path(folder).name}", unit="mask",
                 disable=not progress)  # fmt: skip
    return [score_mask(model, item, method) for item in masks]


def write_csv(path: Path, results: list[ImageResult]) -> None:
    metrics = list(results[0].scores) if results else []
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["image", "gt", "detections_t_p", "missed", "false", "mistakes", *metrics, "ms"])
        for r in results:
            writer.writerow([r.name, len(r.image.gt_xy), r.detections, r.missed, r.false, f"{r.mistakes:g}",
                             *(f"{r.scores[m]:.4f}" for m in metrics), f"{r.ms:.1f}"])  # fmt: skip


def _panel(mask: np.ndarray, caption: str) -> tuple[np.ndarray, float]:
    scale = PANEL_PX / max(mask.shape)
    size = (round(mask.shape[1] * scale), round(mask.shape[0] * scale))
    grey = cv2.resize(np.where(mask, 0, 255).astype(np.uint8), size, interpolation=cv2.INTER_AREA)
    canvas = np.full((PANEL_PX + 24, PANEL_PX, 3), 255, np.uint8)
    canvas[24 : 24 + size[1], : size[0]] = grey[..., None]
    cv2.rectangle(canvas, (0, 0), (PANEL_PX - 1, PANEL_PX + 23), (200, 200, 200), 1)  # panel edges
    cv2.putText(canvas, caption, (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return canvas, scale


def _dots(canvas: np.ndarray, scale: float, xy: np.ndarray, labels: np.ndarray, filled: bool) -> None:
    for (x, y), label in zip(np.asarray(xy), np.asarray(labels), strict=True):
        if label in COLOURS:
            centre = (round(x * scale), 24 + round(y * scale))
            cv2.circle(canvas, centre, 3, COLOURS[int(label)], -1 if filled else 1, cv2.LINE_AA)


def draw_worst(path: Path, folder: Path, worst: list[ImageResult], t_p: float) -> None:
    """One row per mask: the mask, ground truth (rings), predictions at t_p (dots), by headland."""
    masks = {item.name: item.mask for item in iter_folder(folder, [r.name for r in worst])}
    rows = []
    for r in worst:
        mask = masks[r.name]
        plain, _ = _panel(mask, f"{r.name}: {r.mistakes:g} mistakes")
        truth, scale = _panel(mask, f"ground truth ({len(r.image.gt_xy)})")
        _dots(truth, scale, r.image.gt_xy, r.image.gt_label, filled=False)
        strong = np.asarray(r.image.pred_conf) >= t_p
        predicted, _ = _panel(mask, f"predicted ({r.detections}): {r.missed} missed, {r.false} false")
        _dots(predicted, scale, r.image.pred_xy[strong], np.asarray(r.image.pred_label)[strong], filled=True)
        rows.append(np.hstack([plain, truth, predicted]))
    if not cv2.imwrite(str(path), np.vstack(rows)):
        raise OSError(f"{path}: could not write the image")


class BadInput(Exception):
    """A model or folder that cannot be evaluated: reported as one line, exit code 2."""


def run_evaluate(args) -> int:
    """Handler of ``headland evaluate`` (args: model, data, method, out, threads, engine); the exit code."""
    try:
        return _evaluate(args)
    except BadInput as err:
        print(f"headland evaluate: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _evaluate(args) -> int:
    data = Path(args.data)
    args.method = getattr(args, "method", None) or DEFAULT_METHOD
    if args.method not in METHODS:
        raise BadInput(f"unknown method {args.method!r} (choose {', '.join(METHODS)})")
    try:
        read_waypoints(data)
        model = WaypointModel(args.model, threads=args.threads, engine=getattr(args, "engine", "onnxruntime"))
        results = evaluate_folder(model, data, args.method)
    except (FileNotFoundError, ValueError) as err:  # ModelFormatError and unreadable PNGs included
        raise BadInput(str(err)) from None
    if not results:
        raise BadInput(f"{data} holds no mask PNGs")
    out = Path(args.out) if args.out else Path("eval") / f"{data.name}-{args.method}"
    out.mkdir(parents=True, exist_ok=True)

    scores = evaluate([r.image for r in results], cluster_min_conf=model.info.t_p)
    table = format_table({f"{model.info.model_version} {args.method}": [scores]})
    (out / "table.txt").write_text(table + "\n")
    write_csv(out / "images.csv", results)
    worst = sorted(results, key=lambda r: -r.mistakes)
    draw_worst(out / "worst.png", data, worst[:WORST_DRAWN], model.info.t_p)

    print(f"{data}: {len(results)} masks, median {np.median([r.ms for r in results]):.0f} ms per mask")
    print(table)
    print(
        f"worst masks (missed + false within {MATCH_PX:g} px at t_p {model.info.t_p:g}, + clustering error):"
    )
    for r in worst[:WORST_LISTED]:
        err = r.scores["clust_err"]
        print(f"  {r.name}: {r.mistakes:g} ({r.missed} missed, {r.false} false, clust_err {err:g})")
    print(f"wrote {out / 'table.txt'}, {out / 'images.csv'}, {out / 'worst.png'}")
    return 0
