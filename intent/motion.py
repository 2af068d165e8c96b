"""Goal inference from the hand's 3-D track: which perceived cup is the reach heading for?

A Bayesian goal filter (docs/intent.md). Every frame the hand's position comes from the D435's
depth (``sim.hand_track``); every perceived cup is where the operator sees it through the HMD.

The HMD registration (the set-up's calibration, ``sim.user.perceived_target_m``): a point keeps
its ray from the robot camera to the operator's eye, at ``reach_gain`` times its distance (an
unknown of the person, 0.86-0.98), within the arm's reach from the shoulder. In the D435 frame
(mounted on the HMD, ``sim.user.EYE_T_D435``) that gives each cup's goal for each gain.

A reach toward goal g from the rest point x0 is a path that leaves the straight chord and comes
back to it: x(s) = x0 + s (g - x0) + 4 c |g - x0| s (1 - s) b(a), s in [0, 1], with c the
person's bow (the path's largest deviation over its length) and b(a) the bow's direction, turned
by a about the chord from "up" (the room's vertical seen from the HMD). The likelihood of the
track so far under (g, gain, c, a) is Gaussian in each frame's distance to that path; c, a and
the gain are summed out over a grid weighted by the operator's prior (the population's, or one
adapted to this operator: ``intent.motion_adapt``). The probability of each cup is its share of
the evidence (uniform prior over the perceived cups).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sim.checkpoint import CONFIG_NAME, CheckpointFolder
from sim.hand_track import HandTrackConfig, HandTracker, intrinsics_for
from sim.user import ARM_FOREARM_M, ARM_UPPER_M, EYE_T_D435, UserStyle, room_T_hand_camera, shoulder_m

MIN_HANDLE_PIXELS = 4  # as the user's own grasp rule (sim.user.grasp_type_for)


@dataclass(frozen=True)
class MotionModelConfig:
    """The path model's grid and noise; the defaults are the population prior."""

    gains: tuple[float, ...] = (0.86, 0.92, 0.98)
    bows: tuple[float, ...] = (0.06, 0.14, 0.22, 0.30, 0.38)
    bow_prior: tuple[float, ...] = (0.5, 1.0, 1.0, 1.0, 0.5)  # relative weights of ``bows``
    bow_angles_rad: tuple[float, ...] = (-0.8, -0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8)
    path_samples: int = 80
    noise_m: float = 0.008  # track noise, metres
    noise_fraction: float = 0.10  # model error grows with the distance moved
    min_move_m: float = 0.01  # frames closer than this to the rest point carry no evidence
    track_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the track point's offset from
    # the grip at the reach's end (D435 frame)
    track_drift_m: tuple[tuple[float, float, float], ...] = ()  # per frame since the first: how far
    # the track point has moved against the grip (the hand turns and opens); the last holds after
    # its end. Both are the tracker's calibration on simulated people (intent.motion_calibrate).

    def to_json(self) -> dict:
        return {k: _lists(v) for k, v in asdict(self).items()}

    @staticmethod
    def from_json(d: dict) -> MotionModelConfig:
        known = MotionModelConfig.__dataclass_fields__
        unknown = set(d) - set(known)
        if unknown:
            raise ValueError(f"motion model config has unknown fields {sorted(unknown)}")
        cfg = MotionModelConfig(**{k: _tuples(v) for k, v in d.items()})
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if len(self.bow_prior) != len(self.bows):
            raise ValueError(f"bow_prior has {len(self.bow_prior)} weights for {len(self.bows)} bows")
        if min(self.gains + self.bow_prior) <= 0 or self.noise_m <= 0 or self.noise_fraction < 0:
            raise ValueError("gains, bow_prior and noise_m must be > 0, noise_fraction >= 0")
        if any(len(row) != 3 for row in self.track_drift_m) or len(self.track_offset_m) != 3:
            raise ValueError("track_offset_m and each track_drift_m row are (x, y, z)")

    def drift(self, frame: int) -> np.ndarray:
        if not self.track_drift_m:
            return np.zeros(3)
        return np.asarray(self.track_drift_m[min(frame, len(self.track_drift_m) - 1)], float)

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        return len(self.gains), len(self.bows), len(self.bow_angles_rad)

    def prior(self) -> np.ndarray:
        """Population prior over (gain, bow, angle), normalised."""
        w = np.ones(self.grid_shape) * np.asarray(self.bow_prior)[None, :, None]
        return w / w.sum()


def _lists(v):
    return [_lists(x) for x in v] if isinstance(v, (tuple, list)) else v


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, (tuple, list)) else v


# ----------------------------------------------------------------------------- the cups as seen
def cup_grasp_points_camera_m(affordance: np.ndarray, cup_bboxes_px: np.ndarray, depth_mm: np.ndarray,
                              intrinsics: np.ndarray) -> np.ndarray:
    """Per cup box, where the operator's fingers will close, in the robot camera's frame (N, 3):
    the handle's visible pixels when there are enough of them, else the body's (their median
    pixel and depth); NaN rows for boxes with no cup or no depth."""
    k = np.asarray(intrinsics, float)
    out = np.full((len(cup_bboxes_px), 3), np.nan)
    for i, (x0, y0, x1, y1) in enumerate(np.asarray(cup_bboxes_px).tolist()):
        if x0 < 0:
            continue
        aff = np.asarray(affordance)[y0:y1 + 1, x0:x1 + 1]
        z = np.asarray(depth_mm)[y0:y1 + 1, x0:x1 + 1].astype(float) / 1000.0
        part = (aff == 3) & (z > 0)
        if part.sum() < MIN_HANDLE_PIXELS:
            part = (aff > 0) & (z > 0)
        if not part.any():
            continue
        ys, xs = np.nonzero(part)
        u, v, d = np.median(xs) + x0, np.median(ys) + y0, float(np.median(z[part]))
        out[i] = [(u - k[0, 2]) * d / k[0, 0], (v - k[1, 2]) * d / k[1, 1], d]
    return out


@dataclass(frozen=True)
class HMDGeometry:
    """The set-up's calibration: the HMD eye and the D435 on it, for the nominal person."""

    camera_T_eye: np.ndarray = field(default_factory=lambda: np.linalg.inv(EYE_T_D435))
    shoulder_m: np.ndarray = field(default_factory=lambda: _nominal_shoulder())
    up: np.ndarray = field(default_factory=lambda: _nominal_up())
    arm_reach_m: float = 0.95 * (ARM_UPPER_M + ARM_FOREARM_M + 0.08)

    def goals(self, points_robot_camera_m: np.ndarray, gains: tuple[float, ...]) -> np.ndarray:
        """(N, 3) robot-camera points -> (G, N, 3) perceived goals in the D435 frame, one per gain."""
        out = []
        for g in gains:
            eye = g * np.asarray(points_robot_camera_m, float)
            p = eye @ self.camera_T_eye[:3, :3].T + self.camera_T_eye[:3, 3]
            v = p - self.shoulder_m
            n = np.linalg.norm(v, axis=-1, keepdims=True)
            out.append(np.where(n > self.arm_reach_m, self.shoulder_m + v * (self.arm_reach_m / np.maximum(n, 1e-9)), p))
        return np.stack(out)


def _nominal_camera_T_room() -> np.ndarray:
    return np.linalg.inv(room_T_hand_camera(UserStyle()))


def _nominal_shoulder() -> np.ndarray:
    t = _nominal_camera_T_room()
    return t[:3, :3] @ shoulder_m(UserStyle()) + t[:3, 3]


def _nominal_up() -> np.ndarray:
    return _nominal_camera_T_room()[:3, :3] @ np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- the path model
class MotionGoalModel:
    """Path hypotheses for one reach and the evidence of each frame (log-likelihoods)."""

    def __init__(self, config: MotionModelConfig, goals_m: np.ndarray, start_m: np.ndarray, up: np.ndarray):
        """goals_m (G, N, 3) per gain and cup (NaN rows: unseen cups), start_m (3,) the rest point."""
        self.config = config
        self.start_m = np.asarray(start_m, float)
        self.paths = self._paths(goals_m + np.asarray(config.track_offset_m), up)  # (G, B, A, N, S, 3)
        self.valid = np.all(np.isfinite(goals_m[0]), axis=-1)  # (N,)

    def _paths(self, goals: np.ndarray, up: np.ndarray) -> np.ndarray:
        cfg = self.config
        s = np.linspace(0.0, 1.0, cfg.path_samples)
        chord = np.nan_to_num(goals - self.start_m)  # (G, N, 3)
        length = np.linalg.norm(chord, axis=-1, keepdims=True)
        u = chord / np.maximum(length, 1e-9)
        n = up - (u @ up)[..., None] * u
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9)
        b = np.cross(u, n)
        a = np.asarray(cfg.bow_angles_rad)
        bow_dir = np.cos(a)[:, None, None] * n[:, None] + np.sin(a)[:, None, None] * b[:, None]  # (G, A, N, 3)
        line = self.start_m + s[:, None] * chord[:, :, None, :]  # (G, N, S, 3)
        bump = 4 * s * (1 - s)  # (S,)
        c = np.asarray(cfg.bows)
        offset = (c[None, :, None, None, None, None] * length[:, None, None, :, :, None]
                  * bump[None, None, None, None, :, None] * bow_dir[:, None, :, :, None, :])
        return line[:, None, None] + offset

    def frame_log_likelihood(self, position_m: np.ndarray) -> np.ndarray:
        """(G, B, A, N) evidence of one tracked position; zeros when it tells nothing."""
        shape = self.paths.shape[:4]
        moved = float(np.linalg.norm(np.asarray(position_m) - self.start_m))
        if not np.all(np.isfinite(position_m)) or moved < self.config.min_move_m:
            return np.zeros(shape)
        d2 = np.min(np.sum((self.paths - position_m) ** 2, axis=-1), axis=-1)
        sigma = self.config.noise_m + self.config.noise_fraction * moved
        return -0.5 * d2 / sigma**2


def goal_posterior(log_likelihood: np.ndarray, log_prior: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(G, B, A, N) summed evidence and (G, B, A) log prior -> (N,) cup probabilities."""
    x = log_likelihood + log_prior[..., None]
    x = x.reshape(-1, x.shape[-1])
    m = x.max(0)
    log_ev = m + np.log(np.exp(x - m).sum(0))
    log_ev = np.where(valid, log_ev, -np.inf)
    if not np.any(valid):
        return np.zeros(len(valid))
    p = np.exp(log_ev - log_ev[valid].max())
    return p / p.sum()


MODEL_TYPE = "teleop-intent/motion"


def load_motion_config(directory: str | Path) -> MotionModelConfig:
    """A motion model folder's ``config.json`` (``sim.checkpoint.CheckpointError`` naming the problem)."""
    folder = CheckpointFolder("motion model", Path(directory))
    raw = folder.read_config("model_type", MODEL_TYPE, "a motion model config")
    try:
        return MotionModelConfig.from_json(raw.get("model", {}))
    except (TypeError, ValueError) as e:
        raise folder.fail(str(e)) from None


def save_motion_config(directory: str | Path, config: MotionModelConfig, **record) -> None:
    """``config.json``: the model and what made it (data, command, metrics)."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    payload = {"model_type": MODEL_TYPE, "model": config.to_json(), **record}
    (Path(directory) / CONFIG_NAME).write_text(json.dumps(payload, indent=1) + "\n")


class MotionEstimator:
    """The hand's 3-D track from the depth stream, goal inference over the perceived cups (intent.motion).

    ``reset`` needs the robot's depth image and intrinsics in the perception (the cups' rays);
    ``step`` takes the hand depth frame (uint16 mm, the recordings' geometry). ``log_prior`` over
    the (gain, bow, angle) grid is the operator's: the population's unless an adapter sets it."""

    modality = "depth"
    adapt_frames = 20  # the frames after the hand is first seen whose evidence an adapter learns from

    def __init__(self, config: MotionModelConfig | None = None, track: HandTrackConfig | None = None,
                 geometry: HMDGeometry | None = None):
        self.config = config or MotionModelConfig()
        self.track_config = track or HandTrackConfig()
        self.geometry = geometry or HMDGeometry()
        self.log_prior = np.log(self.config.prior())
        self.last_probabilities: np.ndarray | None = None
        self.track: list[np.ndarray] = []
        self.goals_m: np.ndarray | None = None
        self.model: MotionGoalModel | None = None
        self.operator = None  # an intent.motion_adapt.MotionAdapter: adapts to its operator when set
        self._evidence = None

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> MotionEstimator:
        return cls(load_motion_config(directory))

    def reset(self, perception) -> None:
        if perception.robot_depth_mm is None or perception.robot_intrinsics is None:
            raise ValueError("the motion estimator needs the robot camera's depth image and intrinsics")
        points = cup_grasp_points_camera_m(perception.affordance, perception.cup_bboxes_px,
                                           perception.robot_depth_mm, perception.robot_intrinsics)
        seen = np.zeros(len(points), bool)
        seen[perception.perceived] = True
        self.reset_cups(np.where(seen[:, None], points, np.nan))

    def reset_cups(self, points_camera_m: np.ndarray) -> None:
        """A new reach toward these cups (robot-camera grasp points, NaN rows: not perceived)."""
        points = np.array(points_camera_m, float)
        self._seen = np.all(np.isfinite(points), axis=1)
        self.goals_m = self.geometry.goals(points, self.config.gains)
        self._tracker: HandTracker | None = None
        self.model, self._evidence, self._first_frame = None, None, 0
        self._early_evidence: np.ndarray | None = None
        self.track = []
        if self.operator is not None:
            self.log_prior = self.operator.log_prior()

    def step(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.ndim != 2 or frame.dtype != np.uint16:
            raise ValueError(f"the motion estimator reads hand depth (H, W) uint16 mm, got {frame.dtype} {frame.shape}")
        if self._tracker is None:
            self._tracker = HandTracker(intrinsics_for(frame.shape[1], frame.shape[0]), self.track_config)
        obs = self._tracker.step(frame)
        return self.observe(obs.hand_m, obs.valid)

    def observe(self, hand_m: np.ndarray, valid: bool) -> np.ndarray:
        """One tracked hand position (``sim.hand_track``'s ``hand_m``) -> the cups' probabilities."""
        if self.model is None and valid:
            self.model = MotionGoalModel(self.config, self.goals_m, hand_m, self.geometry.up)
            self._evidence = np.zeros(self.model.paths.shape[:4])
            self._first_frame = len(self.track)
        position = hand_m - self.config.drift(len(self.track) - self._first_frame)
        self.track.append(position)
        if self.model is not None:
            self._evidence += self.model.frame_log_likelihood(position)
            if len(self.track) - self._first_frame == self.adapt_frames:
                self._early_evidence = self._evidence.copy()
            p = goal_posterior(self._evidence, self.log_prior, self._seen)
        else:
            p = np.where(self._seen, 1.0 / max(self._seen.sum(), 1), 0.0)
        self.last_probabilities = p
        return p

    def confirmed(self, cup: int) -> None:
        """The operator confirmed ``cup``: with an adapter, learn from this reach (closed form)."""
        if self.operator is not None and self._evidence is not None and 0 <= cup < self._evidence.shape[-1] \
                and self._seen[cup]:
            evidence = self._early_evidence if self._early_evidence is not None else self._evidence
            self.operator.add_reach(evidence[..., cup])

    def evidence(self) -> np.ndarray | None:
        """(G, B, A, N) log-likelihood of the reach so far (None before the hand was seen)."""
        return None if self._evidence is None else self._evidence.copy()
