"""AffordanceNet-style affordance extraction for the robot head camera.

Kojima & Miura use AffordanceNet (Do et al., ICRA 2018), a Mask R-CNN-style detector with
an affordance-mask branch, modified to a single object class "cup" and the affordances
contain / wrap-grasp / handle-grasp / background. That network is far too heavy for a
CPU-only, real-time robot loop, so this module implements a single-shot, bottom-up
equivalent in the style of Panoptic-DeepLab (Cheng et al., CVPR 2020):

* a small U-Net-like encoder-decoder (stride-16 encoder, decoder back to 1/2 resolution,
  plus a thin full-resolution branch so that the 1-3 px wide handles keep their edges);
* a **semantic head**: per-pixel logits over the 4 affordance classes at full resolution
  (background, contain, wrap-grasp, handle-grasp);
* an **instance head** at 1/2 resolution: a cup-centre heatmap (CenterNet focal loss on a
  Gaussian at each cup's visible centre of mass) and a per-pixel 2-D offset from every cup
  pixel to the centre of the cup it belongs to.

Grouping: peaks of the heatmap (max-pool NMS + threshold) are the cups; every pixel with a
non-background affordance votes for ``pixel + offset`` and joins the nearest peak. Two
cups that touch or overlap in the image have two distinct centres, and each pixel's offset
points at its own cup's centre, so the shared border separates them -- the property the
issue asks for -- without any RoI pooling, anchors, or per-instance mask heads. A cup's
box is the extent of its grouped pixels (the ground truth boxes are the extents of the
visible cup pixels). Everything is fully convolutional, one forward pass, a few numpy
operations afterwards: a few milliseconds per 160x120 frame on one CPU core.

Input: RGB, optionally with metric depth as a 4th channel (``use_depth``). Labels follow
``sim.labels``: 0 background, 1 contain, 2 wrap-grasp, 3 handle-grasp; ``cup_instance`` is
-1 where there is no cup.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import save_file

from sim.checkpoint import CONFIG_NAME, WEIGHTS_NAME, CheckpointFolder, CheckpointNotFound
from sim.labels import AFFORDANCE_NAMES

MODEL_TYPE = "teleop-intent/affordance-net"
N_CLASSES = len(AFFORDANCE_NAMES)  # background, contain, wrap-grasp, handle-grasp
# The shipped, trained network (run-time default): <repo>/checkpoints/affordance
DEFAULT_CHECKPOINT = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "affordance"


@dataclass
class AffordanceNetConfig:
    """Architecture and post-processing settings (saved as config.json)."""

    model_type: str = MODEL_TYPE
    image_height: int = 120
    image_width: int = 160
    use_depth: bool = True  # 4th input channel: depth_m (the TIAGo head camera is RGB-D)
    encoder_widths: list[int] = field(default_factory=lambda: [16, 32, 64, 96])
    decoder_width: int = 24
    full_res_width: int = 8
    depth_scale_m: float = 1.0  # depth channel = (depth_m - depth_offset_m) / depth_scale_m
    depth_offset_m: float = 1.2
    offset_scale_px: float = 10.0  # offsets are regressed in units of this many pixels
    center_threshold: float = 0.3  # minimum heatmap peak to be a cup
    center_nms_px: int = 5  # max-pool window (half-resolution pixels) for peak finding
    max_cups: int = 8
    min_cup_pixels: int = 6  # smaller groups are dropped (noise, not a cup)
    max_vote_distance_px: float = 20.0  # pixels voting farther than this from any centre stay unassigned
    # predict() under bfloat16 autocast: "auto" = where the CPU has native bf16 (AVX512-BF16 /
    # AMX: ~2x faster, same metrics, see docs/results.md), "on", or "off" (float32)
    bf16_inference: str = "auto"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> AffordanceNetConfig:
        if not isinstance(data, dict):
            raise ValueError("affordance config must be a JSON object")
        if data.get("model_type") != MODEL_TYPE:
            raise ValueError(
                f"not an affordance-net checkpoint: model_type is {data.get('model_type')!r}, "
                f"expected {MODEL_TYPE!r}"
            )
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown fields in affordance config: {unknown}")
        config = cls(**data)
        config.validate()
        return config

    def validate(self) -> None:
        if len(self.encoder_widths) != 4 or any(int(w) <= 0 for w in self.encoder_widths):
            raise ValueError(f"encoder_widths must be 4 positive ints, got {self.encoder_widths}")
        for name in ("image_height", "image_width", "decoder_width", "full_res_width",
                     "center_nms_px", "max_cups"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.image_height % 2 or self.image_width % 2:
            raise ValueError("image_height and image_width must be even")
        if not 0.0 < self.center_threshold < 1.0:
            raise ValueError(f"center_threshold must be in (0, 1), got {self.center_threshold}")
        if self.center_nms_px % 2 != 1:
            raise ValueError(f"center_nms_px must be odd, got {self.center_nms_px}")
        if self.bf16_inference not in ("auto", "on", "off"):
            raise ValueError(f"bf16_inference must be 'auto', 'on' or 'off', got {self.bf16_inference!r}")


def cpu_has_native_bf16() -> bool:
    """AVX512-BF16 or AMX: oneDNN runs bfloat16 convolutions natively (else it emulates, slowly)."""
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def _conv_bn(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def _up_to(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


class AffordanceNet(nn.Module):
    """Semantic affordance segmentation + centre/offset cup instances (see module doc)."""

    def __init__(self, config: AffordanceNetConfig | None = None):
        super().__init__()
        self.config = config = config or AffordanceNetConfig()
        config.validate()
        w1, w2, w3, w4 = (int(w) for w in config.encoder_widths)
        d, fr = int(config.decoder_width), int(config.full_res_width)
        c_in = 4 if config.use_depth else 3
        self.enc1 = nn.Sequential(_conv_bn(c_in, w1, 2), _conv_bn(w1, w1))  # 1/2
        self.enc2 = nn.Sequential(_conv_bn(w1, w2, 2), _conv_bn(w2, w2))  # 1/4
        self.enc3 = nn.Sequential(_conv_bn(w2, w3, 2), _conv_bn(w3, w3))  # 1/8
        self.enc4 = nn.Sequential(_conv_bn(w3, w4, 2), _conv_bn(w4, w4, dilation=2))  # 1/16
        self.dec3 = _conv_bn(w4 + w3, w3)
        self.dec2 = _conv_bn(w3 + w2, w2)
        self.dec1 = _conv_bn(w2 + w1, d)
        self.full_res = _conv_bn(c_in, fr)
        self.sem_half = nn.Conv2d(d, 12, 1)
        self.sem_full = nn.Conv2d(12 + fr, N_CLASSES, 3, padding=1)
        self.inst_feat = _conv_bn(d, 16)
        self.center_head = nn.Conv2d(16, 1, 1)
        self.offset_head = nn.Conv2d(16, 2, 1)
        # CenterNet initialisation: the heatmap starts near 0.01 everywhere.
        nn.init.constant_(self.center_head.bias, -4.6)
        self.register_buffer("rgb_mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))
        self.register_buffer("rgb_std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))
        # channels-last is ~1.5x faster for these small convolutions on x86 CPUs (oneDNN)
        self.to(memory_format=torch.channels_last)

    # ----------------------------------------------------------------------------- tensors
    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """x: (B, 3 or 4, H, W) float from `make_input`. Returns raw head outputs:
        semantic_logits (B,4,H,W), center_logits (B,1,H/2,W/2), offsets (B,2,H/2,W/2) in
        units of `offset_scale_px` full-resolution pixels, (dx, dy)."""
        x = x.contiguous(memory_format=torch.channels_last)
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        e4 = self.enc4(e3)
        d3 = self.dec3(torch.cat([_up_to(e4, e3), e3], 1))
        d2 = self.dec2(torch.cat([_up_to(d3, e2), e2], 1))
        d1 = self.dec1(torch.cat([_up_to(d2, e1), e1], 1))
        sem = _up_to(self.sem_half(d1), x)
        sem = self.sem_full(torch.cat([sem, self.full_res(x)], 1))
        inst = self.inst_feat(d1)
        return {
            "semantic_logits": sem,
            "center_logits": self.center_head(inst),
            "offsets": self.offset_head(inst),
        }

    def make_input(self, rgb: np.ndarray, depth_m: np.ndarray | None = None) -> torch.Tensor:
        """Validate one frame (or a batch (B,H,W,3)) and build the network input tensor."""
        rgb, depth_m = validate_frame(rgb, depth_m, self.config)
        return frames_to_tensor(rgb, depth_m, self.config, self.rgb_mean, self.rgb_std)

    # ----------------------------------------------------------------------------- numpy API
    def uses_bf16(self) -> bool:
        mode = self.config.bf16_inference
        return mode == "on" or (mode == "auto" and cpu_has_native_bf16())

    @torch.inference_mode()
    def predict(self, rgb: np.ndarray, depth_m: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """One robot-camera frame -> affordance (H,W) uint8, cup_instance (H,W) int16 (-1 =
        none), cup_bboxes_px (N,4) int32 [x0,y0,x1,y1] inclusive, scores (N,) float32.

        Raises ValueError for a frame of the wrong size, dtype or channel count, a
        non-finite depth, or an empty / all-black image."""
        was_training = self.training
        self.eval()
        try:
            x = self.make_input(rgb, depth_m)
            if x.shape[0] != 1:
                raise ValueError("predict takes one frame (H,W,3); call it once per frame")
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.uses_bf16()):
                out = self(x)
        finally:
            self.train(was_training)
        return decode_outputs(
            out["semantic_logits"][0].float().argmax(0).numpy().astype(np.uint8),
            torch.sigmoid(out["center_logits"][0, 0].float()).numpy(),
            out["offsets"][0].float().numpy() * self.config.offset_scale_px,
            self.config,
        )

    # ----------------------------------------------------------------------------- files
    def save_pretrained(self, directory: str | pathlib.Path, metadata: dict | None = None) -> None:
        directory = pathlib.Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / CONFIG_NAME).write_text(json.dumps(self.config.to_dict(), indent=2) + "\n")
        tensors = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        meta = {"model_type": MODEL_TYPE}
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        save_file(tensors, str(directory / WEIGHTS_NAME), metadata=meta)

    @classmethod
    def from_pretrained(cls, directory: str | pathlib.Path) -> AffordanceNet:
        """The network in ``directory``; CheckpointError (sim.checkpoint) for anything wrong with it."""
        folder = CheckpointFolder("affordance checkpoint", pathlib.Path(directory))
        folder.check_files()
        data = folder.read_config()
        try:
            config = AffordanceNetConfig.from_dict(data)
        except (TypeError, ValueError) as exc:
            raise folder.fail(f"bad affordance config in {CONFIG_NAME}: {exc}") from None
        model = cls(config)
        folder.load_weights(model)
        model.eval()
        return model


def load_default() -> AffordanceNet:
    """The shipped checkpoint (``checkpoints/affordance``), with a clear error if absent."""
    if not (DEFAULT_CHECKPOINT / WEIGHTS_NAME).is_file():
        raise CheckpointNotFound(
            f"affordance checkpoint {DEFAULT_CHECKPOINT}: no trained affordance network there; train one with "
            "`python -m intent.train_affordance --scenes 2000 --seed 0 --out checkpoints/affordance`"
        )
    return AffordanceNet.from_pretrained(DEFAULT_CHECKPOINT)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU between inclusive pixel boxes a (N,4) and b (M,4) -> (N, M)."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    ix0 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy0 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix1 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(ix1 - ix0 + 1, 0, None) * np.clip(iy1 - iy0 + 1, 0, None)
    area_a = (a[:, 2] - a[:, 0] + 1) * (a[:, 3] - a[:, 1] + 1)
    area_b = (b[:, 2] - b[:, 0] + 1) * (b[:, 3] - b[:, 1] + 1)
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def assign_to_cups(pred_boxes: np.ndarray, scores: np.ndarray, cup_bboxes_px: np.ndarray,
                   iou_threshold: float = 0.5) -> np.ndarray:
    """For evaluation against simulator ground truth: the cup index (row of the true
    ``cup_bboxes_px``, -1 rows = unseen) each predicted box stands for, -1 if none.
    Greedy one-to-one by score at IoU >= threshold (the box precision/recall rule)."""
    pred = np.asarray(pred_boxes, np.float64).reshape(-1, 4)
    gt = np.asarray(cup_bboxes_px, np.float64).reshape(-1, 4)
    out = np.full(len(pred), -1, np.int64)
    if len(pred) == 0 or len(gt) == 0:
        return out
    iou = box_iou(pred, gt)
    iou[:, gt[:, 0] < 0] = -1.0
    used = np.zeros(len(gt), bool)
    for i in np.argsort(-np.asarray(scores, np.float64).reshape(-1), kind="stable"):
        row = np.where(used, -1.0, iou[i])
        j = int(row.argmax())
        if row[j] >= iou_threshold:
            used[j] = True
            out[i] = j
    return out


# --------------------------------------------------------------------------------- inputs
def validate_frame(
    rgb: np.ndarray, depth_m: np.ndarray | None, config: AffordanceNetConfig
) -> tuple[np.ndarray, np.ndarray | None]:
    """Check a frame (H,W,3) or batch (B,H,W,3) against the config; clear errors otherwise."""
    h, w = config.image_height, config.image_width
    if not isinstance(rgb, np.ndarray):
        raise TypeError(f"rgb must be a numpy array, got {type(rgb).__name__}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (0..255), got dtype {rgb.dtype}")
    if rgb.ndim not in (3, 4) or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must have shape (H, W, 3) with 3 colour channels, got {rgb.shape}")
    if rgb.shape[-3:-1] != (h, w):
        raise ValueError(
            f"rgb is {rgb.shape[-2]}x{rgb.shape[-3]} (WxH) but this network expects {w}x{h}"
        )
    if rgb.size == 0:
        raise ValueError("rgb is empty")
    flat = rgb.reshape(-1, h * w * 3)
    if (flat.max(axis=1) == 0).any():
        raise ValueError("rgb is all black (no image: camera not rendering or frame not filled)")
    if (flat.min(axis=1) == flat.max(axis=1)).any():
        raise ValueError("rgb is a single flat colour (empty image): nothing can be detected")
    if config.use_depth:
        if depth_m is None:
            raise ValueError("this affordance network uses depth: pass depth_m (H, W) float metres")
    if depth_m is not None:
        if not isinstance(depth_m, np.ndarray):
            raise TypeError(f"depth_m must be a numpy array, got {type(depth_m).__name__}")
        if depth_m.dtype not in (np.float32, np.float64):
            raise ValueError(
                f"depth_m must be float metres, got dtype {depth_m.dtype} (convert depth_mm / 1000)"
            )
        if depth_m.shape != rgb.shape[:-1]:
            raise ValueError(f"depth_m shape {depth_m.shape} does not match rgb {rgb.shape[:-1]}")
        if not np.isfinite(depth_m).all():
            raise ValueError("depth_m contains NaN or Inf (use 0 for invalid pixels)")
        if (depth_m < 0).any():
            raise ValueError("depth_m contains negative depths")
    return rgb, depth_m


def frames_to_tensor(
    rgb: np.ndarray,
    depth_m: np.ndarray | None,
    config: AffordanceNetConfig,
    rgb_mean: torch.Tensor,
    rgb_std: torch.Tensor,
) -> torch.Tensor:
    """uint8 (B?,H,W,3) [+ depth (B?,H,W)] -> float (B,C,H,W) network input (no validation)."""
    x = torch.from_numpy(np.ascontiguousarray(rgb))
    if x.ndim == 3:
        x = x[None]
    x = x.permute(0, 3, 1, 2).float().div_(255.0)
    x = (x - rgb_mean) / rgb_std
    if config.use_depth:
        d = torch.from_numpy(np.asarray(depth_m, dtype=np.float32))
        if d.ndim == 2:
            d = d[None]
        valid = d > 0
        d = torch.where(valid, (d - config.depth_offset_m) / config.depth_scale_m, torch.zeros_like(d))
        x = torch.cat([x, d[:, None]], 1)
    return x.contiguous()


# --------------------------------------------------------------------------------- targets
def instance_targets(
    cup_instance: np.ndarray, config: AffordanceNetConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground truth for the instance head from a full-resolution cup_instance map.

    Returns, at half resolution (H/2, W/2): the centre heatmap (float32, a Gaussian of
    sigma ~ cup size / 6 at each cup's visible centre of mass, max over cups), the offset
    targets (2, H/2, W/2) float32 in full-resolution pixels (dx, dy) from each pixel to its
    cup's centre, and the offset weight mask (H/2, W/2) float32 (1 on cup pixels)."""
    h2, w2 = cup_instance.shape[0] // 2, cup_instance.shape[1] // 2
    heat = np.zeros((h2, w2), np.float32)
    offsets = np.zeros((2, h2, w2), np.float32)
    weight = np.zeros((h2, w2), np.float32)
    # half-res pixel centres expressed in full-res pixel coordinates
    ys = np.arange(h2, dtype=np.float32) * 2 + 0.5
    xs = np.arange(w2, dtype=np.float32) * 2 + 0.5
    inst_half = cup_instance[::2, ::2]  # nearest sample of the full-res map at pixel (2i, 2j)
    for k in np.unique(cup_instance):
        if k < 0:
            continue
        yy, xx = np.nonzero(cup_instance == k)
        if len(yy) == 0:
            continue
        cy, cx = float(yy.mean()), float(xx.mean())
        size = math.sqrt(len(yy))
        sigma = max(1.0, size / 6.0)  # full-res px
        g = np.exp(-((xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2) / (2 * sigma**2))
        # exact 1.0 at the half-res cell containing the centre (CenterNet focal-loss positives)
        g[min(int(cy // 2), h2 - 1), min(int(cx // 2), w2 - 1)] = 1.0
        np.maximum(heat, g.astype(np.float32), out=heat)
        m = inst_half == k
        gy, gx = np.nonzero(m)
        offsets[0, gy, gx] = cx - (gx * 2.0)
        offsets[1, gy, gx] = cy - (gy * 2.0)
        weight[m] = 1.0
    return heat, offsets, weight


# --------------------------------------------------------------------------------- decoding
def find_centers(center_prob: np.ndarray, config: AffordanceNetConfig) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of a half-resolution heatmap: (K,2) full-res (x, y) and (K,) scores, best first.

    Max-pool NMS, then a greedy pass that drops a peak inside the NMS window of a better one:
    plateaus (equal neighbouring values, common with bfloat16 outputs) give one cup, not two."""
    k = config.center_nms_px
    prob = np.ascontiguousarray(center_prob, dtype=np.float32)
    pooled = F.max_pool2d(torch.from_numpy(prob)[None, None], k, stride=1, padding=k // 2)[0, 0].numpy()
    py, px = np.nonzero((prob >= pooled) & (prob >= config.center_threshold))
    scores = prob[py, px]
    kept: list[int] = []
    for i in np.argsort(-scores, kind="stable"):
        if all(max(abs(int(py[i]) - int(py[j])), abs(int(px[i]) - int(px[j]))) > k // 2 for j in kept):
            kept.append(int(i))
        if len(kept) == config.max_cups:
            break
    idx = np.asarray(kept, np.int64)
    # half-res cell (i, j) covers full-res pixels 2i..2i+1: its centre is 2i + 0.5
    centers = np.stack([px[idx] * 2.0 + 0.5, py[idx] * 2.0 + 0.5], 1).astype(np.float32)
    return centers.reshape(-1, 2), scores[idx].astype(np.float32)


def decode_outputs(
    affordance: np.ndarray,
    center_prob: np.ndarray,
    offsets_px: np.ndarray,
    config: AffordanceNetConfig,
) -> dict[str, np.ndarray]:
    """Group cup pixels into instances (Panoptic-DeepLab style) and box them.

    affordance (H,W) uint8 labels; center_prob (H/2,W/2) in [0,1]; offsets_px (2,H/2,W/2)
    full-resolution pixel offsets (dx, dy) from each pixel to its cup centre."""
    h, w = affordance.shape
    centers, scores = find_centers(center_prob, config)
    cup_instance = np.full((h, w), -1, np.int16)
    fy, fx = np.nonzero(affordance > 0)
    boxes, kept_scores = [], []
    if len(centers) and len(fy):
        # offsets of full-res pixel (y, x) are read from its half-res cell (y//2, x//2)
        off = offsets_px[:, fy // 2, fx // 2]
        vote = np.stack([fx + off[0], fy + off[1]], 1)  # (P, 2)
        dist = np.linalg.norm(vote[:, None, :] - centers[None, :, :], axis=2)  # (P, K)
        owner = dist.argmin(1)
        ok = dist[np.arange(len(owner)), owner] <= config.max_vote_distance_px
        labels = np.full(len(fy), -1, np.int64)
        n = 0
        for k in range(len(centers)):
            sel = ok & (owner == k)
            if sel.sum() < config.min_cup_pixels:
                continue
            labels[sel] = n
            ys, xs = fy[sel], fx[sel]
            boxes.append([xs.min(), ys.min(), xs.max(), ys.max()])
            kept_scores.append(scores[k])
            n += 1
        cup_instance[fy, fx] = labels.astype(np.int16)
    return {
        "affordance": affordance.astype(np.uint8),
        "cup_instance": cup_instance,
        "cup_bboxes_px": np.asarray(boxes, np.int32).reshape(-1, 4),
        "scores": np.asarray(kept_scores, np.float32).reshape(-1),
    }


# --------------------------------------------------------------------------------- losses
def center_focal_loss(logits: torch.Tensor, heat: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet penalty-reduced focal loss; `heat` is the Gaussian target (B,1,h,w)."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = heat.ge(1.0).float()
    neg_w = (1 - heat).pow(beta)
    pos_loss = -(torch.log(p) * (1 - p).pow(alpha) * pos).sum()
    neg_loss = -(torch.log(1 - p) * p.pow(alpha) * neg_w * (1 - pos)).sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1.0)


def semantic_loss(logits: torch.Tensor, target: torch.Tensor, class_weights: torch.Tensor) -> torch.Tensor:
    """Weighted cross-entropy + soft Dice over the three affordance classes (the Dice term
    keeps the thin, rare handle class from being swamped by the background)."""
    ce = F.cross_entropy(logits, target, weight=class_weights)
    prob = logits.softmax(1)[:, 1:]
    onehot = F.one_hot(target, N_CLASSES).permute(0, 3, 1, 2)[:, 1:].float()
    inter = (prob * onehot).sum((0, 2, 3))
    denom = prob.sum((0, 2, 3)) + onehot.sum((0, 2, 3))
    dice = 1 - (2 * inter + 1.0) / (denom + 1.0)
    return ce + dice.mean()


def affordance_loss(
    out: dict[str, torch.Tensor],
    batch: dict[str, torch.Tensor],
    config: AffordanceNetConfig,
    class_weights: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Total training loss and its parts. batch: affordance (B,H,W) long, center_heat
    (B,1,h,w), offsets_px (B,2,h,w), offset_weight (B,1,h,w)."""
    sem = semantic_loss(out["semantic_logits"], batch["affordance"], class_weights)
    ctr = center_focal_loss(out["center_logits"], batch["center_heat"])
    wgt = batch["offset_weight"]
    off = (F.smooth_l1_loss(out["offsets"], batch["offsets_px"] / config.offset_scale_px, reduction="none")
           * wgt).sum() / wgt.sum().clamp(min=1.0) / 2
    total = sem + ctr + off
    return {"loss": total, "semantic": sem, "center": ctr, "offset": off}
