"""systemd/headland-edge.service: what the daemon needs is there, ``systemd-analyze verify`` accepts it
and ``systemd-analyze security --offline=yes`` scores it 2.0 or better (skipped without systemd-analyze)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "headland-edge.service"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed here")


def _directives() -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            found.setdefault(key.strip(), []).append(value.strip())
    return found


def test_unit_has_what_the_daemon_relies_on():
    d = _directives()
    assert d["Type"] == ["notify"] and d["Restart"] == ["on-failure"]
    assert int(d["WatchdogSec"][0]) >= 30 and d["ExecReload"] == ["/bin/kill -HUP $MAINPID"]
    assert d["RestartPreventExitStatus"] == ["2"]  # a bad config is not restarted in a loop
    assert int(d["StartLimitBurst"][0]) > 3  # more than max_attempts: quarantine happens before the limit
    assert d["User"] == ["headland"] and d["SupplementaryGroups"] == ["dialout"]
    assert d["DevicePolicy"] == ["closed"] and "char-ttyACM rw" in d["DeviceAllow"]
    assert "PrivateDevices" not in d  # it would hide the autopilot's serial port
    assert d["ProtectSystem"] == ["strict"] and d["ReadWritePaths"] == ["/var/lib/headland"]
    assert d["NoNewPrivileges"] == ["yes"] and d["CapabilityBoundingSet"] == [""]
    assert d["RestrictAddressFamilies"] == ["AF_UNIX AF_INET AF_INET6"]
    assert "MemoryMax" in d
    assert "--config /etc/headland/edge.toml" in d["ExecStart"][0]
    assert "HEADLAND_TEST" not in UNIT.read_text()  # the crash test hook never reaches a real service


def _unit_with_existing_executable(tmp_path: Path) -> Path:
    """The unit as shipped, but ExecStart's program one that exists here (verify checks it is executable)."""
    program = shutil.which("headland", path=str(Path(sys.executable).parent)) or sys.executable
    text = UNIT.read_text().replace("/opt/headland/bin/headland", program)
    copy = tmp_path / UNIT.name
    copy.write_text(text)
    return copy


@needs_analyze
def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    unit = _unit_with_existing_executable(tmp_path)
    run = subprocess.run([ANALYZE, "verify", str(unit)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "headland-edge.service" not in run.stderr, run.stderr  # no warning about our unit at all


@needs_analyze
def test_systemd_analyze_security_scores_at_most_2(tmp_path):
    unit = _unit_with_existing_executable(tmp_path)
    run = subprocess.run(
        [ANALYZE, "security", "--offline=yes", str(unit)], capture_output=True, text=True, timeout=120
    )
    match = re.search(r"Overall exposure level for headland-edge\.service: (\d+\.\d+)", run.stdout)
    assert match, run.stdout + run.stderr
    assert float(match.group(1)) <= 2.0, run.stdout
