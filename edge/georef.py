"""Where a mask lies on the ground: its affine geotransform and map CRS, and the conversions
pixel <-> map (the CRS's units) <-> WGS84 (lon, lat).

Conventions, the same in every reader and writer of this module:

* The affine ``(a, b, c, d, e, f)`` is in GDAL/rasterio order, ``x = a * col + b * row + c`` and
  ``y = d * col + e * row + f``, with ``(col, row) = (0, 0)`` the upper-left CORNER of the upper-left
  pixel. A north-up mask has ``b = d = 0`` and ``e < 0`` (northing falls as the row grows). Rotated
  affines are supported everywhere.
* headland's pixel coordinates put an integer ``(x = col, y = row)`` at the CENTRE of that pixel, so
  ``map = affine * (x + 0.5, y + 0.5)``.
* A world file (``.pgw``, ``.tfw``, ``.wld``...) holds six lines A, D, B, E, C, F: the affine's
  a, d, b, e and the map position of the CENTRE of the upper-left pixel (GDAL's convention), half a
  pixel away from c, f. Its CRS is the WKT in the ``.prj`` of the same stem.
* A JSON sidecar is ``{"crs": "EPSG:32632" or WKT, "affine": [a, b, c, d, e, f]}``, affine as above.

A Georef may be in any map CRS: projected (in metres, feet...) or geographic
(degrees). Planning needs ground metres: :mod:`headland.edge.ground` brings a Georef there.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rasterio
from pyproj import CRS, Transformer
from pyproj.enums import TransformDirection, WktVersion
from pyproj.exceptions import CRSError, ProjError

AffineTuple = tuple[float, float, float, float, float, float]
WGS84 = "EPSG:4326"


class GeorefError(ValueError):
    """A georeference headland cannot use: a malformed affine, an unknown, missing or non-map CRS."""


def _describe(crs: CRS) -> str:
    authority = crs.to_authority()
    return f"{crs.name} ({':'.join(authority)})" if authority else crs.name


def _map_crs(crs: Any) -> CRS:
    """``crs`` as a pyproj map CRS (projected or geographic); a compound CRS's horizontal part."""
    try:
        crs = CRS.from_user_input(crs)
    except CRSError as err:
        raise GeorefError(f"not a coordinate reference system ({err})") from None
    if crs.is_compound:  # horizontal + height: lanes and turns are planned on the horizontal part
        crs = crs.sub_crs_list[0]
    if not (crs.is_projected or crs.is_geographic):
        raise GeorefError(
            f"the CRS {_describe(crs)} is not a map CRS (neither projected nor geographic: geocentric, "
            "local or engineering?): save the mask in a map CRS such as UTM"
        )
    return crs


@dataclass(frozen=True)
class Georef:
    """The affine geotransform (pixels -> map units) and map CRS of a mask.

    ``crs`` None means a local metric frame only (see :meth:`from_gsd`): distances are right, but
    there is no way to GNSS coordinates. A CRS may be given as a pyproj CRS, "EPSG:..." or WKT; it is
    stored as a pyproj CRS.
    """

    affine: AffineTuple
    crs: CRS | None = None

    def __post_init__(self) -> None:
        values = tuple(float(v) for v in self.affine)
        if len(values) != 6 or not all(math.isfinite(v) for v in values):
            raise GeorefError(f"an affine is six finite numbers (a, b, c, d, e, f), not {self.affine!r}")
        a, b, _, d, e, _ = values
        if a * e - b * d == 0.0:
            raise GeorefError(f"the affine {values} maps pixels onto a line (zero pixel area)")
        object.__setattr__(self, "affine", values)
        if self.crs is not None:
            object.__setattr__(self, "crs", _map_crs(self.crs))

    @classmethod
    def from_gsd(cls, gsd_m: float) -> Georef:
        """A mask planned in metres only: a local frame, x east and y north from the upper-left corner."""
        if not (math.isfinite(gsd_m) and gsd_m > 0):
            raise GeorefError(f"the ground sample distance must be a positive number of metres, not {gsd_m}")
        return cls((gsd_m, 0.0, 0.0, 0.0, -gsd_m, 0.0), None)

    @property
    def pixel_size(self) -> float:
        """Mean length of one pixel step along a row and along a column, in map units (metres for
        :meth:`from_gsd`; ground metres for any CRS come from :mod:`headland.edge.ground`)."""
        a, b, _, d, e, _ = self.affine
        return (math.hypot(a, d) + math.hypot(b, e)) / 2

    @property
    def is_rotated(self) -> bool:
        a, b, _, d, e, _ = self.affine
        # Below a billionth of a pixel the "rotation" is rounding in the producer's arithmetic.
        return abs(b) + abs(d) > 1e-9 * self.pixel_size


def _points(xy: Any) -> np.ndarray:
    points = np.asarray(xy, dtype=float)
    if points.shape[-1:] != (2,):
        raise ValueError(f"expected (N, 2) coordinates, got shape {points.shape}")
    return points.reshape(-1, 2)


def _linear(georef: Georef) -> tuple[np.ndarray, np.ndarray]:
    a, b, c, d, e, f = georef.affine
    return np.array([[a, b], [d, e]]), np.array([c, f])


def resampled(georef: Georef, from_shape: tuple[int, int], to_shape: tuple[int, int]) -> Georef:
    """The Georef of the same extent on a grid of ``to_shape`` (height, width) pixels instead of
    ``from_shape``: each new pixel covers (W / w) x (H / h) old ones, as GDAL's decimated reads do."""
    (height, width), (new_height, new_width) = from_shape, to_shape
    sx, sy = width / new_width, height / new_height
    a, b, c, d, e, f = georef.affine
    return Georef((a * sx, b * sy, c, d * sx, e * sy, f), georef.crs)


def pixel_to_map(georef: Georef, xy_px: Any) -> np.ndarray:
    """(N, 2) map x, y (map units) of pixel coordinates x = col, y = row (integers = pixel centres)."""
    matrix, origin = _linear(georef)
    return (_points(xy_px) + 0.5) @ matrix.T + origin


def map_to_pixel(georef: Georef, xy_map: Any) -> np.ndarray:
    """(N, 2) pixel x = col, y = row (integers = pixel centres) of map x, y (map units)."""
    matrix, origin = _linear(georef)
    return (_points(xy_map) - origin) @ np.linalg.inv(matrix).T - 0.5


class GeoTransformer:
    """Pixel / map <-> WGS84 (lon, lat) for one georeferenced mask.

    Builds its pyproj Transformer once (about 0.1-0.2 s) and uses it in both directions: keep one per
    mask rather than one per call.
    """

    def __init__(self, georef: Georef) -> None:
        if georef.crs is None:
            raise GeorefError(
                "this mask has no map CRS (it is planned from a ground sample distance only): GNSS "
                "coordinates need a georeferenced mask (a GeoTIFF, a world file with its .prj, or a JSON "
                "sidecar with 'crs')"
            )
        self.georef = georef
        self._to_wgs84 = Transformer.from_crs(georef.crs, WGS84, always_xy=True)

    def _transform(self, xy: Any, direction: TransformDirection) -> np.ndarray:
        points = _points(xy)
        try:
            x, y = self._to_wgs84.transform(points[:, 0], points[:, 1], direction=direction, errcheck=True)
        except ProjError as err:
            raise GeorefError(
                f"cannot convert between {_describe(self.georef.crs)} and WGS84: {err}"
            ) from None
        return np.column_stack([x, y])

    def map_to_lonlat(self, xy_map: Any) -> np.ndarray:
        return self._transform(xy_map, TransformDirection.FORWARD)

    def lonlat_to_map(self, lonlat: Any) -> np.ndarray:
        return self._transform(lonlat, TransformDirection.INVERSE)

    def pixel_to_lonlat(self, xy_px: Any) -> np.ndarray:
        """(N, 2) lon, lat (degrees, WGS84) of pixel coordinates (integers = pixel centres)."""
        return self.map_to_lonlat(pixel_to_map(self.georef, xy_px))

    def lonlat_to_pixel(self, lonlat: Any) -> np.ndarray:
        return map_to_pixel(self.georef, self.lonlat_to_map(lonlat))


def _crs_text(crs: CRS) -> str:
    authority = crs.to_authority()
    return ":".join(authority) if authority else crs.to_wkt()


def _half_pixel(affine: AffineTuple, sign: float) -> AffineTuple:
    """The affine moved by half a pixel along both axes: corner <-> centre of the upper-left pixel."""
    a, b, c, d, e, f = affine
    return (a, b, c + sign * (a + b) / 2, d, e, f + sign * (d + e) / 2)


def write_world_file(path: str | Path, georef: Georef) -> None:
    """Write the world file ``path`` and, when the CRS is known, the ``.prj`` of the same stem."""
    path = Path(path)
    a, b, c, d, e, f = _half_pixel(georef.affine, +1.0)
    path.write_text("".join(f"{v!r}\n" for v in (a, d, b, e, c, f)))
    if georef.crs is not None:
        # ESRI's WKT1 is the .prj dialect every GIS reads.
        path.with_suffix(".prj").write_text(georef.crs.to_wkt(WktVersion.WKT1_ESRI))


def read_world_file(path: str | Path) -> Georef:
    """The Georef of world file ``path``, its CRS from the ``.prj`` of the same stem."""
    path = Path(path)
    try:
        tokens = path.read_text().split()
    except (OSError, UnicodeDecodeError) as err:
        raise GeorefError(f"world file {path.name} is not readable text ({err})") from None
    try:
        a, d, b, e, c, f = (float(t) for t in tokens)
    except ValueError:
        raise GeorefError(
            f"world file {path.name} is malformed: expected six numbers (A D B E C F, one a line), "
            f"found {tokens[:8]!r}"
        ) from None
    prj = next((p for p in (path.with_suffix(".prj"), path.with_suffix(".PRJ")) if p.is_file()), None)
    if prj is None:
        raise GeorefError(
            f"world file {path.name} has no {path.with_suffix('.prj').name} beside it, so the map CRS is "
            "unknown: add the .prj (the CRS as WKT) or use a JSON sidecar with 'crs'"
        )
    try:
        return Georef(_half_pixel((a, b, c, d, e, f), -1.0), prj.read_text().strip())
    except (GeorefError, UnicodeDecodeError) as err:
        raise GeorefError(f"{prj.name}: {err}") from None


def write_sidecar(path: str | Path, georef: Georef) -> None:
    """Write the JSON sidecar ``path``: ``{"crs": ..., "affine": [a, b, c, d, e, f]}``."""
    if georef.crs is None:
        raise GeorefError("a sidecar needs a map CRS; this georeference has none")
    doc = {"crs": _crs_text(georef.crs), "affine": list(georef.affine)}
    Path(path).write_text(json.dumps(doc, indent=2) + "\n")


def read_sidecar(path: str | Path) -> Georef:
    """The Georef of the JSON sidecar ``path``."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise GeorefError(f"sidecar {path.name} is not readable JSON ({err})") from None
    affine = doc.get("affine") if isinstance(doc, dict) else None
    crs = doc.get("crs") if isinstance(doc, dict) else None
    numbers = isinstance(affine, list) and all(type(v) in (int, float) for v in affine)
    if not numbers or len(affine) != 6:
        raise GeorefError(
            f"sidecar {path.name}: 'affine' must be six numbers [a, b, c, d, e, f] with x = a*col + b*row "
            "+ c, y = d*col + e*row + f and (col, row) = (0, 0) the upper-left corner of the image"
        )
    if not isinstance(crs, str) or not crs.strip():
        raise GeorefError(f"sidecar {path.name} has no 'crs' (an EPSG code such as \"EPSG:32632\" or WKT)")
    try:
        return Georef(tuple(affine), crs)
    except GeorefError as err:
        raise GeorefError(f"sidecar {path.name}: {err}") from None


def write_geotiff(path: str | Path, rows: np.ndarray, georef: Georef) -> None:
    """Write a mask GeoTIFF (through GDAL): uint8 with rows 0 and ground 255 (as the labelled PNGs),
    DEFLATE, PixelIsArea."""
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.dtype != bool:
        raise ValueError(f"rows must be a 2-D bool array, not {rows.dtype} {rows.shape}")
    if georef.crs is None:
        raise GeorefError("a GeoTIFF is written with a map CRS; this georeference has none")
    profile = dict(driver="GTiff", width=rows.shape[1], height=rows.shape[0], count=1, dtype="uint8")
    # The WKT carries any CRS; GDAL also writes its EPSG code into the GeoKeys when it has one.
    transform = rasterio.Affine(*georef.affine)
    with rasterio.open(
        path, "w", **profile, crs=georef.crs.to_wkt(), transform=transform, compress="deflate"
    ) as dst:
        dst.write(np.where(rows, 0, 255).astype(np.uint8), 1)
