"""Where one pickup episode's planning goes: every grasp search it runs, with its counted work.

    python -m benchmarks.bench_plans [--seed 300] [--trial 7] [--mode proactive] [--json OUT]

Runs trial ``--trial`` of ``python -m scenarios.pickup --seed S`` (default settings but
``--serial-planning``, so that every plan is made in this process, where it is counted; the
shipped planner experience restored first, as a fresh process has it) and prints one line per
``PickExecutor.plan_pick`` call: the cup and grasp affordance, from a standstill or from a moving state,
the outcome, IK calls and iterations, collision queries, and wall time; then the episode's
completion and wall time, and how much of the planning was for the user's cup and how much for
the others (early commits to a wrong cup and their re-targets). IK iterations and queries are deterministic (the same on any machine
and load); wall times are not. docs/notes/issue-7.md uses it for the slow episodes' searches.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

from control import executor as executor_module
from control.executor import restore_via_library
from control.experience import shipped_experience
from scenarios import pickup


@dataclass
class PlansConfig:
    seed: int = 300
    trial: int = 7
    mode: str = "proactive"
    json: Path | None = None


def serial_episode(seed: int, trial: int) -> tuple[pickup.PickupConfig, dict, pickup.Models]:
    """The scenario's settings, trial ``trial`` of seed ``seed`` and the models, for one episode
    whose planning all happens in this process (``--serial-planning``: with the plan-ahead worker
    some plans would be made, and go uncounted, in another; the plans are the same), with the
    shipped planner experience restored."""
    run_cfg = pickup.parse_args(["--seed", str(seed), "--trials", str(trial + 1), "--serial-planning"])
    models, trials = pickup.load_models(run_cfg), pickup.load_trials(run_cfg)
    restore_via_library(shipped_experience())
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

    plans = []
    plan_pick = executor_module.PickExecutor.plan_pick

    def counted(self, est, affordance, start_dofs, cup_index, *args, **kwargs):
        estimates = args[0] if args else kwargs["estimates"]
        velocity = args[1] if len(args) > 1 else kwargs.get("start_velocity")
        checker = self.checker_for(estimates)  # the one plan_pick uses (built once per perception)
        q0, it0, calls0, t0 = checker.n_queries, self.kin.n_iterations, self.stats["ik_calls"], time.perf_counter()
        plan = plan_pick(self, est, affordance, start_dofs, cup_index, *args, **kwargs)
        row = {"cup": int(cup_index), "affordance": affordance,
               "from_standstill": velocity is None or not any(abs(float(v)) > 1e-9 for v in velocity),
               "success": bool(plan.success), "ik_calls": self.stats["ik_calls"] - calls0,
               "ik_iterations": self.kin.n_iterations - it0, "collision_queries": checker.n_queries - q0,
               "wall_s": time.perf_counter() - t0, "message": "planned" if plan.success else plan.message}
        plans.append(row)
        planned[id(plan)] = (plan, row)
        print(f"  plan cup {row['cup']} {affordance:6s} {'still ' if row['from_standstill'] else 'moving'} "
              f"{'ok  ' if plan.success else 'FAIL'} IK calls {row['ik_calls']:5d} iterations {row['ik_iterations']:6d} "
              f"queries {row['collision_queries']:6d} "
              f"wall {row['wall_s']:.2f} s" + ("" if plan.success else f"  ({plan.message[:70]})"), flush=True)
        return plan

    # a re-target's plan from the moving state is polished (straightening, blend previews)
    # after plan_pick returns, if at all (PickSession.set_goal): that work is the plan's too
    polish_reach = executor_module.PickExecutor.polish_reach
    planned: dict[int, tuple] = {}  # id(plan) -> (plan, its row)

    def counted_polish(self, plan, estimates, *args, **kwargs):
        if id(plan) not in planned:  # (inside plan_pick: counted with it)
            return polish_reach(self, plan, estimates, *args, **kwargs)
        row = planned[id(plan)][1]
        checker = self.checker_for(estimates)
        q0, t0 = checker.n_queries, time.perf_counter()
        polish_reach(self, plan, estimates, *args, **kwargs)
        queries, wall = checker.n_queries - q0, time.perf_counter() - t0
        row["collision_queries"] += queries
        row["wall_s"] += wall
        print(f"  polish of that cup {row['cup']} plan: queries {queries:6d} wall {wall:.2f} s", flush=True)
        return plan

    executor_module.PickExecutor.plan_pick = counted
    executor_module.PickExecutor.polish_reach = counted_polish
    try:
        t0 = time.perf_counter()
        ep = pickup.run_episode(trial, cfg.trial, cfg.mode, run_cfg, models)
        wall = time.perf_counter() - t0
    finally:
        executor_module.PickExecutor.plan_pick = plan_pick
        executor_module.PickExecutor.polish_reach = polish_reach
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
    raise SystemExit(main())
