"""Synthetic IEN trials written with ``sim.recording.save_trial`` (the real format).

The hand is a blob that starts at the bottom centre of the hand image and moves toward
the column that corresponds to the target cup's column in the robot image, so that a
model can learn the task in a few hundred steps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

HAND_H, HAND_W, ROBOT_H, ROBOT_W = 60, 80, 120, 160

def make_trial(seed: int, n_frames: int = 16, n_cups: int = 2) -> dict:
    rng = np.random.default_rng(seed)
    xs = np.sort(rng.choice(np.arange(20, 141, 30), n_cups, replace=False))
    boxes = np.array([[x - 10, 50, x + 10, 80] for x in xs], dtype=np.int32)
    affordance = np.zeros((ROBOT_H, ROBOT_W), np.uint8)
    cup_instance = -np.ones((ROBOT_H, ROBOT_W), np.int16)
    handles = rng.random(n_cups) < 0.5
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        affordance[y0:y1 + 1, x0:x1 + 1] = 2
        affordance[y0:y0 + 4, x0:x1 + 1] = 1
        if handles[i]:
            affordance[y0 + 10:y0 + 20, x1 - 3:x1 + 1] = 3
        cup_instance[y0:y1 + 1, x0:x1 + 1] = i
    target = int(rng.integers(n_cups))
    tx = (boxes[target, 0] + boxes[target, 2]) / 2 / ROBOT_W * HAND_W
    depth = np.zeros((n_frames, HAND_H, HAND_W), np.uint16)
    rgb = np.full((n_frames, HAND_H, HAND_W, 3), 40, np.uint8)
    mask = np.zeros((n_frames, HAND_H, HAND_W), bool)
    yy, xx = np.mgrid[0:HAND_H, 0:HAND_W]
    for t in range(n_frames):
        a = min(1.0, (t + 1) / 6)
        cx, cy = HAND_W / 2 + a * (tx - HAND_W / 2), HAND_H - 8 - a * 20
        m = (xx - cx) ** 2 + (yy - cy) ** 2 <= 36
        mask[t] = m
        depth[t][m] = 600 - int(200 * a)
        rgb[t][m] = (200, 150, 120)
    return {
        "hand_depth_mm": depth, "hand_rgb": rgb, "hand_mask": mask,
        "t_s": np.arange(n_frames) / 30.0, "fps": 30.0,
        "robot_rgb": np.zeros((ROBOT_H, ROBOT_W, 3), np.uint8),
        "robot_depth_mm": np.full((ROBOT_H, ROBOT_W), 900, np.uint16),
        "affordance": affordance, "cup_instance": cup_instance, "cup_bboxes_px": boxes,
        "cup_positions_m": np.zeros((n_cups, 3)), "target_index": target,
        "grasp_type": "handle" if handles[target] else "wrap",
        "user_style": {"name": "synthetic"}, "seed": seed,
        "grip_center_m": np.zeros((n_frames, 3)), "wrist_position_m": np.zeros((n_frames, 3)),
        "grip_aperture_m": np.zeros(n_frames), "wrist_roll_rad": np.zeros(n_frames),
        "hand_intrinsics": np.eye(3), "room_T_hand_camera": np.eye(4),
        "cup_handle_yaw_rad": np.zeros(n_cups), "cup_radius_m": np.full(n_cups, 0.04),
        "robot_intrinsics": np.eye(3), "robot_world_T_camera": np.eye(4),
        "perceived_target_m": np.zeros(3), "trial_index": seed, "scene_seed": seed,
        "source": "generator", "hand_mask_source": "ground_truth", "layout": "synthetic",
        "scene_json": {},
    }


def write_trials(directory: Path, n: int, seed0: int = 0, **kw) -> Path:
    from sim.recording import save_trial
    directory.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        save_trial(directory / f"trial_{i:04d}.npz", make_trial(seed0 + i, **kw))
    return directory


@pytest.fixture(scope="session")
def trial_dir(tmp_path_factory) -> Path:
    return write_trials(tmp_path_factory.mktemp("ien_trials"), 6, n_frames=16)
