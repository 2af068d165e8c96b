"""What planning below the hardware limits buys and costs (issue 26): the same episodes with
Ruckig at several fractions of the torso / arm velocity and acceleration limits.

    nice python -m benchmarks.bench_margin --seed 200 --trials 10 [--modes reactive] [--margins 1.0 0.9]
                                           [--estimator ien] [--json OUT]

Per margin: the episodes with a limit violation and their ticks (which limits), the largest
measured joint speed over its URDF limit (``safety.max_velocity_ratio``), the largest arm tracking
error, success and the completion times (mean and median over the trials every margin
completed, and the mean difference to the first margin given).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from benchmarks.bench_estimators import BenchConfig, make_trials
from control.config import ExecutorConfig, MotionMargins
from scenarios.config import PickupConfig
from scenarios.episode import run_episode
from scenarios.pickup import load_models


def run_margin(files: list[Path], mode: str, margin: float, cfg: PickupConfig, models) -> list[dict]:
    from sim.recording import load_trial

    ex_cfg = ExecutorConfig(motion=MotionMargins(velocity_margin=margin, acceleration_margin=margin))
    out = []
    for f in files:
        i = int(f.stem.split("_")[-1])  # (the trial's index in its seed: the channel's jitter seed)
        ep = run_episode(load_trial(f), i, mode, cfg, models, executor_config=ex_cfg)
        s = ep.get("safety", {})
        ep["margin"] = margin
        out.append(ep)
        print(f"margin {margin:.2f} trial {i} {mode:9s} completion {ep['completion_s']} viol {s.get('limit_violations')} "
              f"coll {s.get('collisions')} speed/limit {s.get('max_velocity_ratio', 0):.3f} "
              f"track {s.get('max_tracking_error_rad', 0):.3f} {s.get('violation_kinds')} "
              f"{'ok' if ep['success'] else 'FAILED ' + ep['reason']} wall {ep['wall_s']:.1f} s", file=sys.stderr,
              flush=True)
    return out


def summarise(by_margin: dict[float, list[dict]]) -> dict:
    margins = list(by_margin)
    n = len(next(iter(by_margin.values())))
    common = [i for i in range(n) if all(by_margin[m][i]["success"] for m in margins)]
    first = by_margin[margins[0]]
    rows = {}
    for m in margins:
        eps = by_margin[m]
        t = [eps[i]["completion_s"] for i in common]
        rows[str(m)] = {
            "episodes": len(eps), "success": sum(e["success"] for e in eps),
            "episodes_with_violations": sum(e["safety"]["limit_violations"] > 0 for e in eps),
            "violation_ticks": sum(e["safety"]["limit_violations"] for e in eps),
            "collision_ticks": sum(e["safety"]["collisions"] for e in eps),
            "violation_kinds": sorted(set().union(*(e["safety"]["violation_kinds"] for e in eps))),
            "max_velocity_ratio": max(e["safety"]["max_velocity_ratio"] for e in eps),
            "max_tracking_error_rad": max(e["safety"]["max_tracking_error_rad"] for e in eps),
            "common_trials": len(common),
            "completion_mean_s": statistics.mean(t) if t else None,
            "completion_median_s": statistics.median(t) if t else None,
            "completion_minus_first_mean_s": statistics.mean(
                eps[i]["completion_s"] - first[i]["completion_s"] for i in common) if common else None,
        }
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=200)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--modes", nargs="+", default=["reactive"])
    ap.add_argument("--only", type=int, nargs="+", default=None, help="only these trial indices")
    ap.add_argument("--margins", type=float, nargs="+", default=[1.0, 0.9])
    ap.add_argument("--estimator", default="ien")
    ap.add_argument("--cache", type=Path, default=BenchConfig.cache)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    files = make_trials((args.seed, args.trials, args.cache))
    if args.only:
        files = [files[i] for i in args.only]
    result = {"seed": args.seed, "trials": args.trials, "estimator": args.estimator, "modes": {}}
    for mode in args.modes:
        cfg = PickupConfig.of(**{mode: True}, trials=args.trials, seed=args.seed, estimator=args.estimator)
        models = load_models(cfg)
        by_margin = {m: run_margin(files, mode, m, cfg, models) for m in args.margins}
        rows = summarise(by_margin)
        result["modes"][mode] = {"summary": rows, "episodes": [e for eps in by_margin.values() for e in eps]}
        for m, r in rows.items():
            print(f"{mode:9s} margin {m}: success {r['success']}/{r['episodes']}, violation episodes "
                  f"{r['episodes_with_violations']} ({r['violation_ticks']} ticks {r['violation_kinds']}), collisions "
                  f"{r['collision_ticks']}, max speed/limit {r['max_velocity_ratio']:.3f}, max tracking "
                  f"{r['max_tracking_error_rad']:.3f} rad, completion mean {r['completion_mean_s']} median "
                  f"{r['completion_median_s']} (vs first margin {r['completion_minus_first_mean_s']} s, "
                  f"{r['common_trials']} trials)", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2, default=str))
    return 0


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()  # (this process's; the episodes' CLIs set the same)
    raise SystemExit(main())
