"""How long the arm's reach to the pre-grasp takes, on the pickup scenario's held-out trials.

    python -m benchmarks.bench_reach [--seeds 100 200 300 400 500] [--trials 10] [--json OUT]

For every trial: the scene as the robot perceives it (learned affordances, as in
``scenarios.pickup``), the planner starting from the shipped experience, and the plan from rest for
the confirmed cup and grasp (``PickSession.rest_plan``, the plan a reactive or oracle
episode executes). Its reach is then previewed exactly as it will be executed (the same
Ruckig loop, each via's blend) and compared with the straight joint segment start ->
pre-grasp (no obstacles: the lower bound a via path pays against). The reach is the longest
part of a pick, so it sets most of what a reactive episode takes after the confirmation.
Prints one line per trial and the mean / median / max.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from control.executor import PickExecutor
from control.motion import CONTROL_DT_S
from control.session import PickSession
from scenarios.episode import confirmed_cup_of, perceive, scene_config_from_trial
from scenarios.pickup import load_models, load_trials, parse_args
from sim.scene import TableScene


def reach_of_trial(trial: dict, models, cfg) -> dict:
    with TableScene(scene_config_from_trial(trial)) as scene:
        obs = scene.reset(int(trial["scene_seed"]))
        percept = perceive(obs, models.affordance_net, cfg.affordance.labels)
        executor = PickExecutor(scene)
        cup = confirmed_cup_of(trial, percept.cup_bboxes_px)
        session = PickSession(executor, percept.estimates)
        t0 = time.perf_counter()
        plan = session.rest_plan(cup, str(trial["grasp_type"]))
        row = {"planned": bool(plan.success), "plan_wall_s": time.perf_counter() - t0}
        if not plan.success:
            return row | {"message": plan.message}
        start, targets = executor.current_dofs(), plan.reach_targets()
        checker = executor.reach_checker(percept.estimates, cup)
        ticks, _ = executor.reach.preview_clear(checker, start, None, None, targets, plan.blend_rad,
                                                executor.cfg.clearance.plan_m)
        return row | {"reach_s": ticks * CONTROL_DT_S, "straight_s": executor.reach.path_duration_s([start, targets[-1]]),
                      "vias": len(plan.dofs_via), "blend_rad": list(plan.blend_rad), "affordance": plan.affordance}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 200, 300, 400, 500])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = {}
    for seed in args.seeds:
        cfg = parse_args(["--seed", str(seed), "--trials", str(args.trials)])
        models = load_models(cfg)
        for i, trial in enumerate(load_trials(cfg)):
            row = reach_of_trial(trial, models, cfg)
            rows[f"{seed}-{i}"] = row
            shown = {k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}
            print(f"seed {seed} trial {i}: {shown}", flush=True)
    reach = np.array([r["reach_s"] for r in rows.values() if r["planned"]])
    straight = np.array([r["straight_s"] for r in rows.values() if r["planned"]])
    print(f"reach (as executed) over {len(reach)} planned of {len(rows)}: mean {reach.mean():.2f} s, "
          f"median {np.median(reach):.2f} s, max {reach.max():.2f} s; straight segment mean {straight.mean():.2f} s")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()  # (this process's; the episodes' CLIs set the same)
    main()
