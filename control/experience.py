"""Planner experience shipped with the package: via chains of collision-free reach paths.

The reach planner (``PickExecutor._via_path``) tries, in order, the direct joint segment, a
via above the pre-grasp, *remembered via chains* (re-checked against the current scene,
their base replaced by the goal's), and only then RRT-Connect. From TIAGo's tucked arm the
first two rarely work, so a process without experience runs RRT-Connect for most picks
(1-10 s of wall time each, and a new, random-looking path every time). This module ships
the experience instead -- in the spirit of experience-based planners such as OMPL's
Lightning/Thunder frameworks: the via chains RRT-Connect found for picks from the tucked
arm in scenes that are never used for evaluation, stored as torso and arm positions by
joint name. Every chain is collision-checked for the scene at hand before it is used, so
experience only changes which valid path is found first and how fast.

File format (JSON, ``via_experience.json`` beside this module)::

    {"format": "teleop-intent/via-experience/1",
     "joint_names": ["torso_lift_joint", "arm_1_joint", ..., "arm_7_joint"],
     "chains": [[[q_torso, q_arm1, ..., q_arm7], ...], ...],   # one list of configurations per chain
     "provenance": {...}}                                    # how it was built

Rebuild it with ``python -m control.experience --scenes 60 --first-seed 5000`` (seeds 5000+
are disjoint from the benchmark seeds 1000-1039 and the scenario's trial seeds).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from control.kinematics import ARM_JOINT_NAMES, N_DOF

FORMAT = "teleop-intent/via-experience/1"
EXPERIENCE_FILE = Path(__file__).with_name("via_experience.json")
MAX_CHAINS = 64
MAX_CHAIN_LENGTH = 16


class ExperienceError(ValueError):
    """A via-experience file that is not one."""


def load_experience(path: str | Path = EXPERIENCE_FILE) -> list[list[np.ndarray]]:
    """The chains of an experience file as full dof vectors (base x, y, yaw = 0: the
    planner puts the goal's base in). Validated; raises :class:`ExperienceError`."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except OSError as exc:
        raise ExperienceError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise ExperienceError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ExperienceError(f"{path}: not a via-experience file (format must be {FORMAT!r})")
    if raw.get("joint_names") != list(ARM_JOINT_NAMES):
        raise ExperienceError(f"{path}: joint_names must be {list(ARM_JOINT_NAMES)}, got {raw.get('joint_names')}")
    chains = raw.get("chains")
    if not isinstance(chains, list) or len(chains) > MAX_CHAINS:
        raise ExperienceError(f"{path}: 'chains' must be a list of at most {MAX_CHAINS} chains")
    out = []
    n = len(ARM_JOINT_NAMES)
    for k, chain in enumerate(chains):
        if not isinstance(chain, list) or not 1 <= len(chain) <= MAX_CHAIN_LENGTH:
            raise ExperienceError(f"{path}: chain {k} must hold 1-{MAX_CHAIN_LENGTH} configurations")
        configs = []
        for q in chain:
            if (not isinstance(q, list) or len(q) != n
                    or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in q)):
                raise ExperienceError(f"{path}: chain {k} has a configuration that is not {n} finite numbers")
            d = np.zeros(N_DOF)
            d[3:] = q
            configs.append(d)
        out.append(configs)
    return out


def save_experience(chains: list[list[np.ndarray]], path: str | Path, provenance: dict) -> None:
    data = {"format": FORMAT, "joint_names": list(ARM_JOINT_NAMES),
            "chains": [[[round(float(v), 5) for v in np.asarray(d)[3:]] for d in chain] for chain in chains],
            "provenance": provenance}
    Path(path).write_text(json.dumps(data, indent=1) + "\n")


def shipped_experience() -> list[list[np.ndarray]]:
    """The package's experience (empty if the file is absent, e.g. while rebuilding it)."""
    if not EXPERIENCE_FILE.is_file():
        return []
    return load_experience(EXPERIENCE_FILE)


def _distinct(chain: list[np.ndarray], kept: list[list[np.ndarray]], tol_rad: float) -> bool:
    """A chain differs from every kept one (same length and all configurations within tol)."""
    for other in kept:
        if len(other) == len(chain) and all(np.max(np.abs(a[3:] - b[3:])) < tol_rad for a, b in zip(chain, other)):
            return False
    return True


def build(scenes: int, first_seed: int, out: Path, max_chains: int = 48) -> dict:
    """Plan every cup's wrap-grasp (and handle-grasp where perceived) from the tucked arm in
    ``scenes`` scenes (2 and 3 cups alternating) with no experience, and keep the via chains
    RRT-Connect found, most reused first (a chain is counted for every later plan of the
    build that it serves)."""
    from control import executor as ex_mod
    from control.executor import PickExecutor
    from control.perception import estimate_cups
    from sim.scene import SceneConfig, TableScene

    t0 = time.perf_counter()
    found: list[list[np.ndarray]] = []
    served: list[int] = []
    plans = rrt = library = 0
    for n_cups in (2, 3):
        with TableScene(SceneConfig(n_cups=n_cups)) as scene:
            for i in range(scenes // 2 + (scenes % 2 if n_cups == 2 else 0)):
                seed = first_seed + 2 * i + (n_cups - 2)
                obs = scene.reset(seed)
                estimates = estimate_cups(obs)
                executor = PickExecutor(scene)
                start = executor.current_dofs()
                for cup, est in enumerate(estimates):
                    if est is None:
                        continue
                    for affordance in ("wrap", "handle") if est.has_handle else ("wrap",):
                        ex_mod._VIA_LIBRARY[:] = [[d.copy() for d in c] for c in found]
                        before = dict(executor.stats)
                        plan = executor.plan_pick(est, affordance, start, cup, estimates)
                        plans += 1
                        if not plan.success or not plan.dofs_via:
                            continue
                        if executor.stats.get("library_paths", 0) > before.get("library_paths", 0):
                            library += 1
                            for k, c in enumerate(found):  # which remembered chain served it
                                if len(c) >= len(plan.dofs_via) and all(
                                        np.allclose(a[3:], b[3:]) for a, b in zip(c, plan.dofs_via)):
                                    served[k] += 1
                                    break
                        elif executor.stats.get("rrt_paths", 0) > before.get("rrt_paths", 0):
                            rrt += 1
                            chain = [d.copy() for d in plan.dofs_via][:MAX_CHAIN_LENGTH]
                            if _distinct(chain, found, 0.05):
                                found.append(chain)
                                served.append(1)
                print(f"seed {seed} ({n_cups} cups): {plans} plans, {len(found)} chains, "
                      f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    order = sorted(range(len(found)), key=lambda k: -served[k])[:max_chains]
    chains = [found[k] for k in order]
    provenance = {"command": f"python -m control.experience --scenes {scenes} --first-seed {first_seed}",
                  "scenes": scenes, "first_seed": first_seed, "plans": plans, "rrt_paths": rrt,
                  "served_by_experience_during_build": library, "chains_found": len(found),
                  "chains_kept": len(chains), "served_counts": [served[k] for k in order],
                  "wall_s": round(time.perf_counter() - t0, 1)}
    save_experience(chains, out, provenance)
    ex_mod._VIA_LIBRARY[:] = []
    return provenance


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m control.experience",
                                 description="Build the planner's shipped via-chain experience.")
    ap.add_argument("--scenes", type=int, default=60)
    ap.add_argument("--first-seed", type=int, default=5000)
    ap.add_argument("--max-chains", type=int, default=48)
    ap.add_argument("--out", type=Path, default=EXPERIENCE_FILE)
    ns = ap.parse_args(argv)
    if not 1 <= ns.max_chains <= MAX_CHAINS:
        ap.error(f"--max-chains must be in 1..{MAX_CHAINS}")
    print(json.dumps(build(ns.scenes, ns.first_seed, ns.out, ns.max_chains), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
