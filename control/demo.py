"""Execute one pick in the robot's world and report it as JSON.

    python -m control.demo --seed S --cup K --affordance handle|wrap
        [--retarget-at T --retarget-cup J] [--json OUT] [--video OUT.mp4]

The scene is ``sim.scene.TableScene`` reset with ``--seed``; the robot perceives the cups
with its head camera (depth + affordance masks), plans the grasp, base placement and
joint path, moves (Ruckig, 240 Hz), closes the hey5 hand and lifts the cup by 10 cm. With
``--retarget-at T --retarget-cup J`` the target changes to cup J at simulated time T s and
the motion continues from the current state. The JSON report holds ``success``,
``t_complete_s`` (simulated), ``max_tracking_error_rad``, ``limit_violations``,
``min_clearance_m`` and ``plan_time_us`` (median Ruckig calculation per re-plan) plus
diagnostics (perception errors against ground truth, grasp helper, contacts).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from sim.cli import OneLineArgumentParser, check_output_file, fail, non_negative_float, non_negative_int
from sim.replay import VIDEO_SUFFIXES


@dataclasses.dataclass
class DemoConfig:
    seed: int
    cup: int
    affordance: str
    retarget_at: float | None = None  # simulated seconds after the start
    retarget_cup: int | None = None
    json: Path | None = None
    video: Path | None = None
    n_cups: int = 2
    grasp_helper: bool = True


def parse_args(argv: list[str] | None = None) -> DemoConfig:
    ap = OneLineArgumentParser(prog="python -m control.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=non_negative_int, required=True)
    ap.add_argument("--cup", type=int, required=True, help="index of the cup to pick")
    ap.add_argument("--affordance", choices=("handle", "wrap"), required=True)
    ap.add_argument("--retarget-at", type=non_negative_float, default=None, help="simulated time (s) of the re-target")
    ap.add_argument("--retarget-cup", type=int, default=None, help="cup to switch to at --retarget-at")
    ap.add_argument("--json", type=Path, default=None, help="write the report here")
    ap.add_argument("--video", type=Path, default=None, help="write an MP4 of the execution here")
    ap.add_argument("--cups", type=int, default=DemoConfig.n_cups, choices=(2, 3), help="cups in the scene")
    ns = ap.parse_args(argv)
    if (ns.retarget_at is None) != (ns.retarget_cup is None):
        ap.error("--retarget-at and --retarget-cup go together")
    try:  # refused before the pick, not after it
        if ns.json is not None:
            check_output_file(ns.json, "--json", (".json",))
        if ns.video is not None:
            check_output_file(ns.video, "--video", VIDEO_SUFFIXES)
    except ValueError as exc:
        ap.error(str(exc))
    return DemoConfig(seed=ns.seed, cup=ns.cup, affordance=ns.affordance, retarget_at=ns.retarget_at,
                      retarget_cup=ns.retarget_cup, json=ns.json, video=ns.video, n_cups=ns.cups)


class VideoRecorder:
    """Third-person 320x240 view of the robot and table, written with OpenCV (mp4v)."""

    def __init__(self, path: Path, fps: float = 30.0, size: tuple[int, int] = (320, 240)):
        import cv2

        from sim.camera import PinholeCamera

        self.cv2 = cv2
        self.camera = PinholeCamera(size[0], size[1], 50.0)
        self.writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not self.writer.isOpened():
            raise OSError(f"cannot open {path} for writing video")
        eye, look = np.array([0.35, -1.25, 1.55]), np.array([0.55, 0.0, 0.85])
        z = look - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        self.world_T_camera = np.eye(4)
        self.world_T_camera[:3, :3] = np.column_stack([x, y, z])
        self.world_T_camera[:3, 3] = eye

    def __call__(self, scene) -> None:
        from sim.camera import render

        rgb = render(scene.client, self.camera, self.world_T_camera, scene.lighting, segmentation=False)["rgb"]
        self.writer.write(self.cv2.cvtColor(rgb, self.cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        self.writer.release()


def run(cfg: DemoConfig) -> dict:
    from control.config import ExecutorConfig, HandConfig
    from control.executor import PickExecutor
    from sim.scene import SceneConfig, TableScene

    with TableScene(SceneConfig(n_cups=cfg.n_cups)) as scene:
        scene.reset(cfg.seed)
        if not 0 <= cfg.cup < len(scene.cups):
            raise ValueError(f"--cup {cfg.cup}: the scene has cups 0..{len(scene.cups) - 1}")
        if cfg.retarget_cup is not None and not 0 <= cfg.retarget_cup < len(scene.cups):
            raise ValueError(f"--retarget-cup {cfg.retarget_cup}: the scene has cups 0..{len(scene.cups) - 1}")
        recorder = VideoRecorder(cfg.video) if cfg.video is not None else None
        try:
            ex = PickExecutor(scene, config=ExecutorConfig(hand=HandConfig(grasp_helper=cfg.grasp_helper)))
            report = ex.run(cfg.cup, cfg.affordance, retarget_at_s=cfg.retarget_at,
                            retarget_cup=cfg.retarget_cup, frame_callback=recorder, frame_every=8)
        finally:
            if recorder is not None:
                recorder.close()
    report["seed"] = cfg.seed
    report["n_cups"] = cfg.n_cups
    return report


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    try:
        report = run(cfg)
        text = json.dumps(report, indent=2, default=float)
        if cfg.json is not None:
            cfg.json.parent.mkdir(parents=True, exist_ok=True)
            cfg.json.write_text(text + "\n")
    except (ValueError, OSError) as exc:
        return fail("python -m control.demo", exc)
    print(text)
    return 0 if report["success"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
