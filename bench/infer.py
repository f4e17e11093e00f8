"""Inference cost of the waypoint network on this machine: torch eager against onnxruntime.

    .venv/bin/python bench/infer.py [--checkpoint PATH] [--repeats 20] [--large-repeats 5]

For 800, 1600 and 3200 px square masks (the larger ones tiled from several fields, as a large
orthomosaic holds several): ms per forward pass (median after warm-up) for torch eager, onnxruntime
with the Softplus Mish and with the exp-form Mish, at 1 and 2 threads; decoding + clustering
separately, on an estimation grid encoded from the ground truth (so that the number of waypoints is
that of a well-trained model, whatever the checkpoint) with the network's own embedding; the peak RSS
of an edge process (a subprocess that never imports torch) loading the model and running the mask
twice, as a service does. Then the FLOPs of one 800x800 pass, counted from the convolution shapes,
as a fraction of one core's peak. Everything runs in one go on one machine, so the figures compare.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

from headland.edge.grid import encode
from headland.edge.inference import METHODS, GridOutputs, WaypointModel

SIZES = (800, 1600, 3200)
THREADS = (1, 2)
CANDIDATES = (
    Path("models/clusterway.pt"),
    Path("runs/clusterway/best_stage2.pt"),
    Path("runs/clusterway/best_stage1.pt"),
)


def median_ms(run: Callable[[], object], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        run()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        times.append((time.perf_counter() - started) * 1000)
    return statistics.median(times)


def tiled_fields(size: int) -> tuple[np.ndarray, np.ndarray]:
    """A square mask of ``size`` px tiled from 800 px synthetic fields, and its waypoints (N, 2)."""
    from headland.models.fields import generate_field

    tiles = size // 800
    fields = [[generate_field(3, r * tiles + c) for c in range(tiles)] for r in range(tiles)]
    waypoints = [f.waypoints + (800 * c, 800 * r) for r, row in enumerate(fields) for c, f in enumerate(row)]
    return np.block([[f.mask for f in row] for row in fields]), np.concatenate(waypoints)


def proc_status_kb(key: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def edge_child(model_path: str, mask_path: str) -> None:
    """The edge process: load the model, run a mask twice, report memory. Torch must stay out."""
    mask = np.load(mask_path)
    model = WaypointModel(model_path, threads=1)
    loaded = proc_status_kb("VmRSS")
    found = [model.detect(mask) for _ in range(2)][-1]
    print(json.dumps({"loaded_mb": loaded / 1024, "peak_mb": proc_status_kb("VmHWM") / 1024,
                      "waypoints": len(found), "torch": "torch" in sys.modules}))  # fmt: skip


def edge_memory(model_path: Path, mask_path: Path) -> dict:
    done = subprocess.run(
        [sys.executable, __file__, "--edge-child", str(model_path), str(mask_path)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def count_macs(size: int) -> int:
    """Multiply-accumulates of the convolutions and linear layers for one size x size mask."""
    import torch

    from headland.models.network import WaypointNet

    net = WaypointNet().eval()
    total = 0

    def hook(module, inputs, output) -> None:
        nonlocal total
        if isinstance(module, torch.nn.ConvTranspose2d):  # every input pixel scatters a full kernel
            total += inputs[0].numel() * module.out_channels * module.kernel_size[0] * module.kernel_size[1]
        elif isinstance(module, torch.nn.Conv2d):
            per_output = module.in_channels // module.groups * module.kernel_size[0] * module.kernel_size[1]
            total += output.numel() * per_output
        elif isinstance(module, torch.nn.Linear):
            total += output.numel() * module.in_features

    for module in net.modules():
        if isinstance(module, torch.nn.Conv2d | torch.nn.ConvTranspose2d | torch.nn.Linear):
            module.register_forward_hook(hook)
    with torch.no_grad():
        net(torch.zeros(1, 1, size, size))
    return total


def core_peak_gflops() -> tuple[float, str]:
    """AVX2 peak of one core: 2 FMA units x 8 fp32 lanes x 2 flops x clock (cpu MHz of /proc/cpuinfo)."""
    info = Path("/proc/cpuinfo").read_text()
    mhz = float(next(line.split(":")[1] for line in info.splitlines() if line.startswith("cpu MHz")))
    flags = next(line for line in info.splitlines() if line.startswith("flags")).split()
    note = f"2 FMA x 8 lanes x 2 flops x {mhz / 1000:.2f} GHz"
    if "avx512f" in flags:
        note += " (this CPU also reports AVX-512, whose peak would be twice this)"
    return 2 * 8 * 2 * mhz / 1000, note


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: the most trained one found")
    parser.add_argument("--repeats", type=int, default=20, help="timed runs per figure at 800 px")
    parser.add_argument("--large-repeats", type=int, default=5, help="timed runs per figure at 1600, 3200 px")
    parser.add_argument("--edge-child", nargs=2, metavar=("MODEL", "MASK"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.edge_child:
        edge_child(*args.edge_child)
        return 0
    checkpoint = args.checkpoint or next((p for p in CANDIDATES if p.is_file()), None)
    if checkpoint is None:
        parser.error(f"no checkpoint given and none of {', '.join(map(str, CANDIDATES))} exists")
    print(f"checkpoint {checkpoint}; {os.cpu_count()} cores, load average at start {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory(prefix="bench-infer-") as work:
        bench(checkpoint, Path(work), args.repeats, args.large_repeats)
    print(
        f"load average at end {os.getloadavg()[0]:.2f} (other work on the machine slows every figure alike)"
    )
    return 0


def bench(checkpoint: Path, work: Path, repeats_800: int, repeats_large: int) -> None:
    import torch

    from headland.export.onnx_export import export_onnx
    from headland.export.parity import ParityCheck
    from headland.models.train import load_weights

    quick = ParityCheck(sizes=((800, 800),), real_masks=1, synthetic_masks=1)
    models = {
        "ort exp-Mish": export_onnx(checkpoint, work / "exp.onnx", check=quick).path,
        "ort Softplus-Mish": export_onnx(checkpoint, work / "plain.onnx", exp_mish=False, check=quick).path,
    }
    net, _ = load_weights(checkpoint)

    print(f"\n{'size':>5} {'engine':<18} {'threads':>7} {'ms/pass':>9} {'runs':>5}")
    forward_ms: dict[tuple[int, str, int], float] = {}
    fields = {size: tiled_fields(size) for size in SIZES}
    for size, (mask, _) in fields.items():
        repeats = repeats_800 if size == 800 else repeats_large
        x = torch.from_numpy(mask.astype(np.float32))[None, None]
        for threads in THREADS:
            torch.set_num_threads(threads)
            with torch.no_grad():
                forward_ms[size, "torch eager", threads] = median_ms(partial(net, x), repeats, warmup=1)
            for name, path in models.items():
                edge = WaypointModel(path, threads=threads)
                forward_ms[size, name, threads] = median_ms(partial(edge.forward, mask), repeats)
            for engine in ("torch eager", *models):
                ms = forward_ms[size, engine, threads]
                print(f"{size:>5} {engine:<18} {threads:>7} {ms:>9.1f} {repeats:>5}")

    print(f"\n{'size':>5} {'split':<12} {'waypoints':>9} {'decode+split ms':>15}   edge process: peak RSS")
    edge = WaypointModel(models["ort exp-Mish"], threads=1)
    for size, (mask, waypoints) in fields.items():
        network = edge.forward(mask)
        truth = encode(waypoints, np.zeros(len(waypoints), np.int64), mask.shape).estimation
        outputs = GridOutputs(truth, network.embedding, network.shape)
        np.save(work / f"mask{size}.npy", mask)
        memory = edge_memory(models["ort exp-Mish"], work / f"mask{size}.npy")
        assert not memory["torch"], "the edge process imported torch"
        for method in METHODS:
            found = edge.waypoints(outputs, mask, method)
            ms = median_ms(partial(edge.waypoints, outputs, mask, method), repeats_800, warmup=1)
            rss = f"   {memory['peak_mb']:.0f} MB (after load {memory['loaded_mb']:.0f} MB)"
            print(
                f"{size:>5} {method:<12} {len(found):>9} {ms:>15.1f}{rss if method == 'contrastive' else ''}"
            )

    macs = count_macs(800)
    peak, how = core_peak_gflops()
    gflop = 2 * macs / 1e9
    print(f"\nper 800x800 mask: {macs / 1e9:.2f} GMAC = {gflop:.2f} GFLOP (convolutions and linear layers)")
    print(f"assumed peak of one core: {peak:.1f} GFLOP/s = {how}")
    for engine in ("torch eager", *models):
        ms = forward_ms[800, engine, 1]
        achieved = gflop / (ms / 1000)
        print(f"  {engine:<18} 1 thread: {achieved:5.1f} GFLOP/s = {achieved / peak:.0%} of the peak")


if __name__ == "__main__":
    sys.exit(main())
