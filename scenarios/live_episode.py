"""One pickup episode in real time: the simulation's clock follows the wall clock.

:class:`LiveEpisode` is :class:`scenarios.episode.PickupEpisode` whose user-side messages (hand
frames, the confirmation) are not known in advance: a live source hands them over as they
happen (:meth:`LiveEpisode.send`), each stamped with its own time since the trial started, and
they cross the same latency channel (same seed, fed in the same order) -- so a recording played
as the live source gives the simulated timeline ``scenarios.pickup --recordings`` gives; only
the pacing differs. :func:`run_paced` ticks it no faster than the wall clock and measures how far
the simulation falls behind (:class:`LagMeter`).

The estimator steps on each frame as the source releases it, on a worker thread
(:class:`EstimateAhead`): the robot still reads the estimate only when the frame has crossed the
channel, so nothing changes but that the estimate is ready by then (it has the channel's latency
to run in, beside the physics) instead of holding the simulation's thread when it arrives.

Before the clock starts (t = 0, the user may begin to reach) the robot plans each perceived
cup's predicted grasp from rest (the rest plans the plan-ahead worker would make during the
reach; the same plans, ``control.goals``), so the commit does not wait for the planner; not on
the charged clock, where planning costs its work as in ``scenarios.pickup`` (the same timeline).
On the live console's default ``--plan-clock wall`` a re-target's or a confirmation's plan is made
beside the loop (``control.plan_beside``): the robot keeps its motion, the page and the estimator
go on, and the plan is applied at the step it was made for (its charge: the time the loop ran
meanwhile). On ``free`` or ``charged`` such a plan is made in the loop, which it holds for its wall
time (the simulation falls behind that long and catches up; the report says so).
"""

from __future__ import annotations

import gc
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from scenarios.channel import LatencyChannel
from scenarios.config import PickupError
from scenarios.episode import PickupEpisode, hand_frame
from scenarios.live_gaze import GazeArrivals

BEHIND_FRAMES = 1.0  # the page and the report say "behind" past this lag


@dataclass
class LagMeter:
    """Lag (wall clock minus simulated clock) at each estimator step and each tick, and the
    frame-to-command latency: from a frame's release by the source to the end of the control
    tick that acted on its estimate (the channel's simulated latency included)."""

    fps: float
    frame_lag_s: list[float] = field(default_factory=list)
    frame_to_command_s: list[float] = field(default_factory=list)
    tick_lag_max_s: float = 0.0
    tick_wall_max_s: float = 0.0  # the longest one control tick held the loop (wall)
    behind: list[tuple[float, float]] = field(default_factory=list)  # (simulated s, lag frames) when it first passes 1 frame
    stalls: list[tuple[float, float]] = field(default_factory=list)  # (simulated s, wall ms) of ticks longer than a frame
    loop: dict = field(default_factory=dict)  # the loop's simulated, wall and CPU seconds (run_paced)
    _was_behind: bool = False

    def tick(self, sim_t: float, lag_s: float, tick_wall_s: float = 0.0) -> None:
        if tick_wall_s * self.fps > 1.0:  # one control tick took longer than a camera frame (a plan, mostly)
            self.stalls.append((round(sim_t, 3), round(1000 * tick_wall_s, 1)))
        self.tick_lag_max_s = max(self.tick_lag_max_s, lag_s)
        self.tick_wall_max_s = max(self.tick_wall_max_s, tick_wall_s)
        now_behind = lag_s * self.fps > BEHIND_FRAMES
        if now_behind and not self._was_behind:
            self.behind.append((round(sim_t, 3), round(lag_s * self.fps, 2)))
        self._was_behind = now_behind

    def frame(self, lag_s: float, to_command_s: float) -> None:
        self.frame_lag_s.append(lag_s)
        self.frame_to_command_s.append(to_command_s)

    def lag_frames_now(self, lag_s: float) -> float:
        return lag_s * self.fps

    def report(self) -> dict:
        lag = np.asarray(self.frame_lag_s) * self.fps
        f2c = np.asarray(self.frame_to_command_s) * 1000.0
        med = float(np.median(lag)) if len(lag) else 0.0
        mx = float(np.max(lag)) if len(lag) else 0.0
        return {"fps": self.fps, "frames": int(len(lag)),
                "lag_frames": {"median": round(med, 3), "p95": round(float(np.percentile(lag, 95)), 3) if len(lag) else 0.0,
                               "max": round(mx, 3)},
                "tick_lag_max_frames": round(self.tick_lag_max_s * self.fps, 3),
                "tick_wall_max_ms": round(1000 * self.tick_wall_max_s, 1),
                "frame_to_command_ms": {"median": round(float(np.median(f2c)), 1) if len(f2c) else None,
                                        "max": round(float(np.max(f2c)), 1) if len(f2c) else None},
                "frames_behind": int(np.sum(lag > BEHIND_FRAMES)),
                "fell_behind_at": self.behind[:20],
                "stalled_ticks": self.stalls[:20],
                "stalled_wall_s": round(sum(ms for _, ms in self.stalls) / 1000, 3),
                "kept_pace": bool(med <= 1.0 and mx <= 3.0),
                # CPU seconds this process spent per simulated second in the loop: below 1, a free core keeps pace
                **self.loop}


class EstimateAhead:
    """The episode's estimator stepped on a worker thread as each hand frame is released, before it
    crosses the channel (:meth:`submit`, in sending order); :meth:`step`, at the frame's arrival,
    returns that frame's result, waiting for it if it is not done. The same estimator on the same
    frames in the same order -- the same estimates --, computed one channel latency early and beside
    the physics (PyTorch releases the GIL), so the simulation's thread rarely waits for it."""

    def __init__(self, estimator):
        self.inner = estimator
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="estimate-ahead")
        self.pending: deque = deque()
        self.last_heatmap = None

    def submit(self, frame, **step_kwargs) -> None:
        """``step_kwargs``: the frame's gaze for an estimator that reads it (``intent.gaze.step_kwargs``)."""
        self.pending.append(self.pool.submit(self._step, frame, step_kwargs))

    def _step(self, frame, step_kwargs):
        probs = self.inner.step(frame, **step_kwargs)
        return probs, getattr(self.inner, "last_heatmap", None)

    def step(self, frame, **_step_kwargs):  # (the frame's gaze went with it at submit)
        probs, self.last_heatmap = self.pending.popleft().result()  # (its exception, if it raised one)
        return probs

    def confirmed(self, cup: int) -> None:
        for future in self.pending:  # (a learning estimator is told after the frames sent before)
            future.exception()
        if hasattr(self.inner, "confirmed"):
            self.inner.confirmed(cup)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class LiveEpisode(PickupEpisode):
    """A pickup episode fed by a live source. ``target_known``: the trial says which cup the user
    wants (a recording); else the user confirms a cup on the page (:meth:`set_target`)."""

    def __init__(self, trial: dict, trial_index: int, mode: str, cfg, models, target_known: bool = True,
                 log=None, frame_callback=None):
        super().__init__(trial, trial_index, mode, cfg, models, log=log, frame_callback=frame_callback)
        self.target_known = target_known
        self.commits: list[tuple[int, str]] = []  # every commit and re-target before the confirmation
        self.confirm_sent = False
        self.sent_frames = 0
        self.release_s: dict[int, float] = {}  # frame -> its time stamp (its release since t = 0)
        self.prepare_wall_s = 0.0
        self.on_estimate = None  # callable(k, arrival_s, probs), e.g. the page and the Rerun log
        self.on_plan = None  # callable(text): a plan inside the loop is about to hold the simulation (the page)
        # the gaze samples released so far (scenarios.live_gaze; None: the trial has no gaze stream)
        track = trial.get("gaze")
        h, w = np.asarray(trial["robot_rgb"]).shape[:2]
        self.gaze = GazeArrivals((w, h), track.style) if track is not None else None

    def start(self) -> bool:
        frames = self.trial["t_s"]
        if not self.target_known:  # (a camera trial has no frame yet: start()'s reach end reads one stand-in)
            self.trial["t_s"] = [0.0]
        try:
            if not super().start():
                return False
        finally:
            self.trial["t_s"] = frames
        cfg = self.cfg
        # the channel of scenarios.episode, empty: messages are sent as the source releases them
        self.channel = LatencyChannel(cfg.channel.latency_ms, cfg.channel.jitter_ms, seed=hash((cfg.source.seed, self.trial_index)) % 2**32)
        t0 = time.perf_counter()
        if cfg.robot.plan_clock != "charged":  # (charged: the plans cost their time as in scenarios.pickup)
            # the rest plans, before t = 0: the plan-ahead worker's keys (hedge's wraps among them), else
            # (reactive, --serial-planning) each perceived cup's predicted grasp
            goals = self.ahead_goals or [(cup, self.percept.grasp_affordance[cup]) for cup in self.seen]
            for cup, grasp in goals:
                self.session.rest_plan(cup, grasp)
            self.ahead_goals = []  # (no worker: the plans are there)
        self.prepare_wall_s = time.perf_counter() - t0
        if cfg.robot.plan_clock == "wall":  # (the loop keeps the robot's motion, the page and the estimator going)
            self.session.plan_beside_the_loop()
        if self.estimator is not None:
            self.estimator = EstimateAhead(self.estimator)
        return True

    # ------------------------------------------------------------------ what the source sends
    def send(self, t_sent: float, message: tuple) -> None:
        """A user-side message at its time stamp (s since t = 0), in the order they happen:
        ``("frame", k)`` (hand frame k of the trial, already stored there), ``("gaze", samples)`` (the
        eye tracker's samples stamped up to now, ``scenarios.live_gaze.GazeFeed``) or ``("confirm",)``."""
        if message[0] == "gaze":
            if self.gaze is not None:
                self.gaze.add(message[1])
        elif message[0] == "frame":
            k = message[1]
            if self.estimator is None or k >= self.cfg.estimator.ien_frames:
                return  # (the estimator reads the first ien_frames frames; reactive reads none)
            self.release_s[k] = t_sent
            self.sent_frames += 1
            self.estimator.submit(hand_frame(self.trial, k, self.modality), **self.gaze_kwargs(k))
            self.channel.send(t_sent, ("frame", k))
        elif message[0] == "confirm" and not self.confirm_sent:
            self.confirm_sent = True
            self.ep["confirmation_sent_s"] = float(t_sent)
            self.channel.send(t_sent, ("confirm", self.confirmed_cup, self.confirmed_grasp))

    def gaze_kwargs(self, k: int) -> dict:
        """``step``'s keywords for frame k: an estimator that reads gaze gets the samples released after
        the previous frame's stamp and by this one's (``intent.gaze.gaze_for_frame``'s for a recording);
        None without a gaze stream. Other estimators: none."""
        if not getattr(self.estimator, "reads_gaze", False):
            return {}
        return {"gaze": self.gaze.for_frame(float(self.trial["t_s"][k])) if self.gaze is not None else None}

    def true_cup_of(self, perceived_cup: int) -> int:
        """The trial's cup nearest perceived cup ``perceived_cup``'s estimate."""
        est = np.asarray(self.percept.estimates[perceived_cup].position_m, float)
        return int(np.argmin([np.linalg.norm(c.position_m[:2] - est[:2]) for c in self.scene.cups]))

    def commit_report(self) -> list[list]:
        """Every commit and re-target before the confirmation: [perceived cup, grasp, the trial's cup]."""
        out = []
        for cup, grasp in self.commits:
            true = self.true_cup_of(cup) if self.percept.estimates[cup] is not None else None
            out.append([int(cup), grasp, true])
        return out

    def set_target(self, perceived_cup: int) -> None:
        """The user confirmed perceived cup ``perceived_cup`` on the page (no target known in
        advance): the ground truth of the report is the true cup there, with the user's grasp
        rule (``sim.user.grasp_type_for``); the commits made so far are scored against it."""
        from sim.user import grasp_type_for

        if not 0 <= perceived_cup < len(self.percept.estimates) or self.percept.estimates[perceived_cup] is None:
            raise PickupError(f"confirm cup {perceived_cup}: the robot perceived no such cup")
        true = self.true_cup_of(perceived_cup)
        obs = self.trial
        grasp = grasp_type_for(self.scene.cups[true], obs["robot_world_T_camera"], obs["affordance"], obs["cup_instance"])
        self.trial["target_index"], self.trial["grasp_type"] = true, grasp
        self.confirmed_cup, self.confirmed_grasp = int(perceived_cup), grasp
        self.ep.update(target=true, grasp_type=grasp, target_perceived=int(perceived_cup))
        self.ep["wrong_commits"] = sum(1 for c in self.commits if c != (self.confirmed_cup, grasp))

    # ------------------------------------------------------------------ hooks on the episode's own steps
    def commit(self, cup: int, frame: int | None) -> None:
        if self.committed != cup:
            self.commits.append((cup, self.percept.grasp_affordance[cup]))
            if self.on_plan is not None and self.committed is not None:  # (a re-target may plan from here)
                beside = self.cfg.robot.plan_clock == "wall"
                self.on_plan(f"planning the re-target to cup {cup}" + (" beside the loop" if beside else ": the simulation waits"))
        super().commit(cup, frame)

    def on_frame(self, k: int, arrival_s: float) -> None:
        super().on_frame(k, arrival_s)
        if self.on_estimate is not None:
            self.on_estimate(k, arrival_s, self.probs)

    def close(self) -> None:
        if isinstance(self.estimator, EstimateAhead):
            self.estimator.close()
        super().close()


def run_paced(episode: LiveEpisode, feed, meter: LagMeter, on_tick=None, clock=time.perf_counter,
              stop=None) -> float:
    """Ticks ``episode`` (started) to its end no faster than the wall clock from now (t = 0),
    handing it what ``feed`` releases (``feed.poll(now_s)`` -> [(t_sent_s, message)]); ``on_tick(now_s,
    lag_s)`` after each tick; ``stop()`` True ends it early. Returns the wall time t = 0 was."""
    gc.collect()  # (the set-up's garbage -- the rest plans' -- collected now, not in a tick of the reach)
    t0, cpu0 = clock(), time.process_time()
    feed.start(t0)
    while True:
        now = clock() - t0
        for t_sent, message in feed.poll(now):
            episode.send(t_sent, message)
        ahead = float(episode.scene.t_s) - now
        if ahead > 0:  # the simulation is ahead of the wall clock: wait for it
            time.sleep(min(ahead, 0.002))
            continue
        read = episode.frames_read
        sim_t = float(episode.scene.t_s)
        done = episode.tick()
        after = clock() - t0
        lag = after - sim_t
        meter.tick(sim_t, lag, after - now)
        if episode.frames_read > read:
            meter.frame(lag, after - episode.release_s.get(episode.frames_read - 1, sim_t))
        if on_tick is not None:
            on_tick(after, lag)
        if done or (stop is not None and stop()):
            sim_s, cpu_s = float(episode.scene.t_s), time.process_time() - cpu0
            meter.loop = {"loop_sim_s": round(sim_s, 3), "loop_wall_s": round(after, 3), "loop_cpu_s": round(cpu_s, 3),
                          "cpu_per_sim_s": round(cpu_s / max(sim_s, 1e-9), 3)}
            return t0
