"""Issue 34's targets for the gaze estimators, on users no model or setting here was selected on.

    python -m benchmarks.bench_gaze --users DIR [DIR ...] [--estimators gaze gaze-fusion fusion] [--json OUT]

Each ``--users`` folder is one unseen simulated person with gaze (``sim.record --user-seed K``, 40
reaches). For every estimator: f (th_target 0.6) at frames 2..12 on each folder (``python -m
intent.evaluate --estimator NAME --data DIR``), the mean over the folders and the lowest user at
frame 8; with ``gaze-fusion`` and ``fusion`` both run, gaze-fusion's lowest margin over the hand
estimator alone, frame by frame, over the users' mean (issue 34's pessimistic-end target).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from benchmarks.bench_intent import FRAMES, evaluate, f_row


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
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
