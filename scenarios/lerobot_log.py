"""Episodes as a LeRobot v3.0 dataset (``--lerobot DIR`` of ``scenarios.pickup``, ``scenarios.live``
and ``scenarios.sweep``).

Each episode of the run is one dataset episode, sampled at ``FPS`` = 15 Hz of simulated time
(every ``EVERY_TICKS`` = 16th of the 240 Hz control ticks: frame k is the state after control tick
16k + 1, at k / 15 s + 1 / 240 s). Its features (``features_for``; docs/episode-format.md, "LeRobot
dataset"): ``observation.state`` (base x, y, yaw and the torso, arm and finger joint positions),
``action`` (the references commanded at that tick, same names), ``observation.images.head`` (the
robot's head camera, video), ``observation.images.hand_depth`` (the user's hand depth frame of that
moment as an 8-bit grey video), the intent fields ``observation.intent.*`` (the latest estimate's
per-cup probabilities padded to ``MAX_CUPS``, its hand frame, the cup the robot heads for or -1,
the confirmation's arrival) and the task text ("pick up cup 1 by its handle").

A new DIR (or an empty one) becomes a dataset; an existing dataset of the same robot type, fps and
feature set is appended to (episode and frame indices go on, the new episodes in new files, stats,
tasks and totals updated); any other folder is refused in one line before any work. The new files
are built in ``.NAME.<pid>.lerobot-partial`` beside DIR and moved in when the run ends well (the
metadata last), so a failed run leaves DIR as it was. One writer at a time per DIR.
Format rules: ``scenarios.lerobot_format`` (``check_dataset``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from scenarios.config import PickupError
from scenarios.lerobot_files import ParquetFiles, VideoFiles
from scenarios.lerobot_format import (
    CODEBASE_VERSION,
    DATA_PATH,
    EPISODES_PATH,
    INFO_PATH,
    STATS_PATH,
    TASKS_PATH,
    aggregate_stats,
    comparable,
    data_schema,
    feature_stats,
    image_stats,
    info_template,
    is_video,
    next_file,
    read_tasks,
    stats_to_json,
    write_tasks,
)
from scenarios.writer_cost import timed

EXTRA_HINT = 'pip install -e ".[lerobot]"'
ROBOT_TYPE = "tiago"
CONTROL_HZ = 240
FPS = 15  # the dataset's frames per second of simulated time (30: the writer cost ~20 % of the run's wall)
EVERY_TICKS = CONTROL_HZ // FPS
MAX_CUPS = 3  # the scenes hold two or three cups; probabilities of further perceived cups are dropped
HAND_NEAR_MM, HAND_FAR_MM = 250.0, 900.0  # the hand depth video's grey ramp: 255 at near, 1 at far, 0 no return
BASE_NAMES = ("base_x", "base_y", "base_yaw")
ARM_NAMES = ("torso_lift_joint",) + tuple(f"arm_{i}_joint" for i in range(1, 8))  # control.kinematics.ARM_JOINT_NAMES
HAND_NAMES = ("hand_thumb_flex_1_joint", "hand_thumb_flex_2_joint", "hand_index_flex_1_joint",
              "hand_index_flex_2_joint", "hand_index_flex_3_joint", "hand_middle_flex_1_joint",
              "hand_middle_flex_2_joint", "hand_middle_flex_3_joint", "hand_ring_flex_1_joint",
              "hand_ring_flex_2_joint", "hand_ring_flex_3_joint", "hand_little_flex_1_joint",
              "hand_little_flex_2_joint", "hand_little_flex_3_joint")  # sim.robot.HAND_FLEX_JOINTS
JOINT_NAMES = BASE_NAMES + ARM_NAMES + HAND_NAMES  # observation.state and action, in this order
HEAD, HAND = "observation.images.head", "observation.images.hand_depth"


def require_writers():
    """``pyarrow`` and ``av``; PickupError naming the extra when one is missing."""
    try:
        import av
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise PickupError(f"--lerobot needs pyarrow and av (PyAV), which are not installed: {EXTRA_HINT}") from None
    return pyarrow, av


def features_for(head_hw: tuple[int, int], hand_hw: tuple[int, int]) -> dict:
    """The dataset's features (lerobot's dtype / shape / names) for these image sizes."""
    def video(hw):
        return {"dtype": "video", "shape": [int(hw[0]), int(hw[1]), 3], "names": ["height", "width", "channels"]}

    def vec(names, dtype="float32"):
        return {"dtype": dtype, "shape": [len(names)], "names": list(names)}

    def one(dtype="int64"):
        return {"dtype": dtype, "shape": [1], "names": None}

    return {
        "observation.state": vec(JOINT_NAMES),
        "action": vec(JOINT_NAMES),
        HEAD: video(head_hw),
        HAND: video(hand_hw),
        "observation.intent.probabilities": vec([f"cup_{i}" for i in range(MAX_CUPS)]),
        "observation.intent.estimate_frame": one(),
        "observation.intent.committed_cup": one(),
        "observation.intent.confirmed": one(),
        "timestamp": one("float32"),
        "frame_index": one(),
        "episode_index": one(),
        "index": one(),
        "task_index": one(),
    }


def shapes_of(trial: dict) -> tuple[tuple[int, int], tuple[int, int]]:
    """(head camera, hand depth) image sizes (height, width) of a trial's episodes."""
    from scenarios.episode import scene_config_from_trial

    cfg = scene_config_from_trial(trial)
    if len(trial["hand_depth_mm"]):
        hand = np.asarray(trial["hand_depth_mm"][0]).shape[:2]
    else:  # a live camera's trial, no frame yet: the hand camera's size
        from sim.hand_camera import HandCameraConfig

        hand = (HandCameraConfig().height, HandCameraConfig().width)
    return (cfg.image_height, cfg.image_width), (int(hand[0]), int(hand[1]))


def task_text(cup: int, grasp: str) -> str:
    return f"pick up cup {int(cup)} by its {'handle' if grasp == 'handle' else 'body'}"


def hand_grey(mm: np.ndarray) -> np.ndarray:
    """A hand depth frame (uint16 mm) as (H, W, 3) uint8 grey: near bright, no return black."""
    mm = np.asarray(mm, np.float32)
    near = np.clip((HAND_FAR_MM - mm) / (HAND_FAR_MM - HAND_NEAR_MM), 0.0, 1.0)
    g = np.where(mm > 0, 1 + np.rint(near * 254), 0).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


# ----------------------------------------------------------------------------- checks before any work
def _refuse(path: Path, why: str) -> PickupError:
    return PickupError(f"--lerobot {path}: {why}")


def check_path(path: Path) -> dict | None:
    """``--lerobot``'s folder refused (PickupError, one line) where it cannot be written, is not
    empty and holds no v3.0 dataset, or holds one of another robot type, fps or feature set; the
    existing dataset's ``info.json`` (None: a new dataset). Nothing is written."""
    from sim.cli import check_output_dir

    path = Path(path)
    try:
        check_output_dir(path, "--lerobot")
    except ValueError as exc:
        raise PickupError(str(exc)) from None
    if not path.exists() or not any(path.iterdir()):
        return None
    try:
        info = json.loads((path / INFO_PATH).read_text())
    except FileNotFoundError:
        raise _refuse(path, f"the folder is not empty and holds no LeRobot dataset (no {INFO_PATH}): "
                            "give a new or empty folder") from None
    except (OSError, ValueError) as exc:
        raise _refuse(path, f"{INFO_PATH} cannot be read ({exc})") from None
    if not isinstance(info, dict) or info.get("codebase_version") != CODEBASE_VERSION:
        got = info.get("codebase_version") if isinstance(info, dict) else None
        raise _refuse(path, f"holds a LeRobot dataset of codebase_version {got!r}; only {CODEBASE_VERSION} is "
                            "appended to")
    if info.get("robot_type") != ROBOT_TYPE:
        raise _refuse(path, f"holds a dataset of robot_type {info.get('robot_type')!r}, not {ROBOT_TYPE!r}: "
                            "give another folder")
    if info.get("fps") != FPS:
        raise _refuse(path, f"holds a dataset at {info.get('fps')} fps, not {FPS}: give another folder")
    differs = feature_difference(info.get("features") or {}, features_for((0, 0), (0, 0)), shapes=False)
    if differs:
        raise _refuse(path, f"holds a dataset of another feature set ({differs}): give another folder")
    for sub in ("", "meta", "meta/episodes", "data", "videos"):
        folder = path / sub
        if folder.exists() and not os.access(folder, os.W_OK | os.X_OK):
            raise _refuse(path, f"cannot append, folder {folder} is not writable")
    return info


def feature_difference(old: dict, new: dict, shapes: bool = True) -> str:
    """'' when the two feature sets are the same (``shapes=False``: the video shapes not compared),
    else the first difference in words."""
    a, b = comparable(old), comparable(new)
    if not shapes:
        for d in (a, b):
            for f in d.values():
                if f["dtype"] == "video":
                    f["shape"] = None
    if set(a) != set(b):
        extra, missing = sorted(set(a) - set(b)), sorted(set(b) - set(a))
        return "; ".join(x for x in (f"it has {', '.join(extra)}" if extra else "",
                                     f"it lacks {', '.join(missing)}" if missing else "") if x)
    for k in b:
        if a[k] != b[k]:
            return f"{k}: {a[k]} there, {b[k]} here"
    return ""


# ----------------------------------------------------------------------------- the run's dataset
class LerobotLog:
    """The run's dataset: :meth:`episode` per episode (a ``frame_callback``), :meth:`close` at the
    end (``ok=False``: nothing of the run kept). ``bind`` fixes the image sizes (before any episode
    where the trials are known; else at the first episode)."""

    def __init__(self, path: Path):
        self.pa, self.av = require_writers()
        self.path = Path(path)
        self.old_info = check_path(self.path)
        self.wall_s = 0.0
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.lerobot-partial")
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.features: dict | None = None
        self.rows: list[dict] = []  # this run's episodes' meta rows
        self.skipped = 0
        self.closed = False
        self._load_existing()

    def _load_existing(self) -> None:
        import pyarrow.parquet as pq

        self.tasks: list[str] = []
        self.stats: dict = {}
        self.n_old_episodes = self.n_episodes = self.n_frames = 0
        last = {}  # stream -> the last (chunk, file) the existing dataset uses
        if self.old_info is not None:
            info, root = self.old_info, self.path
            self.n_old_episodes = self.n_episodes = int(info["total_episodes"])
            self.n_frames = int(info["total_frames"])
            try:
                self.tasks = read_tasks(root / TASKS_PATH) if (root / TASKS_PATH).exists() else []
                stats = json.loads((root / STATS_PATH).read_text()) if (root / STATS_PATH).exists() else {}
                for f in sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet")):
                    names = pq.read_schema(f).names
                    cols = [c for c in names if c.endswith("/chunk_index") or c.endswith("/file_index")]
                    table = pq.read_table(f, columns=cols).to_pydict()
                    for c in cols:
                        stream = c.rsplit("/", 1)[0]
                        for pair in zip(table.get(f"{stream}/chunk_index", []), table.get(f"{stream}/file_index", [])):
                            last[stream] = max(last.get(stream, (0, -1)), tuple(int(v) for v in pair))
            except (OSError, ValueError, KeyError, StopIteration) as exc:
                raise _refuse(self.path, f"the existing dataset's metadata cannot be read ({exc})") from None
            self.stats = {k: {s: np.asarray(v) for s, v in ft.items()} for k, ft in stats.items()}
        self.first = {s: next_file(*last[s]) if s in last else (0, 0) for s in
                      ("data", "meta/episodes", f"videos/{HEAD}", f"videos/{HAND}")}

    def bind(self, head_hw, hand_hw) -> None:
        """The image sizes; refused (one line) where they differ from the existing dataset's or the run's."""
        features = features_for(head_hw, hand_hw)
        if self.features is not None:
            if features != self.features:
                raise PickupError(f"--lerobot {self.path}: an episode's images ({head_hw[1]}x{head_hw[0]} head, "
                                  f"{hand_hw[1]}x{hand_hw[0]} hand) differ from the run's first; one dataset holds "
                                  "one size")
            return
        if self.old_info is not None:
            differs = feature_difference(self.old_info["features"], features)
            if differs:
                raise _refuse(self.path, f"holds a dataset of another feature set ({differs}): give another folder")
        self.features = features
        self.data = ParquetFiles(self, "data", DATA_PATH, data_schema(features))
        self.videos = {k: VideoFiles(self, k, features[k]["shape"], FPS) for k in (HEAD, HAND)}

    def bind_trials(self, trials: list[dict]) -> None:
        for trial in trials:
            self.bind(*shapes_of(trial))

    def episode(self, trial: dict, trial_index: int, mode: str, th_target: float, log=None) -> EpisodeLerobot:
        self.bind(*shapes_of(trial))
        return EpisodeLerobot(self, trial, trial_index, mode, log)

    # ------------------------------------------------------------------ one episode's frames
    @timed
    def add_episode(self, frames: dict, task: str, extra: dict | None = None) -> None:
        """One episode from its frames (``EpisodeLerobot.frames``: arrays by feature, images (N, H, W, 3))."""
        n = len(frames["observation.state"])
        if n == 0:  # (no control tick: nothing to pick)
            self.skipped += 1
            return
        if task not in self.tasks:
            self.tasks.append(task)
        ep_index = self.n_episodes
        cols = {k: np.asarray(v) for k, v in frames.items() if k in self.features and not is_video(self.features[k])}
        cols.update(timestamp=(np.arange(n) / FPS).astype(np.float32), frame_index=np.arange(n),
                    episode_index=np.full(n, ep_index), index=self.n_frames + np.arange(n),
                    task_index=np.full(n, self.tasks.index(task)))
        row = {"episode_index": ep_index, "tasks": [task], "length": n}
        row.update(self.data.write(cols, n))
        row.update({"dataset_from_index": self.n_frames, "dataset_to_index": self.n_frames + n})
        ep_stats = {}
        for key, video in self.videos.items():
            row.update(video.write(frames[key]))
            ep_stats[key] = image_stats(frames[key])
        for key, ft in self.features.items():
            if not is_video(ft):
                ep_stats[key] = feature_stats(cols[key])
        for key, st in ep_stats.items():
            for s, v in st.items():
                row[f"stats/{key}/{s}"] = np.asarray(v).tolist()
        row.update(extra or {})
        self.rows.append(row)
        self.stats = {k: aggregate_stats([self.stats[k], st]) if k in self.stats else st for k, st in ep_stats.items()}
        self.n_episodes += 1
        self.n_frames += n

    # ------------------------------------------------------------------ the end
    @timed
    def close(self, ok: bool = True) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            if self.features is not None:
                self.data.close()
                for v in self.videos.values():
                    v.close()
            if ok and self.rows:
                self._commit()
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def _commit(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        chunk, file = self.first["meta/episodes"]
        for row in self.rows:
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = chunk, file
        columns = list(self.rows[0])
        ep_path = self.tmp / EPISODES_PATH.format(chunk_index=chunk, file_index=file)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pydict({c: [r[c] for r in self.rows] for c in columns}), ep_path)
        info = dict(self.old_info) if self.old_info is not None else info_template(FPS, ROBOT_TYPE, self.features)
        features = json.loads(json.dumps(self.features))
        for key, video in self.videos.items():
            features[key]["info"] = (self.old_info or {}).get("features", {}).get(key, {}).get("info") or video.info()
        info.update(features=features, total_episodes=self.n_episodes, total_frames=self.n_frames,
                    total_tasks=len(self.tasks), splits={"train": f"0:{self.n_episodes}"})
        meta = {TASKS_PATH: lambda p: write_tasks(p, self.tasks),
                STATS_PATH: lambda p: p.write_text(json.dumps(stats_to_json(self.stats), indent=4)),
                INFO_PATH: lambda p: p.write_text(json.dumps(info, indent=4))}
        if self.old_info is None:  # a new dataset: the whole folder moved into place at once
            (self.tmp / "meta").mkdir(parents=True, exist_ok=True)
            for rel, write in meta.items():
                write(self.tmp / rel)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.exists():
                self.path.rmdir()  # (empty: check_path)
            os.replace(self.tmp, self.path)
            return
        # appending: the new files first (nothing refers to them yet), the metadata last, info.json the very last
        new_files = sorted(p for p in self.tmp.rglob("*") if p.is_file() and p != ep_path)
        for f in new_files + [ep_path]:
            dest = self.path / f.relative_to(self.tmp)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(f, dest)
        for rel, write in meta.items():
            part = self.path / f"{rel}.{os.getpid()}.partial"
            write(part)
            os.replace(part, self.path / rel)

    def limit_bytes(self, key: str) -> float:
        """``data_files_size_in_mb`` / ``video_files_size_in_mb`` (the existing dataset's) in bytes."""
        return 1e6 * float((self.old_info or {}).get(key) or info_template(FPS, ROBOT_TYPE, {})[key])

    def summary(self) -> str:
        new = self.n_episodes - self.n_old_episodes
        appended = f", appended to {self.n_old_episodes} existing" if self.n_old_episodes else ""
        skipped = f", {self.skipped} without a control tick left out" if self.skipped else ""
        return (f"wrote LeRobot dataset {self.path} ({new} episodes{appended}{skipped}, {self.n_frames} frames in all "
                f"at {FPS} fps, {self.wall_s:.2f} s writing)")


# ----------------------------------------------------------------------------- one episode
class EpisodeLerobot:
    """One episode's frames: a ``frame_callback`` of ``scenarios.episode`` (called each control tick
    with the scene and the session; every ``EVERY_TICKS``-th is a frame); the estimates come from
    ``log`` (an ``EpisodeLog``). :meth:`end` hands the episode to the run's dataset."""

    def __init__(self, run: LerobotLog | None, trial: dict, trial_index: int, mode: str, log):
        self.run, self.trial, self.trial_index, self.mode, self.log = run, trial, trial_index, mode, log
        self.n = 0
        self.cols: dict[str, list] = {k: [] for k in ("observation.state", "action", HEAD, HAND,
                                                      "observation.intent.probabilities",
                                                      "observation.intent.estimate_frame",
                                                      "observation.intent.committed_cup", "observation.intent.confirmed")}
        self.joint_ids = None
        self.hand_hw = shapes_of(trial)[1]
        self.wall_s = 0.0

    @timed
    def __call__(self, scene, session, heat=None) -> None:
        if self.n % EVERY_TICKS == 0:
            self._frame(scene, session)
        self.n += 1

    def _frame(self, scene, session) -> None:
        import pybullet as p

        from sim.camera import render

        robot = scene.robot
        if self.joint_ids is None:
            self.joint_ids = [robot.joint_index[n] for n in ARM_NAMES + HAND_NAMES]
        q = [s[0] for s in p.getJointStates(robot.body_id, self.joint_ids, physicsClientId=scene.client)]
        fingers = dict(zip(HAND_NAMES, q[len(ARM_NAMES):]))
        fingers.update({k: float(v) for k, v in session.fingers.items() if k in fingers})
        c = self.cols
        c["observation.state"].append([*robot.base_xy_yaw, *q])
        c["action"].append([*np.asarray(session.traj.position, float), *(fingers[n] for n in HAND_NAMES)])
        c[HEAD].append(render(scene.client, scene.camera, robot.camera_pose(), scene.lighting,
                              segmentation=False)["rgb"])
        c[HAND].append(self._hand(float(scene.t_s)))
        probs = np.zeros(MAX_CUPS)
        frame = 0
        if self.log is not None and self.log.probs:
            latest = np.asarray(self.log.probs[-1], float)[:MAX_CUPS]
            probs[:len(latest)] = latest
            frame = int(self.log.frames[-1])
        c["observation.intent.probabilities"].append(probs)
        c["observation.intent.estimate_frame"].append(frame)
        decided = session.decided()  # (what the robot has committed to, its plan possibly still being made)
        c["observation.intent.committed_cup"].append(int(decided["goal"][0]) if decided["goal"] is not None else -1)
        c["observation.intent.confirmed"].append(int(bool(decided["confirmed"])))

    def _hand(self, t: float) -> np.ndarray:
        """The user's hand depth frame of time ``t`` (the last captured by then; a live camera's
        first frame may still be missing: black), grey, at the dataset's size."""
        h, w = self.run.features[HAND]["shape"][:2] if self.run is not None else self.hand_hw
        t_s = np.asarray(self.trial["t_s"], float)
        if len(t_s) == 0 or len(self.trial["hand_depth_mm"]) == 0:
            return np.zeros((h, w, 3), np.uint8)
        k = int(np.clip(np.searchsorted(t_s, t, side="right") - 1, 0, len(self.trial["hand_depth_mm"]) - 1))
        mm = np.asarray(self.trial["hand_depth_mm"][k])
        if mm.shape[:2] != (h, w):
            import cv2

            mm = cv2.resize(mm, (w, h), interpolation=cv2.INTER_NEAREST)
        return hand_grey(mm)

    def frames(self) -> dict:
        """The episode's frames as arrays by feature (images (N, H, W, 3) uint8)."""
        out = {}
        for k, v in self.cols.items():
            if k in (HEAD, HAND):
                out[k] = np.asarray(v, np.uint8)
            elif k in ("observation.state", "action", "observation.intent.probabilities"):
                out[k] = np.asarray(v, np.float32).reshape(len(v), -1)
            else:
                out[k] = np.asarray(v, np.int64)
        return out

    def task_and_extra(self, ep: dict) -> tuple[str, dict]:
        """The task text (the confirmed cup, by its perceived index, and grasp) and the episode's own
        columns in ``meta/episodes`` (``teleop/...``)."""
        cup = ep.get("target_perceived", ep.get("target", self.trial["target_index"]))
        task = task_text(cup, ep.get("grasp_type", str(self.trial["grasp_type"])))
        done = ep.get("completion_s")
        return task, {"teleop/mode": self.mode, "teleop/trial": int(self.trial_index),
                      "teleop/success": bool(ep.get("success")), "teleop/completion_s": float("nan") if done is None
                      else float(done)}

    def end(self, ep: dict, trial: dict | None = None) -> None:
        self.trial = trial if trial is not None else self.trial
        task, extra = self.task_and_extra(ep)
        self.run.add_episode(self.frames(), task, extra)
        self.cols = {k: [] for k in self.cols}


# ----------------------------------------------------------------------------- a sweep's episodes
def staged_name(cfg, trial_index: int, mode: str) -> str:
    """The file a sweep's episode leaves its frames in (the same from the worker's PickupConfig and
    from the record's cell: ``SweepConfig.pickup_config``)."""
    import hashlib

    key = json.dumps([cfg.channel.latency_ms, cfg.channel.jitter_ms, cfg.robot.th_target, cfg.estimator.name,
                      str(cfg.estimator.checkpoint), int(trial_index), mode])
    return hashlib.sha1(key.encode()).hexdigest()[:16] + ".npz"


def record_episode(staged: Path, run_episode, trial: dict, trial_index: int, mode: str, cfg, models, **kwargs) -> dict:
    """A sweep's ``run_episode`` with ``--lerobot``: the episode run with a frame recorder, its frames
    left in ``staged`` (a module-level function: a ``functools.partial`` of it reaches the workers);
    :meth:`LerobotLog.add_staged` adds them to the dataset where the record arrives."""
    from scenarios.media import EpisodeLog

    log = EpisodeLog()
    recorder = EpisodeLerobot(None, trial, trial_index, mode, log)
    ep = run_episode(trial, trial_index, mode, cfg, models, log=log, frame_callback=recorder, **kwargs)
    task, extra = recorder.task_and_extra(ep)
    staged = Path(staged)
    staged.mkdir(parents=True, exist_ok=True)
    part = staged / f".{staged_name(cfg, trial_index, mode)}.{os.getpid()}.partial"
    with open(part, "wb") as f:
        np.savez(f, **recorder.frames(), task=np.array(task), extra=np.array(json.dumps(extra)),
                 wall_s=np.array(recorder.wall_s))
    os.replace(part, staged / staged_name(cfg, trial_index, mode))
    return ep


def add_staged(run: LerobotLog, path: Path) -> None:
    """A sweep's episode from the frames its worker left (the file removed once added)."""
    with np.load(path) as z:
        frames = {k: z[k] for k in z.files if k not in ("task", "extra", "wall_s")}
        task, extra, wall = str(z["task"]), json.loads(str(z["extra"])), float(z["wall_s"])
    if len(frames[HEAD]):
        run.bind(frames[HEAD].shape[1:3], frames[HAND].shape[1:3])
    run.wall_s += wall
    run.add_episode(frames, task, extra)
    Path(path).unlink()
