"""AffordanceNet speed and accuracy against the issue-5 targets on this machine.

    python benchmarks/bench_affordance.py [--checkpoint checkpoints/affordance] [--scenes 100] [--seed 1]
                                          [--frames 200]

Prints, for the shipped checkpoint:
* ``predict`` latency per 160x120 frame (validation + network + grouping), median and 95th
  percentile wall time and median CPU time, with 1 and 2 torch threads, in float32 and (where
  the CPU has native bf16) bfloat16 autocast  [target <= 15 ms];
* on ``--scenes`` unseen-seed scenes (val split) and as many held-out-texture scenes (hard):
  mIoU over contain / wrap-grasp / handle-grasp [>= 0.75], handle-grasp IoU [>= 0.5], box
  recall [>= 0.98] and precision [>= 0.95] at IoU 0.5. The hard split has no target; it is
  reported as measured.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from intent.affordance_data import AffordanceDataConfig, load_or_render
from intent.affordance_net import AffordanceNet, cpu_has_native_bf16
from intent.evaluate_affordance import evaluate_model

TARGETS = {"miou": 0.75, "handle-grasp": 0.5, "recall": 0.98, "precision": 0.95, "ms": 15.0}


def _mark(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", type=Path, default=Path("checkpoints/affordance"))
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args()
    model = AffordanceNet.from_pretrained(args.checkpoint)
    cache = Path("data/affordance")
    val = load_or_render(AffordanceDataConfig(scenes=args.scenes, seed=args.seed, split="val"), cache)
    hard = load_or_render(AffordanceDataConfig(scenes=args.scenes, seed=args.seed, split="hard"), cache)

    print(f"load average before timing: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs "
          "(other jobs on the shared cores inflate wall times; CPU time is what the frame costs)")
    for threads, bf16 in ((1, "off"), (1, "on"), (2, "off"), (2, "on")):
        if bf16 == "on" and not cpu_has_native_bf16():
            continue
        torch.set_num_threads(threads)
        model.config.bf16_inference = bf16
        wall, cpu = [], []
        for i in range(args.frames + 10):
            j = i % len(val["rgb"])
            depth = val["depth_mm"][j].astype(np.float32) / 1000.0
            t0, c0 = time.perf_counter(), time.process_time()
            model.predict(val["rgb"][j], depth)
            if i >= 10:  # warm-up
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
        ms, cpu_ms = np.array(wall) * 1e3, np.array(cpu) * 1e3
        med, p95 = float(np.median(ms)), float(np.percentile(ms, 95))
        print(f"predict 160x120, {threads} thread(s), {'bfloat16' if bf16 == 'on' else 'float32'}: wall median {med:.2f} ms, p95 {p95:.2f} ms, "
              f"CPU time median {float(np.median(cpu_ms)):.2f} ms "
              f"[target <= {TARGETS['ms']:.0f} ms wall: {_mark(med <= TARGETS['ms'])}]")

    torch.set_num_threads(1)
    model.config.bf16_inference = "auto"
    print(f"accuracy with bf16_inference=auto ({'bfloat16' if model.uses_bf16() else 'float32'}):")
    for name, data in (("val (unseen seeds)", val), ("hard (held-out textures)", hard)):
        s = evaluate_model(model, data, progress=False)
        iou, box = s["iou"], s["box"]
        line = (f"{name}: IoU contain {iou['contain']:.3f} wrap-grasp {iou['wrap-grasp']:.3f} "
                f"handle-grasp {iou['handle-grasp']:.3f}, mIoU {s['miou']:.3f}, "
                f"Fw {s['fw']['contain']:.3f}/{s['fw']['wrap-grasp']:.3f}/{s['fw']['handle-grasp']:.3f}, "
                f"box P {box['precision']:.3f} R {box['recall']:.3f}")
        if name.startswith("val"):
            line += (f"  [mIoU >= 0.75: {_mark(s['miou'] >= TARGETS['miou'])}, "
                     f"handle >= 0.5: {_mark(iou['handle-grasp'] >= TARGETS['handle-grasp'])}, "
                     f"R >= 0.98: {_mark(box['recall'] >= TARGETS['recall'])}, "
                     f"P >= 0.95: {_mark(box['precision'] >= TARGETS['precision'])}]")
        print(line)


if __name__ == "__main__":
    main()
