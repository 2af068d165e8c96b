"""The golden episodes: what ``python -m scenarios.pickup`` decides on one fixed fresh trial in
every mode, kept in ``tests/data/golden_episode.json`` so that a refactoring that changes a
decision or a number of the simulated timeline is caught (``tests/test_golden_episode.py``).

The reference holds every field of every episode and of the modes' summary but the wall-clock
ones (any key with ``wall`` in it: ``wall_s``, ``plan_wall_s``, ...), and the run's ``config``
(the JSON's settings) with the repository's paths made relative to it. Regenerate it only on
purpose, when a change of the timeline is meant (and say so in docs/CHANGELOG.md)::

    python -m tests.golden --write [--clock free]        # run the episodes in this checkout
    python -m tests.golden --write --from RESULT.json --repo DIR   # a result made in checkout DIR
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# per plan clock (control.plan_clock), a reference: the default charged clock, and the paused one
REFERENCES = {"charged": REPO / "tests" / "data" / "golden_episode.json",
              "free": REPO / "tests" / "data" / "golden_episode_free.json"}
REFERENCE = REFERENCES["charged"]
# one fresh trial of the held-out simulated user, every mode: the proactive and hedge episodes of
# this trial commit early to a wrong cup and re-target, so the reference covers a re-target too.
# The IEN by name: with pickup's default (auto: gaze-fusion, the trial has gaze) both commit to the
# right cup at once (proactive 4.79 s, no wrong commit, no re-target), and the reference would lose
# its re-target; the default's choice per trial is tested in tests/intent/test_auto_estimator.py
ARGV = ["--compare", "--seed", "100", "--trials", "1", "--estimator", "ien"]


def argv_of(clock: str) -> list[str]:
    """The golden flags on plan clock ``clock``."""
    return [*ARGV, "--plan-clock", clock]
PHYSICS_STEP_S = 1 / 240  # the simulation's step (sim.scene): every simulated time is a multiple of it


@dataclass(frozen=True)
class Tolerance:
    """How far a float of the reference may move before it counts as changed: ``abs_tol`` plus
    ``rel_tol`` of its size (``math.isclose``). Counts, decisions, strings and types: exactly."""

    kind: str
    abs_tol: float
    rel_tol: float
    why: str


# The one place the golden comparison's precision is stated, by the kind of number (found by its key).
TIMES = Tolerance("simulated time (s)", PHYSICS_STEP_S / 2, 0.0,
                  "times are whole physics steps: one step earlier or later is a change")
PERCEIVED_POSE = Tolerance("where the robot put its hand and base (m, unit vectors, rad)", 1e-3, 0.0,
                           "they follow the cups as perceived from depth pixels, and which pixels a fit keeps "
                           "flips with a library's last-bit rounding: 0.05-0.1 mm and 4e-4 of a direction moved "
                           "between two installs whose every decision, time and clearance agreed; 1 mm is a "
                           "sixth of a head-camera pixel at the cups (~6 mm), a grasp moved by a change moves cm")
GEOMETRY = Tolerance("other lengths (m) and angles (rad)", 1e-6, 0.0,
                     "a micrometre: clearances and tracking errors, moved 6e-9 by another install")
OTHER = Tolerance("ratios, shares, rates, probabilities", 1e-9, 1e-6,
                  "derived from the times and counts above, or from the same arithmetic as the geometry")
PERCEIVED_POSE_KEYS = frozenset({"grasp_position_m", "approach_dir", "base_xyyaw", "hand_path_m", "path_length_m"})
SUMMARY_TIME_KEYS = frozenset({"mean", "ci95"})  # the modes' completion-time statistics


def tolerance_for(key: str | None) -> Tolerance:
    """The precision a float under ``key`` (the innermost dict key above it) is compared at."""
    key = key or ""
    if key in PERCEIVED_POSE_KEYS:
        return PERCEIVED_POSE
    if key.endswith("_s") or key in SUMMARY_TIME_KEYS:
        return TIMES
    if key.endswith(("_m", "_rad")):
        return GEOMETRY
    return OTHER


def run_pickup(json_path: Path, clock: str = "charged") -> dict:
    """The pickup CLI's JSON on the golden trial, run in this process through its ``main``."""
    from scenarios.pickup import main

    status = main([*argv_of(clock), "--json", str(json_path)])
    if status != 0:
        raise RuntimeError(f"python -m scenarios.pickup {' '.join(argv_of(clock))} exited {status}")
    return json.loads(json_path.read_text())


def without_wall(value):
    """``value`` with every wall-clock key removed, at any depth."""
    if isinstance(value, dict):
        return {k: without_wall(v) for k, v in value.items() if "wall" not in k}
    if isinstance(value, list):
        return [without_wall(v) for v in value]
    return value


def portable_config(config: dict, repo: Path) -> dict:
    """The JSON's ``config`` with paths inside ``repo`` made relative to it and the ``--json``
    path (where this run wrote) left out of the comparison."""
    root = str(Path(repo).resolve()) + "/"
    out = {}
    for key, value in config.items():
        if key == "json":
            value = "<json>" if value is not None else None
        elif isinstance(value, str) and value.startswith(root):
            value = value[len(root):]
        out[key] = value
    return out


def decisions_of(result: dict, repo: Path) -> dict:
    """What the reference keeps of a pickup result (see the module's doc)."""
    return {"argv": argv_of(result["config"]["plan_clock"]), "config": portable_config(result["config"], repo),
            "modes": without_wall(result["modes"]), "episodes": without_wall(result["episodes"])}


def differences(reference, new, where: str = "", key: str | None = None) -> list[str]:
    """Every place where ``new`` differs from ``reference``: a key missing or added, another
    value or type, a float moved by more than its kind's :func:`tolerance_for`."""
    if isinstance(reference, dict) and isinstance(new, dict):
        out = [f"{where}.{k}: missing" for k in reference if k not in new]
        out += [f"{where}.{k}: added" for k in new if k not in reference]
        for k in reference:
            if k in new:
                out += differences(reference[k], new[k], f"{where}.{k}", k)
        return out
    if isinstance(reference, list) and isinstance(new, list):
        if len(reference) != len(new):
            return [f"{where}: {len(reference)} items, now {len(new)}"]
        return [d for i, (a, b) in enumerate(zip(reference, new)) for d in differences(a, b, f"{where}[{i}]", key)]
    if isinstance(reference, float) and isinstance(new, float):
        tol = tolerance_for(key)
        same = math.isclose(reference, new, rel_tol=tol.rel_tol, abs_tol=tol.abs_tol) or (
            math.isnan(reference) and math.isnan(new))
    else:  # (an int is not a float, nor a bool an int: a changed type is a change)
        same = type(reference) is type(new) and reference == new
    return [] if same else [f"{where}: {reference!r} -> {new!r}"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.golden", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="write the clock's reference (tests/data/golden_episode*.json)")
    ap.add_argument("--clock", choices=sorted(REFERENCES), default="charged", help="the plan clock's episodes")
    ap.add_argument("--from", dest="source", type=Path, default=None,
                    help="a pickup result JSON already made with the golden flags (else run them here)")
    ap.add_argument("--repo", type=Path, default=REPO, help="the checkout that made --from (its paths)")
    args = ap.parse_args(argv)
    if args.source is not None:
        result = json.loads(args.source.read_text())
    else:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            result = run_pickup(Path(tmp) / "golden.json", args.clock)
    new = decisions_of(result, args.repo)
    reference = REFERENCES[new["config"]["plan_clock"]]
    if args.write:
        reference.parent.mkdir(parents=True, exist_ok=True)
        reference.write_text(json.dumps(new, indent=1) + "\n")
        print(f"wrote {reference}")
        return 0
    diff = differences(json.loads(reference.read_text()), new)
    print("\n".join(diff) if diff else "the golden episodes are unchanged")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
