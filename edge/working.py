"""The working resolution: the pixel size a field is planned at, set by the field, not by the file.

The planner's lengths are in mask pixels, tuned on masks whose rows lie 15-40 px apart with the
rover's half width a few pixels (0.09-0.15 m/px for rows 2-4 m apart). A drone mask has pixels of
1-3 cm: rows 100-300 px apart, the same field another field to the planner, and its time and
memory grow with the square of the resolution. So:

1. The mask is read once decimated to at most :data:`PROBE_PIXELS` (averaged by GDAL, block by
   block), and its row spacing measured there (on the share of each pixel that is row, so thin rows
   don't vanish).
2. A mask whose rows lie at most :data:`MAX_AS_IS_SPACING_PX` apart, and that fits the limit, is
   planned at its own pixels (the range the planner and the network run at unchanged; nothing is
   lost to resampling). Any other is read decimated so that its rows lie
   :data:`TARGET_SPACING_PX` apart, and the rover's half width spans at least
   :data:`MIN_HALF_WIDTH_PX`: never finer than the file.
3. The decimated grid covers the file's extent exactly, so its Georef is the file's with larger
   steps: every position the planner finds converts to map and GNSS coordinates as exactly as at the
   file's pixels. Points in the file's pixels (surveyed waypoints) map onto the working grid through
   the two Georefs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headland.edge.georef import Georef, map_to_pixel, pixel_to_map, resampled
from headland.edge.ground import GroundMask, ground_pixel_m, on_the_ground
from headland.edge.mask_io import Mask, MaskHeader, MaskLimits, Polarity, read_mask
from headland.edge.spacing import row_spacing_px
from headland.mission.rover import RoverConfig

TARGET_SPACING_PX = 20.0  # rows this far apart on the working grid (the planner's 15-25 px)
MIN_HALF_WIDTH_PX = 3.0  # the rover's half width spans at least this many working pixels
MAX_AS_IS_SPACING_PX = 40.0  # up to here a mask is planned at its own pixels (the example: 32 px)
PROBE_PIXELS = 4_000_000  # the row spacing is measured on a read of at most this many pixels


class WorkingResolutionError(ValueError):
    """The field does not fit the pixel limit even at its working resolution."""


@dataclass(frozen=True)
class Working:
    """A mask on its working grid, ready to plan, and how it was obtained from the file."""

    ground: GroundMask  # rows, georef (working grid -> the file's CRS), m_per_px of the working grid
    file_georef: Georef  # the file's own pixels -> its CRS
    file_shape: tuple[int, int]  # (height, width)
    file_m_per_px: float  # ground metres per file pixel
    probe_shape: tuple[int, int]  # the read the row spacing was measured on
    probe_spacing_m: float  # NaN: no periodic rows found
    decimated: bool  # read decimated (GDAL averages) rather than at the file's pixels
    reason: str  # why this resolution, in words

    def to_working(self, xy_file_px: np.ndarray) -> np.ndarray:
        """(N, 2) points in the file's pixels -> the working grid's (integers = pixel centres)."""
        xy = np.asarray(xy_file_px, float).reshape(-1, 2)
        return map_to_pixel(self.ground.georef, pixel_to_map(self.file_georef, xy))

    def report(self) -> dict:
        h, w = self.ground.rows.shape
        spacing_m = None if math.isnan(self.probe_spacing_m) else round(self.probe_spacing_m, 3)
        return {
            "pixel_size_m": round(self.ground.m_per_px, 5),  # of the grid every "px" of the plan is in
            "shape_px": [w, h],
            "file_shape_px": [self.file_shape[1], self.file_shape[0]],
            "file_pixel_size_m": round(self.file_m_per_px, 5),
            "coarser_than_file": round(self.ground.m_per_px / self.file_m_per_px, 3),
            "decimated_read": self.decimated,
            "measured_row_spacing_m": spacing_m,
            "measured_on_px": [self.probe_shape[1], self.probe_shape[0]],
            "reason": self.reason,
        }


def working_shape(
    file_shape: tuple[int, int],
    file_m_per_px: float,
    spacing_m: float,
    rover: RoverConfig,
    max_pixels: int,
) -> tuple[tuple[int, int], str]:
    """The (height, width) to plan a mask of ``file_shape`` at, and why (see the module's text)."""
    height, width = file_shape
    spacing_file_px = spacing_m / file_m_per_px
    fits = height * width <= max_pixels
    if fits and not spacing_file_px > MAX_AS_IS_SPACING_PX:  # NaN: no rows to go by, left alone
        found = "no periodic rows found" if math.isnan(spacing_m) else f"rows {spacing_file_px:.1f} px apart"
        return file_shape, f"the file's pixels: {found}"
    half_width_m = rover.width_m / 2 / MIN_HALF_WIDTH_PX
    by_spacing_m = spacing_m / TARGET_SPACING_PX if math.isfinite(spacing_m) else math.inf
    target_m = min(by_spacing_m, half_width_m)
    working_m = max(target_m, file_m_per_px)
    factor = working_m / file_m_per_px
    shape = (max(1, round(height / factor)), max(1, round(width / factor)))
    if shape == file_shape and not fits:
        raise WorkingResolutionError(f"{width} x {height} px, the limit is {max_pixels:,}")
    if shape[0] * shape[1] > max_pixels:
        raise WorkingResolutionError(
            f"at its working resolution ({working_m * 100:.1f} cm/px) the field is {shape[1]} x {shape[0]} "
            f"= {shape[0] * shape[1]:,} px, the limit is {max_pixels:,} (cut it into fields, or raise "
            "max_plan_pixels if this machine has the memory)"
        )
    if target_m == by_spacing_m:
        why = f"rows {spacing_file_px:.0f} px apart in the file, {TARGET_SPACING_PX:.0f} px here"
    else:
        why = f"the rover's half width {MIN_HALF_WIDTH_PX:.0f} px" + (
            f" (rows {spacing_m / working_m:.0f} px apart)" if math.isfinite(spacing_m) else ""
        )
    if working_m == file_m_per_px:
        why = f"the file's pixels, not finer: {why}"
    return shape, why


def read_probe(path: Path, header: MaskHeader, limits: MaskLimits, polarity: Polarity = "auto") -> Mask:
    """The mask read at most :data:`PROBE_PIXELS` large (decimated when the file is larger): what the
    row spacing is measured on, and what tells a file that is no mask (MaskError)."""
    probe_shape = (header.height, header.width)
    pixels = header.height * header.width
    if pixels > PROBE_PIXELS:
        f = math.sqrt(pixels / PROBE_PIXELS)
        probe_shape = (max(1, math.floor(header.height / f)), max(1, math.floor(header.width / f)))
    return read_mask(path, limits, polarity, shape=probe_shape)


def read_working(
    path: Path,
    header: MaskHeader,
    file_georef: Georef,
    rover: RoverConfig,
    limits: MaskLimits,
    polarity: Polarity = "auto",
) -> Working:
    """Read ``path`` at its working resolution; ``file_georef`` is the file's (or the --gsd frame).

    Raises MaskError (the file), GeorefError (its CRS) or WorkingResolutionError (its size).
    """
    file_shape = (header.height, header.width)
    probe = read_probe(path, header, limits, polarity)
    probe_shape = probe.rows.shape
    probe_georef = resampled(file_georef, file_shape, probe_shape) if probe.decimated else file_georef
    probe_ground = on_the_ground(
        probe.row_share if probe.decimated else probe.rows, probe_georef, limits.max_plan_pixels
    )
    spacing_m = row_spacing_px(probe_ground.rows) * probe_ground.m_per_px
    file_m = ground_pixel_m(file_georef, file_shape)
    shape, reason = working_shape(file_shape, file_m, spacing_m, rover, limits.max_plan_pixels)
    if shape == probe_shape and not probe.decimated:
        mask = probe  # the probe was the whole file
    else:
        mask = read_mask(path, limits, probe.polarity, shape=shape)
    georef = resampled(file_georef, file_shape, shape) if mask.decimated else file_georef
    ground = on_the_ground(mask.rows, georef, limits.max_plan_pixels)
    return Working(ground, file_georef, file_shape, file_m, probe_shape, spacing_m, mask.decimated, reason)
