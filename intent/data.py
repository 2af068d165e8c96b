"""IEN data: trial files -> validated trials -> 10-frame sliding windows.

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
        from sim.hand_extraction import extract_hand
    except ImportError as e:
        raise DataError("modality rgb-hand needs sim.hand_extraction.extract_hand, which "
                        f"cannot be imported: {e}") from e
    return extract_hand


def validate_trial(trial: dict, config: IENConfig, name: str) -> None:
    """Check the keys, shapes, dtypes and ranges the IEN relies on; DataError naming the
    problem otherwise."""
    need = ["cup_bboxes_px", "target_index", "affordance"]
    need.append("hand_depth_mm" if config.modality == "depth" else "hand_rgb")
    missing = [k for k in need if k not in trial]
    if missing:
        raise DataError(f"trial {name} lacks {missing}")
    key = "hand_depth_mm" if config.modality == "depth" else "hand_rgb"
    hand = np.asarray(trial[key])
    want = ((config.hand_height, config.hand_width) if config.modality == "depth"
            else (config.hand_height, config.hand_width, 3))
    dtype = np.uint16 if config.modality == "depth" else np.uint8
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
    if aff.shape != (config.robot_height, config.robot_width):
        raise DataError(f"trial {name}: affordance is {aff.shape}, the model expects "
                        f"({config.robot_height}, {config.robot_width})")


def load_trials(data_dir: str | Path, config: IENConfig, *, target_sigma_px: float = 5.0,
                hand_mask_source: str = "extractor", keep_robot_images: bool = False,
                max_frames: int | None = None) -> list[Trial]:
    """Load and validate every trial of ``data_dir`` for the model ``config``."""
    from sim.recording import load_trial

    if hand_mask_source not in HAND_MASK_SOURCES:
        raise ValueError(f"hand_mask_source must be one of {HAND_MASK_SOURCES}")
    extract = _extractor() if (config.modality == "rgb-hand"
                               and hand_mask_source == "extractor") else None
    trials = []
    for path in trial_files(data_dir):
        try:
            raw = load_trial(path)
        except Exception as e:  # the loader's own validation error, re-raised with the file
            raise DataError(f"cannot load trial {path}: {e}") from e
        validate_trial(raw, config, path.name)
        key = "hand_depth_mm" if config.modality == "depth" else "hand_rgb"
        hand = np.asarray(raw[key])
        if max_frames is not None:
            hand = hand[:max_frames]
        mask = None
        if config.modality == "rgb-hand":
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


def trial_hand_inputs(trial: Trial, config: IENConfig, start: int = 0,
                      stop: int | None = None) -> torch.Tensor:
    """Hand frames [start, stop) of a trial as the IEN's float input (T, C, H, W)."""
    mask = None if trial.hand_mask is None else trial.hand_mask[start:stop]
    return hand_inputs(trial.hand[start:stop], config, mask)


class WindowDataset:
    """All W-frame sliding windows of a list of trials (``T - W`` per trial, as in the
    paper). ``batch(ids)`` assembles (hand (B, W, C, H, W), scene (B, Cs, Hr, Wr),
    target (B, Hr, Wr)) tensors.

    Scene mixing (training only, ``mix_prob`` > 0): with 156 trials every scene is unique,
    and a network can memorise "this layout -> that cup" instead of reading the hand
    (train loss near 0, validation near chance). With probability ``mix_prob`` a window's
    scene keeps only its target cup (its pixels, from ``cup_instance``) and gets 1-2
    other cups pasted from random other trials, at their own image positions, never
    overlapping. The hand frames and the target are untouched, so the only way to find
    the target is the hand."""

    def __init__(self, trials: list[Trial], config: IENConfig, window_frames: int = 10,
                 mix_prob: float = 0.0, shift_px: int = 0, time_stretch: float = 0.0,
                 zoom: float = 0.0):
        if not trials:
            raise DataError("no trials to cut windows from")
        if time_stretch < 0:
            raise ValueError("time_stretch must be >= 0")
        if not 0 <= zoom < 1:
            raise ValueError("zoom must be in [0, 1)")
        self.zoom = zoom
        self.trials, self.config, self.window_frames = trials, config, window_frames
        self.mix_prob = mix_prob
        self.shift_px = shift_px
        self.time_stretch = time_stretch
        self.index: list[tuple[int, int]] = []
        for i, tr in enumerate(trials):
            if tr.n_frames < window_frames:
                raise DataError(f"trial {tr.name} has {tr.n_frames} frames, fewer than the "
                                f"{window_frames}-frame window")
            if mix_prob > 0 and tr.cup_instance is None:
                raise DataError(f"trial {tr.name} lacks cup_instance, needed for scene mixing")
            n = max(tr.n_frames - window_frames, 1)
            self.index += [(i, s) for s in range(n)]
        # per trial and cup: flat pixel indices and their affordance labels (for pasting)
        self._cups = [[(np.flatnonzero(tr.cup_instance == k), tr.affordance.ravel()[
            np.flatnonzero(tr.cup_instance == k)]) for k in range(len(tr.cup_bboxes_px))]
            for tr in trials] if mix_prob > 0 else []

    def __len__(self) -> int:
        return len(self.index)

    def mixed_scene(self, i: int, rng: np.random.Generator) -> torch.Tensor:
        """Trial i's target cup plus cups pasted from other trials (see the class doc)."""
        tr = self.trials[i]
        aff = np.zeros(tr.affordance.size, tr.affordance.dtype)
        occupied = np.zeros(tr.affordance.size, bool)
        t = tr.target_index
        idx, lab = self._cups[i][t]
        aff[idx], occupied[idx] = lab, True
        boxes = [tr.cup_bboxes_px[t]]
        n_other = int(rng.integers(1, 3))  # 2 or 3 cups in all, as in the recordings
        for _ in range(12):
            if len(boxes) > n_other:
                break
            j = int(rng.integers(len(self.trials)))
            k = int(rng.integers(len(self.trials[j].cup_bboxes_px)))
            box = self.trials[j].cup_bboxes_px[k]
            idx, lab = self._cups[j][k]
            if j == i or box[0] < 0 or len(idx) == 0:
                continue
            if any(_boxes_near(box, b, 2) for b in boxes) or occupied[idx].any():
                continue
            aff[idx], occupied[idx] = lab, True
            boxes.append(box)
        aff = aff.reshape(tr.affordance.shape)
        order = rng.permutation(len(boxes))
        return scene_inputs(aff, np.stack([boxes[o] for o in order]), self.config)

    def early_ids(self, max_start: int) -> np.ndarray:
        """Windows that start within the first ``max_start`` frames (near the recording start)."""
        return np.array([j for j, (_, s) in enumerate(self.index) if s < max_start], dtype=np.int64)

    def stretched_window(self, tr: Trial, start: int, rng: np.random.Generator) -> torch.Tensor:
        """A window played at a random speed: frame j is the trial at time start + rate * j
        (frames), linearly interpolated, with log(rate) uniform in +-log(1 + time_stretch).
        People reach at different speeds (movement time 1.3-2.0 s); a slow held-out user
        at frame k looks like a training user at frame rate * k. The window is moved
        earlier if it would run past the trial's end."""
        w = self.window_frames
        rate = float(np.exp(rng.uniform(-1.0, 1.0) * np.log1p(self.time_stretch)))
        span = rate * (w - 1)
        start = int(min(start, max(np.floor(tr.n_frames - 1 - span), 0)))
        stop = min(tr.n_frames, start + int(np.ceil(span)) + 1)
        frames = trial_hand_inputs(tr, self.config, start, stop)
        pos = np.minimum(rate * np.arange(w), len(frames) - 1)
        i0 = np.floor(pos).astype(np.int64)
        i1 = np.minimum(i0 + 1, len(frames) - 1)
        frac = torch.from_numpy((pos - i0).astype(np.float32))[:, None, None, None]
        return frames[i0] * (1 - frac) + frames[i1] * frac

    def batch(self, ids, seed: tuple | None = None
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``seed``: scene mixing draws come from ``default_rng([*seed, id])`` per window,
        so they do not depend on how a batch is split over processes."""
        w = self.window_frames
        hands, scenes, targets = [], [], []
        for j in ids:
            i, s = self.index[int(j)]
            tr = self.trials[i]
            rng = np.random.default_rng([*seed, int(j)]) if seed is not None else None
            if rng is not None and self.time_stretch > 0:
                hand = self.stretched_window(tr, s, rng)
            else:
                hand = trial_hand_inputs(tr, self.config, s, s + w)
            if rng is not None and self.zoom > 0:
                hand = zoom_frames(hand, float(np.exp(rng.uniform(-1, 1) * np.log1p(self.zoom))))
            if rng is not None and self.shift_px > 0:
                hand = shift_frames(hand, *rng.integers(-self.shift_px, self.shift_px + 1, 2))
            hands.append(hand)
            mix = rng is not None and self.mix_prob > 0 and rng.random() < self.mix_prob
            scenes.append(self.mixed_scene(i, rng) if mix else tr.scene)
            targets.append(tr.target)
        return torch.stack(hands), torch.stack(scenes), torch.stack(targets)


def shift_frames(hand: torch.Tensor, dx: int, dy: int) -> torch.Tensor:
    """Translate a window (T, C, H, W) by (dx, dy) pixels, edges replicated. The same
    shift for every frame: where the hand sits in the image varies between people
    (rest position, head pose), the motion since the first frame is what carries over."""
    if dx == 0 and dy == 0:
        return hand
    p = int(max(abs(dx), abs(dy)))
    h, w = hand.shape[-2:]
    padded = torch.nn.functional.pad(hand, (p, p, p, p), mode="replicate")
    return padded[..., p - dy:p - dy + h, p - dx:p - dx + w]


def zoom_frames(hand: torch.Tensor, factor: float) -> torch.Tensor:
    """Scale a window (T, C, H, W) about the image centre by ``factor`` (> 1 enlarges),
    bilinear, edges replicated; the same for every frame. Hands differ in size between
    people (hand_scale 0.9-1.1) and reach at different distances from the camera."""
    if factor == 1.0:
        return hand
    theta = torch.tensor([[1.0 / factor, 0.0, 0.0], [0.0, 1.0 / factor, 0.0]],
                         dtype=hand.dtype)[None].expand(hand.shape[0], -1, -1)
    grid = torch.nn.functional.affine_grid(theta, list(hand.shape), align_corners=False)
    return torch.nn.functional.grid_sample(hand, grid, mode="bilinear", padding_mode="border",
                                           align_corners=False)


def _boxes_near(a, b, margin: int) -> bool:
    return not (a[2] + margin < b[0] or b[2] + margin < a[0] or
                a[3] + margin < b[1] or b[3] + margin < a[1])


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
