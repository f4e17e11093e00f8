"""The paper's tables for an exported model on the four labelled dev sets of ../shared/data.

    python bench/evaluate_dev.py [--model models/clusterway.onnx] [--methods lanes contrastive kmeans dbscan]
                                 [--sets real-curved-dev real-straight-dev]

AP_r of the waypoint estimates (confidence floor 0.01, t_sup 8 px), adjusted accuracy and
clustering error at t_p 0.4, per method: ``lanes`` (the default of ``headland evaluate``: the
network's split made consistent with the lanes of the mask, as the planner uses it, and the
strongest waypoint at each lane end moved onto the lane's mouth, ``edge.lane_split``),
``contrastive`` (the network alone) and the paper's baselines (which split the network's
waypoints, so their AP is the network's). The network runs once per mask for all methods.
One run of one model, so every "± std" is 0: the paper's figures are mean ± std of three runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from headland.edge.evaluate import score_methods
from headland.edge.inference import METHODS, WaypointModel
from headland.edge.labelled import iter_folder
from headland.edge.metrics import evaluate, format_table

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
SETS = ("synth-straight-dev", "synth-curved-dev", "real-straight-dev", "real-curved-dev")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=ROOT / "models" / "clusterway.onnx")
    parser.add_argument(
        "--methods", nargs="+", choices=list(METHODS), default=["lanes", "contrastive", "kmeans", "dbscan"]
    )
    parser.add_argument("--sets", nargs="+", choices=SETS, default=list(SETS))
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    model = WaypointModel(args.model, threads=args.threads)
    table: dict[str, list[dict[str, float]]] = {}
    for name in args.sets:
        folder = SHARED / name
        results: dict[str, list] = {method: [] for method in args.methods}
        total = len(list(folder.glob("*.png")))
        for item in tqdm(iter_folder(folder), total=total, desc=name, unit="mask", leave=False):
            for method, result in score_methods(model, item, args.methods).items():
                results[method].append(result)
        for method in args.methods:
            scores = evaluate([r.image for r in results[method]], cluster_min_conf=model.info.t_p)
            table[f"{name} [{method}]"] = [scores]
    info = model.info
    print(f"model {args.model} ({info.model_version}, checkpoint sha256 {info.checkpoint_sha256[:12]})")
    print(format_table(table))


if __name__ == "__main__":
    main()
