"""End-to-end pick in PyBullet (one scene, ~10 s) and clear failures without motion."""

import json

import numpy as np
import pybullet as p
import pytest

from control.demo import parse_args
from control.executor import PickExecutor
from control.kinematics import ARM_JOINT_NAMES
from control.perception import CupEstimate, estimate_cups
from sim.scene import SceneConfig, TableScene


@pytest.fixture()
def scene():
    s = TableScene(SceneConfig(n_cups=2))
    yield s
    s.close()


def test_wrap_pick_really_lifts_the_cup(scene):
    scene.reset(1001)
    z_other, z0 = (c["position_m"][2] for c in scene.cup_poses())
    r = PickExecutor(scene).run(1, "wrap")
    assert r["success"], r["message"]
    assert r["limit_violations"] == 0
    assert r["min_clearance_m"] >= 0.01  # hand and arm clear of the table and the other cup
    assert r["max_tracking_error_rad"] < 0.05
    assert r["finger_links_on_part"] >= 1  # the closed fingers touch the cup's body
    assert scene.cup_poses()[1]["position_m"][2] - z0 >= 0.10
    assert scene.cup_poses()[0]["position_m"][2] == pytest.approx(z_other, abs=1e-3)  # the other cup stayed
    json.dumps(r, default=float)


def test_cup_out_of_reach_is_a_clear_failure_without_motion(scene):
    scene.reset(1001)
    obs = scene.observe()
    est = estimate_cups(obs)
    ex = PickExecutor(scene)
    start = ex.current_dofs()
    far = CupEstimate(index=0, position_m=np.array([1.9, 0.0, est[0].table_z_m]), radius_m=0.04, height_m=0.1,
                      table_z_m=est[0].table_z_m, n_body_points=100, has_handle=False)
    plan = ex.plan_pick(far, "wrap", start, 0, [far, est[1]])
    assert not plan.success
    assert "no reachable" in plan.message and "unreachable" in plan.message
    # the executor refuses before moving: a cup moved out of the camera's view is not perceived
    p.resetBasePositionAndOrientation(scene.cups[0].body_id, [3.0, 2.0, 0.8], [0, 0, 0, 1],
                                      physicsClientId=scene.client)
    q_before = scene.robot.joint_positions(ARM_JOINT_NAMES)
    r = ex.run(0, "wrap")
    assert not r["success"] and r["phase_reached"] == "plan"
    assert "not perceived" in r["message"]
    assert scene.robot.joint_positions(ARM_JOINT_NAMES) == q_before


def test_demo_cli_flags():
    cfg = parse_args(["--seed", "3", "--cup", "1", "--affordance", "handle", "--retarget-at", "1.5",
                      "--retarget-cup", "0", "--json", "out.json", "--video", "v.mp4"])
    assert (cfg.seed, cfg.cup, cfg.affordance, cfg.retarget_at, cfg.retarget_cup) == (3, 1, "handle", 1.5, 0)
    with pytest.raises(SystemExit):
        parse_args(["--seed", "3", "--cup", "1", "--affordance", "contain"])
    with pytest.raises(SystemExit):
        parse_args(["--seed", "3", "--cup", "1", "--affordance", "wrap", "--retarget-at", "1.0"])
