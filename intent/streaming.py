"""Frame-by-frame IEN inference for the live tele-operation loop.

``reset(scene_inputs)`` fixes the robot view (affordance masks + cup boxes) and clears
the ConvLSTM state; each ``step(frame)`` runs the per-frame stem and one ConvLSTM update
(never recomputing earlier frames) and decodes the current heatmap. Feeding frames one
at a time gives the same heatmap as ``IEN.forward`` over the first k frames at once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from intent.ien import IEN, cup_probabilities, hand_inputs, scene_inputs


class StreamingEstimator:
    def __init__(self, model: IEN, hand_extractor=None):
        self.model = model.eval()
        self.config = model.config
        self._extract = hand_extractor
        self._grid = None
        self._state = None
        self.cup_bboxes_px: np.ndarray | None = None
        self.n_frames = 0

    @classmethod
    def from_pretrained(cls, directory: str | Path, hand_extractor=None) -> StreamingEstimator:
        return cls(IEN.from_pretrained(directory), hand_extractor)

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
        self._state = self.model.initial_state(1)
        self.n_frames = 0

    def step(self, frame: np.ndarray, hand_mask: np.ndarray | None = None) -> np.ndarray:
        """One hand frame (depth (H, W) uint16 mm, or rgb (H, W, 3) uint8) -> heatmap
        (Hr, Wr) float32 over the robot image, summing to 1. For ``rgb-hand`` the hand mask
        comes from ``hand_mask`` or the extractor given at construction
        (default ``sim.hand_extraction.extract_hand``)."""
        if self._state is None:
            raise RuntimeError("call reset(scene) before step(frame)")
        frame = np.asarray(frame)
        if frame.ndim not in (2, 3):
            raise ValueError(f"step takes one frame, got shape {frame.shape}")
        if self.config.modality == "rgb-hand" and hand_mask is None:
            if self._extract is None:
                from sim.hand_extraction import extract_hand
                self._extract = extract_hand
            hand_mask = np.asarray(self._extract(frame), dtype=bool)
        x = hand_inputs(frame, self.config, hand_mask)
        with torch.no_grad():
            self._state = self.model.step(x, self._state)
            hm = self.model.heatmap(self.model.decode(self._state[0], self._grid))[0]
        self.n_frames += 1
        return hm.numpy()

    def probabilities(self, heatmap: np.ndarray) -> np.ndarray:
        """Per-cup probabilities for the boxes given at reset."""
        if self.cup_bboxes_px is None:
            raise RuntimeError("reset was given no cup boxes")
        return cup_probabilities(heatmap, self.cup_bboxes_px)

    cup_probabilities = staticmethod(cup_probabilities)
