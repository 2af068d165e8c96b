"""``--estimator gaze``: which perceived cup the operator looks at, from the HMD's eye tracker alone.

A goal filter over the perceived cups (docs/intent.md, "Gaze"). Each valid tracker sample is a
robot-image pixel (``sim.recording.GazeTrack``); its angular distance (deg) to each perceived cup's
box says how likely the eye is on that cup. The goal is a hidden cup that may change (switch rate);
the eye looks at the goal most of the time, at the other cups some of the time (scanning,
look-ahead) and elsewhere the rest (the arm, saccades). Samples are correlated within a fixation,
so a sample's evidence is weighted by the time it covers over ``dwell_tau_s``: the belief grows with
dwell time, not with the tracker's rate. Lost samples (blinks, dropouts, off the image) carry no
evidence; time still passes over them, so a long dropout relaxes the belief toward uniform. The
output mixes a ``lapse`` of uniform into the belief: a look elsewhere of the goal is always possible.

Gaze reaches an estimator through ``step(frame, gaze=...)`` only when it declares
``reads_gaze = True`` (``intent.estimators``): the samples that had arrived by the hand frame's
time and not before the previous frame's (``gaze_for_frame``), each sample once and none from the
future; ``gaze=None``: the recording has no gaze. Deterministic: no randomness anywhere.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from sim.recording import GazeTrack

MAX_SAMPLE_S = 0.05  # the most time one sample's evidence covers (a sample after a dropout stands for itself)


@dataclass(frozen=True)
class GazeFilterConfig:
    """The goal filter's model of where the eyes go. The defaults are a first guess from the
    population prior (docs/user-model.md, "Eye gaze"); ``--estimator gaze`` and ``gaze-fusion`` read
    the settings selected on simulated users from the gaze-fusion folder (``intent.gaze_calibrate``)."""

    sigma_deg: float = 1.5  # spread of the gaze about the looked-at cup's box (tracker accuracy + landing point)
    p_goal: float = 0.70  # share of the time the eye is on the goal cup
    p_elsewhere: float = 0.10  # ... on no cup (the arm, saccades); the rest on the other cups
    elsewhere_deg: float = 3.0  # a gaze this far from a cup is as likely "elsewhere" as on it
    dwell_tau_s: float = 0.10  # the dwell time worth one independent look
    switch_rate_hz: float = 2.0  # how often the goal may change (the scanning before the reach)
    lapse: float = 0.20  # uniform share of the output (look-ahead fixations on other cups)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"gaze filter {f.name} must be a finite number >= 0, got {v!r}")
        if self.sigma_deg <= 0 or self.dwell_tau_s <= 0:
            raise ValueError("gaze filter sigma_deg and dwell_tau_s must be > 0")
        if self.p_goal + self.p_elsewhere > 1 or self.lapse > 1:
            raise ValueError("gaze filter p_goal + p_elsewhere and lapse must be at most 1")

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(d: dict) -> GazeFilterConfig:
        known = {f.name for f in fields(GazeFilterConfig)}
        if not isinstance(d, dict) or set(d) - known:
            raise ValueError(f"unknown gaze filter settings {sorted(set(d) - known) if isinstance(d, dict) else d!r}")
        return GazeFilterConfig(**{k: float(v) for k, v in d.items()})


# ----------------------------------------------------------------------------- gaze as it arrives
def gaze_for_frame(track: GazeTrack | None, t_frames_s, k: int) -> GazeTrack | None:
    """The samples of ``track`` that arrived after hand frame k-1's time and by frame k's (all the
    earlier ones for frame 0): what the user side holds when it sends frame k. None without gaze."""
    if track is None:
        return None
    t = np.asarray(track.t_s)
    hi = int(np.searchsorted(t, float(t_frames_s[k]), side="right"))
    lo = 0 if k == 0 else int(np.searchsorted(t, float(t_frames_s[k - 1]), side="right"))
    return GazeTrack(t[lo:hi], np.asarray(track.px)[lo:hi], np.asarray(track.valid)[lo:hi], track.style)


def step_kwargs(estimator, track: GazeTrack | None, t_frames_s, k: int) -> dict:
    """The keywords of ``estimator.step`` for hand frame k: ``gaze`` for one that reads gaze, else none."""
    if not getattr(estimator, "reads_gaze", False):
        return {}
    return {"gaze": gaze_for_frame(track, t_frames_s, k)}


# ----------------------------------------------------------------------------- angles
def pixel_angles_deg(px: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Horizontal and vertical angles (deg) of the camera rays through pixels (..., 2) (as sim.gaze)."""
    return np.degrees(np.arctan((np.asarray(px, float) - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]]))


def box_angles_deg(boxes_px: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 4) boxes [x0, y0, x1, y1] (inclusive pixels) as angle ranges [ax0, ay0, ax1, ay1], the
    pixels' outer edges; each angle grows with its pixel coordinate, so a box stays a box."""
    b = np.asarray(boxes_px, float).reshape(-1, 4)
    lo = pixel_angles_deg(b[:, :2] - 0.5, K)
    hi = pixel_angles_deg(b[:, 2:] + 0.5, K)
    return np.concatenate([lo, hi], axis=1)


def distances_deg(angles: np.ndarray, boxes_deg: np.ndarray) -> np.ndarray:
    """(S, N) angular distance of each gaze direction (S, 2) to each box: 0 inside, else to its edge."""
    a = np.asarray(angles, float)[:, None, :]
    dx = np.maximum(0.0, np.maximum(boxes_deg[None, :, 0] - a[..., 0], a[..., 0] - boxes_deg[None, :, 2]))
    dy = np.maximum(0.0, np.maximum(boxes_deg[None, :, 1] - a[..., 1], a[..., 1] - boxes_deg[None, :, 3]))
    return np.hypot(dx, dy)


# ----------------------------------------------------------------------------- the filter
class GazeGoalFilter:
    """The belief over the perceived cups, advanced sample by sample (the module doc)."""

    def __init__(self, config: GazeFilterConfig, boxes_px: np.ndarray, perceived: list[int], K: np.ndarray):
        self.config, self.K = config, np.asarray(K, float)
        self.cups = list(perceived)
        self.boxes_deg = box_angles_deg(np.asarray(boxes_px)[self.cups], self.K) if self.cups else np.zeros((0, 4))
        self.belief = np.full(len(self.cups), 1.0 / max(len(self.cups), 1))
        self.t_last: float | None = None  # the time the belief is at
        self.n_valid = 0

    def _forget(self, t_s: float) -> None:
        """The goal may have changed since the belief's time: mix toward uniform."""
        if self.t_last is not None and t_s > self.t_last:
            keep = math.exp(-self.config.switch_rate_hz * (t_s - self.t_last))
            self.belief = keep * self.belief + (1 - keep) / len(self.cups)
        self.t_last = t_s if self.t_last is None else max(self.t_last, t_s)

    def log_likelihoods(self, px: np.ndarray) -> np.ndarray:
        """(S, N) log p(sample | goal = cup) of valid samples (S, 2), up to a constant per sample."""
        c, n = self.config, len(self.cups)
        look = np.exp(-0.5 * (distances_deg(pixel_angles_deg(px, self.K), self.boxes_deg) / c.sigma_deg) ** 2)
        elsewhere = math.exp(-0.5 * (c.elsewhere_deg / c.sigma_deg) ** 2)
        p_other = (1 - c.p_goal - c.p_elsewhere) / (n - 1) if n > 1 else 0.0
        others = look.sum(1, keepdims=True) - look
        return np.log(c.p_goal * look + p_other * others + c.p_elsewhere * elsewhere + 1e-300)

    def update(self, samples: GazeTrack) -> None:
        """Every sample of ``samples`` (in time order, each once), lost ones as time only."""
        if not self.cups or len(samples.t_s) == 0:
            return
        t, valid = np.asarray(samples.t_s, float), np.asarray(samples.valid, bool)
        t_valid = t[valid]
        if len(t_valid):
            # each valid sample's gap to the one before (the belief's time for the first): vectorised,
            # so that only the recursion itself runs per sample (the first frame reads ~2 s of them)
            t_prev = np.concatenate([[t_valid[0] if self.t_last is None else self.t_last], t_valid[:-1]])
            gap = np.maximum(t_valid - t_prev, 0.0)
            covers = np.minimum(gap, MAX_SAMPLE_S) if self.t_last is not None else \
                np.concatenate([[MAX_SAMPLE_S], np.minimum(gap[1:], MAX_SAMPLE_S)])
            keep = np.exp(-self.config.switch_rate_hz * gap)
            weight = covers / self.config.dwell_tau_s
            loglik = self.log_likelihoods(np.asarray(samples.px)[valid])
            lik = np.exp((loglik - loglik.max(1, keepdims=True)) * weight[:, None])  # (each row's best: 1, never all 0)
            self.belief = self._recursion(self.belief, keep, lik)
            self.t_last = float(t_valid[-1]) if self.t_last is None else max(self.t_last, float(t_valid[-1]))
            self.n_valid += len(t_valid)
        self._forget(float(t[-1]))

    @staticmethod
    def _recursion(belief: np.ndarray, keep: np.ndarray, lik: np.ndarray) -> np.ndarray:
        """b <- normalise(lik_j * (keep_j b + (1 - keep_j) / n)) for each sample j, in plain floats
        (two or three cups: numpy's per-call cost would be most of it)."""
        b, n = [float(v) for v in belief], len(belief)
        for k_j, l_j in zip(keep.tolist(), lik.tolist()):
            mix = (1.0 - k_j) / n
            b = [(k_j * bi + mix) * li for bi, li in zip(b, l_j)]
            total = sum(b)
            b = [bi / total for bi in b]
        return np.array(b)

    def probabilities(self, n_boxes: int) -> np.ndarray:
        """One value per box (zeros for the unperceived): the belief with its lapse of uniform."""
        p = np.zeros(n_boxes)
        if self.cups:
            p[self.cups] = (1 - self.config.lapse) * self.belief + self.config.lapse / len(self.cups)
        return p


class GazeEstimator:
    """The perceived cup the operator looks at, a goal filter over the eye tracker's samples (intent.gaze).

    Needs the robot camera's intrinsics (``perception.robot_intrinsics``). Without gaze, or before
    its first valid sample, equal probabilities over the perceived cups."""

    reads_gaze = True

    def __init__(self, config: GazeFilterConfig | None = None):
        self.config = config or GazeFilterConfig()
        self.filter: GazeGoalFilter | None = None

    def reset(self, perception) -> None:
        if perception.robot_intrinsics is None:
            raise ValueError("the gaze estimator needs the robot camera's intrinsics (perception.robot_intrinsics)")
        self.n_boxes = perception.n_cups
        self.filter = GazeGoalFilter(self.config, perception.cup_bboxes_px, perception.perceived,
                                     perception.robot_intrinsics)

    @property
    def has_evidence(self) -> bool:
        """A valid sample has been read this reach."""
        return self.filter is not None and self.filter.n_valid > 0

    def step(self, frame: np.ndarray, gaze: GazeTrack | None = None) -> np.ndarray:
        if gaze is not None:
            self.filter.update(gaze)
        return self.filter.probabilities(self.n_boxes)
