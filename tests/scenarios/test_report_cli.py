"""``python -m scenarios.report PATH ... [--json OUT]``: pooling pickup results and sweep folders."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from scenarios.report import aggregate, main

REPO = Path(__file__).resolve().parents[2]


def episode(mode: str, trial: int, t: float | None, success: bool = True) -> dict:
    return {"mode": mode, "trial": trial, "success": success, "completion_s": t if success else None,
            "wrong_cup_grasp": False, "wrong_commits": int(mode == "proactive"), "retargets": 0,
            "safety": {"limit_violations": 0, "collisions": 0}}


def pickup_result(path: Path, seed: int, episodes: list[dict]) -> Path:
    """A file as ``python -m scenarios.pickup --json`` writes it (only what the report reads)."""
    path.write_text(json.dumps({"config": {"seed": seed, "trials": 2}, "modes": aggregate(episodes),
                                "episodes": episodes}))
    return path


def sweep_folder(folder: Path, cells: list[tuple[float, list[dict]]]) -> Path:
    """A folder as ``python -m scenarios.sweep`` writes it: per cell (latency, its episodes)."""
    folder.mkdir()
    (folder / "sweep.json").write_text(json.dumps({"format_version": 1, "seed": 5}))
    lines = []
    for latency, eps in cells:
        cell = {"latency_ms": latency, "jitter_ms": 20.0, "th_target": 0.6, "estimator": "ien", "checkpoint": "ck"}
        lines += [json.dumps({"cell": cell, "trial": e["trial"], "mode": e["mode"], "episode": e}) for e in eps]
    (folder / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return folder


@pytest.fixture
def inputs(tmp_path):
    # two files with the same seed and trial indices: their trial 0 episodes must not collide
    a = pickup_result(tmp_path / "a.json", 0, [episode("reactive", 0, 10.0), episode("proactive", 0, 8.0),
                                               episode("reactive", 1, 12.0), episode("proactive", 1, 9.0)])
    b = pickup_result(tmp_path / "b.json", 0, [episode("reactive", 0, 20.0), episode("proactive", 0, 14.0)])
    s = sweep_folder(tmp_path / "sweep", [(150.0, [episode("reactive", 0, 10.0), episode("proactive", 0, 9.0)]),
                                          (300.0, [episode("reactive", 0, 10.0), episode("proactive", 0, 10.0,
                                                                                         success=False)])])
    return a, b, s


def test_pools_pickup_files_and_a_sweep_on_their_own_trials(inputs, tmp_path, capsys):
    a, b, s = inputs
    out = tmp_path / "pooled.json"
    assert main([str(a), str(b), str(s), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [x["n_episodes"] for x in result["sources"]] == [4, 2, 2, 2]  # a, b, and the sweep's two cells
    assert [x["kind"] for x in result["sources"]] == ["pickup", "pickup", "sweep", "sweep"]
    assert result["sources"][2]["cell"]["latency_ms"] == 150.0 and result["sources"][2]["seed"] == 5
    assert result["n_episodes"] == 10
    r, p = result["modes"]["reactive"], result["modes"]["proactive"]
    assert r["n_episodes"] == p["n_episodes"] == 5  # none collided
    # common completed trials: a0, a1, b0, sweep-150 0 (sweep-300's proactive failed)
    assert r["completion_s"]["n"] == 4 and r["completion_s"]["mean"] == pytest.approx((10 + 12 + 20 + 10) / 4)
    assert p["time_saved_vs_reactive_s"] == pytest.approx((2 + 3 + 6 + 1) / 4)
    assert p["success_rate"] == pytest.approx(0.8) and p["wrong_commits"] == 5
    printed = capsys.readouterr().out
    assert "pooled 10 episodes" in printed and "proactive " in printed and "3.00" in printed


def test_pooling_keeps_modes_on_the_same_trials(tmp_path):
    """A file of reactive episodes and another of proactive ones are not paired: their trials differ."""
    a = pickup_result(tmp_path / "r.json", 0, [episode("reactive", 0, 10.0)])
    b = pickup_result(tmp_path / "p.json", 0, [episode("proactive", 0, 8.0)])
    out = tmp_path / "pooled.json"
    assert main([str(a), str(b), "--json", str(out)]) == 0
    modes = json.loads(out.read_text())["modes"]
    assert "time_saved_vs_reactive_s" not in modes["proactive"] and modes["proactive"]["completion_s"]["n"] == 0


def one_line_error(capfd, argv) -> str:
    capfd.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith("python -m scenarios.report: error: "), err
    return lines[0]


def test_bad_input_is_one_line(tmp_path, capfd, inputs):
    a, _, _ = inputs
    assert "no such file or folder" in one_line_error(capfd, [tmp_path / "missing.json"])
    (tmp_path / "not.json").write_text("{oops")
    assert "not JSON" in one_line_error(capfd, [tmp_path / "not.json"])
    (tmp_path / "other.json").write_text(json.dumps({"results": []}))
    assert "not a pickup result" in one_line_error(capfd, [tmp_path / "other.json"])
    (tmp_path / "bad_ep.json").write_text(json.dumps({"config": {}, "episodes": [{"mode": "reactive"}]}))
    assert "episode 0 has no 'trial'" in one_line_error(capfd, [tmp_path / "bad_ep.json"])
    (tmp_path / "empty").mkdir()
    assert "without episodes.jsonl" in one_line_error(capfd, [tmp_path / "empty"])
    assert "given twice" in one_line_error(capfd, [a, a])
    assert "--json" in one_line_error(capfd, [a, "--json", tmp_path])
    (tmp_path / "torn").mkdir()
    (tmp_path / "torn" / "episodes.jsonl").write_text('{"cell": 1}\n')
    assert "not a sweep episode record" in one_line_error(capfd, [tmp_path / "torn"])
    assert "required" in one_line_error(capfd, [])


def test_the_module_runs(inputs):
    a, _, s = inputs
    r = subprocess.run([sys.executable, "-m", "scenarios.report", str(a), str(s)], cwd=REPO, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert "pooled 8 episodes" in r.stdout
