"""The simulated eye tracker in the HMD: where a user looks before and during a reach, and what the
HMD's eye tracker reports of it. Model, prior and sources: docs/user-model.md ("Eye gaze").

The HMD shows the robot head camera's image with the camera's own field of view and the eye sits
where the camera is (``sim.user.perceived_target_m``), so a gaze direction in the HMD is a ray of
the robot camera and its point is a robot-image pixel (``hmd_to_robot_px`` for an HMD image's).
``simulate_gaze`` takes its own generator: ``sim.trial_maker`` keys it apart from the reach's, so
adding gaze leaves every other array of a trial bit for bit as it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.cli import Range
from sim.config_groups import from_settings, settings, settings_of
from sim.recording import GazeTrack

GAZE_PRE_S = 2.0  # gaze is kept from this long before the first hand frame (the tracker runs all the time)
ARM = -2  # what a glance at the robot's end effector looks at (cups are 0..N-1)
# the headsets of issue 34 and their eye-tracking rates (Hz); see docs/user-model.md for each figure
HEADSETS = {"quest_pro": 90.0, "vive_pro_eye": 120.0, "varjo": 200.0, "pico_4_pro": 90.0, "pupil_labs": 200.0}
# the study's tracker settings (issue 34): one flag name each wherever a trial is made (sim.record,
# scenarios.pickup, scenarios.sweep's grid), the GazeStyle setting it overrides over each user's own,
# and its range; a flag not given (None) keeps the user's own
TRACKER_SETTINGS = {"gaze_accuracy_deg": "accuracy_deg", "gaze_lead_s": "target_lead_s",
                    "gaze_lookahead_rate": "lookahead_rate"}
TRACKER_RANGES = {"gaze_accuracy_deg": Range(float, 0.0), "gaze_lead_s": Range(float, 0.0),
                  "gaze_lookahead_rate": Range(float, 0.0, 1.0)}
TRACKER_HELP = {"gaze_accuracy_deg": "the eye tracker's accuracy (deg, its constant offset) for every user",
                "gaze_lead_s": "the target fixation's mean lead over reach onset (s) for every user "
                               "(the trial-to-trial spread stays the user's)",
                "gaze_lookahead_rate": "the share of reaches with a look-ahead fixation on another cup, for every user"}


@dataclass(frozen=True)
class GazeBehaviour:
    """Where the eyes go: scanning fixations on the cups, the target fixation and its lead over
    reach onset, look-ahead and deliberation fixations on other cups, glances at the robot's arm,
    saccades and blinks."""

    target_lead_s: float = 0.5  # the target fixation starts this long before reach onset
    lead_sd_s: float = 0.10  # trial-to-trial sd of that lead
    fixation_s: float = 0.35  # mean duration of a scanning / look-ahead / glance fixation
    lookahead_rate: float = 0.2  # share of reaches with a look-ahead fixation on another cup
    deliberation_rate: float = 0.2  # share with a target -> other cup -> target switch before the final fixation
    arm_glance_rate_hz: float = 0.5  # glances per second at the end effector while the arm moves
    blink_rate_hz: float = 0.25
    blink_s: float = 0.15
    saccade_ms_per_deg: float = 2.2  # main sequence: duration = base + slope * amplitude
    saccade_base_ms: float = 21.0


@dataclass(frozen=True)
class EyeTracker:
    """What the headset's tracker adds: a constant offset (accuracy), sample noise (precision as
    RMS sample-to-sample distance), its rate, its latency and lost samples."""

    headset: str = "vive_pro_eye"
    accuracy_deg: float = 1.0
    precision_deg: float = 0.3
    rate_hz: float = 120.0
    latency_ms: float = 58.0
    dropout_rate: float = 0.03


@dataclass(frozen=True)
class GazeStyle:
    """One user's gaze and tracker, in groups; recordings store it flat (``gaze_style``)."""

    name: str = "default"
    behaviour: GazeBehaviour = field(default_factory=GazeBehaviour)
    tracker: EyeTracker = field(default_factory=EyeTracker)

    def to_json(self) -> dict:
        return dict(settings(self))

    @staticmethod
    def from_json(d: dict) -> GazeStyle:
        names = {s.name for s in settings_of(GazeStyle)}
        if set(d) - names:
            raise ValueError(f"gaze_style has unknown fields {sorted(set(d) - names)}")
        return from_settings(GazeStyle, d)

    def with_settings(self, **kw) -> GazeStyle:
        """This style with some settings changed, by flat name (``accuracy_deg=2.0``)."""
        return from_settings(GazeStyle, {**settings(self), **kw})


TRACKER_METAVARS = {"gaze_accuracy_deg": "DEG", "gaze_lead_s": "S", "gaze_lookahead_rate": "RATE"}


def add_tracker_flags(ap, nargs: str | None = None, default=None) -> None:
    """The eye tracker's study flags (sim.gaze.TRACKER_SETTINGS), one name each wherever a trial is
    made: ``sim.record``, ``scenarios.pickup`` (and live) and, as lists (``nargs="+"``), ``scenarios.sweep``'s grid."""
    group = ap.add_argument_group("eye tracker", "the simulated eye tracker, for every user (default: each user's own)")
    for name, rng in TRACKER_RANGES.items():
        group.add_argument("--" + name.replace("_", "-"), type=rng.argtype(), nargs=nargs, default=default,
                           metavar=TRACKER_METAVARS[name], help=f"{TRACKER_HELP[name]} ({rng})")


def tracker_settings(values) -> dict:
    """The tracker flags given (``{"gaze_accuracy_deg": 2.0, "gaze_lead_s": None, ...}``, by flag name)
    as the GazeStyle settings they override (``{"accuracy_deg": 2.0}``); the unset ones left out."""
    return {TRACKER_SETTINGS[k]: float(v) for k, v in values.items() if k in TRACKER_SETTINGS and v is not None}


def tracker_refusal(values) -> str | None:
    """The one-line refusal of the first tracker flag out of its range (None: all in range or unset)."""
    for name, rng in TRACKER_RANGES.items():
        v = values.get(name)
        if v is not None:
            why = rng.refusal("--" + name.replace("_", "-"), v)
            if why:
                return why
    return None


def sample_gaze_style(seed: int, name: str | None = None) -> GazeStyle:
    """A user's gaze from the population prior (docs/user-model.md); its own stream of ``seed``, so
    the user's reach style (``sim.user.sample_user_style(seed)``) is not touched."""
    rng = np.random.default_rng([int(seed), 0x6A2E])
    headset = list(HEADSETS)[int(rng.integers(len(HEADSETS)))]
    return from_settings(GazeStyle, dict(
        name=name or f"user-seed-{seed}",
        target_lead_s=float(rng.uniform(0.3, 0.7)), lead_sd_s=float(rng.uniform(0.05, 0.15)),
        fixation_s=float(rng.uniform(0.25, 0.45)), lookahead_rate=float(rng.uniform(0.1, 0.3)),
        deliberation_rate=float(rng.uniform(0.1, 0.3)), arm_glance_rate_hz=float(rng.uniform(0.3, 1.0)),
        blink_rate_hz=float(rng.uniform(0.1, 0.4)), blink_s=float(rng.uniform(0.1, 0.3)),
        headset=headset, rate_hz=HEADSETS[headset], accuracy_deg=float(rng.uniform(0.5, 1.5)),
        precision_deg=float(rng.uniform(0.1, 0.5)), latency_ms=float(rng.uniform(45.0, 81.0)),
        dropout_rate=float(rng.uniform(0.01, 0.10)),
    ))


def named_gaze_style(name: str) -> GazeStyle:
    """The gaze of a named user (``sim.user.NAMED_USERS``: the same seed as their reach style,
    another stream), or the defaults for ``default`` and any other name."""
    from sim.user import NAMED_USERS

    names = list(NAMED_USERS)
    return sample_gaze_style(1000 + names.index(name), name) if name in names else GazeStyle(name=name)


# ----------------------------------------------------------------------------- pixels and angles
def hmd_to_robot_px(px_hmd: np.ndarray, hmd_size: tuple[int, int], robot_size: tuple[int, int]) -> np.ndarray:
    """An HMD image point (column, row) as a robot-image pixel: the HMD shows the head camera's
    view with its field of view, so the two images differ only in scale (centres at integers)."""
    s = np.array(robot_size, float) / np.array(hmd_size, float)
    return (np.asarray(px_hmd, float) + 0.5) * s - 0.5


def fixation_points_px(points_world: np.ndarray, world_T_camera: np.ndarray, K: np.ndarray,
                       bboxes_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the eye lands on each cup (a world point per cup) as a robot pixel, and whether that
    cup is seen (in front of the camera and with a box in the image)."""
    cam_T_world = np.linalg.inv(world_T_camera)
    pc = np.asarray(points_world, float) @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    z = np.maximum(pc[:, 2:3], 1e-6)
    px = (pc / z) @ K.T
    return px[:, :2], (pc[:, 2] > 0) & (np.asarray(bboxes_px)[:, 0] >= 0)


def _angles(px: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Horizontal and vertical gaze angles (deg) of pixels."""
    return np.degrees(np.arctan((px - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]]))


def _pixels(angles_deg: np.ndarray, K: np.ndarray) -> np.ndarray:
    return np.tan(np.radians(angles_deg)) * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]


def reach_onset_s(kin: dict) -> float:
    """The reach's onset on the trial clock: the generator's, or (replayed paths) the first frame
    whose grip centre is 5 mm from its start."""
    if "onset_s" in kin:
        return float(kin["onset_s"])
    moved = np.linalg.norm(kin["grip_center_m"] - kin["grip_center_m"][0], axis=1) > 0.005
    return float(kin["t_s"][int(np.argmax(moved))]) if moved.any() else 0.0


# ----------------------------------------------------------------------------- where the eyes go
@dataclass(frozen=True)
class Fixation:
    start_s: float
    end_s: float
    px: tuple[float, float]
    on: int  # cup index, or ARM


class _Planner:
    """The fixation timeline of one trial (a list of Fixations, saccades in the gaps)."""

    def __init__(self, b: GazeBehaviour, K: np.ndarray, rng: np.random.Generator):
        self.b, self.K, self.rng = b, K, rng

    def duration(self) -> float:
        return max(0.08, float(self.rng.gamma(4.0, self.b.fixation_s / 4.0)))

    def saccade(self, a, c) -> float:
        amp = float(np.linalg.norm(_angles(np.array(a), self.K) - _angles(np.array(c), self.K)))
        return (self.b.saccade_base_ms + self.b.saccade_ms_per_deg * amp) / 1000.0

    def scan_back(self, fix: list[Fixation], t0: float, cups: list[int], pts, target: int, deliberate: bool) -> None:
        """Scanning fixations before the first of ``fix``, back to ``t0``: a walk over the seen
        cups (never the same twice in a row); with deliberation it ends target, other cup, then
        the first of ``fix``."""
        others = [c for c in cups if c != target]
        forced = [int(self.rng.choice(others)), target] if (deliberate and others) else []
        while fix[0].start_s > t0:
            nxt = fix[0].on
            pool = [c for c in cups if c != nxt] or cups
            cup = forced.pop(0) if forced else int(self.rng.choice(pool))
            end = fix[0].start_s - self.saccade(pts[cup], fix[0].px)
            fix.insert(0, Fixation(end - self.duration(), end, tuple(pts[cup]), cup))

    def interrupt(self, fix: list[Fixation], t: float, px, on: int) -> None:
        """A fixation on ``px`` at ``t`` cut into the fixation that holds t (skipped where it does not fit)."""
        i = next((k for k, f in enumerate(fix) if f.start_s <= t <= f.end_s), None)
        if i is None:
            return
        f, d = fix[i], self.duration()
        s1, s2 = self.saccade(f.px, px), self.saccade(px, f.px)
        if t - s1 - f.start_s < 0.05 or f.end_s - (t + d + s2) < 0.05:
            return
        fix[i:i + 1] = [Fixation(f.start_s, t - s1, f.px, f.on), Fixation(t, t + d, tuple(px), on),
                        Fixation(t + d + s2, f.end_s, f.px, f.on)]


def fixation_schedule(style: GazeStyle, rng: np.random.Generator, cup_px: np.ndarray, visible: np.ndarray,
                      target: int, onset_s: float, movement_s: float, K: np.ndarray, t0: float, t1: float,
                      arm: tuple[np.ndarray, np.ndarray] | None = None) -> list[Fixation]:
    """The fixations from ``t0`` to ``t1`` (trial clock, s) on the cups' points ``cup_px``.
    ``arm``: (times, end-effector pixels, NaN where the arm is still or unseen) for glances at the
    robot while it moves; None (a recording: the robot is still while the user reaches): none."""
    b = style.behaviour
    r_scan, r_event, r_arm = (np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, 3))
    plan, pts = _Planner(b, K, r_scan), np.asarray(cup_px, float)
    cups = [int(c) for c in np.flatnonzero(visible)] or [int(target)]
    others = [c for c in cups if c != target]
    u_delib, u_look, u_when = r_event.random(3)
    other = int(r_event.choice(others)) if others else int(target)
    t_target = onset_s - max(0.0, b.target_lead_s + b.lead_sd_s * float(r_event.normal()))
    fix = [Fixation(t_target, t1 + 1.0, tuple(pts[target]), int(target))]  # held to the grasp (Johansson)
    plan.scan_back(fix, t0 - 1.0, cups, pts, int(target), bool(u_delib < b.deliberation_rate))
    if others and u_look < b.lookahead_rate:  # during the reach, before the hand nears the cup
        lo, hi = t_target + b.fixation_s, onset_s + 0.7 * movement_s
        if hi > lo:
            plan.interrupt(fix, lo + u_when * (hi - lo), pts[other], other)
    if arm is not None:
        _arm_glances(plan, fix, r_arm, arm, t_target, t1, b.arm_glance_rate_hz)
    return fix


def _arm_glances(plan: _Planner, fix: list[Fixation], rng: np.random.Generator, arm, t_from: float, t1: float,
                 rate_hz: float) -> None:
    """Poisson glances at the end effector over the times it moves (after the target fixation starts)."""
    t_arm, px_arm = np.asarray(arm[0], float), np.asarray(arm[1], float)
    moving = np.isfinite(px_arm).all(1) & (t_arm >= t_from) & (t_arm <= t1)
    if not moving.any():
        return
    dt = float(np.median(np.diff(t_arm))) if len(t_arm) > 1 else 0.0
    n = min(int(rng.poisson(rate_hz * dt * int(moving.sum()))), int(moving.sum()))
    for k in np.sort(rng.choice(np.flatnonzero(moving), size=n, replace=False)):
        plan.interrupt(fix, float(t_arm[k]), px_arm[k], ARM)


# ----------------------------------------------------------------------------- what the tracker reports
def eye_px(fix: list[Fixation], t: np.ndarray) -> np.ndarray:
    """Where the eye points at times ``t``: the fixation's point, or on the way between two
    (a minimum-jerk saccade in the gap)."""
    starts = np.array([f.start_s for f in fix])
    ends = np.array([f.end_s for f in fix])
    pts = np.array([f.px for f in fix], float)
    i = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(fix) - 1)
    j = np.minimum(i + 1, len(fix) - 1)
    gap = np.maximum(starts[j] - ends[i], 1e-9)
    u = np.clip((t - ends[i]) / gap, 0.0, 1.0) * (j > i)
    u = u**3 * (10 - 15 * u + 6 * u * u)
    return pts[i] + u[:, None] * (pts[j] - pts[i])


def track(style: GazeStyle, rng: np.random.Generator, fix: list[Fixation], K: np.ndarray, size: tuple[int, int],
          t0: float, t1: float) -> GazeTrack:
    """The tracker's samples from ``t0`` to ``t1``: stamped when they arrive, so a sample at t
    reports the eye at t - latency; offset by the accuracy (a fixed direction per trial), noisy
    by the precision, lost in blinks, dropouts and off the image (NaN points, not valid)."""
    tr, b = style.tracker, style.behaviour
    r_time, r_noise, r_blink = (np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, 3))
    t = t0 + r_time.uniform(0, 1 / tr.rate_hz) + np.arange(int((t1 - t0) * tr.rate_hz) + 1) / tr.rate_hz
    t = t[t <= t1]
    t_eye = t - tr.latency_ms / 1000.0
    a = r_noise.uniform(0, 2 * math.pi)
    bias = tr.accuracy_deg * np.array([math.cos(a), math.sin(a)])
    # white noise of per-axis sd p/2 has an RMS sample-to-sample distance of p
    angles = _angles(eye_px(fix, t_eye), K) + bias + r_noise.normal(0, tr.precision_deg / 2, (len(t), 2))
    px = _pixels(angles, K)
    n_blinks = int(r_blink.poisson(b.blink_rate_hz * (t1 - t0 + 1.0)))
    starts = r_blink.uniform(t0 - 1.0, t1, n_blinks)
    lengths = b.blink_s * r_blink.uniform(0.7, 1.3, n_blinks)
    blink = ((t_eye[:, None] >= starts) & (t_eye[:, None] < starts + lengths)).any(1)
    w, h = size
    inside = (px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= h - 0.5)
    valid = ~blink & (r_time.random(len(t)) >= tr.dropout_rate) & inside
    px[~valid] = np.nan
    return GazeTrack(t, px, valid, style.to_json())


def simulate_gaze(style: GazeStyle, rng: np.random.Generator, cup_px: np.ndarray, visible: np.ndarray,
                  target: int, onset_s: float, movement_s: float, t_frames: np.ndarray, K: np.ndarray,
                  size: tuple[int, int], arm=None) -> GazeTrack:
    """One trial's gaze, from GAZE_PRE_S before its first hand frame to its last (``fixation_schedule``
    then ``track``; ``rng`` is the trial's gaze stream)."""
    r_fix, r_track = (np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, 2))
    t0, t1 = float(t_frames[0]) - GAZE_PRE_S, float(t_frames[-1])
    fix = fixation_schedule(style, r_fix, cup_px, visible, target, onset_s, movement_s, K, t0, t1, arm)
    return track(style, r_track, fix, K, size, t0, t1)
