"""The daemon subprocess and its operator: SIGTERM finishes the file being planned, SIGHUP reloads the
configuration (a bad one is refused), ``headland status`` reads status.json, and polling works."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from test_daemon_harness import (
    DaemonProcess,
    complete_out,
    daemon_command,
    field_fixtures,
    finished,
    no_daemon_outlives_its_test,  # noqa: F401 (autouse fixture)
    wait_until,
    write_config,
    write_field_tif,
    write_replay_csv,
)


@pytest.fixture
def fields(tmp_path, tmp_path_factory) -> dict[str, object]:
    good, _ = field_fixtures(tmp_path_factory.getbasetemp() / "daemon-fields", valid=4)
    names = {f"field {i}": spec for i, spec in enumerate(good)}
    write_replay_csv(tmp_path / "waypoints.csv", names)
    for stem, spec in names.items():
        write_field_tif(tmp_path / f"{stem}.tif", spec)
    return names


def _drop(tmp_path: Path, root: Path, stem: str) -> str:
    os.rename(tmp_path / f"{stem}.tif", root / "inbox" / f"{stem}.tif")
    return f"{stem}.tif"


def _status(config: Path) -> subprocess.CompletedProcess:
    return subprocess.run(daemon_command("status", "--config", str(config)), capture_output=True, text=True)


def test_sigterm_finishes_the_current_file_then_exits_cleanly(tmp_path, fields):
    root = tmp_path / "data"
    config = write_config(tmp_path / "edge.toml", root, {"waypoints_csv": tmp_path / "waypoints.csv"})
    daemon = DaemonProcess(config, tmp_path / "daemon.log")
    daemon.wait_for("^ready")
    running = _status(config)
    assert running.returncode == 0 and "running (pid" in running.stdout, running.stdout + running.stderr
    name = _drop(tmp_path, root, "field 0")
    daemon.wait_for('^claimed "field 0.tif"')
    daemon.proc.send_signal(signal.SIGTERM)
    planned_before_signal = "planned " in daemon.text()
    assert daemon.wait_exit() == 0
    log = daemon.text()
    assert not planned_before_signal  # the signal came in the middle of the file ...
    assert (root / "done" / name).is_file() and complete_out(
        root / "out" / "field 0"
    )  # ... which was finished
    assert log.rstrip().splitlines()[-1].startswith("stopped on SIGTERM: idle; 1 done")
    assert os.listdir(root / "work") == [".attempts.json"] and os.listdir(root / "out" / ".staging") == []
    status = json.loads((root / "status.json").read_text())
    assert status["state"] == "stopped" and status["counts"]["done"] == 1 and status["current"] is None
    stopped = _status(config)
    assert stopped.returncode == 1 and "not running (last state stopped" in stopped.stdout


def test_sighup_reloads_and_a_bad_config_is_refused(tmp_path, fields):
    root = tmp_path / "data"
    top = {"waypoints_csv": tmp_path / "waypoints.csv"}
    config = write_config(tmp_path / "edge.toml", root, top)
    daemon = DaemonProcess(config, tmp_path / "daemon.log")
    daemon.wait_for("^ready")
    first = _drop(tmp_path, root, "field 0")
    wait_until(lambda: finished(root, [first]), 120, daemon.text)

    write_config(config, root, top, limits={"max_pixels": 1000})
    daemon.proc.send_signal(signal.SIGHUP)
    daemon.wait_for("^reloaded the configuration")
    second = _drop(tmp_path, root, "field 1")
    wait_until(lambda: finished(root, [second]), 120, daemon.text)

    config.write_text('watch = "sometimes"\n')
    daemon.proc.send_signal(signal.SIGHUP)
    daemon.wait_for("^<3>reload refused, keeping the running configuration: .*watch: must be one of")
    third = _drop(tmp_path, root, "field 2")
    wait_until(lambda: finished(root, [third]), 120, daemon.text)
    assert daemon.stop() == 0

    assert (root / "done" / first).is_file()
    for name in (second, third):  # the reloaded limit holds, also after the refused reload
        error = json.loads((root / "failed" / f"{name}.error.json").read_text())
        assert (
            error["stage"] == "read"
            and "too many pixels" in error["reason"]
            and "limit is 1,000" in error["reason"]
        )


def test_polling_watch_plans_renamed_and_slowly_written_files(tmp_path, fields):
    root = tmp_path / "data"
    config = write_config(
        tmp_path / "edge.toml",
        root,
        {
            "waypoints_csv": tmp_path / "waypoints.csv",
            "watch": "poll",
            "poll_interval_s": 0.2,
            "settle_s": 1.0,
        },
    )
    daemon = DaemonProcess(config, tmp_path / "daemon.log")
    daemon.wait_for("^ready")
    assert "by polling every 0.2 s" in daemon.text()
    renamed = _drop(tmp_path, root, "field 0")
    data = (tmp_path / "field 1.tif").read_bytes()
    with (root / "inbox" / "field 1.tif").open("wb") as f:  # pauses shorter than settle_s
        for i in range(0, len(data), len(data) // 3 + 1):
            f.write(data[i : i + len(data) // 3 + 1])
            f.flush()
            time.sleep(0.3)
    wait_until(lambda: finished(root, [renamed, "field 1.tif"]), 120, daemon.text)
    assert daemon.stop() == 0
    assert (root / "done" / renamed).is_file() and (root / "done" / "field 1.tif").read_bytes() == data


def test_a_daemon_that_cannot_start_exits_2(tmp_path):
    """Exit status 2 is RestartPreventExitStatus in the unit: a bad config is not restarted in a loop."""
    missing_model = write_config(tmp_path / "edge.toml", tmp_path / "data", {"model": tmp_path / "none.onnx"})
    daemon = DaemonProcess(missing_model, tmp_path / "daemon.log")
    assert daemon.wait_exit() == 2
    assert "<3>cannot start: " in daemon.text() and "none.onnx: no such model file" in daemon.text()
    (tmp_path / "bad.toml").write_text('watch = "sometimes"\n')
    run = subprocess.run(
        daemon_command("daemon", "--config", str(tmp_path / "bad.toml")), capture_output=True, text=True
    )
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "watch: must be one of" in run.stderr
