"""The planner's collision checker on the questions of a real pickup episode: speed and agreement.

    python -m benchmarks.bench_checker [--seed 100] [--trial 4] [--json OUT]

Runs one proactive episode of the pickup scenario (held-out user, default settings; seed 100
trial 4 by default), records every question the planner asks ``ClearanceChecker.clearance``
(configuration, query radius, with or without the target, target, slack), then asks each
distinct question afresh (memory cleared) of a new checker built on the same perceived cups,
and of the same geometry in PyBullet (``control.collision_reference.PyBulletClearance``: one
``getClosestPoints`` per obstacle body, slower than the single-multibody PyBullet checker the
planner used before, 235 us per question). Prints microseconds per question for both and the
distribution of |Coal - PyBullet|.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from control.collision_reference import PyBulletClearance
from control.hooks import PlanningHooks
from scenarios.episode import run_episode
from scenarios.pickup import load_models, load_trials, parse_args


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--trial", type=int, default=4)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    # 1. one proactive episode, every clearance question recorded
    cfg = parse_args(["--seed", str(args.seed), "--trials", str(args.trial + 1)])
    models, trials = load_models(cfg), load_trials(cfg)
    asked, checkers = [], []

    def record(checker, dofs, query_m, with_target, answer):
        if checker not in checkers:
            checkers.append(checker)
        asked.append((np.asarray(dofs, float).copy(), query_m, with_target, checker.target, checker.target_slack_m))

    episode = run_episode(trials[args.trial], args.trial, "proactive", cfg, models,
                          hooks=PlanningHooks(clearance_queries=[record]))
    if len(checkers) != 1:
        raise SystemExit(f"expected one checker in the episode, got {len(checkers)}")
    distinct = {}
    for q in asked:
        distinct.setdefault((q[0].tobytes(), *q[1:]), q)
    questions = list(distinct.values())

    # 2. each distinct question afresh, of Coal and of PyBullet
    checker = checkers[0]
    reference = PyBulletClearance(checker)
    coal_s = pybullet_s = 0.0
    diffs = []
    for dofs, query_m, with_target, target, slack in questions:
        checker.set_target(target)
        checker.target_slack_m = slack
        checker.forget()
        t0 = time.perf_counter()
        got = checker.clearance(dofs, query_m, with_target)
        t1 = time.perf_counter()
        expected = reference.clearance(dofs, query_m, with_target)
        t2 = time.perf_counter()
        coal_s += t1 - t0
        pybullet_s += t2 - t1
        diffs.append(got - expected)
    reference.close()
    diffs = np.abs(np.array(diffs))
    n = len(questions)
    out = {"seed": args.seed, "trial": args.trial, "episode_wall_s": episode["wall_s"], "questions": len(asked),
           "distinct_questions": n, "coal_us_per_question": 1e6 * coal_s / n,
           "pybullet_us_per_question": 1e6 * pybullet_s / n,
           "abs_diff_mm": {"mean": 1e3 * float(diffs.mean()), "p99": 1e3 * float(np.quantile(diffs, 0.99)),
                           "max": 1e3 * float(diffs.max())}}
    print(f"seed {args.seed} trial {args.trial}: {len(asked)} questions, {n} distinct; "
          f"Coal {out['coal_us_per_question']:.0f} us, PyBullet {out['pybullet_us_per_question']:.0f} us per question; "
          f"|Coal - PyBullet| mean {out['abs_diff_mm']['mean']:.3f} mm, p99 {out['abs_diff_mm']['p99']:.3f} mm, "
          f"max {out['abs_diff_mm']['max']:.3f} mm")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()  # (this process's; the episodes' CLIs set the same)
    raise SystemExit(main())
