"""Reading a crop-row mask: a file -> rows (bool, True = crop row) and its georeference.

Formats, told by the file's signature rather than its name:

* GeoTIFF, one band of any integer, float or 1-bit type, georeferenced by its own GeoKeys;
* PNG, TIFF or JPEG with a world file (``.pgw``/``.pngw``, ``.tfw``/``.tifw``, ``.jgw``/``.jpgw``, or
  ``.wld``) and the ``.prj`` of the same stem;
* PNG (or TIFF, JPEG) with a JSON sidecar ``<stem>.geo.json`` or ``<stem>.json``:
  ``{"crs": "EPSG:32632" or WKT, "affine": [a, b, c, d, e, f]}`` with ``x = a*col + b*row + c``,
  ``y = d*col + e*row + f`` and ``(col, row) = (0, 0)`` the upper-left CORNER of the image (the
  GDAL/rasterio order; see :mod:`headland.edge.georef`);
* a plain PNG: no georeference (``Georef.from_gsd`` plans it in metres).

The first of these that a file has is used: a GeoTIFF's own keys, then a world file, then a sidecar.

Masks arrive from other machines, perhaps half-written, huge, or not masks at all: the file size and
the pixel count (from the header) are checked before any pixel is decoded, and every failure is a
:class:`MaskError` naming the file and saying what is wrong.

A mask has two levels, split at the midpoint of its value range. Which one is the crop rows is set
(``dark-rows``, ``light-rows``) or detected (``auto``): rows are the smaller part of a field.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import tifffile

from headland.edge.georef import Georef, GeorefError, georef_from_geokeys, read_sidecar, read_world_file

Polarity = Literal["auto", "dark-rows", "light-rows"]
POLARITIES = ("auto", "dark-rows", "light-rows")

# Lossy JPEG and anti-aliased edges put a few pixels between the two levels; a photo puts most there.
NEAR_LEVEL = 0.25  # of the value range, from the darkest or from the lightest value
MIN_TWO_LEVEL_SHARE = 0.97  # of the pixels, near one of the two levels
# Crop rows cover well under half of a field (2-6 % of the labelled masks): near half, "auto" can't tell.
MAX_ROW_SHARE_AUTO = 0.45

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the last chunk, with its fixed CRC
_TIFF_SIGNATURES = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")  # classic and BigTIFF
_JPEG_SIGNATURE = b"\xff\xd8\xff"
_JPEG_EOI = b"\xff\xd9"
# Start-of-frame markers (they carry the image size); C4, C8 and CC share the range but are not frames.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_NO_LENGTH = frozenset([0x01, *range(0xD0, 0xD8)])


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
        size = path.stat().st_size
        if not path.is_file():
            raise MaskError(path, "not a file")
        if size == 0:
            raise MaskError(path, "empty file (0 bytes): still being written, or a failed export?")
        if size > limits.max_file_bytes:
            raise MaskError(path, f"file too large: {size:,} bytes, the limit is {limits.max_file_bytes:,}")
        with path.open("rb") as f:
            head = f.read(16)
        if head.startswith(_TIFF_SIGNATURES):
            values, valid, georef = _read_tiff(path, size, limits)
        elif head.startswith((_PNG_SIGNATURE, _JPEG_SIGNATURE)):
            data = path.read_bytes()
            check = _png_size if head.startswith(_PNG_SIGNATURE) else _jpeg_size
            _check_pixels(path, *check(path, data), limits)
            georef = _sidecar_georef(path)
            values, valid = _decode(path, data), None
        else:
            raise MaskError(path, f"not an image: no PNG, TIFF or JPEG signature (it starts {head[:8]!r})")
    except OSError as err:
        raise MaskError(path, f"cannot read the file ({err.strerror or err})") from None
    rows, found = _rows(path, values, valid, polarity)
    return Mask(rows, georef, path, found)


def _check_pixels(path: Path, width: int, height: int, limits: MaskLimits) -> None:
    if width <= 0 or height <= 0:
        raise MaskError(path, f"corrupt image header: {width} x {height} pixels")
    if width * height > limits.max_pixels:
        raise MaskError(
            path,
            f"too many pixels: {width} x {height} = {width * height:,}, the limit is {limits.max_pixels:,} "
            "(resample the mask, or raise the limit if this machine has the memory)",
        )


def _png_size(path: Path, data: bytes) -> tuple[int, int]:
    """Width and height from the IHDR chunk; refuses a PNG whose last chunk (IEND) is missing."""
    if len(data) < 33:
        raise MaskError(path, "truncated PNG: the file ends inside its header")
    length, kind = struct.unpack(">I4s", data[8:16])
    if kind != b"IHDR" or length != 13:
        raise MaskError(path, "corrupt PNG: it does not start with an image header (IHDR)")
    if zlib.crc32(data[12:29]) != struct.unpack(">I", data[29:33])[0]:
        raise MaskError(path, "corrupt PNG: the image header's checksum does not match")
    width, height = struct.unpack(">II", data[16:24])
    if not data.endswith(_PNG_IEND):
        raise MaskError(path, "truncated PNG: no end chunk (IEND), a half-written or cut-off file?")
    return width, height


def _jpeg_size(path: Path, data: bytes) -> tuple[int, int]:
    """Width and height from the JPEG frame header; refuses a JPEG without its end-of-image marker."""
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            break
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte before a marker
            pos += 1
        elif marker in _JPEG_NO_LENGTH:
            pos += 2
        elif marker in _JPEG_SOF and pos + 9 <= len(data):
            height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
            if not data.endswith(_JPEG_EOI):
                raise MaskError(
                    path, "truncated JPEG: no end-of-image marker, a half-written or cut-off file?"
                )
            return width, height
        elif marker in (0xDA, 0xD9):  # scan data or the end before any frame header
            break
        else:
            pos += 2 + struct.unpack(">H", data[pos + 2 : pos + 4])[0]
    raise MaskError(path, "corrupt or truncated JPEG: no frame header giving the image size")


def _decode(path: Path, data: bytes) -> np.ndarray:
    """The pixels of a PNG or JPEG, one channel (colour masks are made grey)."""
    # IMREAD_UNCHANGED keeps 16-bit values and ignores EXIF orientation: a world file refers to the
    # pixels as stored.
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise MaskError(path, "corrupt image: the pixel data cannot be decoded")
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    return image


TiffResult = tuple[np.ndarray, np.ndarray | None, Georef | None]


def _read_tiff(path: Path, size: int, limits: MaskLimits) -> TiffResult:
    """Pixels, valid (not nodata) pixels and georeference of the first image of a TIFF."""
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            _check_tiff_page(path, page, size, limits)
            try:
                georef = georef_from_geokeys(page.geotiff_tags) if page.is_geotiff else _sidecar_georef(path)
            except GeorefError as err:
                raise MaskError(path, str(err)) from None
            # GDAL's nodata: pixels outside the surveyed area are neither row nor ground.
            tag = page.tags.get("GDAL_NODATA")
            nodata = None if tag is None else float(str(tag.value).strip("\x00 "))
            values = _tiff_pixels(path, page)
    except MaskError:
        raise
    except Exception as err:  # tifffile raises many kinds on a malformed file; all mean the same here
        raise MaskError(path, f"corrupt TIFF: {err}") from None
    if nodata is None:
        return values, None, georef
    return values, (~np.isnan(values) if np.isnan(nodata) else values != nodata), georef


def _check_tiff_page(path: Path, page: tifffile.TiffPage, size: int, limits: MaskLimits) -> None:
    """Refuse, from the header alone, a TIFF page too large, with several bands, or cut off."""
    _check_pixels(path, page.imagewidth, page.imagelength, limits)
    if page.samplesperpixel != 1:
        bands = page.samplesperpixel
        raise MaskError(path, f"{bands} bands, a mask has one (an orthophoto? segment it first)")
    end = max(o + n for o, n in zip(page.dataoffsets, page.databytecounts, strict=True))
    if end > size:
        raise MaskError(path, f"truncated TIFF: its pixels run to byte {end:,} of {size:,} (half-written?)")


def _tiff_pixels(path: Path, page: tifffile.TiffPage) -> np.ndarray:
    try:
        return page.asarray()
    except ValueError as err:
        # tifffile decodes DEFLATE itself; LZW, JPEG or ZSTD need the imagecodecs package.
        hint = (
            " (pip install imagecodecs, or save the mask with DEFLATE)" if "imagecodecs" in str(err) else ""
        )
        raise MaskError(
            path, f"cannot decode the TIFF's {page.compression.name} pixels: {err}{hint}"
        ) from None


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
    if values.dtype == bool:
        values = values.view(np.uint8)
    if values.dtype.kind == "f":
        finite = np.isfinite(values)
        valid = finite if valid is None else valid & finite
    sample = values if valid is None else values[valid]
    if sample.size == 0:
        raise MaskError(path, "no crop rows: every pixel is nodata")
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
