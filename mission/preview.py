"""preview.png: the mask, the waypoints coloured by headland, and the route, for a person to look at."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from headland.mission.route import Route

# BGR colours
ROW = (90, 90, 90)
HEADLAND = ((40, 40, 220), (220, 120, 30))  # cluster 0 red, cluster 1 blue
LEG = {"lane": (60, 170, 40), "turn": (0, 140, 255), "entry": (150, 150, 150), "exit": (150, 150, 150)}
FENCE = (200, 60, 200)
START = (0, 200, 255)
INFERRED = (40, 40, 40)
FAILED = (0, 0, 230)
# Drawn at most at the working grid's own pixels: a larger canvas adds no detail of the mask, and
# PNG encoding grows with the pixels (the bundled example's 800 px field at twice its pixels, the
# old limit: render + write 27 ms of the plan's write stage, 10 ms at its own).
MAX_SCALE = 1.0


def render_preview(
    rows: np.ndarray,
    waypoints_px: np.ndarray,
    labels: np.ndarray,
    route: Route | None,
    inferred_px: np.ndarray | None = None,
    max_side: int = 1600,
) -> np.ndarray:
    """A BGR image of the plan; the canvas grows to hold turns and fence beyond the mask, drawn at
    the mask's pixels or, past ``max_side``, smaller.

    Detected waypoints are filled dots; lane ends the planner inferred (lanes the detector missed,
    completed from their neighbours) are rings, so a person sees which lanes to double-check."""
    h, w = rows.shape
    extent = [np.array([[0, 0], [w, h]], float), np.asarray(waypoints_px, float).reshape(-1, 2)]
    if route is not None:
        extent += [leg.points_px for leg in route.legs] + [route.fence_px]
    pts = np.concatenate(extent)
    lo, hi = np.floor(pts.min(axis=0)) - 10, np.ceil(pts.max(axis=0)) + 10
    scale = min(max_side / max(hi - lo), MAX_SCALE)
    size = np.ceil((hi - lo) * scale).astype(int)
    image = np.full((size[1], size[0], 3), 255, np.uint8)

    def to_canvas(p: np.ndarray) -> np.ndarray:
        return np.rint((np.asarray(p, float) - lo) * scale).astype(np.int32)

    ys, xs = np.nonzero(rows)
    cx, cy = to_canvas(np.stack([xs, ys], 1)).T
    image[np.clip(cy, 0, size[1] - 1), np.clip(cx, 0, size[0] - 1)] = ROW
    thick = max(1, int(round(scale * 1.5)))
    if route is not None:
        cv2.polylines(image, [to_canvas(route.fence_px).reshape(-1, 1, 2)], True, FENCE, thick, cv2.LINE_AA)
        for leg in route.legs:
            cv2.polylines(
                image, [to_canvas(leg.points_px).reshape(-1, 1, 2)], False, LEG[leg.kind], thick, cv2.LINE_AA
            )
        cv2.circle(image, tuple(to_canvas(route.start_px)), 6 * thick, START, -1, cv2.LINE_AA)
        cv2.putText(
            image,
            "START",
            tuple(to_canvas(route.start_px) + 8 * thick),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5 * thick,
            (0, 0, 0),
            thick,
            cv2.LINE_AA,
        )
    for p, label in zip(np.asarray(waypoints_px).reshape(-1, 2), labels, strict=True):
        cv2.circle(image, tuple(to_canvas(p)), 3 * thick, HEADLAND[int(label) % 2], -1, cv2.LINE_AA)
    for p in np.zeros((0, 2)) if inferred_px is None else np.asarray(inferred_px).reshape(-1, 2):
        cv2.circle(image, tuple(to_canvas(p)), 4 * thick, INFERRED, thick, cv2.LINE_AA)
    if route is not None and not route.passed:
        failed = ", ".join(k for k, c in route.checks.items() if not c.passed)
        cv2.putText(image, f"CHECKS FAILED: {failed}", (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, FAILED, 2)
    return image


def write_preview(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write the preview")
