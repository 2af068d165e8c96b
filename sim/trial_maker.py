"""One simulated reach trial: ``TrialMaker.make(seed, index)``, a pure function of (seed, index)
and the ``RecordConfig`` (the flags of ``python -m sim.record``, which writes the trials as files):
the balanced scene layout, target and grasp, the user, the reach and its rendering."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.cli import check_output_dir, check_output_file
from sim.gaze import (
    GazeStyle,
    fixation_points_px,
    named_gaze_style,
    reach_onset_s,
    sample_gaze_style,
    simulate_gaze,
    tracker_refusal,
    tracker_settings,
)
from sim.hand import UserRoom, render_reach
from sim.hand_camera import HandCameraConfig
from sim.kinematics_csv import kinematics_files
from sim.recording import GazeTrack, robot_view_fields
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

CLOSE_BEARING_DEG = 8.0  # two cups this close in bearing (seen from the robot camera) = "close" layout
CLOSE_LAYOUT_FRACTION = 0.3  # share of 3-cup trials whose layout is searched to have such a pair
# (with two cups on this table a pair within 8 deg is rare, ~2 % of scenes, so 2-cup trials are not searched)
MAX_LAYOUT_TRIES = 30
GAZE_STREAM = 0x6A2E  # the key of a trial's gaze generator: apart from the reach's, so gaze moves nothing else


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
    # the eye tracker's study settings over every user's own (sim.gaze.TRACKER_SETTINGS); None: the user's
    gaze_accuracy_deg: float | None = None
    gaze_lead_s: float | None = None
    gaze_lookahead_rate: float | None = None

    def gaze_settings(self) -> dict:
        """The tracker flags given, as the GazeStyle settings they override (``{}``: every user's own)."""
        return tracker_settings(vars(self))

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
        why = tracker_refusal(vars(self))
        if why:
            raise ValueError(why)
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
    """Holds one worker's PyBullet clients (robot scenes per cup count, the user's room).
    ``gaze``: add the simulated eye tracker's samples (``trial["gaze"]``); ``gaze_settings``:
    gaze settings by flat name over each user's own (a study's tracker accuracy, lead, ...; default
    ``cfg.gaze_settings()``, the --gaze-* flags). They change the gaze samples only: the gaze has its
    own generator, so every other array of a trial is bit for bit the same."""

    def __init__(self, cfg: RecordConfig, gaze: bool = True, gaze_settings: dict | None = None):
        from sim.scene import SceneConfig, TableScene

        self.cfg = cfg
        self.gaze = gaze
        self.gaze_settings = dict(cfg.gaze_settings() if gaze_settings is None else gaze_settings)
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

    def gaze_style_for(self, style: UserStyle, seed: int, index: int) -> GazeStyle:
        """The gaze of the trial's user (as ``style_for`` picks it, without drawing from its stream)."""
        if self.cfg.user_seed is not None:
            gaze = sample_gaze_style(self.cfg.user_seed, style.name)
        elif self.cfg.population:
            gaze = sample_gaze_style(population_style_seed(seed, index), style.name)
        else:
            gaze = named_gaze_style(style.name)
        return gaze.with_settings(**self.gaze_settings) if self.gaze_settings else gaze

    def gaze_for(self, seed: int, index: int, style: UserStyle, kin: dict, obs: dict, cups, target_index: int,
                 goal_world: np.ndarray) -> GazeTrack:
        """The eye tracker's samples of trial (seed, index): fixations land on the target's grasp
        point and the other cups' centres, as the robot camera sees them."""
        points = np.array([goal_world if k == target_index else np.asarray(c.position_m) + [0, 0, c.height_m / 2]
                           for k, c in enumerate(cups)], float)
        K, size = obs["intrinsics"], obs["affordance"].shape[::-1]
        px, visible = fixation_points_px(points, obs["world_T_camera"], K, obs["cup_bboxes_px"])
        onset = reach_onset_s(kin)
        movement = float(kin.get("movement_time_s", kin["t_s"][-1] - onset))
        rng = np.random.default_rng([int(seed), int(index), GAZE_STREAM])
        return simulate_gaze(self.gaze_style_for(style, seed, index), rng, px, visible, target_index, onset,
                             movement, kin["t_s"], K, size)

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
        gaze = {"gaze": self.gaze_for(seed, index, style, kin, obs, scene.cups, target_index, goal_world)} \
            if self.gaze else {}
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
            "layout": layout, "scene_json": scene.scene_json(obs), **gaze,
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
    style_seed = population_style_seed(seed, index)
    return sample_user_style(style_seed, name=f"population-{style_seed}")


def population_style_seed(seed: int, index: int) -> int:
    """The style seed of ``population_user(seed, index)`` (its gaze is drawn from the same seed)."""
    return int(np.random.default_rng([int(seed), int(index), 0x9E0B]).integers(2**20, 2**31 - 1))


def cup_bearings_deg(cups, world_T_camera: np.ndarray) -> np.ndarray:
    """Horizontal bearing of each cup seen from the robot camera, degrees (+ = left in the image)."""
    camera_T_world = np.linalg.inv(world_T_camera)
    out = []
    for c in cups:
        pc = camera_T_world[:3, :3] @ np.asarray(c.position_m) + camera_T_world[:3, 3]
        out.append(-math.degrees(math.atan2(pc[0], pc[2])))
    return np.array(out)
