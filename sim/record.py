"""Record simulated reach trials (one ``.npz`` per trial, see docs/recording-format.md).

Generator mode::

    python -m sim.record --trials N --seed S --out DIR [--cups 2-3] [--user NAME|--user-seed K|--population]
                         [--workers K]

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

import io
import json
import math
import multiprocessing as mp
import os
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from sim.cli import (
    OneLineArgumentParser,
    check_output_dir,
    check_output_file,
    fail,
    non_negative_int,
    one_line,
    positive_float,
)
from sim.hand import UserRoom, render_reach
from sim.hand_camera import HandCameraConfig
from sim.recording import FORMAT_VERSION, RecordingError, load_trial, robot_view_fields, save_trial
from sim.user import (
    TRAIN_USERS,
    ReachGoal,
    UserStyle,
    generate_reach,
    grasp_part_size_m,
    grasp_point_world,
    grasp_type_for,
    handle_angle_to_user_rad,
    kinematics_reach,
    perceived_target_m,
    room_T_hand_camera,
    sample_user_style,
    user_style,
)
from sim.workers import results_of

CLOSE_BEARING_DEG = 8.0  # two cups this close in bearing (seen from the robot camera) = "close" layout
CLOSE_LAYOUT_FRACTION = 0.3  # share of 3-cup trials whose layout is searched to have such a pair
# (with two cups on this table a pair within 8 deg is rare, ~2 % of scenes, so 2-cup trials are not searched)
MAX_LAYOUT_TRIES = 30
PROG = "python -m sim.record"


@dataclass
class RecordConfig:
    """Flags of ``python -m sim.record`` (one dataclass, parsed into argparse)."""

    out: Path
    seed: int = 0
    trials: int = 0
    cups: str = "2-3"
    user: str | None = None
    user_seed: int | None = None
    population: bool = False
    workers: int = 1
    kinematics: Path | None = None
    target: int | None = None
    frames: int = 60
    fps: float = 30.0
    hand_size: str = "80x60"

    def cup_range(self) -> tuple[int, int]:
        parts = self.cups.split("-")
        try:
            lo, hi = (int(parts[0]), int(parts[-1]))
        except ValueError:
            raise ValueError(f"--cups must be 2, 3 or 2-3, got {self.cups!r}") from None
        if len(parts) > 2 or not (2 <= lo <= hi <= 3):
            raise ValueError(f"--cups must be 2, 3 or 2-3, got {self.cups!r}")
        return lo, hi

    def hand_camera(self) -> HandCameraConfig:
        try:
            w, h = (int(v) for v in self.hand_size.lower().split("x"))
        except ValueError:
            raise ValueError(f"--hand-size must look like 80x60, got {self.hand_size!r}") from None
        cfg = HandCameraConfig(width=w, height=h)
        try:
            cfg.validate()
        except ValueError as exc:
            raise ValueError(f"--hand-size {self.hand_size}: {exc}") from None
        return cfg

    def validate(self) -> None:
        """Every flag, and that --out can be written (ValueError naming the flag)."""
        self.cup_range()
        self.hand_camera()
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        if sum((self.user is not None, self.user_seed is not None, self.population)) > 1:
            raise ValueError("give one of --user, --user-seed, --population")
        if self.user is not None:
            user_style(self.user)
        if self.user_seed is not None and self.user_seed < 0:
            raise ValueError(f"--user-seed must be >= 0, got {self.user_seed}")
        if self.frames < 1 or not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError("--frames must be >= 1 and --fps a finite number > 0")
        if self.workers < 1:
            raise ValueError("--workers must be >= 1")
        if self.kinematics_folder():
            self._validate_kinematics_folder()
        elif self.kinematics is None:
            if self.trials < 1:
                raise ValueError("--trials must be >= 1 (or give --kinematics FILE.csv)")
            if self.target is not None:
                raise ValueError("--target is only for --kinematics mode")
            check_output_dir(self.out, "--out")
        else:
            if self.target is None:
                raise ValueError("--kinematics needs --target K")
            if self.out.suffix != ".npz":
                raise ValueError("in --kinematics mode --out is the .npz file to write")
            n_cups = trial_balance(self, self.seed, 0)[0]
            if not 0 <= self.target < n_cups:
                raise ValueError(f"--target {self.target} is not a cup index of seed {self.seed}'s scene "
                                 f"(0..{n_cups - 1})")
            check_output_file(self.out, "--out", (".npz",))


    def kinematics_folder(self) -> bool:
        """--kinematics names a folder of CSVs (folder mode), not one CSV file."""
        return self.kinematics is not None and self.kinematics.is_dir()

    def _validate_kinematics_folder(self) -> None:
        if self.target is not None:
            raise ValueError(f"--target is for one --kinematics FILE.csv; with the folder {self.kinematics} "
                             "the targets come from the balance, as in generator mode")
        n = len(kinematics_files(self.kinematics))
        if n == 0:
            raise ValueError(f"--kinematics {self.kinematics}: the folder has no .csv files")
        if self.trials < 0 or self.trials > n:
            raise ValueError(f"--trials {self.trials}: the folder {self.kinematics} has {n} CSV files "
                             f"(give 1..{n}, or leave --trials out for all)")
        check_output_dir(self.out, "--out")

    def n_trials(self) -> int:
        """Trials of a dataset folder: --trials, or in folder mode the CSV count when not given."""
        if self.kinematics_folder() and self.trials == 0:
            return len(kinematics_files(self.kinematics))
        return self.trials


# ----------------------------------------------------------------------------- one trial
class TrialMaker:
    """Holds one worker's PyBullet clients (robot scenes per cup count, the user's room)."""

    def __init__(self, cfg: RecordConfig):
        from sim.scene import SceneConfig, TableScene

        self.cfg = cfg
        self._scene_cls, self._scene_cfg_cls = TableScene, SceneConfig
        self.scenes: dict[int, object] = {}
        self.room = UserRoom(cfg.hand_camera())

    def scene(self, n_cups: int):
        if n_cups not in self.scenes:
            self.scenes[n_cups] = self._scene_cls(self._scene_cfg_cls(n_cups=n_cups))
        return self.scenes[n_cups]

    def close(self) -> None:
        for s in self.scenes.values():
            s.close()
        self.room.close()

    def style_for(self, rng: np.random.Generator, seed: int, index: int) -> UserStyle:
        pick = int(rng.integers(len(TRAIN_USERS)))  # always drawn, so flags never shift other draws
        if self.cfg.user is not None:
            return user_style(self.cfg.user)
        if self.cfg.user_seed is not None:
            return sample_user_style(self.cfg.user_seed)
        if self.cfg.population:
            return population_user(seed, index)
        return user_style(TRAIN_USERS[pick])

    def make(self, seed: int, index: int, kinematics: dict | None = None, target: int | None = None) -> dict:
        cfg = self.cfg
        rng = np.random.default_rng([int(seed), int(index), 0x7E1A])
        # Balance: the cup count, the target's left-right rank in the robot image and its grasp
        # type come from a 2-D low-discrepancy (R2) sequence over the trial index, so any run of
        # trials covers them evenly; the layout is then searched until the cup at that rank
        # presents that grasp (and, for "close" layouts, has another cup within
        # CLOSE_BEARING_DEG of bearing). Every cup of an accepted scene is equally likely to be
        # the target, so the scene alone does not reveal it.
        n_cups, target_rank, want_grasp = trial_balance(cfg, seed, index)
        style = self.style_for(rng, seed, index)
        want_close = bool(rng.random() < CLOSE_LAYOUT_FRACTION) and n_cups == 3
        scene_seeds = rng.integers(0, 2**31 - 1, MAX_LAYOUT_TRIES)
        scene = self.scene(n_cups)
        layout = "random"
        for scene_seed in scene_seeds:
            used_seed = int(scene_seed)
            obs = scene.reset(used_seed)
            bearings = cup_bearings_deg(scene.cups, obs["world_T_camera"])
            by_rank = [int(i) for i in np.argsort(-bearings)]  # left to right in the image
            ranked_target = by_rank[target_rank]
            gap = min(abs(bearings[ranked_target] - bearings[j]) for j in range(n_cups) if j != ranked_target)
            grasp_ok = grasp_type_for(scene.cups[ranked_target], obs["world_T_camera"], obs["affordance"],
                                      obs["cup_instance"]) == want_grasp
            if grasp_ok and (not want_close or gap <= CLOSE_BEARING_DEG):
                layout = "close_bearing" if gap <= CLOSE_BEARING_DEG else "random"
                break
        T_cam = obs["world_T_camera"]
        if target is not None:
            if not 0 <= target < n_cups:
                raise ValueError(f"--target {target} is not a cup index of this scene (0..{n_cups - 1})")
            target_index = int(target)
        else:
            target_index = ranked_target
        cup = scene.cups[target_index]
        grasp = grasp_type_for(cup, T_cam, obs["affordance"], obs["cup_instance"])
        goal_world = grasp_point_world(cup, grasp, T_cam)
        goal = ReachGoal(target_m=perceived_target_m(goal_world, T_cam, style), grasp_type=grasp,
                         part_size_m=grasp_part_size_m(cup, grasp),
                         handle_angle_rad=handle_angle_to_user_rad(cup, T_cam))
        reach_rng = np.random.default_rng([int(seed), int(index), 0x4EAC])
        if kinematics is None:
            kin = generate_reach(style, goal, reach_rng, n_frames=cfg.frames, fps=cfg.fps)
            source = "generator"
        else:
            kin = kinematics_reach(style, goal, kinematics["t_s"], kinematics["xyz_m"], kinematics["aperture_m"],
                                   kinematics.get("wrist_roll_rad"), cfg.frames, cfg.fps)
            source = "kinematics"
        room_T_cam = room_T_hand_camera(style)
        self.room.reset(style, int(rng.integers(2**31 - 1)), room_T_cam)
        frames = render_reach(self.room, kin)
        return {
            "hand_depth_mm": frames["hand_depth_mm"], "hand_rgb": frames["hand_rgb"], "hand_mask": frames["hand_mask"],
            "t_s": kin["t_s"], "fps": cfg.fps,
            "grip_center_m": kin["grip_center_m"], "wrist_position_m": frames["wrist_position_m"],
            "grip_aperture_m": kin["aperture_m"], "wrist_roll_rad": kin["roll_rad"],
            "hand_intrinsics": self.room.camera.intrinsics, "room_T_hand_camera": room_T_cam,
            **robot_view_fields(obs, scene.cups),
            "target_index": target_index, "grasp_type": grasp, "perceived_target_m": goal.target_m,
            "user_style": style.to_json(), "seed": int(seed), "trial_index": int(index),
            "scene_seed": used_seed, "source": source, "hand_mask_source": "ground_truth",
            "layout": layout, "scene_json": scene.scene_json(obs),
        }


def trial_balance(cfg: RecordConfig, seed: int, index: int) -> tuple[int, int, str]:
    """Trial ``index`` of dataset ``seed``: (cup count, the target's left-to-right rank, grasp
    type), from the R2 low-discrepancy sequence (see :meth:`TrialMaker.make`)."""
    lo, hi = cfg.cup_range()
    u1 = (0.5 + (seed * 0.1234567) % 1 + index * 0.7548776662466927) % 1.0
    u2 = (0.5 + (seed * 0.7654321) % 1 + index * 0.5698402909980532) % 1.0
    n_cups = lo + min(int(u1 * (hi - lo + 1)), hi - lo)
    category = min(int(u2 * 2 * n_cups), 2 * n_cups - 1)
    return n_cups, category // 2, ("handle", "wrap")[category % 2]


def population_user(seed: int, index: int) -> UserStyle:
    """Trial ``index`` of dataset ``seed``'s own person under ``--population``: a draw from the
    population prior (:func:`sim.user.sample_user_style`) whose style seed lies above every
    named user's (1000..1007), so no trial is one of the held-out users. Its own generator, so
    the scene, target and reach draws are those of the same trial without the flag."""
    style_seed = int(np.random.default_rng([int(seed), int(index), 0x9E0B]).integers(2**20, 2**31 - 1))
    return sample_user_style(style_seed, name=f"population-{style_seed}")


def cup_bearings_deg(cups, world_T_camera: np.ndarray) -> np.ndarray:
    """Horizontal bearing of each cup seen from the robot camera, degrees (+ = left in the image)."""
    camera_T_world = np.linalg.inv(world_T_camera)
    out = []
    for c in cups:
        pc = camera_T_world[:3, :3] @ np.asarray(c.position_m) + camera_T_world[:3, 3]
        out.append(-math.degrees(math.atan2(pc[0], pc[2])))
    return np.array(out)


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


def _existing_entries(cfg: RecordConfig, n: int, source: str) -> tuple[dict[int, dict], list[int]]:
    """Trials of ``cfg.out`` already complete (same seed, index and source): their index entries,
    and the indices still to record."""
    entries, todo = {}, []
    for i in range(n):
        path = trial_path(cfg.out, i)
        if path.is_file():
            try:
                t = load_trial(path)
                if t["seed"] == cfg.seed and t["trial_index"] == i and t["source"] == source:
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
             "entries": [entries[i] for i in sorted(entries)]}
    tmp = cfg.out / ".index.json.partial"
    tmp.write_text(json.dumps(index, indent=1))
    os.replace(tmp, cfg.out / "index.json")
    return {"recorded": len(todo), "skipped": n - len(todo), "seconds": elapsed,
            "frames_per_s": n_frames / elapsed if elapsed > 0 and n_frames else 0.0, "index": index}


# ----------------------------------------------------------------------------- kinematics CSV
def read_kinematics_csv(path: Path) -> dict:
    """Columns t_s, x_m, y_m, z_m, aperture_m [, wrist_roll_rad]; validated (ValueError, one line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder, not a CSV file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a CSV text file (not UTF-8)") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not text.strip():
        raise ValueError(f"{path}: empty file")
    try:
        with warnings.catch_warnings():  # (genfromtxt warns on stderr about odd rows; they fail below)
            warnings.simplefilter("ignore")
            data = np.genfromtxt(io.StringIO(text), delimiter=",", names=True, dtype=float, autostrip=True)
    except (ValueError, IndexError) as exc:
        raise ValueError(f"{path}: cannot read as CSV ({one_line(exc)})") from None
    if data.dtype.names is None:
        raise ValueError(f"{path}: no header row")
    names = set(data.dtype.names)
    need = ("t_s", "x_m", "y_m", "z_m", "aperture_m")
    missing = [c for c in need if c not in names]
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; has {sorted(names)}")
    data = np.atleast_1d(data)
    if len(data) < 2:
        raise ValueError(f"{path}: needs at least 2 rows")
    cols = {c: np.asarray(data[c], float) for c in data.dtype.names}
    for c, v in cols.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{path}: column {c} has empty or non-numeric values")
    if not np.all(np.diff(cols["t_s"]) > 0):
        raise ValueError(f"{path}: t_s must increase")
    if np.any(cols["aperture_m"] < 0) or np.any(cols["aperture_m"] > 0.3):
        raise ValueError(f"{path}: aperture_m must be within 0..0.3 m")
    return {"t_s": cols["t_s"], "xyz_m": np.stack([cols["x_m"], cols["y_m"], cols["z_m"]], 1),
            "aperture_m": cols["aperture_m"], "wrist_roll_rad": cols.get("wrist_roll_rad")}


def kinematics_files(folder: Path) -> list[Path]:
    """The ``.csv`` files of a --kinematics folder, in file-name order (trial i replays the i-th)."""
    return sorted((p for p in Path(folder).iterdir() if p.suffix.lower() == ".csv" and p.is_file()),
                  key=lambda p: p.name)


def read_kinematics_folder(cfg: RecordConfig) -> list[dict]:
    """The first ``cfg.n_trials()`` CSVs of the folder ``cfg.kinematics``, each as
    :func:`read_kinematics_csv` reads it plus ``"file"`` (its name); ValueError (one line) on
    the first bad one."""
    return [{"file": p.name, **read_kinematics_csv(p)} for p in kinematics_files(cfg.kinematics)[: cfg.n_trials()]]


# ----------------------------------------------------------------------------- CLI
def parse_args(argv: list[str] | None = None) -> RecordConfig:
    ap = OneLineArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=0,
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
    ap.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    ap.add_argument("--kinematics", type=Path, default=None,
                    help="replay this wrist-path CSV instead of the generator, or a folder of them (trial i: the i-th)")
    ap.add_argument("--target", type=int, default=None, help="target cup index (--kinematics FILE.csv mode)")
    ap.add_argument("--frames", type=int, default=60, help="frames per trial (default 60)")
    ap.add_argument("--fps", type=positive_float, default=30.0, help="frame rate (default 30)")
    ap.add_argument("--hand-size", default="80x60", help="hand camera WxH, 4:3 (default 80x60, the IEN input)")
    ns = ap.parse_args(argv)
    cfg = RecordConfig(**vars(ns))
    try:
        cfg.validate()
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
