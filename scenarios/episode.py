"""One pickup episode: the user's reach streams across the channel, the robot perceives, estimates and picks.

Modes (see ``scenarios.pickup``): reactive waits for the confirmation; proactive commits once a
cup's probability exceeds ``th_target`` on ``commit_frames`` consecutive frames and re-targets
online; oracle knows the target at t = 0; hedge moves toward what serves the likely cups
before any commit. The hand closes only after the confirmation has arrived, and only on the
confirmed cup. Completion: t = 0 until the confirmed cup's bottom is 5 cm above where it stood.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from scenarios.channel import LatencyChannel
from scenarios.config import PickupConfig, PickupError
from scenarios.media import EpisodeLog

LIFT_DONE_M = 0.05  # the confirmed cup lifted this much = task complete
HELD_GRACE_TICKS = 120  # 0.5 s at 240 Hz after the lift ends for the cup to reach LIFT_DONE_M
REACH_END_SPEED_FRACTION = 0.05  # reach ends when the grip speed drops below 5 % of its peak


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
    depth_mm: np.ndarray | None = None  # the robot camera's depth and K (the cups' rays, for intent.motion)
    intrinsics: np.ndarray | None = None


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
    return RobotPerception(aff, inst, np.asarray(boxes).reshape(-1, 4), estimates, grasps, source,
                           obs.get("depth_mm"), obs.get("intrinsics"))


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


@dataclass
class Models:
    """The run's models: the affordance network and, per mode that reads an estimate, an intent
    estimator of its own (``make_estimator()`` builds each, on first use, then it is kept).

    One instance per mode, not one shared: the estimators reset per episode, so for most this
    changes nothing, but a learning one (ien-adaptive) must see a mode's trials as one operator's
    session, each confirmed reach learnt once, in order (proactive and hedge on the same trials
    would otherwise teach one adapter every reach twice, interleaved)."""

    make_estimator: Callable[[], object]  # -> intent.estimators.IntentEstimator
    affordance_net: object | None
    estimators: dict[str, object] = field(default_factory=dict)  # mode -> its estimator, once built

    def estimator_for(self, mode: str) -> object:
        if mode not in self.estimators:
            self.estimators[mode] = self.make_estimator()
        return self.estimators[mode]

    @property
    def estimator(self) -> object:
        """The proactive mode's (the one the Gymnasium environment drives)."""
        return self.estimator_for("proactive")

    def finish(self) -> None:
        """The end of the run's sessions: a learning estimator learns from its last confirmed reach."""
        for est in self.estimators.values():
            if callable(getattr(est, "finish", None)):
                est.finish()


def hand_frame(trial: dict, k: int, modality: str) -> np.ndarray:
    """Frame k as the estimator's modality reads it (the IEN's rgb-hand extracts the hand itself, from RGB)."""
    return trial["hand_depth_mm" if modality == "depth" else "hand_rgb"][k]


def estimator_perception(percept: RobotPerception, base_xy: np.ndarray, seed: tuple[int, int],
                         target: int | None):
    """What the estimator's reset receives (``target``: only for the estimators told it)."""
    from intent.estimators import Perception

    positions = tuple(None if e is None else np.asarray(e.position_m, float) for e in percept.estimates)
    return Perception(percept.affordance, percept.cup_bboxes_px, positions, np.asarray(base_xy, float),
                      seed, target, robot_depth_mm=percept.depth_mm, robot_intrinsics=percept.intrinsics)


def estimate(estimator, frame: np.ndarray, n_cups: int, cfg: PickupConfig, k: int, trial: dict | None = None) -> np.ndarray:
    """The estimator's per-cup probabilities for hand frame k, checked (bad output: one line). With
    ``trial``, an estimator that reads gaze gets the samples that had arrived by frame k's time
    (``intent.gaze.step_kwargs``): the user side sends them with the frame, so none is from later."""
    from intent.estimators import EstimatorError, check_probabilities
    from intent.gaze import step_kwargs

    kw = step_kwargs(estimator, trial.get("gaze"), trial["t_s"], k) if trial is not None else {}
    try:
        return check_probabilities(estimator.step(frame, **kw), n_cups)
    except EstimatorError as exc:
        raise PickupError(f"--estimator {cfg.estimator.name}, hand frame {k + 1}: {exc}") from None


# ----------------------------------------------------------------------------- one episode
def run_episode(trial: dict, trial_index: int, mode: str, cfg: PickupConfig, models: Models,
                log: EpisodeLog | None = None, frame_callback=None, hooks=None, executor_config=None) -> dict:
    """One pickup episode in simulated time, to the end; returns its report (docs/episode-format.md).
    ``hooks``: a :class:`control.hooks.PlanningHooks` told of the planner's work; ``executor_config``:
    the robot's :class:`control.config.ExecutorConfig` (default: the shipped settings)."""
    episode = PickupEpisode(trial, trial_index, mode, cfg, models, log, frame_callback, hooks,
                            executor_config=executor_config)
    try:
        if episode.start():
            while not episode.tick():
                pass
        return episode.finish()
    finally:
        episode.close()


class PickupEpisode:
    """One episode, advanced one control tick at a time (:meth:`tick`); messages from the user
    side (hand frames, the oracle's target, the confirmation) arrive through the latency channel
    and are acted on by :meth:`on_frame` (the proactive commit rule) and :meth:`on_confirm`.

    ``decide=False`` leaves the commits to the caller (``scenarios.env``): :meth:`on_frame` only
    estimates (``probs``, ``frame``, the rule's ``above`` counts kept up to date), :meth:`advance`
    stops right after each hand frame is read, and the caller's :meth:`commit` then acts at that
    frame's arrival, as the rule's own commit would."""

    def __init__(self, trial: dict, trial_index: int, mode: str, cfg: PickupConfig, models: Models,
                 log: EpisodeLog | None = None, frame_callback=None, hooks=None, decide: bool = True,
                 executor_config=None):
        from sim.scene import TableScene

        self.trial, self.mode, self.cfg, self.models = trial, mode, cfg, models
        self.log, self.frame_callback, self.hooks = log, frame_callback, hooks
        self.executor_config = executor_config
        self.wall0 = time.perf_counter()
        self.ep = {"mode": mode, "trial": trial_index, "success": False, "completion_s": None, "commit_s": None,
                   "commit_frame": None, "wrong_commits": 0, "retargets": 0, "wrong_cup_grasp": False,
                   "path_length_m": 0.0, "reason": "", "target": int(trial["target_index"]),
                   "grasp_type": str(trial["grasp_type"]), "estimator": cfg.estimator.name}
        self.trial_index = trial_index
        self.scene = TableScene(scene_config_from_trial(trial), gui=cfg.outputs.gui)
        self.session = None
        self.estimator = None
        self.committed: int | None = None
        self.confirmed = False
        self.latest_heat = None
        self.held_ticks = self.n_ticks = 0
        self.done = self.timed_out = False
        self.decide = decide
        self.inbox: deque = deque()  # the messages due this tick, not yet acted on (a tick may pause between them)
        self.probs: np.ndarray | None = None  # the latest hand frame's per-cup probabilities
        self.frame: np.ndarray | None = None  # the latest hand frame read
        self.frames_read = self.frames_sent = 0

    # ------------------------------------------------------------------ set-up
    def start(self) -> bool:
        """Perceive, open the channel, reset the estimator, start the session; False if there
        is nothing to pick (the episode is then over)."""
        from control.executor import PickExecutor
        from control.plan_clock import PlanClock
        from control.session import PickSession

        cfg, ep, trial = self.cfg, self.ep, self.trial
        obs = self.scene.reset(int(trial["scene_seed"]))
        ep["scene_matches_recording"] = bool(np.array_equal(obs["rgb"], trial["robot_rgb"]))
        self.percept = perceive(obs, self.models.affordance_net, cfg.affordance.labels)
        self.seen = [i for i, e in enumerate(self.percept.estimates) if e is not None]
        if not self.seen:
            ep["reason"] = "nothing to pick: no cup detected in the robot's view"
            self.done = True
            return False
        self.confirmed_cup = confirmed_cup_of(trial, self.percept.cup_bboxes_px)
        self.confirmed_grasp = ep["grasp_type"]
        ep["n_cups_perceived"] = len(self.seen)
        ep["target_perceived"] = int(self.confirmed_cup)  # the target's index among the perceived cups
        ep["confirmation_sent_s"] = reach_end_s(trial)
        self.channel = self._open_channel(ep["confirmation_sent_s"])
        if self.mode in ("proactive", "hedge"):
            self._reset_estimator()
        executor = PickExecutor(self.scene, config=self.executor_config, hooks=self.hooks)
        self.session = PickSession(executor, self.percept.estimates, plan_clock=PlanClock(cfg.robot.plan_clock))
        # with an estimator, a second process plans each perceived cup's predicted grasp from rest
        # from the first estimate on (PickSession.plan_ahead), the likely re-targets first. Not
        # for reactive / oracle runs: their one goal is planned here at once, and a worker
        # planning the other cups beside it only slows it (the two cores share caches)
        self.ahead_goals = [] if cfg.robot.serial_planning or self.estimator is None else [
            (i, self.percept.grasp_affordance[i]) for i in self.seen]
        if self.mode == "hedge" and self.ahead_goals:
            # hedge reads each likely cup's wrap rest plan (set_hedge) before any commit: within a
            # cup's keys the worker plans that first, then the predicted grasp (the commit's)
            predicted = self.ahead_goals
            self.ahead_goals = [(i, "wrap") for i in self.seen] + [g for g in predicted if g[1] != "wrap"]
        self.cups0_m = [c["position_m"] for c in self.scene.cup_poses()]
        self.z0 = np.array([p[2] for p in self.cups0_m])
        self.above = np.zeros(len(self.percept.cup_bboxes_px), int)  # consecutive frames above th_target
        self.last_base = np.array(self.scene.robot.base_xy_yaw[:2])
        self.hand0 = self.scene.robot.link_pose("hand_palm_link")[:3, 3]
        return True

    def _open_channel(self, t_confirm: float) -> LatencyChannel:
        cfg, trial = self.cfg, self.trial
        channel = LatencyChannel(cfg.channel.latency_ms, cfg.channel.jitter_ms, seed=hash((cfg.source.seed, self.trial_index)) % 2**32)
        outgoing = []  # (t_sent_s, message): the user side's messages, sent in the order they happen
        if self.mode in ("proactive", "hedge"):
            self.frames_sent = min(cfg.estimator.ien_frames, len(trial["t_s"]))
            outgoing += [(float(trial["t_s"][k]), ("frame", k)) for k in range(self.frames_sent)]
        if self.mode == "oracle":
            outgoing.append((0.0, ("oracle", self.confirmed_cup, self.confirmed_grasp)))
        outgoing.append((t_confirm, ("confirm", self.confirmed_cup, self.confirmed_grasp)))
        # the channel keeps order, so it must be fed in sending order: a frame sent after the
        # confirmation must not hold the confirmation back (sorted is stable: a frame and the
        # confirmation sent at the same instant keep frame-then-confirm)
        for t_sent, msg in sorted(outgoing, key=lambda m: m[0]):
            channel.send(t_sent, msg)
        return channel

    def _reset_estimator(self) -> None:
        self.estimator = self.models.estimator_for(self.mode)
        told = self.confirmed_cup if getattr(self.estimator, "needs_target", False) else None  # robustness tests only
        base_xy = self.scene.robot.base_xy_yaw[:2]
        updates = len(getattr(self.estimator, "update_s", ()))
        self.estimator.reset(estimator_perception(self.percept, base_xy, (self.cfg.source.seed, self.trial_index), told))
        self.modality = getattr(self.estimator, "modality", "depth")
        adapter = getattr(self.estimator, "adapter", None)
        if adapter is not None:  # ien-adaptive: its reset has just learnt the previous confirmed reach, if any
            new = self.estimator.update_s[updates:]
            self.ep["adaptation"] = {"reaches_learnt_before": int(adapter.n_reaches),
                                     "update_wall_s": float(new[-1]) if new else None,
                                     "acting_on": "adapted" if adapter.active_model is adapter.model else "shipped"}

    # ------------------------------------------------------------------ messages
    def on_frame(self, k: int, arrival_s: float) -> None:
        frame = hand_frame(self.trial, k, self.modality)
        probs = estimate(self.estimator, frame, len(self.percept.cup_bboxes_px), self.cfg, k, self.trial)
        self.probs, self.frame, self.frames_read = probs, frame, k + 1
        self.latest_heat = getattr(self.estimator, "last_heatmap", None)
        if self.log is not None:
            self.log.t_s.append(arrival_s)
            self.log.probs.append([float(v) for v in probs])
            self.log.frames.append(k + 1)
        if self.confirmed:
            return
        best = int(np.argmax(probs))
        if self.ahead_goals:  # the worker plans the alternatives to the cup the robot heads (or is about to head) for
            heading = self.committed if self.committed is not None else best
            alternatives = [int(c) for c in np.argsort(-probs, kind="stable") if c != heading]
            if not self.session.planning_ahead and self.session.decided()["goal"] is None:
                self.session.plan_ahead(self.ahead_goals, alternatives)
            self.session.prefer(alternatives)
        self.above = np.where(probs > self.cfg.robot.th_target, self.above + 1, 0)
        if not self.decide:
            return  # the caller commits (or not) on this frame
        if self.above[best] >= self.cfg.robot.commit_frames and self.percept.estimates[best] is not None:
            self.commit(best, k + 1)
        elif self.mode == "hedge" and self.committed is None:
            self.session.set_hedge({i: float(probs[i]) for i in self.seen})

    def commit(self, cup: int, frame: int | None) -> None:
        """Head for ``cup`` (its predicted grasp) before the confirmation; counted as a commit,
        a re-target and, when it is not the user's goal, a wrong commit."""
        if self.committed == cup:
            return
        ep, t = self.ep, float(self.scene.t_s)
        if self.committed is None:
            ep["commit_s"], ep["commit_frame"] = t, frame
        else:
            ep["retargets"] += 1
        grasp = self.percept.grasp_affordance[cup]
        if cup != self.confirmed_cup or grasp != self.confirmed_grasp:
            ep["wrong_commits"] += 1
        self.committed = cup
        self.session.set_goal(cup, grasp)

    def on_confirm(self, cup: int, grasp: str) -> None:
        self.confirmed = True
        self.ep["confirmation_arrived_s"] = float(self.scene.t_s)
        goal = self.session.decided()["goal"]  # (a goal being planned included: control.plan_clock)
        if goal is not None and goal[0] != cup:
            self.ep["retargets"] += 1
        self.session.confirm(cup, grasp)
        if hasattr(self.estimator, "confirmed"):  # an estimator that learns from the user's answers
            self.estimator.confirmed(cup)

    def _deliver(self) -> bool:
        """Acts on the messages due, oldest first; False when it paused after a hand frame for
        the caller's decision (``decide=False``): the rest wait in the inbox for the next call."""
        self.inbox.extend(self.channel.receive(self.scene.t_s))
        while self.inbox:
            arrival, msg = self.inbox.popleft()
            if msg[0] == "frame":
                self.on_frame(msg[1], arrival)
                if not self.decide:
                    return False
            elif msg[0] == "oracle":
                self.ep["commit_s"] = float(self.scene.t_s)
                self.committed = msg[1]
                self.session.set_goal(msg[1], msg[2])
            elif msg[0] == "confirm":
                self.on_confirm(msg[1], msg[2])
        return True

    # ------------------------------------------------------------------ ticks
    def tick(self) -> bool:
        """One control tick (messages due, the session's tick, the end test); True once over.
        With ``decide=False`` a tick pauses after each hand frame read and goes on at the next call."""
        if self.done:
            return True
        if not self._deliver():
            return False
        phase = self.session.tick()
        self.n_ticks += 1
        if self.log is not None and (not self.log.phases or self.log.phases[-1][1] != phase):
            self.log.phases.append((float(self.scene.t_s), phase))
        if self.frame_callback is not None:
            self.frame_callback(self.scene, self.session, self.latest_heat)
        base = np.array(self.scene.robot.base_xy_yaw[:2])
        self.ep["path_length_m"] += float(np.linalg.norm(base - self.last_base))
        self.last_base = base
        self.done = self._ended(phase)
        if not self.done and self.n_ticks >= int(self.cfg.robot.max_episode_s * 240):
            self.ep["reason"] = f"not done after {self.cfg.robot.max_episode_s:.0f} s ({phase}: {self.session.message})"
            self.done = self.timed_out = True
        return self.done

    def advance(self, max_ticks: int | None = None) -> bool:
        """Ticks until the next hand frame has been read (``decide=False``: paused just after it,
        for the caller's :meth:`commit`), ``max_ticks`` ticks have run, or the episode is over;
        True once over."""
        frames, ticks = self.frames_read, self.n_ticks
        while not self.tick():
            if self.frames_read > frames or (max_ticks is not None and self.n_ticks - ticks >= max_ticks):
                return False
        return True

    def _ended(self, phase: str) -> bool:
        ep = self.ep
        z = np.array([c["position_m"][2] for c in self.scene.cup_poses()])
        lifted = np.flatnonzero(z - self.z0 >= LIFT_DONE_M)
        if len(lifted):
            ep["wrong_cup_grasp"] = bool(ep["target"] not in lifted)
            ep["success"] = not ep["wrong_cup_grasp"]
            ep["completion_s"] = float(self.scene.t_s) if ep["success"] else None
            ep["reason"] = "picked" if ep["success"] else f"lifted cup {int(lifted[0])}, not the target"
            return True
        if phase == "failed":
            ep["reason"] = self.session.message
            return True
        if phase == "held":  # the lift is over: the cup had its chance to rise
            self.held_ticks += 1
            if self.held_ticks > HELD_GRACE_TICKS:
                ep["reason"] = (f"lift finished but the cup rose {float(np.max(z - self.z0)) * 100:.1f} cm "
                                f"(needs {LIFT_DONE_M * 100:.0f}); the hand did not hold it")
                return True
        return False

    # ------------------------------------------------------------------ the report
    def finish(self) -> dict:
        """The episode's report (call once it is over)."""
        ep = self.ep
        if self.session is not None:
            ep["hand_path_m"] = float(np.linalg.norm(self.scene.robot.link_pose("hand_palm_link")[:3, 3] - self.hand0))
            ep["control"] = self.session.summary()
            ep["safety"] = self.session.monitor.report()
            ep["grasp_used"] = self.session.grasp_used
            ep["grasp_substituted"] = bool(ep["grasp_used"] is not None and ep["grasp_used"] != self.confirmed_grasp)
            # how far the cups the user did not want were pushed (ground truth, for the report only)
            moved = [float(np.linalg.norm(c["position_m"] - c0)) for c, c0 in zip(self.scene.cup_poses(), self.cups0_m)]
            ep["other_cups_moved_m"] = max((m for i, m in enumerate(moved) if i != ep["target"]), default=0.0)
        used = getattr(self.estimator, "used", None)  # auto's choice for this reach (gaze-fusion or ien)
        if used is not None:
            ep["estimator_used"] = used
        ep["wall_s"] = time.perf_counter() - self.wall0
        return ep

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
        self.scene.close()
