"""Intention Estimation Network (IEN) of Kojima & Miura.

A ConvLSTM integrates the stream of hand images (depth, RGB, or RGB with the hand
extracted); its state is concatenated with the scene input (4 affordance masks + 1
bounding-box mask for ``ao``, the bounding-box mask alone for ``o``) and decoded by a
small U-Net into a heatmap over the robot image that is normalised (softmax over
pixels) to sum to 1. The heatmap mass inside each cup box, normalised over cups, is
that cup's probability of being the user's target.

U-Net variant (why it differs from a plain U-Net): the hand camera and the robot camera
are different views, so a hand pixel says nothing about the robot pixel at the same
(x, y). Besides the paper's spatial concatenation (the ConvLSTM state resized to the
scene grid), a pooled summary of the ConvLSTM state is broadcast to every pixel at the
input and at the bottleneck, and two coordinate channels tell the decoder where in the
robot image each pixel is. GroupNorm rather than BatchNorm so that batch-1 streaming,
training batches and data-parallel training all compute the same function.

Model files are ``config.json`` + ``model.safetensors``; nothing is ever unpickled.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import nn

from sim.checkpoint import CONFIG_NAME, WEIGHTS_NAME, CheckpointError, CheckpointFolder
from sim.config_groups import SETTING, from_settings, settings, settings_of

MODALITIES = ("depth", "rgb", "rgb-hand")
SCENES = ("ao", "o")
N_AFFORDANCE_CLASSES = 4  # 0 background, 1 contain, 2 wrap-grasp, 3 handle-grasp
MODEL_TYPE = "teleop-intent/ien"


@dataclass
class InputConfig:
    """What the IEN is fed: the hand camera's frames and the robot camera's scene masks."""

    modality: str = field(default="depth", metadata={
        "help": "hand image input: depth | rgb | rgb-hand (paper's three cases)"})
    scene: str = field(default="ao", metadata={
        "help": "scene input: ao = 4 affordance masks + bbox mask, o = bbox mask only"})
    hand_height: int = field(
        default=60, metadata={"help": "hand camera rows (D435 geometry / 8); frames are checked"}
    )
    hand_width: int = field(default=80, metadata={"help": "hand camera columns"})
    robot_height: int = field(
        default=120, metadata={"help": "robot camera rows; scene masks and heatmap live here"}
    )
    robot_width: int = field(default=160, metadata={"help": "robot camera columns"})
    max_depth_mm: float = field(
        default=650.0,
        metadata={"help": "depth at and beyond this is background (the desk is ~520 mm away)"},
    )
    depth_near_mm: float = field(
        default=250.0,
        metadata={"help": "nearest hand depth; nearness = clip((max - d) / (max - near), 0, 1)"},
    )


@dataclass
class EncoderConfig:
    """The hand stream's encoder: a per-frame stem, the ConvLSTM, and what of its state reaches
    the U-Net (a pooled summary and a few spatial channels)."""

    stem_channels: tuple = field(
        default=(8, 16, 16),
        metadata={"help": "per-frame stem: one stride-2 conv per entry (80x60 -> 10x8 grid)"},
    )
    lstm_hidden: int = field(
        default=16, metadata={"help": "ConvLSTM hidden channels: small enough for 2 CPU cores"}
    )
    lstm_kernel: int = field(default=3, metadata={"help": "ConvLSTM gate kernel size"})
    motion_channels: bool = field(
        default=True,
        metadata={"help": "also feed frame - first frame: the early reach moves the hand < 3 px"},
    )
    hand_summary: int = field(
        default=32,
        metadata={"help": "pooled hand vector that modulates (FiLM) the U-Net: the views differ"},
    )
    summary_pool: tuple = field(
        default=(3, 4),
        metadata={"help": "grid the ConvLSTM state is pooled to before the summary layer"},
    )
    hand_spatial: int = field(
        default=4,
        metadata={"help": "channels of the ConvLSTM state concatenated with the scene (paper)"},
    )

    def __post_init__(self) -> None:
        self.summary_pool = tuple(int(v) for v in self.summary_pool)
        self.stem_channels = tuple(int(v) for v in self.stem_channels)


@dataclass
class UNetConfig:
    """The decoder: a U-Net on the robot image's grid, whose cells are the heatmap's."""

    scene_downsample: int = field(
        default=4, metadata={"help": "U-Net runs at robot size / this (cups stay >= 4 px wide)"}
    )
    channels: tuple = field(
        default=(8, 16, 24),
        metadata={SETTING: "unet_channels",
                  "help": "U-Net widths per level (2 poolings: 40x30 -> 20x15 -> 10x7)"},
    )
    groups: int = field(default=4, metadata={"help": "GroupNorm groups (batch-size independent)"})

    def __post_init__(self) -> None:
        self.channels = tuple(int(v) for v in self.channels)


@dataclass
class IENConfig:
    """The IEN's architecture and inputs in groups (``sim.config_groups``): ``cfg.input.modality``.
    ``config.json`` holds it flat, one key per setting (``to_dict``), as it always has."""

    input: InputConfig = field(default_factory=InputConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)

    def __post_init__(self) -> None:
        inp = self.input
        if inp.modality not in MODALITIES:
            raise ValueError(f"modality must be one of {MODALITIES}, got {inp.modality!r}")
        if inp.scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {inp.scene!r}")
        if not inp.max_depth_mm > inp.depth_near_mm >= 0:
            raise ValueError("need max_depth_mm > depth_near_mm >= 0")
        down = self.unet.scene_downsample
        if inp.robot_height % down or inp.robot_width % down:
            raise ValueError("robot image size must be divisible by scene_downsample")
        for group, name in (("input", "hand_height"), ("input", "hand_width"), ("input", "robot_height"),
                            ("input", "robot_width"), ("encoder", "lstm_hidden"),
                            ("encoder", "hand_summary")):
            if int(getattr(getattr(self, group), name)) <= 0:
                raise ValueError(f"{name} must be positive")
        if len(self.unet.channels) != 3:
            raise ValueError("unet_channels must have 3 entries")

    @property
    def hand_channels(self) -> int:
        return {"depth": 1, "rgb": 3, "rgb-hand": 4}[self.input.modality]

    @property
    def scene_channels(self) -> int:
        return N_AFFORDANCE_CLASSES + 1 if self.input.scene == "ao" else 1

    @property
    def case(self) -> str:
        return f"{self.input.modality}-{self.input.scene}"

    def to_dict(self) -> dict:
        """The flat dict ``config.json`` holds (tuples as lists), in the order it always had."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> IENConfig:
        """An IENConfig of a flat dict (a ``config.json``'s keys less ``model_type``)."""
        known = {s.name for s in settings_of(cls)}
        unknown = set(d) - known
        if unknown:
            raise CheckpointError(f"config.json has unknown IEN fields: {sorted(unknown)}")
        return from_settings(cls, d)


# ----------------------------------------------------------------------------- inputs

def hand_inputs(frames: np.ndarray, config: IENConfig, hand_mask: np.ndarray | None = None
                ) -> torch.Tensor:
    """Raw hand frames -> float tensor (T, C, H, W) for the IEN.

    depth: (T, H, W) or (H, W) uint16 millimetres (0 = no return) -> nearness in [0, 1]
    (1 at ``depth_near_mm`` or nearer, 0 at ``max_depth_mm`` or farther and for no return).
    rgb: (T, H, W, 3) uint8 -> [0, 1]. rgb-hand: rgb with the pixels outside ``hand_mask``
    (T, H, W) bool zeroed, plus the mask as a 4th channel.
    """
    frames = np.asarray(frames)
    h, w = config.input.hand_height, config.input.hand_width
    if config.input.modality == "depth":
        if frames.dtype != np.uint16:
            raise ValueError(f"depth frames must be uint16 millimetres, got dtype {frames.dtype}")
        if frames.ndim == 2:
            frames = frames[None]
        if frames.ndim != 3 or frames.shape[1:] != (h, w):
            raise ValueError(f"depth frames must have shape (T, {h}, {w}), got {frames.shape}")
        d = torch.from_numpy(frames.astype(np.float32))
        span = config.input.max_depth_mm - config.input.depth_near_mm
        near = torch.where(d > 0, ((config.input.max_depth_mm - d) / span).clamp(0.0, 1.0),
                           torch.zeros((), dtype=torch.float32))
        return near[:, None]
    if frames.dtype != np.uint8:
        raise ValueError(f"rgb frames must be uint8, got dtype {frames.dtype}")
    if frames.ndim == 3:
        frames = frames[None]
    if frames.ndim != 4 or frames.shape[1:] != (h, w, 3):
        raise ValueError(f"rgb frames must have shape (T, {h}, {w}, 3), got {frames.shape}")
    rgb = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
    if config.input.modality == "rgb":
        return rgb
    if hand_mask is None:
        raise ValueError("modality rgb-hand needs hand_mask (from sim.hand_extraction.extract_hand)")
    mask = np.asarray(hand_mask)
    if mask.ndim == 2:
        mask = mask[None]
    if mask.dtype != np.bool_ or mask.shape != frames.shape[:3]:
        raise ValueError(f"hand_mask must be bool with shape {frames.shape[:3]}, "
                         f"got {mask.dtype} {mask.shape}")
    m = torch.from_numpy(mask).float()[:, None]
    return torch.cat([rgb * m, m], dim=1)


def scene_inputs(affordance: np.ndarray | None, cup_bboxes_px: np.ndarray, config: IENConfig
                 ) -> torch.Tensor:
    """Scene input (C, Hr, Wr): for ``ao`` 4 one-hot affordance masks then the box mask;
    for ``o`` the box mask alone. Boxes are [x0, y0, x1, y1] inclusive; -1 rows (unseen
    cups) are skipped."""
    h, w = config.input.robot_height, config.input.robot_width
    boxes = np.asarray(cup_bboxes_px)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"cup_bboxes_px must have shape (N, 4), got {boxes.shape}")
    if not np.issubdtype(boxes.dtype, np.integer):
        raise ValueError(f"cup_bboxes_px must be integers, got {boxes.dtype}")
    box_mask = torch.zeros(h, w)
    for x0, y0, x1, y1 in boxes.tolist():
        if x0 < 0:
            continue
        if not (0 <= x0 <= x1 < w and 0 <= y0 <= y1 < h):
            raise ValueError(f"cup box {[x0, y0, x1, y1]} outside the {w}x{h} robot image")
        box_mask[y0:y1 + 1, x0:x1 + 1] = 1.0
    if config.input.scene == "o":
        return box_mask[None]
    if affordance is None:
        raise ValueError("scene 'ao' needs the affordance label image")
    aff = np.asarray(affordance)
    if aff.shape != (h, w):
        raise ValueError(f"affordance must have shape ({h}, {w}), got {aff.shape}")
    if not np.issubdtype(aff.dtype, np.integer):
        raise ValueError(f"affordance labels must be integers, got {aff.dtype}")
    if aff.size and (aff.min() < 0 or aff.max() >= N_AFFORDANCE_CLASSES):
        raise ValueError(f"affordance labels must be in 0..{N_AFFORDANCE_CLASSES - 1}")
    onehot = F.one_hot(torch.from_numpy(aff.astype(np.int64)), N_AFFORDANCE_CLASSES)
    return torch.cat([onehot.permute(2, 0, 1).float(), box_mask[None]], dim=0)


def cup_probabilities(heatmap: np.ndarray | torch.Tensor, cup_bboxes_px: np.ndarray
                      ) -> np.ndarray:
    """Heatmap mass inside each cup box, normalised over the cups (paper Sec. 5.3).

    ``heatmap`` (H, W) or (..., H, W); boxes (N, 4) inclusive, -1 rows get probability 0.
    Returns (..., N) float64 probabilities."""
    hm = heatmap.detach().cpu().numpy() if isinstance(heatmap, torch.Tensor) else np.asarray(heatmap)
    hm = hm.astype(np.float64)
    if not np.isfinite(hm).all():
        raise FloatingPointError("heatmap contains NaN or inf")
    boxes = np.asarray(cup_bboxes_px)
    mass = np.zeros(hm.shape[:-2] + (len(boxes),))
    for i, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
        if x0 < 0:
            continue
        mass[..., i] = hm[..., y0:y1 + 1, x0:x1 + 1].sum(axis=(-1, -2))
    total = mass.sum(axis=-1, keepdims=True)
    valid = (boxes[:, 0] >= 0).astype(np.float64)
    uniform = valid / max(valid.sum(), 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        probs = np.where(total > 0, mass / np.where(total > 0, total, 1.0), uniform)
    return probs


# ----------------------------------------------------------------------------- network

class ConvLSTMCell(nn.Module):
    """ConvLSTM cell (Shi et al. 2015) without peepholes: all 4 gates from one conv."""

    def __init__(self, in_channels: int, hidden: int, kernel: int):
        super().__init__()
        self.hidden = hidden
        self.gates = nn.Conv2d(in_channels + hidden, 4 * hidden, kernel, padding=kernel // 2)
        with torch.no_grad():  # forget-gate bias 1: remember by default (Jozefowicz et al.)
            self.gates.bias[hidden:2 * hidden].fill_(1.0)

    def forward(self, x, state):
        h, c = state
        i, f, g, o = torch.chunk(self.gates(torch.cat([x, h], dim=1)), 4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c


def _film(x: torch.Tensor, gamma_beta: torch.Tensor) -> torch.Tensor:
    """Feature-wise modulation by the hand summary: x * (1 + gamma) + beta."""
    gamma, beta = torch.chunk(gamma_beta[:, :, None, None], 2, dim=1)
    return x * (1.0 + gamma) + beta


def _block(cin: int, cout: int, groups: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1), nn.GroupNorm(groups, cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1), nn.GroupNorm(groups, cout), nn.ReLU(inplace=True),
    )


class IEN(nn.Module):
    """ConvLSTM over hand frames + U-Net over (hand state, scene masks) -> heatmap logits."""

    def __init__(self, config: IENConfig):
        super().__init__()
        self.config = cfg = config
        enc, unet = cfg.encoder, cfg.unet
        layers, cin = [], cfg.hand_channels * (2 if enc.motion_channels else 1)
        for cout in enc.stem_channels:
            layers += [nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.ReLU(inplace=True)]
            cin = cout
        self.stem = nn.Sequential(*layers)
        self.lstm = ConvLSTMCell(cin, enc.lstm_hidden, enc.lstm_kernel)
        ph, pw = enc.summary_pool
        self.summary = nn.Sequential(
            nn.Linear(enc.lstm_hidden * ph * pw, enc.hand_summary), nn.ReLU(inplace=True))
        c1, c2, c3 = unet.channels
        self.hand_proj = nn.Conv2d(enc.lstm_hidden, enc.hand_spatial, 1)
        cin = cfg.scene_channels + 2 + enc.hand_spatial
        self.enc1 = _block(cin, c1, unet.groups)
        self.film1 = nn.Linear(enc.hand_summary, 2 * c1)
        self.enc2 = _block(c1, c2, unet.groups)
        self.mid = _block(c2, c3, unet.groups)
        self.film3 = nn.Linear(enc.hand_summary, 2 * c3)
        self.dec2 = _block(c3 + c2, c2, unet.groups)
        self.dec1 = _block(c2 + c1, c1, unet.groups)
        self.head = nn.Conv2d(c1, 1, 1, bias=False)  # softmax ignores a constant
        for film in (self.film1, self.film3):  # start as identity modulation
            nn.init.zeros_(film.weight)
            nn.init.zeros_(film.bias)
        gh, gw = cfg.input.robot_height // unet.scene_downsample, cfg.input.robot_width // unet.scene_downsample
        ys = torch.linspace(-1.0, 1.0, gh)[:, None].expand(gh, gw)
        xs = torch.linspace(-1.0, 1.0, gw)[None, :].expand(gh, gw)
        self.register_buffer("coords", torch.stack([xs, ys])[None].contiguous(), persistent=False)

    # -- state / scene -----------------------------------------------------------------
    def initial_state(self, batch: int):
        cfg = self.config
        hh, ww = self._lstm_grid()
        z = torch.zeros(batch, cfg.encoder.lstm_hidden, hh, ww, device=self.coords.device)
        return z, z.clone(), None  # (h, c, first frame of the sequence)

    def _lstm_grid(self):
        h, w = self.config.input.hand_height, self.config.input.hand_width
        for _ in self.config.encoder.stem_channels:
            h, w = (h + 1) // 2, (w + 1) // 2
        return h, w

    def encode_scene(self, scene: torch.Tensor) -> torch.Tensor:
        """(B, Cs, Hr, Wr) robot-resolution masks -> (B, Cs + 2, Hg, Wg) U-Net grid input."""
        cfg = self.config
        if scene.ndim != 4 or scene.shape[1:] != (cfg.scene_channels, cfg.input.robot_height,
                                                   cfg.input.robot_width):
            raise ValueError(f"scene input must be (B, {cfg.scene_channels}, {cfg.input.robot_height}, "
                             f"{cfg.input.robot_width}), got {tuple(scene.shape)}")
        grid = F.avg_pool2d(scene, cfg.unet.scene_downsample)
        return torch.cat([grid, self.coords.expand(scene.shape[0], -1, -1, -1)], dim=1)

    # -- core --------------------------------------------------------------------------
    def _stem_input(self, frames: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        if not self.config.encoder.motion_channels:
            return frames
        return torch.cat([frames, frames - ref], dim=1)

    def step(self, frame: torch.Tensor, state):
        """One ConvLSTM update: frame (B, C, H, W), state (h, c, first frame or None)
        -> new state."""
        h, c, ref = state
        ref = frame if ref is None else ref
        h, c = self.lstm(self.stem(self._stem_input(frame, ref)), (h, c))
        return h, c, ref

    def decode(self, h: torch.Tensor, scene_grid: torch.Tensor) -> torch.Tensor:
        """ConvLSTM hidden state(s) (N, hid, h, w) + scene grid (N, Cs+2, Hg, Wg) ->
        heatmap logits on the U-Net grid (N, Hg, Wg)."""
        cfg = self.config
        gh, gw = scene_grid.shape[2:]
        vec = self.summary(F.adaptive_avg_pool2d(h, cfg.encoder.summary_pool).flatten(1))
        spatial = F.interpolate(self.hand_proj(h), size=(gh, gw), mode="bilinear",
                                align_corners=False)
        e1 = _film(self.enc1(torch.cat([scene_grid, spatial], 1)), self.film1(vec))
        e2 = self.enc2(F.max_pool2d(e1, 2))
        b = _film(self.mid(F.max_pool2d(e2, 2)), self.film3(vec))
        d2 = self.dec2(torch.cat([F.interpolate(b, size=e2.shape[2:], mode="bilinear",
                                                align_corners=False), e2], 1))
        d1 = self.dec1(torch.cat([F.interpolate(d2, size=e1.shape[2:], mode="bilinear",
                                                align_corners=False), e1], 1))
        return self.head(d1)[:, 0]

    def forward(self, hand: torch.Tensor, scene: torch.Tensor, state=None,
                decode_steps: list[int] | None = None):
        """hand (B, T, C, H, W) float, scene (B, Cs, Hr, Wr) -> grid logits (B, S, Hg, Wg)
        at the steps ``decode_steps`` (0-based; all T steps by default) and the final
        state (h, c, first frame). Training decodes a subset of steps to save compute."""
        cfg = self.config
        if hand.ndim != 5 or hand.shape[2:] != (cfg.hand_channels, cfg.input.hand_height,
                                                 cfg.input.hand_width):
            raise ValueError(f"hand input must be (B, T, {cfg.hand_channels}, {cfg.input.hand_height}, "
                             f"{cfg.input.hand_width}), got {tuple(hand.shape)}")
        b, t = hand.shape[:2]
        steps = list(range(t)) if decode_steps is None else [int(k) for k in decode_steps]
        if not steps or min(steps) < 0 or max(steps) >= t:
            raise ValueError(f"decode_steps must be within 0..{t - 1}, got {decode_steps}")
        grid = self.encode_scene(scene)
        h, c, ref = self.initial_state(b) if state is None else state
        ref = hand[:, 0] if ref is None else ref
        flat = hand.flatten(0, 1)
        ref_flat = ref[:, None].expand(-1, t, -1, -1, -1).flatten(0, 1)
        feats = self.stem(self._stem_input(flat, ref_flat)).unflatten(0, (b, t))  # per-frame
        hs = []
        for k in range(t):
            h, c = self.lstm(feats[:, k], (h, c))
            hs.append(h)
        hsel = torch.stack([hs[k] for k in steps], 1).flatten(0, 1)
        gsel = grid[:, None].expand(-1, len(steps), -1, -1, -1).flatten(0, 1)
        return self.decode(hsel, gsel).unflatten(0, (b, len(steps))), (h, c, ref)

    def heatmap(self, logits: torch.Tensor) -> torch.Tensor:
        """Grid logits (..., Hg, Wg) -> robot-image heatmap (..., Hr, Wr) summing to 1.

        Softmax over all grid cells, then each cell's mass is spread evenly over the
        ``scene_downsample`` x ``scene_downsample`` robot pixels it covers, so box masses
        on the robot image are exact."""
        f = self.config.unet.scene_downsample
        p = torch.softmax(logits.flatten(-2), dim=-1).view_as(logits)
        hm = p.repeat_interleave(f, dim=-2).repeat_interleave(f, dim=-1) / float(f * f)
        if not torch.isfinite(hm).all():
            raise FloatingPointError("IEN heatmap contains NaN or inf")
        return hm

    def grid_target(self, target: torch.Tensor) -> torch.Tensor:
        """Robot-image target heatmap(s) (..., Hr, Wr) -> grid masses (..., Hg, Wg)."""
        f = self.config.unet.scene_downsample
        lead = target.shape[:-2]
        t = target.reshape(-1, 1, *target.shape[-2:])
        return (F.avg_pool2d(t, f) * float(f * f)).reshape(*lead, *t.shape[-2:][:0],
                                                           t.shape[-2] // f, t.shape[-1] // f)

    # -- files -------------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> None:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        cfg = {"model_type": MODEL_TYPE, **self.config.to_dict()}
        (d / CONFIG_NAME).write_text(json.dumps(cfg, indent=2) + "\n")
        state = {k: v.detach().contiguous().clone() for k, v in self.state_dict().items()}
        save_file(state, str(d / WEIGHTS_NAME), metadata={"model_type": MODEL_TYPE})

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> IEN:
        """The IEN in ``directory``; CheckpointError (sim.checkpoint) for anything wrong with it."""
        folder = CheckpointFolder("IEN checkpoint", Path(directory))
        folder.check_files()
        raw = folder.read_config("model_type", MODEL_TYPE, "an IEN config")
        raw = {k: v for k, v in raw.items() if k != "model_type"}
        try:
            config = IENConfig.from_dict(raw)
        except (TypeError, ValueError) as e:
            raise folder.fail(f"{CONFIG_NAME} has an invalid IEN config: {e}") from None
        model = cls(config)
        folder.load_weights(model)
        return model.eval()

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def gaussian_target(cup_bbox_px: np.ndarray, config: IENConfig, sigma_px: float) -> np.ndarray:
    """Ground-truth heatmap (Hr, Wr) float32: a Gaussian on the box centre, summing to 1."""
    x0, y0, x1, y1 = [float(v) for v in cup_bbox_px]
    if x0 < 0:
        raise ValueError("the target cup is not visible in the robot image (box row is -1)")
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    ys, xs = np.mgrid[0:config.input.robot_height, 0:config.input.robot_width].astype(np.float64)
    g = np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2.0 * sigma_px ** 2))
    g /= g.sum()
    return g.astype(np.float32)


def kl_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean KL(target || softmax(logits)) over heatmaps; logits/target (..., H, W)."""
    logp = torch.log_softmax(logits.flatten(-2), dim=-1)
    t = target.flatten(-2)
    kl = (torch.xlogy(t, t) - t * logp).sum(-1)
    return kl.mean()


__all__ = ["IEN", "IENConfig", "ConvLSTMCell", "CheckpointError", "hand_inputs", "scene_inputs",
           "cup_probabilities", "gaussian_target", "kl_loss", "MODALITIES", "SCENES"]
