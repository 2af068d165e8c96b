"""The hand track's error and the motion estimator's cost.

    python -m benchmarks.bench_motion --data DIR [DIR ...] [--trials N] [--json OUT]

Per folder of recordings: the tracked hand point (``sim.hand_track``, from the hand depth only)
against the recorded grip path in the D435 frame, in mm per frame: the error of its displacement
since frame 1 (what the goal inference reads) and of its position (the hand point is the hand's
centroid, a few cm from the grip), median and 90th percentile, and the direction error of the
displacement at frame 8 (degrees). Cost: wall ms per frame of the track alone and of the whole
estimator step (track + inference) on this machine, and of one adaptation update.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from intent.data import trial_files
from intent.estimators import make_estimator
from intent.evaluate_estimator import perception_of
from intent.motion_adapt import MotionAdapter
from sim.hand_track import HandTracker, grip_path_camera_m, intrinsics_for
from sim.recording import load_trial

FRAMES = (2, 4, 8, 12, 15, 30, 60)


def track_errors(trial: dict) -> tuple[np.ndarray, np.ndarray, float, list[float]]:
    depth = trial["hand_depth_mm"]
    tracker = HandTracker(intrinsics_for(depth.shape[2], depth.shape[1]))
    hand, wall = [], []
    for frame in depth:
        t0 = time.perf_counter()
        hand.append(tracker.step(frame).hand_m)
        wall.append(time.perf_counter() - t0)
    hand, grip = np.array(hand), grip_path_camera_m(trial)
    disp = np.linalg.norm((hand - hand[0]) - (grip - grip[0]), axis=1)
    pos = np.linalg.norm(hand - grip, axis=1)
    dg, dh = grip[7] - grip[0], hand[7] - hand[0]
    angle = float(np.degrees(np.arccos(np.clip(dg @ dh / max(np.linalg.norm(dg) * np.linalg.norm(dh), 1e-12), -1, 1))))
    return disp, pos, angle, wall


def step_costs(trial: dict, estimator, n_frames: int = 15) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds of each estimator step (track + inference) on the reach's frames."""
    labels, boxes = trial["affordance"], trial["cup_bboxes_px"]
    estimator.reset(perception_of(trial, labels, boxes, 0))
    wall, cpu = [], []
    for frame in trial["hand_depth_mm"][:n_frames]:
        t0, c0 = time.perf_counter(), time.process_time()
        estimator.step(frame)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu


def bench_folder(folder: str, n: int) -> dict:
    files = trial_files(folder)[: n or None]
    disp, pos, angles, track_s, step_s, step_cpu_s = [], [], [], [], [], []
    estimator = make_estimator("motion")
    for f in files:
        trial = load_trial(f)
        d, p, a, w = track_errors(trial)
        disp.append(d)
        pos.append(p)
        angles.append(a)
        track_s += w
        wall, cpu = step_costs(trial, estimator)
        step_s += wall
        step_cpu_s += cpu
    disp, pos = np.array(disp) * 1000, np.array(pos) * 1000
    adapter = MotionAdapter(estimator.config)
    rng = np.random.default_rng(0)
    update_s = [adapter.add_reach(rng.normal(0, 10, adapter.weights.shape)) for _ in range(20)]
    pick = [k - 1 for k in FRAMES if k <= disp.shape[1]]
    return {"folder": folder, "trials": len(files), "frames": [k + 1 for k in pick],
            "displacement_error_mm": {"median": np.nanmedian(disp, 0)[pick].round(1).tolist(),
                                      "p90": np.nanpercentile(disp, 90, 0)[pick].round(1).tolist()},
            "position_error_mm": {"median": np.nanmedian(pos, 0)[pick].round(1).tolist(),
                                  "p90": np.nanpercentile(pos, 90, 0)[pick].round(1).tolist()},
            "direction_error_frame8_deg": {"median": round(float(np.nanmedian(angles)), 1),
                                           "p90": round(float(np.nanpercentile(angles, 90)), 1)},
            "track_ms_per_frame": round(1000 * float(np.median(track_s)), 2),
            "step_ms_per_frame": round(1000 * float(np.median(step_s)), 2),
            "step_cpu_ms_per_frame": {"median": round(1000 * float(np.median(step_cpu_s)), 2),
                                      "mean": round(1000 * float(np.mean(step_cpu_s)), 2)},
            "adaptation_update_ms": round(1000 * float(np.median(update_s)), 3)}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_motion", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", nargs="+", required=True)
    p.add_argument("--trials", type=int, default=0, help="the first N trials of each folder (0: all)")
    p.add_argument("--json", default="")
    args = p.parse_args(argv)
    results = [bench_folder(d, args.trials) for d in args.data]
    for r in results:
        print(f"{r['folder']} ({r['trials']} trials): displacement error mm (median) at frames {r['frames']}: "
              f"{r['displacement_error_mm']['median']}; direction at frame 8 {r['direction_error_frame8_deg']['median']} deg; "
              f"track {r['track_ms_per_frame']} ms/frame, step {r['step_ms_per_frame']} ms/frame wall, "
              f"{r['step_cpu_ms_per_frame']['median']} ms CPU (mean {r['step_cpu_ms_per_frame']['mean']}), "
              f"update {r['adaptation_update_ms']} ms")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"results": results}, indent=1) + "\n")


if __name__ == "__main__":
    main()
