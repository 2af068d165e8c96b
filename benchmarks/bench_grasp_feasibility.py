"""Grasp feasibility (issue 26): how each confirmed goal's rest plan -- the plan a reactive robot
executes -- is found, and why it is not, over the trials of a recorded session or fresh reaches.

    nice python -m benchmarks.bench_grasp_feasibility --recordings /tmp/s16 [--trials 60] [--all-cups] [--json OUT]
    nice python -m benchmarks.bench_grasp_feasibility --seed 100 --trials 10

Per trial the robot perceives the scene (learned affordances, as the pickup scenario) and plans the
user's confirmed cup and grasp from rest (``PickSession.rest_plan``: the grasp, its substitute,
then both over the wider base grid). Counted: plans by the standard search (the grasp asked or its
substitute) and by the wide one, and the failures by physical cause
(``control.grasp_search.CAUSES``); every failure is listed with its message. ``--all-cups``: every
perceived cup by its predicted grasp too. Wall times are this machine's, under its load.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path


def plan_trial(trial: dict, models, all_cups: bool) -> list[dict]:
    from control.executor import PickExecutor
    from control.session import PickSession
    from scenarios.episode import confirmed_cup_of, perceive, scene_config_from_trial
    from sim.scene import TableScene

    with TableScene(scene_config_from_trial(trial)) as scene:
        obs = scene.reset(int(trial["scene_seed"]))
        percept = perceive(obs, models.affordance_net, "learned")
        confirmed = confirmed_cup_of(trial, percept.cup_bboxes_px)
        goals = [(confirmed, str(trial["grasp_type"]), True)]
        if all_cups:
            goals += [(i, percept.grasp_affordance[i], False) for i, e in enumerate(percept.estimates)
                      if e is not None and i != confirmed]
        session = PickSession(PickExecutor(scene), percept.estimates)
        out = []
        try:
            for cup, grasp, is_confirmed in goals:
                t0 = time.perf_counter()
                if percept.estimates[cup] is None:
                    out.append({"cup": cup, "grasp": grasp, "confirmed": is_confirmed, "success": False,
                                "cause": "not_perceived", "message": "cup not perceived", "wall_s": 0.0})
                    continue
                plan = session.rest_plan(cup, grasp)
                out.append({"cup": cup, "grasp": grasp, "confirmed": is_confirmed, "success": plan.success,
                            "affordance": plan.affordance, "search": plan.search, "cause": plan.cause,
                            "message": plan.message, "wall_s": time.perf_counter() - t0,
                            "base_xyyaw": None if plan.base_xyyaw is None else [float(v) for v in plan.base_xyyaw]})
        finally:
            session.close()
        return out


def how(row: dict) -> str:
    if not row["success"]:
        return f"failed: {row['cause'] or 'unknown'}"
    way = "substituted" if row["affordance"] != row["grasp"] else "as asked"
    return f"{row['search']} search, {way}"


def main(argv: list[str] | None = None) -> int:
    from scenarios.config import PickupConfig
    from scenarios.pickup import load_models, load_trials

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=Path, default=None, help="a folder of trial .npz (else fresh reaches)")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--only", type=int, nargs="+", default=None, help="only these trial indices")
    ap.add_argument("--all-cups", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    cfg = PickupConfig.of(reactive=True, trials=args.trials, seed=args.seed, recordings=args.recordings)
    models = load_models(cfg)
    trials = load_trials(cfg)
    rows = []
    for i, trial in enumerate(trials):
        if args.only and i not in args.only:
            continue
        for row in plan_trial(trial, models, args.all_cups):
            row["trial"] = i
            rows.append(row)
            print(f"trial {i} cup {row['cup']} {row['grasp']:6s} {'confirmed' if row['confirmed'] else 'other':9s} "
                  f"{how(row)} wall {row['wall_s']:.1f} s" + ("" if row["success"] else f" -- {row['message']}"),
                  file=sys.stderr, flush=True)
    counts = {kind: collections.Counter(how(r) for r in rows if r["confirmed"] == (kind == "confirmed"))
              for kind in ("confirmed", "other")}
    for kind, c in counts.items():
        if c:
            print(f"{kind} goals ({sum(c.values())}): " + ", ".join(f"{k} {n}" for k, n in sorted(c.items())))
    for r in rows:
        if not r["success"]:
            print(f"  trial {r['trial']} cup {r['cup']} {r['grasp']}: {r['message']}")
    if args.json is not None:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                         "counts": {k: dict(c) for k, c in counts.items()}, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()  # (this process's; the episodes' CLIs set the same)
    raise SystemExit(main())
