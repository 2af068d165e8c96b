"""The main job: tele-operated cup pickup, proactive versus reactive, with the time saved.

An episode: TIAGo stands back from the cup table (the base 0.5 m from the table's edge, arm
tucked). At t = 0 the user starts reaching for a cup in the HMD view (a recording, or a
fresh reach of the simulated user). The hand frames stream at 30 fps across a channel with
one-way latency and jitter into the streaming IEN, which also sees the robot's current view
through the learned affordance network. The end of the user's reach is the user's explicit
confirmation of the target (cup and grasp); it crosses the same channel.

Modes (``--reactive`` / ``--proactive`` / ``--oracle`` / ``--hedge``; ``--compare`` runs
several on the same trials):

* reactive: the robot waits for the confirmation, then plans and moves.
* proactive: once a cup's probability exceeds ``th_target`` (on ``commit_frames``
  consecutive frames, default 2) the robot starts toward that cup's predicted grasp
  (pre-grasp, then grasp pose); when the estimate changes it re-targets online (Ruckig, from
  the current position, velocity and acceleration, joining the new cup's path planned from
  rest). The hand closes
  only after the confirmation has arrived, and only on the confirmed cup: a wrong early
  commit costs time, never a wrong grasp.
* oracle: the target is known at t = 0 (the message still has the channel's latency): the
  bound of what any estimator can save.
* hedge: before any cup crosses the threshold, the robot moves toward a configuration that
  serves the likely cups (the probability-weighted mean of their pre-grasp configurations),
  then commits as proactive does.

Completion time: t = 0 until the confirmed cup's bottom is 5 cm above where it stood.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenarios.channel import LatencyChannel
from scenarios.report import MODES, aggregate, format_table
from sim.cli import OneLineArgumentParser

REPO = Path(__file__).resolve().parents[1]
DEFAULT_IEN = REPO / "checkpoints" / "depth-ao"
DEFAULT_AFFORDANCE = REPO / "checkpoints" / "affordance"
LIFT_DONE_M = 0.05  # the confirmed cup lifted this much = task complete
HELD_GRACE_TICKS = 120  # 0.5 s at 240 Hz after the lift ends for the cup to reach LIFT_DONE_M
REACH_END_SPEED_FRACTION = 0.05  # reach ends when the grip speed drops below 5 % of its peak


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
    trials: int = 3  # episodes per mode
    seed: int = 0  # trial seed (fresh reaches) and channel jitter seed
    checkpoint: Path = DEFAULT_IEN  # IEN checkpoint (default: the shipped depth-ao)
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
    gui: bool = False

    def modes(self) -> list[str]:
        chosen = [m for m in MODES if getattr(self, m)]
        if self.compare and not chosen:
            return list(MODES)
        if not chosen:
            return ["proactive"]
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
        if len(self.modes()) > 1 and not self.compare:
            raise PickupError("several modes given: add --compare to run them side by side")
        if self.gui:
            import os

            if not os.environ.get("DISPLAY"):
                raise PickupError("--gui needs a display (DISPLAY is not set); the default is headless")


# ----------------------------------------------------------------------------- trials
def reach_end_s(trial: dict) -> float:
    """When the user's reach ends (= the confirmation is sent).

    From the grip-centre speed: the first sample after the peak where the speed drops below
    5 % of the peak (the onset/offset rule used for the human data). A reach still moving at
    the end of the recording ends with the recording; imported captures (no kinematics) end
    with their last frame.
    """
    t = np.asarray(trial["t_s"], float)
    g = np.asarray(trial["grip_center_m"], float)
    if len(t) < 3 or not np.any(g):
        return float(t[-1])
    v = np.linalg.norm(np.diff(g, axis=0), axis=1) / np.maximum(np.diff(t), 1e-9)
    k_peak = int(np.argmax(v))
    below = np.flatnonzero(v[k_peak:] < REACH_END_SPEED_FRACTION * v[k_peak])
    return float(t[k_peak + below[0] + 1]) if len(below) else float(t[-1])


def load_trials(cfg: PickupConfig) -> list[dict]:
    from sim.recording import RecordingError, load_trial

    if cfg.recordings is not None:
        path = Path(cfg.recordings)
        if path.is_dir():
            files = sorted(path.glob("*.npz"))
            if not files:
                raise PickupError(f"--recordings {path}: no .npz trial files in this folder")
        elif path.is_file():
            files = [path]
        else:
            raise PickupError(f"--recordings {path}: no such file or folder")
        trials = []
        for f in files[: cfg.trials]:
            try:
                trials.append(load_trial(f))
            except RecordingError as exc:
                raise PickupError(str(exc)) from None
        return trials
    from sim.record import RecordConfig, TrialMaker

    maker = TrialMaker(RecordConfig(out=Path("unused"), seed=cfg.seed, trials=cfg.trials, user=cfg.user))
    try:
        return [maker.make(cfg.seed, i) for i in range(cfg.trials)]
    finally:
        maker.close()


def scene_config_from_trial(trial: dict):
    from sim.scene import SceneConfig

    known = {f.name for f in dataclasses.fields(SceneConfig)}
    raw = trial["scene_json"].get("config", {})
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in raw.items() if k in known}
    return SceneConfig(**kw)


# ----------------------------------------------------------------------------- perception
@dataclass
class RobotPerception:
    """What the robot knows of the table: its own camera through the affordance network."""

    affordance: np.ndarray  # (H, W) labels
    cup_instance: np.ndarray  # (H, W) perceived cup index, -1 none
    cup_bboxes_px: np.ndarray  # (M, 4)
    estimates: list  # control.perception.CupEstimate | None per perceived cup
    grasp_affordance: list[str]  # predicted grasp per perceived cup ("handle" | "wrap")
    source: str


def perceive(obs: dict, affordance_net, source: str) -> RobotPerception:
    from control.perception import estimate_cups

    if source == "learned":
        pred = affordance_net.predict(obs["rgb"], obs["depth_m"] if affordance_net.config.use_depth else None)
        aff, inst, boxes = pred["affordance"], pred["cup_instance"], pred["cup_bboxes_px"]
    else:
        aff, inst, boxes = obs["affordance"], obs["cup_instance"], obs["cup_bboxes_px"]
    estimates = estimate_cups({**obs, "affordance": aff, "cup_instance": inst, "cup_bboxes_px": boxes})
    cam_xy = obs["world_T_camera"][:2, 3]
    grasps = [predicted_grasp(est, cam_xy) for est in estimates]
    return RobotPerception(aff, inst, np.asarray(boxes).reshape(-1, 4), estimates, grasps, source)


def predicted_grasp(est, camera_xy: np.ndarray) -> str:
    """The grasp the user will want for a perceived cup: the user's own rule
    (``sim.user.grasp_type_for``) applied to what the robot perceives: "handle" when a handle
    is seen and it points to the viewer's half, else "wrap"."""
    if est is None or not est.has_handle:
        return "wrap"
    to_cam = np.asarray(camera_xy) - est.position_m[:2]
    a = math.atan2(to_cam[1], to_cam[0])
    d = (est.handle_yaw_rad - a + math.pi) % (2 * math.pi) - math.pi
    return "handle" if abs(d) <= math.pi / 2 else "wrap"


def perceived_index_of(boxes: np.ndarray, point_px: np.ndarray) -> int:
    """The perceived cup the user confirmed (the user touches the cup in the HMD image:
    the box holding that point, else the nearest box centre)."""
    best, best_d = -1, np.inf
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        if x0 < 0:
            continue
        if x0 <= point_px[0] <= x1 and y0 <= point_px[1] <= y1:
            d = -1.0 / max((x1 - x0) * (y1 - y0), 1)  # the smallest box holding the point
        else:
            d = float(np.hypot((x0 + x1) / 2 - point_px[0], (y0 + y1) / 2 - point_px[1]))
        if d < best_d:
            best, best_d = i, d
    return best


def confirmed_cup_of(trial: dict, boxes: np.ndarray) -> int:
    """The perceived cup (index into ``boxes``) the user confirms in ``trial``: the one holding
    the centre of the target's true box in the robot image."""
    box = np.asarray(trial["cup_bboxes_px"])[int(trial["target_index"])]
    return perceived_index_of(boxes, np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2]))


# ----------------------------------------------------------------------------- models
@dataclass
class Models:
    estimator: object  # intent.streaming.StreamingEstimator (reset per episode)
    affordance_net: object | None


def load_models(cfg: PickupConfig) -> Models:
    import threadpoolctl
    import torch

    from intent.ien import IEN
    from intent.streaming import StreamingEstimator

    # The IEN runs at batch 1, one frame at a time, beside the physics in this process: one
    # intra-op thread is as fast as two on a quiet machine (~5 ms per step) and stays so when
    # the cores are busy, where two threads spin against each other (measured 5 ms vs 176 ms
    # per step with other jobs running on this 2-core machine).
    torch.set_num_threads(1)
    # NumPy's OpenBLAS likewise: the planner's small matrix products gain nothing from a second
    # thread, and with the plan-ahead worker (control.plan_ahead) on the other core two threads
    # per process spin against each other (one-off timing, rest plans of seed 500 trial 7: 3.3-3.5 s serial
    # with one thread, 3.7-4.4 s with two; in parallel the first plan 2.0-2.2 s vs 2.3-2.9 s)
    threadpoolctl.threadpool_limits(1, user_api="blas")

    try:
        estimator = StreamingEstimator(IEN.from_pretrained(cfg.checkpoint),
                                       horizon_frames=cfg.ien_horizon_frames or None)
    except (OSError, ValueError) as exc:
        raise PickupError(f"--checkpoint {cfg.checkpoint}: {exc}") from None
    net = None
    if cfg.affordance == "learned":
        from intent.affordance_net import AffordanceNet

        try:
            net = AffordanceNet.from_pretrained(cfg.affordance_checkpoint)
        except (OSError, ValueError) as exc:
            raise PickupError(f"affordance checkpoint {cfg.affordance_checkpoint}: {exc}") from None
    return Models(estimator, net)


def hand_frame(trial: dict, k: int, modality: str) -> np.ndarray:
    """Frame k as the IEN's modality reads it (rgb-hand extracts the hand itself, from RGB)."""
    return trial["hand_depth_mm" if modality == "depth" else "hand_rgb"][k]


# ----------------------------------------------------------------------------- one episode
@dataclass
class EpisodeLog:
    t_s: list[float] = field(default_factory=list)
    probs: list[list[float]] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    phases: list[tuple[float, str]] = field(default_factory=list)


def run_episode(trial: dict, trial_index: int, mode: str, cfg: PickupConfig, models: Models,
                log: EpisodeLog | None = None, frame_callback=None) -> dict:
    """One pickup episode in simulated time; returns its report (see module doc)."""
    from control.executor import PickExecutor, PickSession
    from sim.scene import TableScene

    wall0 = time.perf_counter()
    ep = {"mode": mode, "trial": trial_index, "success": False, "completion_s": None, "commit_s": None,
          "commit_frame": None, "wrong_commits": 0, "retargets": 0, "wrong_cup_grasp": False,
          "path_length_m": 0.0, "reason": "", "target": int(trial["target_index"]),
          "grasp_type": str(trial["grasp_type"])}
    scene = TableScene(scene_config_from_trial(trial), gui=cfg.gui)
    session = None
    try:
        obs = scene.reset(int(trial["scene_seed"]))
        ep["scene_matches_recording"] = bool(np.array_equal(obs["rgb"], trial["robot_rgb"]))
        percept = perceive(obs, models.affordance_net, cfg.affordance)
        seen = [i for i, e in enumerate(percept.estimates) if e is not None]
        if not seen:
            ep["reason"] = "nothing to pick: no cup detected in the robot's view"
            return ep
        confirmed_cup = confirmed_cup_of(trial, percept.cup_bboxes_px)
        confirmed_grasp = ep["grasp_type"]
        ep["n_cups_perceived"] = len(seen)
        ep["target_perceived"] = int(confirmed_cup)  # the target's index among the perceived cups
        t_confirm = reach_end_s(trial)
        ep["confirmation_sent_s"] = t_confirm

        channel = LatencyChannel(cfg.latency_ms, cfg.jitter_ms, seed=hash((cfg.seed, trial_index)) % 2**32)
        outgoing = []  # (t_sent_s, message): the user side's messages, sent in the order they happen
        if mode in ("proactive", "hedge"):
            outgoing += [(float(trial["t_s"][k]), ("frame", k)) for k in range(min(cfg.ien_frames, len(trial["t_s"])))]
        if mode == "oracle":
            outgoing.append((0.0, ("oracle", confirmed_cup, confirmed_grasp)))
        outgoing.append((t_confirm, ("confirm", confirmed_cup, confirmed_grasp)))
        # the channel keeps order, so it must be fed in sending order: a frame sent after the
        # confirmation must not hold the confirmation back (sorted is stable: a frame and the
        # confirmation sent at the same instant keep frame-then-confirm)
        for t_sent, msg in sorted(outgoing, key=lambda m: m[0]):
            channel.send(t_sent, msg)

        estimator = None
        if mode in ("proactive", "hedge"):
            estimator = models.estimator
            estimator.reset(affordance=percept.affordance, cup_bboxes_px=percept.cup_bboxes_px)
        executor = PickExecutor(scene)
        # each goal is planned once from the resting robot; a re-target joins that path
        # (control.executor.PickSession) instead of searching anew from a moving robot
        session = PickSession(executor, percept.estimates)
        # with the IEN, a second process plans each perceived cup's predicted grasp from rest
        # from the first estimate on (PickSession.plan_ahead), the likely re-targets first. Not
        # for reactive / oracle runs: their one goal is planned here at once, and a worker
        # planning the other cups beside it only slows it (the two cores share caches: oracle
        # wall +0.2 s per episode, measured)
        ahead_goals = [] if cfg.serial_planning or estimator is None else [
            (i, percept.grasp_affordance[i]) for i in seen]
        z0 = np.array([c["position_m"][2] for c in scene.cup_poses()])
        committed: int | None = None
        above = np.zeros(len(percept.cup_bboxes_px), int)  # consecutive frames each cup exceeded th_target
        confirmed = False
        latest_heat = None
        last_base = np.array(scene.robot.base_xy_yaw[:2])
        hand0 = scene.robot.link_pose("hand_palm_link")[:3, 3]
        n_ticks = int(cfg.max_episode_s * 240)
        held_ticks = 0
        for _ in range(n_ticks):
            t = scene.t_s
            for arrival, msg in channel.receive(t):
                kind = msg[0]
                if kind == "frame":
                    k = msg[1]
                    heat = estimator.step(hand_frame(trial, k, estimator.config.modality))
                    if not np.all(np.isfinite(heat)):
                        raise RuntimeError("IEN heatmap contains NaN")
                    probs = estimator.probabilities(heat)
                    latest_heat = heat
                    if log is not None:
                        log.t_s.append(arrival)
                        log.probs.append([float(v) for v in probs])
                        log.frames.append(k + 1)
                    if confirmed:
                        continue
                    best = int(np.argmax(probs))
                    if ahead_goals:  # the worker plans the alternatives to the cup the robot heads (or is about to head) for
                        heading = committed if committed is not None else best
                        alternatives = [int(c) for c in np.argsort(-probs, kind="stable") if c != heading]
                        if not session.planning_ahead and session.goal is None:
                            session.plan_ahead(ahead_goals, alternatives)
                        session.prefer(alternatives)
                    above = np.where(probs > cfg.th_target, above + 1, 0)
                    if above[best] >= cfg.commit_frames and percept.estimates[best] is not None:
                        if committed != best:
                            if committed is None:
                                ep["commit_s"], ep["commit_frame"] = float(t), k + 1
                            else:
                                ep["retargets"] += 1
                            if best != confirmed_cup or percept.grasp_affordance[best] != confirmed_grasp:
                                ep["wrong_commits"] += 1
                            committed = best
                            session.set_goal(best, percept.grasp_affordance[best])
                    elif mode == "hedge" and committed is None:
                        session.set_hedge({i: float(probs[i]) for i in seen})
                elif kind == "oracle":
                    ep["commit_s"] = float(t)
                    committed = msg[1]
                    session.set_goal(msg[1], msg[2])
                elif kind == "confirm":
                    confirmed = True
                    ep["confirmation_arrived_s"] = float(t)
                    if session.goal is not None and session.goal[0] != msg[1]:
                        ep["retargets"] += 1
                    session.confirm(msg[1], msg[2])
            phase = session.tick()
            if log is not None and (not log.phases or log.phases[-1][1] != phase):
                log.phases.append((float(scene.t_s), phase))
            if frame_callback is not None:
                frame_callback(scene, session, latest_heat)
            base = np.array(scene.robot.base_xy_yaw[:2])
            ep["path_length_m"] += float(np.linalg.norm(base - last_base))
            last_base = base
            z = np.array([c["position_m"][2] for c in scene.cup_poses()])
            lifted = np.flatnonzero(z - z0 >= LIFT_DONE_M)
            if len(lifted):
                ep["wrong_cup_grasp"] = bool(ep["target"] not in lifted)
                ep["success"] = not ep["wrong_cup_grasp"]
                ep["completion_s"] = float(scene.t_s) if ep["success"] else None
                ep["reason"] = "picked" if ep["success"] else f"lifted cup {int(lifted[0])}, not the target"
                break
            if phase == "failed":
                ep["reason"] = session.message
                break
            if phase == "held":  # the lift is over: the cup had its chance to rise
                held_ticks += 1
                if held_ticks > HELD_GRACE_TICKS:
                    ep["reason"] = (f"lift finished but the cup rose {float(np.max(z - z0)) * 100:.1f} cm "
                                    f"(needs {LIFT_DONE_M * 100:.0f}); the hand did not hold it")
                    break
        else:
            ep["reason"] = f"not done after {cfg.max_episode_s:.0f} s ({session.phase}: {session.message})"
        ep["hand_path_m"] = float(np.linalg.norm(scene.robot.link_pose("hand_palm_link")[:3, 3] - hand0))
        ep["control"] = session.summary()
    finally:
        if session is not None:
            session.close()
        scene.close()
        ep["wall_s"] = time.perf_counter() - wall0
    return ep


# ----------------------------------------------------------------------------- outputs
def plot_episode(log: EpisodeLog, ep: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    if log.probs:
        probs = np.array(log.probs)
        for i in range(probs.shape[1]):
            ax.plot(log.t_s, probs[:, i], marker="o", ms=3, label=f"cup {i}" + (" (target)" if i == ep.get("target_perceived") else ""))
    ax.axhline(ep.get("th_target", 0.6), color="grey", ls=":", label="th_target")
    if ep.get("commit_s") is not None:
        ax.axvline(ep["commit_s"], color="k", ls="--", label=f"commit (frame {ep['commit_frame']})")
    if ep.get("confirmation_arrived_s") is not None:
        ax.axvline(ep["confirmation_arrived_s"], color="r", ls="--", label="confirmation arrives")
    if ep.get("completion_s") is not None:
        ax.axvline(ep["completion_s"], color="g", ls="-", label="cup lifted 5 cm")
    phases = log.phases + [(ep.get("completion_s") or (log.phases[-1][0] if log.phases else 0.0), "end")]
    colors = {"idle": "#eeeeee", "hedge": "#ffe9b0", "reach": "#cfe3ff", "wait": "#e0d0ff", "approach": "#b0f0d0",
              "close": "#ffc0c0", "lift": "#c0ffc0", "hold": "#c0ffc0"}
    for (t0, name), (t1, _) in zip(phases[:-1], phases[1:]):
        ax.axvspan(t0, t1, ymin=0, ymax=0.06, color=colors.get(name, "#dddddd"))
        if t1 - t0 > 0.3:
            ax.text((t0 + t1) / 2, 0.02, name, ha="center", va="bottom", fontsize=7)
    ax.set_xlabel("time since the reach started (s)")
    ax.set_ylabel("cup probability")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{ep['mode']} episode, trial {ep['trial']}: completion {ep.get('completion_s') or float('nan'):.2f} s")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class VideoWriter:
    """Three panels: the robot view the IEN reads (at reset) with its current heatmap
    overlaid, the robot's live head camera, and the user's hand (depth) view."""

    def __init__(self, path: Path, trial: dict, every_ticks: int = 8):
        import cv2

        self.cv2, self.trial, self.every = cv2, trial, every_ticks
        self.writer = None
        self.path = path
        self.n = 0
        self.reference_rgb: np.ndarray | None = None

    def __call__(self, scene, session, heat: np.ndarray | None) -> None:
        cv2 = self.cv2
        if self.reference_rgb is None:
            self.reference_rgb = scene.observe()["rgb"]
        self.n += 1
        if self.n % self.every:
            return
        view = self.reference_rgb.astype(np.float32)
        if heat is not None:
            hm = cv2.resize(heat / max(float(heat.max()), 1e-9), (view.shape[1], view.shape[0]))
            view = 0.6 * view + 0.4 * cv2.applyColorMap((hm * 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
        size = (320, 240)
        view = cv2.resize(view.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        live = cv2.resize(scene.observe()["rgb"], size, interpolation=cv2.INTER_NEAREST)
        t = scene.t_s
        k = min(int(t * float(self.trial["fps"])), len(self.trial["t_s"]) - 1)
        d = np.clip(self.trial["hand_depth_mm"][k].astype(np.float32) / 1500.0 * 255, 0, 255).astype(np.uint8)
        hand = cv2.resize(cv2.applyColorMap(d, cv2.COLORMAP_BONE), size, interpolation=cv2.INTER_NEAREST)
        frame = np.concatenate([view[..., ::-1], live[..., ::-1], hand], axis=1).copy()
        cv2.putText(frame, f"t {t:5.2f} s  robot: {session.phase}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1)
        cv2.putText(frame, f"hand frame {k + 1}", (646, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        if self.writer is None:
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (frame.shape[1], 240))
            if not self.writer.isOpened():
                raise PickupError(f"--video {self.path}: cannot open a video writer there")
        self.writer.write(frame)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


# ----------------------------------------------------------------------------- CLI
def parse_args(argv: list[str] | None = None) -> PickupConfig:
    ap = OneLineArgumentParser(prog="python -m scenarios.pickup",
                        description="Tele-operated cup pickup: proactive (IEN) vs reactive, with the time saved.")
    d = PickupConfig()
    for m in MODES:
        ap.add_argument(f"--{m}", action="store_true", help=f"run the {m} mode")
    ap.add_argument("--compare", action="store_true", help="run the chosen modes (default all four) on the same trials")
    ap.add_argument("--trials", type=int, default=d.trials)
    ap.add_argument("--seed", type=int, default=d.seed)
    ap.add_argument("--checkpoint", type=Path, default=d.checkpoint, help="IEN checkpoint folder")
    ap.add_argument("--affordance-checkpoint", type=Path, default=d.affordance_checkpoint)
    ap.add_argument("--affordance", choices=("learned", "oracle"), default=d.affordance)
    ap.add_argument("--th-target", type=float, default=d.th_target)
    ap.add_argument("--latency-ms", type=float, default=d.latency_ms)
    ap.add_argument("--jitter-ms", type=float, default=d.jitter_ms)
    ap.add_argument("--recordings", type=Path, default=None, help="a trial .npz or a folder of them")
    ap.add_argument("--user", default=d.user, help="simulated user for fresh reaches")
    ap.add_argument("--ien-frames", type=int, default=d.ien_frames)
    ap.add_argument("--ien-horizon-frames", type=int, default=d.ien_horizon_frames,
                    help="at most this many past frames behind each estimate (IEN training window); 0 = unbounded")
    ap.add_argument("--commit-frames", type=int, default=d.commit_frames,
                    help="consecutive frames above th_target before committing or re-targeting")
    ap.add_argument("--max-episode-s", type=float, default=d.max_episode_s)
    ap.add_argument("--serial-planning", action="store_true",
                    help="plan in this process only (default with the IEN: a second process plans the cups ahead; same plans)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--video", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None)
    ap.add_argument("--gui", action="store_true", help="PyBullet GUI (only where a display exists)")
    ns = ap.parse_args(argv)
    return PickupConfig(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(PickupConfig)})


def _check_writable(path: Path | None, flag: str) -> None:
    if path is None:
        return
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = parent / f".{path.name}.probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise PickupError(f"{flag} {path}: cannot write there ({exc.strerror or exc})") from None


def run(cfg: PickupConfig) -> dict:
    cfg.validate()
    for path, flag in ((cfg.json, "--json"), (cfg.video, "--video"), (cfg.plot, "--plot")):
        _check_writable(path, flag)
    models = load_models(cfg)
    trials = load_trials(cfg)
    from control.executor import restore_via_library  # (imports pybullet: after the input checks)
    from control.experience import shipped_experience

    modes = cfg.modes()
    shown_mode = "proactive" if "proactive" in modes else modes[-1]  # the episode --plot/--video show
    episodes = []
    experience = shipped_experience()
    for i, trial in enumerate(trials):
        for mode in modes:
            # the planner remembers via chains of its own paths (control.executor); every
            # episode starts from the shipped experience alone, so no episode gains from the
            # ones before it: a trial's result does not depend on the order or on the others
            restore_via_library(experience)
            first = i == 0 and mode == shown_mode
            log = EpisodeLog() if first and cfg.plot else None
            video = VideoWriter(cfg.video, trial) if first and cfg.video else None
            try:
                ep = run_episode(trial, i, mode, cfg, models, log=log, frame_callback=video)
            finally:
                if video is not None:
                    video.close()
            ep["th_target"] = cfg.th_target
            episodes.append(ep)
            status = "ok" if ep["success"] else f"FAILED ({ep['reason']})"
            commit = f" commit {ep['commit_s']:.2f} s (frame {ep['commit_frame']})" if ep["commit_s"] is not None else ""
            done = f"{ep['completion_s']:.2f} s" if ep["completion_s"] is not None else "-"
            print(f"trial {i} {mode:<9} completion {done}{commit} wrong commits {ep['wrong_commits']} "
                  f"re-targets {ep['retargets']} wall {ep['wall_s']:.1f} s  {status}", flush=True)
            if log is not None:
                plot_episode(log, ep, cfg.plot)
    summary = aggregate(episodes)
    result = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
              "modes": summary, "episodes": episodes}
    print()
    print(format_table(summary))
    if cfg.json is not None:
        cfg.json.write_text(json.dumps(result, indent=2, default=_json_default))
    return result


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = parse_args(argv)
        run(cfg)
    except PickupError as exc:
        sys.stderr.write(f"python -m scenarios.pickup: error: {exc}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
