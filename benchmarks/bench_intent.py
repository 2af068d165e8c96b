"""Issue 25's protocol: the estimators on users and reaches no model here was fitted or selected on.

    python -m benchmarks.bench_intent --users DIR [DIR ...] [--human DIR] [--estimators ien motion fusion]
                                      [--adapt-first 20] [--json OUT]

Each ``--users`` folder is one unseen simulated person (``sim.record --user-seed K``, 40 reaches
on fresh 2- and 3-cup scenes); ``--human`` the shared real reaches replayed onto 3-cup scenes
(``sim.human_reach``, ``sim.record --kinematics``). For every estimator: f (th_target 0.6) at
frames 2..12 zero-shot on each folder (``python -m intent.evaluate --estimator NAME --data DIR``),
and for motion and fusion adapted on each user's first K reaches and tested on the rest
(``--adapt-first K``) beside the same estimator zero-shot on the same test reaches.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from intent.evaluate import EvaluateConfig, run
from intent.scoring import prf

FRAMES = (2, 4, 6, 8, 10, 12)
IEN = "checkpoints/depth-ao"


def f_row(result: dict) -> list[float]:
    f = result["th_target"]["0.6"]["f"]
    return [round(float(f[k - 1]), 3) for k in FRAMES]


def evaluate(estimator: str, data: str, adapt_first: int | None = None) -> dict:
    cfg = EvaluateConfig(data=data, estimator=estimator, checkpoint=[IEN] if estimator == "ien" else [],
                         adapt_first=adapt_first)
    return run(cfg)[0]


def f8_on(result: dict, first: int) -> float:
    """f (th 0.6) at frame 8 of a zero-shot result restricted to its trials from ``first`` on (an
    estimator that does not adapt scores each trial alone, so its rows are those of a run on them)."""
    rows = result["per_trial"][first:]
    declared = np.array([r["declared"]["0.6"][7] for r in rows])
    return round(float(prf(np.where(declared == -2, 10 ** 6, declared), np.array([r["target_index"] for r in rows]))[0]), 3)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_intent", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--users", nargs="+", required=True)
    p.add_argument("--human", default="")
    p.add_argument("--estimators", nargs="+", default=["ien", "motion", "fusion"])
    p.add_argument("--adapt-first", type=int, default=20)
    p.add_argument("--json", default="")
    args = p.parse_args(argv)
    out = {"frames": list(FRAMES), "adapt_first": args.adapt_first, "estimators": {}}
    for est in args.estimators:
        rows, zero_shot = {"zero_shot": {}, "adapted": {}}, {}
        for d in args.users + ([args.human] if args.human else []):
            zero_shot[d] = evaluate(est, d)
            rows["zero_shot"][d] = f_row(zero_shot[d])
            print(f"{est:7s} {Path(d).name:12s} zero-shot f(0.6) frames 2..12: {rows['zero_shot'][d]}", flush=True)
        if est in ("motion", "fusion"):
            for d in args.users:
                r = evaluate(est, d, args.adapt_first)
                rows["adapted"][d] = {"f_frame8": round(float(r["th_target"]["0.6"]["f"][7]), 3),
                                      "zero_shot_same_test_f_frame8": f8_on(zero_shot[d], args.adapt_first),
                                      "learning_curve": r["adaptation"]["learning_curve"],
                                      "update_s": r["adaptation"]["update_s"]}
                print(f"{est:7s} {Path(d).name:12s} adapted on {args.adapt_first}: f8 {rows['adapted'][d]['f_frame8']} "
                      f"(zero-shot on the same test {rows['adapted'][d]['zero_shot_same_test_f_frame8']})", flush=True)
        users = [rows["zero_shot"][d] for d in args.users]
        rows["users_mean"] = np.mean(users, 0).round(3).tolist()
        rows["users_min_frame8"] = float(min(u[3] for u in users))
        out["estimators"][est] = rows
        print(f"{est:7s} mean over {len(users)} users: {rows['users_mean']} (min at frame 8 {rows['users_min_frame8']})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
