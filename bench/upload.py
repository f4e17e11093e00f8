"""Uploads on a bad radio link: how many succeed, false failures, median and max time, per client and loss.

Vehicles: MAVSDK's MissionRawServer (a fresh one per run) behind the loopback LossyLink proxy, which
drops `loss` of the packets in each direction and duplicates and reorders loss/5 each more; and
ArduPilot Rover SITL (../shared/sitl/, a fresh one per run) behind the same proxy on its UDP port,
uploading the bundled example's mission. Clients:
- `headland upload` (the CLI, verified by read-back: the default), timed from its start to the line
  that reports the upload (the autopilot parameter check that follows is not an upload);
- `headland upload --no-verify`;
- the library's MissionClient.upload_verified, timed from the first MISSION_COUNT;
- MAVProxy's `wp load` (no read-back) when `mavproxy.py` is installed, typed a second after it came
  online, timed from the command to the moment the vehicle holds the mission, given up after
  --mavproxy-limit s.
A false failure is a run reported as failed while the vehicle holds exactly the mission: MAVSDK's
own record of what it stored; for ArduPilot, a clean read-back over its TCP port.
Run: .venv/bin/python bench/upload.py   (needs the mavsdk test dependency; minutes per loss level)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from headland.mission.files import plan_json, waypoints_text
from headland.mission.items import Command, Frame, MissionItem, MissionType
from headland.mission.mavlink.client import MissionClient
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.plan_reader import read_plan
from headland.mission.mavlink.testing import ardupilot
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, LossyLink
from headland.mission.mavlink.testing.sim_vehicle import MavsdkVehicle
from headland.mission.mavlink.verify import first_difference

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "vineyard.tif"
# The CLI through the interpreter running the bench, so that it runs the code this bench imports.
CLI = [sys.executable, "-m", "headland.edge.cli"]
# MAVProxy beside this interpreter (a venv that is not activated) or on PATH; None when not installed.
MAVPROXY = shutil.which("mavproxy.py", path=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")


@dataclass
class Run:
    ok: bool  # the client reported success
    seconds: float
    holds: bool  # the vehicle holds exactly the mission, whatever the client reported
    why: str = ""  # what the client reported, when it failed

    @property
    def false_failure(self) -> bool:
        return not self.ok and self.holds


def rows_mission(n: int) -> list[MissionItem]:
    """Home, then waypoints along 50-point rows with the sprayer switched at each row end."""
    items = [MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=45.07, lon=7.61)]
    for i in range(1, n):
        row, along = divmod(i, 50)
        if along == 0:
            items.append(
                MissionItem(Command.DO_SET_SERVO, params=(9.0, 1100.0 + 800.0 * (row % 2), 0.0, 0.0))
            )
        else:
            lat, lon = 45.07 + along * 3.3e-6, 7.61 + row * 2.7e-5
            items.append(
                MissionItem(Command.NAV_WAYPOINT, params=(0.0, 0.0, 0.0, math.nan), lat=lat, lon=lon)
            )
    return items


def _proxy(loss: float, seed: int, vehicle_port: int | None) -> LossyLink:
    return LossyLink(
        vehicle_port, drop=loss, duplicate=loss / 5, reorder=loss / 5, seed=seed, max_seconds=600
    )


def cli_upload(plan: Path, connection: str, *extra: str) -> tuple[bool, float, str]:
    """`headland upload`: (reported the upload done, seconds from start to that report, its error)."""
    start = time.monotonic()
    command = [*CLI, "upload", str(plan), "--to", connection, "--heartbeat-timeout", "10", *extra]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in process.stdout:
            if " uploaded " in line:
                return True, time.monotonic() - start, ""
        return False, time.monotonic() - start, process.stderr.read().strip()
    finally:
        process.terminate()  # the parameter check after the upload is not what is measured here
        process.wait()


def library_upload(connection: str, mission: list[MissionItem]) -> tuple[bool, float, str]:
    with VehicleLink(connection) as link:
        link.wait_heartbeat(10.0)  # not timed: MAVSDK beats once a second
        start = time.monotonic()
        result = MissionClient(link).upload_verified(mission)
        return result.ok, time.monotonic() - start, "" if result.ok else result.message


def mavproxy_upload(
    waypoints: Path, connection: str, holds: Callable[[], bool], limit: float
) -> tuple[bool, float]:
    """MAVProxy's `wp load`, typed once it is online; done when the vehicle holds the mission (or,
    where ``holds`` is None, when MAVProxy says it sent the last item the vehicle asked for: it does
    not wait for the final ACK)."""
    with tempfile.TemporaryDirectory(prefix="mavproxy-") as state:
        process = subprocess.Popen(
            [MAVPROXY, f"--master={connection}", f"--state-basedir={state}", f"--logfile={state}/log"],
            cwd=state, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        )  # fmt: skip
        online, accepted = threading.Event(), threading.Event()
        threading.Thread(target=_watch_online, args=(process, online, accepted), daemon=True).start()
        try:
            if not online.wait(30.0):
                return False, 0.0
            time.sleep(1.0)  # not timed: MAVProxy reads the vehicle's mission when it comes online
            start = time.monotonic()
            process.stdin.write(f"wp load {waypoints}\n".encode())
            process.stdin.flush()
            while time.monotonic() - start < limit:
                if accepted.is_set() if holds is None else holds():
                    return True, time.monotonic() - start
                time.sleep(0.05)
            return False, time.monotonic() - start
        finally:
            process.kill()
            process.wait()


def _watch_online(process: subprocess.Popen, online: threading.Event, accepted: threading.Event) -> None:
    for line in iter(process.stdout.readline, b""):
        if b"online system" in line:
            online.set()
        if re.search(rb"Loaded \d+ \w+ in ", line):  # it sent the item the vehicle asked for last
            accepted.set()


def mavsdk_run(client: str, mission: list[MissionItem], files: dict[str, Path], loss: float, seed: int,
               mavproxy_limit: float) -> Run:  # fmt: skip
    with MavsdkVehicle() as vehicle, _proxy(loss, seed, vehicle.port) as proxy:
        connection = f"udpout:{LOOPBACK}:{proxy.client_port}"

        def holds() -> bool:
            return first_difference(mission, vehicle.stored, MissionType.MISSION) is None

        def holds_commands() -> bool:
            # MAVProxy sends float MISSION_ITEMs, whose lat/lon lose precision: count and commands only
            return [it.command for it in vehicle.stored] == [it.command for it in mission]

        if client == "headland upload":
            ok, seconds, why = cli_upload(files["plan"], connection)
        elif client == "headland upload --no-verify":
            ok, seconds, why = cli_upload(files["plan"], connection, "--no-verify")
        elif client == "library upload_verified":
            ok, seconds, why = library_upload(connection, mission)
        else:
            ok, seconds = mavproxy_upload(files["waypoints"], connection, holds_commands, mavproxy_limit)
            return Run(ok, seconds, holds_commands(), "" if ok else "the vehicle did not get the mission")
        return Run(ok, seconds, holds(), why)


def sitl_run(
    client: str,
    files: dict[str, Path],
    mission: list[MissionItem],
    loss: float,
    seed: int,
    mavproxy_limit: float,
) -> Run:
    """One upload to a fresh ArduPilot Rover SITL through the proxy on its SERIAL1, checked after by a
    clean read-back on SERIAL0."""
    with _proxy(loss, seed, None) as proxy:
        serial1 = f"udpclient:{LOOPBACK}:{proxy.vehicle_side_port}"
        with ardupilot.ArduRoverSitl((44.6227, 8.0296, 240.0, 0.0), serial1=serial1) as sitl:
            with ardupilot.connect(sitl) as clean:
                ardupilot.wait_position(clean)  # mission storage ready: no NO_SPACE in the figures
                connection = f"udpout:{LOOPBACK}:{proxy.client_port}"
                if client == "MAVProxy wp load":
                    # Timed to MAVProxy's own "Loaded N waypoints in": its upload done, unverified.
                    ok, seconds = mavproxy_upload(files["waypoints"], connection, None, mavproxy_limit)
                    why = "" if ok else "MAVProxy did not finish the upload"
                else:
                    ok, seconds, why = cli_upload(files["plan"], connection, *client.split()[2:])
                stored = MissionClient(clean).download()
                # MAVProxy sends float MISSION_ITEMs, whose lat/lon lose precision: commands only
                same = stored.ok and [it.command for it in stored.items] == [it.command for it in mission]
                if client != "MAVProxy wp load":
                    same = stored.ok and first_difference(mission, stored.items, MissionType.MISSION) is None
                return Run(ok, seconds, same, why)


def report(vehicle: str, loss: float, client: str, runs: list[Run]) -> None:
    times = [r.seconds for r in runs if r.ok]
    median = f"{statistics.median(times):8.1f}" if times else f"{'-':>8}"
    longest = f"{max(times):6.1f}" if times else f"{'-':>6}"
    ok = f"{sum(r.ok for r in runs)}/{len(runs)}"
    false = sum(r.false_failure for r in runs)
    print(f"{vehicle:<9} {loss:>4.0%}  {client:<28} {ok:>6} {false:>6} {median} {longest}", flush=True)
    for seed, run in enumerate(runs, start=1):
        if not run.ok:
            print(f"    seed {seed}: {run.why[-300:]}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--items", type=int, default=500, help="MAVSDK mission size (default 500)")
    parser.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1, 0.3])
    parser.add_argument("--seeds", type=int, default=8, help="runs per loss level and client (seeds 1..N)")
    parser.add_argument(
        "--clients", nargs="+", default=["cli", "no-verify", "library", "mavproxy"],
        choices=["cli", "no-verify", "library", "mavproxy"],
    )  # fmt: skip
    parser.add_argument("--mavproxy-limit", type=float, default=90.0, help="s before a wp load has failed")
    parser.add_argument("--sitl-seeds", type=int, default=5, help="ArduPilot SITL runs (0: none)")
    parser.add_argument("--sitl-loss", type=float, nargs="+", default=[0.3])
    parser.add_argument(
        "--sitl-clients", nargs="+", default=["cli"], choices=["cli", "no-verify", "mavproxy"],
    )  # fmt: skip
    args = parser.parse_args()
    names = {
        "cli": "headland upload", "no-verify": "headland upload --no-verify",
        "library": "library upload_verified", "mavproxy": "MAVProxy wp load",
    }  # fmt: skip
    clients = [names[c] for c in args.clients if c != "mavproxy" or MAVPROXY]
    mission = rows_mission(args.items)
    print(f"{'vehicle':<9} {'loss':>4}  {'client':<28} {'ok':>6} {'false':>6} {'median s':>8} {'max s':>6}")
    with tempfile.TemporaryDirectory(prefix="bench-upload-") as folder:
        files = {"plan": Path(folder) / "rows.plan", "waypoints": Path(folder) / "rows.waypoints"}
        files["plan"].write_text(json.dumps(plan_json(mission, [], 1.0)))
        files["waypoints"].write_text(waypoints_text(mission))
        for loss in args.loss:
            for client in clients:
                seeds = range(1, args.seeds + 1)
                runs = [mavsdk_run(client, mission, files, loss, s, args.mavproxy_limit) for s in seeds]
                report("MAVSDK", loss, client, runs)
        why_not = ardupilot.unavailable_reason()
        if args.sitl_seeds and why_not:
            print(f"ArduPilot SITL skipped: {why_not}")
        elif args.sitl_seeds:
            out = Path(folder) / "example"
            subprocess.run([*CLI, "plan", str(EXAMPLE), "--out", str(out)], check=True, capture_output=True)
            example_files = {"plan": out / "vineyard.plan", "waypoints": out / "vineyard.waypoints"}
            example = read_plan(str(example_files["plan"])).mission
            for loss in args.sitl_loss:
                for client in [names[c] for c in args.sitl_clients if c != "mavproxy" or MAVPROXY]:
                    runs = [
                        sitl_run(client, example_files, example, loss, s, args.mavproxy_limit)
                        for s in range(1, args.sitl_seeds + 1)
                    ]
                    report("ArduPilot", loss, f"{client} ({len(example)} items)", runs)


if __name__ == "__main__":
    main()
