"""Against ArduPilot Rover itself (software in the loop, ../shared/sitl/): parameters, mission and fence
upload with read-back, and the bundled example driven in AUTO as it was planned.

Each test starts its own SITL (own instance number and scratch folder, a factory-fresh vehicle) and
stops it with SIGTERM. They skip, saying why, where the binary cannot run.
"""

from pathlib import Path

import numpy as np
import pytest

from headland.edge.georef import GeoTransformer
from headland.edge.labelled import read_waypoints
from headland.edge.mask_io import read_mask
from headland.edge.plan import plan_mask
from headland.mission.autopilot import recommended_params
from headland.mission.items import Command, MissionType
from headland.mission.mavlink.cli import add_upload_arguments, run_upload_command
from headland.mission.mavlink.params import ParamError, read_params, set_params
from headland.mission.mavlink.testing.ardupilot import ArduRoverSitl, connect, unavailable_reason
from headland.mission.mavlink.testing.drive import drive_route, home_pose
from headland.mission.mavlink.upload import upload
from headland.mission.mission_items import fence_items, mission_items
from headland.mission.rover import RoverConfig

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "vineyard.tif"

pytestmark = pytest.mark.skipif(bool(unavailable_reason()), reason=unavailable_reason() or "")


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The bundled example planned from its ground-truth lane ends, with the default rover."""
    xy, labels = read_waypoints(EXAMPLE.parent)["vineyard"]
    out = tmp_path_factory.mktemp("plan") / "vineyard"
    rover = RoverConfig()
    result = plan_mask(EXAMPLE, out, lambda rows: (xy, labels), rover)
    mask = read_mask(EXAMPLE)
    return result, mask.rows, GeoTransformer(mask.georef), rover


def test_parameters_are_set_and_read_back():
    with ArduRoverSitl((44.6227, 8.0296, 240, 0)) as sitl, connect(sitl) as link:
        before = read_params(link, ["WP_RADIUS", "TURN_RADIUS"])
        assert before["WP_RADIUS"].value == 3.0  # the SITL defaults (rover.parm)
        after = set_params(link, {"WP_RADIUS": 0.25, "TURN_RADIUS": 1.5, "ARMING_CHECK": 0})
        assert after["WP_RADIUS"].value == pytest.approx(0.25)
        assert read_params(link, ["TURN_RADIUS"])["TURN_RADIUS"].value == 1.5
        with pytest.raises(ParamError, match="NO_SUCH_PARAM"):
            read_params(link, ["WP_SPEED", "NO_SUCH_PARAM"], timeout=1.0)
        with pytest.raises(ParamError, match="ARMING_CHECK"):  # an integer parameter given a fraction
            set_params(link, {"ARMING_CHECK": 0.5}, timeout=1.0)


def test_mission_and_fence_upload_and_read_back(example):
    result, _, geo, rover = example
    route = result.route
    mission = mission_items(route, geo.pixel_to_lonlat, rover)
    fence = fence_items(geo.pixel_to_lonlat(route.fence_px))
    with ArduRoverSitl(home_pose(route, geo.pixel_to_lonlat)) as sitl:
        done = upload(sitl.connection, mission, fence, heartbeat_timeout=30.0, no_space_grace=15.0)
    assert done.ok, done.message
    back = done.read_back(MissionType.MISSION)
    assert len(back) == len(mission) > 300
    waypoints = [(it.lat, it.lon) for it in back[1:] if it.command == Command.NAV_WAYPOINT]
    sent = [(it.lat, it.lon) for it in mission[1:] if it.command == Command.NAV_WAYPOINT]
    assert np.abs(np.subtract(waypoints, sent)).max() < 1.5e-7  # int32 degrees * 1e7: about 1 cm
    assert len(done.read_back(MissionType.FENCE)) == len(fence) >= 3


def test_upload_command_sets_the_rover_files_autopilot_table(example, tmp_path, capsys):
    import argparse

    result, _, _, _ = example
    rover_file = tmp_path / "rover.toml"
    rover_file.write_text("[rover]\nwidth_m = 1.0\n\n[autopilot]\nWP_RADIUS = 0.4\nTURN_RADIUS = 1.5\n")
    with ArduRoverSitl((44.6227, 8.0296, 240, 0)) as sitl:
        parser = argparse.ArgumentParser()
        add_upload_arguments(parser)
        args = parser.parse_args(
            [str(result.out_dir), "--to", sitl.connection, "--fence", "--rover", str(rover_file),
             "--heartbeat-timeout", "30", "--no-space-grace", "15"]
        )  # fmt: skip
        assert run_upload_command(args) == 0
        with connect(sitl) as link:
            values = read_params(link, ["WP_RADIUS", "TURN_RADIUS"])
    assert values["WP_RADIUS"].value == pytest.approx(0.4) and values["TURN_RADIUS"].value == 1.5
    out = capsys.readouterr()
    assert "WP_RADIUS 3 -> 0.4" in out.out
    # What the table left at the SITL defaults is named; what it set fits.
    assert "warning: PSC_POS_P 0.2" in out.err and "FENCE_ENABLE 0" in out.err
    assert "WP_RADIUS" not in out.err and "TURN_RADIUS" not in out.err


def test_the_example_is_driven_in_auto_as_planned(example):
    """The must-show of issue 13: with the default rover and the parameters it needs, every lane is
    driven, the lanes within 0.25 m (p95), and the rover's centre never within half its width of a row."""
    result, rows, geo, rover = example
    drive = drive_route(
        result.route, rows, geo.pixel_to_lonlat, geo.lonlat_to_pixel, rover, recommended_params(rover),
        speedup=20.0, timeout_wall=480.0,  # lockstep simulation: a faster clock, the same physics
    )  # fmt: skip
    assert drive.drive.complete, drive.drive.texts[-5:]
    score = drive.score
    assert score.lanes_driven == sorted(score.lane_share), score.lane_share
    _, lane_p95, _ = score.figures("lane")
    assert lane_p95 <= 0.25
    assert score.row_distance_m >= rover.width_m / 2
    for kind in ("entry", "exit", "turn"):
        _, p95, _ = score.figures(kind)
        assert p95 <= 0.5, (kind, p95)
