"""Plans on the real dev masks: right or wrong, against the labelled lanes, and what the checks said.

    python bench/real_fields.py [--sets real-curved-dev real-straight-dev] [--out DIR] [--only labels]
                                [--rotate DEGREES] [--scale S] [--grow PX] [--missing-vines N] [--specks N]

Every mask of ``../shared/data/real-*-dev`` is planned as ``headland plan MASK --gsd 0.15`` does
(default rover: 1.0 m wide, 1.5 m turning radius), once with the labelled lane ends in place of the
network and once with the shipped model. "Right" is ``headland.mission.lane_score``: every labelled
lane driven once by a lane leg whose ends lie within max(8 px, half the spacing) of its labelled
ends, no invented lane leg, no leg 1.5 px or more over row pixels. Per set and source it prints
fields right, labelled lanes driven, invented lane legs, legs over a row, plans that said every
check passed but are wrong, right plans that reported a failed check other than a lane narrower
than the rover, plans with such a lane (``rover_fits_lanes`` names it and its free width), and
the geometry's time (the rows, found beside the network, the lanes and the route). ``--out``
keeps each plan's folder (preview.png, report.json). ``--rotate`` and ``--scale`` plan every mask
turned and resized, its labels moved with it (fields the planner was not tuned on, whose truth is
known); ``--grow`` plans every mask with its rows grown (or, negative, shrunk) by that many pixels
a side, as a segmenter that draws canopies fuller or thinner would give it; ``--missing-vines N`` cuts N vines
out of every mask's rows (discs 1 m across at random row pixels, the same ones every run), as a
field with dead vines, or a segmenter that misses some, would give it; ``--specks N`` adds N specks
of row (discs 0.45 m across) to every mask's free ground, at least 1 m from any row, as a segmenter's
noise, a bush or a post would give it (a speck under a lane leg makes that field wrong: the rover
cannot swerve in a lane, and the plan should say so).
``--sets synth-curved-dev synth-straight-dev`` plans the authors' synthetic dev masks the same
way; a mask planned on a coarser working grid (rows over 40 px apart) is scored in its own pixels.
"""

from __future__ import annotations

import argparse
import os

# One core, as the figures are quoted: set before numpy / OpenCV load their thread pools.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from headland.edge.labelled import read_mask_png, read_waypoints  # noqa: E402
from headland.edge.plan import DEFAULT_MODEL, PlanError, model_detector, plan_mask, surveyed  # noqa: E402
from headland.mission.lane_score import score_route  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
GSD_M = 0.15


def transformed(image: np.ndarray, xy: np.ndarray, degrees: float, scale: float):
    """A mask (0 = row, 255 = free) turned by ``degrees`` about its centre and resized by
    ``scale``, smoothly (bilinear, then cut at half way), on a canvas grown to hold it all; and
    its labelled points moved the same way. A field the planner has not seen, whose truth is known."""
    h, w = image.shape
    warp = cv2.getRotationMatrix2D((w / 2 - 0.5, h / 2 - 0.5), degrees, scale)
    cos, sin = abs(warp[0, 0]), abs(warp[0, 1])
    size = (int(np.ceil(h * sin + w * cos)), int(np.ceil(h * cos + w * sin)))  # width, height
    warp[:, 2] += (np.array(size) - (w, h)) / 2
    # Area averaging where it shrinks: thin rows then thin out as a coarser camera would see them.
    flags = cv2.INTER_AREA if scale < 1 and degrees == 0 else cv2.INTER_LINEAR
    if flags == cv2.INTER_AREA:
        grey = cv2.resize(image.astype(np.float32), size, interpolation=flags)
    else:
        grey = cv2.warpAffine(image.astype(np.float32), warp, size, flags=flags, borderValue=255.0)
    moved = np.asarray(xy, float) @ warp[:, :2].T + warp[:, 2]
    return np.where(grey >= 127.5, 255, 0).astype(np.uint8), moved


def grown(image: np.ndarray, px: int) -> np.ndarray:
    """A mask (0 = row, 255 = free) with its rows grown by ``px`` pixels a side (shrunk where
    negative): a round structuring element, so a row's edge moves the same way in every direction."""
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(px) + 1, 2 * abs(px) + 1))
    # Rows are the dark pixels: growing them is eroding the free ground.
    return cv2.erode(image, disc) if px > 0 else cv2.dilate(image, disc)


def missing_vines(image: np.ndarray, count: int, vine_px: float, seed: int) -> np.ndarray:
    """A mask (0 = row, 255 = free) with ``count`` vines gone: discs ``vine_px`` across at random
    row pixels, most of them off the middle of the row, so that the row is cut at a slant."""
    rng = np.random.default_rng(seed)
    out = image.copy()
    ys, xs = np.nonzero(image == 0)
    for k in rng.choice(len(xs), min(count, len(xs)), replace=False):
        cv2.circle(out, (int(xs[k]), int(ys[k])), int(round(vine_px / 2)), 255, -1)
    return out


def specks(image: np.ndarray, count: int, speck_px: float, clear_px: float, seed: int) -> np.ndarray:
    """A mask (0 = row, 255 = free) with ``count`` specks of row, discs ``speck_px`` across, at random
    free pixels at least ``clear_px`` from any row pixel."""
    rng = np.random.default_rng(seed)
    radius = max(int(speck_px / 2), 1)
    free = cv2.distanceTransform((image != 0).astype(np.uint8), cv2.DIST_L2, 5)
    ys, xs = np.nonzero(free > clear_px + radius)
    out = image.copy()
    for k in rng.choice(len(xs), min(count, len(xs)), replace=False):
        cv2.circle(out, (int(xs[k]), int(ys[k])), radius, 0, -1)
    return out


def run_set(
    folder: Path, source: str, out: Path, detect_model, degrees=0.0, scale=1.0, grow=0, missing=0, speck=0
) -> dict:
    truth = read_waypoints(folder)
    figures = dict(
        fields=0,
        right=0,
        labelled=0,
        driven=0,
        invented=0,
        over_row=0,
        said_ok_wrong=0,
        right_said_failed=0,
        too_narrow=0,
        errors=0,
    )
    times, wrong = [], []
    for name, (xy, labels) in tqdm(sorted(truth.items()), desc=f"{folder.name} ({source})", leave=False):
        figures["fields"] += 1
        mask_path = folder / f"{name}.png"
        if degrees or scale != 1.0 or grow or missing or speck:
            image, xy = transformed(cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE), xy, degrees, scale)
            image = grown(image, grow) if grow else image
            # A vine is about a metre across; the seed is the mask's number.
            image = missing_vines(image, missing, scale / GSD_M, int(name[3:])) if missing else image
            image = (
                specks(image, speck, 0.45 * scale / GSD_M, scale / GSD_M, int(name[3:])) if speck else image
            )
            mask_path = out / folder.name / source / f"{name}.png"
            mask_path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(mask_path), image)
        detect = surveyed(xy, labels) if source == "labels" else detect_model
        try:
            result = plan_mask(mask_path, out / folder.name / source / name, detect, gsd_m=GSD_M / scale)
        except PlanError as err:
            figures["errors"] += 1
            figures["labelled"] += len(xy) // 2
            wrong.append(f"{name} (no plan: {err})")
            continue
        score = score_route(result.legs_in_file_px(), read_mask_png(mask_path), xy, labels)
        figures["labelled"] += score.labelled
        figures["driven"] += score.driven
        figures["invented"] += score.invented
        figures["over_row"] += score.over_row
        figures["right"] += score.right
        figures["said_ok_wrong"] += result.passed and not score.right
        failed = [k for k, c in result.route.checks.items() if not c.passed]
        # A lane narrower than the rover is the truth about the field, named in rover_fits_lanes.
        figures["too_narrow"] += "rover_fits_lanes" in failed
        figures["right_said_failed"] += score.right and bool(set(failed) - {"rover_fits_lanes"})
        # The geometry's own time: the rows (found beside the network), the lanes, the route.
        stages = {**result.report["in_parallel_s"], **result.timings_s}
        times.append(sum(stages.get(s, 0.0) for s in ("rows", "lanes", "route")))
        if not score.right:
            wrong.append(
                f"{name} ({score.driven}/{score.labelled} driven, {score.invented} invented, "
                f"{score.over_row} over a row)"
            )
        elif set(failed) - {"rover_fits_lanes"}:
            wrong.append(f"{name} (right, said failed: {', '.join(failed)})")
    figures["times"] = times
    figures["wrong"] = wrong
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=["real-curved-dev", "real-straight-dev"])
    parser.add_argument("--only", choices=["labels", "model"], help="one source of lane ends only")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--out", type=Path, help="keep the plans (preview.png, report.json) here")
    parser.add_argument("--rotate", type=float, default=0.0, help="turn every mask and its labels, degrees")
    parser.add_argument(
        "--scale", type=float, default=1.0, help="resize every mask and its labels (planned at 0.15 m / S)"
    )
    parser.add_argument("--grow", type=int, default=0, help="grow every row by PX a side (negative: shrink)")
    parser.add_argument("--missing-vines", type=int, default=0, help="cut N vines (1 m) out of every mask")
    parser.add_argument(
        "--specks", type=int, default=0, help="add N specks of row to every mask's free ground"
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)
    sources = [args.only] if args.only else ["labels", "model"]
    detect_model = None
    if "model" in sources:
        from headland.edge.inference import WaypointModel

        detect_model = model_detector(WaypointModel(args.model, threads=1))

    header = (
        f"{'set':18s} {'ends from':9s} {'right':>7s} {'lanes driven':>14s} {'invented':>8s} "
        f"{'over row':>8s} {'ok, wrong':>9s} {'right, failed':>13s} {'too narrow':>10s} "
        f"{'route s med':>11s} {'max':>6s}"
    )
    lines, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        for set_name in args.sets:
            for source in sources:
                f = run_set(
                    DATA / set_name,
                    source,
                    out,
                    detect_model,
                    args.rotate,
                    args.scale,
                    args.grow,
                    args.missing_vines,
                    args.specks,
                )
                t = np.array(f["times"]) if f["times"] else np.array([np.nan])
                lines.append(
                    f"{set_name:18s} {source:9s} {f['right']:3d}/{f['fields']:<3d} "
                    f"{f['driven']:4d}/{f['labelled']:<4d}{f['driven'] / max(f['labelled'], 1):5.0%} "
                    f"{f['invented']:8d} {f['over_row']:8d} {f['said_ok_wrong']:9d} "
                    f"{f['right_said_failed']:13d} {f['too_narrow']:10d} {np.median(t):11.2f} {t.max():6.2f}"
                )
                notes.append(f"{set_name} ({source}): " + ("; ".join(f["wrong"]) or "all right, all passed"))
    print(header)
    print("\n".join(lines))
    print()
    print("\n".join(notes))


if __name__ == "__main__":
    main()
