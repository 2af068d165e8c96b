"""The pickup scenario's settings: ``PickupConfig``, one group per part of the run (the modes, the
trials, the estimator, the affordances, the channel, the robot's commits, the outputs), one
setting per flag of ``python -m scenarios.pickup`` (``sim.config_groups``: flat flags and
recorded settings, grouped fields)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from control.plan_clock import PLAN_CLOCKS
from sim.cli import Range
from sim.config_groups import SETTING, from_settings, settings
from sim.gaze import TRACKER_SETTINGS, tracker_refusal, tracker_settings

MODES = ("reactive", "proactive", "oracle", "hedge")
ESTIMATE_MODES = ("proactive", "hedge")  # the modes whose robot reads the intent estimator
ADAPTIVE = "ien-adaptive"  # the estimator that learns across a mode's trials: they are one operator's session
# the default estimator (intent.estimators.AutoEstimator): gaze-fusion where the trial has gaze, else the IEN
# of --checkpoint; an explicit --estimator ien keeps the IEN
AUTO = "auto"
REPO = Path(__file__).resolve().parents[1]
DEFAULT_IEN = REPO / "checkpoints" / "depth-ao"
DEFAULT_AFFORDANCE = REPO / "checkpoints" / "affordance"


class PickupError(ValueError):
    """A bad option or input: reported as one line, no traceback."""


# the range of each numeric setting (by flag name; --ien-horizon-frames: 0 or >= 2, checked beside
# them), checked by PickupConfig.validate before any work: the refusal names the flag and the range
SETTING_RANGES = {
    "trials": Range(int, 1),
    "seed": Range(int, 0),  # trial seed (numpy's, non-negative) and the channel's jitter seed
    "switch_frame": Range(int, 1),
    "ien_frames": Range(int, 1),
    "commit_frames": Range(int, 1),
    "th_target": Range(float, 0.0, 1.0, lo_open=True, hi_open=True),
    "latency_ms": Range(float, 0.0),
    "jitter_ms": Range(float, 0.0),
    "max_episode_s": Range(float, 0.0, lo_open=True),
}


@dataclass
class ModeChoice:
    """Which modes run on every trial (``--reactive`` ... ``--hedge``, ``--compare``, ``--no-baseline``)."""

    reactive: bool = False
    proactive: bool = False
    oracle: bool = False
    hedge: bool = False
    compare: bool = False
    # one mode without --compare also runs reactive on the same trials (the time saved needs it)
    no_baseline: bool = False

    def modes(self) -> list[str]:
        """The modes run on every trial, in the order they run.

        ``--compare``: the chosen modes (all four when none is chosen). Else one mode (proactive
        when none is chosen) and, for a mode other than reactive, reactive after it on the same
        trials, so that the table has the time saved; ``--no-baseline`` runs the one mode alone.
        The chosen mode runs first: a bad estimator stops the run before any baseline episode."""
        chosen = [m for m in MODES if getattr(self, m)]
        if self.compare:
            return chosen or list(MODES)
        chosen = chosen or ["proactive"]
        if len(chosen) == 1 and chosen != ["reactive"] and not self.no_baseline:
            return [chosen[0], "reactive"]
        return chosen


@dataclass
class TrialSource:
    """The trials: recorded ones, else fresh reaches of a simulated user."""

    trials: int = 3  # episodes per mode
    seed: int = 0  # trial seed (fresh reaches) and channel jitter seed
    recordings: Path | None = None  # a trial .npz or a folder of them; else fresh reaches
    user: str = "gus"  # simulated user for fresh reaches (held out from the shipped IEN's training)


@dataclass
class GazeTrackerConfig:
    """The simulated eye tracker of fresh reaches (sim.gaze), for every user; None keeps each user's own."""

    accuracy_deg: float | None = field(default=None, metadata={SETTING: "gaze_accuracy_deg"})
    lead_s: float | None = field(default=None, metadata={SETTING: "gaze_lead_s"})  # the target fixation's mean lead
    lookahead_rate: float | None = field(default=None, metadata={SETTING: "gaze_lookahead_rate"})

    def style_settings(self) -> dict:
        """The flags given, as the GazeStyle settings they override (``{}``: each user's own)."""
        return tracker_settings(settings(self))


@dataclass
class EstimatorConfig:
    """The intent estimator the proactive and hedge robots read, and its operator adaptation."""

    name: str = field(default=AUTO, metadata={SETTING: "estimator"})  # a built-in of intent.estimators.BUILTIN or a user's module:Class
    checkpoint: Path = DEFAULT_IEN  # IEN checkpoint (default: the shipped depth-ao; auto's and gaze-fusion's too)
    switch_frame: int = 40  # late-switch: the first frame (1-based) that names the target
    ien_frames: int = 60  # frames the IEN reads, from the first; the estimate then holds
    ien_horizon_frames: int = 10  # history the streaming IEN rests on at most (its training window, the paper's 10 frames); 0 = unbounded
    adapt: bool = False  # motion, fusion: adapt a few per-operator parameters after each confirmed pick
    motion_checkpoint: Path | None = None  # motion / fusion: their folder (else the shipped one)
    adapt_state: Path | None = None  # ien-adaptive, motion / fusion --adapt: the saved operator state it starts from
    save_adapt_state: Path | None = None  # ien-adaptive: where the proactive mode's operator state goes after the run


@dataclass
class AffordanceConfig:
    """The cups' affordances the estimator and the robot see."""

    labels: str = field(default="learned", metadata={SETTING: "affordance"})  # "learned" (the network on the robot's view) or "oracle" (ground truth)
    checkpoint: Path = field(default=DEFAULT_AFFORDANCE, metadata={SETTING: "affordance_checkpoint"})


@dataclass
class ChannelConfig:
    """The tele-operation channel between the user and the robot (``scenarios.channel``)."""

    latency_ms: float = 150.0  # one way
    jitter_ms: float = 20.0


@dataclass
class RobotConfig:
    """When the robot commits to a cup, how long an episode may last, where it plans."""

    th_target: float = 0.6
    commit_frames: int = 2  # consecutive frames a cup must exceed th_target before the robot commits / re-targets to it (1 = at the first crossing)
    max_episode_s: float = 25.0
    # proactive / hedge: the rest plans of the perceived cups computed by a second process (the
    # robot's second core) while the episode runs (control.plan_ahead): the same plans
    serial_planning: bool = False
    # planning on the simulated clock (control.plan_clock): "charged" its planning work, "free" the
    # paused clock of earlier studies, "wall" its measured wall time
    plan_clock: str = "charged"


@dataclass
class OutputConfig:
    """What the run writes and shows besides its printed lines."""

    json: Path | None = None
    video: Path | None = None
    plot: Path | None = None
    rerun: Path | None = None  # the run as one Rerun recording (.rrd; scenarios.rerun_log, extra [viz])
    mcap: Path | None = None  # the run as one ROS 2 bag (.mcap; scenarios.bag_log, extra [ros])
    lerobot: Path | None = None  # the run's episodes as a LeRobot v3.0 dataset (a folder; scenarios.lerobot_log, extra [lerobot])
    gui: bool = False


@dataclass
class PickupConfig:
    """Settings of ``python -m scenarios.pickup``, grouped by part (one setting per flag)."""

    choice: ModeChoice = field(default_factory=ModeChoice)
    source: TrialSource = field(default_factory=TrialSource)
    gaze: GazeTrackerConfig = field(default_factory=GazeTrackerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    affordance: AffordanceConfig = field(default_factory=AffordanceConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    outputs: OutputConfig = field(default_factory=OutputConfig)

    @classmethod
    def of(cls, **values) -> PickupConfig:
        """The config of these settings by flag name (``PickupConfig.of(trials=2, th_target=0.8)``)."""
        return from_settings(cls, values)

    def settings(self) -> dict:
        """Every setting by flag name: what a run's JSON records as its ``config``."""
        return settings(self)

    def modes(self) -> list[str]:
        """The modes run on every trial, in order (``ModeChoice.modes``)."""
        return self.choice.modes()

    def validate(self) -> None:
        source, est = self.source, self.estimator
        if est.name == "random" and source.seed < 0:  # numpy's SeedSequence takes non-negative entropy
            raise PickupError("--estimator random needs --seed >= 0")
        values = self.settings()
        for name, rng in SETTING_RANGES.items():  # every number, before any work
            why = rng.refusal("--" + name.replace("_", "-"), values[name])
            if why:
                raise PickupError(why)
        why = tracker_refusal(values)
        if why:
            raise PickupError(why)
        given = [f"--{k.replace('_', '-')}" for k in TRACKER_SETTINGS if values[k] is not None]
        if given and source.recordings is not None:
            raise PickupError(f"{' '.join(given)}: the tracker settings make fresh reaches' gaze; the --recordings "
                              "have their own (record them with python -m sim.record " + " ".join(given) + ")")
        if est.ien_horizon_frames < 0 or est.ien_horizon_frames == 1:
            raise PickupError(f"--ien-horizon-frames must be 0 (unbounded) or >= 2, got {est.ien_horizon_frames}")
        if self.affordance.labels not in ("learned", "oracle"):
            raise PickupError("--affordance must be learned or oracle")
        if self.robot.plan_clock not in PLAN_CLOCKS:
            raise PickupError(f"--plan-clock {self.robot.plan_clock}: give one of {', '.join(PLAN_CLOCKS)}")
        if sum(getattr(self.choice, m) for m in MODES) > 1 and not self.choice.compare:
            raise PickupError("several modes given: add --compare to run them side by side")
        self._validate_adaptation()
        if self.outputs.gui:
            import os

            if not os.environ.get("DISPLAY"):
                raise PickupError("--gui needs a display (DISPLAY is not set); the default is headless")

    def _validate_adaptation(self) -> None:
        est = self.estimator
        given = [f for f, v in (("--adapt-state", est.adapt_state), ("--save-adapt-state", est.save_adapt_state))
                 if v is not None]
        if est.adapt and est.name not in ("motion", "fusion"):
            raise PickupError(f"--adapt: only --estimator motion or fusion adapt a few per-operator parameters "
                              f"(ien-adaptive fine-tunes the IEN), not --estimator {est.name}")
        if given and est.name in ("motion", "fusion") and not est.adapt:
            raise PickupError(f"{' and '.join(given)}: an operator state of --estimator {est.name} goes with --adapt")
        if given and est.name != ADAPTIVE and not est.adapt:
            raise PickupError(f"{' and '.join(given)}: only with --estimator {ADAPTIVE} (an operator's adaptation "
                              "state), not --estimator " + est.name)
        if est.save_adapt_state is not None and "proactive" not in self.modes():
            raise PickupError("--save-adapt-state saves the proactive mode's operator state: run --proactive")
