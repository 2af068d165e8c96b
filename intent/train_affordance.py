"""Train AffordanceNet on rendered robot-camera scenes.

    python -m intent.train_affordance --scenes N --seed S --out DIR [--steps K] [--threads T]

Reads top to bottom like a recipe: config -> data -> model -> optimiser -> (resume) -> loop
-> save. Training scenes come from ``intent.affordance_data`` (split "train", seeds that the
evaluation never uses), rendered once and cached under ``data/affordance/``. Every
``checkpoint_every`` steps the model and AdamW state are written to
``DIR/train_state.safetensors``; running the same command again resumes from there (the
batches are a pure function of (seed, step), so a resumed run sees the same data). At the
end ``DIR`` holds ``config.json`` + ``model.safetensors`` (``AffordanceNet.from_pretrained``)
and ``training.json``; the optimiser state is removed (the shipped checkpoint stays small).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from intent.affordance_data import AffordanceDataConfig, augment_example, load_or_render
from intent.affordance_net import (
    N_CLASSES,
    AffordanceNet,
    AffordanceNetConfig,
    affordance_loss,
    frames_to_tensor,
    instance_targets,
)
from intent.evaluate_affordance import confusion_matrix, iou_from_confusion
from sim.cli import OneLineArgumentParser

STATE_NAME = "train_state.safetensors"


@dataclass
class TrainAffordanceConfig:
    scenes: int  # training scenes to render
    seed: int
    out: Path
    steps: int = 2000
    batch_size: int = 16
    lr: float = 3e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 150
    threads: int = 1  # torch threads: 1 is fastest on the 2 shared cores (2 threads oversubscribe them)
    use_depth: bool = True
    val_scenes: int = 48  # monitoring only (never used to pick a checkpoint)
    eval_every: int = 500
    checkpoint_every: int = 250
    cache_dir: Path = Path("data/affordance")


def parse_args(argv: list[str] | None = None) -> TrainAffordanceConfig:
    """argparse built from the dataclass fields (--scenes, --seed, --out are required)."""

    ap = OneLineArgumentParser(prog="python -m intent.train_affordance", description="Train AffordanceNet on rendered scenes.")
    for f in dataclasses.fields(TrainAffordanceConfig):
        flag = "--" + f.name.replace("_", "-")
        required = f.default is dataclasses.MISSING
        if f.type in ("bool", bool):
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            kind = {"int": int, "float": float, "Path": Path}[str(f.type)]
            ap.add_argument(flag, type=kind, required=required, default=None if required else f.default)
    cfg = TrainAffordanceConfig(**vars(ap.parse_args(argv)))
    for name in ("scenes", "steps", "batch_size", "threads", "val_scenes", "eval_every", "checkpoint_every"):
        if getattr(cfg, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")
    if cfg.lr <= 0:
        ap.error(f"--lr must be > 0, got {cfg.lr}")
    return cfg


def make_batch(data: dict, idx: np.ndarray, net_config: AffordanceNetConfig, model: AffordanceNet,
               rng: np.random.Generator | None) -> dict[str, torch.Tensor]:
    """Stack (augmented, if rng is given) examples and their instance-head targets."""
    rgbs, depths, affs, heats, offs, wgts = [], [], [], [], [], []
    for i in idx:
        rgb, depth_mm, aff, inst = data["rgb"][i], data["depth_mm"][i], data["affordance"][i], data["cup_instance"][i]
        if rng is not None:
            rgb, depth_mm, aff, inst = augment_example(rgb, depth_mm, aff, inst, rng)
        heat, off, wgt = instance_targets(inst, net_config)
        rgbs.append(rgb)
        depths.append(depth_mm.astype(np.float32) / 1000.0)
        affs.append(aff)
        heats.append(heat)
        offs.append(off)
        wgts.append(wgt)
    x = frames_to_tensor(np.stack(rgbs), np.stack(depths), net_config, model.rgb_mean, model.rgb_std)
    return {
        "x": x,
        "affordance": torch.from_numpy(np.stack(affs).astype(np.int64)),
        "center_heat": torch.from_numpy(np.stack(heats))[:, None],
        "offsets_px": torch.from_numpy(np.stack(offs)),
        "offset_weight": torch.from_numpy(np.stack(wgts))[:, None],
    }


def class_weights_from(data: dict) -> torch.Tensor:
    """Inverse-sqrt frequency weights (background = 1, capped at 10)."""
    freq = np.bincount(data["affordance"].ravel(), minlength=N_CLASSES).astype(np.float64)
    freq = np.maximum(freq / freq.sum(), 1e-6)
    w = np.clip(np.sqrt(freq[0] / freq), 1.0, 10.0)
    return torch.tensor(w, dtype=torch.float32)


def lr_at(step: int, cfg: TrainAffordanceConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def save_state(path: Path, model: AffordanceNet, opt: torch.optim.Optimizer, step: int, cfg_json: str) -> None:
    tensors = {f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()}
    opt_state = opt.state_dict()
    for pid, st in opt_state["state"].items():
        for k, v in st.items():
            tensors[f"optim.{pid}.{k}"] = torch.as_tensor(v).detach().contiguous()
    meta = {"step": str(step), "train_config": cfg_json, "param_groups": json.dumps(opt_state["param_groups"])}
    tmp = path.with_name(path.name + ".partial")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)


def load_state(path: Path, model: AffordanceNet, opt: torch.optim.Optimizer, cfg_json: str) -> int:
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        meta = f.metadata() or {}
    if meta.get("train_config") != cfg_json:
        raise ValueError(f"{path} belongs to a run with a different config; use another --out or delete it")
    tensors = load_file(str(path))
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    state: dict[int, dict] = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": json.loads(meta["param_groups"])})
    return int(meta["step"])


@torch.no_grad()
def quick_val(model: AffordanceNet, val: dict, net_config: AffordanceNetConfig) -> dict:
    model.eval()
    conf = np.zeros((N_CLASSES, N_CLASSES), np.int64)
    for s in range(0, len(val["rgb"]), 16):
        b = make_batch(val, np.arange(s, min(s + 16, len(val["rgb"]))), net_config, model, None)
        pred = model(b["x"])["semantic_logits"].argmax(1).numpy()
        conf += confusion_matrix(b["affordance"].numpy(), pred)
    model.train()
    iou = iou_from_confusion(conf)
    return {"val_iou": [round(float(v), 4) for v in iou], "val_miou": float(np.nanmean(iou[1:]))}


def main(argv: list[str] | None = None) -> int:
    # ---- config
    cfg = parse_args(argv)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    cfg.out.mkdir(parents=True, exist_ok=True)
    cfg_json = json.dumps({k: str(v) for k, v in dataclasses.asdict(cfg).items() if k not in ("threads",)},
                          sort_keys=True)
    done_path = cfg.out / "training.json"
    if done_path.is_file() and json.loads(done_path.read_text()).get("train_config") == cfg_json:
        print(f"{cfg.out} already holds a finished run with this config; nothing to do")
        return 0
    t_start = time.perf_counter()

    # ---- data (rendered once, cached)
    train = load_or_render(AffordanceDataConfig(scenes=cfg.scenes, seed=cfg.seed, split="train"), cfg.cache_dir)
    val = load_or_render(AffordanceDataConfig(scenes=cfg.val_scenes, seed=cfg.seed + 7919, split="val"), cfg.cache_dir)
    render_s = time.perf_counter() - t_start

    # ---- model, loss weights, optimiser
    net_config = AffordanceNetConfig(use_depth=cfg.use_depth)
    model = AffordanceNet(net_config)
    class_weights = class_weights_from(train)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    # ---- resume
    state_path = cfg.out / STATE_NAME
    start = load_state(state_path, model, opt, cfg_json) if state_path.is_file() else 0
    if start:
        print(f"resuming from step {start} ({state_path})")

    # ---- loop
    model.train()
    log: list[dict] = []
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, desc="train affordance", unit="step")
    t_loop = time.perf_counter()
    for step in bar:
        rng = np.random.default_rng([cfg.seed, step])
        batch = make_batch(train, rng.integers(0, len(train["rgb"]), cfg.batch_size), net_config, model, rng)
        for group in opt.param_groups:
            group["lr"] = lr_at(step, cfg)
        losses = affordance_loss(model(batch["x"]), batch, net_config, class_weights)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        opt.step()
        parts = {k: round(float(v.detach()), 4) for k, v in losses.items()}
        bar.set_postfix(parts)
        if (step + 1) % cfg.eval_every == 0 or step + 1 == cfg.steps:
            entry = {"step": step + 1, **parts, **quick_val(model, val, net_config)}
            log.append(entry)
            tqdm.write(json.dumps(entry))
        if (step + 1) % cfg.checkpoint_every == 0 and step + 1 < cfg.steps:
            save_state(state_path, model, opt, step + 1, cfg_json)
    loop_s = time.perf_counter() - t_loop

    # ---- save
    model.eval()
    model.save_pretrained(cfg.out, metadata={"train_config": cfg_json})
    summary = {
        "train_config": cfg_json,
        "command": "python -m intent.train_affordance " + " ".join(sys.argv[1:] if argv is None else argv),
        "class_weights": [round(float(v), 4) for v in class_weights],
        "render_s": round(render_s, 1), "train_loop_s": round(loop_s, 1),
        "resumed_from_step": start, "log": log,
        "n_parameters": int(sum(p.numel() for p in model.parameters())),
    }
    done_path.write_text(json.dumps(summary, indent=2) + "\n")
    if state_path.is_file():
        state_path.unlink()
    print(f"saved {cfg.out} (render {render_s:.0f} s, train {loop_s:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
