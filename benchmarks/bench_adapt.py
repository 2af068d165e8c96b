"""Operator adaptation of the IEN (issue 21): how much an operator's own confirmed picks help.

    python -m benchmarks.bench_adapt [--user-seeds 11 12 13 14 15] [--trials 40] [--adapt-first 20]
        [--human DIR [--human-adapt-first K]] [--cache DIR] [--json OUT]

For each unseen simulated user (``--user-seed K``: a person drawn from the population prior, never
a training user), ``--trials`` reaches on fresh scenes are recorded once into ``--cache``
(``python -m sim.record --trials N --seed 300+K --user-seed K``) and run through the protocol of
``python -m intent.evaluate --adapt-first K``: f (th_target 0.6) at frames 1..15 on the test
trials after adapting on the first K, the same test trials scored by the shipped checkpoint
(learning-curve point 0), the learning curve, and the wall time of each update. ``--human DIR``
adds a real operator's session (the motion-captured reaches replayed by ``sim.record
--kinematics DIR_OF_CSVS``). Also timed: the adaptive estimator's streaming step per frame.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from intent.adapt import AdaptConfig
from intent.data import load_trials
from intent.estimators import Perception, make_estimator
from intent.evaluate import PAPER_TABLE1, TABLE_FRAMES, evaluate_model
from intent.evaluate_adapt import evaluate_adaptive
from intent.ien import IEN

REPO = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class BenchAdaptConfig:
    user_seeds: tuple[int, ...] = (11, 12, 13, 14, 15)
    trials: int = 40
    adapt_first: int = 20
    human: Path | None = None
    human_adapt_first: int = 12
    checkpoint: Path = REPO / "checkpoints" / "depth-ao"
    cache: Path = Path(tempfile.gettempdir()) / "teleop-intent-bench-adapt"
    json: Path | None = None


def recorded_user(cfg: BenchAdaptConfig, user_seed: int) -> Path:
    out = cfg.cache / f"user_seed_{user_seed}"
    subprocess.run([sys.executable, "-m", "sim.record", "--trials", str(cfg.trials), "--seed", str(300 + user_seed),
                    "--user-seed", str(user_seed), "--out", str(out)], check=True, cwd=REPO,
                   stdout=subprocess.DEVNULL)  # skips trials already there
    return out


def run_session(cfg: BenchAdaptConfig, name: str, data: Path, adapt_first: int) -> dict:
    shipped_ien = IEN.from_pretrained(cfg.checkpoint)
    trials = load_trials(data, shipped_ien.config)
    t0 = time.perf_counter()
    result, _ = evaluate_adaptive(cfg.checkpoint, trials, adapt_first, config=AdaptConfig())
    a = result["adaptation"]
    shipped = evaluate_model(shipped_ien, trials)["th_target"]["0.6"]["f"]  # all trials, as --adapt-first 0
    row = {"session": name, "data": str(data), "n_trials": len(trials), "adapt_first": adapt_first,
           "f06_adapted": result["th_target"]["0.6"]["f"], "f08_adapted": result["th_target"]["0.8"]["f"],
           "top1_adapted": result["top1"], "learning_curve": a["learning_curve"], "update_s": a["update_s"],
           "update_cpu_s": a["update_cpu_s"], "acting_on": a["acting_on"],
           "f06_shipped_all_trials": shipped, "wall_s": time.perf_counter() - t0}
    print(f"{name}: f(th 0.6) at frames {'/'.join(map(str, TABLE_FRAMES))} after {adapt_first} reaches: "
          + " ".join(f"{row['f06_adapted'][k - 1]:.2f}" for k in TABLE_FRAMES)
          + " | curve (acted on / adapted) " + ", ".join(f"{p['adaptation_reaches']}: {p['f_frame8']:.2f} / "
                                                       f"{p['f_frame8_adapted']:.2f}" for p in a["learning_curve"])
          + f" | update {a['update_s']['median']:.2f} s wall (max {a['update_s']['max']:.2f}), "
          f"{a['update_cpu_s']['median']:.2f} s CPU (max {a['update_cpu_s']['max']:.2f}) | acting on {a['acting_on']}",
          flush=True)
    return row


def streaming_step_ms(cfg: BenchAdaptConfig, n_frames: int = 60) -> dict:
    est = make_estimator("ien-adaptive", checkpoint=cfg.checkpoint)
    c = est.adapter.model.config
    rng = np.random.default_rng(0)
    boxes = np.array([[30, 40, 59, 79], [100, 40, 129, 79]])
    est.reset(Perception(np.zeros((c.input.robot_height, c.input.robot_width), np.uint8), boxes, (None, None), np.zeros(2)))
    wall, cpu = [], []
    for _ in range(n_frames):
        frame = rng.integers(250, 1500, (c.input.hand_height, c.input.hand_width)).astype(np.uint16)
        t0, c0 = time.perf_counter(), time.thread_time()
        est.step(frame)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)  # what the step takes on a core of its own
    return {"median_ms": float(np.median(wall)), "p90_ms": float(np.percentile(wall, 90)),
            "cpu_median_ms": float(np.median(cpu)), "cpu_p90_ms": float(np.percentile(cpu, 90))}


def summary_table(rows: list[dict]) -> str:
    head = "| session | adaptation reaches | f at frames " + " / ".join(map(str, TABLE_FRAMES)) + \
        " | frame 8: shipped on the same test trials | frame 8: the adapted IEN | acting on |" \
        " update s: wall median, max; CPU median, max |"
    lines = [head, "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        f = " / ".join(f"{r['f06_adapted'][k - 1]:.2f}" for k in TABLE_FRAMES)
        u, c = r["update_s"], r["update_cpu_s"]
        lines.append(f"| {r['session']} | {r['adapt_first']} | {f} | {r['learning_curve'][0]['f_frame8']:.2f} | "
                     f"{r['learning_curve'][-1]['f_frame8_adapted']:.2f} | {r['acting_on']} | {u['median']:.2f}, {u['max']:.2f}; {c['median']:.2f}, {c['max']:.2f} |")
    lines.append("| paper Depth-AO | - | " + " / ".join(f"{v:.2f}" for v in PAPER_TABLE1["0.6"]["depth-ao"]) + " | | | | |")
    return "\n".join(lines)


def _shown(value):
    """A config value for the JSON: paths inside the repository relative to it (no machine path)."""
    if not isinstance(value, Path):
        return value
    return str(value.relative_to(REPO)) if value.is_relative_to(REPO) else str(value)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_adapt", description=__doc__.split("\n\n")[0])
    d = BenchAdaptConfig()
    ap.add_argument("--user-seeds", type=int, nargs="+", default=list(d.user_seeds))
    ap.add_argument("--trials", type=int, default=d.trials)
    ap.add_argument("--adapt-first", type=int, default=d.adapt_first)
    ap.add_argument("--human", type=Path, default=None, help="a real operator's session (sim.record --kinematics DIR)")
    ap.add_argument("--human-adapt-first", type=int, default=d.human_adapt_first)
    ap.add_argument("--checkpoint", type=Path, default=d.checkpoint)
    ap.add_argument("--cache", type=Path, default=d.cache, help="where the recorded sessions are kept")
    ap.add_argument("--json", type=Path, default=None)
    cfg = BenchAdaptConfig(**vars(ap.parse_args(argv)))
    torch.set_num_threads(1)
    rows = [run_session(cfg, f"user-seed {k}", recorded_user(cfg, k), cfg.adapt_first) for k in cfg.user_seeds]
    if cfg.human is not None:
        rows.append(run_session(cfg, "real reaches (motion capture)", cfg.human, cfg.human_adapt_first))
    step = streaming_step_ms(cfg)
    mean = np.mean([r["f06_adapted"] for r in rows if r["session"].startswith("user-seed")], axis=0)
    print(summary_table(rows))
    print(f"simulated users, mean f at frames {TABLE_FRAMES}: " + " ".join(f"{mean[k - 1]:.2f}" for k in TABLE_FRAMES))
    print(f"streaming step: {step['median_ms']:.2f} ms median, {step['p90_ms']:.2f} ms p90 wall; "
          f"{step['cpu_median_ms']:.2f} ms median, {step['cpu_p90_ms']:.2f} ms p90 CPU")
    if cfg.json is not None:
        cfg.json.parent.mkdir(parents=True, exist_ok=True)
        cfg.json.write_text(json.dumps({"config": {k: _shown(v) for k, v in dataclasses.asdict(cfg).items()},
                                        "adapt_config": dataclasses.asdict(AdaptConfig()), "sessions": rows,
                                        "mean_f06_simulated": mean.tolist(), "streaming_step": step}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
