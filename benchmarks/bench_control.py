"""Control benchmarks: grasp success over random scenes, limit violations, clearance, and the
speed of Ruckig planning and IK on this machine.

    python -m benchmarks.bench_control [--scenes 40] [--cups 2] [--json OUT] [--skip-picks]

Targets (issue 6): grasp success >= 95 % over 40 scenes and both affordances where the cup
presents them (handle-grasp pixels seen for "handle"); zero limit violations and zero table
collisions at every control tick; Ruckig planning <= 100 us and IK <= 2 ms.

Picks: for each seed, a cup drawn from the seed; "wrap" always, "handle" when the robot's
perception sees the handle. A handle that cannot be planned (e.g. pointing at the other cup,
too close for the hand to fit between them) is still counted, as a failure.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin


@dataclasses.dataclass
class BenchConfig:
    scenes: int = 40
    cups: int = 2
    first_seed: int = 1000
    json: Path | None = None
    skip_picks: bool = False
    timing_repeats: int = 2000


def bench_timing(cfg: BenchConfig) -> dict:
    from control.grasps import hand_rotation
    from control.kinematics import TiagoKinematics
    from control.motion import MotionLimits, OnlineTrajectory
    from control.ruckig_plans import plan

    kin = TiagoKinematics()
    L = MotionLimits.from_kinematics(kin)
    rng = np.random.default_rng(0)
    span = L.max_position - L.min_position
    lo = L.min_position + 0.1 * span
    hi = L.max_position - 0.1 * span
    lo[:2], hi[:2] = -0.5, 0.5
    plan_us, update_us = [], []
    for _ in range(cfg.timing_repeats):
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        plan_us.append(plan(L, a, b).plan_time_us)
    otg = OnlineTrajectory(L, rng.uniform(lo, hi))
    for k in range(cfg.timing_repeats):
        if k % 20 == 0:  # re-target every 20 ticks: each update then re-plans from a moving state
            otg.set_target(rng.uniform(lo, hi))
        s = otg.step()
        if s.new_calculation:
            update_us.append(s.calculation_us)
    # IK: grasp-like poses (hand z up) in the cup region from a ready posture, base fixed
    from control.base_placement import READY_POSTURES

    ik_ms, ik_ok, iters = [], 0, []
    seed = np.concatenate([[0.0, 0.0, 0.0], READY_POSTURES[0]])
    n_ik = max(50, cfg.timing_repeats // 10)
    for _ in range(n_ik):
        d = seed.copy()
        d[3:] = np.clip(d[3:] + rng.normal(0, 0.25, 8), kin.lower[3:] + 0.05, kin.upper[3:] - 0.05)
        target = kin.hand_pose(d)
        start = seed.copy()
        t0 = time.perf_counter()
        r = kin.ik(target, start)
        ik_ms.append((time.perf_counter() - t0) * 1e3)
        ik_ok += r.success
        iters.append(r.iterations)
    t0 = time.perf_counter()
    unreachable = kin.ik(pin.SE3(hand_rotation(np.array([1.0, 0, 0])), np.array([2.0, 0, 0.9])), seed)
    unreachable_ms = (time.perf_counter() - t0) * 1e3
    return {
        "ruckig_plan_us_median": float(np.median(plan_us)), "ruckig_plan_us_p95": float(np.percentile(plan_us, 95)),
        "ruckig_update_replan_us_median": float(np.median(update_us)),
        "ruckig_update_replan_us_p95": float(np.percentile(update_us, 95)),
        "ik_ms_median": float(np.median(ik_ms)), "ik_ms_p95": float(np.percentile(ik_ms, 95)),
        "ik_success_rate": ik_ok / n_ik, "ik_iterations_median": float(np.median(iters)),
        "ik_unreachable_ms": unreachable_ms, "ik_unreachable_success": bool(unreachable.success),
        "dofs": len(L.max_velocity),
    }


def bench_perception(cfg: BenchConfig) -> dict:
    """Cup / handle estimates from the head camera against ground truth over the scenes."""
    from control.perception import estimate_cups, estimation_errors
    from sim.scene import SceneConfig, TableScene

    rows = []
    with TableScene(SceneConfig(n_cups=cfg.cups)) as scene:
        for i in range(cfg.scenes):
            rows += estimation_errors(estimate_cups(scene.reset(cfg.first_seed + i)), scene.cups)
    out = {"cups": len(rows), "cups_seen": sum(r["seen"] for r in rows),
           "handles_seen": sum(r.get("has_handle", False) for r in rows)}
    for key in ("position_xy_error_m", "position_error_m", "radius_error_m", "height_error_m",
                "handle_position_error_m", "handle_yaw_error_rad"):
        v = np.abs([r[key] for r in rows if key in r])
        if len(v):
            out[key] = {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}
    return out


def bench_picks(cfg: BenchConfig) -> dict:
    from control.executor import PickExecutor
    from control.perception import estimate_cups
    from sim.scene import SceneConfig, TableScene

    rows = []
    with TableScene(SceneConfig(n_cups=cfg.cups)) as scene:
        for i in range(cfg.scenes):
            seed = cfg.first_seed + i
            obs = scene.reset(seed)
            cup = int(np.random.default_rng(seed).integers(cfg.cups))
            est = estimate_cups(obs)[cup]
            affs = ["wrap"] + (["handle"] if est is not None and est.has_handle else [])
            for aff in affs:
                scene.reset(seed)
                t0 = time.perf_counter()
                r = PickExecutor(scene).run(cup, aff)
                r.pop("perception", None)
                row = {k: r.get(k) for k in ("success", "affordance", "t_complete_s", "max_tracking_error_rad",
                                             "limit_violations", "min_clearance_m", "min_table_clearance_m",
                                             "min_other_cup_clearance_m", "grasp_helper_engaged", "message",
                                             "phase_reached", "plan_time_us", "ik_time_ms", "t_lift_5cm_s",
                                             "via_configurations", "regrasps", "regrasp_plan_ms")}
                row.update(seed=seed, cup=cup, wall_s=time.perf_counter() - t0,
                           base_lateral_speed_max_mps=(r.get("safety") or {}).get("base_lateral_speed_max_mps"))
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    out = {"rows": rows}
    for aff in ("wrap", "handle"):
        sel = [r for r in rows if r["affordance"] == aff]
        if sel:
            out[f"{aff}_attempts"] = len(sel)
            out[f"{aff}_success_rate"] = sum(r["success"] for r in sel) / len(sel)
    executed = [r for r in rows if r["phase_reached"] != "plan"]
    out["success_rate"] = sum(r["success"] for r in rows) / max(len(rows), 1)
    out["planning_failures"] = len(rows) - len(executed)
    out["limit_violation_ticks"] = int(sum(r["limit_violations"] for r in executed))
    out["min_table_clearance_m"] = min((r["min_table_clearance_m"] for r in executed), default=None)
    out["min_other_cup_clearance_m"] = min((r["min_other_cup_clearance_m"] for r in executed), default=None)
    out["table_collisions"] = sum(r["min_table_clearance_m"] <= 0.0 for r in executed)
    lateral = [r["base_lateral_speed_max_mps"] for r in executed if r.get("base_lateral_speed_max_mps") is not None]
    out["base_lateral_speed_max_mps"] = max(lateral, default=None)  # (the PMB2 is a differential drive: 0)
    out["max_tracking_error_rad"] = max((r["max_tracking_error_rad"] for r in executed), default=None)
    done = [r["t_complete_s"] for r in rows if r["success"]]
    out["t_complete_s_median"] = float(np.median(done)) if done else None
    out["wall_s_per_pick_median"] = float(np.median([r["wall_s"] for r in rows])) if rows else None
    # planning wall time (perception result -> grasp, base placement, IK, collision-checked path)
    plan_s = [r["ik_time_ms"] / 1e3 for r in rows if r.get("ik_time_ms") is not None]
    if plan_s:
        out["planning_wall_s_median"] = float(np.median(plan_s))
        out["planning_wall_s_p95"] = float(np.percentile(plan_s, 95))
        out["planning_wall_s_max"] = float(np.max(plan_s))
    lift5 = [r["t_lift_5cm_s"] for r in rows if r["success"] and r.get("t_lift_5cm_s") is not None]
    out["t_lift_5cm_s_median"] = float(np.median(lift5)) if lift5 else None
    out["regrasps"] = int(sum(r.get("regrasps") or 0 for r in rows))
    for aff in ("wrap", "handle"):
        sel = [r["t_lift_5cm_s"] for r in rows if r["affordance"] == aff and r["success"] and r.get("t_lift_5cm_s")]
        if sel:
            out[f"{aff}_t_lift_5cm_s_median"] = float(np.median(sel))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_control")
    ap.add_argument("--scenes", type=int, default=BenchConfig.scenes)
    ap.add_argument("--cups", type=int, default=BenchConfig.cups, choices=(2, 3))
    ap.add_argument("--first-seed", type=int, default=BenchConfig.first_seed)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--skip-picks", action="store_true")
    ns = ap.parse_args(argv)
    cfg = BenchConfig(scenes=ns.scenes, cups=ns.cups, first_seed=ns.first_seed, json=ns.json, skip_picks=ns.skip_picks)
    result = {"timing": bench_timing(cfg), "perception": bench_perception(cfg)}
    print(json.dumps({"timing": result["timing"], "perception": result["perception"]}, indent=2), flush=True)
    if not cfg.skip_picks:
        result["picks"] = bench_picks(cfg)
        summary = {k: v for k, v in result["picks"].items() if k != "rows"}
        print(json.dumps(summary, indent=2))
        pk = result["picks"]
        for aff in ("wrap", "handle"):
            if f"{aff}_attempts" in pk:
                n = pk[f"{aff}_attempts"]
                print(f"{aff}-grasp success: {round(pk[f'{aff}_success_rate'] * n)}/{n} = {100 * pk[f'{aff}_success_rate']:.1f} %")
        print(f"planning wall: median {pk.get('planning_wall_s_median', float('nan')):.3f} s, "
              f"p95 {pk.get('planning_wall_s_p95', float('nan')):.3f} s; simulated time to lift 5 cm: median "
              f"{pk['t_lift_5cm_s_median']} s")
    if cfg.json is not None:
        cfg.json.write_text(json.dumps(result, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
