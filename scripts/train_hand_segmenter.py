"""Train the small hand segmenter used by sim.hand_extraction.extract_hand (a recipe).

    python scripts/train_hand_segmenter.py [--users 30] [--trials-per-user 2] [--seed 101] \
        [--steps 1000] [--out checkpoints/hand_segmenter]

1. record training trials from --users random people of the population prior (user seeds
   5000.., never a named user), --trials-per-user each, and evaluation trials of the named
   held-out users "gus" and "hana" (--eval-trials each), under a temp folder;
2. train on (hand RGB, ground-truth hand mask) pairs with binary cross-entropy, colour jitter;
3. report IoU on the held-out user for the learned segmenter and the skin-colour baseline;
4. save config.json + model.safetensors + metrics.json to --out.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.hand_extraction import (  # noqa: E402
    HandSegmenterConfig,
    build_segmenter,
    extract_hand_skin,
    iou,
    keep_hand_components,
)
from sim.record import record_dataset  # noqa: E402
from sim.recording import load_trial  # noqa: E402
from sim.trial_maker import RecordConfig  # noqa: E402
from sim.user import HELD_OUT_USERS  # noqa: E402


@dataclass
class TrainSegmenterConfig:
    users: int = 30
    trials_per_user: int = 2
    eval_trials: int = 8
    seed: int = 101
    steps: int = 1000
    batch: int = 32
    lr: float = 3e-3
    out: Path = Path("checkpoints/hand_segmenter")


def parse() -> TrainSegmenterConfig:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in fields(TrainSegmenterConfig):
        ap.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default) if f.name != "out" else Path,
                        default=f.default)
    return TrainSegmenterConfig(**vars(ap.parse_args()))


def frames_of(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    rgb, mask = [], []
    for f in sorted(folder.glob("trial_*.npz")):
        t = load_trial(f)
        rgb.append(t["hand_rgb"])
        mask.append(t["hand_mask"])
    return np.concatenate(rgb), np.concatenate(mask)


def main() -> int:
    cfg = parse()
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    t0 = time.time()

    # 1. data
    tmp = Path(tempfile.mkdtemp(prefix="hand_seg_"))
    for k in range(cfg.users):
        record_dataset(RecordConfig(out=tmp / "train" / f"u{k:03d}", seed=cfg.seed + k, trials=cfg.trials_per_user,
                                    user_seed=5000 + k), progress=False)
    evals = {}
    for j, user in enumerate(HELD_OUT_USERS):
        record_dataset(RecordConfig(out=tmp / "eval" / user, seed=cfg.seed + 1000 + j, trials=cfg.eval_trials,
                                    user=user), progress=False)
        evals[user] = frames_of(tmp / "eval" / user)
    parts = [frames_of(d) for d in sorted((tmp / "train").iterdir())]
    x_train, y_train = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    print(f"train frames {len(x_train)}, eval frames {sum(len(v[0]) for v in evals.values())} ({time.time() - t0:.0f} s)")

    # 2. train
    model = build_segmenter(HandSegmenterConfig())
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    pos_weight = torch.tensor(float((~y_train).sum() / max(y_train.sum(), 1)) ** 0.5)
    xt = torch.from_numpy(x_train).permute(0, 3, 1, 2).float() / 255.0
    yt = torch.from_numpy(y_train).float()
    model.train()
    for step in range(cfg.steps):
        idx = torch.from_numpy(rng.integers(0, len(xt), cfg.batch))
        xb, yb = xt[idx], yt[idx]
        gain = torch.from_numpy(rng.uniform(0.75, 1.25, (cfg.batch, 3, 1, 1))).float()
        xb = (xb * gain + torch.from_numpy(rng.uniform(-0.08, 0.08, (cfg.batch, 1, 1, 1))).float()).clamp(0, 1)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(model(xb), yb, pos_weight=pos_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 250 == 0 or step == cfg.steps - 1:
            print(f"step {step:5d} loss {loss.item():.4f} ({time.time() - t0:.0f} s)")

    # 3. evaluate on the held-out user
    model.eval()
    metrics = {"train_frames": int(len(x_train)), "train_users": cfg.users, "steps": cfg.steps,
               "command": "python scripts/train_hand_segmenter.py " + " ".join(sys.argv[1:]), "held_out": {}}
    for user, (x_eval, y_eval) in evals.items():
        with torch.no_grad():
            prob = torch.sigmoid(model(torch.from_numpy(x_eval).permute(0, 3, 1, 2).float() / 255.0)).numpy()
        learned = [iou(keep_hand_components(p > 0.5), m) for p, m in zip(prob, y_eval)]
        skin = [iou(extract_hand_skin(f), m) for f, m in zip(x_eval, y_eval)]
        metrics["held_out"][user] = {"frames": int(len(x_eval)),
                                     "iou_learned_mean": float(np.mean(learned)),
                                     "iou_learned_median": float(np.median(learned)),
                                     "iou_skin_baseline_mean": float(np.mean(skin)),
                                     "iou_skin_baseline_median": float(np.median(skin))}
    print(json.dumps(metrics, indent=2))

    # 4. save
    model.save_pretrained(cfg.out, metadata={"seed": cfg.seed})
    (cfg.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(f"saved to {cfg.out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
