"""The training side's commands of ``headland``: generate synthetic fields, train the network.

They reach the ``headland`` command through the entry-point group ``headland.commands``
(pyproject.toml), so the edge's command line never imports the training side.
"""

from __future__ import annotations

from headland.edge.cli import UsageError, positive_int, writable_dir


def _cmd_generate(args) -> int:
    from headland.models.fields import KINDS, FieldConfig
    from headland.models.generate import generate_folder

    if args.kind not in KINDS:
        raise UsageError(f"headland generate: unknown field kind {args.kind!r} (choose {', '.join(KINDS)})")
    cfg = FieldConfig(row_radius=tuple(args.row_radius), end_jitter=args.end_jitter)
    out = generate_folder(args.out, args.kind, args.count, args.seed, cfg, workers=args.workers)
    print(f"wrote {args.count} {args.kind} fields (seed {args.seed}) to {out}")
    return 0


def _cmd_train(args) -> int:
    try:
        from headland.models.train import config_from_args, train
    except ModuleNotFoundError as err:  # a companion computer: base install, no torch
        raise UsageError(
            f"headland train: {err.name} is not installed (pip install 'headland[train]')"
        ) from None

    last = train(config_from_args(args))
    print(f"checkpoint: {last}")
    return 0


def add_generate(sub) -> None:
    p = sub.add_parser("generate", help="write synthetic fields (PNG masks + waypoints.csv)")
    p.add_argument("--kind", default="mixed", help="straight, curved or mixed (default: mixed)")
    p.add_argument("--count", type=positive_int, required=True, help="number of fields")
    p.add_argument("--seed", type=int, default=0, help="series seed: the same seed gives the same fields")
    p.add_argument("--out", type=writable_dir, required=True, help="output folder")
    p.add_argument("--workers", type=positive_int, default=None, help="processes (default: all cores)")
    p.add_argument(
        "--row-radius",
        type=float,
        nargs=2,
        default=(1.0, 1.7),
        metavar=("MIN", "MAX"),
        help="radius range of the discs that draw a row, px (default: 1 1.7)",
    )
    p.add_argument("--end-jitter", type=float, default=2.0, help="random shift of each row end, px")
    p.set_defaults(run=_cmd_generate)


def add_train(sub) -> None:
    p = sub.add_parser("train", help="two-stage training on synthetic fields (resumes from RUN_DIR/last.pt)")
    for name, kind, text in [
        ("run-dir", str, "folder for checkpoints and the log (default: runs/clusterway)"),
        ("cache-dir", str, "folder of the cached generated fields (default: cache)"),
        ("kind", str, "field kind of the training data (default: mixed)"),
        ("train-count", positive_int, "training fields (default: 3000)"),
        ("train-seed", int, "seed of the training fields"),
        ("val-count", positive_int, "validation fields (default: 100)"),
        ("val-seed", int, "seed of the validation fields"),
        ("stage1-steps", int, "steps of stage 1, backbone + estimation head (default: 6000)"),
        ("stage2-steps", int, "steps of stage 2, clustering head only (default: 1500)"),
        ("batch", positive_int, "fields per step (default: 8)"),
        ("crop", int, "stage-1 crop, px, a multiple of 16; 0 = whole fields (default: 384)"),
        ("lr", float, "Adam learning rate (default: 3e-4)"),
        ("lr-schedule", str, "constant or cosine (default: constant)"),
        ("probability-loss", str, "probability loss: squared (the paper's) or bce (default: squared)"),
        ("val-every", positive_int, "steps between validations (default: 250)"),
        ("budget-min", float, "stop after this many minutes of training, resumable (default: none)"),
        ("budget-steps", int, "stop after this many steps of this run, resumable (default: none)"),
        ("threads", positive_int, "torch threads (default: 2)"),
        ("init-from", str, "a fresh run starts from these weights, e.g. an earlier best_stage2.pt"),
        ("seed", int, "seed of the crop sampling and initialisation"),
    ]:
        p.add_argument(f"--{name}", dest=name.replace("-", "_"), type=kind, default=None, help=text)
    p.add_argument(
        "--compile", action="store_true", default=None, help="torch.compile the stage-1 step (faster)"
    )
    p.set_defaults(run=_cmd_train)
