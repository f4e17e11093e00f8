"""The companion computer installs headland without torch: edge/ and mission/ must not need it."""

import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs in a fresh interpreter in which importing torch (or the training side) fails as it would on
# a companion computer without the [train] extra.
PROBE = r"""
import importlib, importlib.abc, sys

class NoTraining(importlib.abc.MetaPathFinder):
    models_allowed = False

    def find_spec(self, name, path=None, target=None):
        blocked = name == "torch" or name.startswith("torch.")
        blocked |= name.startswith("headland.models") and not self.models_allowed
        if blocked:
            raise ImportError(f"{name} is blocked: the companion computer has no training side")
        return None

finder = NoTraining()
sys.meta_path.insert(0, finder)
for name in sys.argv[1:]:
    importlib.import_module(name)
# The installed package does hold headland.models (without torch): its commands register.
finder.models_allowed = True
from headland.edge.cli import build_parser
commands = build_parser()._subparsers._group_actions[0].choices
assert {"plan", "daemon", "upload", "generate", "train"} <= set(commands), sorted(commands)
assert "torch" not in sys.modules
print("imported", len(sys.argv) - 1)
"""


def _modules(package: str, folder: str) -> list[str]:
    """Every module of the package, its subpackages' included (mission/mavlink/, edge/daemon/, ...)."""
    names = []
    for m in pkgutil.iter_modules([str(ROOT / folder)]):
        names.append(f"{package}.{m.name}")
        if m.ispkg:
            names += _modules(f"{package}.{m.name}", f"{folder}/{m.name}")
    return names


def test_edge_and_mission_import_without_torch():
    names = _modules("headland.edge", "edge") + _modules("headland.mission", "mission")
    assert "headland.edge.grid" in names and "headland.edge.metrics" in names
    assert "headland.edge.daemon.loop" in names and "headland.mission.mavlink.link" in names
    assert "headland.mission.mavlink.testing.lossy_link" in names
    run = subprocess.run([sys.executable, "-c", PROBE, *names], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert f"imported {len(names)}" in run.stdout


def test_the_probe_does_block_torch():
    run = subprocess.run(
        [sys.executable, "-c", PROBE, "headland.models.network"], capture_output=True, text=True
    )
    assert run.returncode != 0
    assert "blocked" in run.stderr
