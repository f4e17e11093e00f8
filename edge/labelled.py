"""Folders of labelled masks, the format of ``shared/data``: PNGs plus one ``waypoints.csv``.

A mask PNG stores crop rows as 0 and free ground as 255. ``waypoints.csv`` has the columns
``N_img,x_wp,y_wp,class``: image name (file stem), column, row (px) and cluster 0 / 1.
Generated fields are written in the same format, so every tool reads both.
"""

from __future__ import annotations

import csv
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

CSV_NAME = "waypoints.csv"
CSV_HEADER = ("N_img", "x_wp", "y_wp", "class")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass
class LabelledMask:
    name: str
    mask: np.ndarray  # bool (H, W), True = crop row
    waypoints: np.ndarray  # (N, 2) float x, y px
    labels: np.ndarray  # (N,) int 0 / 1


def read_waypoints(folder: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Waypoints and labels of every image named in ``folder/waypoints.csv``."""
    path = Path(folder) / CSV_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no waypoints.csv in this labelled folder")
    rows: dict[str, list[tuple[float, float, int]]] = {}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = set(CSV_HEADER) - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path}: missing column(s) {', '.join(sorted(missing))}")
        for line, row in enumerate(reader, start=2):
            try:
                point = (float(row["x_wp"]), float(row["y_wp"]), int(row["class"]))
            except (TypeError, ValueError) as err:
                raise ValueError(f"{path}:{line}: not a waypoint ({err})") from None
            rows.setdefault(row["N_img"], []).append(point)
    return {
        name: (np.array([p[:2] for p in pts], float), np.array([p[2] for p in pts], np.int64))
        for name, pts in rows.items()
    }


def read_mask_png(path: Path) -> np.ndarray:
    """A labelled mask PNG as a bool array, True = crop row (stored as 0)."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return image < 128


def iter_folder(folder: Path, names: list[str] | None = None) -> Iterator[LabelledMask]:
    """Every labelled mask of ``folder`` in name order (or the given ``names``)."""
    folder = Path(folder)
    labels = read_waypoints(folder)
    stems = sorted(p.stem for p in folder.glob("*.png")) if names is None else names
    for stem in stems:
        xy, cls = labels.get(stem, (np.zeros((0, 2)), np.zeros(0, np.int64)))
        yield LabelledMask(stem, read_mask_png(folder / f"{stem}.png"), xy, cls)


def write_mask_png(path: Path, mask: np.ndarray) -> None:
    """A 1-bit greyscale PNG, rows black: every reader opens it as 0 / 255, at a sixth of the size.

    Written chunk by chunk here because packing the bits ourselves and deflating at level 1 takes
    a quarter of OpenCV's time for the same file, which counts when generating thousands of masks.
    """
    height, width = mask.shape
    scanlines = np.zeros((height, 1 + (width + 7) // 8), np.uint8)  # leading 0: filter type "none"
    scanlines[:, 1:] = np.packbits(np.logical_not(mask), axis=1)  # free ground = 1 = white
    header = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)  # 1 bit, greyscale, no interlace
    Path(path).write_bytes(
        PNG_SIGNATURE
        + _png_chunk(b"IHDR", header)
        + _png_chunk(b"IDAT", zlib.compress(scanlines.tobytes(), 1))
        + _png_chunk(b"IEND", b"")
    )


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def write_waypoints(path: Path, entries: list[tuple[str, np.ndarray, np.ndarray]]) -> None:
    """Write (name, waypoints, labels) entries, positions to 0.01 px (shared/data rounds to whole px)."""
    with Path(path).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_HEADER)
        for name, xy, cls in entries:
            for (x, y), c in zip(xy, cls, strict=True):
                writer.writerow((name, f"{x:.2f}", f"{y:.2f}", int(c)))
