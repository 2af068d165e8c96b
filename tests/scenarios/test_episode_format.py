"""docs/episode-format.md names every key the code writes (no episode is run).

The keys come from the code itself: ``aggregate``'s output on fake episodes, the sweep's and the
report's outputs on fakes, and, for what only a real pick fills in, the source read with ``ast``:
the episode dict's keys (``scenarios/episode.py``), ``PickSession.summary()`` and
``SafetyMonitor.report()``.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from scenarios.report import Source, aggregate, pool
from scenarios.sweep import summarise
from scenarios.sweep_config import SweepConfig
from scenarios.sweep_files import GRID_AXES

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "episode-format.md"


@pytest.fixture(scope="module")
def named() -> set[str]:
    """Every `quoted` word of the doc."""
    return set(re.findall(r"`([^`\s]+)`", DOC.read_text()))


def undocumented(keys, named) -> list[str]:
    return sorted(set(keys) - named)


def nested_keys(d: dict) -> set[str]:
    out = set()
    for k, v in d.items():
        out.add(k)
        if isinstance(v, dict):
            out |= nested_keys(v)
    return out


def fake_episode(mode: str, trial: int, t: float) -> dict:
    return {"mode": mode, "trial": trial, "success": True, "completion_s": t, "wrong_cup_grasp": False,
            "wrong_commits": 0, "retargets": 0, "grasp_substituted": False,
            "safety": {"limit_violations": 0, "collisions": 0}}


def fake_episodes() -> list[dict]:
    times = {"reactive": 10.0, "proactive": 8.0, "oracle": 6.0, "hedge": 9.0}
    return [fake_episode(m, i, t + 0.1 * i) for m, t in times.items() for i in range(3)]


def returned_dict_keys(path: Path, cls: str, method: str) -> set[str]:
    """The string keys of the dict literal that ``cls.method`` returns."""
    tree = ast.parse(path.read_text())
    (c,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls]
    (f,) = [n for n in c.body if isinstance(n, ast.FunctionDef) and n.name == method]
    (ret,) = [n for n in ast.walk(f) if isinstance(n, ast.Return) and isinstance(n.value, ast.Dict)]
    return {k.value for k in ret.value.keys if isinstance(k, ast.Constant)}


def episode_keys_written(path: Path) -> set[str]:
    """Keys stored into the episode dict (``ep[...] =`` / ``self.ep[...] =``, and ``self.ep = {...}``)."""
    keys = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.Subscript) and isinstance(n.ctx, ast.Store) and isinstance(n.slice, ast.Constant):
            holder = n.value.id if isinstance(n.value, ast.Name) else getattr(n.value, "attr", None)
            if holder == "ep":
                keys.add(n.slice.value)
        if isinstance(n, ast.Assign) and isinstance(n.value, ast.Dict) and any(
                isinstance(t, ast.Attribute) and t.attr == "ep" for t in n.targets):
            keys |= {k.value for k in n.value.keys if isinstance(k, ast.Constant)}
    return keys


def test_summary_keys_documented(named):
    summary = aggregate(fake_episodes())
    assert {"time_saved_vs_reactive_ci95_s", "oracle_share", "completion_s"} <= nested_keys(summary["proactive"])
    assert undocumented(set().union(*(nested_keys(s) for s in summary.values())), named) == []


def test_safety_report_keys_documented(named):
    keys = returned_dict_keys(REPO / "control" / "safety.py", "SafetyMonitor", "report")
    assert {"limit_violations", "collisions", "events"} <= keys
    assert undocumented(keys, named) == []


def test_control_summary_keys_documented(named):
    keys = returned_dict_keys(REPO / "control" / "session.py", "PickSession", "summary")
    assert {"plans", "plan_wall_s", "goal"} <= keys
    assert undocumented(keys, named) == []


def test_episode_keys_documented(named):
    keys = episode_keys_written(REPO / "scenarios" / "episode.py") | episode_keys_written(REPO / "scenarios" / "pickup.py")
    assert {"mode", "trial", "completion_s", "safety", "control", "confirmation_arrived_s", "th_target"} <= keys
    assert undocumented(keys, named) == []


def test_sweep_and_report_files_documented(named, tmp_path):
    cfg = SweepConfig(out=tmp_path, modes=["reactive", "proactive"], trials=3)
    (cell,) = cfg.cells()
    records = [{"cell": dict(zip(GRID_AXES, [cell.latency_ms, cell.jitter_ms, cell.th_target, cell.estimator,
                                             cell.checkpoint])), "trial": e["trial"], "mode": e["mode"], "episode": e}
               for e in fake_episodes() if e["mode"] in cfg.modes]
    summary = summarise(cfg, records)
    keys = set(summary) | set(summary["grid"]) | set(summary["cells"][0]) | set(records[0]) | set(records[0]["cell"])
    pooled = pool([Source("a.json", "pickup", 0, fake_episodes())])
    keys |= set(pooled) | set(pooled["sources"][0])
    assert undocumented(keys, named) == []
    for name in ("sweep.json", "episodes.jsonl", "summary.json", "saving_vs_latency_<mode>.png"):
        assert name in named, name
