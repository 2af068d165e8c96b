"""Robot-side simulation speed on this machine.

Prints the head camera's render time per frame at the default resolution (target <= 10 ms)
and the real-time factor of stepping the physics at 240 Hz with TIAGo loaded (target >= 10x).

    python benchmarks/bench_sim.py [--frames 100] [--sim-seconds 10]
"""

from __future__ import annotations

import argparse
import time

from sim.scene import PHYSICS_HZ, SceneConfig, TableScene


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--sim-seconds", type=float, default=10.0)
    ap.add_argument("--cups", type=int, default=3)
    args = ap.parse_args()
    for visuals in ("simple", "full"):
        with TableScene(SceneConfig(n_cups=args.cups, robot_visuals=visuals)) as scene:
            scene.reset(0)
            scene.observe()
            t0 = time.perf_counter()
            for _ in range(args.frames):
                scene.observe()
            ms = (time.perf_counter() - t0) / args.frames * 1e3
            res = f"{scene.config.image_width}x{scene.config.image_height}"
            print(f"robot camera render ({visuals} robot visuals, {res}, rgb+depth+labels): {ms:.2f} ms/frame"
                  + ("  [target <= 10 ms]" if visuals == "simple" else ""))
            if visuals == "simple":
                n = int(args.sim_seconds * PHYSICS_HZ)
                t0 = time.perf_counter()
                scene.step(n)
                wall = time.perf_counter() - t0
                print(f"physics at {PHYSICS_HZ} Hz with TIAGo + {args.cups} cups: {args.sim_seconds:.0f} s simulated "
                      f"in {wall:.2f} s wall = {args.sim_seconds / wall:.1f}x real time  [target >= 10x]")


if __name__ == "__main__":
    main()
