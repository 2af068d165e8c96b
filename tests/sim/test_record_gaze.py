"""The eye tracker's study flags (issue 34, item 4): ``--gaze-accuracy-deg``, ``--gaze-lead-s``,
``--gaze-lookahead-rate`` reach the trial wherever one is made (``sim.record``, ``scenarios.pickup``),
change its gaze only (the hand frames bit for bit those without them), are recorded in
``index.json`` and refuse a folder recorded with others. (The ranges: tests/test_cli_ranges.py.)"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.record import main as record_main
from sim.record import parse_args
from sim.recording import load_trial
from sim.trial_maker import TrialMaker
from tests.helpers import refused

FRAMES = ["--frames", "12"]


def _trial(tmp_path, *flags):
    cfg = parse_args(["--trials", "1", "--seed", "5", "--out", str(tmp_path / "unused"), *FRAMES, *flags])
    maker = TrialMaker(cfg)
    try:
        return maker.make(cfg.seed, 0)
    finally:
        maker.close()


def test_the_flags_change_the_gaze_only(tmp_path):
    coarse, fine, own = (_trial(tmp_path, *f) for f in (["--gaze-accuracy-deg", "3"], ["--gaze-accuracy-deg", "0.5"], []))
    assert coarse["gaze"].style["accuracy_deg"] == 3.0 and fine["gaze"].style["accuracy_deg"] == 0.5
    assert own["gaze"].style["accuracy_deg"] not in (3.0, 0.5)  # the user's own (gus)
    for key in own:
        if key == "gaze":
            continue
        for other in (coarse, fine):
            a, b = own[key], other[key]
            assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), key  # bit for bit
    # the same samples' times and validity, another offset: the points differ
    np.testing.assert_array_equal(coarse["gaze"].t_s, fine["gaze"].t_s)
    both = coarse["gaze"].valid & fine["gaze"].valid
    assert both.sum() > 10
    assert np.abs(coarse["gaze"].px[both] - fine["gaze"].px[both]).mean() > 1.0
    # every other setting of the style is the user's own
    rest = {k: v for k, v in own["gaze"].style.items() if k != "accuracy_deg"}
    assert {k: v for k, v in coarse["gaze"].style.items() if k != "accuracy_deg"} == rest


def test_lead_and_lookahead_reach_the_style(tmp_path):
    t = _trial(tmp_path, "--gaze-lead-s", "0", "--gaze-lookahead-rate", "0.5")
    assert t["gaze"].style["target_lead_s"] == 0.0 and t["gaze"].style["lookahead_rate"] == 0.5


def test_the_folder_records_them_and_refuses_others(tmp_path, capfd):
    out = tmp_path / "rec"
    argv = ["--trials", "1", "--seed", "5", "--out", str(out), *FRAMES]
    assert record_main([*argv, "--gaze-accuracy-deg", "2", "--gaze-lead-s", "0.2"]) == 0
    index = json.loads((out / "index.json").read_text())
    assert index["gaze_settings"] == {"accuracy_deg": 2.0, "target_lead_s": 0.2}
    assert index["config"]["gaze_accuracy_deg"] == 2.0 and index["config"]["gaze_lookahead_rate"] is None
    assert load_trial(out / "trial_00000.npz")["gaze"].style["accuracy_deg"] == 2.0
    refused(record_main, [*argv, "--gaze-accuracy-deg", "3", "--gaze-lead-s", "0.2"], capfd, "sim.record",
            "--out", "tracker settings")
    refused(record_main, argv, capfd, "sim.record", "--out", "tracker settings")  # none = each user's own: other
    capfd.readouterr()
    assert record_main([*argv, "--gaze-accuracy-deg", "2", "--gaze-lead-s", "0.2"]) == 0  # the same: resumed
    assert "skipped 1 existing" in capfd.readouterr().out


@pytest.mark.parametrize("flags", [["--gaze-accuracy-deg", "1.5"], ["--gaze-lookahead-rate", "0"]])
def test_pickup_fresh_reaches_get_them(flags):
    from scenarios.pickup import load_trials
    from scenarios.pickup import parse_args as pickup_args

    cfg = pickup_args(["--trials", "1", "--seed", "5", *flags])
    (trial,) = load_trials(cfg)
    name = {"--gaze-accuracy-deg": "accuracy_deg", "--gaze-lookahead-rate": "lookahead_rate"}[flags[0]]
    assert trial["gaze"].style[name] == float(flags[1])


def test_pickup_refuses_them_with_recordings(tmp_path, capfd):
    from scenarios.pickup import main as pickup_main

    refused(pickup_main, ["--recordings", str(tmp_path), "--gaze-lead-s", "0.2"], capfd, "scenarios.pickup",
            "--gaze-lead-s", "recordings")
