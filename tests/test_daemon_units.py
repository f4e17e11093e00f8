"""The daemon's parts in this process: configuration, the inbox watch, claims and moves, the attempt
ledger, the waypoint source and the status text. The daemon as a whole: test_daemon*.py."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from headland.edge.daemon import inbox as inbox_module
from headland.edge.daemon.cli import describe, main
from headland.edge.daemon.config import ConfigError, check_config, load_config
from headland.edge.daemon.inbox import (
    AttemptLedger,
    Inbox,
    filesystem_type,
    move_with_sidecars,
    rename_noreplace,
    write_atomic,
)
from headland.edge.daemon.waypoints import WaypointSource, WaypointsUnavailable
from headland.edge.labelled import write_waypoints
from headland.edge.plan import DEFAULT_MODEL

ROOT = Path(__file__).resolve().parents[1]


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "edge.toml"
    path.write_text(text)
    return path


# -- configuration ----------------------------------------------------------------------------------


def test_example_config_reads_as_documented():
    config = load_config(ROOT / "systemd" / "headland-edge.toml")
    assert config.folders.inbox == Path("/var/lib/headland/inbox")
    assert config.folders.status == Path("/var/lib/headland/status.json")
    assert config.model == DEFAULT_MODEL and config.waypoints_csv is None
    assert config.watch == "auto" and config.max_attempts == 3
    assert config.limits.max_pixels == 400_000_000  # a 16,000 x 16,000 px drone mask is accepted
    assert config.limits.max_plan_pixels == 25_000_000
    assert config.upload is not None and config.upload.to == "/dev/ttyACM0,115200" and config.upload.fence


def test_relative_paths_and_defaults(tmp_path):
    config = load_config(_config(tmp_path, 'waypoints_csv = "survey/waypoints.csv"\n[folders]\nroot = "d"\n'))
    assert config.waypoints_csv == tmp_path / "survey" / "waypoints.csv"
    assert config.model is None  # replay only: no default model
    assert config.folders.work == tmp_path / "d" / "work" and config.folders.out == tmp_path / "d" / "out"
    assert config.upload is None and config.rover.turning_radius_m == 1.5


def test_every_problem_is_one_line_naming_file_table_and_key(tmp_path):
    path = _config(
        tmp_path,
        'watch = "fanotify"\nthreads = 0\ncolour = "red"\nmax_attempts = true\n'
        '[limits]\nmax_pixels = "many"\n[rover]\nwidth_m = -1.0\nwheels = 4\n[upload]\nattempts = 2\n',
    )
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    problems = caught.value.problems
    assert all("\n" not in p and p.startswith(f"{path}: ") for p in problems)
    joined = "\n".join(problems)
    for words in (
        "watch: must be one of auto, inotify, poll",
        "threads: must be at least 1",
        "colour: unknown setting",
        "max_attempts: must be int, got True",
        "[limits] max_pixels: must be int",
        "[rover] wheels: unknown setting",
        "[rover]: turning_radius_m and width_m must be positive",
        "[upload] to: the rover's connection string is required",
    ):
        assert words in joined, words
    assert len(problems) == 8


def test_not_toml_is_one_problem(tmp_path):
    with pytest.raises(ConfigError) as caught:
        load_config(_config(tmp_path, "watch = \n"))
    assert len(caught.value.problems) == 1 and "not valid TOML" in caught.value.problems[0]


def test_check_config_looks_at_what_the_settings_point_to(tmp_path):
    (tmp_path / "blocked").write_text("a file where a folder should be")
    (tmp_path / "key").write_text("not hex")
    path = _config(
        tmp_path,
        'model = "missing.onnx"\nwaypoints_csv = "labels.csv"\n[folders]\nroot = "blocked/data"\n'
        '[upload]\nto = "/dev/ttyACM0,fast"\nsigning_key = "key"\n',
    )
    with pytest.raises(ConfigError) as caught:
        check_config(path)
    joined = "\n".join(caught.value.problems)
    assert "model: " in joined and "no such model file" in joined
    assert "waypoints_csv: " in joined and "must be named waypoints.csv" in joined
    assert "blocked is not a folder" in joined
    assert "[upload] to: baud rate 'fast'" in joined
    assert "[upload] signing_key: " in joined and "64 hexadecimal digits" in joined


def test_check_config_command_exit_codes(tmp_path, capsys):
    write_waypoints(tmp_path / "waypoints.csv", [])
    good = _config(tmp_path, 'waypoints_csv = "waypoints.csv"\n[folders]\nroot = "data"\n')
    assert main(["daemon", "--check-config", str(good)]) == 0
    assert "configuration ok" in capsys.readouterr().out
    assert not (tmp_path / "data").exists()  # checking starts nothing, creates nothing
    (tmp_path / "bad.toml").write_text('watch = "sometimes"\nthreads = "two"\n')
    assert main(["daemon", "--check-config", str(tmp_path / "bad.toml")]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and all(line.startswith("headland daemon: ") for line in lines)


# -- the inbox ---------------------------------------------------------------------------------------


def _drain(inbox: Inbox, timeout: float = 0.3, claim: bool = False) -> list[str]:
    """Names the inbox reports within ``timeout``; with ``claim`` each is removed, as a claim does."""
    deadline = time.monotonic() + timeout
    names: list[str] = []
    while time.monotonic() < deadline:
        inbox.wait(0.05)
        while (name := inbox.take()) is not None:
            names.append(name)
            if claim:
                (inbox.folder / name).unlink()
    return names


def test_a_file_is_ready_when_its_writer_closes_it_not_when_it_appears(tmp_path):
    inbox = Inbox(tmp_path, "inotify", settle_s=60)
    assert inbox.method == "inotify"
    with (tmp_path / "slow mask.tif").open("wb") as f:
        f.write(b"half")
        f.flush()
        assert _drain(inbox) == []
        f.write(b"the rest")
    assert _drain(inbox) == ["slow mask.tif"]
    inbox.close()


def test_renamed_in_is_ready_temporary_names_and_sidecars_are_not(tmp_path):
    inbox_dir, elsewhere = tmp_path / "inbox", tmp_path / "elsewhere"
    inbox_dir.mkdir()
    elsewhere.mkdir()
    inbox = Inbox(inbox_dir, "inotify", settle_s=60)
    (elsewhere / "from outside.tif").write_bytes(b"x")
    os.rename(elsewhere / "from outside.tif", inbox_dir / "from outside.tif")
    for name in (".hidden.tif", "copy.tif.part", "copy.TMP", "field.pgw", "field.prj", "field.json"):
        (inbox_dir / name).write_bytes(b"x")
    (inbox_dir / "done writing.tif.part").write_bytes(b"x")
    os.rename(inbox_dir / "done writing.tif.part", inbox_dir / "done writing.tif")
    assert _drain(inbox) == ["from outside.tif", "done writing.tif"]
    inbox.close()


def test_links_and_folders_are_reported_at_creation(tmp_path):
    inbox = Inbox(tmp_path, "inotify", settle_s=60)
    os.symlink("/etc/hostname", tmp_path / "link.tif")
    (tmp_path / "folder.tif").mkdir()
    assert _drain(inbox) == ["link.tif", "folder.tif"]
    inbox.close()


def test_files_there_before_the_watch_are_taken_once_settled_oldest_first(tmp_path):
    for i, name in enumerate(["b.tif", "a.tif"]):
        (tmp_path / name).write_bytes(b"x")
        os.utime(tmp_path / name, (1000 + i, 1000 + i))
    (tmp_path / "fresh.tif").write_bytes(b"x")  # may still be open by a writer: waits settle_s
    inbox = Inbox(tmp_path, "inotify", settle_s=0.6)
    assert inbox.take() == "b.tif" and inbox.take() == "a.tif" and inbox.take() is None
    assert inbox.pending == 1
    assert _drain(inbox, 0.2) == []
    assert _drain(inbox, 1.5) == ["fresh.tif"]
    inbox.close()


def test_polling_is_the_fallback_without_inotify(tmp_path, monkeypatch):
    def no_inotify(_folder):
        raise OSError(24, "Too many open files")

    monkeypatch.setattr(inbox_module, "InotifyWatch", no_inotify)
    inbox = Inbox(tmp_path, "auto", poll_interval_s=0.1, settle_s=0.2)
    assert inbox.method == "poll" and "inotify unavailable" in inbox.fallback
    (tmp_path / "dropped.tif").write_bytes(b"x")
    (tmp_path / ".temp.tif").write_bytes(b"x")
    assert _drain(inbox, 1.0, claim=True) == ["dropped.tif"]


def test_a_network_filesystem_is_polled(tmp_path, monkeypatch):
    monkeypatch.setattr(inbox_module, "filesystem_type", lambda _folder: "nfs4")
    inbox = Inbox(tmp_path, "auto")
    assert inbox.method == "poll" and inbox.fallback == "nfs4 filesystem"
    assert Inbox(tmp_path, "inotify").method == "inotify"  # an explicit choice is kept


def test_filesystem_type_reads_mountinfo(tmp_path):
    kind = filesystem_type(tmp_path)
    mounts = Path("/proc/self/mountinfo").read_text()
    assert kind and f" - {kind} " in mounts


def test_moves_never_overwrite_and_take_the_sidecars(tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.mkdir()
    dst.mkdir()
    for name in ("field 1.png", "field 1.pgw", "field 1.prj", "field 1.geo.json", "field 10.pgw"):
        (src / name).write_text(name)
    assert move_with_sidecars("field 1.png", src, dst) == ["field 1.geo.json", "field 1.pgw", "field 1.prj"]
    assert sorted(os.listdir(src)) == ["field 10.pgw"]
    (src / "field 1.png").write_text("newer")
    with pytest.raises(FileExistsError):
        rename_noreplace(src / "field 1.png", dst / "field 1.png")
    assert (dst / "field 1.png").read_text() == "field 1.png" and (src / "field 1.png").read_text() == "newer"
    move_with_sidecars("field 1.png", src, dst, replace=True)
    assert (dst / "field 1.png").read_text() == "newer"


def test_attempt_ledger_survives_a_restart(tmp_path):
    path, warnings = tmp_path / ".attempts.json", []
    ledger = AttemptLedger(path, warnings.append)
    assert ledger.begin("a.tif") == 1 and ledger.begin("a.tif") == 2 and ledger.begin("b.tif") == 1
    again = AttemptLedger(path, warnings.append)  # what the next process reads
    assert again.previous("a.tif") == 2 and again.previous("c.tif") == 0
    again.finish("b.tif")
    again.keep_only({"x.tif"})
    assert json.loads(path.read_text()) == {}
    path.write_text("{not json")
    assert AttemptLedger(path, warnings.append).attempts == {} and len(warnings) == 1
    assert os.listdir(tmp_path) == [".attempts.json"]  # no temporary left beside it


def test_write_atomic_replaces_whole(tmp_path):
    write_atomic(tmp_path / "status.json", b"old")
    write_atomic(tmp_path / "status.json", b"new")
    assert (tmp_path / "status.json").read_bytes() == b"new" and os.listdir(tmp_path) == ["status.json"]


# -- waypoints and status ------------------------------------------------------------------------------


def test_surveyed_waypoints_are_replayed_and_reread_when_the_csv_changes(tmp_path):
    xy, labels = np.array([[10.0, 5.0], [10.0, 90.0]]), np.array([0, 1])
    write_waypoints(tmp_path / "waypoints.csv", [("block 1", xy, labels)])
    source = WaypointSource(None, 1, tmp_path / "waypoints.csv")
    detect, origin = source.detector("block 1")
    found_xy, found_labels = detect(np.zeros((100, 100), bool))
    assert origin == "surveyed" and np.allclose(found_xy, xy) and list(found_labels) == [0, 1]
    with pytest.raises(WaypointsUnavailable, match="outside the 50 x 50 px mask"):
        detect(np.zeros((50, 50), bool))
    detect, origin = source.detector("block 2")
    assert origin == "none"
    with pytest.raises(WaypointsUnavailable, match="no surveyed waypoints for 'block 2'"):
        detect(np.zeros((100, 100), bool))
    write_waypoints(tmp_path / "waypoints.csv", [("block 1", xy, labels), ("block 2", xy, labels)])
    assert source.detector("block 2")[1] == "surveyed"


def test_status_text_for_a_person():
    status = {
        "state": "processing", "pid": 42, "started_at": 1000.0, "updated_at": 4700.0, "current": "a b.tif",
        "counts": {"done": 7, "failed": 2, "quarantined": 1, "uploaded": 6, "upload_failed": 1},
        "waiting": 3, "watch": "inotify",
        "last_error": {"file": "x.png", "stage": "read", "reason": "empty file", "at": "2026-05-01T10:00Z"},
    }  # fmt: skip
    text = describe(status, running=True, now=4701.0)
    assert "running (pid 42), up 1 h 01 min, processing" in text
    assert "7 done, 2 failed (1 quarantined); uploads 6 ok, 1 failed" in text
    assert "planning now: a b.tif" in text and "last error: x.png at read: empty file" in text
    assert "3 file(s) waiting" in text
    assert describe(status, running=False, now=4760.0).startswith("headland edge daemon: not running")
