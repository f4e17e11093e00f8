"""Autopilot parameters by name: PARAM_REQUEST_READ to read, PARAM_SET to set, verified by reading back.

Requests go out together and the unanswered ones are sent again every `resend` seconds, so a lossy
link costs a resend, not a timeout per parameter. A name the autopilot does not know gets no answer
(ArduPilot stays silent): after `timeout` it is reported as missing.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.autopilot import WATCHED, misfits
from headland.mission.mavlink.link import VehicleLink
from headland.mission.rover import RoverConfig

PARAM_ID_LENGTH = 16  # MAVLink's param_id is a 16-char field, NUL-padded


class ParamError(Exception):
    """A parameter could not be read or did not take the value that was set; the message names it."""


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float
    param_type: int  # MAV_PARAM_TYPE: the autopilot's own type, needed for PARAM_SET
    before: float | None = None  # after a set: the value it had


def as_float32(value: float) -> float:
    """The value as MAVLink carries it (a float32): what a read-back of ``value`` can return."""
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


def _check_name(name: str) -> None:
    if not name or len(name) > PARAM_ID_LENGTH or not name.isascii():
        raise ValueError(f"parameter name {name!r} must be 1-{PARAM_ID_LENGTH} ASCII characters")


def _collect(
    link: VehicleLink,
    names: Iterable[str],
    send: Callable[[str], None],
    timeout: float,
    resend: float,
    accept: Callable[[ParamValue], bool] = lambda _value: True,
) -> dict[str, ParamValue]:
    """Call ``send(name)`` for every name until a PARAM_VALUE for it that ``accept`` takes arrives,
    or ``timeout`` passes."""
    waiting = set(names)
    got: dict[str, ParamValue] = {}
    deadline = time.monotonic() + timeout
    while waiting:
        for name in sorted(waiting):
            send(name)
        next_resend = min(time.monotonic() + resend, deadline)
        while waiting:
            msg = link.receive({"PARAM_VALUE"}, next_resend)
            if msg is None:
                break
            value = ParamValue(msg.param_id.rstrip("\x00"), float(msg.param_value), int(msg.param_type))
            if value.name in waiting and accept(value):
                waiting.discard(value.name)
                got[value.name] = value
        if time.monotonic() >= deadline:
            break
    return got


def read_params(
    link: VehicleLink,
    names: Iterable[str],
    *,
    timeout: float = 5.0,
    resend: float = 0.5,
    missing_ok: bool = False,
) -> dict[str, ParamValue]:
    """Read the named parameters (PARAM_REQUEST_READ by name); raises ParamError naming the missing,
    unless ``missing_ok`` (then they are left out: another firmware may not have them all)."""
    names = list(dict.fromkeys(names))
    for name in names:
        _check_name(name)

    def send(name: str) -> None:
        link.mav.param_request_read_send(link.target_system, link.target_component, name.encode(), -1)

    got = _collect(link, names, send, timeout, resend)
    missing = [n for n in names if n not in got]
    if missing and not missing_ok:
        raise ParamError(
            f"the autopilot did not answer for parameter(s) {', '.join(missing)} within {timeout:g} s "
            "(unknown to this firmware, or the link lost every try)"
        )
    return got


def set_params(
    link: VehicleLink, values: Mapping[str, float], *, timeout: float = 5.0, resend: float = 0.5
) -> dict[str, ParamValue]:
    """Set the parameters, then read them all back; returns the read-back (with the values before).

    Each one is read first for its type (PARAM_SET carries it), set, and answered by the autopilot's
    PARAM_VALUE; a separate read afterwards confirms it is the value the autopilot now uses. A value
    that comes back different (out of the parameter's range, or an integer parameter given a
    fraction) raises ParamError.
    """
    current = read_params(link, values, timeout=timeout, resend=resend)

    def send(name: str) -> None:
        link.mav.param_set_send(
            link.target_system, link.target_component, name.encode(), float(values[name]),
            current[name].param_type,
        )  # fmt: skip

    def taken(value: ParamValue) -> bool:
        # A late answer to the first read still carries the old value: not the answer to the set.
        return value.value == _as_type(values[value.name], value.param_type)

    _collect(link, values, send, timeout, resend, taken)
    read_back = read_params(link, values, timeout=timeout, resend=resend)
    wrong = [
        f"{name} = {read_back[name].value:g} (set {value:g})"
        for name, value in values.items()
        if read_back[name].value != _as_type(value, read_back[name].param_type)
    ]
    if wrong:
        raise ParamError(f"parameter(s) not taken by the autopilot: {', '.join(wrong)}")
    return {name: replace(value, before=current[name].value) for name, value in read_back.items()}


def fit_autopilot(
    link: VehicleLink, rover: RoverConfig, wanted: Mapping[str, float], *, fence: bool, timeout: float = 3.0
) -> tuple[list[str], list[str]]:
    """Set ``wanted`` (the rover file's [autopilot] table, verified by read-back), then read the
    parameters the plan depends on. Returns (one line per parameter set, one warning per misfit).

    Raises ParamError when a wanted parameter is unknown or does not take its value. An autopilot that
    answers no read at all (not ArduPilot) gets one warning that nothing was checked."""
    changes = []
    if wanted:
        done = set_params(link, wanted, timeout=timeout)
        changes = [f"{name} {done[name].before:g} -> {done[name].value:g}" for name in wanted]
    names = [*WATCHED, *(["FENCE_ENABLE"] if fence else [])]
    values = read_params(link, names, timeout=timeout, missing_ok=True)
    if not values:
        return changes, [f"the autopilot answered no parameter read within {timeout:g} s: its parameters "
                         "were not checked against the plan"]  # fmt: skip
    return changes, misfits({name: v.value for name, v in values.items()}, rover, fence)


def _as_type(value: float, param_type: int) -> float:
    """What the autopilot stores for ``value``: integer types hold whole numbers, the rest float32."""
    if param_type == mavlink2.MAV_PARAM_TYPE_REAL32:
        return as_float32(value)
    return float(value) if float(value).is_integer() else float("nan")
