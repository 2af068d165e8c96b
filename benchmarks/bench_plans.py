"""Where one pickup episode's planning goes: every grasp search it runs, with its counted work.

    python -m benchmarks.bench_plans [--seed 300] [--trial 7] [--mode proactive] [--json OUT]

Runs trial ``--trial`` of ``python -m scenarios.pickup --seed S`` (default settings but
``--serial-planning``, so that every plan is made in this process, where it is counted; the
planner starting from the shipped experience, as every episode's does) and prints one line per
``PickExecutor.plan_pick`` call (observed through ``control.hooks.PlanningHooks``): the cup and grasp affordance, from a standstill or from a moving state,
the outcome, IK calls and iterations, collision queries, and wall time; then the episode's
completion and wall time, and how much of the planning was for the user's cup and how much for
the others (early commits to a wrong cup and their re-targets). IK iterations and queries are deterministic (the same on any machine
and load); wall times are not. Issue 7's notes (`git show 929d4e7:docs/notes/issue-7.md`) used it for the slow episodes' searches.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

from control.hooks import PlanningHooks, PlanRecord
from scenarios import episode, pickup


@dataclass
class PlansConfig:
    seed: int = 300
    trial: int = 7
    mode: str = "proactive"
    json: Path | None = None


def serial_episode(seed: int, trial: int) -> tuple[pickup.PickupConfig, dict, episode.Models]:
    """The scenario's settings, trial ``trial`` of seed ``seed`` and the models, for one episode
    whose planning all happens in this process (``--serial-planning``: with the plan-ahead worker
    some plans would be made, and go uncounted, in another; the plans are the same), with the
    shipped planner experience (every episode's planner starts from it)."""
    run_cfg = pickup.parse_args(["--seed", str(seed), "--trials", str(trial + 1), "--serial-planning"])
    models, trials = pickup.load_models(run_cfg), pickup.load_trials(run_cfg)
    return run_cfg, trials[trial], models


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=PlansConfig.seed)
    ap.add_argument("--trial", type=int, default=PlansConfig.trial)
    ap.add_argument("--mode", choices=("reactive", "proactive", "oracle", "hedge"), default=PlansConfig.mode)
    ap.add_argument("--json", type=Path, default=None)
    cfg = PlansConfig(**vars(ap.parse_args(argv)))
    if cfg.trial < 0:
        ap.error("--trial must be >= 0")
    run_cfg, trial, models = serial_episode(cfg.seed, cfg.trial)

    plans: list[dict] = []
    by_plan: dict[int, dict] = {}  # PickPlan id -> its row (a polish adds to the plan's row)

    def observe(record: PlanRecord) -> None:
        if record.stage == "polish" and record.plan_id in by_plan:
            row = by_plan[record.plan_id]
            row["collision_queries"] += record.collision_queries
            row["wall_s"] += record.wall_s
            print(f"  polish of that cup {row['cup']} plan: queries {record.collision_queries:6d} "
                  f"wall {record.wall_s:.2f} s", flush=True)
            return
        row = {"cup": record.cup, "affordance": record.affordance, "from_standstill": record.from_standstill,
               "success": record.success, "ik_calls": record.ik_calls, "ik_iterations": record.ik_iterations,
               "collision_queries": record.collision_queries, "wall_s": record.wall_s, "message": record.message}
        plans.append(row)
        by_plan[record.plan_id] = row
        print(f"  plan cup {row['cup']} {row['affordance']:6s} {'still ' if row['from_standstill'] else 'moving'} "
              f"{'ok  ' if row['success'] else 'FAIL'} IK calls {row['ik_calls']:5d} iterations {row['ik_iterations']:6d} "
              f"queries {row['collision_queries']:6d} wall {row['wall_s']:.2f} s"
              + ("" if row["success"] else f"  ({row['message'][:70]})"), flush=True)

    t0 = time.perf_counter()
    ep = episode.run_episode(trial, cfg.trial, cfg.mode, run_cfg, models, hooks=PlanningHooks(plans=[observe]))
    wall = time.perf_counter() - t0
    print(f"seed {cfg.seed} trial {cfg.trial} {cfg.mode}: completion {ep['completion_s']} s, wall {wall:.2f} s, "
          f"{len(plans)} plans, IK iterations {sum(p['ik_iterations'] for p in plans)}, "
          f"planning wall {sum(p['wall_s'] for p in plans):.2f} s")
    # the plans for the user's cup, and for the others (early commits to a wrong cup, re-targets)
    target = ep.get("target_perceived")  # (the plans number the cups as perceived)
    other = [p for p in plans if p["cup"] != target]
    print(f"  for the target (perceived cup {target}): {len(plans) - len(other)} plans, "
          f"{sum(p['wall_s'] for p in plans if p not in other):.2f} s; for other cups: {len(other)} plans, "
          f"{sum(p['wall_s'] for p in other):.2f} s, IK iterations {sum(p['ik_iterations'] for p in other)}")
    if cfg.json:
        cfg.json.write_text(json.dumps({"config": {**vars(cfg), "json": str(cfg.json)}, "completion_s": ep["completion_s"],
                                        "target_perceived": ep.get("target_perceived"), "wall_s": wall, "plans": plans}, indent=1))
    return 0


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()  # (this process's; the episodes' CLIs set the same)
    raise SystemExit(main())
