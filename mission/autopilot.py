"""What a planned mission needs from ArduPilot Rover's parameters: the values that fit, and the misfits.

The planner draws turns of the rover's turning radius between lanes a few tens of centimetres wider
than the rover; the autopilot drives them only if its own limits and gains let it hold that path.
Measured in ArduPilot Rover SITL 4.7 on the bundled example with bench/drive.py (README, "Autopilot
parameters"): the autotest defaults put the rover 0.4 m off the route after every turn and within
9 cm of a row; these values keep it within 0.25 m of the lanes and 0.5 m clear of every row.
"""

from __future__ import annotations

from collections.abc import Mapping

from headland.mission.rover import RoverConfig

GRAVITY = 9.80665
# Parameters the rules below read (FENCE_ENABLE only when a fence was uploaded).
WATCHED = (
    "PSC_POS_P", "WP_ACCEL", "ATC_ACCEL_MAX", "WP_JERK", "WP_RADIUS", "WP_SPEED", "ATC_TURN_MAX_G",
    "TURN_RADIUS",
)  # fmt: skip
# Position gain (m/s of correction per m off the path). The default 0.2 leaves the rover trailing
# 0.1 m beside a straight lane and 0.4 m outside a turn; 2 brings both under 0.1 m (median).
POS_P = 2.0
MIN_POS_P = 1.0
# The path's acceleration and jerk limits (S-curves): the turns need v^2 / r, twice that leaves room
# to correct. With the defaults (WP_ACCEL 0 = ATC_ACCEL_MAX 1 m/s^2, WP_JERK 0 = 1 m/s^3) the turns'
# cross-track p95 was 0.36 m at PSC_POS_P 2, with 3 and 10 it was 0.23 m.
ACCEL_MARGIN = 2.0
MIN_WP_ACCEL = 3.0
WP_JERK = 10.0
# "When the vehicle turns toward the next waypoint" (ArduPilot's parameter docs): what cuts corners
# on Rover before 4.2 (L1 navigation). 4.7's S-curves drove the same track with 3 and with 0.5.
MAX_WP_RADIUS_M = 0.5


def _turn_accel(rover: RoverConfig) -> float:
    return rover.turn_speed_m_s**2 / rover.turning_radius_m


def recommended_params(rover: RoverConfig) -> dict[str, float]:
    """The parameter values that fit missions planned for ``rover`` (an [autopilot] table)."""
    return {
        "PSC_POS_P": POS_P,
        "WP_ACCEL": max(MIN_WP_ACCEL, ACCEL_MARGIN * _turn_accel(rover)),
        "WP_JERK": WP_JERK,
        "WP_RADIUS": MAX_WP_RADIUS_M,
        # The speed before the mission's first DO_CHANGE_SPEED, and after a restart part-way.
        "WP_SPEED": rover.lane_speed_m_s,
        "TURN_RADIUS": rover.turning_radius_m,
    }


def misfits(values: Mapping[str, float], rover: RoverConfig, fence: bool = False) -> list[str]:
    """One line per parameter in ``values`` whose value does not fit a mission planned for ``rover``."""
    notes = []
    turn_accel = _turn_accel(rover)
    if values.get("PSC_POS_P", MIN_POS_P) < MIN_POS_P:
        notes.append(
            f"PSC_POS_P {values['PSC_POS_P']:g}: the rover trails the path (at 0.2 by 0.4 m in the "
            f"turns); use {POS_P:g}"
        )
    accel = values.get("WP_ACCEL") or values.get("ATC_ACCEL_MAX")  # WP_ACCEL 0: ATC_ACCEL_MAX applies
    need = max(MIN_WP_ACCEL, ACCEL_MARGIN * turn_accel)
    if accel is not None and accel < need:
        which = f"{accel:g} m/s^2" if values.get("WP_ACCEL") else f"0 (ATC_ACCEL_MAX {accel:g} m/s^2 applies)"
        notes.append(
            f"WP_ACCEL {which}: the turns need {turn_accel:.2f} m/s^2 at {rover.turn_speed_m_s:g} m/s on "
            f"{rover.turning_radius_m:g} m and the path is rounded off wider; use {need:g}"
        )
    jerk = values.get("WP_JERK")
    if jerk is not None and jerk < WP_JERK:
        what = "0 (WP_ACCEL per second)" if jerk == 0 else f"{jerk:g} m/s^3"
        notes.append(f"WP_JERK {what}: the path is rounded off wider in the turns; use {WP_JERK:g}")
    if values.get("WP_RADIUS", 0) > MAX_WP_RADIUS_M:
        notes.append(
            f"WP_RADIUS {values['WP_RADIUS']:g} m: an autopilot that turns toward the next waypoint "
            f"this far before it cuts the corners; use {MAX_WP_RADIUS_M:g} m"
        )
    if values.get("WP_SPEED", 0) > max(rover.lane_speed_m_s, rover.turn_speed_m_s):
        notes.append(
            f"WP_SPEED {values['WP_SPEED']:g} m/s: a mission restarted past its speed items drives that "
            f"fast; use the lane speed, {rover.lane_speed_m_s:g} m/s"
        )
    if values.get("ATC_TURN_MAX_G", 1.0) * GRAVITY < ACCEL_MARGIN * turn_accel:
        notes.append(
            f"ATC_TURN_MAX_G {values['ATC_TURN_MAX_G']:g}: the turns need {turn_accel / GRAVITY:.2f} g; "
            f"use at least {ACCEL_MARGIN * turn_accel / GRAVITY:.2f}"
        )
    if values.get("TURN_RADIUS", 0) > rover.turning_radius_m:
        notes.append(
            f"TURN_RADIUS {values['TURN_RADIUS']:g} m: wider than the planned turns' "
            f"{rover.turning_radius_m:g} m"
        )
    if fence and values.get("FENCE_ENABLE", 1) == 0:
        notes.append("FENCE_ENABLE 0: the fence is stored but not enforced")
    return notes
