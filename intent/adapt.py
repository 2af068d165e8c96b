"""Operator adaptation: the IEN fine-tuned on one operator's confirmed picks, pick by pick.

In tele-operation one operator makes pick after pick, and every confirmation labels the reach
that came before it. ``OperatorAdapter`` starts from a shipped, user-independent IEN checkpoint
and, after each confirmed pick (``add_reach``), takes a few Adam steps of the training loss (KL
to a Gaussian on the confirmed cup, ``intent.ien.kl_loss``) on that operator's reaches so far:
each step a mini-batch of the newest reach and others drawn from the operator's buffer, the
reach's first ``window_frames`` frames (early intent is what the robot acts on), ``decode_steps``
of them decoded. The whole network adapts (the operator's hand appearance, the camera pose and
the bow of the path all change the image stream the ConvLSTM reads; a decoder-only adapter cannot
reach the first two), pulled back towards the shipped weights by an L2-SP term so a few reaches
cannot carry it far. Before learning from a reach, both the shipped and the adapted IEN are scored
on it (prequential): what committing on each one's estimates would have been worth
(``commit_utility``: an early right commit scores up to 1, a wrong one -1); ``active_model`` is
the one that would have served this operator's recent reaches better, so adaptation that does
not help an operator (or makes it commit wrong more often) is not acted on.

State (``save_state`` / ``load_state``): ``adapter.json`` (config, the checkpoint's weights
hash, the operator, counts) + ``adapter.safetensors`` (adapted weights, the optimizer's moments,
the operator's buffered reaches). The shipped checkpoint is never written; a state saved for
another checkpoint is refused on load. Everything an update does is seeded by
(``seed``, reaches seen), so a reloaded state continues exactly as an unbroken session would.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

from intent.ien import IEN, WEIGHTS_NAME, cup_probabilities, gaussian_target, hand_inputs, kl_loss, scene_inputs
from sim.checkpoint import CheckpointError, CheckpointFolder

STATE_CONFIG = "adapter.json"
STATE_TENSORS = "adapter.safetensors"
STATE_TYPE = "teleop-intent/ien-operator-adaptation"
STATE_VERSION = 1


class AdaptationError(ValueError):
    """A bad reach for adaptation, or an adaptation state that cannot be used."""


@dataclass
class AdaptConfig:
    steps_per_update: int = field(default=8, metadata={"help": "Adam steps after each confirmed pick"})
    batch_reaches: int = field(default=3, metadata={"help": "reaches per step: the newest + drawn from the buffer"})
    lr: float = field(default=3e-4, metadata={"help": "Adam learning rate"})
    l2sp: float = field(default=1e-3, metadata={"help": "pull towards the shipped weights (sum of squares)"})
    window_frames: int = field(default=15, metadata={"help": "frames of each reach learnt from (from its start)"})
    decode_steps: int = field(default=4, metadata={"help": "frames of the window decoded per step"})
    target_sigma_px: float = field(default=5.0, metadata={"help": "Gaussian on the confirmed cup (as in training)"})
    max_reaches: int = field(default=60, metadata={"help": "buffer size: older reaches are dropped"})
    grad_clip: float = field(default=1.0, metadata={"help": "gradient norm clip"})
    seed: int = field(default=0, metadata={"help": "seeds the mini-batches and decoded frames"})
    select: bool = field(default=True, metadata={
        "help": "act on the adapted IEN only while acting on it would have served this operator better"})
    select_window: int = field(default=20, metadata={"help": "the last this many reaches decide (select)"})
    select_min_reaches: int = field(default=10, metadata={"help": "reaches scored before the adapted IEN may be acted on"})
    select_margin: float = field(default=2.0, metadata={
        "help": "the adapted IEN's summed score must exceed the shipped one's by this (2 = two wrong commits)"})
    select_th_target: float = field(default=0.6, metadata={"help": "the commit rule scored (scenarios.pickup's default)"})
    select_commit_frames: int = field(default=2, metadata={"help": "consecutive frames above select_th_target to commit"})

    def __post_init__(self) -> None:
        for name in ("steps_per_update", "batch_reaches", "window_frames", "decode_steps", "max_reaches",
                     "select_window", "select_commit_frames", "select_min_reaches"):
            if int(getattr(self, name)) < 1:
                raise AdaptationError(f"adaptation {name} must be >= 1, got {getattr(self, name)}")
        if self.decode_steps > self.window_frames:
            raise AdaptationError("adaptation decode_steps must be <= window_frames")
        if not (self.lr > 0 and self.l2sp >= 0 and self.target_sigma_px > 0):
            raise AdaptationError("adaptation needs lr > 0, l2sp >= 0, target_sigma_px > 0")


def checkpoint_id(directory: str | Path) -> str:
    """SHA-256 of a checkpoint's weights file: which shipped model a state belongs to."""
    h = hashlib.sha256()
    with open(Path(directory) / WEIGHTS_NAME, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class Reach:
    """One confirmed reach: its first frames, the scene it was made for and the confirmed cup."""

    hand: np.ndarray  # (T, H, W) uint16 depth mm or (T, H, W, 3) uint8 rgb
    hand_mask: np.ndarray | None  # (T, H, W) bool (rgb-hand)
    affordance: np.ndarray  # (Hr, Wr) uint8 labels
    cup_bboxes_px: np.ndarray  # (N, 4)
    target_index: int  # row of cup_bboxes_px that was confirmed


class OperatorAdapter:
    """One operator's adapted IEN (see the module doc)."""

    def __init__(self, base: IEN, base_id: str, config: AdaptConfig | None = None,
                 operator: str | None = None):
        self.config = config or AdaptConfig()
        self.base_id = base_id
        self.operator = operator
        self.shipped = base.eval()
        self.model = copy.deepcopy(base).eval()
        # prequential scores: each reach scored by both IENs before it is learnt from
        self.scores: dict[str, list[float]] = {"shipped": [], "adapted": []}
        self._anchor = {n: p.detach().clone() for n, p in base.named_parameters()}
        self._opt = torch.optim.Adam(self.model.parameters(), lr=self.config.lr)
        self.reaches: list[Reach] = []
        self._inputs: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.n_reaches = 0  # reaches learnt from, dropped ones included
        self.last_update_s = 0.0
        self.last_update_cpu_s = 0.0

    @classmethod
    def from_pretrained(cls, checkpoint: str | Path, config: AdaptConfig | None = None,
                        operator: str | None = None) -> OperatorAdapter:
        return cls(IEN.from_pretrained(checkpoint), checkpoint_id(checkpoint), config, operator)

    # -- learning ----------------------------------------------------------------------
    def add_reach(self, reach: Reach) -> float:
        """Learn from one confirmed reach; returns the update's wall time (s)."""
        self._check(reach)
        n = min(len(reach.hand), self.config.window_frames)
        reach = dataclasses.replace(reach, hand=np.asarray(reach.hand)[:n],
                                    hand_mask=None if reach.hand_mask is None else np.asarray(reach.hand_mask)[:n])
        self.reaches.append(reach)
        self._inputs.append(self._tensors(reach))
        if len(self.reaches) > self.config.max_reaches:
            del self.reaches[0], self._inputs[0]
        t0, c0 = time.perf_counter(), time.thread_time()
        self._score(self._inputs[-1], int(reach.target_index), np.asarray(reach.cup_bboxes_px))
        self._update()
        self.n_reaches += 1
        self.last_update_s = time.perf_counter() - t0
        self.last_update_cpu_s = time.thread_time() - c0  # = the wall time on a core of its own
        return self.last_update_s

    @property
    def active_model(self) -> IEN:
        """The IEN to act on: the adapted one where acting on it would have served this operator's
        recent reaches clearly better (``commit_utility`` summed over the last ``select_window``, each
        reach scored before it was learnt: by ``select_margin`` or more, after ``select_min_reaches``),
        else the shipped one. Clearly: a few reaches' scores are noise, and in a closed-loop session
        a looser rule acted on an adapted IEN that committed wrong more often."""
        cfg = self.config
        if not cfg.select:
            return self.model
        adapted, shipped = self.scores["adapted"][-cfg.select_window:], self.scores["shipped"][-cfg.select_window:]
        clear = len(self.scores["adapted"]) >= cfg.select_min_reaches and sum(adapted) >= sum(shipped) + cfg.select_margin
        return self.model if clear else self.shipped

    @torch.no_grad()
    def _score(self, inputs: tuple, target: int, boxes: np.ndarray) -> None:
        hand, scene, _ = inputs
        for name, model in (("shipped", self.shipped), ("adapted", self.model)):
            logits, _ = model(hand[None], scene[None])
            probs = cup_probabilities(model.heatmap(logits[0]), boxes)
            self.scores[name].append(commit_utility(probs, target, self.config.select_th_target,
                                                    self.config.select_commit_frames))

    def _check(self, reach: Reach) -> None:
        boxes = np.asarray(reach.cup_bboxes_px)
        if boxes.ndim != 2 or boxes.shape[1] != 4:
            raise AdaptationError(f"cup boxes must be (N, 4), got {boxes.shape}")
        if not 0 <= int(reach.target_index) < len(boxes) or boxes[int(reach.target_index), 0] < 0:
            raise AdaptationError(f"confirmed cup {reach.target_index} is not a visible cup box (0..{len(boxes) - 1})")
        if len(reach.hand) < 1:
            raise AdaptationError("a reach needs at least one hand frame")

    def _tensors(self, reach: Reach) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        cfg = self.model.config
        hand = hand_inputs(reach.hand, cfg, reach.hand_mask)
        pad = self.config.window_frames - len(hand)
        if pad > 0:  # a short reach: its last frame holds (as the evaluation does)
            hand = torch.cat([hand, hand[-1:].expand(pad, -1, -1, -1)])
        scene = scene_inputs(reach.affordance, np.asarray(reach.cup_bboxes_px), cfg)
        box = np.asarray(reach.cup_bboxes_px)[int(reach.target_index)]
        target = torch.from_numpy(gaussian_target(box, cfg, self.config.target_sigma_px))
        return hand, scene, target

    def _update(self) -> None:
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, self.n_reaches])
        newest = len(self._inputs) - 1
        self.model.train()
        for _ in range(cfg.steps_per_update):
            others = rng.permutation(newest)[:cfg.batch_reaches - 1].tolist()
            ids = [newest] + others
            hand = torch.stack([self._inputs[i][0] for i in ids])
            scene = torch.stack([self._inputs[i][1] for i in ids])
            target = torch.stack([self._inputs[i][2] for i in ids])
            steps = sorted(rng.permutation(cfg.window_frames)[:cfg.decode_steps].tolist())
            logits, _ = self.model(hand, scene, decode_steps=steps)
            loss = kl_loss(logits, self.model.grid_target(target)[:, None].expand_as(logits))
            if cfg.l2sp:
                loss = loss + cfg.l2sp * sum(((p - self._anchor[n]) ** 2).sum()
                                             for n, p in self.model.named_parameters())
            self._opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
            self._opt.step()
        self.model.eval()

    # -- state files -------------------------------------------------------------------
    def save_state(self, directory: str | Path) -> None:
        """Write this operator's state (never into a model checkpoint folder)."""
        d = Path(directory)
        check_state_folder(d)
        d.mkdir(parents=True, exist_ok=True)
        tensors = {f"model.{k}": v.detach().contiguous().clone() for k, v in self.model.state_dict().items()}
        names = [n for n, _ in self.model.named_parameters()]
        for name, p in zip(names, self.model.parameters()):
            for key, value in self._opt.state.get(p, {}).items():
                tensors[f"adam.{key}.{name}"] = torch.as_tensor(value).detach().clone().reshape(-1 if key == "step" else value.shape)
        for i, r in enumerate(self.reaches):
            tensors[f"reach.{i}.hand"] = torch.from_numpy(np.ascontiguousarray(r.hand).astype(
                np.int32 if r.hand.dtype == np.uint16 else np.uint8))
            tensors[f"reach.{i}.affordance"] = torch.from_numpy(np.ascontiguousarray(r.affordance, dtype=np.uint8))
            tensors[f"reach.{i}.boxes"] = torch.from_numpy(np.asarray(r.cup_bboxes_px, dtype=np.int64))
            if r.hand_mask is not None:
                tensors[f"reach.{i}.hand_mask"] = torch.from_numpy(np.ascontiguousarray(r.hand_mask, dtype=np.uint8))
        meta = {"state_type": STATE_TYPE, "format_version": STATE_VERSION, "checkpoint_sha256": self.base_id,
                "model_config": self.model.config.to_dict(), "adapt_config": dataclasses.asdict(self.config),
                "operator": self.operator, "n_reaches": self.n_reaches,
                "targets": [int(r.target_index) for r in self.reaches], "scores": self.scores}
        save_file(tensors, str(d / STATE_TENSORS), metadata={"state_type": STATE_TYPE})
        (d / STATE_CONFIG).write_text(json.dumps(meta, indent=1) + "\n")

    @classmethod
    def load_state(cls, directory: str | Path, checkpoint: str | Path) -> OperatorAdapter:
        """An operator's state for ``checkpoint``; AdaptationError (one line) if unusable."""
        d = Path(directory)
        meta = _read_meta(d)
        base_id = checkpoint_id(checkpoint)
        if meta["checkpoint_sha256"] != base_id:
            raise AdaptationError(f"adaptation state {d} was saved for another checkpoint than {checkpoint} "
                                  f"(weights sha256 {str(meta['checkpoint_sha256'])[:12]}..., not {base_id[:12]}...)")
        try:
            config = AdaptConfig(**meta["adapt_config"])
        except TypeError as exc:
            raise AdaptationError(f"{d / STATE_CONFIG}: bad adapt_config ({exc})") from None
        adapter = cls(IEN.from_pretrained(checkpoint), base_id, config, meta.get("operator"))
        try:
            tensors = _state_folder(d).read_tensors()
        except CheckpointError as exc:
            raise AdaptationError(str(exc)) from None
        adapter._restore(tensors, meta, d)
        return adapter

    def _restore(self, tensors: dict, meta: dict, d: Path) -> None:
        model_state = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
        expected = self.model.state_dict()
        if set(model_state) != set(expected) or any(model_state[k].shape != v.shape for k, v in expected.items()):
            raise AdaptationError(f"{d / STATE_TENSORS}: its weights do not fit the checkpoint's IEN")
        if not all(torch.isfinite(v).all() for v in model_state.values() if v.is_floating_point()):
            raise AdaptationError(f"{d / STATE_TENSORS}: its weights contain NaN or Inf")
        self.model.load_state_dict(model_state)
        for name, p in self.model.named_parameters():
            if f"adam.step.{name}" in tensors:
                self._opt.state[p] = {"step": tensors[f"adam.step.{name}"].reshape(()),
                                      "exp_avg": tensors[f"adam.exp_avg.{name}"],
                                      "exp_avg_sq": tensors[f"adam.exp_avg_sq.{name}"]}
        targets = meta.get("targets", [])
        for i, target in enumerate(targets):
            try:
                hand = tensors[f"reach.{i}.hand"].numpy()
                mask = tensors.get(f"reach.{i}.hand_mask")
                reach = Reach(hand=hand.astype(np.uint16) if hand.dtype == np.int32 else hand,
                              hand_mask=None if mask is None else mask.numpy().astype(bool),
                              affordance=tensors[f"reach.{i}.affordance"].numpy(),
                              cup_bboxes_px=tensors[f"reach.{i}.boxes"].numpy(), target_index=int(target))
            except KeyError as exc:
                raise AdaptationError(f"{d / STATE_TENSORS}: reach {i} is missing {exc}") from None
            self._check(reach)
            self.reaches.append(reach)
            self._inputs.append(self._tensors(reach))
        self.n_reaches = int(meta["n_reaches"])
        scores = meta.get("scores", {"shipped": [], "adapted": []})
        if not (isinstance(scores, dict) and all(isinstance(scores.get(k), list) for k in ("shipped", "adapted"))):
            raise AdaptationError(f"{d / STATE_CONFIG}: bad scores")
        self.scores = {k: [float(v) for v in scores[k]] for k in ("shipped", "adapted")}

def commit_utility(probs: np.ndarray, target: int, th_target: float, commit_frames: int) -> float:
    """What committing on these per-frame cup probabilities (T, N) would have been worth: the
    first cup above ``th_target`` on ``commit_frames`` consecutive frames scores 1 - k / T if it is
    the confirmed cup (k its frame: earlier is worth more) and -1 if it is another (a wrong commit
    costs the robot a recovery); no commit scores 0."""
    cup, run = -1, 0
    for k, p in enumerate(np.asarray(probs)):
        best = int(np.argmax(p))
        if p[best] > th_target:
            run, cup = (run + 1 if best == cup else 1), best
        else:
            run, cup = 0, -1
        if run >= commit_frames:
            return 1.0 - k / len(probs) if best == target else -1.0
    return 0.0


def check_state_folder(directory: str | Path) -> None:
    """A folder an operator's state may be written to: not a file, not a model checkpoint's."""
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise AdaptationError(f"{d} is a file, not a folder")
    if (d / WEIGHTS_NAME).exists():
        raise AdaptationError(f"{d} holds a model checkpoint: save an operator's state in its own folder")


def _state_folder(d: Path) -> CheckpointFolder:
    """An operator's state folder, read by the project's one checkpoint reader (its errors
    re-raised as AdaptationError: the state's, not the checkpoint's)."""
    return CheckpointFolder("adaptation state", d, STATE_CONFIG, STATE_TENSORS, hint=" (not an adaptation state)")


def _read_meta(d: Path) -> dict:
    folder = _state_folder(d)
    try:
        meta = folder.read_config("state_type", STATE_TYPE, "an IEN adaptation state")
    except CheckpointError as exc:
        raise AdaptationError(str(exc)) from None
    if meta.get("format_version") != STATE_VERSION:
        raise AdaptationError(str(folder.fail(f"{STATE_CONFIG}: unknown format_version {meta.get('format_version')!r}")))
    for key in ("checkpoint_sha256", "adapt_config", "n_reaches"):
        if key not in meta:
            raise AdaptationError(str(folder.fail(f"{STATE_CONFIG} is missing {key!r}")))
    return meta


__all__ = ["AdaptConfig", "AdaptationError", "OperatorAdapter", "Reach", "check_state_folder", "checkpoint_id", "commit_utility"]
