"""Does the exported file compute what the checkpoint computes? onnxruntime against torch eager.

The torch side runs the checkpoint as trained (``nn.Mish``), so one comparison covers both the
exp-form Mish swap and the export itself. Masks are real dev masks (when ``shared/data`` is there)
and synthetic fields, each resized to every size of the check: square and non-square, smaller and
larger than the 800 px training fields.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import torch

from headland.edge.inference import INPUT_NAME, OUTPUT_NAMES
from headland.edge.labelled import read_mask_png
from headland.models.fields import generate_field
from headland.models.network import WaypointNet

DEFAULT_SIZES: tuple[tuple[int, int], ...] = ((800, 800), (640, 960), (1200, 800))  # (H, W) px
SYNTHETIC_SEED = 7  # not a training seed: the check should see fields the model did not


@dataclass(frozen=True)
class ParityCheck:
    """What to compare and how close is close enough: |ort - torch| <= atol + rtol * |torch|.

    float32 convolutions summed in a different order differ by about 1e-6 here; the exp-form Mish
    adds about 1e-7. The bounds leave room for that and catch any real divergence.
    """

    sizes: Sequence[tuple[int, int]] = DEFAULT_SIZES
    data_root: Path | None = Path("../shared/data")
    real_masks: int = 2  # first mask of this many dev folders
    synthetic_masks: int = 2
    atol: float = 1e-4
    rtol: float = 1e-3


@dataclass
class ParityReport:
    """Worst deviations seen, per output, and the comparisons that broke the tolerance."""

    compared: int = 0
    max_abs: dict[str, float] = field(default_factory=lambda: dict.fromkeys(OUTPUT_NAMES, 0.0))
    failures: list[str] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.compared > 0 and not self.failures

    def summary(self) -> str:
        worst = ", ".join(f"{name} {value:.2e}" for name, value in self.max_abs.items())
        return f"{self.compared} comparisons ({', '.join(self.sources)}): max |ort - torch| {worst}"


def check_masks(check: ParityCheck) -> Iterator[tuple[str, np.ndarray]]:
    """(name, bool mask) pairs at their native 800x800 size."""
    root = check.data_root
    folders = sorted(root.glob("*-dev")) if root is not None and root.is_dir() else []
    for folder in folders[: check.real_masks]:
        first = min(folder.glob("*.png"), default=None)
        if first is not None:
            yield f"{folder.name}/{first.stem}", read_mask_png(first)
    for index in range(check.synthetic_masks):
        kind = ("straight", "curved")[index % 2]
        yield f"synthetic {kind} #{index}", generate_field(SYNTHETIC_SEED, index, kind).mask


def resize(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    return cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)


@torch.no_grad()
def compare(session: ort.InferenceSession, reference: WaypointNet, check: ParityCheck) -> ParityReport:
    report = ParityReport()
    reference.eval()
    for name, mask in check_masks(check):
        report.sources.append(name)
        for size in check.sizes:
            x = resize(mask, size).astype(np.float32)[None, None]
            ours = session.run(list(OUTPUT_NAMES), {INPUT_NAME: x})
            theirs = [t.numpy() for t in reference(torch.from_numpy(x))]
            report.compared += 1
            for out_name, a, b in zip(OUTPUT_NAMES, ours, theirs, strict=True):
                if a.shape != b.shape:
                    report.failures.append(
                        f"{name} at {size[0]}x{size[1]}: {out_name} shape {a.shape} != {b.shape}"
                    )
                    continue
                deviation = np.abs(a - b)
                report.max_abs[out_name] = max(report.max_abs[out_name], float(deviation.max()))
                excess = deviation - (check.atol + check.rtol * np.abs(b))
                if (excess > 0).any():
                    report.failures.append(
                        f"{name} at {size[0]}x{size[1]}: {out_name} off by up to {deviation.max():.2e} "
                        f"(tolerance {check.atol:g} + {check.rtol:g} * |torch|)"
                    )
    return report
