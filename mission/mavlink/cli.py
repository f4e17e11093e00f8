"""``headland upload DIR_OR_PLAN --to CONNECTION [--fence] [--rally] [--verify]``: the CLI's upload handler.

Exit codes: 0 when the vehicle holds the plan (with --verify, the default: its read-back matched),
1 when the upload failed, 2 for bad input (plan, connection string, key file). Errors are one line.
pymavlink is imported only when the command runs, so building the CLI parser stays fast.
"""

from __future__ import annotations

import argparse
import sys

from headland.mission.mavlink.plan_reader import read_plan
from headland.mission.mavlink.signing import load_signing_key
from headland.mission.rover import RoverConfig, load_autopilot_params, load_rover_config

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
PROG = "headland upload"


def add_upload_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``headland upload`` (call on the subparser)."""
    parser.add_argument(
        "plan", metavar="DIR_OR_PLAN", help="a QGroundControl .plan, or a folder with exactly one"
    )
    parser.add_argument(
        "--to", required=True, metavar="CONNECTION",
        help="pymavlink connection: udpin:0.0.0.0:14550, udpout:HOST:PORT, tcp:HOST:5760, /dev/ttyACM0,57600",
    )  # fmt: skip
    parser.add_argument("--fence", action="store_true", help="also upload the plan's geofence")
    parser.add_argument("--rally", action="store_true", help="also upload the plan's rally points")
    parser.add_argument(
        "--verify", action=argparse.BooleanOptionalAction, default=True,
        help="read the items back and compare them (default: on; --no-verify trusts the vehicle's ACK)",
    )  # fmt: skip
    parser.add_argument(
        "--signing-key", metavar="FILE",
        help="MAVLink 2 signing key: the 32-byte secret as 64 hex digits (openssl rand -hex 32)",
    )  # fmt: skip
    parser.add_argument(
        "--rover", metavar="FILE",
        help="rover TOML: its [rover] settings are what the autopilot's parameters are checked against "
        "(warnings), its [autopilot] table is set on the vehicle and read back",
    )  # fmt: skip
    parser.add_argument("--source-system", type=int, default=255, help="our system id (default: 255)")
    parser.add_argument("--source-component", type=int, default=190, help="our component id (default: 190)")
    parser.add_argument(
        "--target-system", type=int, default=None, help="the vehicle's system id (default: first)"
    )
    parser.add_argument("--target-component", type=int, default=None, help="the autopilot's component id")
    parser.add_argument("--heartbeat-timeout", type=float, default=5.0, help="s to wait for the vehicle")
    parser.add_argument(
        "--no-space-grace", type=float, default=3.0,
        help="s to retry NO_SPACE (a freshly booted ArduPilot) before calling it a failure",
    )  # fmt: skip
    parser.add_argument(
        "--read-deadline", type=float, default=120.0,
        help="s a read-back may take in all; it goes on while the vehicle answers (default: 120)",
    )  # fmt: skip


class _ProgressBars:
    """One tqdm bar per stage ("upload mission", "read back mission", ...) on stderr; none off a terminal."""

    def __init__(self) -> None:
        self._stage: str | None = None
        self._bar = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        from tqdm import tqdm

        if stage != self._stage:
            self.close()
            self._stage = stage
            self._bar = tqdm(total=total, desc=stage, unit="item", file=sys.stderr, disable=None, leave=False)
        self._bar.update(done - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def run_upload_command(args: argparse.Namespace) -> int:
    """Handler for ``headland upload``; returns the exit code."""
    from headland.mission.mavlink.upload import upload

    try:
        plan = read_plan(args.plan)
        key = load_signing_key(args.signing_key) if args.signing_key else None
        rover, wanted = load_rover_config(args.rover), load_autopilot_params(args.rover)
        bars = _ProgressBars()
        try:
            result = upload(
                args.to, plan.mission, plan.fence if args.fence else None, plan.rally if args.rally else None,
                verify=args.verify, progress=bars, signing_key=key, source_system=args.source_system,
                source_component=args.source_component, target_system=args.target_system,
                target_component=args.target_component, heartbeat_timeout=args.heartbeat_timeout,
                no_space_grace=args.no_space_grace, read_deadline=args.read_deadline,
            )  # fmt: skip
        finally:
            bars.close()
    except ValueError as err:  # PlanError, SigningKeyError, rover file, ConnectionStringError, bad items
        print(f"{PROG}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not result.ok:
        print(f"{PROG}: {result.message}", file=sys.stderr)
        return EXIT_FAILED
    print(result.message)
    return _fit_autopilot(args, key, rover, wanted)


def _fit_autopilot(args: argparse.Namespace, key: bytes | None, rover: RoverConfig, wanted: dict) -> int:
    """After the upload: set the rover file's [autopilot] table and warn where parameters misfit."""
    from headland.mission.mavlink.link import LinkError, VehicleLink
    from headland.mission.mavlink.params import ParamError, fit_autopilot

    try:
        with VehicleLink(
            args.to, source_system=args.source_system, source_component=args.source_component, signing_key=key
        ) as link:
            link.wait_heartbeat(args.heartbeat_timeout, args.target_system, args.target_component)
            changes, warnings = fit_autopilot(link, rover, wanted, fence=args.fence)
    except (LinkError, ParamError) as err:
        print(f"{PROG}: autopilot parameters: {err}", file=sys.stderr)
        return EXIT_FAILED
    for line in changes:
        print(f"set {line} (read back)")
    for line in warnings:
        print(f"{PROG}: warning: {line}", file=sys.stderr)
    return EXIT_OK
