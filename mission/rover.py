"""What the rover can do and how the mission should drive it: read from a TOML file, sane defaults."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from pathlib import Path


@dataclass(frozen=True)
class RoverConfig:
    """Rover and mission settings, metres and m/s.

    ``implement`` switches a sprayer / mower on in the lanes and off in the headlands:
    "none" (default), "servo" (DO_SET_SERVO channel, PWM on / off) or "relay" (DO_SET_RELAY).
    """

    turning_radius_m: float = 1.5
    width_m: float = 1.0  # across the rover, wheels and implement included
    lane_speed_m_s: float = 1.0
    turn_speed_m_s: float = 1.5
    implement: str = "none"
    implement_channel: int = 9
    implement_pwm_on: int = 1900
    implement_pwm_off: int = 1100
    fence_margin_m: float = 5.0  # how far outside the rows and the route the inclusion fence runs
    path_tolerance_m: float = 0.1  # largest gap between the lane path and its simplified vertices
    turn_step_m: float = 1.0  # spacing of the waypoints that trace a turn
    start: str = "home"  # "home" (nearest lane end to home_lat/lon), or a corner: "nw", "ne", "sw", "se"
    home_lat: float | None = None
    home_lon: float | None = None
    altitude_m: float = 0.0  # ignored by a rover; written because the items carry it

    def __post_init__(self):
        if self.turning_radius_m <= 0 or self.width_m <= 0:
            raise ValueError("turning_radius_m and width_m must be positive")
        if min(self.lane_speed_m_s, self.turn_speed_m_s) <= 0:
            raise ValueError("speeds must be positive")
        if self.implement not in ("none", "servo", "relay"):
            raise ValueError(f"implement must be none, servo or relay, not {self.implement!r}")
        if self.start not in ("home", "nw", "ne", "sw", "se"):
            raise ValueError(f"start must be home, nw, ne, sw or se, not {self.start!r}")


def _read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{path}: cannot read the rover configuration ({err})") from None


def load_rover_config(path: Path | None) -> RoverConfig:
    """The ``[rover]`` table of a TOML file (or the whole file); defaults for what it leaves out."""
    if path is None:
        return RoverConfig()
    data = _read_toml(path)
    table = data.get("rover", {k: v for k, v in data.items() if k != "autopilot"})
    known = {f.name for f in fields(RoverConfig)}
    unknown = set(table) - known
    if unknown:
        raise ValueError(f"{path}: unknown rover setting(s): {', '.join(sorted(unknown))}")
    try:
        return RoverConfig(**table)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: {err}") from None


def load_autopilot_params(path: Path | None) -> dict[str, float]:
    """The ``[autopilot]`` table: autopilot parameters by their own names (``WP_RADIUS = 0.5``), which
    ``headland upload`` sets on the vehicle and verifies by reading back. Empty without the table."""
    if path is None:
        return {}
    table = _read_toml(path).get("autopilot", {})
    params = {}
    for name, value in table.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path}: [autopilot] {name} must be a number, not {value!r}")
        if not (name.isascii() and name.isupper() and 0 < len(name) <= 16):
            raise ValueError(f"{path}: [autopilot] {name!r} is not an autopilot parameter name")
        params[name] = float(value)
    return params
