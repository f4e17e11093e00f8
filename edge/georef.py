"""Where a mask lies on the ground: its affine geotransform and map CRS, and the conversions
pixel <-> map (metres) <-> WGS84 (lon, lat).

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

Planning works in metres, so a Georef with a CRS must be a projected CRS in metres (UTM, for one).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tifffile
from pyproj import CRS, Transformer
from pyproj.enums import TransformDirection, WktVersion
from pyproj.exceptions import CRSError, ProjError

AffineTuple = tuple[float, float, float, float, float, float]
WGS84 = "EPSG:4326"

# GeoTIFF 1.1 (OGC 19-008r4) tags, keys and values used here.
_TAG_PIXEL_SCALE, _TAG_TIEPOINT, _TAG_TRANSFORMATION, _TAG_GEOKEYS = 33550, 33922, 34264, 34735
_KEY_MODEL_TYPE, _KEY_RASTER_TYPE, _KEY_PROJECTED_CRS, _KEY_LINEAR_UNITS = 1024, 1025, 3072, 3076
_MODEL_PROJECTED, _PIXEL_IS_AREA, _PIXEL_IS_POINT, _USER_DEFINED, _METRE = 1, 1, 2, 32767, 9001


class GeorefError(ValueError):
    """A georeference headland cannot plan with: malformed, geographic, unknown or missing CRS."""


def _describe(crs: CRS) -> str:
    authority = crs.to_authority()
    return f"{crs.name} ({':'.join(authority)})" if authority else crs.name


def _planning_crs(crs: Any) -> CRS:
    """``crs`` as a pyproj CRS, checked to be projected and in metres; a compound CRS's horizontal part."""
    try:
        crs = CRS.from_user_input(crs)
    except CRSError as err:
        raise GeorefError(f"not a coordinate reference system ({err})") from None
    if crs.is_compound:  # projected + height: lanes and turns are planned on the horizontal part
        crs = crs.sub_crs_list[0]
    reproject = "the mask must be in a projected CRS in metres such as UTM: reproject it"
    if crs.is_geographic:
        raise GeorefError(f"the CRS {_describe(crs)} is geographic (degrees); {reproject}")
    if not crs.is_projected:
        raise GeorefError(f"the CRS {_describe(crs)} is not a projected map CRS; {reproject}")
    if any(axis.unit_conversion_factor != 1.0 for axis in crs.axis_info):
        units = ", ".join(sorted({axis.unit_name for axis in crs.axis_info}))
        raise GeorefError(f"the CRS {_describe(crs)} is in {units}, not metres; {reproject}")
    return crs


@dataclass(frozen=True)
class Georef:
    """The affine geotransform (map metres) and map CRS of a mask.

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
            object.__setattr__(self, "crs", _planning_crs(self.crs))

    @classmethod
    def from_gsd(cls, gsd_m: float) -> Georef:
        """A mask planned in metres only: a local frame, x east and y north from the upper-left corner."""
        if not (math.isfinite(gsd_m) and gsd_m > 0):
            raise GeorefError(f"the ground sample distance must be a positive number of metres, not {gsd_m}")
        return cls((gsd_m, 0.0, 0.0, 0.0, -gsd_m, 0.0), None)

    @property
    def pixel_size_m(self) -> float:
        """Mean ground length of one pixel step along a row and along a column."""
        a, b, _, d, e, _ = self.affine
        return (math.hypot(a, d) + math.hypot(b, e)) / 2

    @property
    def is_rotated(self) -> bool:
        a, b, _, d, e, _ = self.affine
        # Below a billionth of a pixel the "rotation" is rounding in the producer's arithmetic.
        return abs(b) + abs(d) > 1e-9 * self.pixel_size_m


def _points(xy: Any) -> np.ndarray:
    points = np.asarray(xy, dtype=float)
    if points.shape[-1:] != (2,):
        raise ValueError(f"expected (N, 2) coordinates, got shape {points.shape}")
    return points.reshape(-1, 2)


def _linear(georef: Georef) -> tuple[np.ndarray, np.ndarray]:
    a, b, c, d, e, f = georef.affine
    return np.array([[a, b], [d, e]]), np.array([c, f])


def pixel_to_map(georef: Georef, xy_px: Any) -> np.ndarray:
    """(N, 2) map x, y (metres) of pixel coordinates x = col, y = row (integers = pixel centres)."""
    matrix, origin = _linear(georef)
    return (_points(xy_px) + 0.5) @ matrix.T + origin


def map_to_pixel(georef: Georef, xy_map: Any) -> np.ndarray:
    """(N, 2) pixel x = col, y = row (integers = pixel centres) of map x, y (metres)."""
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


def _geotiff_affine(geokeys: dict[str, Any]) -> AffineTuple:
    if "ModelTransformation" in geokeys:
        m = np.asarray(geokeys["ModelTransformation"], dtype=float).reshape(4, 4)
        return (m[0, 0], m[0, 1], m[0, 3], m[1, 0], m[1, 1], m[1, 3])
    if "ModelPixelScale" not in geokeys or "ModelTiepoint" not in geokeys:
        raise GeorefError(
            "the GeoTIFF has no affine geotransform (neither ModelTransformation nor ModelPixelScale with "
            "ModelTiepoint; ground control points alone?): warp it to a regular grid first"
        )
    sx, sy = (float(v) for v in geokeys["ModelPixelScale"][:2])
    col, row, _, x, y, _ = (float(v) for v in geokeys["ModelTiepoint"][:6])
    return (sx, 0.0, x - col * sx, 0.0, -sy, y + row * sy)  # sy > 0: northing falls downwards


def _geotiff_crs(geokeys: dict[str, Any]) -> CRS:
    code = geokeys.get("ProjectedCSTypeGeoKey", geokeys.get("GeographicTypeGeoKey"))
    if code is None:
        raise GeorefError("the GeoTIFF names no CRS (no ProjectedCSTypeGeoKey or GeographicTypeGeoKey)")
    if int(code) == _USER_DEFINED:
        kind = "projected" if "ProjectedCSTypeGeoKey" in geokeys else "geographic"
        raise GeorefError(
            f"the GeoTIFF's {kind} CRS is user-defined (key value 32767) with no EPSG code, which headland "
            "cannot read: save the mask in an EPSG-coded projected CRS such as UTM"
        )
    try:
        return CRS.from_epsg(int(code))
    except CRSError:
        raise GeorefError(f"the GeoTIFF's CRS code {int(code)} is not a known EPSG code") from None


def georef_from_geokeys(geokeys: dict[str, Any]) -> Georef:
    """The Georef of a GeoTIFF from tifffile's ``page.geotiff_tags``."""
    affine = _geotiff_affine(geokeys)
    if int(geokeys.get("GTRasterTypeGeoKey", _PIXEL_IS_AREA)) == _PIXEL_IS_POINT:
        # PixelIsPoint ties map coordinates to pixel centres; move them to the corner, as GDAL does.
        affine = _half_pixel(affine, -1.0)
    return Georef(affine, _geotiff_crs(geokeys))


def write_geotiff(path: str | Path, rows: np.ndarray, georef: Georef) -> None:
    """Write a mask GeoTIFF: uint8 with rows 0 and ground 255 (as the labelled PNGs), DEFLATE, PixelIsArea."""
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.dtype != bool:
        raise ValueError(f"rows must be a 2-D bool array, not {rows.dtype} {rows.shape}")
    epsg = georef.crs.to_epsg() if georef.crs is not None else None
    if epsg is None:
        raise GeorefError("a GeoTIFF is written with an EPSG-coded CRS; this georeference has none")
    geokeys = [1, 1, 0, 4]  # directory version 1.1.0, four keys (sorted by key id)
    for key, value in (
        (_KEY_MODEL_TYPE, _MODEL_PROJECTED),
        (_KEY_RASTER_TYPE, _PIXEL_IS_AREA),
        (_KEY_PROJECTED_CRS, epsg),
        (_KEY_LINEAR_UNITS, _METRE),
    ):
        geokeys += [key, 0, 1, value]
    a, b, c, d, e, f = georef.affine
    if georef.is_rotated or a < 0 or e > 0:  # what a pixel scale can't say, as GDAL decides it
        transform = [a, b, 0.0, c, d, e, 0.0, f, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        tags = [(_TAG_TRANSFORMATION, "d", 16, transform, True)]
    else:
        tags = [
            (_TAG_PIXEL_SCALE, "d", 3, (a, -e, 0.0), True),
            (_TAG_TIEPOINT, "d", 6, (0, 0, 0, c, f, 0), True),
        ]
    tags.append((_TAG_GEOKEYS, "H", len(geokeys), geokeys, True))
    pixels = np.where(rows, 0, 255).astype(np.uint8)
    tifffile.imwrite(
        path, pixels, photometric="minisblack", compression="zlib", extratags=tags, metadata=None
    )
