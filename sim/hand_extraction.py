"""Hand extraction from the hand camera's RGB image alone (no ground truth, no depth).

Two honest extractors, both RGB-only at run time:

``extract_hand(rgb)`` (the default, used by the IEN's RGB mode): a small learned segmenter,
``HandSegmenter`` (five 3x3 convolutions, dilations 1-2-4-8, ~9 k parameters, input RGB plus
RGB minus its image mean), trained on ground-truth masks of *training-user* recordings by
``scripts/train_hand_segmenter.py`` and loaded from ``checkpoints/hand_segmenter``; its
probability > 0.5, then the same connected-component filter as below.

``extract_hand_skin(rgb)``, the classic skin-colour baseline with OpenCV:
1. grey-world white balance (per-channel gains toward the image mean, clipped to 0.7-1.4),
   so that lighting colour and sensor white balance move skin less;
2. skin rule in YCrCb (Cr 135-178, Cb 80-130, Y > 35) and in HSV (hue within 0-28 deg or
   >= 340 deg, saturation 0.12-0.75), both must hold;
3. morphological opening (3x3 ellipse) then closing;
4. connected components (8-connectivity); components are dropped when tiny (< 6 px at 80x60,
   scaled by image area), huge (> 35 % of the image: a wooden desk, not an arm) or spanning
   > 80 % of the width; of the rest the largest is kept, plus any other component at least
   a third its size (a hand split from its forearm by a watch-like shadow).

``iou(a, b)`` is the usual intersection over union; ``extraction_iou`` summarises a recording.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sim.checkpoint import CONFIG_NAME, WEIGHTS_NAME, CheckpointError, CheckpointFolder


def grey_world(rgb: np.ndarray) -> np.ndarray:
    x = rgb.astype(np.float32)
    mean = x.reshape(-1, 3).mean(0) + 1e-3
    gains = np.clip(mean.mean() / mean, 0.7, 1.4)
    return np.clip(x * gains, 0, 255).astype(np.uint8)


def skin_probability_mask(rgb: np.ndarray) -> np.ndarray:
    """Pixel-wise skin rule (bool), before morphology and components."""
    balanced = grey_world(rgb)
    ycrcb = cv2.cvtColor(balanced, cv2.COLOR_RGB2YCrCb)
    y, cr, cb = ycrcb[..., 0], ycrcb[..., 1], ycrcb[..., 2]
    rule_ycc = (cr >= 135) & (cr <= 178) & (cb >= 80) & (cb <= 130) & (y > 35)
    hsv = cv2.cvtColor(balanced, cv2.COLOR_RGB2HSV_FULL)  # hue 0..255 for 0..360 deg
    h = hsv[..., 0].astype(np.float32) * (360.0 / 256.0)
    s = hsv[..., 1].astype(np.float32) / 255.0
    rule_hsv = ((h <= 28) | (h >= 340)) & (s >= 0.12) & (s <= 0.75)
    return rule_ycc & rule_hsv


def _check_rgb(rgb: np.ndarray) -> None:
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"hand extraction needs an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")


def extract_hand_skin(rgb: np.ndarray) -> np.ndarray:
    """Skin-colour baseline: boolean hand mask (H, W) from an RGB uint8 image (H, W, 3)."""
    _check_rgb(rgb)
    raw = skin_probability_mask(rgb).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    m = cv2.morphologyEx(raw, cv2.MORPH_OPEN, kernel)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, kernel)
    return keep_hand_components(m)


def keep_hand_components(m: np.ndarray) -> np.ndarray:
    """Connected-component filter shared by both extractors (see module doc)."""
    H, W = m.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    min_area = max(3, int(round(6 * H * W / 4800)))
    keep = []
    for k in range(1, n):
        area, width = stats[k, cv2.CC_STAT_AREA], stats[k, cv2.CC_STAT_WIDTH]
        if area < min_area or area > 0.35 * H * W or width > 0.8 * W:
            continue
        keep.append((area, k))
    if not keep:
        return np.zeros((H, W), bool)
    keep.sort(reverse=True)
    largest = keep[0][0]
    ids = [k for area, k in keep if area >= largest / 3]
    return np.isin(labels, ids)


# ----------------------------------------------------------------------------- learned segmenter
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "hand_segmenter"


@dataclass
class HandSegmenterConfig:
    channels: int = 16
    dilations: tuple[int, ...] = (1, 2, 4, 8)

    def to_dict(self) -> dict:
        return {"channels": self.channels, "dilations": list(self.dilations)}

    @staticmethod
    def from_dict(d: dict) -> HandSegmenterConfig:
        unknown = set(d) - {"channels", "dilations"}
        if unknown:
            raise ValueError(f"unknown hand segmenter config fields {sorted(unknown)}")
        return HandSegmenterConfig(channels=int(d["channels"]), dilations=tuple(int(v) for v in d["dilations"]))


def _torch():
    import torch

    return torch


def build_segmenter(config: HandSegmenterConfig):
    torch = _torch()
    nn = torch.nn

    class HandSegmenter(nn.Module):
        """Per-pixel hand logit from RGB (B, 3, H, W) float in [0, 1]."""

        def __init__(self, cfg: HandSegmenterConfig):
            super().__init__()
            self.config = cfg
            layers, c_in = [], 6
            for d in cfg.dilations:
                layers += [nn.Conv2d(c_in, cfg.channels, 3, padding=d, dilation=d), nn.BatchNorm2d(cfg.channels), nn.ReLU()]
                c_in = cfg.channels
            layers.append(nn.Conv2d(c_in, 1, 1))
            self.net = nn.Sequential(*layers)

        def forward(self, rgb):
            centred = rgb - rgb.mean(dim=(2, 3), keepdim=True)
            return self.net(torch.cat([rgb - 0.5, centred], 1))[:, 0]

        def save_pretrained(self, directory, metadata: dict | None = None) -> None:
            from safetensors.torch import save_file

            directory = Path(directory)
            directory.mkdir(parents=True, exist_ok=True)
            (directory / CONFIG_NAME).write_text(json.dumps(self.config.to_dict(), indent=2) + "\n")
            meta = {"model_type": "hand_segmenter", **{str(k): str(v) for k, v in (metadata or {}).items()}}
            save_file({k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()},
                      str(directory / WEIGHTS_NAME), metadata=meta)

    return HandSegmenter(config)


def load_segmenter(directory: str | Path = DEFAULT_CHECKPOINT):
    """``HandSegmenter`` from ``directory`` (config.json + model.safetensors), eval mode;
    ``sim.checkpoint.CheckpointError`` (``CheckpointNotFound`` when it is not there) otherwise."""
    folder = CheckpointFolder("hand segmenter checkpoint", Path(directory),
                              hint=" (train one with scripts/train_hand_segmenter.py)")
    folder.check_files()
    try:
        cfg = HandSegmenterConfig.from_dict(folder.read_config())
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise folder.fail(f"bad hand segmenter config in {CONFIG_NAME} ({exc})") from None
    model = build_segmenter(cfg)
    folder.load_weights(model)
    return model.eval()


class HandExtractor:
    """The learned extractor with its segmenter loaded once: ``extractor(rgb) -> mask`` for one
    (H, W, 3) uint8 image, ``extractor.frames(rgb_frames) -> masks`` for a (T, H, W, 3) sequence,
    batched. Make one where many images are extracted (loading takes a few ms)."""

    def __init__(self, checkpoint: str | Path = DEFAULT_CHECKPOINT):
        self.model = load_segmenter(checkpoint)

    def probability(self, rgb_frames: np.ndarray) -> np.ndarray:
        """Per-pixel hand probability for (T, H, W, 3) or (H, W, 3) uint8 frames."""
        torch = _torch()
        x = np.asarray(rgb_frames)
        single = x.ndim == 3
        if single:
            x = x[None]
        with torch.no_grad():
            t = torch.from_numpy(np.ascontiguousarray(x)).permute(0, 3, 1, 2).float() / 255.0
            prob = torch.sigmoid(self.model(t)).numpy()
        return prob[0] if single else prob

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        _check_rgb(rgb)
        return keep_hand_components(self.probability(rgb) > 0.5)

    def frames(self, rgb_frames: np.ndarray) -> np.ndarray:
        return np.stack([keep_hand_components(p > 0.5) for p in self.probability(rgb_frames)])


def hand_probability(rgb_frames: np.ndarray, checkpoint: str | Path = DEFAULT_CHECKPOINT) -> np.ndarray:
    """Learned per-pixel hand probability for (T, H, W, 3) or (H, W, 3) uint8 frames."""
    return HandExtractor(checkpoint).probability(rgb_frames)


def extract_hand(rgb: np.ndarray, checkpoint: str | Path = DEFAULT_CHECKPOINT) -> np.ndarray:
    """Boolean hand mask (H, W) from an RGB uint8 image (H, W, 3), learned segmenter (loaded for
    this call: for many images, make one :class:`HandExtractor`)."""
    _check_rgb(rgb)
    return HandExtractor(checkpoint)(rgb)


def extract_hands(rgb_frames: np.ndarray, checkpoint: str | Path = DEFAULT_CHECKPOINT) -> np.ndarray:
    """``extract_hand`` for a (T, H, W, 3) sequence, batched."""
    return HandExtractor(checkpoint).frames(rgb_frames)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.astype(bool), b.astype(bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def extraction_iou(hand_rgb: np.ndarray, hand_mask: np.ndarray, method: str = "learned") -> np.ndarray:
    """Per-frame IoU of an extractor ("learned" or "skin") against the ground-truth mask, (T,)."""
    pred = extract_hands(hand_rgb) if method == "learned" else np.stack([extract_hand_skin(f) for f in hand_rgb])
    return np.array([iou(pred[i], hand_mask[i]) for i in range(len(hand_rgb))])
