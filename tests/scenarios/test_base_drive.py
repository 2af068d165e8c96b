"""The base drives as TIAGo's PMB2, a differential drive: in real pickup episodes -- reactive,
proactive with a wrong early commit (a re-target from the moving robot, braking and the way
back) and hedge -- its measured sideways speed in its own frame is 0 at every tick."""

import pytest

from scenarios.pickup import PickupConfig, run

pytestmark = pytest.mark.slow  # full pickup episodes

LATERAL_MPS = 1e-9  # "0": the rounding of the base's pose, tick to tick, is ~1e-14 m/s


@pytest.fixture(scope="module")
def episodes():
    """Seed 7's first two fresh reaches (the wrong commit there needs the robot to back out)."""
    cfg = PickupConfig.of(reactive=True, proactive=True, hedge=True, compare=True, trials=2, seed=7,
                          estimator="wrong-until-confirm")
    return run(cfg)["episodes"]


def test_the_base_never_moves_sideways(episodes):
    for e in episodes:
        s = e["safety"]
        assert s["base_lateral_speed_max_mps"] <= LATERAL_MPS, (e["mode"], e["trial"], s["base_lateral_speed_max_mps"])
        assert "base:lateral_speed" not in s["violation_kinds"]
        assert s["base_forward_speed_max_mps"] <= 1.0 + 1e-9 and s["base_yaw_rate_max_radps"] <= 1.05 + 1e-9


def test_the_episodes_drive_the_base_and_retarget(episodes):
    """The check above bites: the base drives and turns, and a proactive robot re-targets while moving."""
    assert max(e["safety"]["base_forward_speed_max_mps"] for e in episodes) > 0.05
    assert max(e["safety"]["base_yaw_rate_max_radps"] for e in episodes) > 0.05
    assert any(e["wrong_commits"] >= 1 for e in episodes if e["mode"] == "proactive")
    for e in episodes:
        assert e["success"], (e["mode"], e["trial"], e["reason"])
        assert e["safety"]["limit_violations"] == 0 and e["safety"]["collisions"] == 0, (e["mode"], e["trial"])
