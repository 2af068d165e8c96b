"""A Gymnasium loop over ``TeleopPickup-v0`` with a hand-written policy.

    python examples/gym_policy.py

One step is one hand frame arriving across the channel (1/30 s); the action says where the robot
heads: 0 keeps going, k heads for perceived cup k - 1. The policy below waits until one cup is
clearly ahead of the others and heads for it, switching only when another is as clearly ahead;
the reward is minus the simulated seconds each step spans, so the return of a success is minus
its completion time.
"""

import gymnasium
import numpy as np

import scenarios  # noqa: F401 (registers TeleopPickup-v0)
from sim.cli import one_thread_per_process

LEAD = 0.5  # how far the best cup's probability must be ahead of the second's


def policy(obs: dict, heading: int) -> int:
    """Head for the best perceived cup once it leads the others by LEAD; switch only to a cup that
    leads by as much (``heading``: the cup the robot heads for, -1 before any)."""
    probs = np.where(obs["cup_mask"] == 1, obs["probabilities"], 0.0)
    best = int(np.argmax(probs))
    first, second = np.sort(probs)[::-1][:2]
    return best + 1 if first - second >= LEAD and best != heading else 0


def main() -> None:
    one_thread_per_process()  # one torch and one BLAS thread, as the scenario's CLIs run
    env = gymnasium.make("scenarios:TeleopPickup-v0", affordance="oracle", serial_planning=True)
    try:
        obs, info = env.reset(seed=0, options={"trial": 0})  # trial 0 of `python -m scenarios.pickup`
        ret, over = 0.0, False
        while not over:
            heading = info["committed"]
            obs, reward, terminated, truncated, info = env.step(policy(obs, heading))
            if info["committed"] != heading:
                print(f"t = {info['t_s']:.2f} s, frame {info['frames_read']}: heading for cup {info['committed']}")
            ret, over = ret + reward, terminated or truncated
        ep = info["episode"]
        done = f"{ep['completion_s']:.2f} s" if ep["completion_s"] is not None else "-"
        print(f"return {ret:.2f}: {ep['reason']}, completion {done}, the user's cup {ep['target_perceived']}, "
              f"{ep['wrong_commits']} wrong commits (a wrong cup or grasp headed for)")
    finally:
        env.close()


if __name__ == "__main__":
    main()
