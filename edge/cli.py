"""The ``headland`` command: one front door for the field, the companion computer and training.

The training side adds its own commands (generate, train) through the entry-point group
``headland.commands``; the edge's commands run on a companion computer without torch.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib.metadata import entry_points
from pathlib import Path

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump: the message names what is wrong
        raise UsageError(f"{self.prog}: {message}")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def writable_dir(text: str) -> Path:
    path = Path(text)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot create output folder {path}: {err.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"output folder {path} is not writable")
    return path


def _cmd_plan(args) -> int:
    from headland.edge.inference import ModelFormatError, WaypointModel
    from headland.edge.mask_io import MaskError
    from headland.edge.plan import DEFAULT_MODEL, PlanError, model_detector, plan_mask
    from headland.mission.rover import load_rover_config

    shipped = DEFAULT_MODEL if args.engine == "onnxruntime" else DEFAULT_MODEL.with_name(OPENVINO_MODEL_NAME)
    model_path = args.model or shipped
    try:
        rover = load_rover_config(args.rover)
        model = WaypointModel(model_path, threads=args.threads, engine=args.engine)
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
    beyond = report["beyond_mask"]
    if beyond["m"] > 0:
        print(
            f"  note: the route runs up to {beyond['m']:.1f} m past the mask's edge, on ground it does "
            f"not show (the ways or turns of lanes {_runs(beyond['lanes'])}): see that the headland is there"
        )
    return 0 if result.passed else 1


def _runs(numbers: list[int]) -> str:
    """[0, 1, 2, 5, 7, 8] -> "0-2, 5, 7-8"."""
    runs: list[list[int]] = []
    for n in numbers:
        if runs and n == runs[-1][1] + 1:
            runs[-1][1] = n
        else:
            runs.append([n, n])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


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
    p.add_argument("--out", type=writable_dir, required=True, help="output folder (replaced if it exists)")
    p.add_argument("--model", type=Path, default=None, help="ONNX waypoint model (default: the shipped one)")
    p.add_argument("--rover", type=Path, default=None, help="rover settings, TOML (default: built-in)")
    p.add_argument(
        "--gsd",
        type=_positive_float,
        default=None,
        help="ground sampling distance, m/px, for a mask without georeference (no GNSS output)",
    )
    p.add_argument("--threads", type=positive_int, default=1, help="inference threads (default: 1)")
    _add_engine(p)
    p.set_defaults(run=_cmd_plan)


# The shipped model exported with the ONNX Mish op (`export-onnx --mish-op`), beside the default one.
OPENVINO_MODEL_NAME = "clusterway-openvino.onnx"


def _add_engine(p) -> None:
    p.add_argument(
        "--engine",
        choices=("onnxruntime", "openvino"),
        default="onnxruntime",
        help="inference engine (default: onnxruntime); openvino is optional (pip install openvino) and "
        f"wants a --mish-op export (plan: the shipped {OPENVINO_MODEL_NAME} unless --model is given)",
    )


def _cmd_evaluate(args) -> int:
    from headland.edge.evaluate import run_evaluate  # onnxruntime loads only for this command

    return run_evaluate(args)


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="score an ONNX model on a labelled folder (the paper's table)")
    p.add_argument("--model", type=Path, required=True, help="the .onnx file written by export-onnx")
    p.add_argument("--data", type=Path, required=True, help="folder of mask PNGs + waypoints.csv")
    p.add_argument(
        "--method",
        choices=("lanes", "contrastive", "kmeans", "dbscan"),
        default="lanes",
        help="headland split: lanes (default, what the planner uses: the network's split made "
        "consistent with the lanes of the mask), contrastive (the network's raw split) or a baseline",
    )
    p.add_argument(
        "--out",
        type=writable_dir,
        default=None,
        help="output folder (default: eval/DATA-METHOD)",
    )
    p.add_argument("--threads", type=positive_int, default=1, help="inference threads (default: 1)")
    _add_engine(p)
    p.set_defaults(run=_cmd_evaluate)


def _add_daemon(sub) -> None:
    from headland.edge.daemon.cli import add_daemon_arguments, run_daemon_command  # heavy imports run later

    p = sub.add_parser(
        "daemon", help="watch an inbox folder and plan every mask dropped there (systemd service)"
    )
    add_daemon_arguments(p)
    p.set_defaults(run=run_daemon_command)


def _add_status(sub) -> None:
    from headland.edge.daemon.cli import add_status_arguments, run_status_command

    p = sub.add_parser("status", help="what the edge daemon is doing (reads its status.json)")
    add_status_arguments(p)
    p.set_defaults(run=run_status_command)


def _add_upload(sub) -> None:
    from headland.mission.mavlink.cli import add_upload_arguments, run_upload_command

    p = sub.add_parser("upload", help="upload a QGroundControl .plan to the rover over MAVLink and verify it")
    add_upload_arguments(p)
    p.set_defaults(run=run_upload_command)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="headland", description="crop-row masks to rover missions")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_plan(sub)
    # The training side (generate, train) registers its commands through the entry-point group
    # "headland.commands": the edge never imports it, and the commands appear where it is installed.
    for entry in sorted(entry_points(group="headland.commands"), key=lambda e: e.name):
        entry.load()(sub)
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
    # Through the package's own module, so that commands registered from elsewhere raise the same
    # UsageError class that main() catches (not a second copy living in __main__).
    from headland.edge.cli import main as package_main

    sys.exit(package_main())
