"""The IEN's training windows: every W-frame sliding window of the trials (``intent.data``), with
the augmentations that keep a model from learning one user, scene or layout (scene mixing, the
hand frames' shift, zoom and time stretch, the learned scenes, the boxes' and labels' noise)."""

from __future__ import annotations

import numpy as np
import torch

from intent.data import DataError, Trial, trial_hand_inputs
from intent.ien import IENConfig, scene_inputs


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
    the target is the hand.

    Learned scenes (``learned_prob`` > 0): with that probability a window's scene is the
    AffordanceNet's view (``Trial.learned``) instead of the ground truth, mixed the same
    way from other trials' learned cups: at run time the IEN sees the network's masks and
    boxes, which differ from the ground truth by a pixel here and there, and an IEN trained
    on ground truth alone turns those pixels into probability changes of 0.05 (median
    over test trials).

    Box jitter (``box_jitter_px`` > 0): every edge of every cup box in a window's scene
    input moves by an integer in [-j, j] (independently; the target stays on the true
    cup): the AffordanceNet's boxes are a pixel off on some edges, and a one-pixel move of
    one box edge alone changes a ground-truth-trained IEN's cup probabilities by 0.03
    (median over trials; 0.09 at p90).

    Label noise (``label_noise`` = q > 0): each pixel on an affordance-label boundary takes
    the label of a random 4-neighbour with probability q (where that neighbour differs), so
    cup outlines and the wrap / handle border move by a pixel here and there, as the
    AffordanceNet's do (about 65 pixels per test view differ from the ground truth, almost
    all on such boundaries)."""

    def __init__(self, trials: list[Trial], config: IENConfig, window_frames: int = 10,
                 mix_prob: float = 0.0, shift_px: int = 0, time_stretch: float = 0.0,
                 zoom: float = 0.0, learned_prob: float = 0.0, box_jitter_px: int = 0,
                 label_noise: float = 0.0):
        if not trials:
            raise DataError("no trials to cut windows from")
        if time_stretch < 0:
            raise ValueError("time_stretch must be >= 0")
        if not 0 <= zoom < 1:
            raise ValueError("zoom must be in [0, 1)")
        if not 0 <= learned_prob <= 1:
            raise ValueError("learned_prob must be in [0, 1]")
        if learned_prob > 0 and not any(tr.learned is not None for tr in trials):
            raise DataError("learned_prob > 0 needs trials with learned scenes "
                            "(attach_learned_scenes)")
        if box_jitter_px < 0:
            raise ValueError("box_jitter_px must be >= 0")
        if not 0 <= label_noise <= 1:
            raise ValueError("label_noise must be in [0, 1]")
        self.learned_prob = learned_prob
        self.box_jitter_px = box_jitter_px
        self.label_noise = label_noise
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
        self._cups = [_cup_pixels(tr.affordance, tr.cup_instance, len(tr.cup_bboxes_px))
                      for tr in trials] if mix_prob > 0 else []
        self._cups_learned = [
            _cup_pixels(tr.learned["affordance"], tr.learned["cup_instance"],
                        len(tr.cup_bboxes_px)) if tr.learned is not None else None
            for tr in trials] if mix_prob > 0 and learned_prob > 0 else []

    def __len__(self) -> int:
        return len(self.index)

    def mixed_scene(self, i: int, rng: np.random.Generator, learned: bool = False
                    ) -> torch.Tensor:
        """Trial i's target cup plus cups pasted from other trials (see the class doc);
        ``learned``: all of them as the AffordanceNet saw them (trials without a learned
        view give no cups to paste)."""
        return scene_inputs(*self.mixed_parts(i, rng, learned), self.config)

    def mixed_parts(self, i: int, rng: np.random.Generator, learned: bool = False
                    ) -> tuple[np.ndarray, np.ndarray]:
        """``mixed_scene`` as (affordance labels, cup boxes)."""
        tr = self.trials[i]
        cups = self._cups_learned if learned else self._cups

        def cup_box(j: int, k: int) -> np.ndarray:
            t_ = self.trials[j]
            return t_.learned["cup_bboxes_px"][k] if learned else t_.cup_bboxes_px[k]

        aff = np.zeros(tr.affordance.size, tr.affordance.dtype)
        occupied = np.zeros(tr.affordance.size, bool)
        t = tr.target_index
        idx, lab = cups[i][t]
        aff[idx], occupied[idx] = lab, True
        boxes = [cup_box(i, t)]
        n_other = int(rng.integers(1, 3))  # 2 or 3 cups in all, as in the recordings
        for _ in range(12):
            if len(boxes) > n_other:
                break
            j = int(rng.integers(len(self.trials)))
            k = int(rng.integers(len(self.trials[j].cup_bboxes_px)))
            if cups[j] is None:
                continue
            box = cup_box(j, k)
            idx, lab = cups[j][k]
            if j == i or box[0] < 0 or len(idx) == 0:
                continue
            if any(_boxes_near(box, b, 2) for b in boxes) or occupied[idx].any():
                continue
            aff[idx], occupied[idx] = lab, True
            boxes.append(box)
        aff = aff.reshape(tr.affordance.shape)
        order = rng.permutation(len(boxes))
        return aff, np.stack([boxes[o] for o in order])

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
            learned = (rng is not None and self.learned_prob > 0
                       and rng.random() < self.learned_prob and tr.learned is not None)
            if mix:
                aff, boxes = self.mixed_parts(i, rng, learned)
            elif (self.box_jitter_px > 0 or self.label_noise > 0) and rng is not None:
                aff, boxes = ((tr.learned["affordance"], tr.learned["scene_bboxes_px"]) if learned
                              else (tr.affordance, tr.cup_bboxes_px))
            else:
                scenes.append(tr.learned["scene"] if learned else tr.scene)
                targets.append(tr.target)
                continue
            if self.label_noise > 0 and rng is not None:
                aff = jitter_labels(aff, rng, self.label_noise)
            if self.box_jitter_px > 0 and rng is not None:
                boxes = jitter_boxes(boxes, rng, self.box_jitter_px, self.config.input.robot_width,
                                     self.config.input.robot_height)
            scenes.append(scene_inputs(aff, boxes, self.config))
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


def jitter_boxes(boxes: np.ndarray, rng: np.random.Generator, max_px: int, width: int,
                 height: int) -> np.ndarray:
    """Move every edge of every visible box [x0, y0, x1, y1] by an integer in
    [-max_px, max_px], kept inside the image and non-empty (a box that would turn empty
    keeps its edges); -1 rows stay."""
    boxes = np.asarray(boxes)
    out = boxes + rng.integers(-max_px, max_px + 1, boxes.shape)
    out = np.clip(out, 0, [width - 1, height - 1, width - 1, height - 1])
    keep = (boxes[:, 0] < 0) | (out[:, 0] > out[:, 2]) | (out[:, 1] > out[:, 3])
    out[keep] = boxes[keep]
    return out.astype(boxes.dtype)


def jitter_labels(affordance: np.ndarray, rng: np.random.Generator, q: float) -> np.ndarray:
    """Each pixel takes the label of a random 4-neighbour (edges replicated) with
    probability q; only pixels on a label boundary can change."""
    aff = np.asarray(affordance)
    pad = np.pad(aff, 1, mode="edge")
    neighbours = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])
    pick = rng.integers(4, size=aff.shape)
    cand = np.take_along_axis(neighbours, pick[None], 0)[0]
    return np.where(rng.random(aff.shape) < q, cand, aff)


def _cup_pixels(affordance: np.ndarray, cup_instance: np.ndarray, n_cups: int
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per cup: its flat pixel indices and their affordance labels (for pasting)."""
    out = []
    for k in range(n_cups):
        idx = np.flatnonzero(cup_instance == k)
        out.append((idx, affordance.ravel()[idx]))
    return out


def _boxes_near(a, b, margin: int) -> bool:
    return not (a[2] + margin < b[0] or b[2] + margin < a[0] or
                a[3] + margin < b[1] or b[3] + margin < a[1])
