"""The edge daemon's settings: one TOML file (see systemd/headland-edge.toml), checked before use.

``load_config`` reads and type-checks the file; ``check_config`` also looks at what the settings point
to (the model loads, the replay CSV parses, the folders can be created on one filesystem, the signing
key is valid) without starting anything. Every problem is one line naming the file, table and key.
Relative folder paths are taken from ``[folders] root``; other relative paths from the config's folder.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from headland.edge.mask_io import DEFAULT_LIMITS, MaskLimits
from headland.edge.plan import DEFAULT_MODEL
from headland.mission.rover import RoverConfig

WATCH_METHODS = ("auto", "inotify", "poll")
FOLDER_NAMES = ("inbox", "work", "done", "failed", "out")


class ConfigError(ValueError):
    """A configuration the daemon cannot run with; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("\n".join(problems))


@dataclass(frozen=True)
class Folders:
    """Where masks wait (inbox), are worked on (work), end up (done, failed) and plans go (out)."""

    inbox: Path
    work: Path
    done: Path
    failed: Path
    out: Path
    status: Path  # the status.json file the operator (and ``headland status``) reads

    def all(self) -> list[Path]:
        return [self.inbox, self.work, self.done, self.failed, self.out]


@dataclass(frozen=True)
class UploadConfig:
    """Sending each finished mission to the rover; an upload is retried ``attempts`` times in all."""

    to: str  # pymavlink connection string: udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyACM0,57600
    fence: bool = True
    verify: bool = True  # read the items back and compare them
    attempts: int = 3
    retry_delay_s: float = 5.0  # before the second attempt; doubled before each further one
    heartbeat_timeout_s: float = 5.0
    signing_key: Path | None = None  # MAVLink 2 signing key file (64 hex digits)


@dataclass(frozen=True)
class DaemonConfig:
    """Everything the daemon reads from its TOML file."""

    source: Path
    folders: Folders
    model: Path | None  # None: no network, every mask needs its waypoints in ``waypoints_csv``
    threads: int
    waypoints_csv: Path | None  # surveyed / labelled waypoints by file stem, replayed instead of the network
    watch: str
    poll_interval_s: float
    settle_s: float  # a file found by a scan is taken once it has not changed for this long
    max_attempts: int  # process crashes on one file before it is quarantined
    gsd_m: float | None  # ground sampling distance for masks without georeference
    limits: MaskLimits
    rover: RoverConfig
    upload: UploadConfig | None


NUMBER = (int, float)  # a TOML setting in seconds or metres may be written 2 or 2.0


class _Table:
    """One TOML table being read: typed values, with problems collected rather than raised."""

    def __init__(self, data: dict, name: str, source: Path, problems: list[str]) -> None:
        self.data, self.name, self.source, self.problems = data, name, source, problems
        self.seen: set[str] = set()

    def problem(self, key: str | None, message: str) -> None:
        where = " ".join(part for part in (f"[{self.name}]" if self.name else "", key or "") if part)
        self.problems.append(f"{self.source}: {where}: {message}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any, minimum: float | None = None) -> Any:
        self.seen.add(key)
        if key not in self.data:
            return default
        value = self.data[key]
        # bool is an int in Python; a setting meant as a number must not take true / false.
        if isinstance(value, bool) and kind is not bool or not isinstance(value, kind):
            wanted = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            self.problem(key, f"must be {wanted}, got {value!r}")
            return default
        if minimum is not None and value < minimum:
            self.problem(key, f"must be at least {minimum:g}, got {value!r}")
            return default
        return float(value) if kind is NUMBER else value

    def path(self, key: str, base: Path, default: Path | None = None) -> Path | None:
        text = self.get(key, str, None)
        if text is None or text == "":
            return default
        path = Path(text).expanduser()
        return path if path.is_absolute() else base / path

    def done(self) -> None:
        for key in sorted(set(self.data) - self.seen):
            self.problem(key, "unknown setting")


def load_config(path: str | Path) -> DaemonConfig:
    """Read and type-check the config file; raises :class:`ConfigError` listing every problem."""
    source = Path(path).resolve()
    try:
        data = tomllib.loads(source.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError([f"{source}: cannot read the configuration ({err.strerror or err})"]) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError([f"{source}: not valid TOML ({err})"]) from None
    problems: list[str] = []
    base = source.parent
    tables = {name: data.get(name, {}) for name in ("folders", "limits", "rover", "upload")}
    for name, value in tables.items():
        if not isinstance(value, dict):
            problems.append(f"{source}: [{name}] must be a table")
            tables[name] = {}
    top = _Table({k: v for k, v in data.items() if k not in tables}, "", source, problems)

    folders = _folders(_Table(tables["folders"], "folders", source, problems), base)
    waypoints_csv = top.path("waypoints_csv", base)
    # Without a replay CSV the network is the only source of waypoints: default to the shipped model.
    model = top.path("model", base, None if waypoints_csv else DEFAULT_MODEL)
    threads = top.get("threads", int, 1, minimum=1)
    watch = top.get("watch", str, "auto")
    if watch not in WATCH_METHODS:
        top.problem("watch", f"must be one of {', '.join(WATCH_METHODS)}, got {watch!r}")
    poll_interval_s = top.get("poll_interval_s", NUMBER, 2.0, minimum=0.05)
    settle_s = top.get("settle_s", NUMBER, 2.0, minimum=0.0)
    max_attempts = top.get("max_attempts", int, 3, minimum=1)
    gsd_m = top.get("gsd_m", NUMBER, None)
    if gsd_m is not None and gsd_m <= 0:
        top.problem("gsd_m", f"must be positive, got {gsd_m!r}")
    top.done()

    lim = _Table(tables["limits"], "limits", source, problems)
    limits = MaskLimits(
        lim.get("max_file_bytes", int, DEFAULT_LIMITS.max_file_bytes, minimum=1),
        lim.get("max_pixels", int, DEFAULT_LIMITS.max_pixels, minimum=1),
        lim.get("max_plan_pixels", int, DEFAULT_LIMITS.max_plan_pixels, minimum=1),
    )
    lim.done()
    rover = _rover(_Table(tables["rover"], "rover", source, problems))
    upload = _upload(_Table(tables["upload"], "upload", source, problems), base) if "upload" in data else None
    if problems:
        raise ConfigError(problems)
    return DaemonConfig(
        source, folders, model, threads, waypoints_csv, watch, poll_interval_s, settle_s, max_attempts,
        gsd_m, limits, rover, upload,
    )  # fmt: skip


def _folders(table: _Table, base: Path) -> Folders:
    root = table.path("root", base, base)
    paths = {name: table.path(name, root, root / name) for name in FOLDER_NAMES}
    status = table.path("status", root, root / "status.json")
    table.done()
    return Folders(**paths, status=status)


def _rover(table: _Table) -> RoverConfig:
    """The rover table, typed by RoverConfig's own defaults (a None default is an optional number)."""
    values = {}
    for f in fields(RoverConfig):
        kind = str if isinstance(f.default, str) else int if isinstance(f.default, int) else NUMBER
        values[f.name] = table.get(f.name, kind, f.default)
    table.done()
    try:
        return RoverConfig(**values)
    except ValueError as err:
        table.problem(None, str(err))
        return RoverConfig()


def _upload(table: _Table, base: Path) -> UploadConfig:
    to = table.get("to", str, "")
    if not to:
        table.problem("to", "the rover's connection string is required when [upload] is present")
    upload = UploadConfig(
        to,
        table.get("fence", bool, True),
        table.get("verify", bool, True),
        table.get("attempts", int, 3, minimum=1),
        table.get("retry_delay_s", NUMBER, 5.0, minimum=0.0),
        table.get("heartbeat_timeout_s", NUMBER, 5.0, minimum=0.1),
        table.path("signing_key", base),
    )
    table.done()
    return upload


def check_config(path: str | Path) -> DaemonConfig:
    """``load_config`` plus what the settings point to; raises :class:`ConfigError`. Starts nothing."""
    config = load_config(path)
    problems: list[str] = []
    src = config.source
    if config.model is not None:
        from headland.edge.inference import ModelFormatError, WaypointModel

        try:
            WaypointModel(config.model, threads=1)
        except (FileNotFoundError, ModelFormatError, ValueError) as err:
            problems.append(f"{src}: model: {err}")
    if config.waypoints_csv is not None:
        from headland.edge.labelled import read_waypoints

        try:
            read_waypoints(replay_folder(config.waypoints_csv))
        except (OSError, ValueError) as err:
            problems.append(f"{src}: waypoints_csv: {err}")
    problems += [f"{src}: [folders] {p}" for p in _folder_problems(config.folders)]
    if config.upload is not None:
        problems += [f"{src}: [upload] {p}" for p in _upload_problems(config.upload)]
    if problems:
        raise ConfigError(problems)
    return config


def replay_folder(csv_path: Path) -> Path:
    """The folder whose ``waypoints.csv`` the setting names (the file itself, or its folder)."""
    if csv_path.is_dir():
        return csv_path
    if csv_path.name != "waypoints.csv":
        raise ValueError(f"{csv_path}: the replay file must be named waypoints.csv (the shared/data format)")
    return csv_path.parent


def _folder_problems(folders: Folders) -> list[str]:
    """Each folder exists or can be made, and all share one filesystem (claims are renames)."""
    problems, devices = [], {}
    for folder in folders.all():
        existing = next(p for p in (folder, *folder.parents) if p.exists())
        if not existing.is_dir():
            problems.append(f"{folder}: {existing} is not a folder")
        elif not os.access(existing, os.W_OK | os.X_OK):
            problems.append(f"{folder}: {existing} is not writable by this user")
        else:
            devices[folder] = existing.stat().st_dev
    if len(set(devices.values())) > 1:
        problems.append(
            "inbox, work, done, failed and out must be on one filesystem (a claim is an atomic rename): "
            + ", ".join(f"{f} on device {d}" for f, d in devices.items())
        )
    return problems


def _upload_problems(upload: UploadConfig) -> list[str]:
    from headland.mission.mavlink.link import ConnectionStringError, split_serial_baud
    from headland.mission.mavlink.signing import SigningKeyError, load_signing_key

    problems = []
    try:
        split_serial_baud(upload.to)
    except ConnectionStringError as err:
        problems.append(f"to: {err}")
    if upload.signing_key is not None:
        try:
            load_signing_key(upload.signing_key)
        except SigningKeyError as err:
            problems.append(f"signing_key: {err}")
    return problems
