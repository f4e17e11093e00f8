"""Inference cost of the waypoint network on this machine: ours (onnxruntime, OpenVINO) against TF, torch.

    .venv/bin/python bench/infer.py [--checkpoint PATH] [--repeats 20] [--large-repeats 5]
        [--tf-python /tmp/tfvenv/bin/python] [--head-to-head-only] [--rounds 3] [--traced]

First the head-to-head on one real 800x800 dev mask, at 1 and 2 threads: the edge's
``WaypointModel`` on onnxruntime (exp-form Mish) and, when ``openvino`` is installed, on OpenVINO
(Mish-op file), ms per forward pass and per ``detect`` (forward + decode + headland split); against
them the TF/Keras build of the same network (``bench/tf_clusterway.py``, random weights) run by
``--tf-python`` (a Python with tensorflow; the project does not install it: ``python3 -m venv
/tmp/tfvenv && /tmp/tfvenv/bin/pip install tensorflow-cpu``); its forward + decode + split adds our
decode + split. Each engine runs in a process of its own, the processes alternated round by round.
Without ``--tf-python`` the TF side is skipped, saying so. Where that Python also has openvino, a
last line per thread count times TF and the OpenVINO file in one process, pass by pass, so that
both see the same load (on a shared machine the rounds' ratio moves by 0.08 from run to run).

Then, for 800, 1600 and 3200 px square masks (the larger ones tiled from several fields, as a large
orthomosaic holds several): ms per forward pass (median after warm-up) for torch eager, onnxruntime
with the Softplus Mish and with the exp-form Mish (and OpenVINO with the Mish op, when installed),
at 1 and 2 threads; decoding + clustering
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
    parser.add_argument("--tf-python", type=Path, default=None, help="a Python with tensorflow: the TF side")
    parser.add_argument("--head-to-head-only", action="store_true", help="stop after the head-to-head")
    parser.add_argument("--rounds", type=int, default=3, help="alternated rounds of the head-to-head")
    parser.add_argument(
        "--traced",
        action="store_true",
        help="also time the graphs as torch traced them (export-onnx --no-rewrites) in the head-to-head",
    )
    parser.add_argument("--edge-child", nargs=2, metavar=("MODEL", "MASK"), help=argparse.SUPPRESS)
    parser.add_argument("--engine-child", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.edge_child:
        edge_child(*args.edge_child)
        return 0
    if args.engine_child:
        engine_child(*args.engine_child)
        return 0
    checkpoint = args.checkpoint or next((p for p in CANDIDATES if p.is_file()), None)
    if checkpoint is None:
        parser.error(f"no checkpoint given and none of {', '.join(map(str, CANDIDATES))} exists")
    print(f"checkpoint {checkpoint}; {os.cpu_count()} cores, load average at start {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory(prefix="bench-infer-") as work:
        bench(
            checkpoint,
            Path(work),
            args.repeats,
            args.large_repeats,
            args.tf_python,
            args.head_to_head_only,
            args.rounds,
            args.traced,
        )
    print(
        f"load average at end {os.getloadavg()[0]:.2f} (other work on the machine slows every figure alike)"
    )
    return 0


def has_openvino() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def tf_forward_ms(
    tf_python: Path, threads: int, mask_path: Path, repeats: int, openvino: Path | None = None
) -> dict:
    """The TF/Keras build's forward pass in its own process (``bench/tf_clusterway.py``), with
    ``openvino`` that file's on OpenVINO, pass by pass in the same process."""
    script = Path(__file__).with_name("tf_clusterway.py")
    also = ["--openvino", str(openvino)] if openvino else []
    done = subprocess.run(
        [str(tf_python), str(script), "--threads", str(threads), "--mask", str(mask_path),
         "--repeats", str(repeats), *also],
        capture_output=True, text=True,
    )  # fmt: skip
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"{tf_python} {script.name} failed: {last}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def engine_child(engine: str, model_path: str, mask_path: str, threads: str, repeats: str) -> None:
    """One engine in a process of its own: forward, detect (forward + decode + split) and decode +
    split alone, each as the median and least wall time and the median process CPU time, ms."""
    mask = np.load(mask_path)
    edge = WaypointModel(model_path, threads=int(threads), engine=engine)
    edge.detect(mask), edge.detect(mask)  # warm-up
    outputs = edge.forward(mask)
    runs = {"forward": edge.forward, "detect": edge.detect, "post": lambda m: edge.waypoints(outputs, m)}
    wall: dict[str, list[float]] = {what: [] for what in runs}
    cpu: dict[str, list[float]] = {what: [] for what in runs}
    for _ in range(int(repeats)):
        for what, run in runs.items():
            started, started_cpu = time.perf_counter(), time.process_time()
            run(mask)
            cpu[what].append((time.process_time() - started_cpu) * 1000)
            wall[what].append((time.perf_counter() - started) * 1000)
    figures = {}
    for what in runs:
        figures[what] = statistics.median(wall[what])
        figures[f"{what}_min"] = min(wall[what])
        figures[f"{what}_cpu"] = statistics.median(cpu[what])
    print(json.dumps(figures))


def engine_ms(engine: str, model_path: Path, mask_path: Path, threads: int, repeats: int) -> dict:
    done = subprocess.run(
        [sys.executable, __file__, "--engine-child", engine, str(model_path), str(mask_path),
         str(threads), str(repeats)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


# The three ways each figure is read: on a machine shared with other work the median wall time
# carries their load, the least wall time is the run they disturbed least, and the process CPU
# time leaves out the time the process waited for a core (at 1 thread the closest to the work).
MEASURES = {"median": "", "least": "_min", "cpu": "_cpu"}


def head_to_head(
    models: dict[str, Path], work: Path, repeats: int, tf_python: Path | None, rounds: int = 3
) -> None:
    """Ours against the TF build on one real 800x800 mask at 1 and 2 threads: each engine in a
    process of its own (two runtimes' thread pools in one process slow each other), the processes
    alternated for ``rounds`` rounds; each figure is the median of the rounds' figures. TF's forward
    + decode + split adds our own decode + split (onnxruntime's child, timed alone) to TF's forward."""
    from headland.edge.labelled import read_mask_png

    dev = sorted(Path("../shared/data/real-curved-dev").glob("*.png"))
    if dev:
        mask, source = read_mask_png(dev[0]), f"real mask {dev[0].parent.name}/{dev[0].name}"
    else:
        mask, source = tiled_fields(800)[0], "synthetic field (../shared/data missing)"
    mask_path = work / "head-to-head.npy"
    np.save(mask_path, mask.astype(np.float32))
    engines = {"onnxruntime exp-Mish": (models["ort exp-Mish"], "onnxruntime")}
    if "ort exp-Mish traced" in models:
        engines["onnxruntime traced"] = (models["ort exp-Mish traced"], "onnxruntime")
    if has_openvino():
        engines["openvino Mish-op"] = (models["ort Softplus-Mish"], "openvino")
        if "ort Softplus-Mish traced" in models:
            engines["openvino traced"] = (models["ort Softplus-Mish traced"], "openvino")
    print(f"head-to-head, {source}: {rounds} rounds of alternated processes, {repeats} runs each")
    if not has_openvino():
        print("  (openvino not installed: the OpenVINO engine is skipped; pip install openvino)")
    if tf_python is None:
        print("  (TF side skipped: no --tf-python given, a Python with tensorflow)")
    print("  ms as median wall / least wall / median CPU time of the runs; 'vs TF' on each of the three")
    print("  ('traced': the graph as torch traced it, without export.graph's rewrites)")
    header = f"{'threads':>7} {'engine':<22} {'forward ms':>20} {'fwd+decode+split ms':>20} {'vs TF':>16}"
    print(header)
    for threads in THREADS:
        runs: dict[str, list[dict]] = {name: [] for name in engines}
        tf_runs: list[dict] = []
        for _ in range(rounds):
            if tf_python is not None:
                try:
                    tf_runs.append(tf_forward_ms(tf_python, threads, mask_path, repeats))
                except (RuntimeError, OSError) as err:
                    print(f"  TF side skipped: {err}")
                    tf_python, tf_runs = None, []
            for name, (path, engine) in engines.items():
                runs[name].append(engine_ms(engine, path, mask_path, threads, repeats))
        medians = {name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in runs.items()}
        post = medians["onnxruntime exp-Mish"]
        tf_detect = None
        if tf_runs:
            tf_keys = {"": "ms", "_min": "min_ms", "_cpu": "cpu_ms"}
            tf_forward = {m: statistics.median(run[tf_keys[m]] for run in tf_runs) for m in MEASURES.values()}
            tf_detect = {m: tf_forward[m] + post[f"post{m}"] for m in MEASURES.values()}
            label = f"TF {tf_runs[0]['tensorflow']} Keras"
            each = ", ".join(f"{run['ms']:.1f}" for run in tf_runs)
            note = f"(median forward per round: {each} ms; {tf_runs[0]['parameters']:,} parameters)"
            if threads == THREADS[0]:
                ours = count_macs(800)
                same = "the same" if tf_runs[0].get("macs") == ours else "DIFFERENT"
                print(
                    f"  TF build: {tf_runs[0]['parameters']:,} parameters, {tf_runs[0].get('macs', 0):,} MAC "
                    f"per 800x800 pass; ours: {ours:,} MAC ({same})"
                )
            figures = f"{_three(tf_forward):>20} {_three(tf_detect):>20} {'1 / 1 / 1':>16}"
            print(f"{threads:>7} {label:<22} {figures}   {note}")
        for name, m in medians.items():
            forward = {k: m[f"forward{k}"] for k in MEASURES.values()}
            detect = {k: m[f"detect{k}"] for k in MEASURES.values()}
            ratio = (
                " / ".join(f"{detect[k] / tf_detect[k]:.2f}" for k in MEASURES.values()) if tf_detect else "-"
            )
            each = "median detect per round: " + ", ".join(f"{r['detect']:.1f}" for r in runs[name])
            figures = f"{_three(forward):>20} {_three(detect):>20} {ratio:>16}"
            print(f"{threads:>7} {name:<22} {figures}   ({each})")
        alone = _three({k: post[f"post{k}"] for k in MEASURES.values()})
        print(f"{'':>7} decode + split alone (onnxruntime child): {alone} ms")
        if tf_runs and "openvino Mish-op" in engines:
            print(_same_process_line(tf_python, threads, mask_path, repeats * rounds, engines, post["post"]))


def _same_process_line(
    tf_python: Path, threads: int, mask_path: Path, passes: int, engines: dict, post_ms: float
) -> str:
    """TF and the OpenVINO file in one process, pass by pass (``tf_clusterway.py --openvino``): both
    under the same load, which the process rounds above are not; decode + split added to both."""
    try:
        figures = tf_forward_ms(tf_python, threads, mask_path, passes, engines["openvino Mish-op"][0])
    except (RuntimeError, OSError) as err:
        return f"{'':>7} same process skipped ({err}; openvino in the TF environment?)"
    tf_ms, ov_ms = figures["ms"], figures["openvino_ms"]
    return (
        f"{'':>7} same process, pass by pass ({passes} each): TF {tf_ms:.1f} ms, openvino {ov_ms:.1f} ms"
        f" forward (median per-pass ratio {figures['openvino_over_tf_per_pass']:.2f});"
        f" fwd+decode+split vs TF {(ov_ms + post_ms) / (tf_ms + post_ms):.2f}"
    )


def _three(figures: dict[str, float]) -> str:
    return " / ".join(f"{figures[k]:.1f}" for k in MEASURES.values())


def bench(
    checkpoint: Path,
    work: Path,
    repeats_800: int,
    repeats_large: int,
    tf_python: Path | None = None,
    head_to_head_only: bool = False,
    rounds: int = 3,
    traced: bool = False,
) -> None:
    import torch

    from headland.export.onnx_export import export_onnx
    from headland.export.parity import ParityCheck
    from headland.models.train import load_weights

    quick = ParityCheck(sizes=((800, 800),), real_masks=1, synthetic_masks=1)
    models = {
        "ort exp-Mish": export_onnx(checkpoint, work / "exp.onnx", check=quick).path,
        "ort Softplus-Mish": export_onnx(checkpoint, work / "plain.onnx", exp_mish=False, check=quick).path,
    }
    if traced:
        models["ort exp-Mish traced"] = export_onnx(
            checkpoint, work / "exp-t.onnx", check=quick, rewrite=False
        ).path
        models["ort Softplus-Mish traced"] = export_onnx(
            checkpoint, work / "plain-t.onnx", exp_mish=False, check=quick, rewrite=False
        ).path
    head_to_head(models, work, repeats_800, tf_python, rounds)
    if head_to_head_only:
        return
    net, _ = load_weights(checkpoint)

    models = {name: path for name, path in models.items() if not name.endswith("traced")}
    engines = ("torch eager", *models, *(("ov Mish-op",) if has_openvino() else ()))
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
            if has_openvino():
                edge = WaypointModel(models["ort Softplus-Mish"], threads=threads, engine="openvino")
                forward_ms[size, "ov Mish-op", threads] = median_ms(partial(edge.forward, mask), repeats)
            for engine in engines:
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
    for engine in engines:
        ms = forward_ms[800, engine, 1]
        achieved = gflop / (ms / 1000)
        print(f"  {engine:<18} 1 thread: {achieved:5.1f} GFLOP/s = {achieved / peak:.0%} of the peak")


if __name__ == "__main__":
    sys.exit(main())
