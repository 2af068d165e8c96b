"""Aggregating pickup episodes: completion time per mode, time saved, oracle share."""

from __future__ import annotations

import math

import numpy as np

from scenarios.config import MODES


def mean_ci95(values: list[float]) -> dict:
    """Mean and a 95% Student-t interval of the mean (the mean itself for one value)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if len(x) == 0:
        return {"mean": None, "ci95": [None, None], "n": 0}
    m = float(x.mean())
    if len(x) < 2:
        return {"mean": m, "ci95": [m, m], "n": 1}
    from scipy import stats

    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return {"mean": m, "ci95": [m - half, m + half], "n": int(len(x))}


def aggregate(episodes: list[dict]) -> dict:
    """Per-mode summary in the documented JSON layout.

    Completion times are compared on the trials that every compared mode completed, so that
    a failed episode does not make a mode look faster; failures count in ``success_rate``.
    """
    modes = [m for m in MODES if any(e["mode"] == m for e in episodes)]
    by_mode = {m: {e["trial"]: e for e in episodes if e["mode"] == m} for m in modes}
    common = set.intersection(*[{t for t, e in by_mode[m].items() if e["success"]} for m in modes]) if modes else set()
    out: dict = {}
    for m in modes:
        eps = list(by_mode[m].values())
        times = [by_mode[m][t]["completion_s"] for t in sorted(common)]
        out[m] = {
            "completion_s": mean_ci95(times),
            "success_rate": float(np.mean([e["success"] for e in eps])) if eps else 0.0,
            "wrong_cup_grasps": int(sum(e["wrong_cup_grasp"] for e in eps)),
            "wrong_commits": int(sum(e["wrong_commits"] for e in eps)),
            "retargets": int(sum(e["retargets"] for e in eps)),
            "safety_events": int(sum(_safety_events(e) for e in eps)),
            "grasp_substitution_rate": float(np.mean([bool(e.get("grasp_substituted")) for e in eps])) if eps else 0.0,
            "n_episodes": len(eps),
        }
    if "reactive" in out and common:
        base = np.array([by_mode["reactive"][t]["completion_s"] for t in sorted(common)])
        oracle = (np.array([by_mode["oracle"][t]["completion_s"] for t in sorted(common)])
                  if "oracle" in out else None)
        for m in modes:
            if m == "reactive":
                continue
            mine = np.array([by_mode[m][t]["completion_s"] for t in sorted(common)])
            saved = float(np.mean(base - mine))
            out[m]["time_saved_vs_reactive_s"] = saved
            out[m]["time_saved_vs_reactive_pct"] = float(100.0 * saved / np.mean(base))
            if oracle is not None:
                oracle_saved = float(np.mean(base - oracle))
                out[m]["oracle_share"] = float(saved / oracle_saved) if oracle_saved > 1e-9 else None
    return out


def _safety_events(ep: dict) -> int:
    """Control ticks with a limit violation plus ticks with a collision (0 for an episode that never moved)."""
    s = ep.get("safety") or {}
    return int(s.get("limit_violations", 0)) + int(s.get("collisions", 0))


def format_table(summary: dict) -> str:
    head = f"{'mode':<10} {'completion s (95% CI)':<26} {'saved s':>8} {'saved %':>8} {'oracle share':>13} " \
           f"{'success':>8} {'wrong cup':>10} {'wrong commits':>14} {'viol+coll':>10}"
    lines = [head, "-" * len(head)]
    for m, s in summary.items():
        c = s["completion_s"]
        ci = f"{c['mean']:.2f} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}]" if c["mean"] is not None else "n/a"

        def fmt(key, spec, s=s):
            v = s.get(key)
            return format(v, spec) if isinstance(v, (int, float)) else "-"

        lines.append(f"{m:<10} {ci:<26} {fmt('time_saved_vs_reactive_s', '8.2f'):>8} "
                     f"{fmt('time_saved_vs_reactive_pct', '8.1f'):>8} {fmt('oracle_share', '13.2f'):>13} "
                     f"{s['success_rate']:>8.2f} {s['wrong_cup_grasps']:>10d} {s['wrong_commits']:>14d} "
                     f"{s.get('safety_events', 0):>10d}")
    return "\n".join(lines)
