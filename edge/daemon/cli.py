"""``headland daemon`` and ``headland status``: the command-line side of the edge daemon.

    headland daemon --config FILE.toml         run until SIGTERM (exit 0), 2 for a bad config, 1 fatal
    headland daemon --check-config FILE.toml   validate the config and what it points to; exit 0 or 2
    headland status --config FILE.toml         print the running daemon's status.json; 0 running, 1 not

Also runnable without the CLI wiring: ``python -m headland.edge.daemon.cli daemon --config FILE``.
Errors are one line each, on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from headland.edge.daemon.config import ConfigError

# The daemon's modules (OpenCV, onnxruntime, pyproj) are imported by the handlers, not here: building
# the CLI parser stays fast.
EXIT_OK, EXIT_NOT_RUNNING, EXIT_CONFIG = 0, 1, 2


def add_daemon_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``headland daemon`` (call on the subparser)."""
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--config", type=Path, metavar="FILE", help="run with this TOML configuration")
    which.add_argument(
        "--check-config", type=Path, metavar="FILE", help="validate a configuration without starting"
    )


def run_daemon_command(args: argparse.Namespace) -> int:
    """Handler for ``headland daemon``; returns the exit code."""
    from headland.edge.daemon.config import ConfigError, check_config, load_config

    if args.check_config is not None:
        try:
            config = check_config(args.check_config)
        except ConfigError as err:
            _print_problems(err)
            return EXIT_CONFIG
        upload = f", upload to {config.upload.to}" if config.upload else ", no upload"
        where = f"inbox {config.folders.inbox}, watch {config.watch}"
        print(f"{config.source}: configuration ok ({where}{upload})")
        return EXIT_OK

    from headland.edge.daemon.loop import Daemon, EventLog
    from headland.edge.daemon.sd_notify import Notifier

    # journald gets UTF-8; a name that is not (bytes from another machine) is escaped, never fatal.
    sys.stdout.reconfigure(encoding="utf-8", errors="backslashreplace", line_buffering=True)
    try:
        config = load_config(args.config)
    except ConfigError as err:
        _print_problems(err)
        return EXIT_CONFIG
    notifier = Notifier()
    try:
        return Daemon(config, EventLog(), notifier).run()
    finally:
        notifier.close()


def add_status_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``headland status`` (call on the subparser)."""
    parser.add_argument("--config", type=Path, required=True, metavar="FILE", help="the daemon's config")
    parser.add_argument("--json", action="store_true", help="print status.json as it is")


def run_status_command(args: argparse.Namespace) -> int:
    """Handler for ``headland status``; returns 0 when the daemon runs, 1 when it does not, 2 bad config."""
    from headland.edge.daemon.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as err:
        _print_problems(err)
        return EXIT_CONFIG
    path = config.folders.status
    try:
        status = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        print(f"headland status: {path} does not exist: the daemon has not started with this configuration")
        return EXIT_NOT_RUNNING
    except (OSError, ValueError) as err:
        print(f"headland status: {path} cannot be read: {err}", file=sys.stderr)
        return EXIT_NOT_RUNNING
    if args.json:
        print(json.dumps(status, indent=1, ensure_ascii=False))
    running = status.get("state") not in ("stopped", None) and _alive(status.get("pid"))
    if not args.json:
        print(describe(status, running, time.time()))
    return EXIT_OK if running else EXIT_NOT_RUNNING


def describe(status: dict, running: bool, now: float) -> str:
    """The status as a few lines for a person."""
    c = status.get("counts", {})
    state = status.get("state", "?")
    if running:
        head = f"running (pid {status['pid']}), up {_duration(now - status['started_at'])}, {state}"
    else:
        head = f"not running (last state {state}, {_duration(now - status.get('updated_at', now))} ago)"
    lines = [
        f"headland edge daemon: {head}",
        f"  watching by {status.get('watch')}; {status.get('waiting', 0)} file(s) waiting",
        f"  {c.get('done', 0)} done, {c.get('failed', 0)} failed ({c.get('quarantined', 0)} quarantined); "
        f"uploads {c.get('uploaded', 0)} ok, {c.get('upload_failed', 0)} failed",
    ]
    if status.get("current"):
        lines.append(f"  planning now: {status['current']}")
    error = status.get("last_error")
    if error:
        lines.append(f"  last error: {error['file']} at {error['stage']}: {error['reason']} ({error['at']})")
    lines.append(f"  status written {_duration(now - status.get('updated_at', now))} ago")
    return "\n".join(lines)


def _alive(pid: object) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process (the daemon runs as its own user): it exists
        return True
    return True


def _duration(seconds: float) -> str:
    seconds = max(0, int(seconds))
    if seconds < 120:
        return f"{seconds} s"
    hours, minutes = divmod(seconds // 60, 60)
    return f"{hours} h {minutes:02d} min" if hours else f"{minutes} min"


def _print_problems(err: ConfigError) -> None:
    for line in err.problems:
        print(f"headland daemon: {line}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="headland", description="the edge daemon's commands")
    sub = parser.add_subparsers(dest="command", required=True)
    add_daemon_arguments(sub.add_parser("daemon", help="watch the inbox and plan every mask dropped there"))
    add_status_arguments(sub.add_parser("status", help="what the running daemon is doing"))
    args = parser.parse_args(argv)
    return run_daemon_command(args) if args.command == "daemon" else run_status_command(args)


if __name__ == "__main__":
    sys.exit(main())
