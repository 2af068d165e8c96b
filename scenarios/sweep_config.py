"""The sweep's settings: ``SweepConfig`` (one field per flag of ``python -m scenarios.sweep``; the
grid's are lists), its cells and jobs, and the ``PickupConfig`` each cell runs with."""

from __future__ import annotations

import importlib
import importlib.util
import itertools
from dataclasses import dataclass, field
from pathlib import Path

from scenarios.config import ADAPTIVE, AUTO, DEFAULT_IEN, MODES, PickupConfig
from scenarios.sweep_files import FORMAT_VERSION, GAZE_AXES, GRID_AXES, Cell, SweepError, episode_key, flag
from sim.cli import check_output_dir
from sim.gaze import tracker_refusal

# what fixes a sweep's episodes (sweep.json); --out, --workers and --ray only say where they run
IDENTITY = (*GRID_AXES, "modes", "trials", "seed", "recordings", "plan_clock")
RAY_MISSING = '--ray needs Ray, which is not installed: pip install -e ".[cluster]" (or pip install "ray>=2.9")'
_DEFAULTS = PickupConfig()
IEN_ESTIMATORS = ("ien", ADAPTIVE, AUTO)  # the estimators that read --checkpoint (a grid axis for them only)
ADAPTS = ("motion", "fusion")  # the estimators that adapt with --adapt


# ----------------------------------------------------------------------------- the grid
@dataclass(frozen=True)
class Job:
    """One episode of the sweep: a mode on a trial in a cell."""

    cell: Cell
    trial: int
    mode: str

    def key(self) -> tuple:
        return episode_key(self.cell, self.trial, self.mode)

    def trial_key(self) -> tuple:
        """Which trial the job runs: its index among the trials of its cell's tracker settings."""
        return (self.cell.gaze(), self.trial)


@dataclass
class SweepConfig:
    """Flags of ``python -m scenarios.sweep`` (one field per flag; the grid's are lists)."""

    out: Path = Path("sweep")
    latency_ms: list[float] = field(default_factory=lambda: [_DEFAULTS.channel.latency_ms])
    jitter_ms: list[float] = field(default_factory=lambda: [_DEFAULTS.channel.jitter_ms])
    th_target: list[float] = field(default_factory=lambda: [_DEFAULTS.robot.th_target])
    estimator: list[str] = field(default_factory=lambda: [_DEFAULTS.estimator.name])
    checkpoint: list[Path] = field(default_factory=lambda: [DEFAULT_IEN])
    # the eye tracker's settings of the fresh reaches, for every user ([None]: each user's own)
    gaze_accuracy_deg: list[float | None] = field(default_factory=lambda: [None])
    gaze_lead_s: list[float | None] = field(default_factory=lambda: [None])
    gaze_lookahead_rate: list[float | None] = field(default_factory=lambda: [None])
    modes: list[str] = field(default_factory=lambda: ["reactive", "proactive"])
    trials: int = 3  # trials per cell, the same in every cell
    plan_clock: str = _DEFAULTS.robot.plan_clock  # (control.plan_clock) the same in every cell
    seed: int = 0
    recordings: Path | None = None
    workers: int = 1
    ray: str | None = None  # "local", "auto" or a cluster address
    adapt: bool = False  # motion / fusion cells adapt to their operator (pickup --adapt): sessions
    lerobot: Path | None = None  # the episodes this run runs, as a LeRobot v3.0 dataset (scenarios.lerobot_log)

    def learning(self) -> frozenset[str]:
        """The estimators whose cells are one operator's session (they learn across trials)."""
        return frozenset({ADAPTIVE, *(ADAPTS if self.adapt else ())})

    def cells(self) -> list[Cell]:
        out = []
        gazes = list(itertools.product(*(getattr(self, a) for a in GAZE_AXES)))
        for lat, jit, th, est in itertools.product(self.latency_ms, self.jitter_ms, self.th_target, self.estimator):
            for ck in (self.checkpoint if est in IEN_ESTIMATORS else [None]):
                for gaze in gazes:
                    out.append(Cell(float(lat), float(jit), float(th), est, None if ck is None else str(ck),
                                    *(None if g is None else float(g) for g in gaze)))
        return out

    def gaze_variants(self) -> list[tuple]:
        """The tracker settings the grid's cells make their trials with (one set of trials each)."""
        return list(dict.fromkeys(cell.gaze() for cell in self.cells()))

    def varies_gaze(self) -> bool:
        """A tracker setting is given (a grid axis: the cells' trials are made with it)."""
        return any(getattr(self, a) != [None] for a in GAZE_AXES)

    def jobs(self, n_trials: int) -> list[Job]:
        """Cell by cell (a worker's models serve a run of jobs), trial by trial, mode by mode, as pickup runs them."""
        return [Job(c, i, m) for c in self.cells() for i in range(n_trials) for m in self.modes]

    def pickup_config(self, cell: Cell | None = None) -> PickupConfig:
        """The settings ``python -m scenarios.pickup --compare --MODE ...`` runs with the cell's flags."""
        kw = {} if cell is None else {
            "latency_ms": cell.latency_ms, "jitter_ms": cell.jitter_ms, "th_target": cell.th_target,
            "estimator": cell.estimator, "checkpoint": Path(cell.checkpoint) if cell.checkpoint else DEFAULT_IEN,
            "adapt": self.adapt and cell.estimator in ADAPTS, **dict(zip(GAZE_AXES, cell.gaze()))}
        return PickupConfig.of(**{m: True for m in self.modes}, compare=len(self.modes) > 1, trials=self.trials,
                               seed=self.seed, recordings=self.recordings, plan_clock=self.plan_clock, **kw)

    def trials_config(self, gaze: tuple = (None, None, None)) -> PickupConfig:
        """The settings the trials of cells with these tracker settings are made with."""
        return PickupConfig.of(**{**self.pickup_config().settings(), **dict(zip(GAZE_AXES, gaze))})

    def grid(self) -> dict:
        """What sweep.json holds: every flag that fixes the episodes (the tracker's where given)."""
        g = {name: getattr(self, name) for name in IDENTITY if name not in GAZE_AXES or getattr(self, name) != [None]}
        g.update({k: [float(v) for v in g[k]] for k in ("latency_ms", "jitter_ms", "th_target", *GAZE_AXES) if k in g})
        g.update({k: [str(v) for v in g[k]] for k in ("estimator", "checkpoint", "modes")})
        g["recordings"] = None if self.recordings is None else str(self.recordings)
        if self.adapt:  # (only when given: the folders of sweeps without it keep their grid)
            g["adapt"] = True
        return {"format_version": FORMAT_VERSION, **g}

    def validate(self) -> None:
        try:
            check_output_dir(self.out, "--out")
        except ValueError as exc:
            raise SweepError(str(exc)) from None
        for name in (*GRID_AXES, "modes"):
            values = [str(v) for v in getattr(self, name)]
            if not values:
                raise SweepError(f"{flag(name)} needs at least one value")
            twice = sorted({v for v in values if values.count(v) > 1})
            if twice:
                raise SweepError(f"{flag(name)}: {' '.join(twice)} given twice")
        unknown = [m for m in self.modes if m not in MODES]
        if unknown:
            raise SweepError(f"--modes: unknown mode {unknown[0]!r}: give some of {' '.join(MODES)}")
        for name in ("latency_ms", "jitter_ms"):
            bad = [v for v in getattr(self, name) if not v >= 0 or v == float("inf")]
            if bad:
                raise SweepError(f"{flag(name)} {bad[0]}: must be a finite number >= 0")
        bad = [v for v in self.th_target if not 0.0 < v < 1.0]
        if bad:
            raise SweepError(f"--th-target {bad[0]}: must be in (0, 1)")
        for name in GAZE_AXES:
            values = getattr(self, name)
            if None in values and len(values) > 1:
                raise SweepError(f"{flag(name)}: give numbers only (leave the flag out for each user's own)")
            why = next(filter(None, (tracker_refusal({name: v}) for v in values)), None)
            if why:
                raise SweepError(why)
        if self.recordings is not None and self.varies_gaze():
            given = " ".join(flag(a) for a in GAZE_AXES if getattr(self, a) != [None])
            raise SweepError(f"{given}: the tracker settings make fresh reaches' gaze; the --recordings have their own")
        if self.trials < 1 or self.workers < 1:
            raise SweepError("--trials and --workers must be >= 1")
        for est in self.estimator:
            check_estimator(est)
        if set(IEN_ESTIMATORS) & set(self.estimator):
            missing = [c for c in self.checkpoint if not Path(c).is_dir()]
            if missing:
                raise SweepError(f"--checkpoint {missing[0]}: no such folder (an IEN checkpoint folder)")
        for cell in self.cells():  # what the pickup run itself refuses (e.g. random with a negative seed)
            self.pickup_config(cell).validate()
        if self.ray is not None and self.workers > 1:
            raise SweepError("--ray and --workers: give one (Ray schedules the episodes on its own workers)")
        if self.ray is not None and not ray_available():
            raise SweepError(RAY_MISSING)
        self._validate_lerobot()

    def _validate_lerobot(self) -> None:
        """``--lerobot``: the writers' packages and the folder (scenarios.lerobot_log.check_path); the
        episodes' frames travel through a folder in --out, which Ray actors on other machines do not see."""
        if self.lerobot is None:
            return
        from scenarios.lerobot_log import check_path, require_writers

        if self.ray is not None and self.ray != "local":
            raise SweepError(f"--lerobot with --ray {self.ray}: the episodes' frames come back through --out, "
                             "which only this machine's workers see; use --ray local or --workers")
        require_writers()
        check_path(self.lerobot)


def check_estimator(name: str) -> None:
    """A built-in name, or a ``module:Class`` whose module imports and has the class (not built
    here: each worker builds it with its models)."""
    from intent.estimators import BUILTIN

    if name in BUILTIN:
        return
    module_name, _, attr = name.partition(":")
    if not module_name or not attr or ":" in attr:  # the registry's words (intent.estimators.make_estimator)
        raise SweepError(f"--estimator {name}: unknown estimator {name!r}: give one of {', '.join(BUILTIN)} "
                         "or module:Class")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a user's module may fail in any way on import: one line
        raise SweepError(f"--estimator {name}: cannot import {module_name} ({type(exc).__name__}: {exc})") from None
    if not callable(getattr(module, attr, None)):
        raise SweepError(f"--estimator {name}: module {module_name} has no class {attr}")


def ray_available() -> bool:
    return importlib.util.find_spec("ray") is not None


