"""The pickup scenario's settings: one dataclass, one field per flag of ``python -m scenarios.pickup``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

MODES = ("reactive", "proactive", "oracle", "hedge")
ESTIMATE_MODES = ("proactive", "hedge")  # the modes whose robot reads the intent estimator
ADAPTIVE = "ien-adaptive"  # the estimator that learns across a mode's trials: they are one operator's session
REPO = Path(__file__).resolve().parents[1]
DEFAULT_IEN = REPO / "checkpoints" / "depth-ao"
DEFAULT_AFFORDANCE = REPO / "checkpoints" / "affordance"


class PickupError(ValueError):
    """A bad option or input: reported as one line, no traceback."""


@dataclass
class PickupConfig:
    """Flags of ``python -m scenarios.pickup`` (one field per flag)."""

    reactive: bool = False
    proactive: bool = False
    oracle: bool = False
    hedge: bool = False
    compare: bool = False
    # one mode without --compare also runs reactive on the same trials (the time saved needs it)
    no_baseline: bool = False
    trials: int = 3  # episodes per mode
    seed: int = 0  # trial seed (fresh reaches) and channel jitter seed
    estimator: str = "ien"  # a built-in of intent.estimators.BUILTIN or a user's module:Class
    switch_frame: int = 40  # late-switch: the first frame (1-based) that names the target
    checkpoint: Path = DEFAULT_IEN  # IEN checkpoint (default: the shipped depth-ao)
    adapt: bool = False  # motion, fusion: adapt a few per-operator parameters after each confirmed pick
    motion_checkpoint: Path | None = None  # motion / fusion: their folder (else the shipped one)
    adapt_state: Path | None = None  # ien-adaptive, motion / fusion --adapt: the saved operator state it starts from
    save_adapt_state: Path | None = None  # ien-adaptive: where the proactive mode's operator state goes after the run
    affordance_checkpoint: Path = DEFAULT_AFFORDANCE
    affordance: str = "learned"  # "learned" (the network on the robot's view) or "oracle" (ground truth)
    th_target: float = 0.6
    latency_ms: float = 150.0
    jitter_ms: float = 20.0
    recordings: Path | None = None  # a trial .npz or a folder of them; else fresh reaches
    user: str = "gus"  # simulated user for fresh reaches (held out from the shipped IEN's training)
    ien_frames: int = 60  # frames the IEN reads, from the first; the estimate then holds
    ien_horizon_frames: int = 10  # history the streaming IEN rests on at most (its training window, the paper's 10 frames); 0 = unbounded
    commit_frames: int = 2  # consecutive frames a cup must exceed th_target before the robot commits / re-targets to it (1 = at the first crossing)
    max_episode_s: float = 25.0
    # proactive / hedge: the rest plans of the perceived cups computed by a second process (the
    # robot's second core) while the episode runs (control.plan_ahead): the same plans
    serial_planning: bool = False
    json: Path | None = None
    video: Path | None = None
    plot: Path | None = None
    rerun: Path | None = None  # the run as one Rerun recording (.rrd; scenarios.rerun_log, extra [viz])
    gui: bool = False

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

    def validate(self) -> None:
        if not 0.0 < self.th_target < 1.0:
            raise PickupError(f"--th-target must be in (0, 1), got {self.th_target}")
        if self.latency_ms < 0 or self.jitter_ms < 0:
            raise PickupError("--latency-ms and --jitter-ms must be >= 0")
        if self.trials < 1:
            raise PickupError("--trials must be >= 1")
        if self.affordance not in ("learned", "oracle"):
            raise PickupError("--affordance must be learned or oracle")
        if self.ien_frames < 1:
            raise PickupError("--ien-frames must be >= 1")
        if self.ien_horizon_frames < 0 or self.ien_horizon_frames == 1:
            raise PickupError("--ien-horizon-frames must be 0 (unbounded) or >= 2")
        if self.commit_frames < 1:
            raise PickupError("--commit-frames must be >= 1")
        if self.switch_frame < 1:
            raise PickupError("--switch-frame must be >= 1")
        if self.estimator == "random" and self.seed < 0:  # numpy's SeedSequence takes non-negative entropy
            raise PickupError("--estimator random needs --seed >= 0")
        if sum(getattr(self, m) for m in MODES) > 1 and not self.compare:
            raise PickupError("several modes given: add --compare to run them side by side")
        self._validate_adaptation()
        if self.gui:
            import os

            if not os.environ.get("DISPLAY"):
                raise PickupError("--gui needs a display (DISPLAY is not set); the default is headless")

    def _validate_adaptation(self) -> None:
        given = [f for f, v in (("--adapt-state", self.adapt_state), ("--save-adapt-state", self.save_adapt_state))
                 if v is not None]
        if self.adapt and self.estimator not in ("motion", "fusion"):
            raise PickupError(f"--adapt: only --estimator motion or fusion adapt a few per-operator parameters "
                              f"(ien-adaptive fine-tunes the IEN), not --estimator {self.estimator}")
        if given and self.estimator in ("motion", "fusion") and not self.adapt:
            raise PickupError(f"{' and '.join(given)}: an operator state of --estimator {self.estimator} goes with --adapt")
        if given and self.estimator != ADAPTIVE and not self.adapt:
            raise PickupError(f"{' and '.join(given)}: only with --estimator {ADAPTIVE} (an operator's adaptation "
                              "state), not --estimator " + self.estimator)
        if self.save_adapt_state is not None and "proactive" not in self.modes():
            raise PickupError("--save-adapt-state saves the proactive mode's operator state: run --proactive")
