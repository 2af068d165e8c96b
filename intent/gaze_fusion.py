"""``--estimator gaze-fusion``: the gaze goal filter (``intent.gaze``) with the hand's best estimator.

A product of experts, as ``intent.fusion``: p(cup) proportional to p_hand(cup)^w_hand x
p_gaze(cup)^w_gaze over the perceived cups (each floored at ``intent.fusion.FLOOR``). The weights
and the gaze filter's settings are selected on simulated users only (``intent.gaze_calibrate``) and
stored in the folder's ``config.json`` with the hand estimator they were selected for, the data's
seed and the command that made them (docs/intent.md, "Gaze").

Until the reach has given a valid gaze sample (a recording without gaze, a tracker that lost the
eye) the output is the hand estimator's probabilities exactly, and the estimator says so once on
stderr.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from intent.fusion import fuse
from intent.gaze import GazeEstimator, GazeFilterConfig
from sim.checkpoint import CONFIG_NAME, CheckpointFolder

MODEL_TYPE = "teleop-intent/gaze-fusion"
HAND_ESTIMATORS = ("ien", "motion", "fusion")  # the hand estimators a gaze fusion may be made with


@dataclass(frozen=True)
class GazeFusionConfig:
    hand_estimator: str  # one of HAND_ESTIMATORS
    hand_checkpoint: str  # its folder (the IEN's, or motion's / fusion's), relative to the repository or absolute
    hand_weight: float
    gaze_weight: float
    gaze_filter: GazeFilterConfig = field(default_factory=GazeFilterConfig)


def save_gaze_fusion_config(directory: str | Path, config: GazeFusionConfig, **record) -> None:
    """``config.json`` of a gaze-fusion folder; ``record``: where it came from (data, command, metrics)."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    payload = {"model_type": MODEL_TYPE, "hand_estimator": config.hand_estimator,
               "hand_checkpoint": str(config.hand_checkpoint), "hand_weight": config.hand_weight,
               "gaze_weight": config.gaze_weight, "gaze_filter": config.gaze_filter.to_json(), **record}
    (Path(directory) / CONFIG_NAME).write_text(json.dumps(payload, indent=1) + "\n")


def load_gaze_fusion_config(directory: str | Path) -> GazeFusionConfig:
    """A gaze-fusion folder's ``config.json``, checked (``sim.checkpoint.CheckpointError``, one line)."""
    folder = CheckpointFolder("gaze-fusion", Path(directory))
    raw = folder.read_config("model_type", MODEL_TYPE, "a gaze-fusion config")
    try:
        weights = {k: raw[k] for k in ("hand_weight", "gaze_weight")}
        for k, v in weights.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{k} must be a finite number >= 0, got {v!r}")
        hand = raw["hand_estimator"]
        if hand not in HAND_ESTIMATORS:
            raise ValueError(f"hand_estimator {hand!r} is not one of {', '.join(HAND_ESTIMATORS)}")
        if not isinstance(raw["hand_checkpoint"], str):
            raise ValueError(f"hand_checkpoint must be a folder name, got {raw['hand_checkpoint']!r}")
        gaze_filter = GazeFilterConfig.from_json(raw.get("gaze_filter", {}))
    except KeyError as e:
        raise folder.fail(f"{CONFIG_NAME} is not a gaze-fusion config (missing {e})") from None
    except (TypeError, ValueError) as e:
        raise folder.fail(f"{CONFIG_NAME} is not a gaze-fusion config ({' '.join(str(e).split())})") from None
    return GazeFusionConfig(hand, raw["hand_checkpoint"], float(weights["hand_weight"]),
                            float(weights["gaze_weight"]), gaze_filter)


class GazeFusionEstimator:
    """The gaze goal filter with the hand's best estimator, a product of experts with learnt weights (intent.gaze_fusion).

    Without a valid gaze sample in the reach so far, the hand estimator's probabilities exactly."""

    reads_gaze = True

    def __init__(self, hand, config: GazeFusionConfig, name: str = "gaze-fusion"):
        self.hand, self.config, self.name = hand, config, name
        self.gaze = GazeEstimator(config.gaze_filter)
        self.modality = getattr(hand, "modality", "depth")
        self.last_heatmap = None
        self.reaches_without_gaze = 0  # reaches whose first frame came with no valid gaze sample
        self._told = False
        self._frames = 0

    def reset(self, perception) -> None:
        self.hand.reset(perception)
        self.gaze.reset(perception)
        self._frames = 0

    def confirmed(self, cup: int) -> None:
        if hasattr(self.hand, "confirmed"):
            self.hand.confirmed(cup)

    def finish(self) -> None:
        if callable(getattr(self.hand, "finish", None)):
            self.hand.finish()

    def step(self, frame: np.ndarray, gaze=None) -> np.ndarray:
        p_hand = self.hand.step(frame)
        self.last_heatmap = getattr(self.hand, "last_heatmap", None)
        p_gaze = self.gaze.step(frame, gaze=gaze)
        self._frames += 1
        if not self.gaze.has_evidence:
            if self._frames == 1:
                self._note_no_gaze(gaze is None)
            return p_hand
        return fuse(p_hand, p_gaze, self.config.hand_weight, self.config.gaze_weight)

    def _note_no_gaze(self, no_track: bool) -> None:
        self.reaches_without_gaze += 1
        if not self._told:  # once per run: every such reach is alike
            self._told = True
            why = "the recording has no gaze" if no_track else "no valid gaze sample by hand frame 1"
            print(f"{self.name}: {why}: the hand estimator ({self.config.hand_estimator}) alone until a valid "
                  "sample (said once)", file=sys.stderr)
