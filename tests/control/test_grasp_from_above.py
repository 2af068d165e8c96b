"""A cup whose neighbours stand within every wrap's horizontal back-off (issue 26: the hand fits at
the grasp, but the pre-grasp 6 cm out along the approach meets the next cup): the wrap entered
straight down from above is found, its descent in the column above the grasp."""

import numpy as np
import pytest

from control.executor import PickExecutor
from control.grasps import from_above, grasp_candidates
from control.perception import CupEstimate
from control.session import PickSession
from sim.scene import SceneConfig, TableScene


def _cup(index, xy, table_z, radius, height, handle_yaw=None) -> CupEstimate:
    pos = np.array([xy[0], xy[1], table_z])
    if handle_yaw is None:
        return CupEstimate(index, pos, radius, height, table_z, 500, False)
    u = np.array([np.cos(handle_yaw), np.sin(handle_yaw), 0.0])
    return CupEstimate(index, pos, radius, height, table_z, 500, True, pos + u * (radius + 0.025) + [0, 0, 0.055],
                       handle_yaw, 50)


@pytest.fixture(scope="module")
def crowded():
    """A tall cup (handle unseen) between two cups: one at its front left, its handle toward the
    robot, and one 18.5 cm to its right and behind it, 10 cm of table between the walls."""
    with TableScene(SceneConfig(n_cups=2)) as scene:
        scene.reset(1001)
        ex = PickExecutor(scene)
        z = 0.8014
        cups = [_cup(0, (0.6973, -0.1829), z, 0.0385, 0.085, handle_yaw=-1.791),
                _cup(1, (0.5573, 0.1131), z, 0.0372, 0.086, handle_yaw=-2.672),
                _cup(2, (0.6656, -0.0009), z, 0.0425, 0.106)]
        yield ex, cups


def test_a_wrap_between_close_neighbours_comes_down_from_above(crowded):
    ex, cups = crowded
    start = ex.current_dofs()
    plan = ex.plan_pick(cups[2], "wrap", start, 2, cups, descend=True)
    assert plan.success and plan.search == "above", plan.message
    g = plan.grasp
    assert g.descent_m == ex.grasp_cfg.descent_m
    assert np.allclose(g.pregrasp_pose.translation - g.grasp_pose.translation, [0, 0, ex.grasp_cfg.descent_m])
    # the cause: the same grasp's horizontal back-off puts the open hand at a neighbour
    side = next(c for c in grasp_candidates(cups[2], "wrap", start[:2], ex.grasp_cfg, others=cups)
                if np.allclose(c.grasp_pose.homogeneous, g.grasp_pose.homogeneous))
    checker = ex.reach_checker(cups, 2)
    assert checker.hand_clearance(side.pregrasp_pose) < ex.cfg.clearance.reach_m
    assert checker.hand_obstacle(side.pregrasp_pose) in ("cup0", "cup1")
    assert checker.hand_clearance(g.pregrasp_pose) >= ex.cfg.clearance.reach_m


def test_from_above_keeps_the_grasp_and_raises_only_the_pregrasp():
    cup = _cup(0, (0.65, 0.0), 0.8, 0.04, 0.1)
    g = grasp_candidates(cup, "wrap", np.zeros(2))[0]
    up = from_above(g, 0.1)
    assert np.allclose(up.grasp_pose.homogeneous, g.grasp_pose.homogeneous)
    assert np.allclose(up.lift_pose.homogeneous, g.lift_pose.homogeneous)
    assert np.allclose(up.pregrasp_pose.rotation, g.grasp_pose.rotation)
    assert up.descent_m == 0.1 and g.descent_m == 0.0


@pytest.mark.slow
def test_the_rest_plan_falls_back_to_the_wrap_from_above(crowded):
    ex, cups = crowded
    session = PickSession(ex, cups)
    try:
        plan = session.rest_plan(2, "wrap")
    finally:
        session.close()
    assert plan.success and plan.search == "above" and plan.affordance == "wrap", plan.message
