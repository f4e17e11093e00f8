"""Training throughput: one Adam step of the stage-1 loss, in several set-ups, on this machine.

    python bench/train_step.py [--steps 6] [--threads 2]

Figures are fields per second, where a 320 px crop counts as the share of an 800x800 field it
covers (0.16), so that set-ups compare by the ground they see. Median of --steps after 2 warm-up
steps. torch.compile is tried and reported as unavailable if it fails on this machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from headland.edge.grid import encode
from headland.models.fields import generate_field
from headland.models.losses import estimation_loss
from headland.models.network import WaypointNet


def batch(size: int, count: int):
    masks, targets = [], []
    for i in range(count):
        field = generate_field(3, i, "mixed")
        masks.append(field.mask[:size, :size])
        targets.append(encode(field.waypoints, field.labels, (size, size)).estimation)
    x = torch.from_numpy(np.stack(masks).astype(np.float32))[:, None]
    return x, torch.from_numpy(np.stack(targets))


def time_steps(model, x, target, steps: int, channels_last: bool) -> float:
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)
    times = []
    for i in range(steps + 2):
        start = time.perf_counter()
        estimation, _ = model(x)
        loss = estimation_loss(estimation, target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if i >= 2:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    setups = [
        ("eager, 800x800, batch 1", 800, 1, False, False),
        ("eager, 800x800, batch 4", 800, 4, False, False),
        ("channels_last, 800x800, batch 1", 800, 1, True, False),
        ("eager, 320 crops, batch 8", 320, 8, False, False),
        ("channels_last, 320 crops, batch 8", 320, 8, True, False),
        ("torch.compile, 320 crops, batch 8", 320, 8, False, True),
    ]
    base = None
    print(f"torch {torch.__version__}, {args.threads} threads")
    print(f"{'set-up':36s} {'s/step':>8s} {'fields/s':>9s} {'vs first':>9s}")
    for name, size, count, channels_last, compiled in setups:
        torch.manual_seed(0)
        model = WaypointNet()
        if compiled:
            try:
                model = torch.compile(model)
            except Exception as err:  # noqa: BLE001 - report, do not fail the bench
                print(f"{name:36s} unavailable: {err}")
                continue
        x, target = batch(size, count)
        try:
            seconds = time_steps(model, x, target, args.steps, channels_last)
        except Exception as err:  # noqa: BLE001
            print(f"{name:36s} failed: {type(err).__name__}: {str(err).splitlines()[0][:60]}")
            continue
        rate = count * (size / 800) ** 2 / seconds
        base = base or rate
        print(f"{name:36s} {seconds:8.3f} {rate:9.2f} {rate / base:8.2f}x")


if __name__ == "__main__":
    main()
