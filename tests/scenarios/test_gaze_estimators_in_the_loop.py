"""The gaze estimators where ``--estimator NAME`` is taken: the Gymnasium environment steps them on
the recording's gaze exactly as the offline evaluation does, and pickup refuses a malformed
gaze-fusion folder in one line."""

import gymnasium
import numpy as np
import pytest

from intent.estimators import make_estimator
from intent.evaluate_estimator import run_trial
from scenarios.pickup import PickupConfig, load_trials, main


@pytest.fixture(scope="module")
def trial():
    """The first fresh reach of ``python -m scenarios.pickup --seed 0`` (with gaze, as recorded by default)."""
    return load_trials(PickupConfig.of(trials=1, seed=0))[0]


@pytest.mark.parametrize("name", ["gaze", "gaze-fusion"])
def test_the_environment_steps_a_gaze_estimator_as_the_evaluation_does(trial, name):
    assert trial["gaze"] is not None
    offline = run_trial(make_estimator(name), trial, trial["affordance"], trial["cup_bboxes_px"], 0, 3)
    env = gymnasium.make("scenarios:TeleopPickup-v0", recordings=[trial], affordance="oracle", serial_planning=True,
                         estimator=name)
    try:
        obs, _ = env.reset(options={"trial": 0})
        seen = [obs["probabilities"][:offline.shape[1]]]
        for _ in range(2):
            obs, *_ = env.step(0)
            seen.append(obs["probabilities"][:offline.shape[1]])
    finally:
        env.close()
    np.testing.assert_allclose(np.array(seen), offline, rtol=0, atol=1e-6)  # (the observation is float32)


def test_pickup_refuses_a_malformed_gaze_fusion_folder_in_one_line(tmp_path, capsys):
    (tmp_path / "config.json").write_text('{"model_type": "teleop-intent/gaze-fusion", "hand_estimator": "fusion"}')
    assert main(["--proactive", "--estimator", "gaze-fusion", "--motion-checkpoint", str(tmp_path)]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and "gaze-fusion config" in lines[0] and str(tmp_path) in lines[0], lines
