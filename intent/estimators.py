"""Pluggable intent estimators: which cup is the user reaching for, frame by frame?

The protocol (``IntentEstimator``) is two calls. ``reset(perception)`` once per episode with
what the robot perceives at the start (``Perception``), then ``step(frame) -> probabilities``
for each hand frame as it arrives (in order, each once). The probabilities are one value per
perceived cup box (``perception.cup_bboxes_px`` rows, -1 rows included), each in [0, 1],
finite, summing to at most 1 (+ ``SUM_TOLERANCE``): the rest is "no cup"
(``check_probabilities``).

Optional attributes, read with ``getattr`` (default in brackets):

- ``needs_target`` [False]: True only for robustness tests; the caller then fills
  ``perception.target`` (the cup the user will confirm). Other estimators are never told.
- ``modality`` ["depth"]: the hand frame read: "depth" (uint16 mm), anything else RGB (uint8).
- ``last_heatmap`` [None]: the latest (H, W) heatmap over the robot image (video overlay).
- ``reads_gaze`` [False]: True for an estimator of the HMD's eye tracker (``gaze``, ``gaze-fusion``):
  the caller then steps it as ``step(frame, gaze=samples)``, ``samples`` the ``sim.recording.GazeTrack``
  of the samples that arrived after the previous hand frame's time and by this one's
  (``intent.gaze.gaze_for_frame``: never a later one), or None where the recording has no gaze.

``make_estimator(name)`` builds a built-in (``BUILTIN``) or loads ``module:Class``, a
user's class constructed with no arguments. Bad names and bad output raise ``EstimatorError``
with a one-line message.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from intent.fusion import FusionEstimator, load_fusion_config, resolve_checkpoint
from intent.gaze import GazeEstimator
from intent.gaze_fusion import GazeFusionEstimator, load_gaze_fusion_config
from intent.motion import MotionEstimator

if TYPE_CHECKING:
    from intent.streaming import StreamingEstimator

SUM_TOLERANCE = 1e-3  # probabilities may sum to 1 + this (rounding), no more


class EstimatorError(ValueError):
    """A bad estimator name, a user's estimator that cannot be loaded, or bad output."""


@dataclass(frozen=True, eq=False)
class Perception:
    """What an estimator's ``reset`` receives: the robot's perception at the episode start."""

    affordance: np.ndarray  # (H, W) affordance labels of the robot's view (intent.ien.scene_inputs)
    cup_bboxes_px: np.ndarray  # (N, 4) cup boxes [x0, y0, x1, y1] inclusive; -1 rows: no cup
    cup_positions_m: tuple[np.ndarray | None, ...]  # per box: bottom centre (world), None where unseen
    robot_base_xy: np.ndarray  # (2,) world, at the episode start
    seed: tuple[int, ...] = (0,)  # the episode's seed (run seed, trial index): numpy SeedSequence entropy
    target: int | None = None  # the cup the user will confirm: filled only for needs_target estimators
    robot_depth_mm: np.ndarray | None = None  # (H, W) uint16 the robot camera's depth (the cups' rays)
    robot_intrinsics: np.ndarray | None = None  # (3, 3) its K

    def __post_init__(self) -> None:
        if len(self.cup_positions_m) != len(self.cup_bboxes_px):
            raise ValueError(f"{len(self.cup_positions_m)} cup positions for {len(self.cup_bboxes_px)} cup boxes")

    @property
    def n_cups(self) -> int:
        return len(self.cup_bboxes_px)

    @property
    def perceived(self) -> list[int]:
        """The cups the robot has a position for (the ones it can pick)."""
        return [i for i, p in enumerate(self.cup_positions_m) if p is not None]


class IntentEstimator(Protocol):
    """Per-cup probabilities from the hand frames of one reach (see the module doc)."""

    def reset(self, perception: Perception) -> None: ...

    def step(self, frame: np.ndarray) -> np.ndarray: ...


def check_probabilities(probs, n_cups: int) -> np.ndarray:
    """``probs`` as a float64 (n_cups,) array, or ``EstimatorError`` naming what is wrong."""
    try:
        p = np.asarray(probs, dtype=np.float64)
    except (TypeError, ValueError):
        raise EstimatorError(f"step returned {type(probs).__name__}, not an array of probabilities") from None
    if p.ndim != 1:
        raise EstimatorError(f"step returned shape {p.shape}: one probability per cup box, shape ({n_cups},)")
    if len(p) != n_cups:
        raise EstimatorError(f"step returned {len(p)} probabilities for {n_cups} cup boxes (one per box)")
    bad = np.flatnonzero(~np.isfinite(p))
    if len(bad):
        raise EstimatorError(f"step returned {p[bad[0]]} for cup {bad[0]} (probabilities must be finite)")
    bad = np.flatnonzero(p < 0)
    if len(bad):
        raise EstimatorError(f"step returned a negative probability {p[bad[0]]:.3g} for cup {bad[0]}")
    if p.sum() > 1 + SUM_TOLERANCE:
        raise EstimatorError(f"step returned probabilities summing to {p.sum():.3f} (at most 1; the rest is no cup)")
    return p


def _one_hot(n_cups: int, cup: int | None) -> np.ndarray:
    p = np.zeros(n_cups)
    if cup is not None:
        p[cup] = 1.0
    return p


# ----------------------------------------------------------------------------- built-ins
class IENEstimator:
    """The streaming IEN (intent.streaming), the paper's estimator.

    Per-cup probabilities: each box's heatmap mass, normalised over the boxes
    (``intent.ien.cup_probabilities``); the heatmap is kept as ``last_heatmap``."""

    def __init__(self, streaming: StreamingEstimator):
        self.streaming = streaming
        self.modality = streaming.config.input.modality
        self.last_heatmap: np.ndarray | None = None

    @classmethod
    def from_pretrained(cls, directory: str | Path, horizon_frames: int | None = None) -> IENEstimator:
        from intent.ien import IEN
        from intent.streaming import StreamingEstimator

        return cls(StreamingEstimator(IEN.from_pretrained(directory), horizon_frames=horizon_frames))

    def reset(self, perception: Perception) -> None:
        self.streaming.reset(affordance=perception.affordance, cup_bboxes_px=perception.cup_bboxes_px)
        self.last_heatmap = None

    def step(self, frame: np.ndarray) -> np.ndarray:
        heat = self.streaming.step(frame)
        if not np.all(np.isfinite(heat)):
            raise RuntimeError("IEN heatmap contains NaN")  # a broken model, not bad input
        self.last_heatmap = heat
        return self.streaming.probabilities(heat)


class AdaptiveIENEstimator:
    """The streaming IEN that adapts to its operator after each confirmed pick (intent.adapt).

    Each reach is watched by the adapter's ``active_model`` (the adapted IEN where committing on
    it would have served this operator's recent reaches better than the shipped one, else the
    shipped one).

    One object is one operator's session: ``confirmed(cup)`` labels the reach being watched, and
    the next ``reset`` (between two picks) first learns from it (``OperatorAdapter.add_reach``);
    ``finish()`` learns from a last pending reach (before ``adapter.save_state``)."""

    def __init__(self, adapter, horizon_frames: int | None = None):
        from intent.streaming import StreamingEstimator

        self.adapter = adapter
        self._streams = {id(m): StreamingEstimator(m, horizon_frames=horizon_frames)
                         for m in (adapter.model, adapter.shipped)}
        self.streaming = self._streams[id(adapter.active_model)]
        self.modality = adapter.model.config.input.modality
        self.last_heatmap: np.ndarray | None = None
        self.update_s: list[float] = []
        self._frames: list[np.ndarray] = []
        self._perception: Perception | None = None
        self._pending = None

    @classmethod
    def from_pretrained(cls, directory: str | Path, horizon_frames: int | None = None,
                        state: str | Path | None = None) -> AdaptiveIENEstimator:
        from intent.adapt import OperatorAdapter

        adapter = (OperatorAdapter.load_state(state, directory) if state is not None
                   else OperatorAdapter.from_pretrained(directory))
        return cls(adapter, horizon_frames)

    def reset(self, perception: Perception) -> None:
        self.finish()
        self._perception, self._frames, self.last_heatmap = perception, [], None
        self.streaming = self._streams[id(self.adapter.active_model)]  # chosen between picks, held for the reach
        self.streaming.reset(affordance=perception.affordance, cup_bboxes_px=perception.cup_bboxes_px)

    def step(self, frame: np.ndarray) -> np.ndarray:
        if len(self._frames) < self.adapter.config.window_frames:
            self._frames.append(np.array(frame))
        heat = self.streaming.step(frame)
        if not np.all(np.isfinite(heat)):
            raise RuntimeError("IEN heatmap contains NaN")
        self.last_heatmap = heat
        return self.streaming.probabilities(heat)

    def confirmed(self, cup: int) -> None:
        from intent.adapt import Reach

        if self._perception is None or not self._frames:
            return
        hand = np.stack(self._frames)
        mask = None
        if self.modality == "rgb-hand":
            from sim.hand_extraction import extract_hands

            mask = np.asarray(extract_hands(hand), dtype=bool)  # the segmenter loaded once for the reach
        self._pending = Reach(hand=hand, hand_mask=mask, affordance=self._perception.affordance,
                              cup_bboxes_px=self._perception.cup_bboxes_px, target_index=int(cup))

    def finish(self) -> None:
        """Learn from the reach confirmed last, if not done yet."""
        if self._pending is not None:
            reach, self._pending = self._pending, None
            self.update_s.append(self.adapter.add_reach(reach))


class RandomCup:
    """A uniformly random perceived cup, probability 1 from the first frame, held.

    Drawn at reset with ``numpy.random.default_rng(SeedSequence(perception.seed))``."""

    def reset(self, perception: Perception) -> None:
        rng = np.random.default_rng(np.random.SeedSequence(perception.seed))
        seen = perception.perceived
        self._probs = _one_hot(perception.n_cups, int(rng.choice(seen)) if seen else None)

    def step(self, frame: np.ndarray) -> np.ndarray:
        return self._probs.copy()


class NearestCup:
    """The perceived cup nearest the robot base at the episode start, probability 1."""

    def reset(self, perception: Perception) -> None:
        seen = perception.perceived
        d = [np.linalg.norm(perception.cup_positions_m[i][:2] - perception.robot_base_xy) for i in seen]
        self._probs = _one_hot(perception.n_cups, seen[int(np.argmin(d))] if seen else None)

    def step(self, frame: np.ndarray) -> np.ndarray:
        return self._probs.copy()


class UniformCups:
    """Equal probabilities over the perceived cups: below th_target, so proactive acts as reactive.

    (Wherever th_target >= 1 / cups perceived: any th_target >= 0.5 with two cups or more.)"""

    def reset(self, perception: Perception) -> None:
        seen = perception.perceived
        self._probs = np.zeros(perception.n_cups)
        self._probs[seen] = 1.0 / max(len(seen), 1)

    def step(self, frame: np.ndarray) -> np.ndarray:
        return self._probs.copy()


def told_target(perception: Perception) -> int:
    """The target a needs_target estimator is told, checked."""
    t = perception.target
    if t is None or not 0 <= t < perception.n_cups:
        raise EstimatorError(f"this estimator is told the target: reset needs perception.target in "
                             f"0..{perception.n_cups - 1}, got {t}")
    return int(t)


def wrong_cup(perception: Perception, target: int) -> int | None:
    """The perceived cup that is not the target and lies farthest from it (the costliest mistake
    to recover from); the first other one where the target's position is unknown; None if none."""
    others = [i for i in perception.perceived if i != target]
    if not others or perception.cup_positions_m[target] is None:
        return others[0] if others else None
    t = perception.cup_positions_m[target]
    return max(others, key=lambda i: float(np.linalg.norm(perception.cup_positions_m[i][:2] - t[:2])))


class WrongUntilConfirm:
    """Robustness test, told the target: a wrong cup, probability 1, until the confirmation.

    The same wrong cup on every frame (``wrong_cup``); the robot acts on the estimates only
    until the confirmation arrives. All zeros if only the target is perceived."""

    needs_target = True

    def reset(self, perception: Perception) -> None:
        self._probs = _one_hot(perception.n_cups, wrong_cup(perception, told_target(perception)))

    def step(self, frame: np.ndarray) -> np.ndarray:
        return self._probs.copy()


class LateSwitch:
    """Robustness test, told the target: a wrong cup until the switch frame, then the target.

    Probability 1 on ``wrong_cup`` for frames 1 .. switch_frame - 1, on the target from frame
    ``switch_frame`` (1-based) on. All zeros before the switch if only the target is perceived."""

    needs_target = True

    def __init__(self, switch_frame: int = 40):
        if switch_frame < 1:
            raise EstimatorError(f"switch frame must be >= 1, got {switch_frame}")
        self.switch_frame = switch_frame

    def reset(self, perception: Perception) -> None:
        target = told_target(perception)
        self._wrong = _one_hot(perception.n_cups, wrong_cup(perception, target))
        self._right = _one_hot(perception.n_cups, target)
        self.n_frames = 0

    def step(self, frame: np.ndarray) -> np.ndarray:
        self.n_frames += 1
        return (self._right if self.n_frames >= self.switch_frame else self._wrong).copy()


class AutoEstimator:
    """Gaze-fusion where the trial has gaze, else the IEN (the default of scenarios.pickup).

    Decided per reach at its first hand frame: ``step(frame, gaze=...)`` with a gaze track (a trial
    with the HMD's eye tracker; an empty one where no sample arrived yet) runs ``gaze-fusion``,
    ``gaze=None`` (a recording without gaze) the IEN, each reset with the reach's perception then.
    ``used`` names the one of the current reach. Without a depth IEN (an RGB ``--checkpoint``:
    gaze-fusion's hand estimator reads depth) the IEN alone, with gaze or without."""

    reads_gaze = True

    def __init__(self, ien: IENEstimator, gaze_fusion: GazeFusionEstimator | None):
        self.ien, self.gaze_fusion = ien, gaze_fusion
        self.modality = getattr(ien, "modality", "depth")
        self.current = None
        self.used: str | None = None
        self._perception = None

    @property
    def last_heatmap(self):
        return getattr(self.current, "last_heatmap", None)

    def reset(self, perception: Perception) -> None:
        self._perception, self.current, self.used = perception, None, None

    def step(self, frame: np.ndarray, gaze=None) -> np.ndarray:
        if self.current is None:
            with_gaze = gaze is not None and self.gaze_fusion is not None
            self.current, self.used = (self.gaze_fusion, "gaze-fusion") if with_gaze else (self.ien, "ien")
            self.current.reset(self._perception)
        return self.current.step(frame, gaze=gaze) if self.current is self.gaze_fusion else self.current.step(frame)

    def confirmed(self, cup: int) -> None:
        if callable(getattr(self.current, "confirmed", None)):
            self.current.confirmed(cup)

    def finish(self) -> None:
        for est in (self.ien, self.gaze_fusion):
            if callable(getattr(est, "finish", None)):
                est.finish()


SHIPPED = Path(__file__).resolve().parent.parent / "checkpoints"  # the repository's shipped checkpoints
DEFAULT_MOTION = SHIPPED / "motion"
DEFAULT_FUSION = SHIPPED / "fusion"
DEFAULT_GAZE_FUSION = SHIPPED / "gaze-fusion"
BUILTIN = {"ien": IENEstimator, "ien-adaptive": AdaptiveIENEstimator,
           "motion": MotionEstimator, "fusion": FusionEstimator,
           "gaze": GazeEstimator, "gaze-fusion": GazeFusionEstimator, "auto": AutoEstimator,
           "random": RandomCup, "nearest": NearestCup, "uniform": UniformCups,
           "wrong-until-confirm": WrongUntilConfirm, "late-switch": LateSwitch}


def describe() -> dict[str, str]:
    """One line per built-in (its docstring's first line, no full stop), for ``--help``."""
    return {name: (cls.__doc__ or "").strip().splitlines()[0].rstrip(".") for name, cls in BUILTIN.items()}


# ----------------------------------------------------------------------------- registry
def make_estimator(name: str, *, checkpoint: str | Path | None = None, horizon_frames: int | None = None,
                   switch_frame: int = 40, adapt_state: str | Path | None = None, adapt: bool = False,
                   motion_checkpoint: str | Path | None = None) -> IntentEstimator:
    """A built-in by name (``checkpoint`` / ``horizon_frames``: the IEN's; ``adapt_state``: the
    operator state ien-adaptive starts from; ``switch_frame``: late-switch's) or a user's
    ``module:Class``. ``motion`` and ``fusion`` read their folder from ``motion_checkpoint``
    (default: the shipped ``checkpoints/motion`` / ``checkpoints/fusion``; fusion's IEN is
    ``checkpoint``) and adapt to their operator with ``adapt`` (starting from ``adapt_state``
    when given). ``gaze-fusion`` reads its folder from ``motion_checkpoint`` too (default: the
    shipped ``checkpoints/gaze-fusion``; ``gaze`` its gaze filter's settings), and its hand estimator's from there (``checkpoint``, when
    given, is that hand estimator's IEN). ``auto`` (``AutoEstimator``): ``gaze-fusion`` so made where
    the trial has gaze, else ``ien`` of ``checkpoint``. The checkpoints' errors pass through as they are
    (OSError / ValueError, adaptation states' too); every other problem is an ``EstimatorError``."""
    if name in ("motion", "fusion"):
        return make_motion_estimator(name, checkpoint, motion_checkpoint, horizon_frames, adapt, adapt_state)
    if adapt:
        raise EstimatorError(f"--adapt: only motion and fusion adapt a few parameters (ien-adaptive fine-tunes the IEN), not {name}")
    if name == "gaze-fusion":
        return make_gaze_fusion(motion_checkpoint, checkpoint, horizon_frames)
    if name == "auto":  # gaze-fusion where the trial has gaze, else the IEN of checkpoint
        if checkpoint is None:
            raise EstimatorError("auto's IEN needs a checkpoint folder")
        ien = IENEstimator.from_pretrained(checkpoint, horizon_frames)
        fused = make_gaze_fusion(motion_checkpoint, checkpoint, horizon_frames) if ien.modality == "depth" else None
        return AutoEstimator(ien, fused)
    if name == "gaze":  # the gaze part of gaze-fusion: its filter's settings from the same folder
        return GazeEstimator(gaze_fusion_config(motion_checkpoint).gaze_filter)
    if name in ("ien", "ien-adaptive"):
        if checkpoint is None:
            raise EstimatorError("the IEN needs a checkpoint folder")
        if name == "ien-adaptive":
            return AdaptiveIENEstimator.from_pretrained(checkpoint, horizon_frames, adapt_state)
        return IENEstimator.from_pretrained(checkpoint, horizon_frames)
    if name == "late-switch":
        return LateSwitch(switch_frame)
    if name in BUILTIN:
        return BUILTIN[name]()
    if ":" in name:
        return load_estimator(name)
    raise EstimatorError(f"unknown estimator {name!r}: give one of {', '.join(BUILTIN)} or module:Class")


def make_motion_estimator(name: str, checkpoint, motion_checkpoint, horizon_frames, adapt: bool, adapt_state):
    """``motion`` or ``fusion``, adapting to its operator when ``adapt``."""
    from intent.motion_adapt import MotionAdapter

    if adapt_state is not None and not adapt:
        raise EstimatorError("an adaptation state goes with --adapt")
    folder = Path(motion_checkpoint or (DEFAULT_MOTION if name == "motion" else DEFAULT_FUSION))
    try:
        if name == "motion":
            est = motion = MotionEstimator.from_pretrained(folder)
        else:
            cfg = load_fusion_config(folder)
            motion = MotionEstimator.from_pretrained(resolve_checkpoint(cfg.motion_checkpoint, folder))
    except (OSError, ValueError) as e:
        raise EstimatorError(f"its folder (--motion-checkpoint) {folder}: {e}") from None
    if name == "fusion":
        ien = IENEstimator.from_pretrained(checkpoint or resolve_checkpoint(cfg.ien_checkpoint, folder), horizon_frames)
        if ien.modality != "depth":
            raise EstimatorError(f"the fusion reads hand depth: its IEN {checkpoint or cfg.ien_checkpoint} is {ien.modality}")
        est = FusionEstimator(ien, motion, cfg)
    if adapt:
        motion.operator = (MotionAdapter.load_state(adapt_state, motion.config) if adapt_state is not None
                           else MotionAdapter(motion.config))
    return est


def gaze_fusion_config(folder):
    """The gaze-fusion folder's config (default: the shipped one), or an ``EstimatorError``."""
    folder = Path(folder or DEFAULT_GAZE_FUSION)
    try:
        return load_gaze_fusion_config(folder)
    except (OSError, ValueError) as e:
        raise EstimatorError(f"its folder (--motion-checkpoint) {folder}: {e}") from None


def make_gaze_fusion(folder, checkpoint, horizon_frames) -> GazeFusionEstimator:
    """``gaze-fusion`` from its folder: the gaze filter and the hand estimator named there."""
    folder = Path(folder or DEFAULT_GAZE_FUSION)
    cfg = gaze_fusion_config(folder)
    hand_folder = resolve_checkpoint(cfg.hand_checkpoint, folder)
    if cfg.hand_estimator == "ien":
        hand = make_estimator("ien", checkpoint=checkpoint or hand_folder, horizon_frames=horizon_frames)
    else:
        hand = make_estimator(cfg.hand_estimator, checkpoint=checkpoint, horizon_frames=horizon_frames,
                              motion_checkpoint=hand_folder)
    return GazeFusionEstimator(hand, cfg)


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def load_estimator(spec: str) -> IntentEstimator:
    """``module:Class`` -> ``Class()``, checked to have ``reset`` and ``step``."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr or ":" in attr:
        raise EstimatorError(f"{spec!r}: expected module:Class")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a user's module may fail in any way on import: report it in one line
        raise EstimatorError(f"cannot import {module_name} ({_one_line(exc)})") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise EstimatorError(f"module {module_name} has no class {attr}")
    try:
        estimator = factory()
    except Exception as exc:
        raise EstimatorError(f"{attr}() failed ({_one_line(exc)})") from None
    missing = [m for m in ("reset", "step") if not callable(getattr(estimator, m, None))]
    if missing:
        raise EstimatorError(f"{spec} has no {' or '.join(missing)} method: an estimator needs "
                             "reset(perception) and step(frame)")
    return estimator
