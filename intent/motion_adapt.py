"""The motion estimator adapted to its operator by a few parameters, in closed form.

The per-person unknowns of the path model (``intent.motion``) are the reach gain, the bow and
the bow's direction: a grid of (gain, bow, angle) weighted by the population prior. After each
confirmed pick the operator's weights take the evidence of that reach under the confirmed cup
(Bayes' rule, tempered by ``temper`` because a person's bow also varies from reach to reach) and
keep a share ``floor`` of the population prior (so that no hypothesis is ever ruled out for
good). Nothing else changes; an update is a few array operations.

The state is one JSON file (``motion_adapter.json``): the weights (floats, written so that they
read back bit for bit), the number of reaches, the operator's name when known and the SHA-256
of the motion model it was made for.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from intent.motion import MotionModelConfig

STATE_NAME = "motion_adapter.json"
STATE_KIND = "teleop-intent/motion-adapter"


class MotionAdaptationError(ValueError):
    """A bad or mismatched motion adaptation state (one line)."""


def config_sha256(config: MotionModelConfig) -> str:
    return hashlib.sha256(json.dumps(config.to_json(), sort_keys=True).encode()).hexdigest()


class MotionAdapter:
    """One operator's weights over the motion model's (gain, bow, angle) grid."""

    def __init__(self, config: MotionModelConfig, temper: float = 0.5, floor: float = 0.05,
                 operator: str | None = None):
        if not (0 < temper <= 1 and 0 < floor < 1):
            raise MotionAdaptationError(f"temper must be in (0, 1] and floor in (0, 1), got {temper}, {floor}")
        self.config, self.temper, self.floor, self.operator = config, temper, floor, operator
        self.prior = config.prior()
        self.weights = self.prior.copy()
        self.n_reaches = 0
        self.update_s: list[float] = []

    def log_prior(self) -> np.ndarray:
        return np.log(self.weights)

    def add_reach(self, evidence: np.ndarray) -> float:
        """Learn from one confirmed reach: ``evidence`` (gain, bow, angle) its log-likelihood under
        the confirmed cup. Returns the update's wall time (s)."""
        t0 = time.perf_counter()
        evidence = np.asarray(evidence, float)
        if evidence.shape != self.weights.shape or not np.all(np.isfinite(evidence)):
            raise MotionAdaptationError(f"reach evidence must be finite, shape {self.weights.shape}")
        log_post = np.log(self.weights) + self.temper * evidence
        post = np.exp(log_post - log_post.max())
        self.weights = (1 - self.floor) * post / post.sum() + self.floor * self.prior
        self.n_reaches += 1
        dt = time.perf_counter() - t0
        self.update_s.append(dt)
        return dt

    # ------------------------------------------------------------------ state
    def save_state(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        payload = {"kind": STATE_KIND, "motion_config_sha256": config_sha256(self.config),
                   "operator": self.operator, "n_reaches": self.n_reaches, "temper": self.temper,
                   "floor": self.floor, "grid_shape": list(self.weights.shape),
                   "weights": [float(v) for v in self.weights.ravel()]}
        path = d / STATE_NAME
        tmp = d / f".{STATE_NAME}.partial"
        tmp.write_text(json.dumps(payload) + "\n")
        tmp.replace(path)
        return path

    @classmethod
    def load_state(cls, directory: str | Path, config: MotionModelConfig,
                   operator: str | None = None) -> MotionAdapter:
        path = Path(directory) / STATE_NAME
        if not path.is_file():
            other = " (it holds an IEN adaptation state: ien-adaptive's)" if (Path(directory) / "adapter.json").is_file() else ""
            raise MotionAdaptationError(f"{directory} holds no motion adaptation state ({STATE_NAME}){other}")
        try:
            raw = json.loads(path.read_text())
            if raw.get("kind") != STATE_KIND:
                raise ValueError(f"kind is not {STATE_KIND!r}")
            weights = np.asarray(raw["weights"], float).reshape(raw["grid_shape"])
            adapter = cls(config, float(raw["temper"]), float(raw["floor"]), raw.get("operator"))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
            raise MotionAdaptationError(f"{path} is not a motion adaptation state: {e}") from None
        if raw.get("motion_config_sha256") != config_sha256(config):
            raise MotionAdaptationError(f"{path} was made for another motion model (its config differs)")
        if weights.shape != adapter.weights.shape or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
            raise MotionAdaptationError(f"{path}: the weights must be {adapter.weights.shape}, finite and > 0")
        if operator is not None and adapter.operator not in (None, operator):
            raise MotionAdaptationError(f"{path} is operator {adapter.operator!r}'s state, not {operator!r}'s")
        adapter.weights, adapter.n_reaches = weights, int(raw["n_reaches"])
        return adapter
