"""The motion estimator adapted to its operator by a few parameters, in closed form.

The per-person unknowns of the path model (``intent.motion``) are the reach gain, the bow and
the bow's direction: a grid of (gain, bow, angle) weighted by the population prior. After each
confirmed pick, that reach's posterior over the grid (the population prior times the evidence of
its first ``MotionEstimator.adapt_frames`` frames under the confirmed cup, normalised) joins the
operator's running mean of posteriors, in which the population prior counts as
``prior_reaches`` reaches: the weights are the operator's typical (gain, bow, angle), not one
reach's (a person's bow varies from reach to reach, and a single reach's evidence is sharp).
Nothing else changes; an update is a few array operations.

The state is one JSON file (``motion_adapter.json``): the summed posteriors (floats, written so
that they read back bit for bit), the number of reaches, the operator's name when known and the
SHA-256 of the motion model it was made for.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from intent.motion import MotionModelConfig
from sim.checkpoint import CheckpointError, CheckpointFolder

STATE_NAME = "motion_adapter.json"
STATE_KIND = "teleop-intent/motion-adapter"


class MotionAdaptationError(ValueError):
    """A bad or mismatched motion adaptation state (one line)."""


def config_sha256(config: MotionModelConfig) -> str:
    return hashlib.sha256(json.dumps(config.to_json(), sort_keys=True).encode()).hexdigest()


class MotionAdapter:
    """One operator's weights over the motion model's (gain, bow, angle) grid."""

    def __init__(self, config: MotionModelConfig, prior_reaches: float = 2.0, operator: str | None = None):
        if not prior_reaches > 0:
            raise MotionAdaptationError(f"prior_reaches must be > 0, got {prior_reaches}")
        self.config, self.prior_reaches, self.operator = config, float(prior_reaches), operator
        self.prior = config.prior()
        self.posterior_sum = np.zeros_like(self.prior)
        self.n_reaches = 0
        self.update_s: list[float] = []

    @property
    def weights(self) -> np.ndarray:
        """The operator's weights over (gain, bow, angle)."""
        return (self.prior_reaches * self.prior + self.posterior_sum) / (self.prior_reaches + self.n_reaches)

    def log_prior(self) -> np.ndarray:
        return np.log(self.weights)

    def add_reach(self, evidence: np.ndarray) -> float:
        """Learn from one confirmed reach: ``evidence`` (gain, bow, angle) its log-likelihood under
        the confirmed cup. Returns the update's wall time (s)."""
        t0 = time.perf_counter()
        evidence = np.asarray(evidence, float)
        if evidence.shape != self.prior.shape or not np.all(np.isfinite(evidence)):
            raise MotionAdaptationError(f"reach evidence must be finite, shape {self.prior.shape}")
        log_post = np.log(self.prior) + evidence
        post = np.exp(log_post - log_post.max())
        self.posterior_sum = self.posterior_sum + post / post.sum()
        self.n_reaches += 1
        dt = time.perf_counter() - t0
        self.update_s.append(dt)
        return dt

    # ------------------------------------------------------------------ state
    def save_state(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        payload = {"kind": STATE_KIND, "motion_config_sha256": config_sha256(self.config),
                   "operator": self.operator, "n_reaches": self.n_reaches, "prior_reaches": self.prior_reaches,
                   "grid_shape": list(self.prior.shape),
                   "posterior_sum": [float(v) for v in self.posterior_sum.ravel()]}
        path = d / STATE_NAME
        tmp = d / f".{STATE_NAME}.partial"
        tmp.write_text(json.dumps(payload) + "\n")
        tmp.replace(path)
        return path

    @classmethod
    def load_state(cls, directory: str | Path, config: MotionModelConfig,
                   operator: str | None = None) -> MotionAdapter:
        d = Path(directory)
        other = " (it holds an IEN adaptation state: ien-adaptive's)" if (d / "adapter.json").is_file() else ""
        folder = CheckpointFolder("motion adaptation state", d, STATE_NAME, hint=other)
        path = folder.config_path
        try:
            raw = folder.read_config("kind", STATE_KIND, "a motion adaptation state")
            posterior_sum = np.asarray(raw["posterior_sum"], float).reshape(raw["grid_shape"])
            adapter = cls(config, float(raw["prior_reaches"]), raw.get("operator"))
            n_reaches = int(raw["n_reaches"])
        except CheckpointError as e:
            raise MotionAdaptationError(str(e)) from None
        except (KeyError, TypeError, ValueError) as e:
            raise MotionAdaptationError(f"{path} is not a motion adaptation state: {e}") from None
        if raw.get("motion_config_sha256") != config_sha256(config):
            raise MotionAdaptationError(f"{path} was made for another motion model (its config differs)")
        if posterior_sum.shape != adapter.prior.shape or not np.all(np.isfinite(posterior_sum)) \
                or np.any(posterior_sum < 0) or n_reaches < 0:
            raise MotionAdaptationError(f"{path}: posterior_sum must be {adapter.prior.shape}, finite and >= 0; "
                                        "n_reaches >= 0")
        if operator is not None and adapter.operator not in (None, operator):
            raise MotionAdaptationError(f"{path} is operator {adapter.operator!r}'s state, not {operator!r}'s")
        adapter.posterior_sum, adapter.n_reaches = posterior_sum, n_reaches
        return adapter
