"""Row spacing and row width of a mask, measured from the pixels alone (no labels)."""

from __future__ import annotations

import hashlib
from functools import lru_cache

import cv2
import numpy as np

MIN_PERIOD_PX = 5.0  # below this the "rows" are pixel noise
MAX_PERIOD_PX = 100.0  # above this it is the field's outline, not its rows


def row_spacing_px(mask: np.ndarray) -> float:
    """Distance between neighbouring row centrelines, px, from the strongest peak of the spectrum.

    Parallel rows are a periodic pattern: the 2-D Fourier transform of the mask peaks at the
    frequency whose period is the row spacing, whatever the rows' heading. Curved rows spread the
    peak but keep it at the local spacing. NaN when the mask shows no periodic pattern.

    A plan measures the same rows twice (the working resolution, then the network's scale): the
    last answer is kept, keyed by the pixels' digest, and given again for the same pixels.
    """
    pixels = np.ascontiguousarray(mask)
    digest = hashlib.blake2b(pixels.view(np.uint8), digest_size=16).digest()
    key = (pixels.dtype.str, pixels.shape, digest)
    if key not in _LAST:
        _LAST.clear()
        _LAST[key] = _row_spacing_px(np.asarray(pixels, np.float32))
    return _LAST[key]


_LAST: dict = {}


@lru_cache(maxsize=4)
def _window_and_band(h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The spectrum's window, frequency grid and the band of row periods, for an h x w mask."""
    window = np.outer(np.hanning(h), np.hanning(w), out=np.empty((h, w), np.float32))  # no float64 copy
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    freq = np.hypot(fy, fx)
    band = (freq > 1 / MAX_PERIOD_PX) & (freq < 1 / MIN_PERIOD_PX)
    for array in (window, freq, band):
        array.flags.writeable = False
    return window, freq, band


def _magnitude_spectrum(image: np.ndarray) -> np.ndarray:
    """|rfft2(image)|, (h, w // 2 + 1), float32, by OpenCV's DFT: 2.6 ms for 800 x 800 against 6.9 ms
    for numpy's. The row spacing moved by at most 2e-7 of itself on the example and every dev mask."""
    full = cv2.dft(np.ascontiguousarray(image, np.float32), flags=cv2.DFT_COMPLEX_OUTPUT)
    half = full[:, : image.shape[1] // 2 + 1]
    return cv2.magnitude(np.ascontiguousarray(half[..., 0]), np.ascontiguousarray(half[..., 1]))


def _row_spacing_px(rows: np.ndarray) -> float:
    if rows.sum() == 0:
        return float("nan")
    h, w = rows.shape
    # A window keeps the field's outline from ringing over the whole spectrum.
    window, freq, band = _window_and_band(h, w)
    spectrum = _magnitude_spectrum((rows - rows.mean()) * window)
    if not band.any():
        return float("nan")
    spectrum = np.where(band, spectrum, 0)
    peak = np.unravel_index(np.argmax(spectrum), spectrum.shape)
    # Power-weighted mean frequency over the peak's 3x3 neighbourhood: sub-bin resolution.
    i0, j0 = peak
    ii = np.arange(i0 - 1, i0 + 2) % h
    jj = np.clip(np.arange(j0 - 1, j0 + 2), 0, spectrum.shape[1] - 1)
    power = spectrum[np.ix_(ii, jj)] ** 2
    f = np.sum(power * freq[np.ix_(ii, jj)]) / np.sum(power)
    return float(1 / f)


def row_width_px(mask: np.ndarray) -> float:
    """Mean width of the rows, px: row area over half the outline length (long thin shapes)."""
    rows = np.asarray(mask, np.uint8)
    contours, _ = cv2.findContours(rows, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    outline = sum(cv2.arcLength(c, True) for c in contours)
    return float(2 * rows.sum() / outline) if outline else float("nan")
