import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import scenarios.pickup as pickup
from scenarios.episode import perceived_index_of, reach_end_s
from scenarios.pickup import PickupConfig, PickupError, parse_args, run

REPO = Path(__file__).resolve().parents[2]
MODE_KEYS = {"completion_s", "success_rate", "wrong_cup_grasps", "wrong_commits"}


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("pickup") / "result.json"
    cfg = PickupConfig.of(compare=True, reactive=True, oracle=True, proactive=True, trials=3, seed=0, json=out,
                       plot=out.with_suffix(".png"), estimator="ien")  # (the IEN: its wrong commits are meant)
    run(cfg)
    return json.loads(out.read_text()), out


@pytest.mark.slow  # full pickup episodes
def test_json_has_documented_keys(compared):
    result, out = compared
    assert set(result["modes"]) == {"reactive", "oracle", "proactive"}
    for mode, summary in result["modes"].items():
        assert MODE_KEYS <= set(summary), mode
        assert set(summary["completion_s"]) >= {"mean", "ci95"}
    for mode in ("oracle", "proactive"):
        assert {"time_saved_vs_reactive_s", "time_saved_vs_reactive_pct", "oracle_share"} <= set(result["modes"][mode])
    for ep in result["episodes"]:
        assert {"mode", "trial", "success", "completion_s", "commit_s", "commit_frame", "wrong_commits",
                "retargets", "wrong_cup_grasp", "path_length_m"} <= set(ep)
    assert out.with_suffix(".png").stat().st_size > 0


@pytest.mark.slow  # full pickup episodes
def test_robot_picks_the_confirmed_cup(compared):
    result, _ = compared
    for ep in result["episodes"]:
        assert ep["success"], ep["reason"]
        assert not ep["wrong_cup_grasp"]
        assert ep["control"]["limit_violation_ticks"] == 0


@pytest.mark.slow  # full pickup episodes
def test_proactive_and_oracle_never_slower_than_reactive(compared):
    """In simulated time (deterministic), on these episodes with the shipped checkpoint: the
    oracle never slower than reactive, nor proactive where it committed right. A wrong early
    commit may cost more than waiting: the PMB2 has driven toward the wrong cup's placement and
    must brake, turn and drive again (trial 0 here: 10.12 s against reactive's 9.24 s); that
    episode must still pick the confirmed cup."""
    result, _ = compared
    by_trial = {}
    for e in result["episodes"]:
        by_trial.setdefault(e["trial"], {})[e["mode"]] = e
    assert any(t["proactive"]["wrong_commits"] > 0 for t in by_trial.values())
    assert any(t["proactive"]["wrong_commits"] == 0 for t in by_trial.values())
    for trial, t in by_trial.items():
        assert t["oracle"]["completion_s"] <= t["reactive"]["completion_s"] + 1e-9, trial
        if t["proactive"]["wrong_commits"] == 0:
            assert t["proactive"]["completion_s"] <= t["reactive"]["completion_s"] + 1e-9, trial
        assert t["proactive"]["success"] and not t["proactive"]["wrong_cup_grasp"], trial
    # the reactive robot starts only after the confirmation has crossed the channel
    for reactive in (e for e in result["episodes"] if e["mode"] == "reactive"):
        assert reactive["confirmation_arrived_s"] >= reactive["confirmation_sent_s"] + 0.13


@pytest.mark.slow  # full pickup episodes
def test_confirmation_crosses_in_the_same_time_in_every_mode(compared):
    """The hand frames streamed after the reach ends must not hold the confirmation back
    (default 150 +- 20 ms: the frame sent just before it can delay it to at most 170 ms)."""
    result, _ = compared
    for ep in result["episodes"]:
        delay = ep["confirmation_arrived_s"] - ep["confirmation_sent_s"]
        assert 0.13 - 1e-9 <= delay <= 0.17 + 1 / 240 + 1e-9, (ep["mode"], ep["trial"], delay)


def test_reach_end_from_speed():
    t = np.arange(60) / 30.0
    x = np.clip((t - 0.2) / 1.0, 0, 1)
    s = 10 * x**3 - 15 * x**4 + 6 * x**5
    g = np.stack([0.4 * s, 0 * s, 0 * s], axis=1)
    end = reach_end_s({"t_s": t, "grip_center_m": g})
    assert 1.05 < end < 1.25
    assert reach_end_s({"t_s": t, "grip_center_m": np.zeros((60, 3))}) == pytest.approx(t[-1])


def test_confirmed_point_maps_to_the_box_holding_it():
    boxes = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [-1, -1, -1, -1]])
    assert perceived_index_of(boxes, np.array([25, 5])) == 1
    assert perceived_index_of(boxes, np.array([14, 5])) == 0


@pytest.mark.parametrize("args,needle", [
    (["--proactive", "--th-target", "1.5"], "--th-target"),
    (["--proactive", "--latency-ms", "-5"], "latency"),
    (["--proactive", "--checkpoint", "/nonexistent/ckpt"], "--checkpoint"),
    (["--proactive", "--recordings", "/nonexistent/dir"], "--recordings"),
    (["--reactive", "--proactive"], "--compare"),
    (["--proactive", "--commit-frames", "0"], "--commit-frames"),
    (["--proactive", "--ien-horizon-frames", "1"], "--ien-horizon-frames"),
])
def test_bad_options_one_line(args, needle):
    r = subprocess.run([sys.executable, "-m", "scenarios.pickup", *args], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode != 0
    lines = [line for line in r.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_bad_recording_is_a_clear_error(tmp_path):
    bad = tmp_path / "trial.npz"
    np.savez(bad, format_version=np.int64(1))
    with pytest.raises(PickupError, match="field"):
        run(PickupConfig.of(proactive=True, recordings=bad, trials=1))


@pytest.mark.parametrize("argv,modes", [
    ([], ["proactive", "reactive"]),  # the default mode is proactive, with its baseline
    (["--hedge"], ["hedge", "reactive"]),
    (["--oracle", "--no-baseline"], ["oracle"]),
    (["--reactive"], ["reactive"]),
    (["--compare"], ["reactive", "proactive", "oracle", "hedge"]),
    (["--compare", "--proactive"], ["proactive"]),  # --compare runs what it is given, nothing more
    (["--compare", "--reactive", "--hedge"], ["reactive", "hedge"]),
])
def test_one_mode_runs_with_the_reactive_baseline_unless_told_not_to(argv, modes):
    cfg = parse_args(argv)
    cfg.validate()
    assert cfg.modes() == modes
    assert cfg.choice.no_baseline == ("--no-baseline" in argv)


def fake_episode(trial: dict, i: int, mode: str, cfg, models, log=None, frame_callback=None) -> dict:
    """An episode's report without running it: reactive takes 6 s, any other mode 4 s."""
    return {"mode": mode, "trial": i, "success": True, "completion_s": 6.0 if mode == "reactive" else 4.0 + 0.1 * i,
            "commit_s": None, "commit_frame": None, "wrong_commits": 0, "retargets": 0, "wrong_cup_grasp": False,
            "grasp_used": "wrap", "wall_s": 0.0, "reason": "picked", "safety": {}}


def test_run_adds_the_baseline_on_the_same_trials_and_prints_the_time_saved(monkeypatch, capsys):
    monkeypatch.setattr(pickup, "load_models", lambda cfg: None)
    monkeypatch.setattr(pickup, "load_trials", lambda cfg: [{}] * cfg.source.trials)
    monkeypatch.setattr(pickup, "run_episode", fake_episode)
    result = run(PickupConfig.of(hedge=True, trials=2))
    assert [(e["trial"], e["mode"]) for e in result["episodes"]] == [
        (0, "hedge"), (0, "reactive"), (1, "hedge"), (1, "reactive")]
    assert result["modes"]["hedge"]["time_saved_vs_reactive_s"] == pytest.approx(1.95)
    table = capsys.readouterr().out.splitlines()
    hedge_row = next(line for line in table if line.startswith("hedge"))
    assert "1.95" in hedge_row and "32.5" in hedge_row  # saved s, saved %
    alone = run(PickupConfig.of(hedge=True, trials=2, no_baseline=True))
    assert {e["mode"] for e in alone["episodes"]} == {"hedge"}


def test_episode_line_names_the_commit_frame_and_never_hides_a_safety_event():
    ep = fake_episode({}, 0, "oracle", None, None)
    ep.update(commit_s=0.15, commit_frame=None)
    line = pickup.episode_line(ep)
    assert "commit 0.15 s wrong commits" in line and "frame" not in line and line.endswith("ok")
    ep.update(mode="proactive", commit_frame=3, success=False, completion_s=None, reason="lifted cup 1, not the target",
              safety={"limit_violations": 2, "collisions": 0, "events": ["t 1.000 s (reach): arm_2_joint velocity"]})
    line = pickup.episode_line(ep)
    assert "completion - commit 0.15 s (frame 3)" in line and "FAILED (lifted cup 1, not the target)" in line
    assert line.endswith("SAFETY: 2 limit-violation ticks, 0 collision ticks (t 1.000 s (reach): arm_2_joint velocity)")
