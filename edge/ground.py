"""Ground metres for planning: a mask in any CRS -> pixels square on the ground, of a known size.

The planner works in pixels and one length per pixel (``m_per_px``): its pixels must be square on
the ground and their size in ground metres. A map CRS's units are not that in general: a Web Mercator
(EPSG:3857) metre is 1/cos(latitude) ground metres (1.4 at 45 degrees), and a geographic CRS's
pixels are degrees, narrower east-west than north-south by cos(latitude).

The metric frame is the field's UTM zone (WGS 84): conformal, and within 0.1 % of ground metres
inside its zone. The map pixel -> UTM is fitted by one affine over the whole field (least squares on
a grid of points that pyproj converts exactly); over a field of a few hundred metres it is exact to
millimetres (800 m in EPSG:3857 or 4326 at 45 degrees: 2.6 cm at worst). Its linear part is the
ground length of a step along a pixel row and a pixel column, and the angle between them:

* square (within :data:`MAX_ANISOTROPY`): the pixels are planned as they are, not resampled;
* not square (a geographic CRS; pixels longer one way): the mask is resampled, nearest neighbour,
  to square pixels as fine as its finest step (no row gets thinner), the grid turned as little as
  the file's allows.

Only lengths come from the fit. GNSS coordinates are still converted exactly from the mask's own
CRS (pixel -> file CRS -> WGS84): the resampling is an affine on the pixels, folded into the Georef.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pyproj import CRS, Transformer
from pyproj.exceptions import ProjError
from scipy import ndimage

from headland.edge.georef import WGS84, Georef, GeorefError, pixel_to_map

# Pixel steps whose ground lengths differ by less than this are square: planning with their mean
# length errs by half of it at most (0.5 %). Web Mercator's metres differ by up to 0.67 % north-south
# from east-west (spherical formulas on the ellipsoid's latitudes; 0.34 % at 45 degrees): its
# pixels are planned as they are.
MAX_ANISOTROPY = 0.01
# One affine describes the field's ground metres while its worst misfit stays under this share of the
# field's diagonal (0.1 %: one metre over a kilometre); beyond, the CRS bends too much across it.
MAX_FIT_RESIDUAL_SHARE = 0.001
_FIT_GRID = 9  # points a side of the grid the affine is fitted on


@dataclass(frozen=True, eq=False)
class GroundMask:
    """A mask ready to plan: pixels square on the ground, their size, and how they were obtained."""

    rows: np.ndarray  # bool (H, W), True = crop row (or a float share); resampled when not square
    georef: Georef  # these pixels -> the file's own CRS: GNSS output converts from here, exactly
    m_per_px: float  # ground metres per pixel step, along rows and columns alike
    planned_in: str  # the metric frame: "EPSG:32632" (the field's UTM zone), or the --gsd local frame
    fit_residual_m: float  # the worst misfit of the one affine pixel -> planned_in
    resampled_from: tuple[int, int] | None  # the file's (width, height) when resampled, else None


def utm_zone(lon: float, lat: float) -> CRS:
    """The WGS 84 UTM zone of a point: EPSG:326zz north of the equator, EPSG:327zz south."""
    zone = int(math.floor((lon + 180.0) / 6.0)) % 60 + 1
    return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


def on_the_ground(rows: np.ndarray, georef: Georef, max_pixels: int) -> GroundMask:
    """``rows`` with ``georef`` in any CRS, as square ground pixels; GeorefError when it can't be.

    ``max_pixels`` bounds the resampled mask, as it bounds the file.
    """
    shape = rows.shape
    if georef.crs is None:  # a local frame in metres already (Georef.from_gsd)
        linear, residual, planned_in = _linear(georef), 0.0, "local metres (--gsd, no CRS)"
    else:
        linear, residual, planned_in = _fit_to_utm(georef, shape)
    steps = np.linalg.svd(linear, compute_uv=False)  # the longest and the shortest ground step
    if steps[0] / steps[1] - 1 <= MAX_ANISOTROPY:
        m_per_px = float(np.linalg.norm(linear, axis=0).mean())  # mean of the row and column steps
        return GroundMask(rows, georef, m_per_px, planned_in, residual, None)
    square_rows, square_georef = _square_pixels(rows, georef, linear, max_pixels)
    return GroundMask(square_rows, square_georef, float(steps[1]), planned_in, residual, (shape[1], shape[0]))


def ground_pixel_m(georef: Georef, shape: tuple[int, int]) -> float:
    """The ground metres per pixel that :func:`on_the_ground` plans a mask of ``shape`` (height,
    width) with ``georef`` at: the mean step when its pixels are square, else the finest step."""
    linear = _linear(georef) if georef.crs is None else _fit_to_utm(georef, shape)[0]
    steps = np.linalg.svd(linear, compute_uv=False)
    if steps[0] / steps[1] - 1 <= MAX_ANISOTROPY:
        return float(np.linalg.norm(linear, axis=0).mean())
    return float(steps[1])


def _linear(georef: Georef) -> np.ndarray:
    """The 2 x 2 linear part of the affine: column 0 is one step along a pixel row, column 1 down."""
    a, b, _, d, e, _ = georef.affine
    return np.array([[a, b], [d, e]])


def _fit_to_utm(georef: Georef, shape: tuple[int, int]) -> tuple[np.ndarray, float, str]:
    """The linear part of the affine pixel -> the field's UTM zone, its worst misfit (m), the zone."""
    height, width = shape
    cols, rows = np.meshgrid(np.linspace(0, width, _FIT_GRID), np.linspace(0, height, _FIT_GRID))
    corners = np.column_stack([cols.ravel(), rows.ravel()])  # pixel-corner coordinates
    map_xy = pixel_to_map(georef, corners - 0.5)  # pixel_to_map takes centre coordinates
    try:
        to_lonlat = Transformer.from_crs(georef.crs, WGS84, always_xy=True)
        lon, lat = to_lonlat.transform(*map_xy[len(map_xy) // 2], errcheck=True)  # the field's centre
        utm = utm_zone(lon, lat)
        to_utm = Transformer.from_crs(georef.crs, utm, always_xy=True)
        x, y = to_utm.transform(map_xy[:, 0], map_xy[:, 1], errcheck=True)
    except ProjError as err:
        raise GeorefError(f"cannot bring the mask's CRS {georef.crs.name} to ground metres: {err}") from None
    utm_xy = np.column_stack([x, y])
    design = np.column_stack([corners, np.ones(len(corners))])
    coef, *_ = np.linalg.lstsq(design, utm_xy, rcond=None)
    residual = float(np.hypot(*(design @ coef - utm_xy).T).max())
    diagonal = float(np.hypot(*(utm_xy[-1] - utm_xy[0])))
    if residual > MAX_FIT_RESIDUAL_SHARE * diagonal:
        raise GeorefError(
            f"the mask spans {diagonal / 1000:.1f} km, too far for one metric frame in {georef.crs.name} "
            f"(one affine misses UTM by {residual:.1f} m): cut it into fields, or save it in UTM"
        )
    return coef[:2].T, residual, ":".join(utm.to_authority())


def _square_pixels(
    rows: np.ndarray, georef: Georef, linear: np.ndarray, max_pixels: int
) -> tuple[np.ndarray, Georef]:
    """``rows`` resampled (nearest) to square ground pixels as fine as the finest step, and their Georef."""
    # linear = R @ P (a rotation or reflection R, P symmetric positive): new pixels step by
    # shortest * R, so old pixel = M @ new pixel with M = shortest * P^-1, a stretch without turn.
    _, steps, vt = np.linalg.svd(linear)
    stretch = vt.T @ np.diag(steps.min() / steps) @ vt  # M: new corner coordinates -> old ones
    height, width = rows.shape
    old_corners = np.array([[0, 0], [width, 0], [0, height], [width, height]], float)
    new_corners = old_corners @ np.linalg.inv(stretch).T
    # Whole pixels around the old corners; a millionth of a pixel is rounding, not a new pixel.
    low = np.floor(new_corners.min(axis=0) + 1e-6)
    new_width, new_height = (np.ceil(new_corners.max(axis=0) - 1e-6) - low).astype(int)
    if new_width * new_height > max_pixels:
        raise GeorefError(
            f"its pixels are not square on the ground: made square they would be {new_width} x "
            f"{new_height} = {new_width * new_height:,}, the limit is {max_pixels:,}"
        )
    # ndimage maps output (row, col) indices to input ones, indices at pixel centres:
    # old centre = M @ (new centre + 0.5 + low) - 0.5, in (col, row) order, flipped to (row, col).
    offset = stretch @ (0.5 + low) - 0.5
    flip = np.array([[0, 1], [1, 0]])
    square = ndimage.affine_transform(
        rows.astype(np.uint8 if rows.dtype == bool else np.float32),
        flip @ stretch @ flip,
        offset=flip @ offset,
        output_shape=(new_height, new_width),
        order=0,  # nearest neighbour: a mask stays two-level
        mode="constant",
        cval=0,  # outside the file: not a row
    )
    file_linear = _linear(georef)
    a, b, d, e = (file_linear @ stretch).ravel()
    c, f = file_linear @ stretch @ low + np.array(georef.affine)[[2, 5]]
    square = square.astype(bool) if rows.dtype == bool else square  # a share of rows stays a share
    return square, Georef((a, b, c, d, e, f), georef.crs)
