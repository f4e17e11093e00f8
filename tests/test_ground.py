"""Ground metres: any CRS -> pixels square on the ground, their size, the field's UTM zone."""

import math

import numpy as np
import pytest
from pyproj import Geod, Transformer

from headland.edge.georef import Georef, GeorefError, GeoTransformer
from headland.edge.ground import on_the_ground, utm_zone

LON, LAT = 7.95, 44.62  # Barolo, as the bundled example
LIMIT = 10_000_000
GEOD = Geod(ellps="WGS84")


def _rows(shape=(80, 120)) -> np.ndarray:
    rows = np.zeros(shape, bool)
    rows[:, 5::12] = True
    return rows


def _at_barolo(crs: str, pixel: float) -> Georef:
    """A north-up grid in ``crs`` whose upper-left corner is at Barolo, square ``pixel`` in its units."""
    x, y = Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(LON, LAT)
    return Georef((pixel, 0.0, x, 0.0, -pixel, y), crs)


def _ground_step_m(georef: Georef, step: tuple[float, float]) -> float:
    """The geodesic length of one pixel step from the middle of the grid (pyproj's ellipsoid)."""
    lonlat = GeoTransformer(georef).pixel_to_lonlat([[40, 40], [40 + step[0], 40 + step[1]]])
    return GEOD.inv(*lonlat[0], *lonlat[1])[2]


@pytest.mark.parametrize(
    ("lon", "lat", "epsg"),
    [
        (7.95, 44.62, 32632),
        (-58.4, -34.6, 32721),
        (179.9, 0.0, 32660),
        (-180.0, 0.0, 32601),
        (180.0, 1.0, 32601),
    ],
)
def test_the_utm_zone_of_a_point(lon, lat, epsg):
    assert utm_zone(lon, lat).to_epsg() == epsg


def test_a_utm_mask_is_planned_as_it_is():
    georef = _at_barolo("EPSG:32632", 0.05)
    ground = on_the_ground(_rows(), georef, LIMIT)
    assert ground.rows is not None and np.array_equal(ground.rows, _rows()) and ground.georef == georef
    assert ground.m_per_px == pytest.approx(0.05, rel=1e-9) and ground.planned_in == "EPSG:32632"
    assert ground.fit_residual_m < 1e-6 and ground.resampled_from is None


def test_web_mercator_metres_become_ground_metres_without_resampling():
    georef = _at_barolo("EPSG:3857", 0.1)  # 0.1 Web Mercator metres: about 7 cm on the ground
    ground = on_the_ground(_rows(), georef, LIMIT)
    assert ground.resampled_from is None and np.array_equal(ground.rows, _rows())
    assert ground.m_per_px == pytest.approx(0.1 * math.cos(math.radians(LAT)), rel=0.005)
    along_row, along_column = _ground_step_m(georef, (1, 0)), _ground_step_m(georef, (0, 1))
    # UTM metres are ground metres to 0.1 % (the zone's scale), Web Mercator's are 40 % off here.
    assert ground.m_per_px == pytest.approx((along_row + along_column) / 2, rel=0.002)
    assert ground.planned_in == "EPSG:32632" and ground.fit_residual_m < 0.001


def test_degrees_are_resampled_to_square_ground_pixels_where_the_file_put_them():
    georef = _at_barolo("EPSG:4326", 1e-6)  # 7.9 cm east-west, 11.1 cm north-south
    rows = np.zeros((60, 90), bool)
    rows[20, 30] = rows[45, 70] = True  # two dots to find again
    ground = on_the_ground(rows, georef, LIMIT)
    assert ground.resampled_from == (90, 60) and ground.planned_in == "EPSG:32632"
    assert ground.m_per_px == pytest.approx(_ground_step_m(georef, (1, 0)), rel=0.002)
    # Square on the ground now, and as fine as the finest step: about 1.4 new rows per old row.
    new = ground.georef
    assert _ground_step_m(new, (1, 0)) == pytest.approx(_ground_step_m(new, (0, 1)), rel=0.002)
    assert ground.rows.shape[0] == pytest.approx(60 / math.cos(math.radians(LAT)), abs=2)
    # Each dot lies where it lay: GNSS coordinates come from the file's CRS through the resampling.
    old_lonlat = GeoTransformer(georef).pixel_to_lonlat([[30, 20], [70, 45]])
    new_geo = GeoTransformer(new)
    for dot, lonlat in zip(_blobs(ground.rows), old_lonlat, strict=True):
        found = new_geo.pixel_to_lonlat(dot).mean(axis=0)
        assert GEOD.inv(*lonlat, *found)[2] < 0.04  # half of the finest pixel step


def _blobs(rows: np.ndarray) -> list[np.ndarray]:
    """(x, y) pixels of each of the two dots, the upper one first."""
    ys, xs = np.nonzero(rows)
    upper = ys < np.median(ys) if len(set(ys)) > 1 else np.ones(len(ys), bool)
    return [np.column_stack([xs[m], ys[m]]) for m in (upper, ~upper)]


def test_pixels_that_are_not_square_in_utm_are_resampled_too():
    georef = Georef((0.05, 0.0, 423_000.0, 0.0, -0.04, 4_941_500.0), "EPSG:32632")
    ground = on_the_ground(_rows((40, 60)), georef, LIMIT)
    assert ground.resampled_from == (60, 40) and ground.rows.shape == (40, 75)
    assert ground.m_per_px == pytest.approx(0.04, rel=1e-6)
    # Each new 4 cm column shows the old 5 cm column its centre lies in (off the old columns' edges).
    old_x = (np.arange(75) + 0.5) * 0.04 / 0.05
    clear = np.abs(old_x - np.round(old_x)) > 0.01
    assert np.array_equal(ground.rows[0, clear], _rows((40, 60))[0, np.floor(old_x[clear]).astype(int)])


def test_us_survey_feet_become_metres():
    georef = _at_barolo("EPSG:2263", 0.25)  # New York State Plane, US feet: far from home, still a map
    ground = on_the_ground(_rows(), georef, LIMIT)
    assert ground.resampled_from is None
    assert ground.m_per_px == pytest.approx(0.25 * 1200 / 3937, rel=0.02)  # the zone is not made for Italy
    assert ground.m_per_px == pytest.approx(_ground_step_m(georef, (1, 0)), rel=0.002)


def test_a_gsd_frame_is_metres_already():
    ground = on_the_ground(_rows(), Georef.from_gsd(0.06), LIMIT)
    assert ground.m_per_px == pytest.approx(0.06) and ground.resampled_from is None
    assert ground.planned_in.startswith("local metres") and ground.fit_residual_m == 0.0


def test_a_mask_too_large_for_one_metric_frame_is_refused():
    georef = _at_barolo("EPSG:4326", 0.01)  # 100 x 100 px of 0.01 degrees: 80 x 110 km
    with pytest.raises(GeorefError, match=r"spans 1\d\d\.\d km, too far for one metric frame"):
        on_the_ground(np.zeros((100, 100), bool), georef, LIMIT)


def test_resampling_beyond_the_pixel_limit_is_refused():
    with pytest.raises(
        GeorefError, match=r"made square they would be \d+ x \d+ = [\d,]+, the limit is 6,000"
    ):
        on_the_ground(_rows((60, 90)), _at_barolo("EPSG:4326", 1e-6), 6000)


def test_a_crs_pyproj_cannot_bring_to_the_ground_is_refused():
    # An orthographic view of the Earth from above Barolo: this grid lies beyond the Earth's rim.
    georef = Georef((0.1, 0.0, 1e7, 0.0, -0.1, 1e7), "+proj=ortho +lat_0=44.6 +lon_0=7.9 +ellps=WGS84")
    with pytest.raises(GeorefError, match="cannot bring the mask's CRS .* to ground metres"):
        on_the_ground(_rows(), georef, LIMIT)
