"""ArduPilot Rover software in the loop, for tests and the bench only: start it, drive a mission in AUTO.

The binary and its default parameters live beside the project in ``../shared/sitl/`` (GPLv3, a test
tool, never part of the package); ``HEADLAND_SITL_DIR`` points elsewhere. Each instance runs in its
own scratch folder (a fresh folder is a factory-fresh vehicle) on its own instance number, so that
its TCP ports (5760 + 10 * I, ...) clash with no other SITL on the machine.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.params import set_params

SITL_DIR = Path(
    os.environ.get("HEADLAND_SITL_DIR", Path(__file__).resolve().parents[3].parent / "shared" / "sitl")
)
AUTO_MODE = 10  # ArduPilot Rover's AUTO
FORCE_ARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM p2: arm without the pre-arm checks
MISSION_COMPLETE = 5  # MISSION_CURRENT.mission_state
FIX_HZ = 10.0  # position fixes per simulated second
STALL_S = 120.0  # simulated s on one mission item: the rover is stuck, the drive is over


def unavailable_reason(sitl_dir: Path = SITL_DIR) -> str | None:
    """Why the SITL cannot run here (for a test skip), or None when it can."""
    binary = sitl_dir / "ardurover"
    if not binary.is_file():
        return f"no ArduPilot Rover SITL at {binary}"
    if not os.access(binary, os.X_OK):
        return f"{binary} is not executable"
    try:
        probe = subprocess.run([str(binary), "--help"], capture_output=True, timeout=10)
    except OSError as err:  # wrong architecture, missing loader or libraries
        return f"{binary} cannot run on this machine: {err}"
    except subprocess.TimeoutExpired:
        return f"{binary} --help did not return within 10 s"
    if b"--speedup" not in probe.stdout + probe.stderr:
        return f"{binary} --help does not look like ArduPilot SITL (exit {probe.returncode})"
    return None


def _ports_free(instance: int) -> bool:
    for port in (5760 + 10 * instance, 5762 + 10 * instance, 5763 + 10 * instance):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


class ArduRoverSitl:
    """One ArduPilot Rover SITL process; ``connection`` is its SERIAL0 (TCP), which boots it.

    home: (lat, lon, alt m, heading deg). `serial1`: a device string for its SERIAL1, e.g.
    ``udpclient:127.0.0.1:PORT`` to send that stream to a lossy proxy. Stopped with SIGTERM to its
    own pid on close.
    """

    def __init__(
        self,
        home: tuple[float, float, float, float],
        speedup: float = 10.0,
        sitl_dir: Path = SITL_DIR,
        serial1: str | None = None,
    ) -> None:
        self._scratch = tempfile.TemporaryDirectory(prefix="ardurover-")
        self.instance = next(i for i in range(1, 100) if _ports_free(i))
        self.port = 5760 + 10 * self.instance
        self._log = open(Path(self._scratch.name) / "sitl.log", "wb")  # noqa: SIM115 (closed in close())
        self.process = subprocess.Popen(
            [
                str(sitl_dir / "ardurover"), "--model", "rover", "--speedup", f"{speedup:g}",
                "--defaults", str(sitl_dir / "rover.parm"), f"-I{self.instance}",
                "--home", ",".join(f"{v:.8f}" for v in home),
                *(["--serial1", serial1] if serial1 else []),
            ],
            cwd=self._scratch.name, stdout=self._log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        self._wait_listening(20.0)

    @property
    def connection(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    @property
    def log_text(self) -> str:
        self._log.flush()
        return (Path(self._scratch.name) / "sitl.log").read_text(errors="replace")

    def _wait_listening(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"SITL exited with {self.process.returncode}: {self.log_text[-500:]}")
            if "SERIAL0 on TCP port" in self.log_text:
                return
            time.sleep(0.05)
        raise RuntimeError(f"SITL did not open its TCP port within {timeout:g} s")

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()
        self._scratch.cleanup()

    def __enter__(self) -> ArduRoverSitl:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def connect(sitl: ArduRoverSitl, timeout: float = 30.0) -> VehicleLink:
    """The ground station's link on SERIAL0, once the autopilot beats (the first connection boots it)."""
    link = VehicleLink(sitl.connection)
    link.wait_heartbeat(timeout)
    return link


@dataclass
class Drive:
    """What the rover did in AUTO: fixes (sim s since boot, lat, lon) and the mission item driven to."""

    fixes: list[tuple[float, float, float]] = field(default_factory=list)
    current: list[int] = field(default_factory=list)  # MISSION_CURRENT seq at each fix
    texts: list[str] = field(default_factory=list)
    complete: bool = False
    sim_s: float = 0.0
    wall_s: float = 0.0

    @property
    def lonlat(self) -> np.ndarray:
        return np.array([(lon, lat) for _, lat, lon in self.fixes])


def wait_position(link: VehicleLink, timeout: float = 60.0) -> None:
    """Until GPS has a 3D fix: by then the mission storage has long been ready (no more NO_SPACE)."""
    deadline = time.monotonic() + timeout
    while (fix := link.receive({"GPS_RAW_INT"}, deadline)) is not None:
        if fix.fix_type >= 3:
            return
    raise RuntimeError(f"no GPS fix within {timeout:g} s")


def _command(link: VehicleLink, command: int, *params: float, timeout: float = 2.0) -> int | None:
    """COMMAND_LONG, sent again until its COMMAND_ACK comes; the result, or None if none came."""
    p = list(params) + [0.0] * (7 - len(params))
    for _ in range(3):
        link.mav.command_long_send(link.target_system, link.target_component, command, 0, *p)
        deadline = time.monotonic() + timeout / 3
        while (msg := link.receive({"COMMAND_ACK"}, deadline)) is not None:
            if msg.command == command:
                return int(msg.result)
    return None


def _stream(link: VehicleLink, message_id: int, hz: float) -> None:
    _command(link, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / hz)


def _in_auto(heartbeat: mavlink2.MAVLink_heartbeat_message) -> bool:
    armed = heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return bool(armed) and heartbeat.custom_mode == AUTO_MODE


def start_auto(link: VehicleLink, timeout: float = 60.0) -> None:
    """Pre-arm checks off (no RC, no real sensors), AUTO, arm; done when the HEARTBEAT says armed in
    AUTO a few times running. Early after boot the EKF failsafe puts a rover armed in AUTO back into
    HOLD, so mode and arming are asked for again until they hold."""
    set_params(link, {"ARMING_CHECK": 0})
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        _command(link, mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO_MODE)
        _command(link, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM)
        held = 0
        while (beat := link.receive({"HEARTBEAT"}, min(deadline, time.monotonic() + 3.0))) is not None:
            held = held + 1 if _in_auto(beat) else 0
            if held == 3 or not _in_auto(beat):
                break
        if held == 3:
            return
    raise RuntimeError(f"the rover did not stay armed in AUTO within {timeout:g} s")


def drive(link: VehicleLink, timeout_wall: float, report: Callable[[str], None] | None = None) -> Drive:
    """Arm in AUTO and record fixes at FIX_HZ (simulated) until "Mission Complete" or the timeout;
    ``report`` hears the autopilot's STATUSTEXT and every change of mission item."""
    _stream(link, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, FIX_HZ)
    _stream(link, mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT, FIX_HZ)
    wall_start = time.monotonic()
    start_auto(link)
    run = Drive()
    current, boot_ms, since = 0, None, None
    deadline = wall_start + timeout_wall
    while time.monotonic() < deadline and not run.complete:
        msg = link.receive({"GLOBAL_POSITION_INT", "MISSION_CURRENT", "STATUSTEXT", "HEARTBEAT"}, deadline)
        if msg is None:
            break
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if not _in_auto(msg):
                run.texts.append(f"left AUTO (mode {msg.custom_mode}, base mode {msg.base_mode})")
                break
        elif kind == "GLOBAL_POSITION_INT":
            boot_ms = boot_ms if boot_ms is not None else msg.time_boot_ms
            run.fixes.append((msg.time_boot_ms / 1e3, msg.lat / 1e7, msg.lon / 1e7))
            run.current.append(current)
            since = since if since is not None else msg.time_boot_ms
            if msg.time_boot_ms - since > STALL_S * 1e3:
                run.texts.append(f"stuck on mission item {current} for {STALL_S:g} s")
                break
        elif kind == "MISSION_CURRENT":
            if msg.seq != current:
                if report:
                    report(f"item {msg.seq} at {run.fixes[-1][0] if run.fixes else 0:.0f} s")
                current, since = msg.seq, None
            run.complete = run.complete or msg.mission_state == MISSION_COMPLETE
        else:
            if report:
                report(msg.text)
            run.texts.append(msg.text)
            run.complete = run.complete or "Mission Complete" in msg.text
    run.wall_s = time.monotonic() - wall_start
    if run.fixes:
        run.sim_s = run.fixes[-1][0] - boot_ms / 1e3
    return run
