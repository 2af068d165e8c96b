"""Side-by-side video of one recording.

    python -m sim.replay FILE.npz --out video.mp4 [--scale 3]

Panels: robot view with the affordance overlay and cup boxes (target box thick) | hand depth
(colour-mapped, invalid pixels black) | hand RGB with the extracted hand region outlined
(green) and the ground-truth mask outlined (white). Frame number and time in the corner.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sim.cli import OneLineArgumentParser, check_output_file, fail, positive_int
from sim.hand_extraction import extract_hands
from sim.recording import RecordingError, load_trial
from sim.scene import affordance_overlay

PROG = "python -m sim.replay"
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")  # containers OpenCV writes mp4v into
MAX_SCALE = 10  # 60-px hand images -> 600-px panels; more only costs memory


@dataclass
class ReplayConfig:
    file: Path
    out: Path
    scale: int = 3


def depth_colormap(depth_mm: np.ndarray, near_mm: int = 250, far_mm: int = 1200) -> np.ndarray:
    """RGB visualisation of a uint16 depth image (near = red, far = blue, invalid = black)."""
    x = np.clip((depth_mm.astype(np.float32) - near_mm) / (far_mm - near_mm), 0, 1)
    bgr = cv2.applyColorMap((255 * (1 - x)).astype(np.uint8), cv2.COLORMAP_JET)
    bgr[depth_mm == 0] = 0
    return bgr[..., ::-1]


def _fit(img: np.ndarray, height: int) -> np.ndarray:
    w = int(round(img.shape[1] * height / img.shape[0]))
    return cv2.resize(img, (w, height), interpolation=cv2.INTER_NEAREST)


def compose_frames(trial: dict, scale: int = 3):
    """Yield the side-by-side RGB frames of a trial."""
    robot = affordance_overlay(trial["robot_rgb"], trial["affordance"], trial["cup_bboxes_px"])
    x0, y0, x1, y1 = (int(v) for v in trial["cup_bboxes_px"][trial["target_index"]])
    if x0 >= 0:
        cv2.rectangle(robot, (max(x0 - 1, 0), max(y0 - 1, 0)), (x1 + 1, y1 + 1), (255, 0, 255), 1)
    height = trial["hand_rgb"].shape[1] * scale
    robot = _fit(robot, height)
    try:
        extracted = extract_hands(trial["hand_rgb"])
    except FileNotFoundError as exc:  # no segmenter checkpoint: show the ground truth only
        sys.stderr.write(f"{PROG}: warning: {exc}\n")
        extracted = np.zeros(trial["hand_mask"].shape, bool)
    for i in range(len(trial["t_s"])):
        depth = _fit(depth_colormap(trial["hand_depth_mm"][i]), height)
        rgb = _fit(trial["hand_rgb"][i], height).copy()
        for mask, color in ((extracted[i], (0, 255, 0)), (trial["hand_mask"][i], (255, 255, 255))):
            m = _fit(mask.astype(np.uint8), height)
            contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(rgb, contours, -1, color, 1)
        frame = np.concatenate([robot, depth, rgb], 1)
        text = f"frame {i + 1}/{len(trial['t_s'])}  t={trial['t_s'][i]:.2f}s  target {trial['target_index']} ({trial['grasp_type']})"
        cv2.putText(frame, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        yield frame


def write_video(trial: dict, out: Path, scale: int = 3) -> int:
    frames = list(compose_frames(trial, scale))
    h, w = frames[0].shape[:2]
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), float(trial["fps"]), (w, h))
    if not writer.isOpened():
        raise OSError(f"cannot open a video writer for {out}")
    for f in frames:
        writer.write(np.ascontiguousarray(f[..., ::-1]))
    writer.release()
    return len(frames)


def main(argv: list[str] | None = None) -> int:
    ap = OneLineArgumentParser(prog=PROG, description="Side-by-side video of one recording.")
    ap.add_argument("file", type=Path)
    ap.add_argument("--out", type=Path, required=True, help=f"video file ({', '.join(VIDEO_SUFFIXES)})")
    ap.add_argument("--scale", type=positive_int, default=ReplayConfig.scale,
                    help=f"upscaling of the hand images (1..{MAX_SCALE})")
    cfg = ReplayConfig(**vars(ap.parse_args(argv)))
    if cfg.scale > MAX_SCALE:
        ap.error(f"argument --scale: must be 1..{MAX_SCALE}, got {cfg.scale}")
    try:
        check_output_file(cfg.out, "--out", VIDEO_SUFFIXES)
    except ValueError as exc:
        return fail(PROG, exc)
    try:
        trial = load_trial(cfg.file)
    except (RecordingError, OSError) as exc:
        return fail(PROG, exc)
    try:
        n = write_video(trial, cfg.out, cfg.scale)
    except OSError as exc:
        return fail(PROG, exc)
    print(f"wrote {cfg.out} ({n} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
