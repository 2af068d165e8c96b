"""Does the live loop keep pace with a 30 fps source? (issue 27)

    python benchmarks/bench_live.py [--trials 5] [--seed 100] [--recordings DIR] [--views] [--rerun] [--estimator NAME] [--json OUT]

Plays fresh reaches of the held-out simulated user (or ``--recordings DIR``) as the live source of
``scenarios.live`` (no page; ``--views`` renders the page's images as if one watched, at the default
4 per second; ``--rerun`` also writes a Rerun recording) through proactive episodes with the shipped
IEN, and prints per episode: the re-targets, the lag (wall clock minus simulated clock, in camera
frames) at each estimator step -- median and max --, the frame-to-command latency (the channel's
simulated latency included), the wall spent planning before t = 0 (the rest plans) and after it
(re-targets and confirmations not planned ahead: beside the loop on the live console's wall clock,
``control.plan_beside``), and the longest one control tick held the loop.
Targets: median lag <= 1 frame, max <= 3 frames (issue 27); lag max <= 1 frame, no tick above one
camera frame (33 ms; issue 33).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from scenarios import live
from scenarios.config import PickupConfig
from scenarios.live_server import LiveHub
from scenarios.pickup import load_trials
from sim.cli import one_thread_per_process


def make_recordings(trials: int, seed: int, folder: Path) -> Path:
    from sim.recording import save_trial

    for i, trial in enumerate(load_trials(PickupConfig.of(trials=trials, seed=seed))):
        save_trial(folder / f"trial_{i:05d}.npz", trial)
    return folder


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--recordings", type=Path, default=None)
    ap.add_argument("--views", action="store_true", help="render the page's images as if a page watched")
    ap.add_argument("--rerun", action="store_true", help="also write a Rerun recording (its cost)")
    ap.add_argument("--estimator", default="ien", help="the robot's estimator (default the shipped IEN, as the "
                    "bench has always measured; live's own default is auto)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    one_thread_per_process()  # (as scenarios.live's main: one PyTorch / BLAS thread)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.recordings or make_recordings(args.trials, args.seed, Path(tmp))
        argv = ["--source", str(folder), "--trials", str(args.trials), "--no-server", "--seed", str(args.seed),
                "--estimator", args.estimator]
        if args.rerun:
            argv += ["--rerun", str(Path(tmp) / "bench.rrd")]
        cfg, opts = live.parse_args(argv)
        hub = LiveHub()
        hub.watchers = 1 if args.views else 0  # (LiveView renders only while a page watches)
        t0 = time.perf_counter()
        result = live.run(cfg, opts, hub=hub)
        wall = time.perf_counter() - t0
        rrd_mb = (Path(tmp) / "bench.rrd").stat().st_size / 1e6 if args.rerun else None
    rows = []
    print(f"\n{'trial':>5} {'re-targets':>10} {'lag median':>10} {'lag max':>8} {'f2c median ms':>13} {'f2c max ms':>10} "
          f"{'plan before t0 s':>16} {'plan after t0 s':>15} {'longest tick ms':>15} {'CPU s / sim s':>13} {'stalled s':>9}  kept pace")
    for ep in result["episodes"]:
        lv = ep["live"]
        after_t0 = ep["control"]["plan_wall_s"] - lv["prepare_wall_s"]  # (beside the loop on the wall clock)
        rows.append({"trial": ep["trial"], "retargets": ep["retargets"], "lag_median": lv["lag_frames"]["median"],
                     "lag_max": lv["lag_frames"]["max"], "f2c_median_ms": lv["frame_to_command_ms"]["median"],
                     "f2c_max_ms": lv["frame_to_command_ms"]["max"], "prepare_wall_s": lv["prepare_wall_s"],
                     "plan_after_t0_s": round(after_t0, 3), "tick_wall_max_ms": lv["tick_wall_max_ms"], "cpu_per_sim_s": lv["cpu_per_sim_s"],
                     "stalled_wall_s": lv["stalled_wall_s"], "stalled_ticks": lv["stalled_ticks"],
                     "loop_cpu_s": lv["loop_cpu_s"], "loop_wall_s": lv["loop_wall_s"], "loop_sim_s": lv["loop_sim_s"],
                     "kept_pace": lv["kept_pace"], "completion_s": ep["completion_s"]})
        r = rows[-1]
        print(f"{r['trial']:>5} {r['retargets']:>10} {r['lag_median']:>10.2f} {r['lag_max']:>8.2f} {r['f2c_median_ms']:>13} "
              f"{r['f2c_max_ms']:>10} {r['prepare_wall_s']:>16.2f} {r['plan_after_t0_s']:>15.2f} {r['tick_wall_max_ms']:>15.1f} {r['cpu_per_sim_s']:>13.2f} {r['stalled_wall_s']:>9.2f}  "
              f"{r['kept_pace']}")
    no_retarget = [r for r in rows if r["retargets"] == 0]
    summary = {"episodes": len(rows), "kept_pace": sum(r["kept_pace"] for r in rows),
               "lag_median_of_medians": float(np.median([r["lag_median"] for r in rows])),
               "lag_max": float(max(r["lag_max"] for r in rows)),
               "tick_wall_max_ms": float(max(r["tick_wall_max_ms"] for r in rows)),
               "no_retarget_episodes": len(no_retarget),
               "no_retarget_lag_max": float(max((r["lag_max"] for r in no_retarget), default=float("nan"))),
               "views": args.views, "rerun": args.rerun, "rrd_mb": rrd_mb, "wall_s": round(wall, 1),
               "load_1min": os.getloadavg()[0], "cpus": os.cpu_count()}
    print(f"\nkept pace (median <= 1, max <= 3 frames): {summary['kept_pace']} of {len(rows)} episodes; "
          f"max lag {summary['lag_max']:.2f} frames; longest tick {summary['tick_wall_max_ms']:.1f} ms; episodes without re-targets: {len(no_retarget)}, their max lag "
          f"{summary['no_retarget_lag_max']:.2f} frames; wall {wall:.0f} s, load {summary['load_1min']:.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps({"summary": summary, "episodes": rows}, indent=2))


if __name__ == "__main__":
    main()
