"""The cost of the planner's two inner operations, on the questions one pickup episode asks.

    python -m benchmarks.bench_planner_ops [--seed 300] [--trial 7] [--mode proactive]
        [--repeats 5] [--save ANSWERS.npz] [--check ANSWERS.npz] [--json OUT]

Runs trial ``--trial`` of ``python -m scenarios.pickup --seed S`` (default settings but
``--serial-planning``, so every question is asked in this process; the shipped planner
experience restored first: ``bench_plans.serial_episode``) and records, through ``control.hooks.PlanningHooks``, every IK solve (the
solves the memory did not answer) and every collision query (``ClearanceChecker.clearance``)
with its answer. Then it replays them ``--repeats`` times -- the solves on a fresh
``TiagoKinematics``, the queries on the episode's own checkers with their memories emptied --
and prints the best repeat's cost per IK iteration and per computed query. A whole episode's
wall time on this 2-core machine varies 10-20 % from run to run; the best of several replays of
the same questions shows a change of a few percent in these operations.

``--save`` writes the recorded answers (IK configurations, iteration counts, clearances; NumPy
arrays, no pickle); ``--check`` compares this run's answers with a saved file and exits with 1
when any differs in any bit: a speed-up of either operation that must not change what the
planner computes is checked by saving with the old code and checking with the new one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from benchmarks.bench_plans import serial_episode
from control import kinematics as kinematics_module
from control.hooks import PlanningHooks
from scenarios.episode import run_episode


@dataclass
class PlannerOpsConfig:
    seed: int = 300
    trial: int = 7
    mode: str = "proactive"
    repeats: int = 5
    save: Path | None = None
    check: Path | None = None
    json: Path | None = None


def record_episode(cfg: PlannerOpsConfig):
    """The episode's IK solves and clearance queries, each with its answer, in the order asked."""
    run_cfg, trial, models = serial_episode(cfg.seed, cfg.trial)
    solves, queries = [], []

    def record_solve(kin, target, dofs_init, kwargs, result):
        solves.append((target.homogeneous.copy(), np.array(dofs_init, float), kwargs, result))

    def record_query(checker, dofs, query_m, with_target, answer):
        queries.append((checker, np.array(dofs, float), query_m, with_target, checker.target, checker.target_slack_m,
                        answer))

    hooks = PlanningHooks(ik_solves=[record_solve], clearance_queries=[record_query])
    episode = run_episode(trial, cfg.trial, cfg.mode, run_cfg, models, hooks=hooks)
    return episode, solves, queries


def replay_solves(solves, repeats: int) -> tuple[float, int]:
    """Best wall time of ``repeats`` replays of the solves (no memory), and their iterations."""
    kin = kinematics_module.TiagoKinematics()
    targets = [pin.SE3(T) for T, _, _, _ in solves]
    best, iterations = np.inf, 0
    for _ in range(repeats):
        n0, t0 = kin.n_iterations, time.perf_counter()
        for target, (_, dofs_init, kwargs, _) in zip(targets, solves):
            kin.solve(target, dofs_init, **kwargs)
        best, iterations = min(best, time.perf_counter() - t0), kin.n_iterations - n0
    return best, iterations


def replay_queries(queries, repeats: int) -> tuple[float, int]:
    """Best wall time of ``repeats`` replays of the queries (memories emptied before each), and how
    many of them each replay computed (the rest the memory answered, as in the episode)."""
    checkers = list({id(q[0]): q[0] for q in queries}.values())
    best, computed = np.inf, 0
    for _ in range(repeats):
        for checker in checkers:
            checker.forget()
        t0 = time.perf_counter()
        for checker, dofs, query_m, with_target, target, slack, _ in queries:
            checker.set_target(target)
            checker.target_slack_m = slack
            checker.clearance(dofs, query_m, with_target)
        best = min(best, time.perf_counter() - t0)
        computed = sum(c.n_remembered for c in checkers)
    return best, computed


def answers_of(solves, queries) -> dict[str, np.ndarray]:
    return {"ik_dofs": np.array([r.dofs for *_, r in solves]).reshape(len(solves), -1),
            "ik_iterations": np.array([r.iterations for *_, r in solves], dtype=np.int64),
            "clearance_m": np.array([q[-1] for q in queries], dtype=float)}


def compare_answers(now: dict[str, np.ndarray], path: Path) -> list[str]:
    """What differs between this run's answers and the saved ones (empty: bit for bit the same)."""
    try:
        with np.load(path, allow_pickle=False) as saved:
            saved = {k: saved[k] for k in saved.files}
    except (OSError, ValueError) as exc:
        raise SystemExit(f"--check {path}: not a saved answers file ({exc})") from None
    problems = []
    for key, value in now.items():
        if key not in saved:
            problems.append(f"{key}: missing from {path}")
        elif saved[key].shape != value.shape:
            problems.append(f"{key}: {value.shape[0]} answers now, {saved[key].shape[0]} saved")
        elif not np.array_equal(saved[key].view(np.uint8), value.view(np.uint8)):
            n = int(np.sum(np.any((saved[key] != value).reshape(len(value), -1), axis=1)))
            problems.append(f"{key}: {n} of {len(value)} answers differ")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=PlannerOpsConfig.seed)
    ap.add_argument("--trial", type=int, default=PlannerOpsConfig.trial)
    ap.add_argument("--mode", choices=("reactive", "proactive", "oracle", "hedge"), default=PlannerOpsConfig.mode)
    ap.add_argument("--repeats", type=int, default=PlannerOpsConfig.repeats)
    ap.add_argument("--save", type=Path, default=None)
    ap.add_argument("--check", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    cfg = PlannerOpsConfig(**vars(ap.parse_args(argv)))
    if cfg.trial < 0:
        ap.error("--trial must be >= 0")
    if cfg.repeats < 1:
        ap.error("--repeats must be >= 1")
    if cfg.check is not None and not cfg.check.is_file():
        ap.error(f"--check {cfg.check}: no such file")

    episode, solves, queries = record_episode(cfg)
    answers = answers_of(solves, queries)
    ik_s, iterations = replay_solves(solves, cfg.repeats)
    query_s, computed = replay_queries(queries, cfg.repeats)
    result = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(cfg).items()},
              "completion_s": episode["completion_s"], "episode_wall_s": episode["wall_s"],
              "ik_solves": len(solves), "ik_iterations": iterations, "ik_replay_s": ik_s,
              "us_per_ik_iteration": 1e6 * ik_s / max(iterations, 1),
              "queries": len(queries), "queries_computed": computed, "query_replay_s": query_s,
              "us_per_query": 1e6 * query_s / max(len(queries), 1),
              "us_per_computed_query": 1e6 * query_s / max(computed, 1)}
    print(f"seed {cfg.seed} trial {cfg.trial} {cfg.mode}: completion {episode['completion_s']} s, "
          f"episode wall {episode['wall_s']:.2f} s")
    print(f"  IK: {len(solves)} solves, {iterations} iterations, best of {cfg.repeats} replays {ik_s:.3f} s "
          f"= {result['us_per_ik_iteration']:.1f} us per iteration")
    print(f"  collision queries: {len(queries)} asked, {computed} computed (the rest remembered), best of "
          f"{cfg.repeats} replays {query_s:.3f} s = {result['us_per_computed_query']:.1f} us per computed query")
    status = 0
    if cfg.save is not None:
        np.savez(cfg.save, **answers)
        print(f"  answers saved to {cfg.save}")
    if cfg.check is not None:
        problems = compare_answers(answers, cfg.check)
        result["check"] = problems or "identical"
        print(f"  answers vs {cfg.check}: " + ("; ".join(problems) if problems else "identical, bit for bit"))
        status = 1 if problems else 0
    if cfg.json:
        cfg.json.write_text(json.dumps(result, indent=2))
    return status


if __name__ == "__main__":
    sys.exit(main())
