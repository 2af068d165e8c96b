"""Rendered robot-camera views with ground-truth affordances, for AffordanceNet.

Each example is one ``sim.scene.TableScene`` reset: TIAGo's head camera looking at a table
with 2 or 3 cups, with the variety of the original dataset -- randomised table / floor / cup
textures and colours (``texture_family``), lighting, head-camera pose jitter, distractor
objects that are not cups (labelled background) which partially occlude cups, and cups
occluding each other. A small fraction of scenes has every cup removed (an empty table), so
that the network learns that a scene without cups has no boxes.

Splits and seeds. Scene seeds are ``(seed * 1_000_003 + i) * 4 + split_id`` with
split_id 0 = train, 1 = val (unseen seeds, training textures), 2 = hard (unseen seeds and the
"heldout" texture family that training never sees). Seeds of different splits differ mod 4,
so evaluation never sees a training scene whatever ``--seed`` values are used.

Run ``python -m intent.affordance_data --scenes N --seed S --split train|val|hard --out FILE.npz``
to render a split into an ``.npz`` (loaded with ``allow_pickle=False``); the training and
evaluation commands render (and cache) their own data the same way.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
from tqdm import tqdm

import sim.camera
import sim.cups
import sim.robot
import sim.scene
import sim.textures
from sim.cli import OneLineArgumentParser
from sim.scene import SceneConfig, TableScene

_RENDER_MODULES = (sim.scene, sim.cups, sim.camera, sim.textures, sim.robot)

SPLITS = {"train": 0, "val": 1, "hard": 2}
MAX_CUPS = 3
ARRAY_KEYS = ("rgb", "depth_mm", "affordance", "cup_instance", "cup_bboxes_px", "scene_seed", "n_cups")
DATA_FORMAT_VERSION = 1


@dataclass
class AffordanceDataConfig:
    """One rendered split. Saved next to the data so a cache is only reused if it matches."""

    scenes: int = 1000
    seed: int = 0
    split: str = "train"  # train | val | hard
    image_width: int = 160
    image_height: int = 120
    max_distractors: int = 3  # 0..3 non-cup objects per scene
    head_jitter_rad: float = 0.06  # head pan/tilt jitter -> camera pose variety
    p_three_cups: float = 0.5
    p_empty_table: float = 0.04  # fraction of scenes with every cup removed

    def validate(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {sorted(SPLITS)}, got {self.split!r}")
        if self.scenes < 1:
            raise ValueError(f"scenes must be >= 1, got {self.scenes}")
        if not 0.0 <= self.p_three_cups <= 1.0 or not 0.0 <= self.p_empty_table <= 1.0:
            raise ValueError("p_three_cups and p_empty_table must be probabilities")

    def key(self) -> str:
        """Cache key: this config, the data format, and the source of the simulator modules
        that draw the scenes (a changed renderer never reuses stale renders)."""
        blob = json.dumps({"v": DATA_FORMAT_VERSION, **dataclasses.asdict(self)}, sort_keys=True).encode()
        digest = hashlib.sha1(blob)
        for module in _RENDER_MODULES:
            digest.update(Path(module.__file__).read_bytes())
        return digest.hexdigest()[:12]


def scene_seed(split: str, seed: int, i: int) -> int:
    """Seed of scene i of a split (disjoint between splits, see module doc)."""
    return (int(seed) * 1_000_003 + int(i)) * 4 + SPLITS[split]


def scene_config(config: AffordanceDataConfig, n_cups: int) -> SceneConfig:
    return SceneConfig(
        n_cups=n_cups,
        image_width=config.image_width,
        image_height=config.image_height,
        max_distractors=config.max_distractors,
        texture_family="heldout" if config.split == "hard" else "train",
        randomize_lighting=True,
        head_jitter_rad=config.head_jitter_rad,
    )


def _remove_cups(scene: TableScene) -> dict:
    """Take every cup off the table and re-render (an empty-table example)."""
    for cup in scene.cups:
        p.removeBody(cup.body_id, physicsClientId=scene.client)
    return scene.observe()


def render_dataset(config: AffordanceDataConfig, progress: bool = True) -> dict[str, np.ndarray]:
    """Render ``config.scenes`` scenes of a split. Returns stacked arrays (see ARRAY_KEYS);
    ``cup_bboxes_px`` is padded to (N, 3, 4) with -1 rows."""
    config.validate()
    n, h, w = config.scenes, config.image_height, config.image_width
    data = {
        "rgb": np.zeros((n, h, w, 3), np.uint8),
        "depth_mm": np.zeros((n, h, w), np.uint16),
        "affordance": np.zeros((n, h, w), np.uint8),
        "cup_instance": np.full((n, h, w), -1, np.int16),
        "cup_bboxes_px": np.full((n, MAX_CUPS, 4), -1, np.int32),
        "scene_seed": np.zeros(n, np.int64),
        "n_cups": np.zeros(n, np.int64),
    }
    scenes: dict[int, TableScene] = {}
    try:
        for i in tqdm(range(n), desc=f"render {config.split}", disable=not progress, unit="scene"):
            s = scene_seed(config.split, config.seed, i)
            choice = np.random.default_rng([s, 0xAFF])
            n_cups = 3 if choice.uniform() < config.p_three_cups else 2
            if n_cups not in scenes:
                scenes[n_cups] = TableScene(scene_config(config, n_cups))
            scene = scenes[n_cups]
            obs = scene.reset(s)
            if choice.uniform() < config.p_empty_table:
                obs = _remove_cups(scene)
                n_cups = 0
            data["rgb"][i] = obs["rgb"]
            data["depth_mm"][i] = obs["depth_mm"]
            data["affordance"][i] = obs["affordance"]
            data["cup_instance"][i] = obs["cup_instance"]
            data["cup_bboxes_px"][i, : len(obs["cup_bboxes_px"])] = obs["cup_bboxes_px"]
            data["scene_seed"][i] = s
            data["n_cups"][i] = n_cups
    finally:
        for scene in scenes.values():
            scene.close()
    return data


def save_dataset(path: Path, data: dict[str, np.ndarray], config: AffordanceDataConfig) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial.npz")
    meta = np.frombuffer(json.dumps(dataclasses.asdict(config)).encode(), np.uint8)
    np.savez(tmp, config_json=meta, **data)
    tmp.replace(path)


def load_dataset(path: Path, config: AffordanceDataConfig | None = None) -> dict[str, np.ndarray]:
    """Load and validate an ``.npz`` written by ``save_dataset`` (never unpickles)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} is not a readable affordance dataset: {exc}") from exc
    missing = [k for k in (*ARRAY_KEYS, "config_json") if k not in arrays]
    if missing:
        raise ValueError(f"{path} is not an affordance dataset: missing arrays {missing}")
    stored = json.loads(arrays.pop("config_json").tobytes().decode())
    if config is not None and stored != dataclasses.asdict(config):
        raise ValueError(f"{path} was rendered with a different config: {stored}")
    n = len(arrays["rgb"])
    h, w = arrays["rgb"].shape[1:3]
    expect = {
        "rgb": ((n, h, w, 3), np.uint8), "depth_mm": ((n, h, w), np.uint16),
        "affordance": ((n, h, w), np.uint8), "cup_instance": ((n, h, w), np.int16),
        "cup_bboxes_px": ((n, MAX_CUPS, 4), np.int32), "scene_seed": ((n,), np.int64),
        "n_cups": ((n,), np.int64),
    }
    for k, (shape, dtype) in expect.items():
        if arrays[k].shape != shape or arrays[k].dtype != dtype:
            raise ValueError(f"{path}: {k} is {arrays[k].shape} {arrays[k].dtype}, expected {shape} {dtype}")
    if arrays["affordance"].max(initial=0) > 3:
        raise ValueError(f"{path}: affordance labels must be 0..3")
    return arrays


def load_or_render(config: AffordanceDataConfig, cache_dir: Path | None, progress: bool = True) -> dict[str, np.ndarray]:
    """Render a split, reusing ``cache_dir/<split>-<seed>-<n>-<hash>.npz`` if it exists."""
    if cache_dir is None:
        return render_dataset(config, progress)
    path = Path(cache_dir) / f"{config.split}-s{config.seed}-n{config.scenes}-{config.key()}.npz"
    if path.is_file():
        return load_dataset(path, config)
    data = render_dataset(config, progress)
    save_dataset(path, data, config)
    return data


# ---------------------------------------------------------------- augmentation
def augment_example(
    rgb: np.ndarray, depth_mm: np.ndarray, affordance: np.ndarray, cup_instance: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Photometric and geometric augmentation of one rendered example (labels stay exact).

    Horizontal flip (affordances are mirror-symmetric), zoom 0.85-1.3 with a shift (depth is
    divided by the zoom, as if the camera moved), per-channel gains, brightness, contrast,
    hue rotation and channel shuffles (textures and hues beyond the renderer's palette),
    sensor noise and blur; depth gets a global scale error and per-pixel noise."""
    h, w = affordance.shape
    if rng.uniform() < 0.5:
        rgb, depth_mm = rgb[:, ::-1], depth_mm[:, ::-1]
        affordance, cup_instance = affordance[:, ::-1], cup_instance[:, ::-1]
    s = float(np.exp(rng.uniform(np.log(0.85), np.log(1.3))))
    tx, ty = rng.uniform(-0.1, 0.1) * w, rng.uniform(-0.1, 0.1) * h
    m = np.array([[s, 0, (1 - s) * (w - 1) / 2 + tx], [0, s, (1 - s) * (h - 1) / 2 + ty]], np.float64)
    rep = cv2.BORDER_REPLICATE
    rgb = cv2.warpAffine(np.ascontiguousarray(rgb), m, (w, h), flags=cv2.INTER_LINEAR, borderMode=rep)
    depth = cv2.warpAffine(np.ascontiguousarray(depth_mm).astype(np.float32), m, (w, h),
                           flags=cv2.INTER_NEAREST, borderMode=rep) / s
    affordance = cv2.warpAffine(np.ascontiguousarray(affordance), m, (w, h), flags=cv2.INTER_NEAREST, borderMode=rep)
    cup_instance = cv2.warpAffine(np.ascontiguousarray(cup_instance).astype(np.float32), m, (w, h),
                                  flags=cv2.INTER_NEAREST, borderMode=rep).astype(np.int16)
    if rng.uniform() < 0.5:  # hue rotation
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + int(rng.integers(0, 180))) % 180).astype(np.uint8)
        rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if rng.uniform() < 0.2:
        rgb = rgb[..., rng.permutation(3)]
    x = rgb.astype(np.float32)
    x = x * rng.uniform(0.8, 1.2, 3).astype(np.float32) * np.float32(rng.uniform(0.7, 1.3))
    mean = x.mean()
    x = (x - mean) * np.float32(rng.uniform(0.7, 1.3)) + mean
    if rng.uniform() < 0.2:
        x = cv2.GaussianBlur(x, (3, 3), float(rng.uniform(0.3, 0.9)))
    x += rng.standard_normal(x.shape, dtype=np.float32) * np.float32(rng.uniform(0, 5))
    rgb = np.clip(x, 0, 255).astype(np.uint8)
    valid = depth > 0
    depth = depth * np.float32(rng.normal(1.0, 0.01)) + rng.standard_normal(depth.shape, dtype=np.float32) * np.float32(3.0)
    depth_mm = np.where(valid, np.clip(depth, 1, 65535), 0).astype(np.uint16)
    return rgb, depth_mm, np.ascontiguousarray(affordance), np.ascontiguousarray(cup_instance)


# ---------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    ap = OneLineArgumentParser(prog="python -m intent.affordance_data", description="Render an affordance dataset split.")
    ap.add_argument("--scenes", type=int, required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--split", choices=sorted(SPLITS), default="train")
    ap.add_argument("--out", type=Path, required=True, help="output .npz file")
    ns = ap.parse_args(argv)
    config = AffordanceDataConfig(scenes=ns.scenes, seed=ns.seed, split=ns.split)
    try:
        config.validate()
    except ValueError as exc:
        ap.error(str(exc))
    t0 = time.perf_counter()
    data = render_dataset(config)
    save_dataset(ns.out, data, config)
    print(f"wrote {ns.scenes} {ns.split} scenes to {ns.out} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
