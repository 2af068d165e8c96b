"""A grasp search that fails names the physical cause (issue 26): a cup beyond every base
placement's reach, a handle with no gap for the hand (naming what the hand would touch); and the
wide search tries only placements the standard grid left out."""

import dataclasses

import numpy as np
import pytest

from control.executor import PickExecutor
from control.grasp_search import CAUSES
from control.perception import CupEstimate, estimate_cups
from sim.scene import SceneConfig, TableScene


@pytest.fixture(scope="module")
def setup():
    with TableScene(SceneConfig(n_cups=2)) as scene:
        scene.reset(1001)
        ex = PickExecutor(scene)
        yield scene, ex, [e for e in estimate_cups(scene.observe()) if e is not None]


def _cup(index, xy, z, handle_yaw=None) -> CupEstimate:
    pos = np.array([xy[0], xy[1], z])
    handle = None if handle_yaw is None else pos + np.array([np.cos(handle_yaw) * 0.07, np.sin(handle_yaw) * 0.07, 0.05])
    return CupEstimate(index, pos, 0.04, 0.1, z, 500, handle_yaw is not None, handle, handle_yaw, 50 if handle_yaw else 0)


def test_a_cup_beyond_every_base_placement_is_named_out_of_reach(setup):
    scene, ex, est = setup
    far = _cup(0, (2.6, 0.0), est[0].table_z_m)
    plan = ex.plan_pick(far, "wrap", ex.current_dofs(), 0, [far])
    assert not plan.success and plan.cause == "beyond_reach"
    assert "out of reach of every base placement" in plan.message and "attempts: beyond_reach" in plan.message


def test_a_handle_with_a_cup_right_behind_it_has_no_gap_for_the_hand(setup):
    scene, ex, est = setup
    z = est[0].table_z_m
    cup = _cup(0, (0.65, 0.0), z, handle_yaw=np.pi / 2)  # the handle points to the robot's left ...
    neighbour = _cup(1, (0.65, 0.165), z)  # ... at a cup whose wall stands 1.5 cm beyond the handle's bar
    plan = ex.plan_pick(cup, "handle", ex.current_dofs(), 0, [cup, neighbour])
    assert not plan.success and plan.cause == "hand_blocked", plan.message
    assert "no gap for the hand" in plan.message and "touch cup 1" in plan.message
    assert set(CAUSES) >= {"beyond_reach", "hand_blocked", "no_path", "ik_failed"}


def test_the_wide_search_tries_only_the_placements_the_standard_grid_left_out(setup):
    scene, ex, est = setup
    start = ex.current_dofs()
    std = [b for bases, _ in ex.grasps._tiers(est[0], "handle", start) for b in bases]
    wide = ex.grasps._tiers(est[0], "handle", start, wide=True)
    assert [keep for _, keep in wide] == [True, False]
    kept = wide[0][0]
    assert kept and not any(np.allclose(b, s) for b in kept for s in std[:1 + ex.cfg.search.handle_grid_bases])
    assert max(abs(b[1] - est[0].position_m[1]) for b in kept) == pytest.approx(max(ex.cfg.wide.lateral_offsets_m))
    assert dataclasses.replace(ex.cfg).wide.enabled
