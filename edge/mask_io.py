"""Reading a crop-row mask: a file -> rows (bool, True = crop row) and its georeference.

Pixels are read through GDAL (rasterio), with every compression it decodes (DEFLATE, LZW, ZSTD,
JPEG, PackBits...), tiled or striped, classic TIFF or BigTIFF. Formats, told by the file's signature
rather than its name (GDAL is allowed that one driver and no sibling files, so a name can't make it
open something else):

* GeoTIFF, georeferenced by its own tags (any CRS, PixelIsArea or PixelIsPoint, rotated or not);
* PNG, TIFF or JPEG with a world file (``.pgw``/``.pngw``, ``.tfw``/``.tifw``, ``.jgw``/``.jpgw``, or
  ``.wld``) and the ``.prj`` of the same stem;
* PNG (or TIFF, JPEG) with a JSON sidecar ``<stem>.geo.json`` or ``<stem>.json``:
  ``{"crs": "EPSG:32632" or WKT, "affine": [a, b, c, d, e, f]}`` with ``x = a*col + b*row + c``,
  ``y = d*col + e*row + f`` and ``(col, row) = (0, 0)`` the upper-left CORNER of the image (the
  GDAL/rasterio order; see :mod:`headland.edge.georef`);
* a plain PNG: no georeference (``Georef.from_gsd`` plans it in metres).

The first of these that a file has is used: a GeoTIFF's own tags, then a world file, then a sidecar.

Bands: one band (grey, or a palette of two colours), or grey saved as RGB (equal bands), each
with or without an alpha band. Alpha, nodata and GDAL's mask band mark pixels that are not field:
neither row nor ground. Bands that differ (an orthophoto) are refused.

Masks arrive from other machines, perhaps half-written, huge, or not masks at all: the file size,
the pixel count and the bands (from the header) are checked before any pixel is decoded, and every
failure is a :class:`MaskError` naming the file and saying what is wrong, on one line.

A mask has two levels, split at the midpoint of its value range. Which one is the crop rows is set
(``dark-rows``, ``light-rows``) or detected (``auto``): rows are the smaller part of a field.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import rasterio
from rasterio.enums import ColorInterp, MaskFlags
from rasterio.errors import NotGeoreferencedWarning, RasterioError

from headland.edge.georef import Georef, GeorefError, read_sidecar, read_world_file

Polarity = Literal["auto", "dark-rows", "light-rows"]
POLARITIES = ("auto", "dark-rows", "light-rows")

# Lossy JPEG and anti-aliased edges put a few pixels between the two levels; a photo puts most there.
NEAR_LEVEL = 0.25  # of the value range, from the darkest or from the lightest value
MIN_TWO_LEVEL_SHARE = 0.97  # of the pixels, near one of the two levels
# Crop rows cover well under half of a field (2-6 % of the labelled masks): near half, "auto" can't tell.
MAX_ROW_SHARE_AUTO = 0.45
# Grey saved as RGB: equal bands, but JPEG rounds each band on its own (a level or two).
EQUAL_BANDS = 0.02  # of the value range
MAX_BANDS = 4  # RGBA; more is a multispectral image, refused from the header
_SLICE = 1 << 20  # pixels compared at a time

# Signature -> the one GDAL driver allowed to open the file, and the format's name in messages.
_SIGNATURES = {
    b"\x89PNG\r\n\x1a\n": ("PNG", "PNG"),
    b"II*\x00": ("GTiff", "TIFF"),
    b"MM\x00*": ("GTiff", "TIFF"),
    b"II+\x00": ("GTiff", "TIFF"),  # BigTIFF
    b"MM\x00+": ("GTiff", "TIFF"),
    b"\xff\xd8\xff": ("JPEG", "JPEG"),
}
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the last chunk, with its fixed CRC
_GDAL_OPTIONS = {
    # Sibling files are ours to read (world file, .prj, sidecar): GDAL neither lists the inbox folder
    # nor picks up a stray .aux.xml, .msk or .ovr beside the mask.
    "GDAL_DISABLE_READDIR_ON_OPEN": "EMPTY_DIR",
    "GDAL_PAM_ENABLED": "NO",  # and writes no .aux.xml beside it
    # A cut-off JPEG is otherwise decoded with grey filling the missing part, and only a warning.
    "GDAL_ERROR_ON_LIBJPEG_WARNING": "TRUE",
}


class MaskError(ValueError):
    """A mask file headland cannot use; the message names the file and says why."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")

    def __reduce__(self) -> tuple[type, tuple[Path, str]]:
        # Rebuilt from (path, reason), so the error survives a trip from a worker process.
        return (type(self), (self.path, self.reason))


@dataclass(frozen=True)
class MaskLimits:
    """What a mask file may cost before it is decoded: a companion computer has little memory."""

    max_file_bytes: int = 512 * 2**20
    max_pixels: int = 100_000_000  # 10,000 x 10,000 px, 25 ha at 5 cm/px; 100 MB as bool


DEFAULT_LIMITS = MaskLimits()


@dataclass(frozen=True, eq=False)
class Mask:
    """A crop-row mask read from a file."""

    rows: np.ndarray  # bool (H, W), True = crop row
    georef: Georef | None  # None: the file has no georeference
    source: Path
    polarity: str  # "dark-rows" or "light-rows": what the file turned out (or was said) to be


def read_mask(path: str | Path, limits: MaskLimits = DEFAULT_LIMITS, polarity: Polarity = "auto") -> Mask:
    """Read the mask file ``path``; raises :class:`MaskError` with the reason when it can't be used.

    ``limits`` are checked before any pixel is decoded; ``polarity`` says which level is the crop
    rows, or "auto" to take the smaller part.
    """
    if polarity not in POLARITIES:
        raise ValueError(f"polarity must be one of {', '.join(POLARITIES)}, not {polarity!r}")
    path = Path(path)
    try:
        driver, kind = _sniff(path, limits)
        values, valid, georef = _read_gdal(path, driver, kind, limits)
        if georef is None:
            georef = _sidecar_georef(path)
    except OSError as err:
        raise MaskError(path, f"cannot read the file ({err.strerror or err})") from None
    rows, found = _rows(path, values, valid, polarity)
    return Mask(rows, georef, path, found)


def _sniff(path: Path, limits: MaskLimits) -> tuple[str, str]:
    """The GDAL driver and format name of ``path`` from its signature, after the checks that need no
    decoder: a file, not empty, not too large, and a PNG that ends with its end chunk."""
    size = path.stat().st_size
    if not path.is_file():
        raise MaskError(path, "not a file")
    if size == 0:
        raise MaskError(path, "empty file (0 bytes): still being written, or a failed export?")
    if size > limits.max_file_bytes:
        raise MaskError(path, f"file too large: {size:,} bytes, the limit is {limits.max_file_bytes:,}")
    with path.open("rb") as f:
        head = f.read(16)
        f.seek(max(size - len(_PNG_IEND), 0))
        tail = f.read()
    found = next((v for sig, v in _SIGNATURES.items() if head.startswith(sig)), None)
    if found is None:
        raise MaskError(path, f"not an image: no PNG, TIFF or JPEG signature (it starts {head[:8]!r})")
    if found[0] == "PNG" and tail != _PNG_IEND:
        # libpng decodes a cut-off PNG without an error, the missing rows as garbage.
        raise MaskError(path, "truncated PNG: no end chunk (IEND), a half-written or cut-off file?")
    return found


PixelsAndGeoref = tuple[np.ndarray, np.ndarray | None, Georef | None]


def _read_gdal(path: Path, driver: str, kind: str, limits: MaskLimits) -> PixelsAndGeoref:
    """One grey band, the field's pixels (None: all of them) and the file's own georeference."""
    try:
        with rasterio.Env(**_GDAL_OPTIONS), warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)  # a plain PNG is told by None below
            with rasterio.open(path, driver=driver) as src:
                _check_header(path, src, limits)
                georef = _gdal_georef(path, src)
                values, valid = _grey(path, src)
    except RasterioError as err:
        raise MaskError(
            path, f"corrupt or truncated {kind} (half-written?): {_gdal_reason(path, err)}"
        ) from None
    return values, valid, georef


def _gdal_reason(path: Path, err: BaseException) -> str:
    """GDAL's own words: the innermost error of the chain (rasterio wraps it in 'Read failed'),
    without the file name libtiff puts in front (the MaskError names the file already)."""
    reasons = []
    while err is not None:
        reasons.append(" ".join(str(err).split()).removeprefix(f"{path}: ").removeprefix(f"{path.name}: "))
        err = err.__cause__ or err.__context__
    return next((r for r in reversed(reasons) if r), "GDAL gives no reason")


def _check_header(path: Path, src: rasterio.DatasetReader, limits: MaskLimits) -> None:
    """Refuse, from the header alone, a raster with too many pixels, too many bands or complex values."""
    width, height = src.width, src.height
    if width * height > limits.max_pixels:
        raise MaskError(
            path,
            f"too many pixels: {width} x {height} = {width * height:,}, the limit is {limits.max_pixels:,} "
            "(resample the mask, or raise the limit if this machine has the memory)",
        )
    if src.count > MAX_BANDS:
        raise MaskError(path, f"{src.count} bands, a mask has one (a multispectral image? segment it first)")
    if np.dtype(src.dtypes[0]).kind == "c":
        raise MaskError(path, f"complex pixels ({src.dtypes[0]}): a mask has real values")


def _gdal_georef(path: Path, src: rasterio.DatasetReader) -> Georef | None:
    """The georeference GDAL reads from the file itself (GeoTIFF tags); None for an image without."""
    has_affine = src.transform != rasterio.Affine.identity()  # GDAL's stand-in for "none"
    if not has_affine:
        if src.gcps[0] or src.rpcs:
            raise MaskError(
                path,
                "georeferenced by ground control points or RPCs only, not an affine geotransform: "
                "warp it to a regular grid first (gdalwarp)",
            )
        return None
    if src.crs is None:
        raise MaskError(path, "the GeoTIFF has a geotransform but names no CRS")
    try:
        return Georef(tuple(src.transform)[:6], src.crs.to_wkt())
    except GeorefError as err:
        raise MaskError(path, str(err)) from None


def _grey(path: Path, src: rasterio.DatasetReader) -> tuple[np.ndarray, np.ndarray | None]:
    """The mask's one band of values, and the field's pixels from alpha / nodata / GDAL's mask band."""
    colour = [i for i, c in enumerate(src.colorinterp, 1) if c != ColorInterp.alpha]
    if not colour or src.count - len(colour) > 1:
        names = ", ".join(c.name for c in src.colorinterp)
        raise MaskError(path, f"{src.count} bands ({names}): a mask has one grey band, perhaps with alpha")
    first = colour[0]
    # GDAL folds alpha, nodata and an internal mask band into one mask (0 = not field, 255 = field;
    # between them, partly transparent alpha: field when mostly opaque).
    all_valid = MaskFlags.all_valid in src.mask_flag_enums[first - 1]
    valid = None if all_valid else src.read_masks(first) >= 128
    values = _band(src, first)
    if src.colorinterp[first - 1] == ColorInterp.palette:
        values = _palette_grey(src, first)[values]
    for other in colour[1:]:
        _check_equal(path, src, values, _band(src, other), valid)
    return values, valid


def _band(src: rasterio.DatasetReader, index: int) -> np.ndarray:
    """Band ``index`` at full resolution: the one place the pixels are decoded."""
    return src.read(index)


def _palette_grey(src: rasterio.DatasetReader, index: int) -> np.ndarray:
    """A look-up table from palette index to grey (luma, as a greyscale conversion computes it)."""
    table = np.zeros(256 if src.dtypes[index - 1] == "uint8" else 65536, np.float32)
    for entry, (r, g, b, _) in src.colormap(index).items():
        table[entry] = 0.299 * r + 0.587 * g + 0.114 * b
    return table


def _check_equal(
    path: Path, src: rasterio.DatasetReader, grey: np.ndarray, other: np.ndarray, valid: np.ndarray | None
) -> None:
    """Refuse bands that differ: grey saved as RGB has equal bands, an orthophoto has colours."""
    a, b = (grey.ravel(), other.ravel()) if valid is None else (grey[valid], other[valid])
    if a.size == 0:
        return
    tolerance = EQUAL_BANDS * max(float(a.max()) - float(a.min()), 1e-12)
    # In slices: a whole band as float64 would be 8 bytes a pixel on a small computer.
    differ = sum(
        np.count_nonzero(np.abs(a[i : i + _SLICE].astype(np.float64) - b[i : i + _SLICE]) > tolerance)
        for i in range(0, a.size, _SLICE)
    )
    if differ:
        names = ", ".join(c.name for c in src.colorinterp)
        raise MaskError(
            path,
            f"{src.count} bands ({names}) that differ in {differ / a.size:.0%} of the pixels: a colour "
            "image (an orthophoto?), while a mask has one grey band or grey in equal bands; segment it first",
        )


def _world_file(path: Path) -> Path | None:
    ext = path.suffix.lower()
    suffixes = [ext[:2] + ext[-1] + "w", ext + "w"] if len(ext) >= 3 else []  # .pgw, .pngw
    for suffix in [*suffixes, ".wld"]:
        for candidate in (path.with_suffix(suffix), path.with_suffix(suffix.upper())):
            if candidate.is_file():
                return candidate
    return None


def _sidecar_georef(path: Path) -> Georef | None:
    """The georeference beside an image: a world file (+ .prj), else a JSON sidecar, else None."""
    world = _world_file(path)
    sidecars = [path.parent / f"{path.stem}.geo.json", path.with_suffix(".json")]
    sidecar = next((p for p in sidecars if p.is_file()), None)
    try:
        if world is not None:
            return read_world_file(world)
        return read_sidecar(sidecar) if sidecar is not None else None
    except GeorefError as err:
        raise MaskError(path, str(err)) from None


def _rows(
    path: Path, values: np.ndarray, valid: np.ndarray | None, polarity: Polarity
) -> tuple[np.ndarray, str]:
    """Crop rows of a two-level image, and the polarity that found them."""
    if values.dtype.kind == "f":
        finite = np.isfinite(values)
        valid = finite if valid is None else valid & finite
    sample = values if valid is None else values[valid]
    if sample.size == 0:
        raise MaskError(path, "no crop rows: every pixel is nodata or transparent (not field)")
    low, high = float(sample.min()), float(sample.max())
    if low == high:
        raise MaskError(path, f"no crop rows: every pixel has the value {low:g}")
    span = high - low
    near = np.count_nonzero((sample <= low + NEAR_LEVEL * span) | (sample >= high - NEAR_LEVEL * span))
    if near < MIN_TWO_LEVEL_SHARE * sample.size:
        raise MaskError(
            path,
            f"not a two-level mask: only {near / sample.size:.0%} of the pixels lie near its darkest "
            f"({low:g}) or lightest ({high:g}) value (a photo, or a soft probability map? threshold it)",
        )
    dark = values < (low + high) / 2
    dark_share = np.count_nonzero(dark if valid is None else dark & valid) / sample.size
    if polarity == "auto":
        if MAX_ROW_SHARE_AUTO < dark_share < 1 - MAX_ROW_SHARE_AUTO:
            raise MaskError(
                path,
                f"cannot tell crop rows from ground: {dark_share:.0%} of the pixels are dark and "
                f"{1 - dark_share:.0%} light (rows should be the smaller part); set the polarity",
            )
        polarity = "dark-rows" if dark_share < 0.5 else "light-rows"
    rows = dark if polarity == "dark-rows" else ~dark
    if valid is not None:
        rows &= valid
    return rows, polarity
