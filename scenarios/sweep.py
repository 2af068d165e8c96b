"""A study as one command: the pickup scenario over a grid of settings, every cell on the same trials.

    python -m scenarios.sweep --out DIR [--latency-ms L ...] [--jitter-ms J ...] [--th-target T ...]
        [--estimator E ...] [--checkpoint C ...] [--modes M ...] [--trials N] [--seed S]
        [--recordings DIR] [--workers K] [--ray ADDRESS]

A cell is one combination of the grid's flags (latency x jitter x threshold x estimator, and x
checkpoint for the IEN estimators, the ones that read one); every cell runs every mode on every
trial, each episode once, with the same ``scenarios.episode.run_episode`` and the
``PickupConfig`` that ``python -m scenarios.pickup`` builds from the same flags. The trials are
made once (``scenarios.pickup.load_trials``), so every cell sees the same reaches.

An ``ien-adaptive`` cell is one operator's session: its estimator learns from each confirmed
trial before the next, so its episodes run in order, in one process, with models of their own
(:func:`sessions`); the other cells' episodes run anywhere, in any order. A session cannot resume
in the middle: a re-run drops a partly run adaptive cell's records and runs the whole cell again.

Files in DIR (docs/episode-format.md): ``sweep.json`` (the grid; a folder made with another grid
is refused), ``episodes.jsonl`` (one record per episode, appended as each ends: a re-run runs
only the missing ones), ``summary.json`` (``scenarios.report.aggregate`` per cell) and
``saving_vs_latency_<mode>.png``. ``--workers K`` runs the episodes in K local processes,
``--ray ADDRESS`` in Ray actors (``pip install -e ".[cluster]"``); all call :func:`run_job`, the
one per-episode function, so the records do not depend on where an episode ran.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import itertools
import json
import multiprocessing as mp
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from scenarios import episode, pickup
from scenarios.config import ADAPTIVE, DEFAULT_IEN, MODES, PickupConfig, PickupError
from scenarios.jsonable import json_default
from scenarios.report import format_blocks, format_table, summary_of
from scenarios.sweep_files import (
    FORMAT_VERSION,
    GRID_AXES,
    Cell,
    SweepError,
    SweepFolder,
    episode_key,
    flag,
    record_key,
)
from sim.cli import (
    OneLineArgumentParser,
    check_output_dir,
    fail,
    non_negative_float,
    one_thread_per_process,
    positive_int,
)
from sim.workers import results_of

PROG = "python -m scenarios.sweep"
# what fixes a sweep's episodes (sweep.json); --out, --workers and --ray only say where they run
IDENTITY = (*GRID_AXES, "modes", "trials", "seed", "recordings")
RAY_MISSING = '--ray needs Ray, which is not installed: pip install -e ".[cluster]" (or pip install "ray>=2.9")'
_DEFAULTS = PickupConfig()
IEN_ESTIMATORS = ("ien", ADAPTIVE)  # the estimators that read --checkpoint (a grid axis for them only)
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


@dataclass
class SweepConfig:
    """Flags of ``python -m scenarios.sweep`` (one field per flag; the grid's are lists)."""

    out: Path = Path("sweep")
    latency_ms: list[float] = field(default_factory=lambda: [_DEFAULTS.channel.latency_ms])
    jitter_ms: list[float] = field(default_factory=lambda: [_DEFAULTS.channel.jitter_ms])
    th_target: list[float] = field(default_factory=lambda: [_DEFAULTS.robot.th_target])
    estimator: list[str] = field(default_factory=lambda: [_DEFAULTS.estimator.name])
    checkpoint: list[Path] = field(default_factory=lambda: [DEFAULT_IEN])
    modes: list[str] = field(default_factory=lambda: ["reactive", "proactive"])
    trials: int = 3  # trials per cell, the same in every cell
    seed: int = 0
    recordings: Path | None = None
    workers: int = 1
    ray: str | None = None  # "local", "auto" or a cluster address
    adapt: bool = False  # motion / fusion cells adapt to their operator (pickup --adapt): sessions

    def learning(self) -> frozenset[str]:
        """The estimators whose cells are one operator's session (they learn across trials)."""
        return frozenset({ADAPTIVE, *(ADAPTS if self.adapt else ())})

    def cells(self) -> list[Cell]:
        out = []
        for lat, jit, th, est in itertools.product(self.latency_ms, self.jitter_ms, self.th_target, self.estimator):
            for ck in (self.checkpoint if est in IEN_ESTIMATORS else [None]):
                out.append(Cell(float(lat), float(jit), float(th), est, None if ck is None else str(ck)))
        return out

    def jobs(self, n_trials: int) -> list[Job]:
        """Cell by cell (a worker's models serve a run of jobs), trial by trial, mode by mode, as pickup runs them."""
        return [Job(c, i, m) for c in self.cells() for i in range(n_trials) for m in self.modes]

    def pickup_config(self, cell: Cell | None = None) -> PickupConfig:
        """The settings ``python -m scenarios.pickup --compare --MODE ...`` runs with the cell's flags."""
        kw = {} if cell is None else {
            "latency_ms": cell.latency_ms, "jitter_ms": cell.jitter_ms, "th_target": cell.th_target,
            "estimator": cell.estimator, "checkpoint": Path(cell.checkpoint) if cell.checkpoint else DEFAULT_IEN,
            "adapt": self.adapt and cell.estimator in ADAPTS}
        return PickupConfig.of(**{m: True for m in self.modes}, compare=len(self.modes) > 1, trials=self.trials,
                               seed=self.seed, recordings=self.recordings, **kw)

    def grid(self) -> dict:
        """What sweep.json holds: every flag that fixes the episodes."""
        g = {name: getattr(self, name) for name in IDENTITY}
        g.update({k: [float(v) for v in g[k]] for k in ("latency_ms", "jitter_ms", "th_target")})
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


# ----------------------------------------------------------------------------- one episode
@dataclass(frozen=True)
class EpisodeFunctions:
    """What a sweep calls to make trials, load models and run one episode: by default the pickup
    run's own; the tests swap in fakes (module-level functions, so that they reach the workers)."""

    load_trials: Callable[[PickupConfig], list[dict]] = pickup.load_trials
    load_models: Callable[[PickupConfig], object] = pickup.load_models
    run_episode: Callable[..., dict] = episode.run_episode


def run_job(job: Job, trial: dict, sweep: SweepConfig, fns: EpisodeFunctions, models: dict) -> dict:
    """One episode of the sweep, as its record in episodes.jsonl: the same function here, in a
    local worker and in a Ray actor. ``models``: the caller's cache of loaded models, filled here."""
    cfg = sweep.pickup_config(job.cell)
    loader = fns.load_models  # by name: a function shipped to a Ray worker arrives as a new object per task
    key = (f"{loader.__module__}.{loader.__qualname__}", cfg.estimator.name, str(cfg.estimator.checkpoint))
    if key not in models:
        models[key] = fns.load_models(cfg)
    ep = fns.run_episode(trial, job.trial, job.mode, cfg, models[key])
    ep["th_target"] = cfg.robot.th_target  # as scenarios.pickup.run records it
    record = {"cell": dataclasses.asdict(job.cell), "trial": job.trial, "mode": job.mode, "episode": ep}
    # what a record reads back as from episodes.jsonl (numpy scalars to numbers), wherever it ran
    return json.loads(json.dumps(record, default=json_default))


def sessions(jobs: list[Job], learning: frozenset[str] = frozenset({ADAPTIVE})) -> list[list[Job]]:
    """The jobs as units, each run in one place, in order: all of an adaptive cell's jobs, in the
    order given (one operator's session: its estimator learns from each trial before the next),
    and every other job alone (its estimator resets per episode: it may run anywhere)."""
    units: list[list[Job]] = []
    adaptive: dict[Cell, list[Job]] = {}
    for job in jobs:
        if job.cell.estimator not in learning:
            units.append([job])
            continue
        if job.cell not in adaptive:
            adaptive[job.cell] = []
            units.append(adaptive[job.cell])
        adaptive[job.cell].append(job)
    return units


def is_session(unit: list[Job], learning: frozenset[str] = frozenset({ADAPTIVE})) -> bool:
    return unit[0].cell.estimator in learning


class EpisodeRunner:
    """Runs units of the sweep in one process (this one, a local worker process or a Ray actor),
    keeping its models between the lone jobs it runs; an adaptive session gets models of its own,
    made for it and dropped after (no other cell's learning in them)."""

    def __init__(self, sweep: SweepConfig, fns: EpisodeFunctions):
        self.sweep, self.fns = sweep, fns
        self.models: dict = {}

    def records(self, unit: list[Job], trials: list[dict]) -> Iterator[dict]:
        """A unit's records as its episodes end, run in order (``trials``: each job's trial)."""
        models = {} if is_session(unit, self.sweep.learning()) else self.models
        for job, trial in zip(unit, trials):
            yield run_job(job, trial, self.sweep, self.fns, models)

    def run_unit(self, unit: list[Job], *trials: dict) -> list[dict]:
        return list(self.records(unit, list(trials)))


def run_here(jobs: list[Job], trials: list[dict], sweep: SweepConfig, fns: EpisodeFunctions) -> Iterator[dict]:
    runner = EpisodeRunner(sweep, fns)
    for unit in sessions(jobs, sweep.learning()):
        yield from runner.records(unit, [trials[job.trial] for job in unit])


def _worker(trials: list[dict], sweep: SweepConfig, fns: EpisodeFunctions, units, results) -> None:
    """One local worker process: an EpisodeRunner for every unit it takes from ``units`` (until a
    None); each unit's records (or its error) put on ``results``."""
    one_thread_per_process()  # (this process's main)
    runner = EpisodeRunner(sweep, fns)
    for unit in iter(units.get, None):
        try:
            results.put(("ok", runner.run_unit(unit, *[trials[job.trial] for job in unit])))
        except BaseException as exc:  # back to the parent, which stops the sweep with it
            results.put(("error", exc))
            return


def run_in_processes(jobs: list[Job], trials: list[dict], sweep: SweepConfig, fns: EpisodeFunctions,
                     workers: int) -> Iterator[dict]:
    """The jobs in ``workers`` local processes; records as the episodes end (an adaptive session's
    all at its end). Forked where the platform allows (the trials are then inherited, not pickled),
    else spawned."""
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    units = sessions(jobs, sweep.learning())
    queue, results = ctx.Queue(), ctx.Queue()
    n = min(workers, len(units))
    for unit in [*units, *[None] * n]:
        queue.put(unit)
    procs = [ctx.Process(target=_worker, args=(trials, sweep, fns, queue, results), daemon=True) for _ in range(n)]
    for proc in procs:
        proc.start()
    try:
        for records in results_of(results, procs, len(units)):
            yield from records
    finally:  # a failed episode (or a stopped run) stops the workers: the jobs not yet started are not run
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
            proc.join()


def run_on_ray(jobs: list[Job], trials: list[dict], sweep: SweepConfig, fns: EpisodeFunctions,
               address: str) -> Iterator[dict]:
    """The units on Ray ("local": a Ray started here; "auto": the running cluster), run by one
    :class:`EpisodeRunner` actor per CPU of the cluster, each keeping its models between lone jobs
    (not a session's); a unit goes to the next actor free. (Ray sets OMP_NUM_THREADS=1 in its
    workers, so torch and BLAS run one thread each there, as sim.cli.one_thread_per_process sets
    here.) On a cluster, every node needs this project installed and the checkpoints at the same
    paths."""
    try:
        import ray
    except ImportError:
        raise SweepError(RAY_MISSING) from None
    ray.init(address=address)
    try:
        todo = deque(sessions(jobs, sweep.learning()))
        runner = ray.remote(EpisodeRunner)
        actors = [runner.remote(sweep, fns) for _ in range(max(1, min(int(ray.cluster_resources().get("CPU", 1)),
                                                                       len(todo))))]
        trial_refs = [ray.put(t) for t in trials]  # each trial shipped once, not once per episode
        pending: dict = {}

        def submit(actor) -> None:
            # (a unit's trials as top-level arguments: Ray resolves those references, not ones inside a list)
            unit = todo.popleft()
            pending[actor.run_unit.remote(unit, *[trial_refs[j.trial] for j in unit])] = actor

        for actor in actors:
            if todo:
                submit(actor)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            actor = pending.pop(done[0])
            try:
                records = ray.get(done[0])
            except ray.exceptions.RayTaskError as exc:  # a bad input found in the task: its own one line
                if isinstance(exc.cause, PickupError):
                    raise exc.cause from None
                raise
            if todo:
                submit(actor)
            yield from records
    finally:
        ray.shutdown()


def execute(jobs: list[Job], trials: list[dict], sweep: SweepConfig, fns: EpisodeFunctions) -> Iterator[dict]:
    if sweep.ray is not None:
        return run_on_ray(jobs, trials, sweep, fns, sweep.ray)
    if sweep.workers > 1:
        return run_in_processes(jobs, trials, sweep, fns, sweep.workers)
    return run_here(jobs, trials, sweep, fns)


# ----------------------------------------------------------------------------- summary, table, plots
def summarise(sweep: SweepConfig, records: Iterable[dict]) -> dict:
    """``aggregate`` per cell over the cell's episodes (its modes on the same trials)."""
    by_cell: dict[Cell, list[dict]] = {}
    for rec in records:
        by_cell.setdefault(Cell(**rec["cell"]), []).append({**rec["episode"], "trial": rec["trial"], "mode": rec["mode"]})
    cells = []
    for cell in sweep.cells():
        eps = sorted(by_cell.get(cell, []), key=lambda e: (e["trial"], MODES.index(e["mode"])))
        cells.append({"cell": dataclasses.asdict(cell), "n_episodes": len(eps), "modes": summary_of(eps)})
    return {"format_version": FORMAT_VERSION, "grid": sweep.grid(), "cells": cells}


def format_cells(summary: dict) -> str:
    shown = []
    for c in summary["cells"]:
        per_block = format_blocks(c["modes"])  # (a long or an adaptive cell's)
        shown.append(f"{Cell(**c['cell']).label()} ({c['n_episodes']} episodes)\n{format_table(c['modes'])}"
                     + (f"\n\n{per_block}" if per_block else ""))
    return "\n\n".join(shown)


def plot_savings(summary: dict, out: Path) -> list[Path]:
    """Per mode compared with reactive: the time saved against latency, one line per other
    combination (estimator, threshold, and jitter / checkpoint where they vary), 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "reactive" not in summary["grid"]["modes"]:
        return []
    paths = []
    for mode in [m for m in summary["grid"]["modes"] if m != "reactive"]:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for label, points in _saving_lines(summary, mode).items():
            x, y, lo, hi = (list(v) for v in zip(*points))
            ax.errorbar(x, y, yerr=[[a - b for a, b in zip(y, lo)], [b - a for a, b in zip(y, hi)]], marker="o",
                        capsize=3, label=label)
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_xlabel("one-way latency (ms)")
        ax.set_ylabel("time saved vs reactive (s), 95 % CI")
        ax.set_title(f"{mode}: time saved against latency")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / f"saving_vs_latency_{mode}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def _saving_lines(summary: dict, mode: str) -> dict[str, list[tuple]]:
    """{line label: [(latency, saving, ci low, ci high)] by latency} over the cells with a saving."""
    grid = summary["grid"]
    shown = ["estimator", "th_target"] + [a for a in ("jitter_ms", "checkpoint") if len(grid[a]) > 1]
    lines: dict[str, list[tuple]] = {}
    for c in summary["cells"]:
        s = c["modes"].get(mode, {})
        if s.get("time_saved_vs_reactive_s") is None:
            continue
        cell = c["cell"]
        label = ", ".join(_axis_label(a, cell[a]) for a in shown if cell[a] is not None)
        lo, hi = s["time_saved_vs_reactive_ci95_s"]
        lines.setdefault(label, []).append((cell["latency_ms"], s["time_saved_vs_reactive_s"], lo, hi))
    return {k: sorted(v) for k, v in lines.items()}


def _axis_label(axis: str, value) -> str:
    if axis == "checkpoint":
        return Path(value).name
    if axis == "estimator":
        return str(value)
    return f"{axis} {value:g}"


# ----------------------------------------------------------------------------- the run
def run(sweep: SweepConfig, fns: EpisodeFunctions | None = None) -> dict:
    """Every episode of the grid not yet in ``--out``, then the summary, table and plots."""
    fns = fns or EpisodeFunctions()
    sweep.validate()
    folder = SweepFolder(sweep.out)
    folder.claim(sweep.grid())
    # recordings are cheap to read and say how many trials there are; fresh reaches are made only if needed
    trials = fns.load_trials(sweep.pickup_config()) if sweep.recordings is not None else None
    jobs = sweep.jobs(len(trials) if trials is not None else sweep.trials)
    wanted = {job.key() for job in jobs}
    records: dict[tuple, dict] = {}
    for rec in folder.finished():
        if record_key(rec) in wanted:
            records.setdefault(record_key(rec), rec)
    restart_broken_sessions(jobs, records, folder, sweep.learning())
    todo = [job for job in jobs if job.key() not in records]
    if todo:
        trials = trials if trials is not None else fns.load_trials(sweep.pickup_config())
        stream = execute(todo, trials, sweep, fns)
        try:
            for rec in _progress(stream, total=len(jobs), done=len(jobs) - len(todo)):
                folder.append(rec)
                records[record_key(rec)] = rec
        finally:  # stops the workers at once if anything here fails
            stream.close()
    summary = summarise(sweep, records.values())
    folder.write_summary(summary)
    print(format_cells(summary))
    for path in plot_savings(summary, sweep.out):
        print(f"plot: {path}")
    return summary


def restart_broken_sessions(jobs: list[Job], records: dict[tuple, dict], folder: SweepFolder,
                            learning: frozenset[str] = frozenset({ADAPTIVE})) -> None:
    """An adaptive cell run in part (a stopped run) cannot go on from there (its estimator's learning
    is not in the folder): its records are dropped, from ``records`` and the folder, and the whole
    cell runs again from its first trial."""
    dropped: set[tuple] = set()
    for unit in sessions(jobs, learning):
        done = [job.key() for job in unit if job.key() in records]
        if is_session(unit, learning) and 0 < len(done) < len(unit):
            print(f"{unit[0].cell.label()}: an adaptive session cannot resume in the middle: its {len(done)} "
                  f"finished episodes of {len(unit)} are dropped and the cell runs again", file=sys.stderr)
            dropped.update(done)
    if dropped:
        folder.drop(dropped)
        for key in dropped:
            del records[key]


def _progress(records: Iterator[dict], total: int, done: int) -> Iterator[dict]:
    """The records as they come, with a bar of the episodes done and left and one line per episode."""
    from tqdm import tqdm

    with tqdm(total=total, initial=done, unit="episode", desc="sweep", file=sys.stderr) as bar:
        bar.set_postfix_str(f"{total - done} left")
        for rec in records:
            bar.write(f"{Cell(**rec['cell']).label()}: {pickup.episode_line(rec['episode'])}")
            bar.set_postfix_str(f"{total - bar.n - 1} left", refresh=False)
            bar.update(1)
            yield rec


# ----------------------------------------------------------------------------- CLI
def parse_args(argv: list[str] | None = None) -> SweepConfig:
    d = SweepConfig()
    ap = OneLineArgumentParser(prog=PROG, description="The pickup scenario over a grid of settings (every cell on "
                               "the same trials): episodes.jsonl, summary.json, a table and plots in --out.")
    ap.add_argument("--out", type=Path, required=True, metavar="DIR", help="the sweep's folder (re-run: goes on)")
    ap.add_argument("--latency-ms", type=non_negative_float, nargs="+", default=d.latency_ms, metavar="L")
    ap.add_argument("--jitter-ms", type=non_negative_float, nargs="+", default=d.jitter_ms, metavar="J")
    ap.add_argument("--th-target", type=float, nargs="+", default=d.th_target, metavar="T", help="each in (0, 1)")
    ap.add_argument("--estimator", nargs="+", default=d.estimator, metavar="E",
                    help="built-ins of python -m scenarios.pickup --estimator, or module:Class. An ien-adaptive cell "
                         "is one operator's session: its episodes run in order in one process, and a re-run does not "
                         "resume a partly run one, it runs the whole cell again")
    ap.add_argument("--checkpoint", type=Path, nargs="+", default=d.checkpoint, metavar="C",
                    help="IEN checkpoint folders (a grid axis of --estimator ien and ien-adaptive only)")
    ap.add_argument("--modes", nargs="+", default=d.modes, metavar="M",
                    help=f"some of {' '.join(MODES)} (saving needs reactive; default reactive proactive)")
    ap.add_argument("--trials", type=positive_int, default=d.trials, metavar="N", help="trials per cell, the same in every cell")
    ap.add_argument("--seed", type=int, default=d.seed, metavar="S", help="fresh reaches' seed and the channel's jitter seed")
    ap.add_argument("--recordings", type=Path, default=None, metavar="DIR", help="a trial .npz or a folder of them (else fresh reaches)")
    ap.add_argument("--workers", type=positive_int, default=d.workers, metavar="K", help="local processes running episodes")
    ap.add_argument("--ray", default=None, metavar="ADDRESS",
                    help='run the episodes in Ray actors: "local" starts Ray here, "auto" joins a running cluster')
    ap.add_argument("--adapt", action="store_true",
                    help="motion and fusion cells adapt to their operator (pickup --adapt): each such cell is one "
                         "operator's session, run in order in one process")
    ns = ap.parse_args(argv)
    return SweepConfig(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(SweepConfig)})


def main(argv: list[str] | None = None, fns: EpisodeFunctions | None = None) -> int:
    try:
        sweep = parse_args(argv)
        one_thread_per_process()
        run(sweep, fns)
    except PickupError as exc:  # SweepError, and the pickup run's own (trials, models, estimator output)
        return fail(PROG, exc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
