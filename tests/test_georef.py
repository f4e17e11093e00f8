"""Georeference: the pixel-centre convention, pixel <-> map <-> WGS84, and agreement with GDAL.

rasterio (GDAL) is the independent reference: it writes the GeoTIFFs and world files our reader
reads, and reads the GeoTIFFs our writer writes. The tests that need it skip when it is missing.
"""

import json

import cv2
import numpy as np
import pytest

from headland.edge.georef import (
    Georef,
    GeorefError,
    GeoTransformer,
    map_to_pixel,
    pixel_to_map,
    read_sidecar,
    read_world_file,
    write_geotiff,
    write_sidecar,
    write_world_file,
)
from headland.edge.mask_io import read_mask

UTM32N = "EPSG:32632"
NORTH_UP = (0.05, 0.0, 500_000.0, 0.0, -0.05, 5_000_000.0)
SHAPE = (40, 60)  # rows, cols


def _rotated(degrees: float) -> tuple[float, ...]:
    """An affine turned by ``degrees`` (a survey flown along the rows, not north), pixels 5 x 4 cm.

    Unequal sides keep b and d apart, so that swapping them can't go unnoticed.
    """
    cos, sin = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    along_row_m, along_column_m = 0.05, 0.04
    affine = (
        along_row_m * cos,
        along_column_m * sin,
        512_345.6,
        along_row_m * sin,
        -along_column_m * cos,
        5_012_345.6,
    )
    return tuple(float(v) for v in affine)


def _field() -> np.ndarray:
    rows = np.zeros(SHAPE, bool)
    rows[:, 5::12] = True  # one-pixel rows, 12 px apart
    return rows


def _pixel_centres() -> np.ndarray:
    cols, rows = np.meshgrid(np.arange(0, SHAPE[1], 7), np.arange(0, SHAPE[0], 5))
    return np.column_stack([cols.ravel(), rows.ravel()]).astype(float)


def test_integer_pixel_coordinates_are_pixel_centres():
    georef = Georef(NORTH_UP, UTM32N)
    got = pixel_to_map(georef, [[0, 0], [2, 1], [-0.5, -0.5]])
    assert np.allclose(
        got, [[500_000.025, 4_999_999.975], [500_000.125, 4_999_999.925], [500_000, 5_000_000]]
    )
    assert np.allclose(map_to_pixel(georef, got), [[0, 0], [2, 1], [-0.5, -0.5]])
    assert georef.pixel_size == pytest.approx(0.05) and not georef.is_rotated
    assert georef.crs.to_epsg() == 32632


def test_rotated_affine_round_trips_and_keeps_its_pixel_size():
    georef = Georef(_rotated(30.0), UTM32N)
    xy = _pixel_centres()
    assert georef.is_rotated and georef.pixel_size == pytest.approx(0.045)
    assert np.abs(map_to_pixel(georef, pixel_to_map(georef, xy)) - xy).max() < 1e-6
    step = np.diff(pixel_to_map(georef, [[0, 0], [1, 0]]), axis=0)[0]
    assert np.degrees(np.arctan2(step[1], step[0])) == pytest.approx(30.0)


@pytest.mark.parametrize(
    ("crs", "kind"),
    [("EPSG:4326", "geographic"), ("EPSG:2263", "projected"), ("EPSG:3857", "projected")],
    ids=["degrees", "us-feet", "web-mercator"],
)
def test_any_map_crs_is_a_georeference(crs, kind):
    # Planning needs ground metres; headland.edge.ground brings these there (test_ground.py).
    georef = Georef(NORTH_UP, crs)
    assert getattr(georef.crs, f"is_{kind}") and georef.crs.to_epsg() == int(crs.split(":")[1])


@pytest.mark.parametrize(
    "crs",
    [
        "EPSG:4978",
        'ENGCRS["site grid",EDATUM["site"],CS[Cartesian,2],'
        'AXIS["x",east,LENGTHUNIT["metre",1]],AXIS["y",north,LENGTHUNIT["metre",1]]]',
    ],
    ids=["geocentric", "local"],
)
def test_a_crs_that_is_not_a_map_crs_is_refused(crs):
    with pytest.raises(GeorefError, match="is not a map CRS .neither projected nor geographic"):
        Georef(NORTH_UP, crs)


def test_a_compound_crs_gives_its_horizontal_part():
    assert Georef(NORTH_UP, "EPSG:32632+5773").crs.to_epsg() == 32632


def test_malformed_affines_and_crs_are_refused():
    with pytest.raises(GeorefError, match="zero pixel area"):
        Georef((0.05, 0.05, 0, 0.05, 0.05, 0), UTM32N)
    with pytest.raises(GeorefError, match="six finite numbers"):
        Georef((0.05, 0, 0, 0, -0.05), UTM32N)
    with pytest.raises(GeorefError, match="not a coordinate reference system"):
        Georef(NORTH_UP, "EPSG:99999999")


def test_a_mask_planned_from_its_gsd_has_metres_but_no_gnss():
    georef = Georef.from_gsd(0.04)
    assert georef.crs is None and georef.pixel_size == pytest.approx(0.04)
    assert np.allclose(
        pixel_to_map(georef, [[0, 0], [10, 0], [0, 10]]), [[0.02, -0.02], [0.42, -0.02], [0.02, -0.42]]
    )
    with pytest.raises(GeorefError, match="no map CRS"):
        GeoTransformer(georef)
    with pytest.raises(GeorefError, match="positive number of metres"):
        Georef.from_gsd(0.0)


def test_world_file_and_sidecar_round_trip(tmp_path):
    georef = Georef(_rotated(-12.0), UTM32N)
    write_world_file(tmp_path / "f.pgw", georef)
    write_sidecar(tmp_path / "f.json", georef)
    assert (tmp_path / "f.prj").read_text().startswith("PROJCS[")
    for back in (read_world_file(tmp_path / "f.pgw"), read_sidecar(tmp_path / "f.json")):
        assert np.allclose(back.affine, georef.affine, rtol=0, atol=1e-9) and back.crs == georef.crs


def test_malformed_world_files_and_sidecars_say_what_is_wrong(tmp_path):
    (tmp_path / "a.pgw").write_text("0.05\n0\n0\n-0.05\n500000\n")
    with pytest.raises(GeorefError, match=r"a\.pgw is malformed: expected six numbers"):
        read_world_file(tmp_path / "a.pgw")
    (tmp_path / "b.pgw").write_text("0.05\n0\n0\n-0.05\n500000\n5000000\n")
    with pytest.raises(GeorefError, match=r"no b\.prj beside it, so the map CRS is unknown"):
        read_world_file(tmp_path / "b.pgw")
    (tmp_path / "c.json").write_text('{"affine": [0.05, 0, 500000, 0, -0.05, 5000000]}')
    with pytest.raises(GeorefError, match=r"c\.json has no 'crs'"):
        read_sidecar(tmp_path / "c.json")
    (tmp_path / "d.json").write_text('{"crs": "EPSG:32632", "affine": [0.05, 0, 500000]}')
    with pytest.raises(GeorefError, match="'affine' must be six numbers"):
        read_sidecar(tmp_path / "d.json")


# --- against rasterio / GDAL -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rasterio():
    return pytest.importorskip("rasterio", reason="rasterio (GDAL) is the independent GeoTIFF reference")


def _gdal_geotiff(rasterio, path, affine, **options):
    from rasterio.transform import Affine

    profile = dict(driver="GTiff", width=SHAPE[1], height=SHAPE[0], count=1, dtype="uint8", crs=UTM32N)
    with rasterio.open(path, "w", transform=Affine(*affine), **profile, **options) as dst:
        dst.write(np.where(_field(), 0, 255).astype(np.uint8), 1)
    return path


def _gdal_centres(rasterio, path) -> np.ndarray:
    xy = _pixel_centres()
    with rasterio.open(path) as src:
        x, y = src.xy(xy[:, 1].astype(int), xy[:, 0].astype(int))  # (row, col), pixel centres
    return np.column_stack([x, y])


@pytest.mark.parametrize("affine", [NORTH_UP, _rotated(33.0)], ids=["north-up", "rotated"])
def test_gdal_geotiff_gives_gdals_pixel_centres_and_wgs84_round_trips(rasterio, tmp_path, affine):
    from rasterio.warp import transform as gdal_transform

    path = _gdal_geotiff(rasterio, tmp_path / "field.tif", affine)
    mask = read_mask(path)
    assert np.array_equal(mask.rows, _field()) and mask.georef.crs.to_epsg() == 32632
    assert mask.georef.is_rotated == (affine != NORTH_UP)
    xy = _pixel_centres()
    map_xy = pixel_to_map(mask.georef, xy)
    assert np.abs(map_xy - _gdal_centres(rasterio, path)).max() < 1e-3  # 1 mm

    geo = GeoTransformer(mask.georef)
    lonlat = geo.pixel_to_lonlat(xy)
    lon, lat = gdal_transform(UTM32N, "EPSG:4326", map_xy[:, 0], map_xy[:, 1])
    assert np.abs(lonlat - np.column_stack([lon, lat])).max() < 1e-9  # degrees: about 0.1 mm
    back_m = np.abs(geo.lonlat_to_pixel(lonlat) - xy).max() * mask.georef.pixel_size
    assert back_m < 0.01
    assert np.abs(geo.lonlat_to_map(geo.map_to_lonlat(map_xy)) - map_xy).max() < 0.01


def test_pixel_is_point_geotiff_is_moved_to_the_corner_as_gdal_does(rasterio, tmp_path):
    from rasterio.transform import Affine

    path = tmp_path / "point.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=SHAPE[1],
        height=SHAPE[0],
        count=1,
        dtype="uint8",
        crs=UTM32N,
        transform=Affine(*NORTH_UP),
    ) as dst:
        dst.update_tags(AREA_OR_POINT="Point")
        dst.write(np.where(_field(), 0, 255).astype(np.uint8), 1)
    with rasterio.open(path) as src:
        assert src.tags()["AREA_OR_POINT"] == "Point"  # the case under test
    georef = read_mask(path).georef
    assert np.abs(pixel_to_map(georef, _pixel_centres()) - _gdal_centres(rasterio, path)).max() < 1e-3


@pytest.mark.parametrize("affine", [NORTH_UP, _rotated(-21.0)], ids=["north-up", "rotated"])
def test_world_file_prj_and_sidecar_agree_with_the_geotiff(rasterio, tmp_path, affine):
    import rasterio.shutil

    tif = _gdal_geotiff(rasterio, tmp_path / "field.tif", affine)
    expected = _gdal_centres(rasterio, tif)
    # GDAL writes the PNG and its world file; the .prj is the CRS as GDAL's WKT.
    rasterio.shutil.copy(tif, tmp_path / "gdal.png", driver="PNG", WORLDFILE="YES")
    (tmp_path / "gdal.png.aux.xml").unlink()
    with rasterio.open(tif) as src:
        (tmp_path / "gdal.prj").write_text(src.crs.to_wkt())
    cv2.imwrite(str(tmp_path / "side.png"), np.where(_field(), 0, 255).astype(np.uint8))
    (tmp_path / "side.geo.json").write_text(json.dumps({"crs": "EPSG:32632", "affine": list(affine)}))
    for name in ("gdal.png", "side.png"):
        mask = read_mask(tmp_path / name)
        assert np.array_equal(mask.rows, _field()) and mask.georef.crs.to_epsg() == 32632
        assert np.abs(pixel_to_map(mask.georef, _pixel_centres()) - expected).max() < 1e-3


def test_our_world_file_is_read_by_gdal(rasterio, tmp_path):
    georef = Georef(_rotated(47.0), UTM32N)
    cv2.imwrite(str(tmp_path / "f.png"), np.where(_field(), 0, 255).astype(np.uint8))
    write_world_file(tmp_path / "f.pgw", georef)
    with rasterio.open(tmp_path / "f.png") as src:
        assert np.allclose(tuple(src.transform)[:6], georef.affine, rtol=0, atol=1e-9)


@pytest.mark.parametrize("affine", [NORTH_UP, _rotated(15.0)], ids=["north-up", "rotated"])
def test_our_geotiff_is_read_by_gdal(rasterio, tmp_path, affine):
    georef = Georef(affine, UTM32N)
    write_geotiff(tmp_path / "ours.tif", _field(), georef)
    with rasterio.open(tmp_path / "ours.tif") as src:
        assert src.crs.to_epsg() == 32632
        assert np.allclose(tuple(src.transform)[:6], affine, rtol=0, atol=1e-9)
        assert src.compression.name == "deflate" and src.tags()["AREA_OR_POINT"] == "Area"
        assert src.dtypes == ("uint8",)
        assert np.array_equal(src.read(1), np.where(_field(), 0, 255))
    back = read_mask(tmp_path / "ours.tif")
    assert np.array_equal(back.rows, _field()) and back.georef == georef and back.polarity == "dark-rows"


def test_write_geotiff_needs_a_crs(tmp_path):
    with pytest.raises(GeorefError, match="written with a map CRS; this georeference has none"):
        write_geotiff(tmp_path / "x.tif", _field(), Georef.from_gsd(0.05))


def test_our_geotiff_keeps_a_crs_without_an_epsg_code(rasterio, tmp_path):
    local_tm = "+proj=tmerc +lat_0=44.6 +lon_0=7.9 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    georef = Georef((0.05, 0.0, 100.0, 0.0, -0.05, 200.0), local_tm)
    write_geotiff(tmp_path / "local.tif", _field(), georef)
    back = read_mask(tmp_path / "local.tif").georef
    assert back.crs.to_epsg() is None and back.crs.equals(georef.crs, ignore_axis_order=True)
