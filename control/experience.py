"""Rebuild the planner's shipped via-chain experience (``control/via_experience.json``).

    python -m control.experience --scenes 60 --first-seed 5000 [--max-chains 48] [--out FILE]

Plans every cup's wrap-grasp (and handle-grasp where perceived) from the tucked arm in scenes
that are never used for evaluation (seeds 5000+ are disjoint from the benchmark seeds
1000-1039 and the scenario's trial seeds), with no experience, and keeps the via chains
RRT-Connect found, most reused first. The file format and the :class:`ViaLibrary` that plans
use are in :mod:`control.via_library`.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from control.via_library import (
    EXPERIENCE_FILE,
    MAX_CHAIN_LENGTH,
    MAX_CHAINS,
    ExperienceError,
    ViaLibrary,
    load_experience,
    save_experience,
)
from sim.cli import OneLineArgumentParser, check_output_file, non_negative_int, positive_int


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
    from control.executor import PickExecutor
    from control.perception import estimate_cups
    from sim.scene import SceneConfig, TableScene

    t0 = time.perf_counter()
    found: list[list[np.ndarray]] = []
    served: list[int] = []
    plans = rrt = from_library = 0
    for n_cups in (2, 3):
        with TableScene(SceneConfig(n_cups=n_cups)) as scene:
            for i in range(scenes // 2 + (scenes % 2 if n_cups == 2 else 0)):
                seed = first_seed + 2 * i + (n_cups - 2)
                obs = scene.reset(seed)
                estimates = estimate_cups(obs)
                library = ViaLibrary()
                executor = PickExecutor(scene, library=library)
                start = executor.current_dofs()
                for cup, est in enumerate(estimates):
                    if est is None:
                        continue
                    for affordance in ("wrap", "handle") if est.has_handle else ("wrap",):
                        library.restore(found)  # only the chains of this build so far
                        before = dict(executor.stats)
                        plan = executor.plan_pick(est, affordance, start, cup, estimates)
                        plans += 1
                        if not plan.success or not plan.dofs_via:
                            continue
                        if executor.stats.get("library_paths", 0) > before.get("library_paths", 0):
                            from_library += 1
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
                  "served_by_experience_during_build": from_library, "chains_found": len(found),
                  "chains_kept": len(chains), "served_counts": [served[k] for k in order],
                  "wall_s": round(time.perf_counter() - t0, 1)}
    save_experience(chains, out, provenance)
    return provenance


def main(argv: list[str] | None = None) -> int:
    ap = OneLineArgumentParser(prog="python -m control.experience",
                               description="Build the planner's shipped via-chain experience.")
    ap.add_argument("--scenes", type=positive_int, default=60)
    ap.add_argument("--first-seed", type=non_negative_int, default=5000)
    ap.add_argument("--max-chains", type=positive_int, default=48)
    ap.add_argument("--out", type=Path, default=EXPERIENCE_FILE)
    ns = ap.parse_args(argv)
    if ns.max_chains > MAX_CHAINS:
        ap.error(f"--max-chains must be in 1..{MAX_CHAINS}, got {ns.max_chains}")
    try:  # refused before the build (~20 min), not after it
        check_output_file(ns.out, "--out", (".json",))
        if ns.out.exists():
            load_experience(ns.out)  # an existing file is replaced only if it is an experience file
    except ExperienceError as exc:
        ap.error(f"--out {ns.out}: will not overwrite a file that is not a via-experience file ({exc})")
    except ValueError as exc:
        ap.error(str(exc))
    print(json.dumps(build(ns.scenes, ns.first_seed, ns.out, ns.max_chains), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
