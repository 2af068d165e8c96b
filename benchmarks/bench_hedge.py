"""Hedge's wall against proactive's on the same trials, and the decisions both make (issue 26).

    nice python -m benchmarks.bench_hedge --seed 200 --trials 10 [--only 1 6] [--json OUT]
    python -m benchmarks.bench_hedge --same BEFORE.json AFTER.json   # the decisions of two runs identical?

Runs hedge and proactive (the shipped IEN, default settings) on the seed's fresh reaches (made
once, as ``bench_estimators`` does), one episode after the other in this process, and prints per
episode the decisions (completion, commit, wrong commits, re-targets, base path, the grasp) and the
wall, then the median wall per mode and hedge's median over proactive's, pairwise per trial too.
``--same`` compares two runs' JSON: every episode's decisions equal (wall aside).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

DECISIONS = ("success", "completion_s", "commit_s", "commit_frame", "wrong_commits", "retargets", "path_length_m",
             "grasp_used", "confirmation_arrived_s")


def decisions(ep: dict) -> dict:
    out = {k: ep.get(k) for k in DECISIONS}
    out["goal"] = ep.get("control", {}).get("goal")
    out["grasp_way"] = ep.get("control", {}).get("grasp_way")
    return out


def same(a: Path, b: Path) -> int:
    ea, eb = (json.loads(p.read_text())["episodes"] for p in (a, b))
    key = lambda e: (e["mode"], e["trial"])  # noqa: E731
    da, db = ({key(e): decisions(e) for e in eps} for eps in (ea, eb))
    both = sorted(set(da) & set(db))  # (mode, trial) run in both
    diff = [k for k in both if da[k] != db[k]]
    for k in diff:
        print(f"{k}: {da[k]} != {db[k]}")
    print(f"{len(both)} episodes in both runs ({len(da)} / {len(db)} in each); "
          f"{'identical decisions' if not diff else f'{len(diff)} differ'}")
    return 1 if diff or not both else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=200)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--only", type=int, nargs="+", default=None)
    ap.add_argument("--modes", nargs="+", default=["hedge", "proactive"])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--same", type=Path, nargs=2, default=None)
    args = ap.parse_args(argv)
    if args.same:
        return same(*args.same)
    from benchmarks.bench_estimators import BenchConfig, make_trials
    from control.config import ExecutorConfig
    from control.hooks import PlanningHooks
    from scenarios.config import PickupConfig
    from scenarios.episode import run_episode
    from scenarios.pickup import load_models
    from sim.recording import load_trial

    files = make_trials((args.seed, args.trials, BenchConfig.cache))
    indices = args.only or list(range(args.trials))
    cfg = PickupConfig.of(compare=True, hedge=True, proactive=True, trials=args.trials, seed=args.seed)
    models = load_models(cfg)
    episodes = []
    for i in indices:
        trial = load_trial(files[i])
        for mode in args.modes:
            records = []
            ep = run_episode(trial, i, mode, cfg, models, hooks=PlanningHooks(plans=[records.append]))
            ex_cfg = ExecutorConfig()
            # this process's planning work (seconds of the reference machine: load-independent)
            ep["parent_plan_work_s"] = sum(r.collision_queries * ex_cfg.budget.query_cost_s + r.ik_iterations
                                           * ex_cfg.budget.ik_iteration_cost_s for r in records)
            ep["parent_plans"] = [f"{r.stage} {r.cup} {r.affordance}{'' if r.success else ' (failed)'}" for r in records]
            episodes.append(ep)
            d = decisions(ep)
            print(f"trial {i} {mode:9s} wall {ep['wall_s']:6.2f} s plan wall {ep['control']['plan_wall_s']:6.2f} s "
                  f"(this process's plan work {ep['parent_plan_work_s']:5.2f} s: {ep['parent_plans']}) "
                  f"| completion {d['completion_s']} commit {d['commit_s']} wrong {d['wrong_commits']} "
                  f"re-targets {d['retargets']} path {d['path_length_m']:.3f} grasp {d['grasp_used']}",
                  file=sys.stderr, flush=True)
    wall = {m: [e["wall_s"] for e in episodes if e["mode"] == m] for m in args.modes}
    medians = {m: statistics.median(w) for m, w in wall.items() if w}
    print("median wall: " + ", ".join(f"{m} {v:.2f} s" for m, v in medians.items()))
    work = {m: statistics.median(e["parent_plan_work_s"] for e in episodes if e["mode"] == m) for m in medians}
    print("median planning work in this process: " + ", ".join(f"{m} {v:.2f} s" for m, v in work.items()))
    if {"hedge", "proactive"} <= set(medians):
        ratios = [h / p for h, p in zip(wall["hedge"], wall["proactive"])]
        print(f"hedge / proactive: median of walls {medians['hedge'] / medians['proactive']:.2f}, "
              f"per trial {[round(r, 2) for r in ratios]} (median {statistics.median(ratios):.2f})")
    if args.json is not None:
        args.json.write_text(json.dumps({"seed": args.seed, "trials": indices, "median_wall_s": medians,
                                         "episodes": episodes}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()  # (this process's; the episodes' CLIs set the same)
    raise SystemExit(main())
