"""The edge daemon as a real subprocess on real folders with real inotify: forty masks dropped while it
runs, kill -9 at random points, and a file that crashes the process every time.

Valid masks are generated fields written as GeoTIFF whose true lane ends are in the replay CSV
(``waypoints_csv``); see test_daemon_harness.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_daemon_harness import (
    DaemonProcess,
    build_silent_model,
    complete_out,
    field_fixtures,
    finished,
    georef_of,
    huge_png_header,
    make_field,
    no_daemon_outlives_its_test,  # noqa: F401 (autouse fixture)
    no_rows_png,
    png_bytes,
    wait_until,
    write_config,
    write_field_tif,
    write_replay_csv,
    write_world_files,
)

from headland.edge.daemon.loop import TEST_CRASH_ENV
from headland.edge.georef import write_geotiff
from headland.edge.labelled import write_mask_png


@pytest.fixture(scope="session")
def silent_model(tmp_path_factory) -> Path:
    return build_silent_model(tmp_path_factory.getbasetemp() / "daemon-model")


@pytest.fixture(scope="session")
def field_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.getbasetemp() / "daemon-fields"


def _slow_write(path: Path, data: bytes, chunks: int = 4, pause_s: float = 0.15) -> None:
    """One open, several writes with pauses, one close: IN_CLOSE_WRITE only at the end."""
    step = max(1, -(-len(data) // chunks))
    with path.open("wb") as f:
        for i in range(0, len(data), step):
            f.write(data[i : i + step])
            f.flush()
            time.sleep(pause_s)


def _deliver(how: str, data: bytes, name: str, inbox: Path, stage: Path) -> None:
    if how == "slow":
        _slow_write(inbox / name, data)
    elif how == "rename":  # written elsewhere on the same filesystem, renamed in (IN_MOVED_TO only)
        (stage / name).write_bytes(data)
        os.rename(stage / name, inbox / name)
    elif how == "copy":
        (stage / name).write_bytes(data)
        shutil.copy(stage / name, inbox / name)
    elif how == "part":  # the Maildir convention inside the inbox
        (inbox / f"{name}.part").write_bytes(data)
        os.rename(inbox / f"{name}.part", inbox / name)
    elif how == "dot":
        (inbox / f".{name}").write_bytes(data)
        os.rename(inbox / f".{name}", inbox / name)
    else:
        raise ValueError(how)


VALID_NAMES = [
    "block 01.tif", "vigneto ñ 02.tif", "畑 03.tif", "Weinberg Süd 04.tif", "plain05.tif", "Ορυζώνας 06.tif",
    "row  07 .tif", "sad-08.tiff", "field(09).tif", "é10.tif", "lane_11.tif", "Виноградник 12.tif",
]  # fmt: skip
DELIVERIES = ["slow", "rename", "copy", "part", "dot"]


def test_forty_masks_dropped_while_running(tmp_path, silent_model, field_cache):
    good, failing = field_fixtures(field_cache, valid=len(VALID_NAMES) + 3, failing=1)
    root, stage, outside = tmp_path / "data", tmp_path / "stage", tmp_path / "outside"
    stage.mkdir()
    outside.mkdir()
    valid_tif = {name: spec for name, spec in zip(VALID_NAMES, good, strict=False)}
    png_spec, no_georef_spec, cropped_spec = good[len(VALID_NAMES) : len(VALID_NAMES) + 3]
    surveyed = {Path(n).stem: spec for n, spec in valid_tif.items()}
    surveyed |= {
        "georef by world file": png_spec,
        "no georef ä": no_georef_spec,
        "no georef 2": no_georef_spec,
    }
    surveyed |= {"cropped field": cropped_spec, "route crosses rows": failing[0]}
    write_replay_csv(tmp_path / "waypoints.csv", surveyed)
    config = write_config(
        tmp_path / "edge.toml",
        root,
        {"model": silent_model, "waypoints_csv": tmp_path / "waypoints.csv", "settle_s": 0.5},
        limits={"max_file_bytes": 400_000, "max_pixels": 4_000_000},
    )
    daemon = DaemonProcess(config, tmp_path / "daemon.log")
    text = daemon.wait_for("^ready", timeout=90)
    assert re.search(r"model .*silent\.onnx loaded", text.split("ready")[0]), text  # READY after the model
    inbox = root / "inbox"

    # the producer's temporary names: never touched
    (inbox / "upload in progress.tif.part").write_bytes(b"partial")
    (inbox / ".hidden.tif").write_bytes(b"partial")

    expected_bad: dict[str, tuple[str, str]] = {}  # name -> (stage, words in the reason)

    def bad(name: str, data: bytes, stage_name: str, words: str, how: str = "rename") -> None:
        _deliver(how, data, name, inbox, stage)
        expected_bad[name] = (stage_name, words)

    tif_bytes = {}
    for i, (name, spec) in enumerate(valid_tif.items()):
        write_field_tif(outside / name, spec)
        tif_bytes[name] = (outside / name).read_bytes()
        _deliver(DELIVERIES[i % len(DELIVERIES)], tif_bytes[name], name, inbox, stage)
        if i == 3:  # bad ones in between the good ones
            bad("empty 1.tif", b"", "read", "empty file", how="copy")
            bad("leer ä.png", b"", "read", "empty file", how="slow")
            bad("empty.tiff", b"", "read", "empty file")
            some = tif_bytes[VALID_NAMES[0]]
            bad("cut in half.tif", some[: len(some) // 2], "read", "truncated")
            bad("cut header.tif", some[:100], "read", "TIFF")
            bad("no end ñ.png", no_rows_png()[:-12], "read", "truncated PNG")
    bad("hello.tif", b"hello, this is not a mask\n", "read", "not an image", how="slow")
    bad("notes ü.png", json.dumps({"a": 1}).encode(), "read", "not an image")
    bad("noise.tif", bytes(random.Random(1).randrange(256) for _ in range(5000)), "read", "not an image")
    bad("bomb.png", huge_png_header(), "read", "too many pixels: 60000 x 60000")
    bad("bomb 2 ñ.png", huge_png_header(60000, 59999), "read", "too many pixels", how="part")
    bad("white.png", no_rows_png(), "read", "no crop rows")
    ok, jpeg = cv2.imencode(".jpg", np.where(make_field(good[0]).mask, 0, 255).astype(np.uint8))
    assert ok
    bad("drone shot.jpg", jpeg.tobytes()[:-2000], "read", "truncated JPEG", how="slow")
    bad("black 黑.png", png_bytes(np.zeros((150, 150), np.uint8)), "read", "no crop rows")
    blank = tmp_path / "blank.tif"
    write_geotiff(blank, np.zeros((300, 300), bool), georef_of(make_field(good[0])))
    bad("blank field.tif", blank.read_bytes(), "read", "no crop rows", how="copy")
    bad("too big.tif", b"\0" * 500_000, "read", "file too large")
    photo = (np.random.default_rng(3).random((200, 200)) * 255).astype(np.uint8)
    bad("photo.png", png_bytes(photo), "read", "not a two-level mask")
    rgb = tmp_path / "rgb.tif"
    assert cv2.imwrite(str(rgb), np.random.default_rng(4).integers(0, 256, (64, 64, 3), np.uint8))  # colours
    bad("orthophoto rgb.tif", rgb.read_bytes(), "read", "3 bands")

    # symlinks and a folder: refused, moved as they are (never followed)
    os.symlink(outside / VALID_NAMES[0], inbox / "link to a mask.tif")
    os.symlink("/etc/passwd", inbox / "passwd ñ.tif")
    os.symlink(outside / "nothing here.tif", inbox / "dangling.tif")
    (stage / "a folder.tif").mkdir()
    os.rename(stage / "a folder.tif", inbox / "a folder.tif")
    expected_bad |= {
        "link to a mask.tif": ("claim", "symbolic link"),
        "passwd ñ.tif": ("claim", "symbolic link"),
        "dangling.tif": ("claim", "symbolic link"),
        "a folder.tif": ("claim", "not a regular file"),
    }

    # planning failures
    mask_png = outside / "plain mask.png"
    write_mask_png(mask_png, make_field(no_georef_spec).mask)
    bad("no georef ä.png", mask_png.read_bytes(), "plan", "no georeference")
    bad("no georef 2.png", mask_png.read_bytes(), "plan", "no georeference", how="slow")
    unsurveyed = outside / "not surveyed.tif"
    write_field_tif(unsurveyed, good[0])
    bad("not surveyed.tif", unsurveyed.read_bytes(), "plan", "lane(s) found")  # random weights: no lanes
    cropped = tmp_path / "cropped.tif"
    field = make_field(cropped_spec)
    write_geotiff(cropped, field.mask[250:550, 250:550], georef_of(field))
    bad("cropped field.tif", cropped.read_bytes(), "waypoints", "outside the 300 x 300 px mask")
    crossing = outside / "route crosses rows.tif"
    write_field_tif(crossing, failing[0])
    bad("route crosses rows.tif", crossing.read_bytes(), "checks", "route checks failed")

    # a valid PNG whose georeference is a world file + .prj: sidecars first, then the image
    png_field = make_field(png_spec)
    write_mask_png(stage / "georef by world file.png", png_field.mask)
    write_world_files(stage / "georef by world file.png", georef_of(png_field))
    for suffix in (".pgw", ".prj", ".png"):
        os.rename(stage / f"georef by world file{suffix}", inbox / f"georef by world file{suffix}")

    valid = [*valid_tif, "georef by world file.png"]
    inputs = valid + list(expected_bad)
    assert len(inputs) == 40
    wait_until(lambda: finished(root, inputs), 150, lambda: f"40 inputs done or failed:\n{daemon.text()}")
    assert daemon.stop() == 0

    done, failed = root / "done", root / "failed"
    for name in valid:
        assert (done / name).is_file() and not os.path.lexists(failed / name), name
        out = root / "out" / Path(name).stem
        assert complete_out(out), (name, sorted(p.name for p in out.iterdir()) if out.exists() else None)
        report = json.loads((out / "report.json").read_text())
        assert report["passed"] and report["source"]["daemon_input"] == name
        assert report["source"]["waypoints"] == "surveyed"
    for name, data in tif_bytes.items():
        assert (done / name).read_bytes() == data, name  # the slow writes were taken whole
    assert (done / "georef by world file.pgw").is_file() and (done / "georef by world file.prj").is_file()
    for name, (stage_name, words) in expected_bad.items():
        assert os.path.lexists(failed / name) and not os.path.lexists(done / name), name
        error = json.loads((failed / f"{name}.error.json").read_text())
        assert error["file"] == name and error["stage"] == stage_name, (name, error)
        assert words in error["reason"], (name, error["reason"])
    assert os.path.islink(failed / "passwd ñ.tif") and (failed / "a folder.tif").is_dir()
    assert complete_out(root / "out" / "route crosses rows")  # kept for review, never uploaded
    assert sorted(os.listdir(inbox)) == [".hidden.tif", "upload in progress.tif.part"]
    assert os.listdir(root / "work") == [".attempts.json"]
    assert json.loads((root / "work" / ".attempts.json").read_text()) == {}
    assert os.listdir(root / "out" / ".staging") == []
    status = json.loads((root / "status.json").read_text())
    assert status["state"] == "stopped"
    assert status["counts"]["done"] == len(valid) and status["counts"]["failed"] == len(expected_bad)
    log = daemon.text()
    assert len(re.findall(r"^done ", log, re.M)) == len(valid)
    assert len(re.findall(r"^<3>failed ", log, re.M)) == len(expected_bad)


def _names_in(log: str, event: str) -> list[str]:
    return [json.loads(m) for m in re.findall(rf'^{event} ("(?:[^"\\]|\\.)*")', log, re.M)]


def test_kill_9_at_random_points_loses_nothing_and_repeats_nothing(tmp_path, field_cache):
    good, _ = field_fixtures(field_cache, valid=6)
    root, stage = tmp_path / "data", tmp_path / "stage"
    stage.mkdir()
    names = [f"crash field {i} ü.tif" for i in range(len(good))]
    for name, spec in zip(names, good, strict=True):
        write_field_tif(stage / name, spec)
    write_replay_csv(tmp_path / "waypoints.csv", {Path(n).stem: s for n, s in zip(names, good, strict=True)})
    config = write_config(
        tmp_path / "edge.toml", root, {"waypoints_csv": tmp_path / "waypoints.csv", "max_attempts": 10}
    )
    log = tmp_path / "daemon.log"
    rng = random.Random(2026)
    kills = 0
    for run in range(3):
        daemon = DaemonProcess(config, log)
        daemon.wait_for("^ready")
        if run in (0, 1):  # half the files before the first kill, half after it
            for name in names[:3] if run == 0 else names[3:]:
                os.rename(stage / name, root / "inbox" / name)
        claims = len(re.findall("^claimed ", daemon.text(), re.M))
        daemon.wait_for("^claimed ", count=claims + 1, timeout=120)
        time.sleep(rng.uniform(0.0, 0.6))  # somewhere in planning, publishing, moving, or the next claim
        daemon.kill9()
        kills += 1
    final = DaemonProcess(config, log)
    wait_until(lambda: finished(root, names), timeout=300, what=lambda: f"all files done:\n{log.read_text()}")
    assert final.stop() == 0

    text = log.read_text()
    assert "<3>" not in text, text
    assert len(re.findall("returned [1-9]\\d* file\\(s\\) left in work/", text)) >= 1  # a kill hit a file
    assert sorted(os.listdir(root / "done")) == sorted(names)
    assert os.listdir(root / "failed") == [] and os.listdir(root / "inbox") == []
    assert os.listdir(root / "work") == [".attempts.json"]
    assert sorted(os.listdir(root / "out")) == sorted([".staging", *(Path(n).stem for n in names)])
    assert os.listdir(root / "out" / ".staging") == []
    for name in names:
        assert complete_out(root / "out" / Path(name).stem), name
    done_lines = _names_in(text, "done")
    assert all(done_lines.count(n) <= 1 for n in names), done_lines  # never finished twice
    assert len(done_lines) >= len(names) - kills  # a kill between the move and its log line hides one
    lines = text.splitlines()
    for name in names:  # once in done/, a file is never claimed again
        quoted = json.dumps(name, ensure_ascii=False)
        done_at = [i for i, line in enumerate(lines) if line == f"done {quoted}"]
        claimed_at = [i for i, line in enumerate(lines) if line.startswith(f"claimed {quoted} ")]
        if done_at:
            assert max(claimed_at) < done_at[0], name


def test_a_file_that_crashes_the_process_is_quarantined_while_others_flow(tmp_path, field_cache):
    good, _ = field_fixtures(field_cache, valid=5)
    root, stage = tmp_path / "data", tmp_path / "stage"
    stage.mkdir()
    names = [f"ok {i}.tif" for i in range(len(good))]
    for name, spec in zip(names, good, strict=True):
        write_field_tif(stage / name, spec)
    write_field_tif(stage / "poison ☠.tif", good[0])
    surveyed = {Path(n).stem: s for n, s in zip(names, good, strict=True)} | {"poison ☠": good[0]}
    write_replay_csv(tmp_path / "waypoints.csv", surveyed)
    config = write_config(
        tmp_path / "edge.toml", root, {"waypoints_csv": tmp_path / "waypoints.csv", "max_attempts": 2}
    )
    log = tmp_path / "daemon.log"
    env = {TEST_CRASH_ENV: "poison"}  # the test hook: simulates a native crash on this file

    def drop(name: str) -> None:
        os.rename(stage / name, root / "inbox" / name)

    first = DaemonProcess(config, log, env)
    first.wait_for("^ready")
    for name in (names[0], names[1], "poison ☠.tif", names[2]):
        drop(name)
    assert first.wait_exit(timeout=90) == 70
    assert (root / "done" / names[0]).exists() and (root / "done" / names[1]).exists()
    crashes = 1
    while True:  # what Restart=on-failure does
        daemon = DaemonProcess(config, log, env)
        try:
            daemon.wait_for("^ready")
            daemon.wait_for("quarantine", timeout=30)
            break
        except AssertionError:
            assert daemon.wait_exit() == 70
            crashes += 1
            assert crashes <= 2, log.read_text()
    drop(names[3])
    drop(names[4])
    wait_until(lambda: finished(root, names), timeout=60, what=lambda: f"the other files:\n{log.read_text()}")
    assert daemon.stop() == 0
    assert crashes == 2  # max_attempts: died twice on it, then quarantined without a third try
    error = json.loads((root / "failed" / "poison ☠.tif.error.json").read_text())
    assert error["stage"] == "quarantine" and error["attempts"] == 2
    assert "died 2 time(s)" in error["reason"]
    assert (root / "failed" / "poison ☠.tif").read_bytes() == (root / "done" / names[0]).read_bytes()
    assert sorted(os.listdir(root / "done")) == sorted(names)
    assert not (root / "out" / "poison ☠").exists()
    assert (
        json.loads((root / "work" / ".attempts.json").read_text()) == {}
    )  # a new file of that name starts at 0
    text = log.read_text()
    assert len(re.findall(r'^claimed "poison ☠\.tif"', text, re.M)) == 2
    assert re.search(r'^<3>failed "poison ☠\.tif" at quarantine', text, re.M)
