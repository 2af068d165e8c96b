"""What several test modules share (a test module never imports another): synthetic IEN
trials, synthetic affordance label images, the one-line-error check of the CLIs and a stand-in
for the part of Ray the sweep uses."""

from __future__ import annotations

import types
from pathlib import Path

import cv2
import numpy as np

# ----------------------------------------------------------------------------- synthetic IEN trials
# Written with sim.recording.save_trial (the real format). The hand is a blob that starts at the
# bottom centre of the hand image and moves toward the column that corresponds to the target
# cup's column in the robot image, so that a model can learn the task in a few hundred steps.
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


# ----------------------------------------------------------------------------- synthetic affordance images
# Robot-camera label images (no renderer) for the AffordanceNet tests.
H, W = ROBOT_H, ROBOT_W


def draw_cup(affordance: np.ndarray, instance: np.ndarray, index: int, cx: int, top: int,
             width: int = 26, height: int = 34, handle_side: int = 1) -> None:
    """A front-ish view of a mug: wrap-grasp body, contain ellipse on top, handle ring."""
    x0, x1 = cx - width // 2, cx + width // 2
    body = np.zeros_like(affordance, np.uint8)
    cv2.rectangle(body, (x0, top + 4), (x1, top + height), 1, -1)
    cv2.ellipse(body, (cx, top + height), (width // 2, 4), 0, 0, 180, 1, -1)
    handle = np.zeros_like(body)
    hx = x1 + 4 if handle_side > 0 else x0 - 4
    cv2.ellipse(handle, (hx, top + height // 2), (5, 9), 0, 0, 360, 1, 2)
    contain = np.zeros_like(body)
    cv2.ellipse(contain, (cx, top + 5), (width // 2 - 2, 4), 0, 0, 360, 1, -1)
    for mask, label in ((handle, 3), (body, 2), (contain, 1)):  # later parts cover earlier ones
        m = mask.astype(bool)
        affordance[m] = label
        instance[m] = index


def synthetic_labels(cups: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cups: (cx, top, handle_side) per cup, drawn in order (later ones in front)."""
    affordance = np.zeros((H, W), np.uint8)
    instance = np.full((H, W), -1, np.int16)
    for i, (cx, top, side) in enumerate(cups):
        draw_cup(affordance, instance, i, cx, top, handle_side=side)
    boxes = np.full((len(cups), 4), -1, np.int32)
    for i in range(len(cups)):
        ys, xs = np.nonzero(instance == i)
        if len(xs):
            boxes[i] = [xs.min(), ys.min(), xs.max(), ys.max()]
    return affordance, instance, boxes


def synthetic_rgb(affordance: np.ndarray, instance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour image of the label map: textured background, one colour per cup, darker inside."""
    rgb = np.empty((H, W, 3), np.float32)
    rgb[:] = rng.uniform(40, 200, 3)
    rgb += rng.normal(0, 8, rgb.shape)
    for k in np.unique(instance[instance >= 0]):
        color = rng.uniform(30, 255, 3)
        m = instance == k
        rgb[m] = color
        rgb[m & (affordance == 1)] = color * 0.55
        rgb[m & (affordance == 3)] = color * 0.85
    return np.clip(rgb, 0, 255).astype(np.uint8)


def synthetic_depth(instance: np.ndarray) -> np.ndarray:
    depth = np.full(instance.shape, 1.2, np.float32)
    depth[instance >= 0] = 0.7
    return depth


# ----------------------------------------------------------------------------- CLIs
def refused(main, argv, capfd, prog: str, *needles: str) -> str:
    """main(argv) exits 2 with one stderr line ``python -m prog: error: ...`` holding every needle."""
    capfd.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's way out
        rc = exc.code
    err = capfd.readouterr().err
    lines = err.splitlines()
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    assert lines[0].startswith(f"python -m {prog}: error: "), err
    for needle in needles:
        assert needle.lower() in lines[0].lower(), (needle, err)
    return lines[0]


# ----------------------------------------------------------------------------- Ray
def fake_ray_module(calls: dict) -> types.ModuleType:
    """The part of Ray the sweep uses, in this process: a remote function or actor method runs at
    once, its ObjectRef arguments resolved, as Ray's are; a cluster of one CPU (one actor)."""
    ray = types.ModuleType("ray")

    class Ref:
        def __init__(self, value):
            self.value = value

    def resolve(args):
        return [a.value if isinstance(a, Ref) else a for a in args]

    def remote_call(fn):
        return types.SimpleNamespace(remote=lambda *a: Ref(fn(*resolve(a))))

    def remote(obj):
        calls.setdefault("remote", []).append(obj)
        if not isinstance(obj, type):
            return remote_call(obj)

        def actor(*a):
            instance = obj(*resolve(a))
            calls.setdefault("actors", []).append(instance)
            return types.SimpleNamespace(**{name: remote_call(getattr(instance, name)) for name in dir(instance)
                                            if not name.startswith("_") and callable(getattr(instance, name))})
        return types.SimpleNamespace(remote=actor)

    ray.init = lambda address=None: calls.setdefault("init", []).append(address)
    ray.shutdown = lambda: calls.setdefault("shutdown", []).append(True)
    ray.cluster_resources = lambda: {"CPU": 1.0}
    ray.put, ray.remote, ray.get = Ref, remote, lambda ref: ref.value
    ray.wait = lambda refs, num_returns=1: (refs[:num_returns], refs[num_returns:])
    ray.exceptions = types.SimpleNamespace(RayTaskError=type("RayTaskError", (Exception,), {}))
    return ray


# ----------------------------------------------------------------------------- plots, by what they show
MPL_BLUE, MPL_ORANGE, GREY = (0x1F, 0x77, 0xB4), (0xFF, 0x7F, 0x0E), (0x80, 0x80, 0x80)  # C0, C1, "grey"


def read_rgb(path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path}: not an image"
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def color_mask(img: np.ndarray, rgb: tuple[int, int, int], tol: float = 40.0) -> np.ndarray:
    """Pixels within ``tol`` (RGB distance) of ``rgb``."""
    return np.linalg.norm(img.astype(float) - np.asarray(rgb, float), axis=-1) < tol


def axes_box(img: np.ndarray) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) pixel bounds of a matplotlib plot's axes frame: the longest
    dark rows and columns (its spines)."""
    dark = img.max(axis=-1) < 60
    rows, cols = dark.sum(1), dark.sum(0)
    top, bottom = (int(r) for r in np.flatnonzero(rows >= 0.8 * rows.max())[[0, -1]])
    left, right = (int(c) for c in np.flatnonzero(cols >= 0.8 * cols.max())[[0, -1]])
    return left, top, right, bottom


def line_rows(img: np.ndarray, rgb: tuple[int, int, int], min_fraction: float = 0.2, tol: float = 40.0) -> list[int]:
    """Rows where pixels of ``rgb`` (within ``tol``) run across at least ``min_fraction`` of the
    axes' width: a horizontal line of that colour (dotted and dashed ones included; a thin line is
    drawn antialiased, lighter than its colour: give a larger ``tol``)."""
    left, top, right, bottom = axes_box(img)
    inside = color_mask(img, rgb, tol)[top + 2:bottom - 1, left + 2:right - 1]
    return [top + 2 + int(r) for r in np.flatnonzero(inside.sum(1) >= min_fraction * (right - left))]


def value_row(img: np.ndarray, value: float, lo: float, hi: float) -> float:
    """The pixel row of a y value on axes whose frame spans y from ``lo`` (bottom) to ``hi`` (top)."""
    _, top, _, bottom = axes_box(img)
    return bottom - (value - lo) / (hi - lo) * (bottom - top)


def curve_ends(img: np.ndarray, rgb: tuple[int, int, int], width_px: int = 6) -> tuple[float, float]:
    """The mean pixel row of a curve of colour ``rgb`` at its leftmost and rightmost ``width_px`` columns."""
    ys, xs = np.nonzero(color_mask(img, rgb))
    assert len(xs), f"no pixel of {rgb}"
    left, right = xs <= xs.min() + width_px, xs >= xs.max() - width_px
    return float(ys[left].mean()), float(ys[right].mean())
