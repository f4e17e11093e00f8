"""Bring a mask to the scale the network was trained at, and map its answers back.

The network saw synthetic fields whose rows lie 12-60 px apart (median about 18 px). A mask at
another ground resolution is resampled so that its measured row spacing falls at
``TARGET_SPACING_PX``; a larger field then becomes a larger canvas (the network is fully
convolutional), never a squashed one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from headland.edge.spacing import row_spacing_px

TRAINED_SPACING_PX = (13.0, 40.0)  # left alone inside this range
TARGET_SPACING_PX = 18.0


@dataclass(frozen=True)
class ModelInput:
    """The mask as the network sees it, and the way back to the original pixels."""

    rows: np.ndarray  # bool (h, w), resampled
    scale: float  # model px per original px
    spacing_px: float  # measured row spacing in the original mask

    def to_original(self, xy_model: np.ndarray) -> np.ndarray:
        """Model-input px -> original px (integer coordinates are pixel centres in both)."""
        return (np.asarray(xy_model, float) + 0.5) / self.scale - 0.5


def prepare(rows: np.ndarray) -> ModelInput:
    """Resample ``rows`` (bool, True = crop row) when its row spacing is outside the trained range."""
    spacing = row_spacing_px(rows)
    if not math.isfinite(spacing) or TRAINED_SPACING_PX[0] <= spacing <= TRAINED_SPACING_PX[1]:
        return ModelInput(np.asarray(rows, bool), 1.0, spacing)
    scale = TARGET_SPACING_PX / spacing
    h, w = rows.shape
    size = (max(int(round(w * scale)), 1), max(int(round(h * scale)), 1))
    if scale < 1:
        # Area averaging then a low threshold keeps thin rows from vanishing when shrunk.
        shrunk = cv2.resize(rows.astype(np.float32), size, interpolation=cv2.INTER_AREA)
        resampled = shrunk > 0.3
    else:
        resampled = cv2.resize(rows.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    return ModelInput(resampled, size[0] / w, spacing)
