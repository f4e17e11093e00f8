"""What the plan needs from the autopilot's parameters: the [autopilot] table and the misfit warnings."""

from pathlib import Path

import numpy as np
import pytest

from headland.edge.georef import GeoTransformer
from headland.edge.labelled import read_waypoints
from headland.edge.mask_io import read_mask
from headland.edge.plan import plan_mask
from headland.mission.autopilot import misfits, recommended_params
from headland.mission.items import Command
from headland.mission.mission_items import MIN_WAYPOINT_SPACING_M, mission_items
from headland.mission.rover import RoverConfig, load_autopilot_params, load_rover_config

EXAMPLE_ROVER = Path(__file__).resolve().parents[1] / "examples" / "rover.toml"
SITL_DEFAULTS = {  # ArduPilot Rover SITL 4.7 with its autotest rover.parm
    "PSC_POS_P": 0.2, "WP_ACCEL": 0.0, "ATC_ACCEL_MAX": 1.0, "WP_JERK": 0.0, "WP_RADIUS": 3.0,
    "WP_SPEED": 5.0, "ATC_TURN_MAX_G": 0.6, "TURN_RADIUS": 0.9,
}  # fmt: skip


def test_the_example_rover_file_is_the_default_rover_with_the_values_it_needs():
    rover = load_rover_config(EXAMPLE_ROVER)
    assert rover == RoverConfig()
    assert load_autopilot_params(EXAMPLE_ROVER) == recommended_params(rover)


def test_the_recommended_values_fit_and_the_sitl_defaults_do_not():
    rover = RoverConfig()
    assert misfits(recommended_params(rover), rover) == []
    notes = misfits(SITL_DEFAULTS, rover)
    named = {note.split()[0] for note in notes}
    assert named == {"PSC_POS_P", "WP_ACCEL", "WP_JERK", "WP_RADIUS", "WP_SPEED"}
    assert any("ATC_ACCEL_MAX" in note and "use 3" in note for note in notes)


def test_a_faster_tighter_rover_needs_more_acceleration():
    rover = RoverConfig(turning_radius_m=1.0, turn_speed_m_s=2.0)
    assert recommended_params(rover)["WP_ACCEL"] == pytest.approx(8.0)  # twice 2^2 / 1
    assert [n.split()[0] for n in misfits({"WP_ACCEL": 3.0, "ATC_TURN_MAX_G": 0.6}, rover)] == [
        "WP_ACCEL",
        "ATC_TURN_MAX_G",
    ]
    assert misfits({"TURN_RADIUS": 1.5}, rover)[0].startswith("TURN_RADIUS 1.5 m: wider")
    assert misfits({"FENCE_ENABLE": 0}, rover, fence=True) == [
        "FENCE_ENABLE 0: the fence is stored but not enforced"
    ]


def test_autopilot_table_errors_name_the_key(tmp_path):
    path = tmp_path / "rover.toml"
    path.write_text('[rover]\nwidth_m = 0.8\n[autopilot]\nWP_RADIUS = "small"\n')
    with pytest.raises(ValueError, match="WP_RADIUS must be a number"):
        load_autopilot_params(path)
    path.write_text("[autopilot]\nwp_radius = 0.5\n")
    with pytest.raises(ValueError, match="not an autopilot parameter name"):
        load_autopilot_params(path)
    assert load_rover_config(path) == RoverConfig()  # the [autopilot] table is not a rover setting
    assert load_autopilot_params(None) == {}


def test_waypoints_are_never_closer_than_the_autopilot_can_follow(tmp_path):
    """Turns traced every 0.5 m become waypoints at least MIN_WAYPOINT_SPACING_M apart; lane ends stay."""
    example = EXAMPLE_ROVER.parent / "vineyard.tif"
    xy, labels = read_waypoints(example.parent)["vineyard"]
    rover = RoverConfig(turn_step_m=0.5)
    result = plan_mask(example, tmp_path / "plan", lambda rows: (xy, labels), rover)
    to_lonlat = GeoTransformer(read_mask(example).georef).pixel_to_lonlat
    items = mission_items(result.route, to_lonlat, rover)
    lonlat = np.array([(it.lon, it.lat) for it in items[2:] if it.command == Command.NAV_WAYPOINT])
    metres = lonlat * [111_320 * np.cos(np.radians(lonlat[0, 1])), 110_950]
    assert np.linalg.norm(np.diff(metres, axis=0), axis=1).min() >= MIN_WAYPOINT_SPACING_M * 0.99
    for leg in result.route.legs:
        if leg.kind == "lane":  # where the implement switches: exactly where the plan has it
            for end in to_lonlat(leg.points_px[[0, -1]]):
                assert np.abs(lonlat - end).sum(axis=1).min() < 1e-9
