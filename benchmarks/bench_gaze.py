"""Issue 34's targets for the gaze estimators, on users no model or setting here was selected on.

    python -m benchmarks.bench_gaze --users DIR [DIR ...] [--estimators gaze gaze-fusion fusion] [--json OUT]

Each ``--users`` folder is one unseen simulated person with gaze (``sim.record --user-seed K``, 40
reaches). For every estimator: f (th_target 0.6) at frames 2..12 on each folder (``python -m
intent.evaluate --estimator NAME --data DIR``), the mean over the folders and the lowest user at
frame 8; with ``gaze-fusion`` and ``fusion`` both run, gaze-fusion's lowest margin over the hand
estimator alone, frame by frame, over the users' mean (issue 34's pessimistic-end target); and the
gaze estimator's cost per hand frame on the first folder (frame 1 reads the 2 s of samples before it).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_intent import FRAMES, evaluate, f_row


def gaze_ms_per_frame(data: str, n_frames: int = 15) -> dict:
    """The gaze estimator's step (wall ms) on frame 1 and on frames 2..n_frames of every trial of ``data``."""
    from intent.estimators import make_estimator
    from intent.evaluate_estimator import load_recordings, perception_of
    from intent.gaze import gaze_for_frame

    est, first, rest = make_estimator("gaze"), [], []
    for i, t in enumerate(load_recordings(data)):
        est.reset(perception_of(t, t["affordance"], t["cup_bboxes_px"], i))
        for k in range(min(n_frames, len(t["t_s"]))):
            gaze = gaze_for_frame(t["gaze"], t["t_s"], k)
            t0 = time.perf_counter()
            est.step(None, gaze=gaze)
            (first if k == 0 else rest).append(1000 * (time.perf_counter() - t0))
    return {"frame_1_median_ms": round(float(np.median(first)), 3), "frame_1_max_ms": round(float(max(first)), 3),
            "later_median_ms": round(float(np.median(rest)), 3), "later_p99_ms": round(float(np.percentile(rest, 99)), 3),
            "later_max_ms": round(float(max(rest)), 3)}  # (a max on a shared machine: another process's time slice)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_gaze", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--users", nargs="+", required=True)
    p.add_argument("--estimators", nargs="+", default=["gaze", "gaze-fusion", "fusion"])
    p.add_argument("--json", default="")
    args = p.parse_args(argv)
    out = {"frames": list(FRAMES), "users": args.users, "estimators": {}}
    for est in args.estimators:
        per_user = {}
        for d in args.users:
            per_user[d] = f_row(evaluate(est, d))
            print(f"{est:12s} {Path(d).name:12s} f(0.6) frames 2..12: {per_user[d]}", flush=True)
        rows = list(per_user.values())
        out["estimators"][est] = {"per_user": per_user, "users_mean": np.mean(rows, 0).round(3).tolist(),
                                  "users_min_frame8": float(min(r[FRAMES.index(8)] for r in rows))}
        print(f"{est:12s} mean over {len(rows)} users: {out['estimators'][est]['users_mean']} "
              f"(lowest at frame 8 {out['estimators'][est]['users_min_frame8']})", flush=True)
    if {"gaze-fusion", "fusion"} <= set(out["estimators"]):
        margin = np.subtract(out["estimators"]["gaze-fusion"]["users_mean"], out["estimators"]["fusion"]["users_mean"])
        out["gaze_fusion_minus_hand"] = margin.round(3).tolist()
        print(f"gaze-fusion - fusion (users' mean) frames 2..12: {out['gaze_fusion_minus_hand']}")
    out["gaze_cost"] = gaze_ms_per_frame(args.users[0])
    print(f"gaze estimator, ms per hand frame on {args.users[0]}: {out['gaze_cost']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
