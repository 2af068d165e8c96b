"""The study of what gaze is worth (issue 34, item 4): the eye tracker's settings as grid axes of
``python -m scenarios.sweep`` (in its identity, in every record, trials made per setting) and
``python -m scenarios.report --plot`` drawing saving and wrong commits against each. Fake trials,
models and episodes (``EpisodeFunctions``): no episode runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scenarios.report import main as report_main
from scenarios.sweep import main
from scenarios.sweep_runner import EpisodeFunctions
from tests.helpers import read_rgb, refused


def fake_trials(cfg):
    """Trials that carry the tracker settings they were made with."""
    return [{"index": i, "gaze": cfg.gaze.style_settings()} for i in range(cfg.source.trials)]


def fake_models(cfg):
    return {"estimator": cfg.estimator.name}


def fake_episode(trial, trial_index, mode, cfg, models):
    """Proactive saves less and commits wrong more as the tracker's accuracy worsens (2 s - 0.5 s/deg)."""
    assert trial["gaze"] == cfg.gaze.style_settings()  # the cell's trials, made with its settings
    acc = cfg.gaze.accuracy_deg if cfg.gaze.accuracy_deg is not None else 1.0
    proactive = mode != "reactive"
    t = 10.0 + 0.1 * trial_index - (2.0 - 0.5 * acc) * proactive
    return {"mode": mode, "trial": trial_index, "success": True, "completion_s": np.float64(t), "commit_s": None,
            "commit_frame": None, "wrong_commits": int(acc) * proactive, "retargets": 0, "wrong_cup_grasp": False,
            "reason": "picked", "wall_s": 0.0, "estimator": cfg.estimator.name}


FAKE = EpisodeFunctions(fake_trials, fake_models, fake_episode)


def records(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def test_each_setting_is_a_cell_with_its_own_trials(tmp_path):
    out = tmp_path / "sw"
    assert main(["--out", str(out), "--gaze-accuracy-deg", "0.5", "1.5", "3", "--trials", "2",
                 "--estimator", "gaze-fusion"], FAKE) == 0
    recs = records(out)
    assert len(recs) == 3 * 2 * 2
    assert {r["cell"]["gaze_accuracy_deg"] for r in recs} == {0.5, 1.5, 3.0}
    assert all("gaze_lead_s" not in r["cell"] for r in recs)  # (not given: each user's own, not recorded)
    grid = json.loads((out / "sweep.json").read_text())
    assert grid["gaze_accuracy_deg"] == [0.5, 1.5, 3.0] and "gaze_lead_s" not in grid
    summary = json.loads((out / "summary.json").read_text())
    saved = {c["cell"]["gaze_accuracy_deg"]: c["modes"]["proactive"]["time_saved_vs_reactive_s"] for c in summary["cells"]}
    assert saved == pytest.approx({0.5: 1.75, 1.5: 1.25, 3.0: 0.5})
    assert (out / "gaze_accuracy_deg.png").is_file()  # the sweep draws it too


def test_a_resumed_sweep_with_other_gaze_axes_is_refused(tmp_path, capfd):
    out = tmp_path / "sw"
    assert main(["--out", str(out), "--gaze-lead-s", "0", "0.5", "--trials", "1"], FAKE) == 0

    def sweep_main(argv):
        return main(argv, FAKE)

    refused(sweep_main, ["--out", out, "--gaze-lead-s", "0", "1", "--trials", "1"], capfd, "scenarios.sweep",
            "--gaze-lead-s is 0 0.5 there, 0 1 here")
    refused(sweep_main, ["--out", out, "--trials", "1"], capfd, "scenarios.sweep", "--gaze-lead-s")  # left out
    refused(sweep_main, ["--out", out, "--gaze-lead-s", "0", "0.5", "--gaze-lookahead-rate", "0.2", "--trials", "1"],
            capfd, "scenarios.sweep", "--gaze-lookahead-rate")
    n = len(records(out))
    assert main(["--out", str(out), "--gaze-lead-s", "0", "0.5", "--trials", "1"], FAKE) == 0  # the same: resumed
    assert len(records(out)) == n


def test_an_older_folder_without_gaze_axes_is_refused_with_them(tmp_path, capfd):
    out = tmp_path / "sw"
    assert main(["--out", str(out), "--trials", "1"], FAKE) == 0
    assert "gaze_accuracy_deg" not in json.loads((out / "sweep.json").read_text())
    refused(lambda argv: main(argv, FAKE), ["--out", out, "--trials", "1", "--gaze-accuracy-deg", "2"], capfd,
            "scenarios.sweep", "--gaze-accuracy-deg")


def test_gaze_axes_refuse_recordings(tmp_path, capfd):
    refused(lambda argv: main(argv, FAKE), ["--out", tmp_path / "sw", "--recordings", tmp_path,
                                            "--gaze-accuracy-deg", "1", "2"], capfd, "scenarios.sweep", "recordings")


def test_report_plots_each_axis_the_sweeps_vary(tmp_path, capsys):
    sweeps = []
    for flag, values in (("--gaze-accuracy-deg", ["0.5", "1.5", "3"]), ("--gaze-lead-s", ["0", "1"]),
                         ("--gaze-lookahead-rate", ["0", "0.5"])):
        sweeps.append(tmp_path / flag.strip("-"))
        assert main(["--out", str(sweeps[-1]), flag, *values, "--trials", "2"], FAKE) == 0
    plots = tmp_path / "plots"
    capsys.readouterr()
    assert report_main([*map(str, sweeps), "--plot", str(plots)]) == 0
    printed = capsys.readouterr().out
    for name in ("gaze_accuracy_deg", "gaze_lead_s", "gaze_lookahead_rate"):
        assert f"plot: {plots / name}.png" in printed
        img = read_rgb(plots / f"{name}.png")
        assert img.shape[0] > 100 and (img != 255).any()
    # nothing varies a tracker setting: said, no plot
    flat = tmp_path / "flat"
    assert main(["--out", str(flat), "--trials", "1"], FAKE) == 0
    assert report_main([str(flat), "--plot", str(tmp_path / "none")]) == 0
    assert "no plot" in capsys.readouterr().out and not list((tmp_path / "none").glob("*.png"))


def test_the_points_of_the_plot(tmp_path):
    """Saving (%) and wrong commits per episode against the accuracy, from the report's own reading."""
    from scenarios.report import gaze_points, read_sources, sweep_summaries

    out = tmp_path / "sw"
    assert main(["--out", str(out), "--gaze-accuracy-deg", "0.5", "3", "--trials", "2"], FAKE) == 0
    (line,) = gaze_points(sweep_summaries(read_sources([out])), "gaze_accuracy_deg").values()
    (x0, s0, lo0, hi0, w0), (x1, s1, lo1, hi1, w1) = line
    base = 10.05  # reactive's mean completion
    assert (x0, x1) == (0.5, 3.0)
    assert s0 == pytest.approx(100 * 1.75 / base) and s1 == pytest.approx(100 * 0.5 / base)
    assert lo0 == pytest.approx(s0) and hi1 == pytest.approx(s1)  # the same saving on every trial
    assert (w0, w1) == (0.0, 3.0)
