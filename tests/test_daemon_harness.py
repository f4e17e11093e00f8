"""Shared pieces of the daemon tests (no tests here): fields as GeoTIFF, bad masks, configs, and the
daemon as a real subprocess whose stdout is a log file the test reads.

Valid masks are generated fields with their true lane ends in the replay CSV (``waypoints_csv``), so
the tests do not depend on the quality of a model; a field counts as valid when planning it in this
process passes the route checks (the route planner decides, not the test).
"""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pytest
from pyproj import CRS

from headland.edge.georef import Georef, write_geotiff
from headland.edge.labelled import write_waypoints
from headland.edge.plan import plan_mask, surveyed

ROOT = Path(__file__).resolve().parents[1]
ROW_SPACING_M = 2.8
UPPER_LEFT_UTM = (423_000.0, 4_941_500.0)  # near Barolo, as examples/make_field.py
MISSION_FILES = ("report.json", "preview.png")
MISSION_SUFFIXES = (".plan", ".waypoints", ".geojson")


@dataclass(frozen=True)
class FieldSpec:
    seed: int
    index: int
    kind: str


def make_field(spec: FieldSpec):
    from headland.models.fields import generate_field

    return generate_field(spec.seed, spec.index, spec.kind)


def georef_of(field) -> Georef:
    gsd = ROW_SPACING_M / field.spacing
    return Georef((gsd, 0.0, UPPER_LEFT_UTM[0], 0.0, -gsd, UPPER_LEFT_UTM[1]), "EPSG:32632")


def write_field_tif(path: Path, spec: FieldSpec):
    field = make_field(spec)
    write_geotiff(path, field.mask, georef_of(field))
    return field


def field_fixtures(cache: Path, valid: int, failing: int = 0) -> tuple[list[FieldSpec], list[FieldSpec]]:
    """``valid`` fields whose plan passes the route checks and ``failing`` whose plan does not.

    Decided by planning each candidate here (cached in ``cache`` for the session).
    """
    cache.mkdir(parents=True, exist_ok=True)
    verdict_file = cache / "verdicts.json"
    verdicts = json.loads(verdict_file.read_text()) if verdict_file.exists() else {}
    good, bad = [], []
    for seed in range(1, 100):
        for index in range(4):
            for kind in ("straight", "curved"):
                if len(good) >= valid and len(bad) >= failing:
                    verdict_file.write_text(json.dumps(verdicts))
                    return good, bad
                spec = FieldSpec(seed, index, kind)
                key = f"{seed}-{index}-{kind}"
                if key not in verdicts:
                    field = write_field_tif(cache / "candidate.tif", spec)
                    result = plan_mask(
                        cache / "candidate.tif",
                        cache / "candidate",
                        surveyed(field.waypoints, field.labels),  # the file's pixels, as the replay CSV
                    )
                    verdicts[key] = result.passed
                (good if verdicts[key] else bad).append(spec)
    raise AssertionError("not enough fields")


def write_replay_csv(path: Path, entries: dict[str, FieldSpec]) -> None:
    """waypoints.csv with the true lane ends of each field under its file stem."""
    rows = []
    for stem, spec in entries.items():
        field = make_field(spec)
        rows.append((stem, field.waypoints, field.labels))
    write_waypoints(path, rows)


# -- bad masks -------------------------------------------------------------------------------------------


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def huge_png_header(width: int = 60000, height: int = 60000) -> bytes:
    """A PNG whose header claims width x height px, with a few bytes of pixel data: a decompression bomb."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\0" * 1024)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", idat)
        + _png_chunk(b"IEND", b"")
    )


def png_bytes(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


def no_rows_png() -> bytes:
    return png_bytes(np.full((200, 200), 255, np.uint8))


def write_world_files(png: Path, georef: Georef) -> None:
    """A .pgw (GDAL order: A, D, B, E, then the centre of the upper-left pixel) and a .prj."""
    a, b, c, d, e, f = georef.affine
    lines = [a, d, b, e, c + a / 2 + b / 2, f + d / 2 + e / 2]
    png.with_suffix(".pgw").write_text("\n".join(f"{v:.10f}" for v in lines) + "\n")
    png.with_suffix(".prj").write_text(CRS.from_user_input(georef.crs).to_wkt())


# -- the daemon as a subprocess -----------------------------------------------------------------------


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    return json.dumps(str(value))


def write_config(path: Path, root: Path, top: dict, **tables: dict) -> Path:
    """A daemon config: ``top`` keys, then ``[folders] root`` and the given tables."""
    lines = [f"{k} = {toml_value(v)}" for k, v in top.items()]
    lines += ["", "[folders]", f"root = {toml_value(root)}"]
    for name, table in tables.items():
        lines += ["", f"[{name}]", *(f"{k} = {toml_value(v)}" for k, v in table.items())]
    path.write_text("\n".join(lines) + "\n")
    return path


def daemon_command(*args: str) -> list[str]:
    """The handler the CLI wires as ``headland daemon`` / ``headland status``, run as a module."""
    return [sys.executable, "-m", "headland.edge.daemon.cli", *args]


class DaemonProcess:
    """``headland daemon --config FILE`` as a subprocess; its stdout (the event log) goes to a file.

    Every instance is in ``live`` until it has exited: ``no_daemon_outlives_its_test`` kills the rest.
    """

    live: ClassVar[set[DaemonProcess]] = set()

    def __init__(self, config: Path, log: Path, env: dict[str, str] | None = None) -> None:
        self.log_path = log
        self._log_file = log.open("ab")
        self._offset = log.stat().st_size  # this run's lines start here
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen(
            daemon_command("daemon", "--config", str(config)),
            stdout=self._log_file,
            stderr=subprocess.STDOUT,
            env=full_env,
            cwd=ROOT,
        )
        DaemonProcess.live.add(self)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def text(self) -> str:
        """This run's log so far."""
        with self.log_path.open("rb") as f:
            f.seek(self._offset)
            return f.read().decode("utf-8", "replace")

    def wait_for(self, pattern: str, timeout: float = 60.0, count: int = 1) -> str:
        """Block until ``pattern`` (a regex) occurs ``count`` times in this run's log."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.text()
            if len(re.findall(pattern, text, re.M)) >= count:
                return text
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited {self.proc.returncode} waiting for {pattern!r}:\n{text}")
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {pattern!r}:\n{self.text()}")

    def stop(self, timeout: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.wait_exit(timeout)

    def kill9(self) -> None:
        self.proc.kill()
        self.wait_exit(30)

    def wait_exit(self, timeout: float = 60.0) -> int:
        code = self.proc.wait(timeout)
        self._log_file.close()
        DaemonProcess.live.discard(self)
        return code


@pytest.fixture(autouse=True)
def no_daemon_outlives_its_test():
    """Import into a test module: after each test, kill -9 the daemons a failed test left running."""
    yield
    for daemon in list(DaemonProcess.live):
        daemon.kill9()


def wait_until(
    predicate: Callable[[], bool], timeout: float = 60.0, what: str | Callable[[], str] = "condition"
) -> None:
    """Poll ``predicate``; on timeout fail with ``what`` (a callable is asked then, for a fresh log)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what() if callable(what) else what}")


def finished(root: Path, names: list[str]) -> bool:
    """Every name is in done/ or failed/."""
    return all((root / "done" / n).exists() or os.path.lexists(root / "failed" / n) for n in names)


def complete_out(out: Path) -> bool:
    stem = out.name
    return all((out / n).is_file() for n in MISSION_FILES) and all(
        (out / f"{stem}{s}").is_file() for s in MISSION_SUFFIXES
    )


def build_silent_model(folder: Path) -> Path:
    """A random-weight checkpoint that finds no waypoints, exported to ONNX (once per session)."""
    model = folder / "silent.onnx"
    if model.exists():
        return model
    import torch

    from headland.export.onnx_export import export_onnx
    from headland.export.parity import ParityCheck
    from headland.models.network import WaypointNet
    from headland.models.train import save_weights

    folder.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    net = WaypointNet()
    with torch.no_grad():  # plain random weights fire thousands of waypoints; these fire none
        net.estimation_head.bias[0] = -30.0
    save_weights(folder / "silent.pt", net, info={"train_data": "none: random weights for the tests"})
    quick = ParityCheck(sizes=((160, 160),), data_root=None, synthetic_masks=1)
    return export_onnx(folder / "silent.pt", model, check=quick).path
