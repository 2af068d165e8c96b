"""A wrong early commit costs time, never the task: proactive with an estimator that names a wrong
cup firmly until the confirmation completes wherever reactive does, closes the hand only after the
confirmation, moves no other cup and touches nothing; and an episode is the same whatever ran
before it and with or without the plan-ahead worker."""

import pytest

from scenarios.episode import run_episode
from scenarios.pickup import PickupConfig, load_models, load_trials, run

pytestmark = pytest.mark.slow  # every test here runs full pickup episodes

WALL_KEYS = {"wall_s"}
# the session summary's wall-clock fields (their names say so); plans_ahead counts the goals handed to
# the worker: a setting, serial_planning, tells it apart
CONTROL_KEYS_APART = {"plans_ahead"}


@pytest.fixture(scope="module")
def wrong_until_confirm():
    """Seed 8's first two fresh reaches (trial 1's wrong commit needs the robot to back out: on the
    paused clock, where the PMB2 reaches the wrong cup before the confirmation; seed 7's, before
    the PMB2, did, and no longer do)."""
    cfg = PickupConfig.of(reactive=True, proactive=True, compare=True, trials=2, seed=8,
                          estimator="wrong-until-confirm", plan_clock="free")
    return run(cfg)


def test_proactive_completes_wherever_reactive_does(wrong_until_confirm):
    eps = wrong_until_confirm["episodes"]
    reactive = {e["trial"]: e for e in eps if e["mode"] == "reactive"}
    proactive = {e["trial"]: e for e in eps if e["mode"] == "proactive"}
    assert all(e["wrong_commits"] >= 1 for e in proactive.values())  # the estimator did commit wrongly
    for trial, r in reactive.items():
        if r["success"]:
            assert proactive[trial]["success"], proactive[trial]["reason"]
    assert not any(e["wrong_cup_grasp"] for e in eps)


def test_the_hand_closes_only_after_the_confirmation_and_on_nothing_else(wrong_until_confirm):
    for e in wrong_until_confirm["episodes"]:
        assert e["control"]["first_close_s"] >= e["confirmation_arrived_s"], e["trial"]
        assert e["other_cups_moved_m"] < 0.01, (e["mode"], e["trial"], e["other_cups_moved_m"])
        safety = e["safety"]
        assert {"limit_violations", "collisions", "max_tracking_error_rad", "min_table_clearance_m",
                "min_other_cup_clearance_m"} <= set(safety)
        assert safety["limit_violations"] == 0 and safety["collisions"] == 0, safety["events"][:3]
        assert safety["min_table_clearance_m"] > 0 and safety["min_other_cup_clearance_m"] > 0
    assert any(e["control"]["recoveries"] for e in wrong_until_confirm["episodes"])  # the back-out was exercised
    summary = wrong_until_confirm["modes"]
    assert all(s["safety_events"] == 0 for s in summary.values())


def _without_wall(ep: dict) -> dict:
    out = {k: v for k, v in ep.items() if k not in WALL_KEYS}
    out["control"] = {k: v for k, v in ep["control"].items() if "wall" not in k and k not in CONTROL_KEYS_APART}
    return out


@pytest.mark.determinism  # (.ci/run runs these again on one busy core, another hash seed)
@pytest.mark.parametrize("clock", ["charged", "free"])
def test_an_episode_is_the_same_alone_after_another_and_without_the_worker(clock):
    """Alone or after another, always; with or without the worker on the paused clock only (on the
    charged one the worker is a second planner: its plans are ready earlier, the same plans)."""
    cfg = PickupConfig.of(proactive=True, trials=2, seed=3, plan_clock=clock)
    models, trials = load_models(cfg), load_trials(cfg)
    alone = run_episode(trials[1], 1, "proactive", cfg, models)  # first in the process, with the worker
    run_episode(trials[0], 0, "proactive", cfg, models)
    serial = PickupConfig.of(proactive=True, trials=2, seed=3, serial_planning=clock == "free", plan_clock=clock)
    again = run_episode(trials[1], 1, "proactive", serial, models)  # after another trial (free: without the worker)
    assert alone["success"] and alone["commit_s"] is not None
    if clock == "free":  # (the worker's rest plans are its work, not the session's; a request it served
        for ep in (again, alone):  # planned nothing itself and is not listed: the rest is the same)
            for key in ("plans_work_s", "plans_charged_s", "plan_tries", "plan_kinds"):
                ep["control"].pop(key)
    assert _without_wall(again) == _without_wall(alone)
    assert alone["control"]["plans_ahead"] >= 1 and again["control"]["plans_ahead"] == (0 if clock == "free" else
                                                                                     alone["control"]["plans_ahead"])


@pytest.mark.parametrize("mode, affordance", [("hedge", "learned"), ("proactive", "oracle")])
def test_hedge_and_ground_truth_affordance_episodes_pick_safely(mode, affordance):
    result = run(PickupConfig.of(**{mode: True}, trials=1, seed=0, affordance=affordance, no_baseline=True))
    (ep,) = result["episodes"]
    assert ep["success"], ep["reason"]
    assert ep["safety"]["limit_violations"] == 0 and ep["safety"]["collisions"] == 0
