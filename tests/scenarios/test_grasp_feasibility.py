"""Grasp feasibility a person would expect (issue 26), on a real episode: user-seed 16's trial 20
(seed 416), where the confirmed cup's handle points toward the robot and its neighbour, so every
handle hook from the standard base grid has the hand or forearm on a known obstacle, and the
wrap substitute is blocked too (every mode failed there before). The robot finds the hook from a
base placement farther along the table (the wide search), previewed and monitored as every plan."""

from __future__ import annotations

import pytest

from scenarios.config import PickupConfig
from scenarios.episode import run_episode
from scenarios.pickup import load_models

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    from sim.trial_maker import RecordConfig, TrialMaker

    maker = TrialMaker(RecordConfig(out=tmp_path_factory.mktemp("s16"), seed=416, trials=60, user_seed=16))
    try:
        return maker.make(416, 20)
    finally:
        maker.close()


def test_the_handle_facing_a_neighbour_is_picked_from_another_base_placement(trial):
    assert str(trial["grasp_type"]) == "handle"
    cfg = PickupConfig.of(reactive=True, seed=416)
    ep = run_episode(trial, 20, "reactive", cfg, load_models(cfg))
    assert ep["success"], ep["reason"]
    way = ep["control"]["grasp_way"]
    assert way["search"] == "wide" and ep["control"]["wide_plans"] == 1
    assert way["affordance"] == ep["grasp_used"] == "handle" and way["hook"] in ("upright", "inverted")
    assert len(way["base_xyyaw"]) == 3 and way["grasp_position_m"] and way["approach_dir"]
    s = ep["safety"]
    assert (s["limit_violations"], s["collisions"]) == (0, 0), s["events"]
    assert ep["other_cups_moved_m"] < 0.01
