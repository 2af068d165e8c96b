"""Where a sweep's episodes run: here, in local worker processes or in Ray actors, each through
:func:`run_job`, the one per-episode function, so a record does not depend on where its episode
ran; an adaptive cell's jobs are one unit (:func:`sessions`), run in order in one place. The trials are
given by ``Job.trial_key()`` (the cell's tracker settings and the trial index: cells that vary the
eye tracker have trials of their own, the same hand frames with another gaze)."""

from __future__ import annotations

import json
import multiprocessing as mp
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from scenarios import episode, pickup
from scenarios.config import ADAPTIVE, PickupConfig, PickupError
from scenarios.jsonable import json_default
from scenarios.sweep_config import RAY_MISSING, Job, SweepConfig
from scenarios.sweep_files import Cell, SweepError
from sim.cli import one_thread_per_process
from sim.workers import results_of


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
    record = {"cell": job.cell.to_json(), "trial": job.trial, "mode": job.mode, "episode": ep}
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


def run_here(jobs: list[Job], trials: dict[tuple, dict], sweep: SweepConfig, fns: EpisodeFunctions) -> Iterator[dict]:
    runner = EpisodeRunner(sweep, fns)
    for unit in sessions(jobs, sweep.learning()):
        yield from runner.records(unit, [trials[job.trial_key()] for job in unit])


def _worker(trials: dict[tuple, dict], sweep: SweepConfig, fns: EpisodeFunctions, units, results) -> None:
    """One local worker process: an EpisodeRunner for every unit it takes from ``units`` (until a
    None); each unit's records (or its error) put on ``results``."""
    one_thread_per_process()  # (this process's main)
    runner = EpisodeRunner(sweep, fns)
    for unit in iter(units.get, None):
        try:
            results.put(("ok", runner.run_unit(unit, *[trials[job.trial_key()] for job in unit])))
        except BaseException as exc:  # back to the parent, which stops the sweep with it
            results.put(("error", exc))
            return


def run_in_processes(jobs: list[Job], trials: dict[tuple, dict], sweep: SweepConfig, fns: EpisodeFunctions,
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


def run_on_ray(jobs: list[Job], trials: dict[tuple, dict], sweep: SweepConfig, fns: EpisodeFunctions,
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
        trial_refs = {k: ray.put(t) for k, t in trials.items()}  # each trial shipped once, not once per episode
        pending: dict = {}

        def submit(actor) -> None:
            # (a unit's trials as top-level arguments: Ray resolves those references, not ones inside a list)
            unit = todo.popleft()
            pending[actor.run_unit.remote(unit, *[trial_refs[j.trial_key()] for j in unit])] = actor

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


def execute(jobs: list[Job], trials: dict[tuple, dict], sweep: SweepConfig, fns: EpisodeFunctions) -> Iterator[dict]:
    if sweep.ray is not None:
        return run_on_ray(jobs, trials, sweep, fns, sweep.ray)
    if sweep.workers > 1:
        return run_in_processes(jobs, trials, sweep, fns, sweep.workers)
    return run_here(jobs, trials, sweep, fns)


