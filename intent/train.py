"""Train an Intention Estimation Network (Kojima & Miura, Sec. 5.1).

    python -m intent.train --modality depth|rgb|rgb-hand --scene ao|o --data DIR --out DIR
                           [--epochs E] [--seed S] [--resume]
    torchrun --nproc_per_node N -m intent.train ...   (data-parallel, gloo on CPU)

Recipe: load the trials, split off validation trials, cut every training trial into
10-frame sliding windows, fit the IEN with the KL divergence between the target
Gaussian and the predicted heatmap (AdamW, warm-up + cosine), validate with the paper's
f-value on the first 15 frames of the validation trials, checkpoint under
DIR/checkpoints/<step>/ (model folder + optimiser state in safetensors +
train_config.json), keep the best validation model in DIR/best/. Same seed and data ->
same weights.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from intent.data import attach_learned_scenes, dataset_info, load_trials, split_trials
from intent.evaluate import TRAINING_NAME, SceneOnlyBaseline, evaluate_model
from intent.ien import IEN, CheckpointError, IENConfig, InputConfig, kl_loss
from intent.train_config import TrainConfig
from intent.windows import WindowDataset
from sim.cli import OneLineArgumentParser, fail
from sim.config_groups import from_settings, settings, settings_of

PROG = "python -m intent.train"


class TrainError(ValueError):
    """Bad input found once training has started (a flag against the data, a checkpoint): one line."""


def parse_args(argv=None) -> TrainConfig:
    """The flags are TrainConfig's settings (``sim.config_groups``): one flag each, named after it."""
    p = OneLineArgumentParser(prog=PROG, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for s in settings_of(TrainConfig):
        flag, meta = "--" + s.name.replace("_", "-"), s.field.metadata
        if s.field.type in ("bool", bool):
            p.add_argument(flag, dest=s.name, action="store_true", help=meta["help"])
        elif meta.get("required"):
            p.add_argument(flag, dest=s.name, required=True, choices=meta.get("choices"), help=meta["help"])
        else:
            typ = {"int": int, "float": float, "str": str}[str(s.field.type)]
            p.add_argument(flag, dest=s.name, type=typ, default=s.field.default, help=meta["help"])
    return from_settings(TrainConfig, vars(p.parse_args(argv)))


def lr_at(step: int, total: int, cfg: TrainConfig) -> float:
    if step < cfg.optim.warmup_steps:
        return cfg.optim.lr * (step + 1) / cfg.optim.warmup_steps
    progress = (step - cfg.optim.warmup_steps) / max(total - cfg.optim.warmup_steps, 1)
    return cfg.optim.lr * (cfg.optim.min_lr_ratio + (1 - cfg.optim.min_lr_ratio) * 0.5 *
                     (1 + math.cos(math.pi * min(progress, 1.0))))


# --------------------------------------------------------------------- optimiser files

def save_optimizer(opt: torch.optim.Optimizer, path: Path) -> dict:
    """AdamW state -> safetensors (tensors) + a JSON-able dict (hyper-parameters)."""
    sd = opt.state_dict()
    tensors = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"state.{pid}.{k}"] = torch.as_tensor(v).detach().clone().contiguous()
    save_file(tensors, str(path))
    return {"param_groups": sd["param_groups"]}


def load_optimizer(opt: torch.optim.Optimizer, path: Path, meta: dict) -> None:
    tensors = load_file(str(path))
    state: dict = {}
    for key, v in tensors.items():
        _, pid, k = key.split(".", 2)
        state.setdefault(int(pid), {})[k] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def latest_checkpoint(out: Path) -> Path | None:
    d = out / "checkpoints"
    steps = sorted((p for p in d.iterdir() if p.name.isdigit()), key=lambda p: int(p.name)) \
        if d.is_dir() else []
    return steps[-1] if steps else None


# --------------------------------------------------------------------- main recipe

def main(argv=None) -> dict:
    """The CLI: :func:`run` on the flags, with this process's torch settings (the thread count of
    ``--threads``, deterministic algorithms); bad input is one line on stderr (``python -m
    intent.train: error: ...``) and exit status 2."""
    cfg = parse_args(argv)
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    try:
        return run(cfg)
    except TrainError as exc:
        raise SystemExit(fail(PROG, exc)) from None


@dataclass
class _Data:
    """A run's trials: the training windows, the validation trials and what the record says of them."""

    train_trials: list
    val_trials: list
    windows: WindowDataset
    info: dict
    n_learned: int


def _processes(cfg: TrainConfig) -> tuple[int, int]:
    """(world size, rank): torchrun sets WORLD_SIZE / RANK; gloo works on CPU."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1:
        dist.init_process_group("gloo")
    if cfg.optim.batch_size % world:
        raise TrainError(f"--batch-size {cfg.optim.batch_size} must divide by {world} processes")
    return world, rank


def _load_data(cfg: TrainConfig, model_config: IENConfig) -> _Data:
    use_learned = cfg.augment.learned_scene_prob > 0
    try:
        trials = load_trials(cfg.data.folder, model_config, target_sigma_px=cfg.data.target_sigma_px,
                             hand_mask_source=cfg.data.hand_mask_source,
                             keep_robot_images=use_learned)
    except ValueError as e:
        raise TrainError(str(e)) from None
    train_trials, val_trials = split_trials(trials, cfg.data.val_fraction, cfg.seed)
    data_info = dataset_info(cfg.data.folder)
    n_learned = 0
    if use_learned:  # the AffordanceNet's view of each training trial, predicted once
        from intent.affordance_net import AffordanceNet
        try:
            aff_net = AffordanceNet.from_pretrained(cfg.augment.affordance_checkpoint)
            n_learned = attach_learned_scenes(train_trials, aff_net, model_config)
        except ValueError as e:
            raise TrainError(str(e)) from None
        for tr in val_trials:  # validation (model selection) stays on the ground truth
            tr.robot_rgb = tr.robot_depth_mm = None
        data_info["learned_scenes"] = {"affordance_checkpoint": cfg.augment.affordance_checkpoint,
                                       "trials": n_learned}
    aug = cfg.augment
    windows = WindowDataset(train_trials, model_config, cfg.data.window_frames, aug.mix_prob, aug.shift_px,
                            aug.time_stretch, aug.zoom, aug.learned_scene_prob, aug.box_jitter_px, aug.label_noise)
    return _Data(train_trials, val_trials, windows, data_info, n_learned)


def _model(cfg: TrainConfig, model_config: IENConfig, out: Path):
    """(model, optimiser, step, best): fresh (seeded), from ``--init-from``, or resumed."""
    torch.manual_seed(cfg.seed)
    model = IEN(model_config)
    if cfg.model.init_from:
        try:
            init = IEN.from_pretrained(cfg.model.init_from)
        except CheckpointError as e:
            raise TrainError(f"--init-from: {e}") from None
        if init.config.to_dict() != model_config.to_dict():
            raise TrainError(f"--init-from {cfg.model.init_from} is a {init.config.case} model "
                             f"with another config than this {model_config.case} run")
        model.load_state_dict(init.state_dict())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
    step, best = 0, {"val_f06_mean": -1.0, "step": -1}
    if cfg.output.resume:
        ck = latest_checkpoint(out)
        if ck is not None:
            meta = json.loads((ck / "train_config.json").read_text())
            model.load_state_dict(IEN.from_pretrained(ck / "model").state_dict())
            load_optimizer(opt, ck / "optimizer.safetensors", meta["optimizer"])
            step, best = int(meta["step"]), meta["best"]
    return model, opt, step, best


@dataclass
class _Checkpoints:
    """Validation and the run's folders: ``best`` (the best validated model) and the step folders."""

    cfg: TrainConfig
    out: Path
    model: IEN
    opt: torch.optim.Optimizer
    baseline: SceneOnlyBaseline
    data: _Data
    total_steps: int
    world: int
    best: dict

    def validate(self) -> dict:
        if not self.data.val_trials:
            return {"val_f06_mean": float("nan"), "val_f06": []}
        self.model.eval()
        r = evaluate_model(self.model, self.data.val_trials)
        self.model.train()
        f06 = r["th_target"]["0.6"]["f"]
        return {"val_f06_mean": float(np.mean(f06)), "val_f06": [round(v, 4) for v in f06]}

    def save(self, step: int, val: dict) -> None:
        cfg, out, model = self.cfg, self.out, self.model
        run = {"train_config": settings(cfg), "step": step, "total_steps": self.total_steps,
               "world_size": self.world, "validation": val}
        if val["val_f06_mean"] > self.best["val_f06_mean"] or not self.data.val_trials:
            self.best = {"val_f06_mean": val["val_f06_mean"], "step": step}
            model.save_pretrained(out / "best")
            self.baseline.save(out / "best")
            (out / "best" / TRAINING_NAME).write_text(json.dumps(
                {**run, "data": self.data.info, "train_trials": len(self.data.train_trials),
                 "val_trials": len(self.data.val_trials)}, indent=2) + "\n")
        d = out / "checkpoints" / f"{step}"
        tmp = out / "checkpoints" / f".{step}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        model.save_pretrained(tmp / "model")
        self.baseline.save(tmp / "model")
        meta = {**run, "best": self.best, "optimizer": save_optimizer(self.opt, tmp / "optimizer.safetensors")}
        (tmp / "train_config.json").write_text(json.dumps(meta, indent=2) + "\n")
        shutil.rmtree(d, ignore_errors=True)
        tmp.rename(d)
        old = sorted((p for p in d.parent.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
        for p in old[:-cfg.output.keep_checkpoints]:
            shutil.rmtree(p)


def _batch_ids(cfg: TrainConfig, step: int, steps_per_epoch: int, n_windows: int, early, rank: int,
               world: int) -> tuple[np.ndarray, list[int]]:
    """This process's window ids of step ``step`` and the frames decoded (seeded by the step)."""
    epoch, pos = divmod(step, steps_per_epoch)
    perm = np.random.default_rng([cfg.seed, epoch]).permutation(n_windows)
    n_early = int(round(cfg.optim.batch_size * cfg.data.early_fraction)) if len(early) else 0
    n_uniform = cfg.optim.batch_size - n_early
    step_rng = np.random.default_rng([cfg.seed, step, 1])
    ids = np.concatenate([step_rng.choice(early, n_early, replace=len(early) < n_early),
                          perm[pos * n_uniform:(pos + 1) * n_uniform]])[rank::world]
    return ids, sorted(step_rng.permutation(cfg.data.window_frames)[:cfg.optim.decode_steps].tolist())


def run(cfg: TrainConfig) -> dict:
    """Train (or resume) as ``cfg`` says; TrainError for bad input found on the way."""
    world, rank = _processes(cfg)
    master = rank == 0
    out = Path(cfg.output.folder)

    def log(msg: str) -> None:
        if master:
            tqdm.write(msg)
            with open(out / "train_log.txt", "a") as fh:
                fh.write(msg + "\n")

    if not cfg.output.resume and latest_checkpoint(out) is not None:
        raise TrainError(f"{out} already holds checkpoints; pass --resume or a new --out")
    if master:
        out.mkdir(parents=True, exist_ok=True)
    model_config = IENConfig(input=InputConfig(
        modality=cfg.model.modality, scene=cfg.model.scene,
        max_depth_mm=cfg.model.max_depth_mm, depth_near_mm=cfg.model.depth_near_mm))
    data = _load_data(cfg, model_config)
    early = data.windows.early_ids(cfg.data.early_max_start)
    steps_per_epoch = max(len(data.windows) // cfg.optim.batch_size, 1)
    total_steps = cfg.optim.epochs * steps_per_epoch
    if cfg.optim.max_steps:
        total_steps = min(total_steps, cfg.optim.max_steps)
    model, opt, step, best = _model(cfg, model_config, out)
    ddp = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    baseline = SceneOnlyBaseline.fit(data.train_trials, cfg.model.scene, model_config.input.robot_width,
                                     model_config.input.robot_height)
    checkpoints = _Checkpoints(cfg, out, model, opt, baseline, data, total_steps, world, best)
    log(f"IEN {model_config.case}: {model.n_parameters():,} parameters | "
        f"{len(data.train_trials)} train trials -> {len(data.windows)} windows | {len(data.val_trials)} val "
        f"trials | {world} process(es) | {total_steps} steps ({steps_per_epoch}/epoch)"
        + (f" | learned scenes for {data.n_learned} trials, p {cfg.augment.learned_scene_prob}"
           if cfg.augment.learned_scene_prob > 0 else "")
        + (f" | resumed at step {step}" if step else ""))

    model.train()
    bar = tqdm(total=total_steps, initial=step, disable=not master, desc=model_config.case,
               dynamic_ncols=True, file=sys.stderr, mininterval=2.0)
    running, t0 = [], time.time()
    while step < total_steps:
        ids, steps = _batch_ids(cfg, step, steps_per_epoch, len(data.windows), early, rank, world)
        hand, scene, target = data.windows.batch(ids, seed=(cfg.seed, step))
        for group in opt.param_groups:
            group["lr"] = lr_at(step, total_steps, cfg)
        logits, _ = ddp(hand, scene, decode_steps=steps)
        loss = kl_loss(logits, model.grid_target(target)[:, None].expand_as(logits))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip)
        opt.step()
        step += 1
        running.append(loss.item())
        bar.update(1)
        if step % cfg.output.log_every == 0 or step == total_steps:
            log(f"step {step}/{total_steps} | epoch {(step - 1) // steps_per_epoch + 1} | loss {np.mean(running):.4f} | "
                f"lr {group['lr']:.2e} | {(time.time() - t0) / len(running):.3f} s/step")
            running, t0 = [], time.time()
        if step % cfg.output.checkpoint_every == 0 or step == total_steps:
            if master:
                val = checkpoints.validate()
                checkpoints.save(step, val)
                log(f"step {step}: val f(th 0.6) mean {val['val_f06_mean']:.3f} | frames 1..15 "
                    f"{val['val_f06']} | best step {checkpoints.best['step']}")
            if world > 1:
                dist.barrier()
    bar.close()
    if world > 1:
        dist.destroy_process_group()
    return {"step": step, "best": checkpoints.best}


if __name__ == "__main__":
    main()
