"""`headland plan` from the command line: the bundled example end to end, and bad input refused."""

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from headland.models.fields import generate_field

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "vineyard.tif"


def _plan(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "headland.edge.cli", "plan", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_the_bundled_example_plans_end_to_end_with_the_shipped_model(tmp_path):
    run = _plan(EXAMPLE, "--out", tmp_path / "vineyard")
    out = tmp_path / "vineyard"
    for name in ("vineyard.plan", "vineyard.waypoints", "vineyard.geojson", "preview.png", "report.json"):
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    failed = {name: c["detail"] for name, c in report["checks"].items() if not c["passed"]}
    assert run.returncode == 0 and report["passed"], failed
    assert report["counts"]["lanes"] == 17  # 18 rows (examples/make_field.py)


def _png_bomb(path: Path, width: int, height: int) -> None:
    """A well-formed PNG that declares width x height pixels: IHDR, one tiny IDAT, IEND."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + chunk(b"IEND", b"")
    )


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    good = np.where(generate_field(1, 0, "straight").mask, 0, 255).astype(np.uint8)
    ok, png = cv2.imencode(".png", good)
    cases = {}
    (tmp_path / "notes.png").write_text("this is not a picture of a vineyard\n")
    cases["not an image"] = (tmp_path / "notes.png", "")
    (tmp_path / "half.png").write_bytes(png.tobytes()[: len(png) // 2])
    cases["truncated"] = (tmp_path / "half.png", "")
    (tmp_path / "empty.png").write_bytes(b"")
    cases["empty"] = (tmp_path / "empty.png", "empty")
    _png_bomb(tmp_path / "bomb.png", 60000, 60000)
    cases["decompression bomb"] = (tmp_path / "bomb.png", "pixels")
    cv2.imwrite(str(tmp_path / "bare.png"), np.full((800, 800), 255, np.uint8))
    cases["no rows"] = (tmp_path / "bare.png", "row")
    one = np.full((800, 800), 255, np.uint8)
    one[400:403, 100:700] = 0
    cv2.imwrite(str(tmp_path / "one-row.png"), one)
    cases["one row"] = (tmp_path / "one-row.png", "lane")
    rasterio = pytest.importorskip("rasterio")
    with rasterio.open(
        tmp_path / "no-crs.tif",
        "w",
        driver="GTiff",
        width=800,
        height=800,
        count=1,
        dtype="uint8",
        transform=rasterio.transform.from_origin(423_000.0, 4_941_500.0, 0.05, 0.05),
    ) as dst:
        dst.write(good, 1)
    cases["geotransform without a CRS"] = (tmp_path / "no-crs.tif", "names no crs")
    return cases


def test_bad_masks_end_in_one_line_naming_the_file_and_exit_2(tmp_path):
    for case, (path, word) in _bad_inputs(tmp_path).items():
        run = _plan(path, "--out", tmp_path / "out", "--gsd", "0.1")
        assert run.returncode == 2, (case, run.stderr)
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1, (case, run.stderr)
        assert str(path) in lines[0] and "Traceback" not in run.stderr, case
        assert word in lines[0].lower(), (case, lines[0])
        assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir()), case
