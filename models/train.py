"""Two-stage ClusterWay training on cached synthetic fields, resumable, with a wall-clock budget.

Stage 1 trains the backbone and the estimation head with the weighted squared error; stage 2
starts from the best stage-1 weights, freezes the backbone and trains the clustering head with the
contrastive loss. Each stage keeps the checkpoint with the lowest validation loss.

Training runs on crops around the headlands by default: waypoints sit at the row ends, and a
320 px crop costs a sixth of a whole 800 px field, so the same time sees many more lane ends.

Files in the run folder: ``last.pt`` (everything needed to resume exactly: model, optimizer,
step, RNG states), ``best_stage1.pt`` / ``best_stage2.pt`` (weights only), ``log.csv``.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from headland.edge.grid import encode
from headland.edge.labelled import iter_folder, read_waypoints
from headland.edge.metrics import ImageEval, evaluate
from headland.models.evaluate import CLUSTER_MIN_CONFIDENCE, waypoints_from_outputs
from headland.models.fields import GENERATOR_VERSION
from headland.models.generate import generate_folder
from headland.models.losses import contrastive_loss, estimation_loss
from headland.models.network import NetworkConfig, WaypointNet


@dataclass
class TrainConfig:
    run_dir: str = "runs/clusterway"
    cache_dir: str = "cache"
    kind: str = "mixed"  # straight and curved fields, as the paper's curved training set
    train_count: int = 3000
    train_seed: int = 1
    val_count: int = 100
    val_seed: int = 2
    stage1_steps: int = 6000
    stage2_steps: int = 1500
    batch: int = 8
    crop: int = 384  # stage-1 crop, px, a multiple of 16; 0 trains on whole fields
    headland_crop_prob: float = 0.8
    lr: float = 3e-4
    probability_loss: str = "squared"  # the paper's; "bce" learns waypoints far sooner (losses.py)
    lr_schedule: str = "constant"  # or "cosine" (per stage, down to 5% of lr)
    val_every: int = 250
    checkpoint_every: int = 100
    budget_min: float = 0.0  # stop (resumably) after this many minutes; 0 = no budget
    budget_steps: int = 0  # stop (resumably) after this many steps of this invocation; 0 = none
    init_from: str = ""  # a fresh run starts from these weights (e.g. an earlier best_stage2.pt)
    threads: int = 2
    compile: bool = False  # torch.compile the stage-1 step: about 1.7x faster on 2 CPU cores
    seed: int = 0

    @property
    def total_steps(self) -> int:
        return self.stage1_steps + self.stage2_steps


class FieldBank:
    """All masks of one generated folder in memory, sampled as (crop, targets) batches."""

    def __init__(self, folder: Path):
        items = list(
            tqdm(iter_folder(folder), total=len(read_waypoints(folder)), desc=f"loading {folder.name}")
        )
        self.masks = np.stack([it.mask for it in items]).astype(np.uint8)
        self.waypoints = [it.waypoints for it in items]
        self.labels = [it.labels for it in items]

    def __len__(self) -> int:
        return len(self.masks)

    def sample(self, rng: np.random.Generator, batch: int, crop: int, headland_prob: float):
        size = self.masks.shape[1]
        crop = crop or size
        xs, ests, clusters = [], [], []
        for i in rng.integers(0, len(self), batch):
            wp = self.waypoints[i]
            if crop < size and len(wp) and rng.random() < headland_prob:
                centre = wp[rng.integers(len(wp))] - rng.uniform(0.15, 0.85, 2) * crop
                ox, oy = np.clip(np.rint(centre), 0, size - crop).astype(int)
            else:
                ox, oy = rng.integers(0, size - crop + 1, 2)
            mask = self.masks[i, oy : oy + crop, ox : ox + crop]
            xy = wp - (ox, oy)
            mask, xy = _dihedral(rng, mask, xy)
            target = encode(xy, self.labels[i], mask.shape)
            xs.append(mask)
            ests.append(target.estimation)
            clusters.append(target.cluster)
        x = torch.from_numpy(np.stack(xs).astype(np.float32))[:, None]
        return x, torch.from_numpy(np.stack(ests)), torch.from_numpy(np.stack(clusters))


def _dihedral(rng: np.random.Generator, mask: np.ndarray, xy: np.ndarray):
    """A random flip / transpose of a square crop: fields have no preferred heading."""
    n = mask.shape[0] - 1
    xy = xy.copy()
    if rng.random() < 0.5:
        mask, xy[:, 0] = mask[:, ::-1], n - xy[:, 0]
    if rng.random() < 0.5:
        mask, xy[:, 1] = mask[::-1, :], n - xy[:, 1]
    if rng.random() < 0.5:
        mask, xy = mask.T, xy[:, ::-1]
    return np.ascontiguousarray(mask), xy


def field_folder(cfg: TrainConfig, split: str) -> Path:
    """The cached folder of one split, generated on first use."""
    count, seed = (cfg.train_count, cfg.train_seed) if split == "train" else (cfg.val_count, cfg.val_seed)
    folder = Path(cfg.cache_dir) / f"fields-v{GENERATOR_VERSION}-{cfg.kind}-seed{seed}-n{count}"
    if not (folder / "waypoints.csv").is_file():
        generate_folder(folder, cfg.kind, count, seed)
    return folder


def _learning_rate(cfg: TrainConfig, step: int) -> float:
    if cfg.lr_schedule == "constant":
        return cfg.lr
    start, length = (0, cfg.stage1_steps) if step < cfg.stage1_steps else (cfg.stage1_steps, cfg.stage2_steps)
    progress = (step - start) / max(length, 1)
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))


def _optimizer(model: WaypointNet, stage: int, lr: float) -> torch.optim.Adam:
    if stage == 1:
        return torch.optim.Adam(model.backbone_parameters(), lr=lr)
    for p in model.backbone_parameters():
        p.requires_grad_(False)
    return torch.optim.Adam(model.clustering_head.parameters(), lr=lr)


def _stage(cfg: TrainConfig, step: int) -> int:
    return 1 if step < cfg.stage1_steps else 2


@torch.no_grad()
def validate(model: WaypointNet, bank: FieldBank, probability_loss: str = "squared") -> dict[str, float]:
    """Both losses and the paper's metrics on whole validation fields."""
    model.eval()
    est_losses, clu_losses, results = [], [], []
    for mask, wp, labels in zip(bank.masks, bank.waypoints, bank.labels, strict=True):
        target = encode(wp, labels, mask.shape)
        estimation, embedding = model(torch.from_numpy(mask.astype(np.float32))[None, None])
        est_target = torch.from_numpy(target.estimation)[None]
        est_losses.append(float(estimation_loss(estimation, est_target, probability=probability_loss)))
        clu_losses.append(float(contrastive_loss(embedding, torch.from_numpy(target.cluster)[None])))
        xy, conf, pred_labels = waypoints_from_outputs(estimation[0].numpy(), embedding[0].numpy())
        results.append(ImageEval(wp, labels, xy, conf, pred_labels))
    model.train()
    scores = evaluate(results, cluster_min_conf=CLUSTER_MIN_CONFIDENCE)
    return {
        "val_estimation_loss": float(np.mean(est_losses)),
        "val_clustering_loss": float(np.mean(clu_losses)),
        **scores,
    }


def save_weights(path: Path, model: WaypointNet, info: dict) -> None:
    """The small checkpoint that ships: weights, network config and where they came from."""
    tmp = path.with_suffix(".part")
    torch.save({"model": model.state_dict(), "network": asdict(model.cfg), "info": info}, tmp)
    tmp.replace(path)


def load_weights(path: Path, export_safe_mish: bool = False) -> tuple[WaypointNet, dict]:
    blob = torch.load(path, map_location="cpu", weights_only=True)
    model = WaypointNet(NetworkConfig(**{**blob["network"], "export_safe_mish": export_safe_mish}))
    model.load_state_dict(blob["model"])
    return model.eval(), blob.get("info", {})


class _StopRequest:
    """SIGTERM / SIGINT end the run at the next step boundary, with a checkpoint."""

    def __init__(self):
        self.requested = False
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._handle)

    def _handle(self, *_):
        self.requested = True


def train(cfg: TrainConfig) -> Path:
    torch.set_num_threads(cfg.threads)
    run = Path(cfg.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = WaypointNet()
    step, wall, best = 0, 0.0, {1: math.inf, 2: math.inf}
    optimizer, optimizer_stage = _optimizer(model, 1, cfg.lr), 1

    last = run / "last.pt"
    if last.is_file():
        state = torch.load(last, map_location="cpu", weights_only=False)
        step, wall, best = state["step"], state["wall_s"], state["best"]
        model.load_state_dict(state["model"])
        optimizer_stage = state["optimizer_stage"]
        optimizer = _optimizer(model, optimizer_stage, cfg.lr)
        optimizer.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        print(f"resuming {last} at step {step} (stage {_stage(cfg, step)}), {wall / 60:.1f} min trained")
    elif cfg.init_from:
        model.load_state_dict(load_weights(Path(cfg.init_from))[0].state_dict())
        print(f"starting from the weights of {cfg.init_from}")
    (run / "config.json").write_text(json.dumps(asdict(cfg), indent=2))

    train_bank = FieldBank(field_folder(cfg, "train"))
    val_bank = FieldBank(field_folder(cfg, "val"))
    info = {
        "generator_version": GENERATOR_VERSION,
        "train_data": f"{cfg.kind} fields, seed {cfg.train_seed}, {cfg.train_count} masks",
        "val_data": f"{cfg.kind} fields, seed {cfg.val_seed}, {cfg.val_count} masks",
    }

    def checkpoint() -> None:
        tmp = last.with_suffix(".part")
        torch.save(
            {
                "step": step,
                "wall_s": wall,
                "best": best,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "optimizer_stage": optimizer_stage,
                "numpy_rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "config": asdict(cfg),
            },
            tmp,
        )
        tmp.replace(last)

    log_path = run / "log.csv"
    log_fields = [
        "step",
        "stage",
        "lr",
        "loss",
        "wall_s",
        "val_estimation_loss",
        "val_clustering_loss",
        "AP_2",
        "AP_3",
        "AP_4",
        "AP_6",
        "AP_8",
        "adj_acc",
        "clust_err",
    ]
    new_log = not log_path.is_file()
    log_file = log_path.open("a", newline="")
    log = csv.DictWriter(log_file, log_fields, extrasaction="ignore")
    if new_log:
        log.writeheader()

    # The compiled module shares its parameters with ``model``; it sees one fixed crop shape, so
    # it compiles once (a minute or two) and is used for the stage-1 forward pass only.
    forward = torch.compile(model) if cfg.compile and cfg.crop else model
    stop = _StopRequest()
    started, first_step = time.monotonic() - wall, step
    bar = tqdm(total=cfg.total_steps, initial=step, desc="training", unit="step")
    while step < cfg.total_steps and not stop.requested:
        stage = _stage(cfg, step)
        if stage == 2 and optimizer_stage == 1:
            # Stage 2 builds on the best backbone, not on wherever stage 1 happened to stop.
            if (run / "best_stage1.pt").is_file():
                model.load_state_dict(load_weights(run / "best_stage1.pt")[0].state_dict())
            optimizer, optimizer_stage = _optimizer(model, 2, cfg.lr), 2
        lr = _learning_rate(cfg, step)
        for group in optimizer.param_groups:
            group["lr"] = lr

        # Stage 2 sees whole fields: a crop often holds one headland only, and the contrastive loss
        # needs both in view to learn to tell them apart.
        crop = cfg.crop if stage == 1 else 0
        x, est_target, cluster_target = train_bank.sample(rng, cfg.batch, crop, cfg.headland_crop_prob)
        if stage == 1:
            estimation, _ = forward(x)
            loss = estimation_loss(estimation, est_target, probability=cfg.probability_loss)
        else:
            with torch.no_grad():
                shared = model.features(x)
            loss = contrastive_loss(model.clustering_head(shared), cluster_target)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        step += 1
        wall = time.monotonic() - started
        bar.update(1)
        bar.set_postfix(stage=stage, loss=f"{loss.item():.4f}")
        row = {"step": step, "stage": stage, "lr": lr, "loss": loss.item(), "wall_s": round(wall, 1)}

        end_of_stage = step in (cfg.stage1_steps, cfg.total_steps)
        if step % cfg.val_every == 0 or end_of_stage:
            scores = validate(model, val_bank, cfg.probability_loss)
            row.update(scores)
            val_loss = scores["val_estimation_loss" if stage == 1 else "val_clustering_loss"]
            bar.write(f"step {step} stage {stage}: " + ", ".join(f"{k} {v:.4f}" for k, v in scores.items()))
            if val_loss < best[stage]:
                best[stage] = val_loss
                save_weights(
                    run / f"best_stage{stage}.pt",
                    model,
                    {**info, "step": step, "stage": stage, "wall_s": round(wall), **scores},
                )
        log.writerow(row)
        log_file.flush()
        if step % cfg.checkpoint_every == 0:
            checkpoint()
        if cfg.budget_min and wall >= cfg.budget_min * 60:
            bar.write(f"budget of {cfg.budget_min} min reached at step {step}")
            break
        if cfg.budget_steps and step - first_step >= cfg.budget_steps:
            break
    checkpoint()
    bar.close()
    log_file.close()
    return last


def config_from_args(args) -> TrainConfig:
    """A TrainConfig from an argparse namespace whose names match the dataclass fields."""
    given = {
        f.name: getattr(args, f.name) for f in fields(TrainConfig) if getattr(args, f.name, None) is not None
    }
    return TrainConfig(**given)
