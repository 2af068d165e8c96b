"""The safety monitor counts what it must: contacts with the table, other cups and the robot's own
body, measured limits and tracking error -- and nothing on a clean standstill."""

import numpy as np
import pybullet as p
import pytest

from control.executor import PickExecutor
from control.kinematics import ARM_JOINT_NAMES
from control.motion import MotionSample
from control.safety import SafetyConfig, SafetyMonitor
from sim.scene import SceneConfig, TableScene


@pytest.fixture()
def scene():
    with TableScene(SceneConfig(n_cups=2)) as s:
        s.reset(1001)
        yield s


def _sample(dofs) -> MotionSample:
    z = np.zeros(len(dofs))
    return MotionSample(np.asarray(dofs, float), z, z.copy(), z.copy(), True, 0.0, False)


def _hold(scene, ex, dofs, monitor, ticks=3):
    """Put the robot at ``dofs`` (teleported) and run the monitor for a few ticks."""
    scene.robot.set_base_pose(*dofs[:3])
    scene.robot.reset_joints({n: float(v) for n, v in zip(ARM_JOINT_NAMES, dofs[3:])})
    for _ in range(ticks):
        ex.apply(dofs, np.zeros(len(dofs)), {})
        scene.step(1)
        monitor.tick(_sample(dofs), "test")


def test_a_standstill_at_home_is_clean(scene):
    ex = PickExecutor(scene)
    monitor = SafetyMonitor(scene, ex.kin, ex.limits)
    _hold(scene, ex, ex.current_dofs(), monitor, ticks=20)
    r = monitor.report()
    assert (r["limit_violations"], r["collisions"], r["events"]) == (0, 0, [])
    assert r["max_tracking_error_rad"] < 1e-3 and r["ticks"] == 20
    assert 0 < r["min_table_clearance_m"] <= SafetyConfig().query_m


def test_the_hand_in_the_table_is_a_collision_named_table(scene):
    ex = PickExecutor(scene)
    monitor = SafetyMonitor(scene, ex.kin, ex.limits)
    home = ex.current_dofs()
    _hold(scene, ex, home, monitor, ticks=1)
    assert monitor.collisions == 0
    palm = scene.robot.link_pose("hand_palm_link")[:3, 3]
    _, orn = p.getBasePositionAndOrientation(scene.table_id, physicsClientId=scene.client)
    p.resetBasePositionAndOrientation(scene.table_id, palm.tolist(), orn, physicsClientId=scene.client)  # table onto the hand
    monitor = SafetyMonitor(scene, ex.kin, ex.limits)  # (it reads the table's box once: the table never moves)
    _hold(scene, ex, home, monitor, ticks=2)
    r = monitor.report()
    assert r["collisions"] == 2 and r["touched"] == ["table"], r
    assert r["min_table_clearance_m"] < 0.0 and any("contact with table" in e for e in r["events"])


def _cup_plan_args(ex, scene, cup):
    from control.perception import estimate_cups

    est = estimate_cups(scene.observe())
    return est[cup], "wrap", ex.current_dofs(), cup, est


def test_the_cup_being_grasped_is_not_a_collision_but_the_other_is(scene):
    ex = PickExecutor(scene)
    monitor = SafetyMonitor(scene, ex.kin, ex.limits)
    plan = ex.plan_pick(*_cup_plan_args(ex, scene, 1))
    assert plan.success
    monitor.set_grasped(scene.cups[1].body_id)
    _hold(scene, ex, plan.dofs_grasp, monitor, ticks=2)
    assert not any(t == "cup 1" for t in monitor.touched)
    # the same pose, cup 1 moved under the hand and counted as "another" cup: a collision
    other = SafetyMonitor(scene, ex.kin, ex.limits)
    pos = np.array(scene.cup_poses()[1]["position_m"])
    palm = scene.robot.link_pose("hand_palm_link")[:3, 3]
    p.resetBasePositionAndOrientation(scene.cups[1].body_id, [palm[0], palm[1], pos[2]], [0, 0, 0, 1],
                                      physicsClientId=scene.client)
    _hold(scene, ex, plan.dofs_grasp, other, ticks=2)
    assert other.collisions >= 1 and "cup 1" in other.touched
    assert other.min_other_cup_clearance_m <= 0.0


def test_the_palm_in_the_torso_is_a_self_collision(scene):
    """A configuration whose palm lies inside the torso (the planner's own checker says so)."""
    ex = PickExecutor(scene)
    checker = ex.checker_for([])
    rng = np.random.default_rng(0)
    home = ex.current_dofs()
    for _ in range(4000):
        d = home.copy()
        d[4:] = rng.uniform(ex.kin.lower[4:], ex.kin.upper[4:])
        if checker._self_nearest(_centres(checker, d), 1.0) - 0.01 < -0.02:
            break
    else:
        pytest.fail("no self-colliding configuration found")
    monitor = SafetyMonitor(scene, ex.kin, ex.limits)
    _hold(scene, ex, d, monitor, ticks=1)
    assert any(t.startswith("self") for t in monitor.touched), monitor.report()


def _centres(checker, dofs):
    import pinocchio as pin

    q, i = checker._q, checker._root_iq
    q[i:i + 4] = [dofs[0], dofs[1], np.cos(dofs[2]), np.sin(dofs[2])]
    q[checker._arm_iq] = dofs[3:]
    pin.forwardKinematics(checker.model, checker.data, q)
    for j in checker._moving_joints:
        checker._placements[j] = checker.data.oMi[j].homogeneous[:3]
    return (checker._placements @ checker._centre_h.T)[checker._element_joint, :, checker._element_rows]


def test_a_joint_beyond_its_limit_and_a_large_tracking_error_are_violations(scene):
    ex = PickExecutor(scene)
    monitor = SafetyMonitor(scene, ex.kin, ex.limits)
    d = ex.current_dofs()
    d[4] = ex.kin.upper[4]  # the reference at arm_1's URDF limit ...
    beyond = d.copy()
    beyond[4] = ex.kin.upper[4] + 0.05  # ... the measured joint past it
    scene.robot.reset_joints({n: float(v) for n, v in zip(ARM_JOINT_NAMES, beyond[3:])})
    monitor.tick(_sample(d), "test")
    assert monitor.limit_violations == 1
    assert "arm_1_joint:measured_position" in monitor.violation_kinds
    assert "arm:tracking_error" not in monitor.violation_kinds  # 0.05 rad: within the tracking bound
    far = d.copy()
    far[6] += 0.3
    scene.robot.reset_joints({n: float(v) for n, v in zip(ARM_JOINT_NAMES, far[3:])})
    monitor.tick(_sample(d), "test")
    assert "arm:tracking_error" in monitor.violation_kinds and monitor.max_tracking_error >= 0.3 - 1e-6
    r = monitor.report()
    assert r["limit_violations"] == 2 and sum(e.split(": ", 1)[1].startswith("limit") for e in r["events"]) == 2
