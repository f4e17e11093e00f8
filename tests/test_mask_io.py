"""Reading masks: formats and value types, bands, polarity, limits checked before decoding, and bad
files. TIFFs are written by GDAL (rasterio), as GIS and photogrammetry tools write them."""

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
from rasterio.enums import ColorInterp
from rasterio.transform import Affine

from headland.edge import mask_io
from headland.edge.georef import Georef, write_geotiff, write_world_file
from headland.edge.labelled import read_mask_png, write_mask_png
from headland.edge.mask_io import MaskError, MaskLimits, read_mask

# The test files without georeference are written on purpose.
pytestmark = pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")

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


def _gdal_tiff(path: Path, bands: np.ndarray, interp=None, **profile) -> Path:
    """A TIFF written by GDAL: ``bands`` (count, H, W) or (H, W), with its colour interpretation."""
    bands = bands[None] if bands.ndim == 2 else bands
    count, height, width = bands.shape
    options = dict(driver="GTiff", width=width, height=height, count=count, dtype=bands.dtype.name)
    with rasterio.open(path, "w", **options | profile) as dst:
        dst.write(bands)
        if interp is not None:
            dst.colorinterp = interp
    return path


def _grey(rows: np.ndarray) -> np.ndarray:
    return np.where(rows, 0, 255).astype(np.uint8)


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
    [(np.uint16, 1000, 0), (np.int16, -5, 7), (np.float32, 0.0, 1.0), (np.uint8, 1, 0)],
)
def test_tiff_value_types_split_at_the_midpoint_of_their_range(tmp_path, dtype, row_value, ground_value):
    _gdal_tiff(tmp_path / "f.tif", np.where(_field(), row_value, ground_value).astype(dtype))
    mask = read_mask(tmp_path / "f.tif")
    assert np.array_equal(mask.rows, _field()) and mask.georef is None


def test_a_1_bit_tiff(tmp_path):
    _gdal_tiff(tmp_path / "f.tif", (~_field()).astype(np.uint8), nbits=1, compress="packbits")
    with rasterio.open(tmp_path / "f.tif") as src:
        assert src.tags(1, "IMAGE_STRUCTURE")["NBITS"] == "1"  # the case under test
    assert np.array_equal(read_mask(tmp_path / "f.tif").rows, _field())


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
    values = _grey(_field())
    values[:, :12] = 7  # outside the surveyed area; on its own 7 would count as dark
    mask = read_mask(_gdal_tiff(tmp_path / "f.tif", values, nodata=7))
    assert mask.polarity == "dark-rows"
    assert not mask.rows[:, :12].any() and np.array_equal(mask.rows[:, 12:], _field()[:, 12:])


def test_nan_nodata_in_a_float_mask(tmp_path):
    values = np.where(_field(), 0.0, 1.0).astype(np.float32)
    values[:10] = np.nan
    mask = read_mask(_gdal_tiff(tmp_path / "f.tif", values, nodata=np.nan))
    assert not mask.rows[:10].any() and np.array_equal(mask.rows[10:], _field()[10:])


# --- bands: grey, grey as RGB(A), grey + alpha; an orthophoto is refused ---------------------------


def _transparent_left(alpha_value: int = 0) -> np.ndarray:
    alpha = np.full(_field().shape, 255, np.uint8)
    alpha[:, :12] = alpha_value
    return alpha


def test_grey_plus_alpha_transparent_pixels_are_not_field(tmp_path):
    grey = _grey(_field())
    grey[:, :12] = 0  # under the transparent part: whatever the tool left there, dark here
    interp = [ColorInterp.gray, ColorInterp.alpha]
    path = _gdal_tiff(tmp_path / "f.tif", np.stack([grey, _transparent_left()]), interp, alpha="YES")
    mask = read_mask(path)
    assert mask.polarity == "dark-rows"
    assert not mask.rows[:, :12].any() and np.array_equal(mask.rows[:, 12:], _field()[:, 12:])


@pytest.mark.parametrize("alpha", [False, True], ids=["rgb", "rgba"])
def test_grey_saved_as_rgb_or_rgba_reads_as_grey(tmp_path, alpha):
    grey = _grey(_field())
    bands, interp = [grey] * 3, [ColorInterp.red, ColorInterp.green, ColorInterp.blue]
    if alpha:
        bands, interp = [*bands, _transparent_left(alpha_value=60)], [*interp, ColorInterp.alpha]
    extra = {"alpha": "YES"} if alpha else {}
    path = _gdal_tiff(tmp_path / "f.tif", np.stack(bands), interp, photometric="RGB", **extra)
    mask = read_mask(path)
    expected = _field() & (_transparent_left(60) >= 128 if alpha else True)
    assert np.array_equal(mask.rows, expected)


def test_grey_in_a_colour_jpeg_and_png_reads_as_grey(tmp_path):
    grey = _grey(_field((96, 120)))
    cv2.imwrite(str(tmp_path / "f.jpg"), cv2.merge([grey] * 3), [cv2.IMWRITE_JPEG_QUALITY, 80])
    cv2.imwrite(str(tmp_path / "f.png"), cv2.merge([grey] * 3 + [np.full_like(grey, 255)]))
    with rasterio.open(tmp_path / "f.jpg") as src:
        assert src.count == 3  # the case under test: YCbCr, three bands that JPEG rounds apart
    assert np.mean(read_mask(tmp_path / "f.jpg").rows == _field((96, 120))) > 0.995
    assert np.array_equal(read_mask(tmp_path / "f.png").rows, _field((96, 120)))


def test_an_orthophoto_is_refused(tmp_path):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (3, 40, 60), dtype=np.uint8)
    path = _gdal_tiff(tmp_path / "ortho.tif", rgb, photometric="RGB")
    with pytest.raises(
        MaskError, match=r"3 bands \(red, green, blue\) that differ in 9\d% of the pixels"
    ) as err:
        read_mask(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_a_mask_coloured_in_two_bands_that_differ_is_refused(tmp_path):
    grey = _grey(_field())
    path = _gdal_tiff(tmp_path / "two.tif", np.stack([grey, 255 - grey]))
    with pytest.raises(MaskError, match=r"2 bands \(gray, undefined\) that differ"):
        read_mask(path)


def test_a_multispectral_image_is_refused_from_its_header(tmp_path, monkeypatch):
    path = _gdal_tiff(tmp_path / "ms.tif", np.zeros((5, 40, 60), np.uint8))
    monkeypatch.setattr(mask_io, "_band", _no_decoding)
    with pytest.raises(MaskError, match="5 bands, a mask has one"):
        read_mask(path)


def test_a_palette_mask_reads_by_its_colours(tmp_path):
    path = _gdal_tiff(tmp_path / "p.tif", _field().astype(np.uint8), photometric="palette")
    with rasterio.open(path, "r+") as dst:
        dst.write_colormap(1, {0: (250, 250, 240, 255), 1: (20, 110, 30, 255)})  # ground cream, rows green
    mask = read_mask(path)
    assert mask.polarity == "dark-rows" and np.array_equal(mask.rows, _field())


def test_a_photo_is_not_a_mask(tmp_path):
    shade = np.add.outer(np.arange(40), np.arange(60)) * 2  # smooth light, like a photo
    with pytest.raises(MaskError, match="not a two-level mask") as err:
        read_mask(_png(tmp_path / "photo.png", shade.astype(np.uint8)), polarity="dark-rows")
    assert "photo.png" in str(err.value)


# --- limits, checked from the header ------------------------------------------------------------------


def _no_decoding(*args):
    raise AssertionError("the pixels were decoded")


def test_a_decompression_bomb_header_is_refused_before_decoding(tmp_path, monkeypatch):
    ihdr = struct.pack(">IIBBBBB", 60_000, 60_000, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 60_001 * 64)  # the start of 3.6 G zero pixels: tiny compressed
    data = b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
    (tmp_path / "bomb.png").write_bytes(data)
    monkeypatch.setattr(mask_io, "_band", _no_decoding)
    with pytest.raises(
        MaskError, match=r"too many pixels: 60000 x 60000 = 3,600,000,000, the limit is"
    ) as err:
        read_mask(tmp_path / "bomb.png")
    assert "bomb.png" in str(err.value)


def test_a_huge_tiled_geotiff_is_refused_before_decoding(tmp_path, monkeypatch):
    # GDAL writes the header of a 40,000 x 40,000 tiled TIFF with no tile written: a few kB.
    profile = dict(driver="GTiff", width=40_000, height=40_000, count=1, dtype="uint8", tiled=True)
    with rasterio.open(tmp_path / "big.tif", "w", **profile, compress="deflate", sparse_ok=True):
        pass
    monkeypatch.setattr(mask_io, "_band", _no_decoding)
    with pytest.raises(MaskError, match=r"too many pixels: 40000 x 40000 = 1,600,000,000"):
        read_mask(tmp_path / "big.tif")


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
        r"corrupt or truncated PNG \(half-written\?\): .*[Ii]nflate",
    ),
    "bad-header.png": (
        lambda tmp: _valid_png(tmp)[:20] + b"\xff" + _valid_png(tmp)[21:],
        r"corrupt or truncated PNG \(half-written\?\): libpng: IHDR: CRC error",
    ),
    "nothing.png": (
        lambda tmp: cv2.imencode(".png", np.full((40, 60), 255, np.uint8))[1].tobytes(),
        "no crop rows: every pixel has the value 255",
    ),
    "half.tif": (
        lambda tmp: _valid_geotiff(tmp)[: len(_valid_geotiff(tmp)) * 2 // 3],
        r"corrupt or truncated TIFF \(half-written\?\): .*Read error at scanline",
    ),
    "header-only.tif": (
        lambda tmp: _valid_geotiff(tmp)[:12],
        r"corrupt or truncated TIFF \(half-written\?\): TIFFReadDirectory",
    ),
    "half.jpg": (
        lambda tmp: cv2.imencode(".jpg", np.where(_field(), 0, 255).astype(np.uint8))[1].tobytes()[:-300],
        r"corrupt or truncated JPEG \(half-written\?\): libjpeg: Premature end of JPEG file",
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
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)
    assert str(err.value).count(path.name) == 1  # GDAL's reason without the name libtiff adds


def test_a_missing_file_and_a_folder_are_refused(tmp_path):
    with pytest.raises(MaskError, match="cannot read the file"):
        read_mask(tmp_path / "gone.png")
    with pytest.raises(MaskError, match="not a file"):
        read_mask(tmp_path)


def test_a_gdal_geotiff_in_wgs84_reads_in_degrees(tmp_path):
    # Planning brings it to ground metres (test_ground.py, test_mask_variants.py).
    transform = Affine(1e-6, 0, 9.0, 0, -1e-6, 45.0)
    mask = read_mask(
        _gdal_tiff(tmp_path / "wgs84.tif", _grey(_field()), crs="EPSG:4326", transform=transform)
    )
    assert mask.georef.crs.to_epsg() == 4326 and mask.georef.affine == tuple(transform)[:6]


def test_a_geotiff_with_a_geotransform_but_no_crs_is_refused(tmp_path):
    path = _gdal_tiff(tmp_path / "field.tif", _grey(_field()), transform=Affine(*NORTH_UP))
    with pytest.raises(MaskError, match="has a geotransform but names no CRS") as err:
        read_mask(path)
    assert str(err.value).startswith(str(path))


def test_a_geotiff_with_ground_control_points_only_is_refused(tmp_path):
    from rasterio.control import GroundControlPoint

    gcps = [
        GroundControlPoint(r, c, 500_000 + c * 0.05, 5_000_000 - r * 0.05)
        for r, c in [(0, 0), (0, 60), (40, 0)]
    ]
    path = _gdal_tiff(tmp_path / "gcp.tif", _grey(_field()), gcps=gcps, crs=UTM32N)
    with pytest.raises(MaskError, match="ground control points or RPCs only.*warp it"):
        read_mask(path)


def test_a_geotiff_in_a_local_frame_is_refused(tmp_path):
    local = 'LOCAL_CS["site grid",UNIT["metre",1],AXIS["X",EAST],AXIS["Y",NORTH]]'
    path = _gdal_tiff(tmp_path / "site.tif", _grey(_field()), crs=local, transform=Affine(*NORTH_UP))
    with pytest.raises(MaskError, match="not a map CRS"):
        read_mask(path)


def test_a_gdal_geotiff_is_read_by_gdal_alone(tmp_path):
    # Beside it: a world file, a .prj and a sidecar saying other things; the GeoTIFF's own tags win,
    # and GDAL picks up nothing beside the mask (an .aux.xml would set nodata here).
    path = _gdal_tiff(tmp_path / "f.tif", _grey(_field()), crs=UTM32N, transform=Affine(*NORTH_UP))
    write_world_file(tmp_path / "f.tfw", Georef((0.1, 0, 0, 0, -0.1, 0), "EPSG:32633"))
    (tmp_path / "f.tif.aux.xml").write_text(
        '<PAMDataset><PAMRasterBand band="1"><NoDataValue>255</NoDataValue></PAMRasterBand></PAMDataset>'
    )
    mask = read_mask(path)
    assert mask.georef == Georef(NORTH_UP, UTM32N) and np.array_equal(mask.rows, _field())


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
