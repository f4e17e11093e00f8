"""The daemon's upload step: a planned mission (and its fence) to the rover, retried, read back.

The rover may be out of radio range or still booting when a plan is ready, so an upload is tried
``attempts`` times with a growing pause. The watchdog is fed from the upload's progress and during
the pauses (a stuck link stops the pings); a stop request ends the pauses. The result, with every
attempt and the items the vehicle holds afterwards, becomes out/<name>/upload.json.
pymavlink is imported only here, when an upload is configured.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from headland.edge.daemon.config import UploadConfig
from headland.mission.items import MissionItem, MissionType
from headland.mission.mavlink.plan_reader import PlanError, read_plan
from headland.mission.mavlink.signing import load_signing_key
from headland.mission.mavlink.upload import upload


def upload_with_retries(
    cfg: UploadConfig,
    plan_dir: Path,
    keep_going: Callable[[], bool],
    ping: Callable[[], None],
    warn: Callable[[str], None],
) -> dict:
    """Upload the .plan in ``plan_dir``; returns the upload report (``ok``, ``message``, read-back)."""
    report: dict = {"ok": False, "to": cfg.to, "verify": cfg.verify, "fence": cfg.fence, "attempts": []}
    try:
        plan = read_plan(plan_dir)
        key = load_signing_key(cfg.signing_key) if cfg.signing_key else None
    except (PlanError, ValueError) as err:  # no georeference (no .plan), or a bad key file
        report["message"] = str(err)
        return report
    delay = cfg.retry_delay_s
    for attempt in range(1, cfg.attempts + 1):
        try:
            result = upload(
                cfg.to, plan.mission, plan.fence if cfg.fence else None, verify=cfg.verify,
                progress=lambda _stage, _done, _total: ping(), signing_key=key,
                heartbeat_timeout=cfg.heartbeat_timeout_s,
            )  # fmt: skip
            ok, message = result.ok, result.message
            detail = {"retransmissions": result.retransmissions, "elapsed_s": round(result.elapsed, 3)}
        except (ValueError, OSError) as err:  # a serial port not plugged in yet is worth another try
            ok, message, detail, result = False, str(err), {}, None
        report["attempts"].append({"attempt": attempt, "ok": ok, "message": message, **detail})
        report["message"] = message
        if ok:
            report["ok"] = True
            report["read_back"] = {
                t.name.lower(): [_item(i) for i in result.read_back(t)]
                for t in (MissionType.MISSION, MissionType.FENCE)
            }
            report["mission_items"] = len(plan.mission)
            report["fence_items"] = len(plan.fence) if cfg.fence else 0
            return report
        if attempt < cfg.attempts:
            warn(f"upload {attempt} of {cfg.attempts} to {cfg.to} failed: {message}; next in {delay:g} s")
            if not _pause(delay, keep_going, ping):
                report["message"] = f"{message}; stopped before the next attempt"
                return report
            delay *= 2
    report["message"] = f"{cfg.attempts} attempt(s) failed, the last: {report['message']}"
    return report


def _pause(seconds: float, keep_going: Callable[[], bool], ping: Callable[[], None]) -> bool:
    """Wait, feeding the watchdog; False when a stop was requested meanwhile."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not keep_going():
            return False
        ping()
        time.sleep(min(0.2, max(0.0, end - time.monotonic())))
    return keep_going()


def _item(item: MissionItem) -> dict:
    """An item for JSON: NaN (an unused parameter) as null."""
    fields = asdict(item)
    fields["params"] = [None if math.isnan(p) else p for p in item.params]
    return fields
