"""The paper's tables for an exported model on the four labelled dev sets of ../shared/data.

    python bench/evaluate_dev.py [--model models/clusterway.onnx] [--methods contrastive kmeans dbscan]

Table 1: AP_r of the waypoint estimates (confidence floor 0.01, t_sup 8 px). Table 2: adjusted
accuracy and clustering error at t_p 0.4 for the network's contrastive split and the baselines.
One run of one model, so every "± std" is 0: the paper's figures are mean ± std of three runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from headland.edge.evaluate import evaluate_folder
from headland.edge.inference import WaypointModel
from headland.edge.metrics import evaluate, format_table

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
SETS = ("synth-straight-dev", "synth-curved-dev", "real-straight-dev", "real-curved-dev")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=ROOT / "models" / "clusterway.onnx")
    parser.add_argument("--methods", nargs="+", default=["contrastive", "kmeans", "dbscan"])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    model = WaypointModel(args.model, threads=args.threads)
    table: dict[str, list[dict[str, float]]] = {}
    for method in args.methods:
        for name in SETS:
            results = evaluate_folder(model, SHARED / name, method)
            scores = evaluate([r.image for r in results], cluster_min_conf=model.info.t_p)
            label = name if method == "contrastive" else f"{name} [{method}]"
            table[label] = [scores]
    info = model.info
    print(f"model {args.model} ({info.model_version}, checkpoint sha256 {info.checkpoint_sha256[:12]})")
    print(format_table(table))


if __name__ == "__main__":
    main()
