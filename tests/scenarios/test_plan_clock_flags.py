"""--plan-clock on pickup, sweep, live and the environment: the default, the choices, bad input."""

import pytest

from scenarios import live, pickup, sweep
from scenarios.config import PickupConfig, PickupError
from tests.helpers import refused


@pytest.mark.parametrize("main, prog, extra", [
    (pickup.main, "scenarios.pickup", []),
    (sweep.main, "scenarios.sweep", ["--out", "unused"]),
    (live.main, "scenarios.live", ["--source", "webcam"]),
])
def test_an_unknown_plan_clock_is_one_line_naming_the_choices(main, prog, extra, capfd):
    refused(main, [*extra, "--plan-clock", "paused"], capfd, prog, "--plan-clock", "charged", "free", "wall")


def test_charged_is_the_default_and_live_charges_the_wall():
    assert PickupConfig().robot.plan_clock == "charged"
    assert pickup.parse_args([]).robot.plan_clock == "charged"
    assert sweep.parse_args(["--out", "x"]).plan_clock == "charged"
    assert sweep.parse_args(["--out", "x", "--plan-clock", "free"]).pickup_config().robot.plan_clock == "free"
    cfg, _ = live.parse_args(["--source", "webcam"])
    assert cfg.robot.plan_clock == "wall"


def test_the_environment_refuses_an_unknown_clock():
    from scenarios.env import TeleopPickupEnv

    with pytest.raises(PickupError, match="--plan-clock paused: give one of charged, free, wall"):
        TeleopPickupEnv(plan_clock="paused")
