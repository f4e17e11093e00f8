"""Write a folder of synthetic fields in the ``shared/data`` format, in parallel over the cores."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from headland.edge.labelled import CSV_NAME, write_mask_png, write_waypoints
from headland.models.fields import FieldConfig, generate_field


def _write_one(
    index: int, seed: int, kind: str, out: Path, cfg: FieldConfig
) -> tuple[str, np.ndarray, np.ndarray]:
    field = generate_field(seed, index, kind, cfg)
    name = f"img{index}"
    write_mask_png(out / f"{name}.png", field.mask)
    return name, field.waypoints, field.labels


def generate_folder(
    out: Path, kind: str, count: int, seed: int, cfg: FieldConfig = FieldConfig(), workers: int | None = None
) -> Path:
    """Fields ``img0 .. img{count-1}`` of series ``seed`` as PNGs plus ``waypoints.csv`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or os.cpu_count() or 1
    job = partial(_write_one, seed=seed, kind=kind, out=out, cfg=cfg)
    with ProcessPoolExecutor(workers) as pool:
        entries = list(
            tqdm(
                pool.map(job, range(count), chunksize=16),
                total=count,
                desc=f"generating {kind} fields",
                unit="field",
            )
        )
    # The CSV goes last, under a temporary name: a folder with waypoints.csv is a complete one.
    tmp = out / f".{CSV_NAME}.part"
    write_waypoints(tmp, entries)
    tmp.replace(out / CSV_NAME)
    return out
