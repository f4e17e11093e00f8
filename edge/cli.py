"""The ``headland`` command: one front door for the field, the companion computer and training.

Training-side commands (generate, train) import ``headland.models`` only when they run, so that a
companion computer without torch can use every other command.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump: the message names what is wrong
        raise UsageError(f"{self.prog}: {message}")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _writable_dir(text: str) -> Path:
    path = Path(text)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot create output folder {path}: {err.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"output folder {path} is not writable")
    return path


def _cmd_generate(args) -> int:
    from headland.models.fields import KINDS, FieldConfig
    from headland.models.generate import generate_folder

    if args.kind not in KINDS:
        raise UsageError(f"headland generate: unknown field kind {args.kind!r} (choose {', '.join(KINDS)})")
    cfg = FieldConfig(row_radius=tuple(args.row_radius), end_jitter=args.end_jitter)
    out = generate_folder(args.out, args.kind, args.count, args.seed, cfg, workers=args.workers)
    print(f"wrote {args.count} {args.kind} fields (seed {args.seed}) to {out}")
    return 0


def _cmd_train(args) -> int:
    from headland.models.train import config_from_args, train

    last = train(config_from_args(args))
    print(f"checkpoint: {last}")
    return 0


def _cmd_plan(args) -> int:
    from headland.edge.inference import ModelFormatError, WaypointModel
    from headland.edge.mask_io import MaskError
    from headland.edge.plan import DEFAULT_MODEL, PlanError, model_detector, plan_mask
    from headland.mission.rover import load_rover_config

    model_path = args.model or DEFAULT_MODEL
    try:
        rover = load_rover_config(args.rover)
        model = WaypointModel(model_path, threads=args.threads)
        result = plan_mask(
            args.mask,
            args.out,
            model_detector(model),
            rover,
            gsd_m=args.gsd,
            source={"model": str(model_path), "model_sha256": model.info.checkpoint_sha256},
        )
    except (MaskError, PlanError, ModelFormatError, FileNotFoundError, ValueError) as err:
        raise UsageError(f"headland plan: {err}") from None
    report = result.report
    counts, route = report["counts"], report["route"]
    print(
        f"{args.mask}: {counts['lanes']} lanes, {counts['waypoints']} waypoints, "
        f"route {route['length_m']:.0f} m (lanes {route['lane_length_m']:.0f} m, "
        f"lane jump {route['lane_jump']}), "
        f"{counts['mission_items']} mission items -> {result.out_dir}"
    )
    for name, check in report["checks"].items():
        print(f"  {'ok  ' if check['passed'] else 'FAIL'} {name}: {check['detail']}")
    return 0 if result.passed else 1


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def _add_plan(sub) -> None:
    p = sub.add_parser(
        "plan", help="plan the coverage mission of one mask (GeoTIFF, PNG + world file / sidecar)"
    )
    p.add_argument("mask", type=Path, help="the crop-row mask")
    p.add_argument("--out", type=_writable_dir, required=True, help="output folder (replaced if it exists)")
    p.add_argument("--model", type=Path, default=None, help="ONNX waypoint model (default: the shipped one)")
    p.add_argument("--rover", type=Path, default=None, help="rover settings, TOML (default: built-in)")
    p.add_argument(
        "--gsd",
        type=_positive_float,
        default=None,
        help="ground sampling distance, m/px, for a mask without georeference (no GNSS output)",
    )
    p.add_argument("--threads", type=_positive_int, default=1, help="inference threads (default: 1)")
    p.set_defaults(run=_cmd_plan)


def _add_generate(sub) -> None:
    p = sub.add_parser("generate", help="write synthetic fields (PNG masks + waypoints.csv)")
    p.add_argument("--kind", default="mixed", help="straight, curved or mixed (default: mixed)")
    p.add_argument("--count", type=_positive_int, required=True, help="number of fields")
    p.add_argument("--seed", type=int, default=0, help="series seed: the same seed gives the same fields")
    p.add_argument("--out", type=_writable_dir, required=True, help="output folder")
    p.add_argument("--workers", type=_positive_int, default=None, help="processes (default: all cores)")
    p.add_argument(
        "--row-radius",
        type=float,
        nargs=2,
        default=(1.0, 1.7),
        metavar=("MIN", "MAX"),
        help="radius range of the discs that draw a row, px (default: 1 1.7)",
    )
    p.add_argument("--end-jitter", type=float, default=2.0, help="random shift of each row end, px")
    p.set_defaults(run=_cmd_generate)


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="two-stage training on synthetic fields (resumes from RUN_DIR/last.pt)")
    for name, kind, text in [
        ("run-dir", str, "folder for checkpoints and the log (default: runs/clusterway)"),
        ("cache-dir", str, "folder of the cached generated fields (default: cache)"),
        ("kind", str, "field kind of the training data (default: mixed)"),
        ("train-count", _positive_int, "training fields (default: 3000)"),
        ("train-seed", int, "seed of the training fields"),
        ("val-count", _positive_int, "validation fields (default: 100)"),
        ("val-seed", int, "seed of the validation fields"),
        ("stage1-steps", int, "steps of stage 1, backbone + estimation head (default: 6000)"),
        ("stage2-steps", int, "steps of stage 2, clustering head only (default: 1500)"),
        ("batch", _positive_int, "fields per step (default: 8)"),
        ("crop", int, "stage-1 crop, px, a multiple of 16; 0 = whole fields (default: 384)"),
        ("lr", float, "Adam learning rate (default: 3e-4)"),
        ("lr-schedule", str, "constant or cosine (default: constant)"),
        ("probability-loss", str, "probability loss: squared (the paper's) or bce (default: squared)"),
        ("val-every", _positive_int, "steps between validations (default: 250)"),
        ("budget-min", float, "stop after this many minutes of training, resumable (default: none)"),
        ("budget-steps", int, "stop after this many steps of this run, resumable (default: none)"),
        ("threads", _positive_int, "torch threads (default: 2)"),
        ("init-from", str, "a fresh run starts from these weights, e.g. an earlier best_stage2.pt"),
        ("seed", int, "seed of the crop sampling and initialisation"),
    ]:
        p.add_argument(f"--{name}", dest=name.replace("-", "_"), type=kind, default=None, help=text)
    p.set_defaults(run=_cmd_train)


def _cmd_evaluate(args) -> int:
    from headland.edge.evaluate import run_evaluate  # onnxruntime loads only for this command

    return run_evaluate(args)


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="score an ONNX model on a labelled folder (the paper's table)")
    p.add_argument("--model", type=Path, required=True, help="the .onnx file written by export-onnx")
    p.add_argument("--data", type=Path, required=True, help="folder of mask PNGs + waypoints.csv")
    p.add_argument(
        "--method",
        choices=("contrastive", "kmeans", "dbscan"),
        default="contrastive",
        help="headland split: the network's embeddings or a baseline (default: contrastive)",
    )
    p.add_argument(
        "--out",
        type=_writable_dir,
        default=None,
        help="output folder (default: eval/DATA-METHOD)",
    )
    p.add_argument("--threads", type=_positive_int, default=1, help="onnxruntime threads (default: 1)")
    p.set_defaults(run=_cmd_evaluate)


def _add_daemon(sub) -> None:
    from headland.edge.daemon_cli import add_daemon_arguments, run_daemon_command  # heavy imports run later

    p = sub.add_parser(
        "daemon", help="watch an inbox folder and plan every mask dropped there (systemd service)"
    )
    add_daemon_arguments(p)
    p.set_defaults(run=run_daemon_command)


def _add_status(sub) -> None:
    from headland.edge.daemon_cli import add_status_arguments, run_status_command

    p = sub.add_parser("status", help="what the edge daemon is doing (reads its status.json)")
    add_status_arguments(p)
    p.set_defaults(run=run_status_command)


def _add_upload(sub) -> None:
    from headland.mission.mavlink_cli import add_upload_arguments, run_upload_command

    p = sub.add_parser("upload", help="upload a QGroundControl .plan to the rover over MAVLink and verify it")
    add_upload_arguments(p)
    p.set_defaults(run=run_upload_command)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="headland", description="crop-row masks to rover missions")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_plan(sub)
    _add_generate(sub)
    _add_train(sub)
    _add_evaluate(sub)
    _add_upload(sub)
    _add_daemon(sub)
    _add_status(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return args.run(args)
    except UsageError as err:
        print(err, file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
