"""The edge daemon end to end: latency from a rename into the inbox to the mission files, throughput in
steady state, and the daemon's peak memory.

    nice -n 19 .venv/bin/python bench/daemon.py [--masks 50] [--model PATH | --no-model]

The masks are generated 800 x 800 px fields written as GeoTIFF; their true lane ends are replayed from
a waypoints.csv (``waypoints_csv``), so the figures do not depend on the quality of a model and do
not include network inference (see bench/infer.py for that: add it per mask). A model is still loaded
when one is given or shipped, so the peak RSS includes the onnxruntime session.

1. Latency: one mask at a time (each renamed in once the previous is finished): rename -> out/<name>/
   appearing (the daemon publishes it with one rename; inotify on out/ sees it). Median and max.
2. Throughput: as many masks again renamed in at once; masks per minute from the first rename to
   the last out/<name>/, and in steady state (between the first and the last plan published).
3. Peak RSS: VmHWM of the daemon process after both phases.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from headland.edge.daemon.inbox import InotifyWatch
from headland.edge.georef import Georef, write_geotiff
from headland.edge.labelled import write_waypoints
from headland.edge.plan import DEFAULT_MODEL
from headland.models.fields import generate_field

ROOT = Path(__file__).resolve().parents[1]
ROW_SPACING_M = 2.8
SERIES = 4242


def write_masks(folder: Path, count: int) -> list[tuple[str, object]]:
    """``count`` generated fields as GeoTIFF in ``folder``; returns (stem, field)."""
    fields = []
    for index in range(count):
        field = generate_field(SERIES, index, "mixed")
        gsd = ROW_SPACING_M / field.spacing
        georef = Georef((gsd, 0.0, 423_000.0, 0.0, -gsd, 4_941_500.0), "EPSG:32632")
        stem = f"bench field {index:03d}"
        write_geotiff(folder / f"{stem}.tif", field.mask, georef)
        fields.append((stem, field))
    return fields


class OutWatch:
    """The time each out/<name>/ folder appears (the daemon renames it into place)."""

    def __init__(self, out: Path) -> None:
        self.watch = InotifyWatch(out)
        self.seen: dict[str, float] = {}

    def until(self, done: Callable[[], bool], timeout: float) -> None:
        """Record appearances until ``done()``; a mask that fails before planning never appears."""
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                raise TimeoutError(f"the daemon took more than {timeout:g} s")
            readable, _, _ = select.select([self.watch.fd], [], [], 0.01)
            if readable:
                now = time.monotonic()
                events, _overflow = self.watch.events()
                for name, _mask in events:
                    self.seen.setdefault(name, now)


def finished(root: Path, name: str) -> bool:
    return (root / "done" / name).exists() or (root / "failed" / name).exists()


def peak_rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--masks", type=int, default=50, help="masks per phase (default: 50)")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL if DEFAULT_MODEL.exists() else None)
    parser.add_argument("--no-model", action="store_true", help="load no model (replayed waypoints only)")
    args = parser.parse_args()
    model = None if args.no_model else args.model

    with tempfile.TemporaryDirectory(prefix="headland-bench-") as tmp:
        tmp = Path(tmp)
        stage, root = tmp / "stage", tmp / "data"
        stage.mkdir()
        fields = write_masks(stage, args.masks)
        entries = []
        for stem, field in fields:  # each field twice: once per phase, under two names
            entries += [(stem, field.waypoints, field.labels), (f"{stem} b", field.waypoints, field.labels)]
            os.link(stage / f"{stem}.tif", stage / f"{stem} b.tif")
        write_waypoints(tmp / "waypoints.csv", entries)
        lines = [f'waypoints_csv = "{tmp / "waypoints.csv"}"', "settle_s = 0.5"]
        if model is not None:
            lines.append(f'model = "{Path(model).resolve()}"')
        lines += ["[folders]", f'root = "{root}"']
        (tmp / "edge.toml").write_text("\n".join(lines) + "\n")
        log = (tmp / "daemon.log").open("w")
        command = [
            sys.executable,
            "-m",
            "headland.edge.daemon.cli",
            "daemon",
            "--config",
            str(tmp / "edge.toml"),
        ]
        started = time.monotonic()
        daemon = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            while "ready:" not in (tmp / "daemon.log").read_text():
                if daemon.poll() is not None:
                    raise SystemExit(f"the daemon exited:\n{(tmp / 'daemon.log').read_text()}")
                time.sleep(0.05)
            ready_s = time.monotonic() - started
            outs = OutWatch(root / "out")

            latency = []
            for stem, _field in fields:
                name = f"{stem}.tif"
                dropped = time.monotonic()
                os.rename(stage / name, root / "inbox" / name)
                outs.until(lambda name=name: finished(root, name), 300)
                if stem in outs.seen:
                    latency.append(outs.seen[stem] - dropped)

            batch = [f"{stem} b" for stem, _ in fields]
            dropped = time.monotonic()
            for stem in batch:
                os.rename(stage / f"{stem}.tif", root / "inbox" / f"{stem}.tif")
            outs.until(lambda: all(finished(root, f"{stem}.tif") for stem in batch), 600)
            published = sorted(outs.seen[stem] for stem in batch if stem in outs.seen)
            rss = peak_rss_mib(daemon.pid)
        finally:
            daemon.terminate()
            daemon.wait(120)
            log.close()

        plan_s = [
            sum(json.loads((root / "out" / stem / "report.json").read_text())["timings_s"].values())
            for stem, _ in fields
            if (root / "out" / stem).exists()
        ]
        done = len(os.listdir(root / "done"))
        stages: dict[str, int] = {}
        for error in (root / "failed").glob("*.error.json"):
            stage_name = json.loads(error.read_text())["stage"]
            stages[stage_name] = stages.get(stage_name, 0) + 1

    total_s = published[-1] - dropped
    steady_s = published[-1] - published[0]
    n = len(published)
    ms = {k: [v * 1000 for v in values] for k, values in (("latency", latency), ("plan", plan_s))}
    print(f"daemon bench: {len(fields)} + {len(fields)} masks, generated 800 x 800 px fields as GeoTIFF")
    print(
        "  waypoints REPLAYED from waypoints.csv: no network inference (add bench/infer.py's per-mask time)"
    )
    print(f"  model loaded: {model or 'none'}; the daemon was ready {ready_s:.1f} s after its start")
    print(
        f"  machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end (shared, noisy)"
    )
    print(
        f"latency rename -> out/<name>/, one at a time: median {statistics.median(ms['latency']):.0f} ms, "
        f"max {max(ms['latency']):.0f} ms (plan_mask itself: median {statistics.median(ms['plan']):.0f} ms, "
        f"max {max(ms['plan']):.0f} ms)"
    )
    print(
        f"throughput, {n} renamed in at once: {n / total_s * 60:.0f} masks/min from the first rename "
        f"({total_s:.1f} s); steady state {(n - 1) / steady_s * 60:.0f} masks/min"
    )
    print(f"peak RSS of the daemon (VmHWM): {rss:.0f} MiB")
    outcome = "".join(f", {count} failed at {stage_name}" for stage_name, count in sorted(stages.items()))
    print(
        f"outcomes over both phases: {done} done{outcome}; {len(latency)} + {n} plans published "
        "(a plan that fails its route checks is still published, for review)"
    )


if __name__ == "__main__":
    main()
