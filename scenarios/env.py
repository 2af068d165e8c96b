"""``TeleopPickup-v0``: the pickup scenario as a Gymnasium environment, for research on when
and where to commit.

One episode per :meth:`TeleopPickupEnv.reset`, run by :class:`scenarios.episode.PickupEpisode`
(proactive mode, ``decide=False``): the user's reach streams across the latency channel into the
estimator, and the agent, not the commit rule, decides. One step = one incoming hand frame
(1/30 s of simulated time; after the last frame the estimator reads, 8 control ticks = 1/30 s).

* Action ``Discrete(max_cups + 1)``: 0 keeps going, k heads for perceived cup k - 1 (its
  predicted grasp; :meth:`PickupEpisode.commit`), at the arrival of the frame just observed. A
  cup the robot does not perceive is ignored (``info["action_ignored"]``), and so is every
  action once the confirmation has arrived: the robot then follows the confirmed goal.
* Observation (a dict): ``frame`` the latest hand frame (uint16 depth mm, or uint8 RGB for an
  RGB estimator), ``probabilities`` the estimator's per-cup output (zero-padded to max_cups),
  ``joint_positions`` / ``joint_velocities`` the 11 dofs of ``control.kinematics.DOF_NAMES``,
  ``cup_positions`` the perceived cups' bottom centres (zeros where ``cup_mask`` is 0),
  ``frame_number`` how many hand frames have been read, ``confirmed`` whether the confirmation
  has arrived, ``t_s`` the simulated time.
* Reward: minus the simulated seconds each step spans (the first step also counts the time
  before the first frame arrived, so a success returns -completion_s), and ``-failure_penalty``
  more when the pick fails.
* Info: ``trial`` (the episode's trial index), ``phase``, ``t_s``, ``frames_read``, ``committed``
  (the perceived cup headed for, -1 before any commit), ``confirmed``, ``action_ignored``, once
  the confirmation has arrived ``confirmation_arrived_s``, and once the episode is over
  ``episode``, its report (docs/episode-format.md). A key keeps one type, as vector
  environments need (they stack each key of their environments' infos into one array).
* Terminated when the confirmed cup is lifted or the pick fails (the confirmation crosses the
  same channel as in the scenario); truncated after ``max_episode_s``.

Gymnasium's semantics: ``reset(seed=s)`` seeds the environment's own random generator
(``np_random``), from which each reset without a trial draws the episode's trial: a fresh reach
of ``user`` (trial k of ``python -m scenarios.pickup --seed <seed>``, k drawn) or one of the
``recordings``; the same seed gives the same sequence of episodes. ``reset(options={"trial": i})``
runs trial i itself (recording i modulo their number with ``recordings=``), whatever the
generator. Keyword arguments: any :class:`scenarios.config.PickupConfig` setting by flag name (``estimator``,
``latency_ms``, ``affordance``, ``serial_planning``, ...), ``recordings`` also as a list of trial
dicts, ``max_cups``, ``failure_penalty``. A script that steps it is faster with one torch and
one BLAS thread, as the scenario's CLIs run (``sim.cli.one_thread_per_process()`` in its main;
the environment, a library, leaves the process's thread counts alone).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from scenarios.config import PickupConfig, PickupError

FRAME_TICKS = 8  # 240 Hz control ticks per 1/30 s hand-frame period
JOINT_MARGIN = 0.05  # rad / m beyond the joint limits that a tracked joint may still read
VELOCITY_BOUND_FACTOR = 2.0  # measured joint speeds bounded at twice the planner's limits
CUP_BOUND_M = 10.0  # perceived cup positions lie within this of the world origin
TRIAL_CACHE = 8  # fresh reaches kept (a reset with a seed seen recently does not re-record it)


class TeleopPickupEnv(gym.Env):
    """The pickup scenario, the commits left to the agent (see the module doc)."""

    metadata = {"render_modes": []}

    def __init__(self, max_cups: int = 3, failure_penalty: float = 10.0, recordings=None, **config):
        from control.kinematics import TiagoKinematics
        from scenarios.pickup import load_models

        unknown = sorted(set(config) - set(PickupConfig().settings()))
        if unknown:
            raise TypeError(f"TeleopPickupEnv: unknown keyword {', '.join(unknown)} (PickupConfig settings, "
                            "recordings, max_cups, failure_penalty)")
        self.recordings = list(recordings) if isinstance(recordings, list | tuple) else None
        if self.recordings == []:
            raise PickupError("recordings: an empty list (give trial dicts, a .npz file or a folder of them)")
        given = {**config, "recordings": None if self.recordings is not None else recordings, "proactive": True}
        self.cfg = PickupConfig.of(**given)  # (proactive: the channel carries the hand frames to the estimator)
        self.cfg.validate()
        self.max_cups, self.failure_penalty = int(max_cups), float(failure_penalty)
        self.models = load_models(self.cfg)  # once: each episode resets the estimator
        if self.recordings is None and self.cfg.source.recordings is not None:
            self.recordings = self._load_recordings()
        self.modality = getattr(self.models.estimator, "modality", "depth")
        self.observation_space = self._observation_space(TiagoKinematics())
        self.action_space = spaces.Discrete(self.max_cups + 1)
        self._trials: OrderedDict[int, dict] = OrderedDict()
        self._maker = self.episode = None
        self._final: dict | None = None  # the episode's report, once it is over
        self._joints: tuple[np.ndarray, np.ndarray] | None = None  # the robot's state where the episode ended
        self._t_rewarded, self._needs_reset = 0.0, True

    # ------------------------------------------------------------------ spaces
    def _frame_shape(self) -> tuple[int, ...]:
        if self.recordings:
            key = "hand_depth_mm" if self.modality == "depth" else "hand_rgb"
            shapes = {np.asarray(t[key]).shape[1:] for t in self.recordings}
            if len(shapes) > 1:
                raise PickupError(f"recordings: hand frames of several shapes {sorted(shapes)}; give one kind")
            hw = shapes.pop()[:2]
        else:
            from sim.trial_maker import RecordConfig

            cam = RecordConfig(out=Path("unused"), user=self.cfg.source.user).hand_camera()
            hw = (cam.height, cam.width)
        return hw if self.modality == "depth" else (*hw, 3)

    def _observation_space(self, kin) -> spaces.Dict:
        n, shape = self.max_cups, self._frame_shape()
        frame = (spaces.Box(0, 65535, shape, np.uint16) if self.modality == "depth"
                 else spaces.Box(0, 255, shape, np.uint8))
        vmax = VELOCITY_BOUND_FACTOR * kin.max_velocity
        return spaces.Dict({
            "frame": frame,
            "probabilities": spaces.Box(0.0, 1.0, (n,), np.float64),
            "joint_positions": spaces.Box(kin.lower - JOINT_MARGIN, kin.upper + JOINT_MARGIN, dtype=np.float64),
            "joint_velocities": spaces.Box(-vmax, vmax, dtype=np.float64),
            "cup_positions": spaces.Box(-CUP_BOUND_M, CUP_BOUND_M, (n, 3), np.float64),
            "cup_mask": spaces.MultiBinary(n),
            "frame_number": spaces.Discrete(self.cfg.estimator.ien_frames + 1),
            "confirmed": spaces.Discrete(2),
            "t_s": spaces.Box(0.0, self.cfg.robot.max_episode_s + 1.0, (1,), np.float64),
        })

    # ------------------------------------------------------------------ trials
    def _load_recordings(self) -> list[dict]:
        from scenarios.pickup import load_trials

        return load_trials(PickupConfig.of(**{**self.cfg.settings(), "trials": 10**9}))  # every file of the folder

    def _trial(self, index: int) -> dict:
        if self.recordings is not None:
            return self.recordings[index % len(self.recordings)]
        if index not in self._trials:
            from sim.trial_maker import RecordConfig, TrialMaker

            if self._maker is None:
                self._maker = TrialMaker(RecordConfig(out=Path("unused"), seed=self.cfg.source.seed, user=self.cfg.source.user),
                                         gaze_settings=self.cfg.gaze.style_settings())
            self._trials[index] = self._maker.make(self.cfg.source.seed, index)
            while len(self._trials) > TRIAL_CACHE:
                self._trials.popitem(last=False)
        self._trials.move_to_end(index)
        return self._trials[index]

    # ------------------------------------------------------------------ the Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        from scenarios.episode import PickupEpisode

        super().reset(seed=seed)
        index = self._trial_index(options)
        self._close_episode()
        self.episode = PickupEpisode(self._trial(index), index, "proactive", self.cfg, self.models, decide=False)
        self._t_rewarded, self._final, self._joints, self._needs_reset = 0.0, None, None, False
        if self.episode.start():
            self._check_cup_count()
            self.episode.advance()  # to the first hand frame
        if self.episode.done:  # (nothing to pick: the first step reports the failure)
            self._end()
        return self._observation(), self._info(action_ignored=False)

    def _trial_index(self, options: dict | None) -> int:
        """``options["trial"]``, else a trial drawn from the environment's generator."""
        unknown = sorted(set(options or {}) - {"trial"})
        if unknown:
            raise ValueError(f"TeleopPickupEnv.reset: unknown option {', '.join(map(repr, unknown))} (only 'trial')")
        trial = (options or {}).get("trial")
        if trial is None:
            index = int(self.np_random.integers(len(self.recordings) if self.recordings else 2**31 - 1))
        elif isinstance(trial, int | np.integer) and trial >= 0:
            index = int(trial)
        else:
            raise ValueError(f"TeleopPickupEnv.reset: options['trial'] must be an integer >= 0, got {trial!r}")
        return index % len(self.recordings) if self.recordings is not None else index

    def step(self, action):
        if self.episode is None or self._needs_reset:
            raise RuntimeError("TeleopPickupEnv.step: the episode is over; call reset()")
        if not self.action_space.contains(action):
            raise ValueError(f"TeleopPickupEnv.step: action {action!r} is not in {self.action_space}")
        ep = self.episode
        ignored = not self._commit(int(action))
        if self._final is None:
            frames_to_come = ep.frames_read < ep.frames_sent
            if ep.advance(max_ticks=None if frames_to_come else FRAME_TICKS):  # to the next frame, or 1/30 s
                self._end()
        t = float(ep.scene.t_s)
        reward, self._t_rewarded = -(t - self._t_rewarded), t
        over = self._final is not None
        terminated, truncated = over and not ep.timed_out, over and ep.timed_out
        if terminated and not self._final["success"]:
            reward -= self.failure_penalty
        self._needs_reset = over
        return self._observation(), float(reward), terminated, truncated, self._info(action_ignored=ignored)

    def close(self) -> None:
        self._close_episode()
        if self._maker is not None:
            self._maker.close()
            self._maker = None

    # ------------------------------------------------------------------ helpers
    def _commit(self, action: int) -> bool:
        """Head for the cup the action names; False when the action is ignored (a cup not
        perceived, or the confirmation has arrived: the goal is the user's)."""
        ep, cup = self.episode, action - 1
        if action == 0:
            return True
        if self._final is not None or ep.confirmed or cup >= len(ep.percept.estimates) \
                or ep.percept.estimates[cup] is None:
            return False
        ep.commit(cup, ep.frames_read)
        return True

    def _check_cup_count(self) -> None:
        n = len(self.episode.percept.cup_bboxes_px)
        if n > self.max_cups:
            raise PickupError(f"the robot perceives {n} cup boxes, more than max_cups={self.max_cups}: "
                              f"make the environment with max_cups={n}")

    def _end(self) -> None:
        """The episode is over: the robot's last state and the report kept, the scene and the
        plan-ahead worker freed at once."""
        if self.episode.session is not None:
            self._joints = self._joint_state()
        self._final = self.episode.finish()
        self._final["mode"] = "agent"  # the commits were the agent's, not the proactive rule's
        self.episode.close()

    def _close_episode(self) -> None:
        if self.episode is not None and self._final is None:  # (an episode that ended is closed already)
            self.episode.close()
        self.episode = None

    def _observation(self) -> dict:
        ep, n, space = self.episode, self.max_cups, self.observation_space
        obs = {k: np.zeros(s.shape, s.dtype) for k, s in space.spaces.items() if isinstance(s, spaces.Box)}
        obs["cup_mask"] = np.zeros(n, np.int8)
        if ep.frame is not None:
            obs["frame"] = np.array(ep.frame, space["frame"].dtype)
            obs["probabilities"][: len(ep.probs)] = np.clip(ep.probs, 0.0, 1.0)  # (a sum may exceed 1 by rounding)
        for i, est in enumerate(ep.percept.estimates[:n]):
            if est is not None:
                obs["cup_positions"][i] = np.clip(est.position_m, -CUP_BOUND_M, CUP_BOUND_M)
                obs["cup_mask"][i] = 1
        joints = self._joints if self._final is not None or ep.session is None else self._joint_state()
        if joints is not None:
            obs["joint_positions"], obs["joint_velocities"] = joints
        for key in ("joint_positions", "joint_velocities"):  # (tracking may overshoot a limit a little)
            obs[key] = np.clip(obs[key], space[key].low, space[key].high)
        obs["frame_number"] = np.int64(ep.frames_read)
        obs["confirmed"] = np.int64(ep.confirmed)
        obs["t_s"][0] = min(float(ep.scene.t_s), space["t_s"].high[0])
        return obs

    def _joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The robot's 11 dofs as measured (the base, moved kinematically, at its reference)."""
        from control.kinematics import ARM_JOINT_NAMES

        session = self.episode.session
        q = session.ex.current_dofs()
        arm_v = session.ex.robot.joint_velocities(ARM_JOINT_NAMES)
        v = np.concatenate([session.traj.velocity[:3], [arm_v[n] for n in ARM_JOINT_NAMES]])
        return np.asarray(q, float), v

    def _info(self, action_ignored: bool) -> dict:
        ep = self.episode
        info = {"trial": ep.trial_index, "phase": ep.session.phase if ep.session is not None else "idle",
                "t_s": float(ep.scene.t_s),
                "frames_read": ep.frames_read, "committed": -1 if ep.committed is None else ep.committed,
                "confirmed": ep.confirmed, "action_ignored": action_ignored}
        if ep.ep.get("confirmation_arrived_s") is not None:
            info["confirmation_arrived_s"] = float(ep.ep["confirmation_arrived_s"])
        if self._final is not None:
            info["episode"] = _copy(self._final)
        return info


def _copy(value):
    """A deep copy of the episode report (plain dicts, lists and numbers): each info its own."""
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_copy(v) for v in value)
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


# ----------------------------------------------------------------------------- the rule as a policy
class ProactiveRule:
    """The scenario's proactive commit rule (:meth:`PickupEpisode.on_frame`) as a policy over
    ``TeleopPickup-v0``: head for the most probable cup once its probability has exceeded
    ``th_target`` on ``commit_frames`` consecutive hand frames (a perceived cup only), else keep
    going. It counts frames, not steps: a step without a new frame is answered 0."""

    def __init__(self, th_target: float = 0.6, commit_frames: int = 2):
        self.th_target, self.commit_frames = th_target, commit_frames
        self.reset()

    def reset(self) -> None:
        self.above: np.ndarray | None = None
        self.frame_number = 0

    def __call__(self, obs: dict) -> int:
        frame_number = int(obs["frame_number"])
        if frame_number < self.frame_number:  # a new episode
            self.reset()
        if frame_number == self.frame_number:
            return 0
        self.frame_number = frame_number
        probs = np.asarray(obs["probabilities"])
        above = np.zeros(len(probs), int) if self.above is None else self.above
        self.above = np.where(probs > self.th_target, above + 1, 0)
        best = int(np.argmax(probs))
        return best + 1 if self.above[best] >= self.commit_frames and obs["cup_mask"][best] else 0
