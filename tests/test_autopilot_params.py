"""What the plan needs from the autopilot's parameters: the [autopilot] table and the misfit warnings."""

from pathlib import Path

import pytest

from headland.mission.autopilot import misfits, recommended_params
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
