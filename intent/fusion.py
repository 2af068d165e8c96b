"""``--estimator fusion``: the motion estimate and the IEN's, as one estimator.

A product of experts with learnt weights: p(cup) proportional to p_motion(cup)^w_motion x
p_ien(cup)^w_ien over the perceived cups (each expert floored at ``FLOOR`` so that one expert's
zero cannot veto), the weights chosen on simulated people (``intent.motion_calibrate``) and
stored with the two checkpoints they were fitted for in the fusion folder's ``config.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.checkpoint import CONFIG_NAME, CheckpointFolder

FLOOR = 1e-3
MODEL_TYPE = "teleop-intent/fusion"


def fuse(p_motion: np.ndarray, p_ien: np.ndarray, motion_weight: float, ien_weight: float) -> np.ndarray:
    """(..., N) probabilities of both experts -> the fused (..., N), zero where both are zero."""
    pm, pi = np.asarray(p_motion, float), np.asarray(p_ien, float)
    support = (pm > 0) | (pi > 0)
    log = motion_weight * np.log(np.maximum(pm, FLOOR)) + ien_weight * np.log(np.maximum(pi, FLOOR))
    log = np.where(support, log, -np.inf)
    m = np.max(np.where(support, log, -np.inf), axis=-1, keepdims=True)
    e = np.where(support, np.exp(log - np.where(np.isfinite(m), m, 0)), 0.0)
    total = e.sum(-1, keepdims=True)
    return np.divide(e, total, out=np.zeros_like(e), where=total > 0)


@dataclass(frozen=True)
class FusionConfig:
    motion_weight: float
    ien_weight: float
    ien_checkpoint: str  # relative to the repository, or absolute
    motion_checkpoint: str


def save_fusion_config(directory: str | Path, *, motion_weight: float, ien_weight: float, ien_checkpoint: str,
                       motion_checkpoint: str, **record) -> None:
    Path(directory).mkdir(parents=True, exist_ok=True)
    payload = {"model_type": MODEL_TYPE, "motion_weight": motion_weight, "ien_weight": ien_weight,
               "ien_checkpoint": str(ien_checkpoint), "motion_checkpoint": str(motion_checkpoint), **record}
    (Path(directory) / CONFIG_NAME).write_text(json.dumps(payload, indent=1) + "\n")


def load_fusion_config(directory: str | Path) -> FusionConfig:
    """A fusion folder's ``config.json`` (``sim.checkpoint.CheckpointError`` naming the problem)."""
    folder = CheckpointFolder("fusion", Path(directory))
    raw = folder.read_config("model_type", MODEL_TYPE, "a fusion config")
    try:
        cfg = FusionConfig(float(raw["motion_weight"]), float(raw["ien_weight"]), str(raw["ien_checkpoint"]),
                           str(raw["motion_checkpoint"]))
    except (KeyError, TypeError, ValueError) as e:
        raise folder.fail(f"{CONFIG_NAME} is not a fusion config ({type(e).__name__}: {e})") from None
    if min(cfg.motion_weight, cfg.ien_weight) < 0:
        raise folder.fail("the weights must be >= 0")
    return cfg


def resolve_checkpoint(path: str, base: Path) -> Path:
    """A checkpoint named in a config: as given if it exists, else relative to ``base``'s parents."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    base = Path(base).resolve()
    for parent in (base, *base.parents):
        if (parent / p).exists():
            return parent / p
    return p


class FusionEstimator:
    """The motion estimate and the IEN's, a product of experts with learnt weights (intent.fusion).

    Built by ``intent.estimators.make_estimator("fusion")``; ``modality`` is depth: both read the
    hand depth frame."""

    modality = "depth"

    def __init__(self, ien, motion, config: FusionConfig):
        self.ien, self.motion, self.config = ien, motion, config
        self.last_heatmap = None

    def reset(self, perception) -> None:
        self.motion.reset(perception)
        self.ien.reset(perception)

    def confirmed(self, cup: int) -> None:
        self.motion.confirmed(cup)

    def step(self, frame: np.ndarray) -> np.ndarray:
        p_motion = self.motion.step(frame)
        p_ien = self.ien.step(frame)
        self.last_heatmap = self.ien.last_heatmap
        return fuse(p_motion, p_ien, self.config.motion_weight, self.config.ien_weight)
