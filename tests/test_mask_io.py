"""Reading masks: formats and value types, polarity, limits checked before decoding, and bad files."""

import struct
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from headland.edge import mask_io
from headland.edge.georef import Georef, write_geotiff, write_world_file
from headland.edge.labelled import read_mask_png, write_mask_png
from headland.edge.mask_io import MaskError, MaskLimits, read_mask

REAL_MASK = Path("/work/shared/data/real-straight-dev/img1.png")
UTM32N = "EPSG:32632"
NORTH_UP = (0.05, 0.0, 500_000.0, 0.0, -0.05, 5_000_000.0)


def _field(shape=(40, 60)) -> np.ndarray:
    rows = np.zeros(shape, bool)
    rows[:, 5::12] = True
    rows[:, 6::12] = True  # two-pixel rows, 12 px apart: about 17 % of the field
    return rows


def _png(path: Path, image: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), image)
    return path


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _geotiff_with_keys(path: Path, geokeys: list[int]) -> Path:
    """A GeoTIFF with hand-made GeoKeys (versions 1.1.0), north-up 5 cm tags."""
    directory = [1, 1, 0, len(geokeys) // 4, *geokeys]
    tags = [
        (33550, "d", 3, (0.05, 0.05, 0.0), True),
        (33922, "d", 6, (0, 0, 0, 500_000.0, 5_000_000.0, 0), True),
        (34735, "H", len(directory), directory, True),
    ]
    tifffile.imwrite(path, np.where(_field(), 0, 255).astype(np.uint8), extratags=tags, metadata=None)
    return path


# --- polarity and value types ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("row_value", "ground_value", "polarity"), [(0, 255, "dark-rows"), (255, 0, "light-rows")]
)
def test_auto_polarity_finds_the_rows_as_the_smaller_part(tmp_path, row_value, ground_value, polarity):
    path = _png(tmp_path / "f.png", np.where(_field(), row_value, ground_value).astype(np.uint8))
    mask = read_mask(path)
    assert mask.polarity == polarity and mask.rows.dtype == bool
    assert np.array_equal(mask.rows, _field()) and mask.georef is None and mask.source == path


def test_written_masks_are_1_bit_pngs_that_read_back_as_written(tmp_path):
    rng = np.random.default_rng(0)
    for shape in [(40, 60), (37, 61), (1, 9), (13, 1)]:  # widths that do and do not fill whole bytes
        rows = rng.random(shape) < 0.2
        path = tmp_path / f"{shape[0]}x{shape[1]}.png"
        write_mask_png(path, rows)
        assert path.read_bytes()[24:26] == bytes([1, 0])  # IHDR: bit depth 1, greyscale
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(image, np.where(rows, 0, 255).astype(np.uint8))  # rows black
        assert np.array_equal(read_mask_png(path), rows)
        assert np.array_equal(read_mask(path, polarity="dark-rows").rows, rows)


def test_a_set_polarity_is_obeyed_even_where_auto_could_not_tell(tmp_path):
    half = np.zeros((40, 60), bool)
    half[:, ::2] = True  # as many row pixels as ground
    path = _png(tmp_path / "half.png", np.where(half, 0, 255).astype(np.uint8))
    with pytest.raises(MaskError, match="cannot tell crop rows from ground: 50% of the pixels are dark"):
        read_mask(path)
    assert np.array_equal(read_mask(path, polarity="dark-rows").rows, half)
    assert np.array_equal(read_mask(path, polarity="light-rows").rows, ~half)


def test_the_labelled_real_mask_reads_as_its_labelled_rows():
    if not REAL_MASK.is_file():
        pytest.skip(f"{REAL_MASK} is absent")
    mask = read_mask(REAL_MASK)
    assert mask.polarity == "dark-rows"  # the labelled sets store rows as 0
    assert np.array_equal(mask.rows, read_mask_png(REAL_MASK))


@pytest.mark.parametrize(
    ("dtype", "row_value", "ground_value"),
    [(np.uint16, 1000, 0), (np.int16, -5, 7), (np.float32, 0.0, 1.0), (np.uint8, 1, 0), (bool, True, False)],
)
def test_tiff_value_types_split_at_the_midpoint_of_their_range(tmp_path, dtype, row_value, ground_value):
    tifffile.imwrite(tmp_path / "f.tif", np.where(_field(), row_value, ground_value).astype(dtype))
    if dtype is bool:
        with tifffile.TiffFile(tmp_path / "f.tif") as tif:
            assert tif.pages[0].bitspersample == 1
    mask = read_mask(tmp_path / "f.tif")
    assert np.array_equal(mask.rows, _field()) and mask.georef is None


def test_colour_and_16_bit_pngs_are_read_as_one_channel(tmp_path):
    grey = np.where(_field(), 0, 255).astype(np.uint8)
    for name, image in (("bgr.png", cv2.merge([grey] * 3)), ("deep.png", grey.astype(np.uint16) * 257)):
        assert np.array_equal(read_mask(_png(tmp_path / name, image)).rows, _field())


def test_a_jpeg_mask_with_its_world_file(tmp_path):
    rows = _field((96, 120))
    assert cv2.imwrite(
        str(tmp_path / "f.jpg"), np.where(rows, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 80]
    )
    write_world_file(tmp_path / "f.jgw", Georef(NORTH_UP, UTM32N))
    mask = read_mask(tmp_path / "f.jpg")
    assert np.mean(mask.rows == rows) > 0.995  # lossy: a few edge pixels may flip
    assert np.allclose(mask.georef.affine, NORTH_UP) and mask.georef.crs.to_epsg() == 32632


def test_nodata_pixels_are_neither_row_nor_ground(tmp_path):
    values = np.where(_field(), 0, 255).astype(np.uint8)
    values[:, :12] = 7  # outside the surveyed area; on its own 7 would count as dark
    tags = [(42113, "s", 0, "7", True)]
    tifffile.imwrite(tmp_path / "f.tif", values, extratags=tags)
    mask = read_mask(tmp_path / "f.tif")
    assert mask.polarity == "dark-rows"
    assert not mask.rows[:, :12].any() and np.array_equal(mask.rows[:, 12:], _field()[:, 12:])


def test_a_photo_is_not_a_mask(tmp_path):
    shade = np.add.outer(np.arange(40), np.arange(60)) * 2  # smooth light, like a photo
    with pytest.raises(MaskError, match="not a two-level mask") as err:
        read_mask(_png(tmp_path / "photo.png", shade.astype(np.uint8)), polarity="dark-rows")
    assert "photo.png" in str(err.value)


# --- limits, checked from the header ------------------------------------------------------------------


def test_a_decompression_bomb_header_is_refused_before_decoding(tmp_path, monkeypatch):
    ihdr = struct.pack(">IIBBBBB", 60_000, 60_000, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 60_001 * 64)  # the start of 3.6 G zero pixels: tiny compressed
    data = b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
    (tmp_path / "bomb.png").write_bytes(data)

    def no_decoding(*args):
        raise AssertionError("the pixels were decoded")

    monkeypatch.setattr(mask_io.cv2, "imdecode", no_decoding)
    start = time.perf_counter()
    with pytest.raises(
        MaskError, match=r"too many pixels: 60000 x 60000 = 3,600,000,000, the limit is"
    ) as err:
        read_mask(tmp_path / "bomb.png")
    assert time.perf_counter() - start < 1.0
    assert "bomb.png" in str(err.value)


def test_limits_are_configurable(tmp_path):
    path = _png(tmp_path / "f.png", np.where(_field(), 0, 255).astype(np.uint8))
    with pytest.raises(MaskError, match=r"too many pixels: 60 x 40 = 2,400, the limit is 2,000"):
        read_mask(path, limits=MaskLimits(max_pixels=2000))
    with pytest.raises(MaskError, match=r"file too large: \d+ bytes, the limit is 100"):
        read_mask(path, limits=MaskLimits(max_file_bytes=100))
    tif = tmp_path / "f.tif"
    write_geotiff(tif, _field(), Georef(NORTH_UP, UTM32N))
    with pytest.raises(MaskError, match="too many pixels: 60 x 40"):
        read_mask(tif, limits=MaskLimits(max_pixels=2000))


# --- bad files: MaskError naming the file and the reason -----------------------------------------------


def _valid_png(tmp_path: Path) -> bytes:
    return _png(tmp_path / "valid.png", np.where(_field(), 0, 255).astype(np.uint8)).read_bytes()


def _valid_geotiff(tmp_path: Path) -> bytes:
    write_geotiff(tmp_path / "valid.tif", _field((200, 300)), Georef(NORTH_UP, UTM32N))
    return (tmp_path / "valid.tif").read_bytes()


BAD_FILES = {
    "notes.png": (lambda tmp: b"lane 1: start at the north headland\n", "not an image: no PNG, TIFF or JPEG"),
    "empty.png": (lambda tmp: b"", r"empty file \(0 bytes\)"),
    "half.png": (
        lambda tmp: _valid_png(tmp)[: len(_valid_png(tmp)) // 2],
        r"truncated PNG: no end chunk \(IEND\)",
    ),
    "scrambled.png": (
        lambda tmp: _valid_png(tmp)[:60] + bytes(60) + _valid_png(tmp)[120:],
        "corrupt image: the pixel data cannot be decoded",
    ),
    "bad-header.png": (
        lambda tmp: _valid_png(tmp)[:20] + b"\xff" + _valid_png(tmp)[21:],
        "corrupt PNG: the image header's checksum does not match",
    ),
    "nothing.png": (
        lambda tmp: cv2.imencode(".png", np.full((40, 60), 255, np.uint8))[1].tobytes(),
        "no crop rows: every pixel has the value 255",
    ),
    "half.tif": (
        lambda tmp: _valid_geotiff(tmp)[: len(_valid_geotiff(tmp)) * 2 // 3],
        "truncated TIFF: its pixels run to byte",
    ),
    "half.jpg": (
        lambda tmp: cv2.imencode(".jpg", np.where(_field(), 0, 255).astype(np.uint8))[1].tobytes()[:-300],
        "truncated JPEG: no end-of-image marker",
    ),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_files_are_refused_with_the_file_and_the_reason(tmp_path, name):
    make, reason = BAD_FILES[name]
    path = tmp_path / name
    path.write_bytes(make(tmp_path))
    with pytest.raises(MaskError, match=reason) as err:
        read_mask(path)
    assert isinstance(err.value, ValueError) and err.value.path == path
    assert str(err.value).startswith(str(path))


def test_a_missing_file_and_a_folder_are_refused(tmp_path):
    with pytest.raises(MaskError, match="cannot read the file"):
        read_mask(tmp_path / "gone.png")
    with pytest.raises(MaskError, match="not a file"):
        read_mask(tmp_path)


@pytest.mark.parametrize(
    ("geokeys", "reason"),
    [
        (
            [1024, 0, 1, 2, 2048, 0, 1, 4326],
            r"WGS 84 \(EPSG:4326\) is geographic \(degrees\); the mask must be",
        ),
        ([1024, 0, 1, 1, 3072, 0, 1, 32767], "user-defined"),
        ([1024, 0, 1, 1], "names no CRS"),
    ],
    ids=["wgs84", "user-defined", "no-crs"],
)
def test_geotiff_crs_that_cannot_be_planned_in_is_refused(tmp_path, geokeys, reason):
    path = _geotiff_with_keys(tmp_path / "field.tif", geokeys)
    with pytest.raises(MaskError, match=reason) as err:
        read_mask(path)
    assert "field.tif" in str(err.value)


def test_a_gdal_geotiff_in_wgs84_is_refused_for_planning(tmp_path):
    rasterio = pytest.importorskip("rasterio", reason="rasterio (GDAL) writes the independent GeoTIFF")
    from rasterio.transform import Affine

    path = tmp_path / "wgs84.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=60,
        height=40,
        count=1,
        dtype="uint8",
        crs="EPSG:4326",
        transform=Affine(1e-6, 0, 9.0, 0, -1e-6, 45.0),
    ) as dst:
        dst.write(np.where(_field(), 0, 255).astype(np.uint8), 1)
    with pytest.raises(
        MaskError, match="geographic .degrees.; the mask must be in a projected CRS in metres such as UTM"
    ):
        read_mask(path)


def test_an_lzw_geotiff_needs_imagecodecs(tmp_path):
    rasterio = pytest.importorskip("rasterio", reason="rasterio (GDAL) writes the LZW GeoTIFF")
    from rasterio.transform import Affine

    path = tmp_path / "lzw.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=60,
        height=40,
        count=1,
        dtype="uint8",
        crs=UTM32N,
        transform=Affine(*NORTH_UP),
        compress="lzw",
    ) as dst:
        dst.write(np.where(_field(), 0, 255).astype(np.uint8), 1)
    try:
        import imagecodecs  # noqa: F401
    except ImportError:
        with pytest.raises(MaskError, match="cannot decode the TIFF's LZW pixels.*pip install imagecodecs"):
            read_mask(path)
    else:
        assert np.array_equal(read_mask(path).rows, _field())


def test_a_multi_band_tiff_is_refused(tmp_path):
    tifffile.imwrite(tmp_path / "ortho.tif", np.zeros((40, 60, 3), np.uint8), photometric="rgb")
    with pytest.raises(MaskError, match="3 bands, a mask has one"):
        read_mask(tmp_path / "ortho.tif")


def test_a_world_file_without_prj_is_refused(tmp_path):
    path = _png(tmp_path / "f.png", np.where(_field(), 0, 255).astype(np.uint8))
    write_world_file(tmp_path / "f.pgw", Georef(NORTH_UP, None))
    with pytest.raises(MaskError, match=r"world file f\.pgw has no f\.prj beside it") as err:
        read_mask(path)
    assert str(err.value).startswith(str(path))


def test_a_mask_error_survives_pickling(tmp_path):
    import pickle

    error = pickle.loads(pickle.dumps(MaskError(tmp_path / "f.png", "empty file")))
    assert error.path == tmp_path / "f.png" and error.reason == "empty file"
    assert str(error) == f"{tmp_path / 'f.png'}: empty file"
