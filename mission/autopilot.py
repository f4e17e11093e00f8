"""What a planned mission needs from ArduPilot Rover's parameters: the misfits to warn about.

The planner draws turns of the rover's turning radius between lanes a few tens of centimetres wider
than the rover; the autopilot only drives them if its own limits allow that path. Each rule names
the parameter, what it does to the drive, and the value that fits (measured in ArduPilot Rover SITL
4.7 with bench/drive.py; see the README's parameter section).
"""

from __future__ import annotations

from collections.abc import Mapping

from headland.mission.rover import RoverConfig

GRAVITY = 9.80665
# Parameters the rules below read (FENCE_ENABLE only when a fence was uploaded).
WATCHED = ("WP_RADIUS", "WP_SPEED", "WP_ACCEL", "ATC_ACCEL_MAX", "ATC_TURN_MAX_G", "TURN_RADIUS")
MAX_WP_RADIUS_M = 0.5  # larger: the autopilot takes a waypoint as reached early and cuts the corner
ACCEL_MARGIN = 2.0  # the path accel limit against the turns' v^2 / r: room to correct as well


def misfits(values: Mapping[str, float], rover: RoverConfig, fence: bool = False) -> list[str]:
    """One line per parameter whose value does not fit a mission planned for ``rover``."""
    notes = []
    turn_accel = rover.turn_speed_m_s**2 / rover.turning_radius_m
    if "WP_RADIUS" in values and values["WP_RADIUS"] > MAX_WP_RADIUS_M:
        notes.append(
            f"WP_RADIUS {values['WP_RADIUS']:g} m: waypoints count as reached that far off, corners are cut; "
            f"use at most {MAX_WP_RADIUS_M:g} m"
        )
    if "WP_SPEED" in values and values["WP_SPEED"] > max(rover.lane_speed_m_s, rover.turn_speed_m_s):
        notes.append(
            f"WP_SPEED {values['WP_SPEED']:g} m/s: a mission resumed past its speed items drives that fast; "
            f"use the lane speed, {rover.lane_speed_m_s:g} m/s"
        )
    accel = values.get("WP_ACCEL") or values.get("ATC_ACCEL_MAX")  # WP_ACCEL 0: ATC_ACCEL_MAX applies
    if accel is not None and accel < ACCEL_MARGIN * turn_accel:
        notes.append(
            f"WP_ACCEL {accel:g} m/s^2 (0: ATC_ACCEL_MAX): the turns need {turn_accel:.2f} m/s^2 at "
            f"{rover.turn_speed_m_s:g} m/s on {rover.turning_radius_m:g} m, the path is rounded off wider; "
            f"use at least {ACCEL_MARGIN * turn_accel:.1f}"
        )
    if "ATC_TURN_MAX_G" in values and values["ATC_TURN_MAX_G"] * GRAVITY < ACCEL_MARGIN * turn_accel:
        notes.append(
            f"ATC_TURN_MAX_G {values['ATC_TURN_MAX_G']:g}: the turns need {turn_accel / GRAVITY:.2f} g; "
            f"use at least {ACCEL_MARGIN * turn_accel / GRAVITY:.2f}"
        )
    if "TURN_RADIUS" in values and values["TURN_RADIUS"] > rover.turning_radius_m:
        notes.append(
            f"TURN_RADIUS {values['TURN_RADIUS']:g} m: wider than the planned turns' "
            f"{rover.turning_radius_m:g} m"
        )
    if fence and values.get("FENCE_ENABLE", 1) == 0:
        notes.append("FENCE_ENABLE 0: the fence is stored but not enforced")
    return notes
