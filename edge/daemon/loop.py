"""The edge daemon: masks dropped into an inbox become missions in out/<name>/, and on the rover.

    headland daemon --config /etc/headland/edge.toml        # run (under systemd: Type=notify)
    headland daemon --check-config /etc/headland/edge.toml  # validate, start nothing (exit 2 on errors)
    headland status --config /etc/headland/edge.toml        # what the running daemon is doing

One file at a time, with the model loaded once: claim (atomic rename into work/), count the attempt
in the ledger, plan into out/.staging/, upload when configured, publish out/<name>/ with one rename,
move the input to done/ - or to failed/ with ``<name>.error.json``. A file the process died on
``max_attempts`` times is quarantined. SIGTERM finishes the current file; SIGHUP reloads the config.
One log line per event on stdout; ``<3>`` / ``<4>`` set the journal priority of errors / warnings.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import time
import traceback
from datetime import UTC, datetime
from pathlib import Path

from headland.edge.daemon.config import ConfigError, DaemonConfig, Folders, UploadConfig, load_config
from headland.edge.daemon.inbox import (
    AttemptLedger,
    Inbox,
    InboxGone,
    fsync_dir,
    move_with_sidecars,
    rename_noreplace,
    write_atomic,
)
from headland.edge.daemon.sd_notify import Notifier
from headland.edge.daemon.waypoints import WaypointSource, WaypointsUnavailable
from headland.edge.mask_io import MaskError
from headland.edge.plan import PlanError, plan_mask

EXIT_OK, EXIT_FATAL, EXIT_CONFIG = 0, 1, 2
# TEST HOOK: the only way to make the pipeline kill the process on purpose. A real segfault in native
# code (onnxruntime, OpenCV, GDAL) cannot be triggered here, so the tests set this variable to a file
# name substring and the pipeline step calls os._exit(70) on that file, skipping all cleanup as a
# crash does. Nothing but the test harness sets it; the systemd unit does not pass it.
TEST_CRASH_ENV = "HEADLAND_TEST_CRASH_ON"
STAGING = ".staging"  # inside out/: plans are built here and appear in out/ by one rename
STATUS_REFRESH_S = 30.0


def quoted(name: str) -> str:
    """A file name for a log line: quoted, control characters escaped (a newline would split the line)."""
    return json.dumps(name, ensure_ascii=False)


class EventLog:
    """One line per event on stdout; journald reads a leading <N> as the line's priority."""

    def info(self, message: str) -> None:
        self._line("", message)

    def warning(self, message: str) -> None:
        self._line("<4>", message)

    def error(self, message: str) -> None:
        self._line("<3>", message)

    @staticmethod
    def _line(prefix: str, message: str) -> None:
        sys.stdout.write(f"{prefix}{' '.join(message.splitlines())}\n")
        sys.stdout.flush()


class JobFailed(Exception):
    """A file that cannot become a mission: where it failed, why, and the traceback of a bug."""

    def __init__(self, stage: str, reason: str, trace: str | None = None) -> None:
        super().__init__(f"{stage}: {reason}")
        self.stage, self.reason, self.trace = stage, reason, trace


class Daemon:
    """The main loop and the life of each file; see the module docstring."""

    def __init__(self, config: DaemonConfig, log: EventLog, notifier: Notifier) -> None:
        self.config, self.log, self.notify = config, log, notifier
        self.source: WaypointSource | None = None
        self.inbox: Inbox | None = None
        self.ledger: AttemptLedger | None = None
        self.stop_signal: str | None = None
        self.reload_requested = False
        self.started = time.time()
        self.counts = {"done": 0, "failed": 0, "quarantined": 0, "uploaded": 0, "upload_failed": 0}
        self.current: str | None = None
        self.last_error: dict | None = None
        self._status_written = 0.0

    # -- life cycle --------------------------------------------------------------------------------

    def run(self) -> int:
        wake_read, wake_write = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        signal.set_wakeup_fd(wake_write)  # a signal wakes the inbox wait at once
        signal.signal(signal.SIGTERM, self._on_stop)
        signal.signal(signal.SIGINT, self._on_stop)
        signal.signal(signal.SIGHUP, self._on_hangup)
        self.log.info(f"headland edge daemon starting (pid {os.getpid()}, config {self.config.source})")
        try:
            self._apply(self.config, first=True)
        except (OSError, ValueError) as err:  # no model, folders that cannot be made: restarting won't help
            self.log.error(f"cannot start: {err}")
            return EXIT_CONFIG
        self.notify.ready(self.status_line())
        self.log.info(f"ready: {self.inbox.pending} file(s) waiting in {self.config.folders.inbox}")
        tick = min(1.0, (self.notify.watchdog_s or 4.0) / 4)
        try:
            while self.stop_signal is None:
                self.notify.watchdog()
                if self.reload_requested:
                    self._reload()
                name = self.inbox.take()
                if name is None:
                    self._write_status()
                    self.inbox.wait(tick, wake_read)
                    _drain(wake_read)
                else:
                    self.process(name)
        except InboxGone as err:
            self.log.error(f"stopping: {err}")
            return EXIT_FATAL
        finally:
            self.notify.stopping()
            self.inbox.close()
            self._write_status(state="stopped")
        self.log.info(f"stopped on {self.stop_signal}: {self.status_line()}")
        return EXIT_OK

    def _on_stop(self, signum: int, _frame: object) -> None:
        # Only a flag: the file being planned is finished, then the loop ends.
        self.stop_signal = signal.Signals(signum).name

    def _on_hangup(self, _signum: int, _frame: object) -> None:
        self.reload_requested = True

    def _apply(self, config: DaemonConfig, first: bool = False) -> None:
        """Take ``config`` into use: the waypoint source (the model, loaded once), folders, the watch.

        Everything new is built before anything old is let go: a reload that fails keeps the old state.
        """
        old = None if first else self.config
        source = self.source
        if old is None or (old.model, old.threads, old.waypoints_csv) != (
            config.model, config.threads, config.waypoints_csv,
        ):  # fmt: skip
            source = WaypointSource(config.model, config.threads, config.waypoints_csv)
            self.log.info(source.describe())
        inbox, ledger = self.inbox, self.ledger
        watch = (config.folders, config.watch, config.poll_interval_s, config.settle_s)
        if old is None or watch != (old.folders, old.watch, old.poll_interval_s, old.settle_s):
            f = config.folders
            ledger = self._recover(f)
            inbox = Inbox(f.inbox, config.watch, config.poll_interval_s, config.settle_s)
            how = f"polling every {config.poll_interval_s:g} s" if inbox.method == "poll" else "inotify"
            if inbox.fallback:
                self.log.warning(f"watching {f.inbox} by {how}: {inbox.fallback}")
            else:
                self.log.info(f"watching {f.inbox} by {how}")
            if self.inbox is not None:
                self.inbox.close()
        self.config, self.source, self.inbox, self.ledger = config, source, inbox, ledger
        upload, watchdog_s = config.upload, self.notify.watchdog_s
        if upload is not None and watchdog_s and upload.heartbeat_timeout_s >= watchdog_s / 2:
            # upload() waits for the heartbeat without reporting progress: the watchdog would fire first
            self.log.warning(
                f"[upload] heartbeat_timeout_s {upload.heartbeat_timeout_s:g} is not well below the "
                f"watchdog interval {watchdog_s:g} s: a silent rover may get the daemon restarted"
            )

    def _recover(self, f: Folders) -> AttemptLedger:
        """Make the folders, clear stale temporaries, return what a crash left in work/ to the inbox."""
        for folder in (*f.all(), f.status.parent):
            folder.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(f.out / STAGING, ignore_errors=True)
        for folder in (f.work, f.failed, f.status.parent):
            for stale in folder.glob(".*.tmp"):
                stale.unlink(missing_ok=True)
        ledger = AttemptLedger(f.work / ".attempts.json", self.log.warning)
        left = sorted(n for n in os.listdir(f.work) if not n.startswith("."))
        ledger.keep_only(set(left))
        for name in left:
            try:
                rename_noreplace(f.work / name, f.inbox / name)
            except FileExistsError:
                reason = "a newer file of the same name came into the inbox while this one was being planned"
                self._fail(name, [], JobFailed("recover", reason), ledger.previous(name), f.work, f)
        if left:
            names = ", ".join(quoted(n) for n in left)
            self.log.warning(f"returned {len(left)} file(s) left in work/ by an unclean stop: {names}")
        return ledger

    def _reload(self) -> None:
        self.reload_requested = False
        self.notify.reloading()
        try:
            self._apply(load_config(self.config.source))
            self.log.info(f"reloaded the configuration from {self.config.source}")
        except (ConfigError, OSError, ValueError) as err:
            self.log.error(f"reload refused, keeping the running configuration: {err}")
        self.notify.ready(self.status_line())

    # -- one file ------------------------------------------------------------------------------------

    def process(self, name: str) -> None:
        f = self.config.folders
        if _not_a_file(f.inbox / name):
            kind = "a symbolic link" if os.path.islink(f.inbox / name) else "not a regular file"
            reason = f"{kind}: refused, only files dropped into the inbox are planned"
            self._fail(name, [], JobFailed("claim", reason), attempts=0, src=f.inbox)
            return
        try:
            sidecars = move_with_sidecars(name, f.inbox, f.work)  # the claim
        except FileNotFoundError:
            return  # reported twice (event and scan) or taken away: nothing to do
        prior = self.ledger.previous(name)
        if prior >= self.config.max_attempts:
            self.counts["quarantined"] += 1
            reason = (
                f"quarantined: the daemon died {prior} time(s) while planning this file "
                f"(max_attempts {self.config.max_attempts}); it is not retried"
            )
            self._fail(name, sidecars, JobFailed("quarantine", reason), attempts=prior)
            self.ledger.finish(name)
            return
        attempt = self.ledger.begin(name)
        self.current = name
        self._write_status(force=True)
        self.log.info(f"claimed {quoted(name)} (attempt {attempt})")
        try:
            out = self._plan(name, attempt)
            self.log.info(f"published {quoted(name)} -> {out}")
            move_with_sidecars(name, f.work, f.done, replace=True)
            self.counts["done"] += 1
            self.log.info(f"done {quoted(name)}")
        except JobFailed as failure:
            self._fail(name, sidecars, failure, attempt)
        finally:
            self.ledger.finish(name)
            self.current = None
            self._write_status(force=True)
            self.notify.status(self.status_line())

    def _plan(self, name: str, attempt: int) -> Path:
        """Plan (and upload) one claimed file; returns out/<name>/. Raises JobFailed."""
        cfg, f = self.config, self.config.folders
        stem = Path(name).stem
        staged, final = f.out / STAGING / stem, f.out / stem
        try:
            detect, origin = self.source.detector(stem)
        except WaypointsUnavailable as err:  # the replay CSV cannot be read
            raise JobFailed("waypoints", str(err)) from None
        crash_on = os.environ.get(TEST_CRASH_ENV)  # the test hook described at TEST_CRASH_ENV
        if crash_on and crash_on in name:
            os._exit(70)
        source = {"daemon_input": name, "attempt": attempt, "waypoints": origin, **self.source.provenance}
        try:
            result = plan_mask(f.work / name, staged, detect, cfg.rover, cfg.gsd_m, cfg.limits, source)
        except WaypointsUnavailable as err:
            raise JobFailed("waypoints", str(err)) from None
        except MaskError as err:
            raise JobFailed("read", err.reason) from None
        except PlanError as err:
            raise JobFailed("plan", str(err).removeprefix(f"{f.work / name}: ")) from None
        except Exception as err:  # a bug or a resource failure: the traceback goes into the error file
            raise JobFailed("plan", f"{type(err).__name__}: {err}", traceback.format_exc()) from None
        counts = result.report["counts"]
        took = sum(result.timings_s.values())
        self.log.info(
            f"planned {quoted(name)}: {counts['lanes']} lanes, {counts['mission_items']} mission items, "
            f"{took:.2f} s ({origin} waypoints)"
        )
        failed_checks = [f"{k} ({c.detail})" for k, c in result.route.checks.items() if not c.passed]
        upload_failure = None
        if not failed_checks and cfg.upload is not None:
            upload_failure = self._upload(name, staged, cfg.upload)
        _publish(staged, final)  # a failed plan or upload keeps its files, for review or a manual upload
        if failed_checks:  # never sent to the rover
            raise JobFailed("checks", "route checks failed: " + "; ".join(failed_checks))
        if upload_failure is not None:
            raise upload_failure
        return final

    def _upload(self, name: str, staged: Path, upload_cfg: UploadConfig) -> JobFailed | None:
        """Upload the staged plan; its report goes into upload.json and report.json."""
        from headland.edge.daemon.upload import upload_with_retries  # pymavlink only when uploading

        report = upload_with_retries(
            upload_cfg, staged, lambda: self.stop_signal is None, self.notify.watchdog, self.log.warning
        )
        write_atomic(staged / "upload.json", json.dumps(report, indent=1).encode())
        plan_report = json.loads((staged / "report.json").read_text())
        plan_report["upload"] = {k: report[k] for k in ("ok", "message", "to", "attempts")}
        write_atomic(staged / "report.json", json.dumps(plan_report, indent=1).encode())
        if not report["ok"]:
            self.counts["upload_failed"] += 1
            return JobFailed("upload", report["message"])
        self.counts["uploaded"] += 1
        self.log.info(f"uploaded {quoted(name)}: {report['message']}")
        return None

    def _fail(
        self,
        name: str,
        sidecars: list[str],
        failure: JobFailed,
        attempts: int,
        src: Path | None = None,
        folders: Folders | None = None,
    ) -> None:
        """Error file first, then the input (and its sidecars) into failed/: never one without the other."""
        f = folders or self.config.folders
        src = f.work if src is None else src
        record = {
            "file": name,
            "stage": failure.stage,
            "reason": failure.reason,
            "attempts": attempts,
            "traceback": failure.trace,
            "sidecars": sidecars,
            "failed_at": _utc_now(),
        }
        write_atomic(f.failed / f"{name}.error.json", json.dumps(record, indent=1).encode())
        move_with_sidecars(name, src, f.failed, replace=True)  # a link is moved as it is, never followed
        self.counts["failed"] += 1
        self.last_error = {"file": name, "stage": failure.stage, "reason": failure.reason, "at": _utc_now()}
        self.log.error(f"failed {quoted(name)} at {failure.stage}: {failure.reason}")

    # -- what the operator sees ------------------------------------------------------------------------

    def status_line(self) -> str:
        c = self.counts
        doing = f"planning {self.current}" if self.current else "idle"
        waiting = self.inbox.pending if self.inbox else 0
        return (
            f"{doing}; {c['done']} done, {c['failed']} failed ({c['quarantined']} quarantined), "
            f"{waiting} waiting; uploads {c['uploaded']} ok, {c['upload_failed']} failed"
        )

    def _write_status(self, state: str | None = None, force: bool = False) -> None:
        now = time.time()
        if not force and state is None and now - self._status_written < STATUS_REFRESH_S:
            return
        self._status_written = now
        status = {
            "state": state or ("processing" if self.current else "idle"),
            "pid": os.getpid(),
            "started_at": self.started,
            "updated_at": now,
            "uptime_s": round(now - self.started, 1),
            "current": self.current,
            "counts": self.counts,
            "waiting": self.inbox.pending if self.inbox else 0,
            "watch": self.inbox.method if self.inbox else None,
            "last_error": self.last_error,
            "config": str(self.config.source),
        }
        write_atomic(self.config.folders.status, json.dumps(status, indent=1).encode())


def _publish(staged: Path, final: Path) -> None:
    """fsync the staged plan, then make it out/<name>/ with one rename (replacing an older plan)."""
    for path in [*staged.rglob("*"), staged]:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    if final.exists():
        shutil.rmtree(final)
    staged.rename(final)
    fsync_dir(final.parent)


def _not_a_file(path: Path) -> bool:
    return os.path.lexists(path) and (os.path.islink(path) or not path.is_file())


def _drain(fd: int) -> None:
    try:
        while os.read(fd, 512):
            pass
    except BlockingIOError:
        pass


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")
