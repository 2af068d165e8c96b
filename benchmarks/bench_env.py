"""Speed of ``TeleopPickup-v0`` under a random policy (a new random action every 10 steps).

    python benchmarks/bench_env.py [--episodes 3] [--seed 0] [--profile OUT.prof] [--serial-planning]

Prints the steps per wall second over the episodes' steps (``reset`` included in the wall
time, the environment's construction not), and per CPU second of this process (less
sensitive to other jobs on the machine). Target: >= 45 steps per wall second.
"""

from __future__ import annotations

import argparse
import cProfile
import time

import gymnasium
import numpy as np

import scenarios  # noqa: F401 (registers TeleopPickup-v0)
from sim.cli import one_thread_per_process

ACTION_EVERY = 10  # steps between the random policy's new actions


def run(env, episodes: int, seed: int) -> tuple[int, float, float]:
    """(steps, wall seconds, this process's CPU seconds) over ``episodes`` episodes, trials 0, 1, ..."""
    rng = np.random.default_rng(seed)
    steps, t0, c0 = 0, time.perf_counter(), time.process_time()
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k, options={"trial": k})  # trials 0, 1, ...
        over, action = False, 0
        while not over:
            if steps % ACTION_EVERY == 0:
                action = int(rng.integers(env.action_space.n))
            obs, reward, terminated, truncated, info = env.step(action)
            steps, over = steps + 1, terminated or truncated
    return steps, time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", default=None)
    ap.add_argument("--serial-planning", action="store_true")
    ns = ap.parse_args()
    one_thread_per_process()  # as the episodes' CLIs run
    env = gymnasium.make("scenarios:TeleopPickup-v0", serial_planning=ns.serial_planning)
    try:
        if ns.profile:
            prof = cProfile.Profile()
            prof.enable()
        steps, wall, cpu = run(env, ns.episodes, ns.seed)
        if ns.profile:
            prof.disable()
            prof.dump_stats(ns.profile)
    finally:
        env.close()
    print(f"{steps} steps in {wall:.1f} s: {steps / wall:.1f} steps per wall second "
          f"({steps / cpu:.1f} per CPU second of this process; the machine's load matters)")


if __name__ == "__main__":
    main()
