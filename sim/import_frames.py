"""Import a real hand capture into the recording format.

    python -m sim.import_frames DIR --scene scene.json --target K --out FILE.npz [--fps 30] [--hand-size 80x60]

DIR holds the capture: 16-bit PNG depth frames in millimetres (0 = invalid), either in
``DIR/depth/`` or as ``DIR/*depth*.png``; optional colour frames (PNG/JPG) in ``DIR/rgb/`` or
as ``DIR/*rgb*`` / ``DIR/*color*``, one per depth frame, matched by sorted file name. Frames
are resized to the hand-camera size (depth nearest-neighbour, so invalid stays invalid; colour
area-averaged). ``scene.json`` is what ``python -m sim.scene`` writes (``TableScene.scene_json``):
the robot view is rebuilt from its seed and config and checked against its cup poses.

A real capture has no ground truth: ``hand_mask`` is ``sim.hand_extraction.extract_hand`` of the
colour frames (``hand_mask_source = "extracted"``), or all False without colour
(``"none"``); the kinematic fields (grip centre, wrist, aperture, roll) are zeros and
``source = "import"`` says so. The grasp type follows the documented rule (``sim.user``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sim.hand_camera import HandCameraConfig, resize_depth_mm
from sim.hand_extraction import extract_hand
from sim.recording import save_trial
from sim.user import UserStyle, grasp_type_for, room_T_hand_camera

_IMAGE_EXT = (".png", ".jpg", ".jpeg")


@dataclass
class ImportConfig:
    dir: Path
    scene: Path
    target: int
    out: Path
    fps: float = 30.0
    hand_size: str = "80x60"


def _find_frames(root: Path) -> tuple[list[Path], list[Path]]:
    if (root / "depth").is_dir():
        depth = sorted(f for f in (root / "depth").iterdir() if f.suffix.lower() == ".png")
    else:
        depth = sorted(f for f in root.glob("*.png") if "depth" in f.name.lower())
    if (root / "rgb").is_dir():
        rgb = sorted(f for f in (root / "rgb").iterdir() if f.suffix.lower() in _IMAGE_EXT)
    else:
        rgb = sorted(f for f in root.iterdir() if f.suffix.lower() in _IMAGE_EXT
                     and ("rgb" in f.name.lower() or "color" in f.name.lower()))
    return depth, rgb


def load_capture(root: Path, width: int, height: int) -> dict[str, np.ndarray]:
    depth_files, rgb_files = _find_frames(root)
    if not depth_files:
        raise ValueError(f"{root}: no depth frames (expected DIR/depth/*.png or DIR/*depth*.png)")
    if rgb_files and len(rgb_files) != len(depth_files):
        raise ValueError(f"{root}: {len(depth_files)} depth frames but {len(rgb_files)} colour frames")
    depth = []
    for f in depth_files:
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise ValueError(f"{f}: not a single-channel 16-bit PNG (depth in mm)")
        depth.append(resize_depth_mm(img, width, height))
    rgb = []
    for f in rgb_files:
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{f}: unreadable colour image")
        rgb.append(cv2.resize(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), (width, height), interpolation=cv2.INTER_AREA))
    out = {"hand_depth_mm": np.stack(depth)}
    out["hand_rgb"] = np.stack(rgb) if rgb else np.zeros((len(depth), height, width, 3), np.uint8)
    out["has_rgb"] = bool(rgb)
    return out


def robot_view_from_scene_json(info: dict):
    """Rebuild the robot view described by ``scene.json``; returns (scene, obs)."""
    from sim.scene import SceneConfig, TableScene

    try:
        cfg_d = dict(info["config"])
        seed = int(info["seed"])
        cups_json = info["cups"]
    except (KeyError, TypeError, ValueError):
        raise ValueError("scene.json must hold 'seed', 'config' and 'cups' (as written by python -m sim.scene)") from None
    cfg_d = {k: (tuple(v) if isinstance(v, list) else v) for k, v in cfg_d.items()}
    try:
        cfg = SceneConfig(**cfg_d)
    except TypeError as exc:
        raise ValueError(f"scene.json config does not match SceneConfig: {exc}") from None
    scene = TableScene(cfg)
    obs = scene.reset(seed)
    if len(cups_json) != len(scene.cups):
        scene.close()
        raise ValueError(f"scene.json lists {len(cups_json)} cups, the rebuilt scene has {len(scene.cups)}")
    for cj, cup in zip(cups_json, scene.cups):
        if np.max(np.abs(np.asarray(cj["position_m"]) - cup.position_m)) > 1e-3:
            scene.close()
            raise ValueError(f"cup {cup.index} of scene.json is not where seed {seed} puts it; "
                             "the file comes from another simulator version")
    return scene, obs


def import_capture(cfg: ImportConfig) -> dict:
    w, h = (int(v) for v in cfg.hand_size.lower().split("x"))
    cam = HandCameraConfig(width=w, height=h)
    cam.validate()
    info = json.loads(Path(cfg.scene).read_text())
    cap = load_capture(Path(cfg.dir), w, h)
    scene, obs = robot_view_from_scene_json(info)
    try:
        if not 0 <= cfg.target < len(scene.cups):
            raise ValueError(f"--target {cfg.target} is not a cup index (0..{len(scene.cups) - 1})")
        cup = scene.cups[cfg.target]
        grasp = grasp_type_for(cup, obs["world_T_camera"], obs["affordance"], obs["cup_instance"])
        T = len(cap["hand_depth_mm"])
        if cap["has_rgb"]:
            mask = np.stack([extract_hand(f) for f in cap["hand_rgb"]])
            mask_source = "extracted"
        else:
            mask = np.zeros((T, h, w), bool)
            mask_source = "none"
        style = UserStyle(name="real-capture")
        zeros3 = np.zeros((T, 3))
        trial = {
            "hand_depth_mm": cap["hand_depth_mm"], "hand_rgb": cap["hand_rgb"], "hand_mask": mask,
            "t_s": np.arange(T) / cfg.fps, "fps": cfg.fps,
            "grip_center_m": zeros3, "wrist_position_m": zeros3, "grip_aperture_m": np.zeros(T),
            "wrist_roll_rad": np.zeros(T), "hand_intrinsics": cam.intrinsics,
            "room_T_hand_camera": room_T_hand_camera(style),
            "robot_rgb": obs["rgb"], "robot_depth_mm": obs["depth_mm"], "affordance": obs["affordance"],
            "cup_instance": obs["cup_instance"], "cup_bboxes_px": obs["cup_bboxes_px"],
            "cup_positions_m": np.array([c.position_m for c in scene.cups], float),
            "cup_handle_yaw_rad": np.array([c.handle_yaw_rad for c in scene.cups], float),
            "cup_radius_m": np.array([c.radius_m for c in scene.cups], float),
            "robot_intrinsics": obs["intrinsics"], "robot_world_T_camera": obs["world_T_camera"],
            "target_index": int(cfg.target), "grasp_type": grasp, "perceived_target_m": np.zeros(3),
            "user_style": style.to_json(), "seed": int(info["seed"]), "trial_index": 0,
            "scene_seed": int(info["seed"]), "source": "import", "hand_mask_source": mask_source,
            "layout": "random", "scene_json": scene.scene_json(obs),
        }
    finally:
        scene.close()
    save_trial(cfg.out, trial)
    return trial


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.import_frames", description="Import a real hand capture.")
    ap.add_argument("dir", type=Path)
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--target", type=int, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--hand-size", default="80x60")
    cfg = ImportConfig(**vars(ap.parse_args(argv)))
    try:
        trial = import_capture(cfg)
    except (ValueError, OSError) as exc:
        sys.stderr.write(f"python -m sim.import_frames: error: {exc}\n")
        return 2
    print(f"wrote {cfg.out} ({len(trial['t_s'])} frames, target {cfg.target}, {trial['grasp_type']} grasp, "
          f"mask {trial['hand_mask_source']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
