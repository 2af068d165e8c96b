"""Pickup scenario targets: time saved by proactive control, and how it moves with latency
and th_target.

    python benchmarks/bench_pickup.py [--trials 50] [--latencies 0 150 300 500] [--th 0.6 0.8] [--json OUT]

Runs reactive, proactive and oracle on the same fresh reaches of the held-out simulated user
(plus hedge with ``--hedge``) at the default settings, then the latency / threshold sweep
(reactive, proactive and oracle at the first threshold; at the other thresholds only
proactive runs, compared with the same trials' reactive and oracle episodes, which do not
depend on th_target), and prints one line per setting. Targets (issue 7): proactive
>= 25 % shorter than reactive on average, >= 80 % of the oracle's saving, success >= 95 %,
zero wrong-cup grasps, <= 3 s wall per episode.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from scenarios.pickup import PickupConfig, run
from scenarios.report import aggregate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--latencies", type=float, nargs="+", default=[0.0, 150.0, 300.0, 500.0])
    ap.add_argument("--th", type=float, nargs="+", default=[0.6, 0.8])
    ap.add_argument("--hedge", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    baselines: dict[float, list[dict]] = {}  # latency -> reactive and oracle episodes
    for th in args.th:
        for latency in args.latencies:
            t0 = time.perf_counter()
            first = latency not in baselines
            cfg = PickupConfig.of(compare=True, reactive=first, proactive=True, oracle=first,
                               hedge=args.hedge and th == args.th[0] and latency == 150.0,
                               trials=args.trials, seed=args.seed, th_target=th, latency_ms=latency)
            result = run(cfg)
            if first:
                baselines[latency] = [e for e in result["episodes"] if e["mode"] in ("reactive", "oracle")]
            episodes = [*baselines[latency], *(e for e in result["episodes"] if e["mode"] not in ("reactive", "oracle"))]
            wall = [e["wall_s"] for e in result["episodes"]]
            m = aggregate(episodes)
            row = {"th_target": th, "latency_ms": latency, "modes": m,
                   "wall_s_per_episode": sum(wall) / len(wall), "sweep_wall_s": time.perf_counter() - t0}
            rows.append(row)
            pro = m.get("proactive", {})
            print(f"th {th:.1f} latency {latency:5.0f} ms | reactive {m['reactive']['completion_s']['mean']:.2f} s | "
                  f"oracle {m['oracle']['completion_s']['mean']:.2f} s | proactive "
                  f"{pro['completion_s']['mean']:.2f} s saved {pro.get('time_saved_vs_reactive_pct')} % "
                  f"(oracle share {pro.get('oracle_share')}) success {pro.get('success_rate')} "
                  f"wrong cup {pro.get('wrong_cup_grasps')} | wall {row['wall_s_per_episode']:.1f} s/episode",
                  flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=str))


if __name__ == "__main__":
    main()
