"""Record simulated reach trials (one ``.npz`` per trial, see docs/recording-format.md).

Generator mode::

    python -m sim.record --trials N --seed S --out DIR [--cups 2-3] [--user NAME|--user-seed K|--population]
                         [--workers K] [--gaze-accuracy-deg A] [--gaze-lead-s L] [--gaze-lookahead-rate R]

Trial i is a pure function of (S, i) and the flags: scene layout, target, user (drawn from the
six training users unless --user/--user-seed fixes one, or --population gives every trial its
own person from the population prior), reach and rendering. Existing complete
files are skipped (resumable), files are written atomically, and ``DIR/index.json`` lists all
trials.

Balance: the cup count, the target's left/middle/right rank in the robot image and the grasp
type (handle/wrap) follow a low-discrepancy sequence over i, and scenes are searched (up to 30
seeds) until the cup at that rank presents that grasp; 30 % of 3-cup trials are also searched
for a "close" layout (another cup within 8 deg of bearing of the target). Every cup of an
accepted scene is equally likely to be the target, so the scene alone does not reveal it.

The eye tracker (``trial["gaze"]``, sim.gaze) is each user's own; ``--gaze-accuracy-deg``,
``--gaze-lead-s`` and ``--gaze-lookahead-rate`` set the tracker's accuracy, the target fixation's
mean lead and the look-ahead rate for every user instead (a study of what gaze is worth). They
change the gaze samples only (the hand frames are bit for bit those without them), and
``index.json`` records them (``gaze_settings``); a folder recorded with other settings is refused.

Kinematics mode (replay a recorded wrist path instead of the generator)::

    python -m sim.record --kinematics FILE.csv --seed S --target K --out FILE.npz

The CSV has columns ``t_s, x_m, y_m, z_m, aperture_m`` and optionally ``wrist_roll_rad``; the
path starts at its own origin and is mapped onto the reach from the user's rest position to
the perceived target (``sim.user.kinematics_reach``). The scene is trial 0 of seed S.

Kinematics folder mode (a session of recorded reaches, e.g. ``python -m sim.human_reach``'s)::

    python -m sim.record --kinematics DIR --seed S --out OUTDIR [--trials N] [--cups 2|3|2-3]
                         [--user NAME|--user-seed K] [--workers K]

Trial i replays the i-th CSV of DIR (file-name order; the first N with ``--trials N``, default
all) onto trial i of seed S exactly as generator mode makes trial i (scene search, balanced
target and grasp, user), so OUTDIR is a dataset folder like generator mode's (resumable,
``index.json``, each entry also naming its CSV under ``"kinematics"``). ``--target`` is refused:
the targets come from the balance.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections.abc import Iterator
from dataclasses import fields
from pathlib import Path

from sim.cli import (
    OneLineArgumentParser,
    fail,
    non_negative_int,
    positive_float,
    positive_int,
)
from sim.gaze import add_tracker_flags
from sim.kinematics_csv import kinematics_files, read_kinematics_csv
from sim.recording import FORMAT_VERSION, RecordingError, load_trial, save_trial
from sim.trial_maker import RecordConfig, TrialMaker
from sim.workers import results_of

PROG = "python -m sim.record"


# ----------------------------------------------------------------------------- the dataset folder
def trial_path(out: Path, index: int) -> Path:
    return out / f"trial_{index:05d}.npz"


def index_entry(path: Path, trial: dict) -> dict:
    return {"file": path.name, "trial_index": trial["trial_index"], "target_index": trial["target_index"],
            "grasp_type": trial["grasp_type"], "n_cups": int(len(trial["cup_positions_m"])),
            "user": trial["user_style"]["name"], "layout": trial["layout"], "scene_seed": trial["scene_seed"],
            "frames": int(len(trial["t_s"]))}


# ----------------------------------------------------------------------------- workers
def _quiet_native_output() -> None:
    """PyBullet's C++ URDF importer prints warnings on fd 1/2 at every reset; silence them in
    worker processes (Python exceptions still travel back to the parent)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)


def _record_one(maker: TrialMaker, task: tuple[int, int, str, dict | None]) -> dict:
    seed, index, out, kin = task
    path = trial_path(Path(out), index)
    try:
        trial = maker.make(seed, index, kinematics=kin)
    except ValueError as exc:
        if kin is None:
            raise
        raise ValueError(f"{kin['file']}: {exc}") from None
    save_trial(path, trial)
    return index_entry(path, trial)


def _record_here(cfg: RecordConfig, todo: list[tuple]) -> Iterator[dict]:
    maker = TrialMaker(cfg)
    try:
        for task in todo:
            yield _record_one(maker, task)
    finally:
        maker.close()


def _worker(cfg: RecordConfig, quiet: bool, tasks, results) -> None:
    """One worker process: its own TrialMaker for every task it takes from ``tasks`` (until a
    None), each index entry (or the first error) put on ``results``."""
    if quiet:
        _quiet_native_output()
    maker = TrialMaker(cfg)
    try:
        for task in iter(tasks.get, None):
            try:
                results.put(("ok", _record_one(maker, task)))
            except Exception as exc:  # back to the parent, which stops the run with it
                results.put(("error", exc))
                return
    finally:
        maker.close()


def _record_in_processes(cfg: RecordConfig, todo: list[tuple], quiet: bool) -> Iterator[dict]:
    """The tasks in ``cfg.workers`` spawned processes; the index entries as trials end."""
    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    n_workers = min(cfg.workers, len(todo))
    for task in [*todo, *[None] * n_workers]:
        tasks.put(task)
    procs = [ctx.Process(target=_worker, args=(cfg, quiet, tasks, results), daemon=True) for _ in range(n_workers)]
    for proc in procs:
        proc.start()
    try:
        yield from results_of(results, procs, len(todo))
    finally:  # (after an error, the trials not yet made are not waited for)
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
            proc.join()


def check_gaze_settings(cfg: RecordConfig) -> None:
    """A folder whose ``index.json`` records other tracker settings than these flags is refused
    (ValueError naming the flags): its trials' gaze is another study's."""
    path = cfg.out / "index.json"
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text()).get("gaze_settings", {})
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return  # (not this tool's index: the trials themselves are checked one by one)
    if old != cfg.gaze_settings():
        raise ValueError(f"--out {cfg.out} holds trials recorded with the tracker settings {old or 'of each user'}, "
                         f"not {cfg.gaze_settings() or 'of each user'} (give another --out, or that folder's --gaze-* flags)")


def _same_gaze(trial: dict, settings: dict) -> bool:
    """The trial's gaze (if any) has these tracker settings."""
    style = getattr(trial.get("gaze"), "style", None) or {}
    return all(style.get(k) == v for k, v in settings.items()) if "gaze" in trial else True


def _existing_entries(cfg: RecordConfig, n: int, source: str) -> tuple[dict[int, dict], list[int]]:
    """Trials of ``cfg.out`` already complete (same seed, index, source and tracker settings): their
    index entries, and the indices still to record."""
    entries, todo = {}, []
    for i in range(n):
        path = trial_path(cfg.out, i)
        if path.is_file():
            try:
                t = load_trial(path)
                if t["seed"] == cfg.seed and t["trial_index"] == i and t["source"] == source \
                        and _same_gaze(t, cfg.gaze_settings()):
                    entries[i] = index_entry(path, t)
                    continue
            except RecordingError:
                pass
        todo.append(i)
    return entries, todo


def record_dataset(cfg: RecordConfig, progress: bool = True, quiet_workers: bool = True,
                   kinematics: list[dict] | None = None) -> dict:
    """Record trials 0..N-1 of ``cfg.seed`` into the folder ``cfg.out`` (resumable) and write
    ``index.json``. With ``kinematics`` (folder mode: :func:`read_kinematics_folder`, read from
    ``cfg.kinematics`` when not given) trial i replays ``kinematics[i]`` and N is their count."""
    from tqdm import tqdm

    if kinematics is None and cfg.kinematics_folder():
        kinematics = read_kinematics_folder(cfg)
    n = cfg.trials if kinematics is None else len(kinematics)
    check_gaze_settings(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    for stale in cfg.out.glob(".*.partial"):
        stale.unlink()
    entries, todo_indices = _existing_entries(cfg, n, "generator" if kinematics is None else "kinematics")
    todo = [(cfg.seed, i, str(cfg.out), None if kinematics is None else kinematics[i]) for i in todo_indices]
    t0 = time.perf_counter()
    bar = tqdm(total=n, initial=len(entries), unit="trial", disable=not progress, desc="recording")
    if todo:
        results = _record_here(cfg, todo) if cfg.workers == 1 else _record_in_processes(cfg, todo, quiet_workers)
        try:
            for e in results:
                entries[e["trial_index"]] = e
                bar.update(1)
        finally:
            results.close()
    bar.close()
    elapsed = time.perf_counter() - t0
    n_frames = len(todo) * cfg.frames
    if kinematics is not None:
        for i, e in entries.items():
            e["kinematics"] = kinematics[i]["file"]
    index = {"format_version": FORMAT_VERSION, "seed": cfg.seed, "trials": n,
             "config": {f.name: (str(getattr(cfg, f.name)) if isinstance(getattr(cfg, f.name), Path)
                                 else getattr(cfg, f.name)) for f in fields(cfg)},
             "gaze_settings": cfg.gaze_settings(), "entries": [entries[i] for i in sorted(entries)]}
    tmp = cfg.out / ".index.json.partial"
    tmp.write_text(json.dumps(index, indent=1))
    os.replace(tmp, cfg.out / "index.json")
    return {"recorded": len(todo), "skipped": n - len(todo), "seconds": elapsed,
            "frames_per_s": n_frames / elapsed if elapsed > 0 and n_frames else 0.0, "index": index}




def read_kinematics_folder(cfg: RecordConfig) -> list[dict]:
    """The first ``cfg.n_trials()`` CSVs of the folder ``cfg.kinematics``, each as
    :func:`read_kinematics_csv` reads it plus ``"file"`` (its name); ValueError (one line) on
    the first bad one."""
    return [{"file": p.name, **read_kinematics_csv(p)} for p in kinematics_files(cfg.kinematics)[: cfg.n_trials()]]


# ----------------------------------------------------------------------------- CLI
def parse_args(argv: list[str] | None = None) -> RecordConfig:
    ap = OneLineArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=positive_int, default=0,
                    help="number of trials (generator mode; with a --kinematics folder the first N CSVs, default all)")
    ap.add_argument("--seed", type=non_negative_int, required=True, help="dataset seed S: trial i is a function of (S, i)")
    ap.add_argument("--out", type=Path, required=True,
                    help="output folder (generator, --kinematics DIR) or .npz file (--kinematics FILE.csv)")
    ap.add_argument("--cups", default="2-3", help="cups per scene: 2, 3 or 2-3 (default)")
    who = ap.add_mutually_exclusive_group()
    who.add_argument("--user", default=None, help="a named user style (sim.user.NAMED_USERS)")
    who.add_argument("--user-seed", type=non_negative_int, default=None, help="a random user style from the population prior")
    who.add_argument("--population", action="store_true",
                     help="every trial its own person from the population prior (never a named user)")
    ap.add_argument("--workers", type=positive_int, default=1, help="parallel worker processes")
    ap.add_argument("--kinematics", type=Path, default=None,
                    help="replay this wrist-path CSV instead of the generator, or a folder of them (trial i: the i-th)")
    ap.add_argument("--target", type=int, default=None, help="target cup index (--kinematics FILE.csv mode)")
    ap.add_argument("--frames", type=positive_int, default=60, help="frames per trial (default 60)")
    ap.add_argument("--fps", type=positive_float, default=30.0, help="frame rate (default 30)")
    ap.add_argument("--hand-size", default="80x60", help="hand camera WxH, 4:3 (default 80x60, the IEN input)")
    add_tracker_flags(ap)
    ns = ap.parse_args(argv)
    cfg = RecordConfig(**vars(ns))
    try:
        cfg.validate()
        check_gaze_settings(cfg)
    except ValueError as exc:
        ap.error(str(exc))
    return cfg


def _record_file(cfg: RecordConfig) -> int:
    """File mode: one CSV replayed onto trial 0 of the seed, written to the .npz ``cfg.out``."""
    try:
        kin = read_kinematics_csv(cfg.kinematics)
    except ValueError as exc:
        return fail(PROG, exc)
    maker = TrialMaker(cfg)
    try:
        trial = maker.make(cfg.seed, 0, kinematics=kin, target=cfg.target)
    except ValueError as exc:
        return fail(PROG, exc)
    finally:
        maker.close()
    try:
        save_trial(cfg.out, trial)
    except OSError as exc:
        return fail(PROG, f"cannot write {cfg.out}: {exc.strerror or exc}")
    print(f"wrote {cfg.out} (target {trial['target_index']}, {trial['grasp_type']} grasp, {len(trial['t_s'])} frames)")
    return 0


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    if cfg.kinematics is not None and not cfg.kinematics_folder():
        return _record_file(cfg)
    kinematics = None
    try:
        if cfg.kinematics_folder():
            kinematics = read_kinematics_folder(cfg)  # every CSV is checked before any trial is made
        res = record_dataset(cfg, kinematics=kinematics)
    except ValueError as exc:
        if kinematics is None:  # (generator mode: a bug, not bad input)
            raise
        return fail(PROG, exc)
    except OSError as exc:
        return fail(PROG, f"cannot write to {cfg.out}: {exc.strerror or exc}")
    print(f"recorded {res['recorded']} trials, skipped {res['skipped']} existing, in {res['seconds']:.1f} s "
          f"({res['frames_per_s']:.1f} frames/s); index: {cfg.out / 'index.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
