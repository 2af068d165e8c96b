"""IEN speed: streaming step time per frame (batch 1) and a training step.

    python benchmarks/bench_ien.py [--checkpoint DIR] [--threads 2] [--frames 200]

Target (issue 4): streaming ``step`` <= 5 ms per frame on the 2-core CPU with
torch.set_num_threads(2). Uses the shipped checkpoint of each case when present
(checkpoints/<case>/), else a freshly initialised model of the same shape (same speed).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from intent.ien import IEN, IENConfig, InputConfig, kl_loss  # noqa: E402
from intent.streaming import StreamingEstimator  # noqa: E402

TARGET_MS = 5.0


def synthetic_frames(cfg: IENConfig, n: int, rng) -> tuple[list, list]:
    if cfg.input.modality == "depth":
        frames = [rng.integers(250, 1500, (cfg.input.hand_height, cfg.input.hand_width)).astype(np.uint16)
                  for _ in range(n)]
    else:
        frames = [rng.integers(0, 256, (cfg.input.hand_height, cfg.input.hand_width, 3)).astype(np.uint8)
                  for _ in range(n)]
    masks = [rng.random((cfg.input.hand_height, cfg.input.hand_width)) < 0.1 for _ in range(n)]
    return frames, masks


def bench_stream(model: IEN, n_frames: int, horizon_frames: int | None = None) -> dict:
    cfg = model.config
    rng = np.random.default_rng(0)
    frames, masks = synthetic_frames(cfg, n_frames, rng)
    aff = np.zeros((cfg.input.robot_height, cfg.input.robot_width), np.uint8)
    aff[40:80, 30:60] = 2
    aff[40:80, 100:130] = 2
    boxes = np.array([[30, 40, 59, 79], [100, 40, 129, 79]])
    est = StreamingEstimator(model, horizon_frames=horizon_frames)
    est.reset(affordance=aff, cup_bboxes_px=boxes)
    for f, m in zip(frames[:10], masks[:10]):  # warm-up
        est.step(f, m if cfg.input.modality == "rgb-hand" else None)
    times = []
    for i, (f, m) in enumerate(zip(frames, masks)):
        if i % 60 == 0:  # a 60-frame reach
            est.reset(affordance=aff, cup_bboxes_px=boxes)
        t0 = time.perf_counter()
        hm = est.step(f, m if cfg.input.modality == "rgb-hand" else None)
        est.probabilities(hm)
        times.append((time.perf_counter() - t0) * 1000)
    return {"median_ms": statistics.median(times), "p90_ms": float(np.percentile(times, 90))}


def bench_train_step(model: IEN, batch: int = 32, steps: int = 3) -> float:
    cfg = model.config
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    hand = torch.rand(batch, 10, cfg.hand_channels, cfg.input.hand_height, cfg.input.hand_width)
    scene = torch.rand(batch, cfg.scene_channels, cfg.input.robot_height, cfg.input.robot_width)
    target = torch.softmax(torch.rand(batch, 3, cfg.input.robot_height // cfg.unet.scene_downsample,
                                      cfg.input.robot_width // cfg.unet.scene_downsample).flatten(2), -1)
    target = target.view(batch, 3, cfg.input.robot_height // cfg.unet.scene_downsample, -1)
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        logits, _ = model(hand, scene, decode_steps=[2, 5, 9])
        loss = kl_loss(logits, target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    model.eval()
    return statistics.median(times[1:])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--checkpoint", default=str(REPO / "checkpoints"),
                   help="folder of case folders (checkpoints/) or one model folder")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--train-step", action="store_true", help="also time a training step")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    root = Path(args.checkpoint)
    cases = ["depth-ao", "depth-o", "rgb-hand-ao", "rgb-hand-o", "rgb-ao"]
    ok = True
    print(f"IEN streaming step, batch 1, torch threads {args.threads}, {args.frames} frames "
          f"(target <= {TARGET_MS} ms/frame)")
    for case in cases:
        folder = root / case if (root / case / "config.json").is_file() else None
        if folder is None and (root / "config.json").is_file():
            folder = root
        modality, scene = case.rsplit("-", 1)
        model = (IEN.from_pretrained(folder) if folder is not None
                 else IEN(IENConfig(input=InputConfig(modality=modality, scene=scene))).eval())
        if model.config.case != case:
            continue
        r = bench_stream(model, args.frames)
        rh = bench_stream(model, args.frames, horizon_frames=10)  # as the pickup scenario runs it
        ok &= max(r["median_ms"], rh["median_ms"]) <= TARGET_MS
        src = str(folder) if folder is not None else "fresh weights"
        line = (f"  {case:<12s} median {r['median_ms']:5.2f} ms  p90 {r['p90_ms']:5.2f} ms  "
                f"| horizon 10: median {rh['median_ms']:5.2f} ms  p90 {rh['p90_ms']:5.2f} ms  "
                f"({model.n_parameters():,} params, {src})")
        if args.train_step:
            line += f"  train step (batch 32, 3 of 10 steps decoded) {bench_train_step(model):.2f} s"
        print(line)
    print("PASS" if ok else "FAIL: a case is above the per-frame target")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
