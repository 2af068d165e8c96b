"""Frame-by-frame IEN inference for the live tele-operation loop.

``reset(scene_inputs)`` fixes the robot view (affordance masks + cup boxes) and clears
the ConvLSTM state; each ``step(frame)`` runs the per-frame stem and one ConvLSTM update
(never recomputing earlier frames) and decodes the current heatmap. Feeding frames one
at a time gives the same heatmap as ``IEN.forward`` over the first k frames at once.

The IEN is trained on 10-frame windows (the paper's protocol), so its ConvLSTM has never
seen a longer history; run past that on a live stream (a whole 60-frame reach), its
estimate drifts (measured on the held-out user: argmax accuracy 0.95-1.0 at frames 19-25,
then down to 0.80 at frames 49-55). ``horizon_frames=H`` keeps the history within what
training covered without recomputing a window: a second ConvLSTM state is started every
H/2 frames from the incoming frame, a state is dropped once it has read H frames, and the
heatmap is decoded from the oldest live state, so after the first H frames the estimate
always rests on the last H/2+1 .. H frames (each frame costs one ConvLSTM update per live
state, at most two, and one decode). For the first H frames this is exactly the unbounded
stream.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from intent.ien import IEN, cup_probabilities, hand_inputs, scene_inputs


class StreamingEstimator:
    def __init__(self, model: IEN, hand_extractor=None, horizon_frames: int | None = None):
        if horizon_frames is not None and horizon_frames < 2:
            raise ValueError(f"horizon_frames must be >= 2 (or None: unbounded), got {horizon_frames}")
        self.model = model.eval()
        self.config = model.config
        self._extract = hand_extractor
        self.horizon_frames = horizon_frames
        self._grid = None
        self._states: list[tuple[int, tuple]] | None = None  # (frames read, ConvLSTM state), oldest first
        self.cup_bboxes_px: np.ndarray | None = None
        self.n_frames = 0

    @classmethod
    def from_pretrained(cls, directory: str | Path, hand_extractor=None,
                        horizon_frames: int | None = None) -> StreamingEstimator:
        return cls(IEN.from_pretrained(directory), hand_extractor, horizon_frames)

    @property
    def history_frames(self) -> int:
        """Frames the current heatmap rests on (all of them without a horizon)."""
        return self._states[0][0] if self._states else 0

    def reset(self, scene_inputs_or_obs=None, *, affordance: np.ndarray | None = None,
              cup_bboxes_px: np.ndarray | None = None) -> None:
        """Start a new reach. Pass either a scene input array (Cs, Hr, Wr) as made by
        ``intent.ien.scene_inputs`` (then give ``cup_bboxes_px`` too if you want
        ``probabilities``), or a dict / keywords with ``affordance`` and ``cup_bboxes_px``
        (a robot observation or an AffordanceNet prediction)."""
        obs = scene_inputs_or_obs
        if isinstance(obs, dict):
            affordance = obs.get("affordance", affordance)
            cup_bboxes_px = obs.get("cup_bboxes_px", cup_bboxes_px)
            obs = None
        if obs is None:
            if cup_bboxes_px is None:
                raise ValueError("reset needs scene inputs or cup_bboxes_px (+ affordance)")
            scene = scene_inputs(affordance, np.asarray(cup_bboxes_px), self.config)
        else:
            scene = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        if cup_bboxes_px is not None:
            self.cup_bboxes_px = np.asarray(cup_bboxes_px)
        with torch.no_grad():
            self._grid = self.model.encode_scene(scene[None])
        self._states = [(0, self.model.initial_state(1))]
        self.n_frames = 0

    def step(self, frame: np.ndarray, hand_mask: np.ndarray | None = None) -> np.ndarray:
        """One hand frame (depth (H, W) uint16 mm, or rgb (H, W, 3) uint8) -> heatmap
        (Hr, Wr) float32 over the robot image, summing to 1. For ``rgb-hand`` the hand mask
        comes from ``hand_mask`` or the extractor given at construction
        (default ``sim.hand_extraction.extract_hand``)."""
        if self._states is None:
            raise RuntimeError("call reset(scene) before step(frame)")
        frame = np.asarray(frame)
        if frame.ndim not in (2, 3):
            raise ValueError(f"step takes one frame, got shape {frame.shape}")
        if self.config.input.modality == "rgb-hand" and hand_mask is None:
            if self._extract is None:
                from sim.hand_extraction import HandExtractor
                self._extract = HandExtractor()
            hand_mask = np.asarray(self._extract(frame), dtype=bool)
        x = hand_inputs(frame, self.config, hand_mask)
        H = self.horizon_frames
        if H is not None:
            if self.n_frames > 0 and self.n_frames % max(1, H // 2) == 0:
                self._states.append((0, self.model.initial_state(1)))
            self._states = [(n, st) for n, st in self._states if n < H]
        with torch.no_grad():
            self._states = [(n + 1, self.model.step(x, st)) for n, st in self._states]
            hm = self.model.heatmap(self.model.decode(self._states[0][1][0], self._grid))[0]
        self.n_frames += 1
        return hm.numpy()

    def probabilities(self, heatmap: np.ndarray) -> np.ndarray:
        """Per-cup probabilities for the boxes given at reset."""
        if self.cup_bboxes_px is None:
            raise RuntimeError("reset was given no cup boxes")
        return cup_probabilities(heatmap, self.cup_bboxes_px)

    cup_probabilities = staticmethod(cup_probabilities)
