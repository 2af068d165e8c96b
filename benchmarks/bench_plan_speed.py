"""Today's planner on the problems a pickup episode poses (issue 33): wall time and counted work.

    python -m benchmarks.bench_plan_speed [--seeds 2701 2702 2703] [--cups 3] [--trials 2]
        [--max-goals 3] [--ticks 72] [--kinds rest retarget] [--json OUT]

Held-out scenes (``TableScene(SceneConfig(n_cups=...)).reset(seed)``, perceived by the robot's
camera with ground-truth labels, as ``tests/control``; not the study's seeds 100-500), each
perceived cup's predicted grasp (``scenarios.episode.predicted_grasp``), the shipped via
experience (as every episode's planner starts from it). Two kinds of problem:

* ``rest``: ``PickSession.rest_plan(cup, grasp)`` on a fresh session at the start pose (the grasp
  search, its substitutes and the polish of the reach: what the plan-ahead worker computes);
* ``retarget``: cup ``a``'s and cup ``b``'s rest plans made first (as the worker would have), the
  goal set to ``a``, ``--ticks`` control ticks run so the arm moves, then ``set_goal(b)`` timed
  (the join of ``b``'s rest plan, a plan of its own from the moving state, its polish and the
  previews that pick the faster), for every cup ``b`` with ``a`` the cup before it.

Each problem runs ``--trials`` times on a fresh executor (no IK or clearance answer remembered
from a previous trial) without observers, for the wall time; then once more with
``control.hooks.PlanningHooks`` observers that file every computed IK solve and every clearance
query under the planner stage that asked it (read off the Python call stack: ``STAGES``). The
counts are deterministic (each trial's totals are checked equal); wall times are not (2 cores,
shared): the process's CPU time beside them is much less sensitive to other processes' load. Work-seconds: the counts priced at ``PlanningBudget.query_cost_s`` / ``ik_iteration_cost_s``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

import numpy as np

from control.config import ExecutorConfig
from control.executor import PickExecutor
from control.hooks import PlanningHooks
from control.motion import CONTROL_DT_S
from control.perception import estimate_cups
from control.session import PickSession
from scenarios.episode import predicted_grasp
from sim.scene import SceneConfig, TableScene

# the planner functions a question is filed under: the innermost of these on the call stack that
# a rule below names (rules in order; the first whose names are all on the stack wins)
WATCHED = {"join", "reach_ticks_from_here", "_straighten_reach", "via_blends", "_rrt_via", "via_path", "free", "best_first_path",
           "accept", "grasp_clear", "place_base"}
STAGES = [  # (stage, names that must all be on the stack)
    ("join (rest-plan junctions)", {"join"}),
    ("preview from moving state", {"reach_ticks_from_here"}),
    ("polish: straighten", {"_straighten_reach"}),
    ("polish: blends", {"via_blends"}),
    ("reach: RRT-Connect", {"_rrt_via"}),
    ("reach: via library", {"via_path", "best_first_path"}),
    ("reach: via library", {"via_path", "free"}),  # (before the lazy library: its walk's closure)
    ("reach: direct + raised vias", {"via_path"}),
    ("grasp: accept IK solution", {"accept"}),
    ("grasp: grasp pose clear", {"grasp_clear"}),
    ("grasp: base placement IK", {"place_base"}),
]
HAND = "grasp: hand/forearm precheck"  # hand_clearance / forearm_blocked: counted, not observed
REMEMBERED_IK = "IK answered from memory"


def stage_of_stack() -> str:
    names, f = set(), sys._getframe(2)
    while f is not None:
        if f.f_code.co_name in WATCHED and "/control/" in f.f_code.co_filename:
            names.add(f.f_code.co_name)
        f = f.f_back
    return next((stage for stage, need in STAGES if need <= names), "other")


class StageCounter:
    """PlanningHooks observers: queries (and distinct ones) and IK iterations per stage."""

    def __init__(self):
        self.reset()
        self.hooks = PlanningHooks(ik_solves=[self.solve], clearance_queries=[self.query])

    def reset(self) -> None:  # (the problem's own work starts here)
        self.queries, self.iterations = collections.Counter(), collections.Counter()
        self.seen: set = set()
        self.distinct = 0

    def solve(self, kin, target, dofs_init, kwargs, result) -> None:
        self.iterations[stage_of_stack()] += result.iterations

    def query(self, checker, dofs, query_m, with_target, answer) -> None:
        self.queries[stage_of_stack()] += 1
        key = (dofs.tobytes(), query_m, with_target, checker.target, checker.target_slack_m)
        self.distinct += key not in self.seen
        self.seen.add(key)


def scene_goals(scene: TableScene, seed: int, max_cups: int) -> tuple[list, list[tuple[int, str]]]:
    obs = scene.reset(seed)
    estimates = estimate_cups(obs)
    cam_xy = obs["world_T_camera"][:2, 3]
    goals = [(i, predicted_grasp(e, cam_xy)) for i, e in enumerate(estimates) if e is not None]
    return estimates, goals[:max_cups]


def fresh_session(scene: TableScene, seed: int, hooks: PlanningHooks | None) -> PickSession:
    estimates = estimate_cups(scene.reset(seed))  # (the robot back at its start)
    return PickSession(PickExecutor(scene, hooks=hooks), estimates)


def work(s: PickSession) -> dict:
    ex = s.ex
    return {"queries": ex.checker_for(s.estimates).n_queries, "ik_iterations": ex.kin.n_iterations,
            "ik_calls": ex.grasps.ik_calls, **ex.reach.stats, "plans": s.goals.n_plans}


def reach_s(s: PickSession, plan, moving: bool) -> float:
    """The plan's quality: its reach (vias and blends) as executed from the state it was planned
    from (``moving``: the re-target's, else the rest), in simulated seconds (previewed without
    checks: the plan's own previews checked it)."""
    start, (v0, a0) = (s.traj.position, s.goals.preview_state()) if moving else (s.goals.rest_dofs, (None, None))
    ticks, _ = s.ex.reach.preview_clear(None, start, v0, a0, plan.reach_targets(), plan.blend_rad, 0.0)
    return ticks * CONTROL_DT_S


def solve(scene, seed, problem, counter: StageCounter | None = None) -> dict:
    """One problem on a fresh session: its wall time, work counts and outcome (``counter``:
    observers filing the problem's own work by stage)."""
    s = fresh_session(scene, seed, counter.hooks if counter is not None else None)
    start = counter.reset if counter is not None else lambda: None
    try:
        if problem["kind"] == "retarget":
            (a, aff_a), (b, aff_b) = problem["from"], problem["goal"]
            s.rest_plan(a, aff_a), s.rest_plan(b, aff_b)  # (the worker's, before any commit)
            if not s.set_goal(a, aff_a):
                return {"ok": False, "skipped": "first goal failed"}
            for _ in range(problem["ticks"]):
                s.tick()
            moving = not s.traj.finished
            start()
            w0, t0, c0 = work(s), time.perf_counter(), time.process_time()
            ok = s.set_goal(b, aff_b)
            extra = {"moving": moving, "joined": s.goals.joined_plans, "replanned": s.goals.replanned_retargets}
        else:
            start()
            w0, t0, c0 = work(s), time.perf_counter(), time.process_time()
            ok = s.rest_plan(*problem["goal"]).success
            extra = {}
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        w1 = work(s)
        plan = s.plan if problem["kind"] == "retarget" else s.rest_plan(*problem["goal"])
        extra["reach_s"] = (reach_s(s, plan, problem["kind"] == "retarget") if plan is not None and plan.success
                            else None)
        return {"ok": bool(ok), "wall_s": wall, "cpu_s": cpu, **{k: w1[k] - w0[k] for k in w1}, **extra,
                "search": plan.search if plan is not None else None,
                "affordance": plan.affordance if plan is not None else None,
                "vias": len(plan.dofs_via) if plan is not None and plan.success else None}
    finally:
        s.close()


def profile(scene, seed, problem, cost) -> dict:
    """The counting pass: per stage queries, IK iterations and their work-seconds."""
    counter = StageCounter()
    r = solve(scene, seed, problem, counter)
    if "skipped" in r:
        return {}
    q, it = counter.queries, counter.iterations
    q[HAND] += r["queries"] - sum(q.values())
    it[REMEMBERED_IK] += r["ik_iterations"] - sum(it.values())
    stages = sorted(set(q) | set(it), key=lambda k: -(q[k] * cost[0] + it[k] * cost[1]))
    return {"distinct_observed_queries": counter.distinct, "queries": r["queries"], "ik_iterations": r["ik_iterations"],
            "stages": {k: {"queries": q[k], "ik_iterations": it[k], "work_s": q[k] * cost[0] + it[k] * cost[1]}
                       for k in stages if q[k] or it[k]}}


def problems_of(goals, ticks: int, kinds=("rest", "retarget")) -> list[dict]:
    rest = [{"kind": "rest", "goal": g} for g in goals]
    retarget = [{"kind": "retarget", "from": goals[k - 1], "goal": g, "ticks": ticks}
                for k, g in enumerate(goals)] if len(goals) > 1 else []
    return [p for p in rest + retarget if p["kind"] in kinds]


def run_problem(scene, seed, problem, trials, cost) -> dict:
    runs = [solve(scene, seed, problem) for _ in range(trials)]
    if "skipped" in runs[0]:
        return {**problem, "seed": seed, "skipped": runs[0]["skipped"]}
    keys = ("queries", "ik_iterations", "ik_calls")
    same = all(all(r[k] == runs[0][k] for k in keys) for r in runs)
    row = {**problem, "seed": seed, **{k: v for k, v in runs[0].items() if k not in ("wall_s", "cpu_s")},
           "wall_s": [r["wall_s"] for r in runs], "cpu_s": [r["cpu_s"] for r in runs], "deterministic": same,
           "profile": profile(scene, seed, problem, cost)}
    name = f"{problem['kind']:8s} seed {seed} " + (f"{problem['from'][0]}->" if "from" in problem else "   ") \
        + f"{problem['goal'][0]} {problem['goal'][1]:6s}"
    print(f"{name} {'ok  ' if row['ok'] else 'FAIL'} wall {np.median(row['wall_s']) * 1e3:7.0f} ms  "
          f"cpu {np.median(row['cpu_s']) * 1e3:7.0f} ms  "
          f"queries {row['queries']:6d}  IK it {row['ik_iterations']:6d}  IK calls {row['ik_calls']:4d}  "
          f"plans {row['plans']}  vias {row['vias']}  reach {row['reach_s'] or float('nan'):.2f} s  paths d/v/l/r {row['direct_checks']}/{row['via_paths']}/"
          f"{row['library_paths']}/{row['rrt_paths']}"
          + (f"  joined/replanned {row['joined']}/{row['replanned']}" if "joined" in row else "")
          + ("" if same else "  (counts differ between trials!)"),
          flush=True)
    return row


def pct(values, q) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def summarize(rows: list[dict]) -> dict:
    out = {}
    for kind in ("rest", "retarget"):
        rs = [r for r in rows if r["kind"] == kind and "skipped" not in r]
        walls = [float(np.median(r["wall_s"])) for r in rs]
        cpus = [float(np.median(r["cpu_s"])) for r in rs]
        stages: dict = collections.defaultdict(lambda: collections.Counter())
        for r in rs:
            for k, v in r["profile"].get("stages", {}).items():
                stages[k].update(v)
        out[kind] = {"problems": len(rs), "ok": sum(r["ok"] for r in rs), "wall_median_s": pct(walls, 50),
                     "wall_p95_s": pct(walls, 95), "wall_max_s": max(walls, default=float("nan")),
                     "cpu_median_s": pct(cpus, 50), "cpu_p95_s": pct(cpus, 95),
                     **{f"{k}_median": pct([r[k] for r in rs], 50) for k in ("queries", "ik_iterations", "ik_calls")},
                     "reach_s_median": pct([r["reach_s"] for r in rs if r.get("reach_s")], 50),
                     "reach_s_sum": sum(r["reach_s"] for r in rs if r.get("reach_s")),
                     "distinct_queries_median": pct([r["profile"]["distinct_observed_queries"] for r in rs], 50),
                     "stages_total": {k: dict(v) for k, v in sorted(stages.items(), key=lambda kv: -kv[1]["work_s"])}}
    return out


def print_summary(summary: dict) -> None:
    for kind, s in summary.items():
        print(f"\n{kind}: {s['problems']} problems, {s['ok']} planned; wall median {s['wall_median_s'] * 1e3:.0f} ms, "
              f"p95 {s['wall_p95_s'] * 1e3:.0f} ms, max {s['wall_max_s'] * 1e3:.0f} ms; CPU median "
              f"{s['cpu_median_s'] * 1e3:.0f} ms, p95 {s['cpu_p95_s'] * 1e3:.0f} ms; median queries "
              f"{s['queries_median']:.0f} ({s['distinct_queries_median']:.0f} distinct), "
              f"IK iterations {s['ik_iterations_median']:.0f}, IK calls {s['ik_calls_median']:.0f}; reach as executed: "
              f"median {s['reach_s_median']:.2f} s, sum {s['reach_s_sum']:.2f} s")
        total = sum(v["work_s"] for v in s["stages_total"].values()) or 1.0
        print(f"  {'stage (all problems)':34s} {'queries':>8s} {'IK it':>8s} {'work-s':>8s} {'share':>6s}")
        for k, v in s["stages_total"].items():
            print(f"  {k:34s} {v['queries']:8d} {v['ik_iterations']:8d} {v['work_s']:8.2f} {v['work_s'] / total:6.1%}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[2701, 2702, 2703])
    ap.add_argument("--cups", type=int, default=3, choices=(2, 3), help="cups per scene")
    ap.add_argument("--max-goals", type=int, default=3, help="perceived cups planned per scene")
    ap.add_argument("--trials", type=int, default=2, help="timed runs per problem")
    ap.add_argument("--ticks", type=int, default=72, help="control ticks before a re-target")
    ap.add_argument("--kinds", nargs="+", choices=("rest", "retarget"), default=["rest", "retarget"])
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    rows = []
    with TableScene(SceneConfig(n_cups=args.cups)) as scene:
        budget = ExecutorConfig().budget  # (the executor's default, as every session here uses)
        cost = (budget.query_cost_s, budget.ik_iteration_cost_s)
        for seed in args.seeds:
            _, goals = scene_goals(scene, seed, args.max_goals)
            for problem in problems_of(goals, args.ticks, args.kinds):
                rows.append(run_problem(scene, seed, problem, max(1, args.trials), cost))
    summary = summarize(rows)
    print_summary(summary)
    if args.json:
        args.json.write_text(json.dumps({"config": {**vars(args), "json": str(args.json)}, "summary": summary,
                                         "problems": rows}, indent=1, default=lambda o: o.tolist()))
    return 0


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()
    raise SystemExit(main())
