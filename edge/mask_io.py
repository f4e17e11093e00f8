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

Drone masks have pixels of 1-3 cm: a 10 ha block is 16,000 x 16,000 px. Such a file is read
decimated (``read_mask(..., shape=(h, w))``): GDAL averages the file's pixels (or its overviews)
block by block into the smaller grid, so the full-size raster is never held in memory; the result
carries the share of each pixel that is crop row and the Georef of the smaller grid (same extent,
so every position keeps its place on the ground). :func:`read_header` gives the size and
georeference without decoding any pixel.

A mask has two levels, split at the midpoint of its value range. Which one is the crop rows is set
(``dark-rows``, ``light-rows``) or detected (``auto``): rows are the smaller part of a field.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import rasterio
from rasterio.enums import ColorInterp, MaskFlags, Resampling
from rasterio.errors import NotGeoreferencedWarning, RasterioError
from rasterio.windows import Window

from headland.edge.georef import Georef, GeorefError, read_sidecar, read_world_file, resampled

Polarity = Literal["auto", "dark-rows", "light-rows"]
POLARITIES = ("auto", "dark-rows", "light-rows")

# Lossy JPEG and anti-aliased edges put a few pixels between the two levels; a photo puts most there.
NEAR_LEVEL = 0.25  # of the value range, from the darkest or from the lightest value
MIN_TWO_LEVEL_SHARE = 0.97  # of the pixels, near one of the two levels
# Crop rows cover well under half of a field (2-6 % of the labelled masks): near half, "auto" can't tell.
MAX_ROW_SHARE_AUTO = 0.45
# A decimated read averages the levels: a pixel is row when rows cover at least this share of it
# (area-preserving: a row's edges stay where they are on the ground).
ROW_SHARE = 0.5
# The two levels of a decimated read are checked on the file's own values in a grid of windows.
_SAMPLE_WINDOWS = 4  # a side
_SAMPLE_PX = 256  # window side, file pixels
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
    # A GeoTIFF's CRS as its GeoKeys define it. GDAL's default also looks the EPSG code up in the
    # registry to compare the two: the same CRS for a consistent file (14 CRSs tried, UTM, national
    # grids, Web Mercator, WGS84, PROJ strings), 5 ms more of the read of a one-shot plan.
    "GTIFF_SRS_SOURCE": "GEOKEYS",
    # A cut-off JPEG is otherwise decoded with grey filling the missing part, and only a warning.
    "GDAL_ERROR_ON_LIBJPEG_WARNING": "TRUE",
    # Decoded blocks GDAL keeps (MB): by default 5 % of the memory, 325 MB in a decimated read of a
    # 16,000 x 16,000 mask; the blocks are read once each.
    "GDAL_CACHEMAX": 64,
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
    # The file's pixels, from the header: 20,000 x 20,000 px, 10 ha at 1.6 cm/px. Only a decimated
    # read goes that far: GDAL decodes the file block by block.
    max_pixels: int = 400_000_000
    # Pixels decoded into one array: a full-size read, or the grid a decimated read makes (5,000 x
    # 5,000 px, a 70 ha block at 0.15 m/px: the planner's working resolution).
    max_plan_pixels: int = 25_000_000


DEFAULT_LIMITS = MaskLimits()


@dataclass(frozen=True, eq=False)
class Mask:
    """A crop-row mask read from a file."""

    rows: np.ndarray  # bool (H, W), True = crop row
    georef: Georef | None  # None: the file has no georeference (of the grid of ``rows``)
    source: Path
    polarity: str  # "dark-rows" or "light-rows": what the file turned out (or was said) to be
    file_shape: tuple[int, int] = (0, 0)  # the file's (height, width) px; rows.shape unless decimated
    # Decimated reads: float32 (H, W), the share of each pixel that is crop row (0 outside the field).
    row_share: np.ndarray | None = None

    @property
    def decimated(self) -> bool:
        return self.row_share is not None


@dataclass(frozen=True)
class MaskHeader:
    """What a mask file's header says: its size and georeference (no pixel decoded)."""

    width: int
    height: int
    georef: Georef | None
    source: Path


def read_header(path: str | Path, limits: MaskLimits = DEFAULT_LIMITS) -> MaskHeader:
    """The size and georeference of the mask file ``path``, checked as :func:`read_mask` checks them
    before decoding; no pixel is decoded."""
    path = Path(path)
    try:
        driver, kind = _sniff(path, limits)
        with _opened(path, driver, kind) as src:
            _check_header(path, src, limits)
            georef, width, height = _gdal_georef(path, src), src.width, src.height
        if georef is None:
            georef = _sidecar_georef(path)
    except OSError as err:
        raise MaskError(path, f"cannot read the file ({err.strerror or err})") from None
    return MaskHeader(width, height, georef, path)


def read_mask(
    path: str | Path,
    limits: MaskLimits = DEFAULT_LIMITS,
    polarity: Polarity = "auto",
    shape: tuple[int, int] | None = None,
) -> Mask:
    """Read the mask file ``path``; raises :class:`MaskError` with the reason when it can't be used.

    ``limits`` are checked before any pixel is decoded; ``polarity`` says which level is the crop
    rows, or "auto" to take the smaller part. ``shape`` (height, width), smaller than the file's,
    reads it decimated: each pixel of the result is the average of the file's pixels it covers, a
    row where rows cover :data:`ROW_SHARE` of it; ``georef`` is then that of the smaller grid.
    """
    if polarity not in POLARITIES:
        raise ValueError(f"polarity must be one of {', '.join(POLARITIES)}, not {polarity!r}")
    path = Path(path)
    try:
        driver, kind = _sniff(path, limits)
        values, valid, georef, file_shape, sample = _read_gdal(path, driver, kind, limits, shape)
        if georef is None:
            georef = _sidecar_georef(path)
    except OSError as err:
        raise MaskError(path, f"cannot read the file ({err.strerror or err})") from None
    if sample is None:
        rows, found = _rows(path, values, valid, polarity)
        return Mask(rows, georef, path, found, file_shape)
    share, found = _row_share(path, values, valid, sample, polarity)
    if georef is not None:
        georef = resampled(georef, file_shape, share.shape)
    return Mask(share >= ROW_SHARE, georef, path, found, file_shape, share)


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


Sample = tuple[np.ndarray, np.ndarray | None]  # the file's own values in windows, and their field
PixelsAndGeoref = tuple[np.ndarray, np.ndarray | None, Georef | None, tuple[int, int], Sample | None]


@contextmanager
def _opened(path: Path, driver: str, kind: str, **options: str) -> Iterator[rasterio.DatasetReader]:
    """The file opened by GDAL with our options (and open ``options``); GDAL's errors as a MaskError
    naming the reason."""
    try:
        with rasterio.Env(**_GDAL_OPTIONS), warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)  # a plain PNG is told by None below
            with rasterio.open(path, driver=driver, **options) as src:
                yield src
    except RasterioError as err:
        raise MaskError(
            path, f"corrupt or truncated {kind} (half-written?): {_gdal_reason(path, err)}"
        ) from None


def _read_gdal(
    path: Path, driver: str, kind: str, limits: MaskLimits, shape: tuple[int, int] | None
) -> PixelsAndGeoref:
    """One grey band (on ``shape``, averaged, when smaller than the file), the field's pixels (None:
    all of them), the file's own georeference and (height, width), and for a decimated read the
    sample of the file's own values its levels are checked on."""
    with _opened(path, driver, kind) as src:
        _check_header(path, src, limits)
        file_shape = (src.height, src.width)
        if shape is not None and tuple(shape) == file_shape:
            shape = None
        decoded = file_shape if shape is None else tuple(shape)
        if decoded[0] * decoded[1] > limits.max_plan_pixels:
            raise MaskError(
                path,
                f"too many pixels to decode: {decoded[1]} x {decoded[0]} = {decoded[0] * decoded[1]:,}, the "
                f"limit is {limits.max_plan_pixels:,} (read it decimated, or raise max_plan_pixels)",
            )
        if shape is not None and (shape[0] > file_shape[0] or shape[1] > file_shape[1] or min(shape) < 1):
            raise ValueError(f"a decimated grid is smaller than the file's {file_shape}, not {shape}")
        georef = _gdal_georef(path, src)
        if shape is None:
            values, valid, sample = _grey(path, src)
        else:
            with _opened(path, driver, kind, OVERVIEW_LEVEL=_overview_level(src, shape)) as small:
                values, valid, sample = _grey(path, src, shape, small)
    return values, valid, georef, file_shape, sample


def _overview_level(src: rasterio.DatasetReader, shape: tuple[int, int]) -> str:
    """Where a decimated read onto ``shape`` averages from: the coarsest of the file's overviews
    whose pixels are at most half of ``shape``'s, else the file itself. How a producer built its
    overviews is not recorded, and gdaladdo's default is nearest (one pixel of each block kept): from
    an overview at half the pixel or finer, the average still sees the rows' width."""
    factor = min(src.width / shape[1], src.height / shape[0])
    levels = [i for i, f in enumerate(src.overviews(1)) if f <= factor / 2]
    return f"{levels[-1]} only" if levels else "NONE"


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


def _grey(
    path: Path,
    src: rasterio.DatasetReader,
    shape: tuple[int, int] | None = None,
    small: rasterio.DatasetReader | None = None,
) -> tuple[np.ndarray, np.ndarray | None, Sample | None]:
    """The mask's one band of values, and the field's pixels from alpha / nodata / GDAL's mask band;
    on ``shape`` (averaged from ``small``: the file or an overview) with a sample of ``src`` at full
    resolution when ``shape`` is given."""
    colour = [i for i, c in enumerate(src.colorinterp, 1) if c != ColorInterp.alpha]
    if not colour or src.count - len(colour) > 1:
        names = ", ".join(c.name for c in src.colorinterp)
        raise MaskError(path, f"{src.count} bands ({names}): a mask has one grey band, perhaps with alpha")
    first = colour[0]
    # GDAL folds alpha, nodata and an internal mask band into one mask (0 = not field, 255 = field;
    # between them, partly transparent alpha: field when mostly opaque).
    all_valid = MaskFlags.all_valid in src.mask_flag_enums[first - 1]
    palette = src.colorinterp[first - 1] == ColorInterp.palette
    if shape is not None:
        return _grey_decimated(path, src, small, colour, all_valid, palette, shape)
    valid = None if all_valid else src.read_masks(first) >= 128
    values = _band(src, first)
    if palette:
        values = _palette_grey(src, first)[values]
    for other in colour[1:]:
        _check_equal(path, src, values, _band(src, other), valid)
    return values, valid, None


def _grey_decimated(
    path: Path,
    src: rasterio.DatasetReader,
    small: rasterio.DatasetReader,
    colour: list[int],
    all_valid: bool,
    palette: bool,
    shape: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray | None, Sample]:
    """The first colour band averaged onto ``shape`` from ``small`` (the file, or an overview; GDAL
    reads it block by block), the field on ``shape``, and the file's own values in a grid of
    windows: the bands' equality and the two levels are checked there, averaging blurs both."""
    first = colour[0]
    windows = _sample_windows(src.height, src.width)
    sample_values = [_band(src, first, window=w) for w in windows]
    sample_valid = None if all_valid else [src.read_masks(first, window=w) >= 128 for w in windows]
    if palette:
        grey = _palette_grey(src, first)
        sample_values = [grey[v] for v in sample_values]
    for other in colour[1:]:
        for k, w in enumerate(windows):
            valid_k = None if sample_valid is None else sample_valid[k]
            _check_equal(path, src, sample_values[k], _band(src, other, window=w), valid_k)
    if palette:  # palette indices do not average: the nearest pixel's colour
        nearest = _band(small, first, out_shape=shape, resampling=Resampling.nearest)
        values = _palette_grey(src, first)[nearest]
    else:
        values = _band(small, first, out_shape=shape, resampling=Resampling.average, out_dtype="float32")
    valid = None
    if not all_valid:
        valid = small.read_masks(first, out_shape=shape, resampling=Resampling.average) >= 128
    sample = (
        np.concatenate([v.ravel() for v in sample_values]),
        None if sample_valid is None else np.concatenate([v.ravel() for v in sample_valid]),
    )
    return values, valid, sample


def _sample_windows(height: int, width: int) -> list[Window]:
    """A grid of windows spread over the file, at most _SAMPLE_PX a side each."""
    h, w = min(_SAMPLE_PX, height), min(_SAMPLE_PX, width)
    tops = np.linspace(0, height - h, _SAMPLE_WINDOWS).round().astype(int)
    lefts = np.linspace(0, width - w, _SAMPLE_WINDOWS).round().astype(int)
    spots = sorted({(int(t), int(left)) for t in tops for left in lefts})
    return [Window(left, top, w, h) for top, left in spots]


def _band(src: rasterio.DatasetReader, index: int, **read) -> np.ndarray:
    """Band ``index`` (at full resolution, or a window, or decimated by ``read``'s out_shape): the
    one place the pixels are decoded."""
    return src.read(index, **read)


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
    _check_two_levels(path, sample, low, high)
    dark = values < (low + high) / 2
    dark_share = np.count_nonzero(dark if valid is None else dark & valid) / sample.size
    polarity = _polarity(path, dark_share, polarity)
    rows = dark if polarity == "dark-rows" else ~dark
    if valid is not None:
        rows &= valid
    return rows, polarity


def _check_two_levels(path: Path, values: np.ndarray, low: float, high: float) -> None:
    """Refuse an image whose pixels do not mostly sit at its two extreme levels."""
    span = high - low
    near = np.count_nonzero((values <= low + NEAR_LEVEL * span) | (values >= high - NEAR_LEVEL * span))
    if near < MIN_TWO_LEVEL_SHARE * values.size:
        raise MaskError(
            path,
            f"not a two-level mask: only {near / values.size:.0%} of the pixels lie near its darkest "
            f"({low:g}) or lightest ({high:g}) value (a photo, or a soft probability map? threshold it)",
        )


def _polarity(path: Path, dark_share: float, polarity: Polarity) -> str:
    """Which level is crop row: as asked, or on "auto" the smaller part of the field."""
    if polarity != "auto":
        return polarity
    if MAX_ROW_SHARE_AUTO < dark_share < 1 - MAX_ROW_SHARE_AUTO:
        raise MaskError(
            path,
            f"cannot tell crop rows from ground: {dark_share:.0%} of the pixels are dark and "
            f"{1 - dark_share:.0%} light (rows should be the smaller part); set the polarity",
        )
    return "dark-rows" if dark_share < 0.5 else "light-rows"


def _row_share(
    path: Path, values: np.ndarray, valid: np.ndarray | None, sample: Sample, polarity: Polarity
) -> tuple[np.ndarray, str]:
    """The share of each pixel of a decimated read that is crop row (0 outside the field), and the
    polarity that found them: :func:`_rows` for averaged values, the levels checked on ``sample``."""
    finite = np.isfinite(values)
    valid = finite if valid is None else valid & finite
    field = values[valid]
    if field.size == 0:
        raise MaskError(path, "no crop rows: every pixel is nodata or transparent (not field)")
    sample_values, sample_valid = sample
    own = sample_values if sample_valid is None else sample_values[sample_valid]
    own = own[np.isfinite(own)] if own.dtype.kind == "f" else own
    low, high = float(field.min()), float(field.max())
    if own.size:
        low, high = min(low, float(own.min())), max(high, float(own.max()))
    if low == high:
        raise MaskError(path, f"no crop rows: every pixel has the value {low:g}")
    if own.size:
        _check_two_levels(path, own, low, high)
    dark = np.clip((high - values) / (high - low), 0.0, 1.0).astype(np.float32)  # share at the dark level
    polarity = _polarity(path, float(dark[valid].mean()), polarity)
    share = dark if polarity == "dark-rows" else np.subtract(1.0, dark, out=dark)
    share[~valid] = 0.0
    return share, polarity
