"""The default estimator (issue 34, item 4): ``auto`` is gaze-fusion where the trial has gaze and
the IEN where it has none (a recording without gaze), decided per reach; an explicit
``--estimator ien`` keeps the IEN; the shipped checkpoints it needs load in a fresh process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from intent.estimators import AutoEstimator, GazeFusionEstimator, IENEstimator, make_estimator
from intent.evaluate_estimator import run_trial
from scenarios.config import AUTO, DEFAULT_IEN, PickupConfig

REPO = Path(__file__).resolve().parents[2]


class Stub:
    """An estimator that says who it is and counts its resets."""

    def __init__(self, p, reads_gaze=False):
        self.p, self.resets, self.gaze_seen = np.asarray(p, float), 0, []
        if reads_gaze:
            self.reads_gaze = True

    def reset(self, perception):
        self.resets += 1

    def step(self, frame, **kw):
        self.gaze_seen.append(kw.get("gaze", "no keyword"))
        return self.p.copy()


def test_auto_decides_per_reach_on_the_first_frame():
    ien, fused = Stub([0.9, 0.1]), Stub([0.2, 0.8], reads_gaze=True)
    auto = AutoEstimator(ien, fused)
    for gaze, used, want in ((None, "ien", ien), ("track", "gaze-fusion", fused), (None, "ien", ien)):
        auto.reset("perception")
        assert auto.used is None
        for _ in range(3):
            np.testing.assert_array_equal(auto.step(np.zeros((2, 2)), gaze=gaze), want.p)
        assert auto.used == used
    assert (ien.resets, fused.resets) == (2, 1)
    assert ien.gaze_seen == ["no keyword"] * 6 and fused.gaze_seen == ["track"] * 3  # the IEN is stepped as the IEN


def test_without_a_gaze_fusion_auto_is_the_ien():
    ien = Stub([1.0])
    auto = AutoEstimator(ien, None)
    auto.reset("perception")
    auto.step(np.zeros(1), gaze="track")
    assert auto.used == "ien"


def test_the_default_is_auto_and_ien_stays_ien():
    from scenarios.pickup import parse_args

    assert PickupConfig().estimator.name == AUTO == parse_args([]).estimator.name
    assert parse_args(["--estimator", "ien"]).estimator.name == "ien"


@pytest.fixture(scope="module")
def trial():
    from scenarios.pickup import load_trials

    return load_trials(PickupConfig.of(trials=1, seed=100))[0]


def test_auto_is_gaze_fusion_with_gaze_and_ien_without(trial):
    auto = make_estimator("auto", checkpoint=DEFAULT_IEN)
    assert isinstance(auto.ien, IENEstimator) and isinstance(auto.gaze_fusion, GazeFusionEstimator)
    assert trial["gaze"] is not None
    without = {k: v for k, v in trial.items() if k != "gaze"}  # a recording without gaze
    n = 8
    got_with = run_trial(auto, trial, trial["affordance"], trial["cup_bboxes_px"], 0, n)
    assert auto.used == "gaze-fusion"
    got_without = run_trial(auto, without, trial["affordance"], trial["cup_bboxes_px"], 0, n)
    assert auto.used == "ien"
    fused = run_trial(make_estimator("gaze-fusion", checkpoint=DEFAULT_IEN), trial, trial["affordance"],
                      trial["cup_bboxes_px"], 0, n)
    ien = run_trial(make_estimator("ien", checkpoint=DEFAULT_IEN), without, trial["affordance"],
                    trial["cup_bboxes_px"], 0, n)
    np.testing.assert_allclose(got_with, fused, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got_without, ien, rtol=0, atol=1e-9)
    assert not np.allclose(fused, ien)  # (the two differ on this reach: the test tells them apart)


def test_pickup_loads_auto_by_default_and_the_ien_when_told():
    from scenarios.pickup import load_models

    assert isinstance(load_models(PickupConfig.of()).estimator_for("proactive"), AutoEstimator)
    assert isinstance(load_models(PickupConfig.of(estimator="ien")).estimator_for("proactive"), IENEstimator)


def test_the_shipped_checkpoints_load_in_a_fresh_process():
    code = ("from intent.estimators import make_estimator; from scenarios.config import DEFAULT_IEN; "
            "e = make_estimator('auto', checkpoint=DEFAULT_IEN); "
            "print(type(e.gaze_fusion).__name__, type(e.gaze_fusion.hand).__name__, e.gaze_fusion.config.hand_estimator)")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["GazeFusionEstimator", "FusionEstimator", "fusion"]
