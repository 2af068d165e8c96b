"""A study as one command: the pickup scenario over a grid of settings, every cell on the same trials.

    python -m scenarios.sweep --out DIR [--latency-ms L ...] [--jitter-ms J ...] [--th-target T ...]
        [--estimator E ...] [--checkpoint C ...] [--gaze-accuracy-deg A ...] [--gaze-lead-s L ...]
        [--gaze-lookahead-rate R ...] [--modes M ...] [--trials N] [--seed S]
        [--recordings DIR] [--workers K] [--ray ADDRESS] [--lerobot DIR]

A cell is one combination of the grid's flags (latency x jitter x threshold x estimator, and x
checkpoint for the IEN estimators, the ones that read one, and x the eye tracker's settings where
given); every cell runs every mode on every trial, each episode once, with the same
``scenarios.episode.run_episode`` and the ``PickupConfig`` that ``python -m scenarios.pickup`` builds from the same flags. The trials are
made once (``scenarios.pickup.load_trials``), so every cell sees the same reaches; cells with other
tracker settings (``--gaze-accuracy-deg``, ``--gaze-lead-s``, ``--gaze-lookahead-rate``: sim.record's
flags, for every user) see the same hand frames with the gaze those settings make.

An ``ien-adaptive`` cell is one operator's session: its estimator learns from each confirmed
trial before the next, so its episodes run in order, in one process, with models of their own
(``scenarios.sweep_runner.sessions``); the other cells' episodes run anywhere, in any order. A
session cannot resume in the middle: a re-run drops a partly run adaptive cell's records and runs
the whole cell again.

Files in DIR (docs/episode-format.md): ``sweep.json`` (the grid; a folder made with another grid
is refused), ``episodes.jsonl`` (one record per episode, appended as each ends: a re-run runs
only the missing ones), ``summary.json`` (``scenarios.report.aggregate`` per cell) and
``saving_vs_latency_<mode>.png`` (and, for each tracker setting the grid varies,
``gaze_<setting>.png``: saving and wrong commits against it, ``scenarios.report.plot_gaze_axes``).
``--workers K`` runs the episodes in K local processes, ``--ray ADDRESS`` in Ray actors (``pip install -e ".[cluster]"``); all call
``scenarios.sweep_runner.run_job``, the one per-episode function, so the records do not depend on
where an episode ran. ``--lerobot DIR`` writes the episodes this run runs as a LeRobot v3.0 dataset
(``scenarios.lerobot_log``: each worker leaves an episode's frames in ``DIR/.lerobot-frames`` of --out,
added to the dataset here as its record arrives; a re-run appends the episodes it runs).
"""

from __future__ import annotations

import dataclasses
import functools
import shutil
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path

from control.plan_clock import PLAN_CLOCKS
from scenarios import pickup
from scenarios.config import ADAPTIVE, MODES, PickupError
from scenarios.report import format_blocks, format_table, plot_gaze_axes, summary_of
from scenarios.sweep_config import Job, SweepConfig
from scenarios.sweep_files import (
    FORMAT_VERSION,
    Cell,
    SweepFolder,
    record_key,
)
from scenarios.sweep_runner import EpisodeFunctions, execute, is_session, sessions
from sim.cli import (
    OneLineArgumentParser,
    fail,
    non_negative_float,
    one_thread_per_process,
    positive_int,
)
from sim.gaze import add_tracker_flags

PROG = "python -m scenarios.sweep"


# ----------------------------------------------------------------------------- summary, table, plots
def summarise(sweep: SweepConfig, records: Iterable[dict]) -> dict:
    """``aggregate`` per cell over the cell's episodes (its modes on the same trials)."""
    by_cell: dict[Cell, list[dict]] = {}
    for rec in records:
        by_cell.setdefault(Cell(**rec["cell"]), []).append({**rec["episode"], "trial": rec["trial"], "mode": rec["mode"]})
    cells = []
    for cell in sweep.cells():
        eps = sorted(by_cell.get(cell, []), key=lambda e: (e["trial"], MODES.index(e["mode"])))
        cells.append({"cell": cell.to_json(), "n_episodes": len(eps), "modes": summary_of(eps)})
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
        by_key = make_trials(sweep, fns, trials, {job.cell.gaze() for job in todo})
        dataset = open_lerobot(sweep, trials if trials is not None else list(next(iter(by_key.values())).values()))
        if dataset is not None:
            fns = dataclasses.replace(fns, run_episode=functools.partial(
                lerobot_record, staged_frames(sweep), fns.run_episode))
        stream = execute(todo, {k: t for per in by_key.values() for k, t in per.items()}, sweep, fns)
        try:
            for rec in _progress(stream, total=len(jobs), done=len(jobs) - len(todo)):
                folder.append(rec)
                records[record_key(rec)] = rec
                if dataset is not None:
                    add_to_lerobot(sweep, dataset, rec)
        finally:  # stops the workers at once if anything here fails
            stream.close()
            if dataset is not None:  # (the episodes whose records are in the folder: a re-run runs only the others)
                dataset.close(ok=True)
                shutil.rmtree(staged_frames(sweep), ignore_errors=True)
                print(dataset.summary(), file=sys.stderr)
    summary = summarise(sweep, records.values())
    folder.write_summary(summary)
    print(format_cells(summary))
    for path in [*plot_savings(summary, sweep.out), *plot_gaze_axes(summary, sweep.out)]:
        print(f"plot: {path}")
    return summary


def make_trials(sweep: SweepConfig, fns: EpisodeFunctions, recorded: list[dict] | None,
                gazes: set[tuple]) -> dict[tuple, dict[tuple, dict]]:
    """The trials of the cells to run, by tracker settings, each keyed as ``Job.trial_key()``: the
    recordings (their own gaze), or fresh reaches made once per tracker setting of the grid (the same
    hand frames, another gaze: the gaze has its own generator, sim.trial_maker)."""
    out = {}
    for gaze in [g for g in sweep.gaze_variants() if g in gazes]:
        made = recorded if recorded is not None else fns.load_trials(sweep.trials_config(gaze))
        out[gaze] = {(gaze, i): t for i, t in enumerate(made)}
    return out


def staged_frames(sweep: SweepConfig) -> Path:
    return sweep.out / ".lerobot-frames"


def open_lerobot(sweep: SweepConfig, trials: list[dict]):
    """``--lerobot``: the dataset the run's episodes go to (their image sizes checked against an
    existing dataset's before any episode); else None."""
    if sweep.lerobot is None:
        return None
    from scenarios.lerobot_log import LerobotLog

    shutil.rmtree(staged_frames(sweep), ignore_errors=True)  # (a stopped run's)
    dataset = LerobotLog(sweep.lerobot)
    dataset.bind_trials(trials)
    return dataset


def lerobot_record(staged: Path, run_episode, *args, **kwargs) -> dict:
    from scenarios.lerobot_log import record_episode

    return record_episode(staged, run_episode, *args, **kwargs)


def add_to_lerobot(sweep: SweepConfig, dataset, rec: dict) -> None:
    from scenarios.lerobot_log import add_staged, staged_name

    cfg = sweep.pickup_config(Cell(**rec["cell"]))
    add_staged(dataset, staged_frames(sweep) / staged_name(cfg, rec["trial"], rec["mode"]))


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
                    help="IEN checkpoint folders (a grid axis of --estimator ien, ien-adaptive and auto only)")
    add_tracker_flags(ap, nargs="+", default=[None])  # grid axes: each a list of values (default: each user's own)
    ap.add_argument("--modes", nargs="+", default=d.modes, metavar="M",
                    help=f"some of {' '.join(MODES)} (saving needs reactive; default reactive proactive)")
    ap.add_argument("--plan-clock", choices=PLAN_CLOCKS, default=d.plan_clock,
                    help="planning on the simulated clock (pickup --plan-clock): charged, free or wall")
    ap.add_argument("--trials", type=positive_int, default=d.trials, metavar="N", help="trials per cell, the same in every cell")
    ap.add_argument("--seed", type=int, default=d.seed, metavar="S", help="fresh reaches' seed and the channel's jitter seed")
    ap.add_argument("--recordings", type=Path, default=None, metavar="DIR", help="a trial .npz or a folder of them (else fresh reaches)")
    ap.add_argument("--workers", type=positive_int, default=d.workers, metavar="K", help="local processes running episodes")
    ap.add_argument("--ray", default=None, metavar="ADDRESS",
                    help='run the episodes in Ray actors: "local" starts Ray here, "auto" joins a running cluster')
    ap.add_argument("--adapt", action="store_true",
                    help="motion and fusion cells adapt to their operator (pickup --adapt): each such cell is one "
                         "operator's session, run in order in one process")
    ap.add_argument("--lerobot", type=Path, default=None, metavar="DIR",
                    help="write the episodes this run runs as a LeRobot v3.0 dataset in DIR (appended to an existing "
                         "one of this robot and feature set; pip install -e '.[lerobot]')")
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
