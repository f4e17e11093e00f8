"""Where the daemon gets a field's waypoints: surveyed lane ends replayed from a CSV, or the network.

A farm that has surveyed the lane ends of a block (RTK walk, or labelled masks) keeps them in a
``waypoints.csv`` in the shared/data format (``N_img,x_wp,y_wp,class``: mask file stem, column, row
px, headland 0 / 1). A mask whose stem is in that file is planned from those waypoints instead of
running the network; any other mask goes through the model, when one is configured. The CSV's
pixels are the mask file's, whatever grid the field is planned on. The CSV is read
again whenever it changes, so a newly surveyed field can be added while the daemon runs.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from headland.edge.daemon.config import replay_folder
from headland.edge.inference import WaypointModel
from headland.edge.labelled import CSV_NAME, read_waypoints
from headland.edge.plan import Detector, model_detector


class WaypointsUnavailable(ValueError):
    """No source of waypoints for a mask: not surveyed and no model, or the CSV cannot be read."""


class WaypointSource:
    """The model (loaded once, when configured) and the replay CSV (when configured)."""

    def __init__(self, model: Path | None, threads: int, waypoints_csv: Path | None) -> None:
        self.model = WaypointModel(model, threads=threads) if model is not None else None
        self.csv = replay_folder(waypoints_csv) / CSV_NAME if waypoints_csv is not None else None
        self._csv_stamp: tuple[int, int] | None = None
        self._surveyed: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        if self.csv is not None:
            self._refresh()

    @property
    def provenance(self) -> dict:
        """What report.json records about where waypoints could come from."""
        found = {"replay_csv": str(self.csv) if self.csv else None}
        if self.model is not None:
            found |= {"model": str(self.model.path), "model_sha256": self.model.info.checkpoint_sha256}
        return found

    def describe(self) -> str:
        parts = []
        if self.model is not None:
            parts.append(f"model {self.model.path} loaded (version {self.model.info.model_version})")
        if self.csv is not None:
            parts.append(f"surveyed waypoints of {len(self._surveyed)} field(s) from {self.csv}")
        return "waypoints: " + (", ".join(parts) if parts else "none")

    def detector(self, stem: str) -> tuple[Detector, str]:
        """The detector for the mask of file stem ``stem``, and "surveyed", "model" or "none".

        With no source the detector raises when called: after the mask was read, so that a file that
        is no mask at all is reported as such.
        """
        if self.csv is not None:
            self._refresh()
            if stem in self._surveyed:
                return _replay(stem, *self._surveyed[stem]), "surveyed"
        if self.model is not None:
            return model_detector(self.model), "model"
        reason = f"no surveyed waypoints for {stem!r} in {self.csv}, and no model configured"
        return _unavailable(reason), "none"

    def _refresh(self) -> None:
        try:
            st = os.stat(self.csv)
            stamp = (st.st_mtime_ns, st.st_size)
            if stamp != self._csv_stamp:
                self._surveyed = read_waypoints(self.csv.parent)
                self._csv_stamp = stamp
        except (OSError, ValueError) as err:
            raise WaypointsUnavailable(f"surveyed waypoints unreadable: {err}") from None


def _unavailable(reason: str) -> Detector:
    def detect(_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise WaypointsUnavailable(reason)

    return detect


def _replay(stem: str, xy: np.ndarray, labels: np.ndarray) -> Detector:
    """Surveyed waypoints are in the mask file's pixels: the planner maps them onto the grid it plans
    on (a drone mask is planned decimated, a mask in degrees made square)."""

    def detect(rows: np.ndarray, file_shape: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        h, w = rows.shape if file_shape is None else file_shape
        outside = (xy[:, 0] < 0) | (xy[:, 0] > w - 1) | (xy[:, 1] < 0) | (xy[:, 1] > h - 1)
        if outside.any():
            raise WaypointsUnavailable(
                f"{int(outside.sum())} surveyed waypoint(s) of {stem!r} lie outside the {w} x {h} px mask "
                "(a CSV entry for another mask of the same name?)"
            )
        return xy.copy(), labels.copy()

    detect.in_file_pixels = True  # see headland.edge.plan.Detector
    return detect
