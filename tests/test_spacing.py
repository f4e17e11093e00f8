"""Row spacing from the spectrum, and its one-entry memo (a plan measures the same rows twice)."""

import numpy as np

from headland.edge import spacing
from headland.edge.spacing import row_spacing_px


def stripes(period: int, size: int = 200) -> np.ndarray:
    mask = np.zeros((size, size), bool)
    for offset in range(2):
        mask[:, offset::period] = True
    return mask


def test_spacing_of_straight_rows():
    assert abs(row_spacing_px(stripes(20)) - 20) < 0.5
    assert np.isnan(row_spacing_px(np.zeros((50, 50), bool)))


def test_the_memo_gives_the_same_answer_and_sees_a_changed_pixel():
    mask = stripes(20)
    spacing._LAST.clear()
    first = row_spacing_px(mask)
    assert row_spacing_px(mask.copy()) == first  # same pixels, another array
    assert row_spacing_px(mask.astype(np.float32)) == first  # measured again, same value
    other = stripes(12)
    assert abs(row_spacing_px(other) - 12) < 0.5
    assert row_spacing_px(mask) == first
    changed = mask.copy()
    changed[:, ::20] = False  # thinner rows: a new measurement, not the memo
    spacing._LAST.clear()
    fresh = row_spacing_px(changed)
    row_spacing_px(mask)
    assert row_spacing_px(changed) == fresh
