"""IEN data: trial files -> validated trials (their 10-frame sliding windows: ``intent.windows``).

A trial (``sim.recording.load_trial``) is one reach: T hand frames (60 at 30 fps in the
paper) plus the robot view it was made for. Each trial gives T - W windows of W = 10
frames (the paper: 60 frames -> 50 windows; 156 trials -> 7,800 windows). The input is
the hand window and the scene masks; the target is a Gaussian on the designated cup's
box centre in the robot image.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from intent.ien import IENConfig, gaussian_target, hand_inputs, scene_inputs

TRIAL_SUFFIXES = (".npz",)
HAND_MASK_SOURCES = ("extractor", "recorded")


class DataError(ValueError):
    """A data folder or trial file is unusable for the IEN."""


@dataclass
class Trial:
    name: str
    hand: np.ndarray  # (T, H, W) uint16 depth mm, or (T, H, W, 3) uint8 rgb
    hand_mask: np.ndarray | None  # (T, H, W) bool for rgb-hand
    affordance: np.ndarray  # (Hr, Wr) uint8 labels
    cup_instance: np.ndarray | None  # (Hr, Wr) int16, -1 = no cup
    cup_bboxes_px: np.ndarray  # (N, 4) int
    target_index: int
    grasp_type: str
    user_style: dict
    robot_rgb: np.ndarray | None
    robot_depth_mm: np.ndarray | None
    scene: torch.Tensor  # (Cs, Hr, Wr) scene input
    target: torch.Tensor  # (Hr, Wr) Gaussian heatmap
    # the AffordanceNet's view of the same robot image (``attach_learned_scenes``): keys
    # affordance, cup_instance (indices = ground-truth cup rows), cup_bboxes_px (ground-truth
    # row order, -1 = cup not found), scene; None until attached
    learned: dict | None = None

    @property
    def n_frames(self) -> int:
        return int(self.hand.shape[0])

    @property
    def n_cups(self) -> int:
        return int((self.cup_bboxes_px[:, 0] >= 0).sum())


def trial_files(data_dir: str | Path) -> list[Path]:
    """The trial files of a folder: those listed in ``index.json`` if present, else every
    ``*.npz`` file, sorted by name. Raises DataError when there are none."""
    d = Path(data_dir)
    if not d.is_dir():
        raise DataError(f"data folder {d} does not exist")
    index = d / "index.json"
    if index.is_file():
        try:
            raw = json.loads(index.read_text())
        except json.JSONDecodeError as e:
            raise DataError(f"{index} is not valid JSON: {e}") from e
        entries = raw
        if isinstance(raw, dict):  # sim.record writes {"entries": [{"file": ...}, ...]}
            entries = next((raw[k] for k in ("entries", "trials") if isinstance(raw.get(k), list)),
                           None)
        if not isinstance(entries, list):
            raise DataError(f"{index} must hold a list of trials (or {{'entries': [...]}})")
        files = []
        for e in entries:
            name = e if isinstance(e, str) else (e.get("file") or e.get("path")
                                                  if isinstance(e, dict) else None)
            if not isinstance(name, str):
                raise DataError(f"{index}: cannot read a trial file name from entry {e!r}")
            p = d / name
            if not p.is_file():
                raise DataError(f"{index} lists {name}, which is not in {d}")
            files.append(p)
    else:
        files = sorted(p for p in d.iterdir() if p.suffix in TRIAL_SUFFIXES and p.is_file())
    if not files:
        raise DataError(f"data folder {d} holds no trial files (*.npz or index.json)")
    return files


def dataset_info(data_dir: str | Path) -> dict:
    """What a data folder is, for metrics files: its path, number of trial files and, when
    ``sim.record`` wrote an ``index.json``, the dataset seed and recorder flags."""
    d = Path(data_dir)
    info: dict = {"folder": str(d), "n_trials": len(trial_files(d))}
    index = d / "index.json"
    if index.is_file():
        raw = json.loads(index.read_text())
        if isinstance(raw, dict):
            info.update({k: raw[k] for k in ("seed", "config") if k in raw})
            entries = raw.get("entries")
            if isinstance(entries, list):
                users = sorted({e.get("user") for e in entries if isinstance(e, dict)
                                and isinstance(e.get("user"), str)})
                info["users"] = users
    return info


def _extractor():
    try:
        from sim.hand_extraction import HandExtractor
    except ImportError as e:
        raise DataError("modality rgb-hand needs sim.hand_extraction.extract_hand, which "
                        f"cannot be imported: {e}") from e
    return HandExtractor()  # (its segmenter loaded once for all the frames)


def validate_trial(trial: dict, config: IENConfig, name: str) -> None:
    """Check the keys, shapes, dtypes and ranges the IEN relies on; DataError naming the
    problem otherwise."""
    need = ["cup_bboxes_px", "target_index", "affordance"]
    need.append("hand_depth_mm" if config.input.modality == "depth" else "hand_rgb")
    missing = [k for k in need if k not in trial]
    if missing:
        raise DataError(f"trial {name} lacks {missing}")
    key = "hand_depth_mm" if config.input.modality == "depth" else "hand_rgb"
    hand = np.asarray(trial[key])
    want = ((config.input.hand_height, config.input.hand_width) if config.input.modality == "depth"
            else (config.input.hand_height, config.input.hand_width, 3))
    dtype = np.uint16 if config.input.modality == "depth" else np.uint8
    if hand.ndim != len(want) + 1 or hand.shape[1:] != want or hand.dtype != dtype:
        raise DataError(f"trial {name}: {key} must be (T, {', '.join(map(str, want))}) "
                        f"{np.dtype(dtype).name}, got {hand.shape} {hand.dtype} "
                        "(modality does not match the data?)")
    if hand.shape[0] < 1:
        raise DataError(f"trial {name} has no hand frames")
    boxes = np.asarray(trial["cup_bboxes_px"])
    if boxes.ndim != 2 or boxes.shape[1] != 4 or len(boxes) < 1:
        raise DataError(f"trial {name}: cup_bboxes_px must be (N>=1, 4), got {boxes.shape}")
    t = int(trial["target_index"])
    if not 0 <= t < len(boxes):
        raise DataError(f"trial {name}: target_index {t} outside 0..{len(boxes) - 1}")
    if boxes[t, 0] < 0:
        raise DataError(f"trial {name}: the target cup {t} is not visible in the robot image")
    aff = np.asarray(trial["affordance"])
    if aff.shape != (config.input.robot_height, config.input.robot_width):
        raise DataError(f"trial {name}: affordance is {aff.shape}, the model expects "
                        f"({config.input.robot_height}, {config.input.robot_width})")


def load_trials(data_dir: str | Path, config: IENConfig, *, target_sigma_px: float = 5.0,
                hand_mask_source: str = "extractor", keep_robot_images: bool = False,
                max_frames: int | None = None) -> list[Trial]:
    """Load and validate every trial of ``data_dir`` for the model ``config``."""
    from sim.recording import load_trial

    if hand_mask_source not in HAND_MASK_SOURCES:
        raise ValueError(f"hand_mask_source must be one of {HAND_MASK_SOURCES}")
    extract = _extractor() if (config.input.modality == "rgb-hand"
                               and hand_mask_source == "extractor") else None
    trials = []
    for path in trial_files(data_dir):
        try:
            raw = load_trial(path)
        except Exception as e:  # the loader's own validation error, re-raised with the file
            raise DataError(f"cannot load trial {path}: {e}") from e
        validate_trial(raw, config, path.name)
        key = "hand_depth_mm" if config.input.modality == "depth" else "hand_rgb"
        hand = np.asarray(raw[key])
        if max_frames is not None:
            hand = hand[:max_frames]
        mask = None
        if config.input.modality == "rgb-hand":
            if extract is not None:
                mask = np.stack([np.asarray(extract(f), dtype=bool) for f in hand])
            else:
                if "hand_mask" not in raw:
                    raise DataError(f"trial {path.name} lacks hand_mask")
                mask = np.asarray(raw["hand_mask"], dtype=bool)[: len(hand)]
        boxes = np.asarray(raw["cup_bboxes_px"]).astype(np.int64)
        aff = np.asarray(raw["affordance"])
        target_index = int(raw["target_index"])
        try:
            scene = scene_inputs(aff, boxes, config)
        except ValueError as e:
            raise DataError(f"trial {path.name}: {e}") from e
        target = torch.from_numpy(gaussian_target(boxes[target_index], config, target_sigma_px))
        style = raw.get("user_style", {})
        trials.append(Trial(
            name=path.name, hand=hand, hand_mask=mask, affordance=aff,
            cup_instance=np.asarray(raw["cup_instance"]) if "cup_instance" in raw else None,
            cup_bboxes_px=boxes,
            target_index=target_index, grasp_type=str(raw.get("grasp_type", "")),
            user_style=dict(style) if isinstance(style, dict) else {},
            robot_rgb=np.asarray(raw["robot_rgb"]) if keep_robot_images and "robot_rgb" in raw
            else None,
            robot_depth_mm=np.asarray(raw["robot_depth_mm"])
            if keep_robot_images and "robot_depth_mm" in raw else None,
            scene=scene, target=target))
    return trials


def learned_scene(trial: Trial, aff_net, config: IENConfig) -> dict | None:
    """The AffordanceNet's labels, instances and boxes for a trial's robot view, with its
    cups renumbered to the ground-truth cup rows (greedy IoU >= 0.5, the evaluation's
    matching rule; a cup it missed gets a -1 box row, a box that is no real cup is dropped
    from the instances but its labels stay in the label image, as the IEN sees them at run
    time). None when the network misses the target cup (such a trial has no run-time
    declaration to learn from)."""
    from intent.affordance_net import assign_to_cups

    if trial.robot_rgb is None:
        raise DataError(f"trial {trial.name} has no robot_rgb for the learned affordances")
    depth_m = None
    if bool(getattr(getattr(aff_net, "config", None), "use_depth", False)):
        if trial.robot_depth_mm is None:
            raise DataError(f"trial {trial.name} has no robot_depth_mm for the affordance net")
        depth_m = trial.robot_depth_mm.astype(np.float32) / 1000.0
    pred = aff_net.predict(trial.robot_rgb, depth_m)
    boxes_pred = np.asarray(pred["cup_bboxes_px"], np.int64).reshape(-1, 4)
    to_gt = assign_to_cups(boxes_pred, pred["scores"], trial.cup_bboxes_px)
    if trial.target_index not in to_gt:
        return None
    boxes = -np.ones_like(trial.cup_bboxes_px)
    instance = np.full(pred["cup_instance"].shape, -1, np.int16)
    for i, j in enumerate(to_gt):
        if j >= 0:
            boxes[j] = boxes_pred[i]
            instance[pred["cup_instance"] == i] = j
    labels = np.asarray(pred["affordance"])
    return {"affordance": labels, "cup_instance": instance, "cup_bboxes_px": boxes,
            "scene_bboxes_px": boxes_pred, "scene": scene_inputs(labels, boxes_pred, config)}


def attach_learned_scenes(trials: list[Trial], aff_net, config: IENConfig) -> int:
    """Run the AffordanceNet once per trial (loaded with ``keep_robot_images``) and keep its
    view in ``trial.learned``; the robot images are dropped afterwards. Returns how many
    trials got one."""
    n = 0
    for tr in trials:
        tr.learned = learned_scene(tr, aff_net, config)
        tr.robot_rgb = tr.robot_depth_mm = None
        n += tr.learned is not None
    return n


def trial_hand_inputs(trial: Trial, config: IENConfig, start: int = 0,
                      stop: int | None = None) -> torch.Tensor:
    """Hand frames [start, stop) of a trial as the IEN's float input (T, C, H, W)."""
    mask = None if trial.hand_mask is None else trial.hand_mask[start:stop]
    return hand_inputs(trial.hand[start:stop], config, mask)


def split_trials(trials: list[Trial], val_fraction: float, seed: int
                 ) -> tuple[list[Trial], list[Trial]]:
    """Deterministic split by trial (never by window: windows of one reach overlap)."""
    n_val = int(round(len(trials) * val_fraction))
    if val_fraction > 0 and len(trials) >= 2:
        n_val = min(max(n_val, 1), len(trials) - 1)
    else:
        n_val = 0
    order = np.random.default_rng(seed).permutation(len(trials))
    val_ids = set(order[:n_val].tolist())
    train = [t for i, t in enumerate(trials) if i not in val_ids]
    val = [t for i, t in enumerate(trials) if i in val_ids]
    return train, val
