"""Plans inside the hardware limits with a margin (issue 26): Ruckig plans the torso and arm at
``MotionMargins.velocity_margin`` / ``acceleration_margin`` of their URDF / documented limits,
every executed reference stays there, the motors follow, and the monitor counts a reference
that breaks the margin."""

import numpy as np
import pytest

from control.config import ExecutorConfig
from control.executor import PickExecutor
from control.kinematics import ARM_JOINT_NAMES, DOF_NAMES
from control.motion import MOTOR_DOFS, MotionLimits, MotionSample
from control.ruckig_plans import plan
from control.safety import SafetyMonitor
from sim.scene import SceneConfig, TableScene

TOL = 1e-6


def test_the_limits_carry_the_margin_on_the_motor_dofs_only(kin):
    cfg = ExecutorConfig()
    assert 0.9 <= cfg.motion.velocity_margin < 1.0 and 0.9 <= cfg.motion.acceleration_margin < 1.0
    L = MotionLimits.from_kinematics(kin, cfg.motion.velocity_margin, cfg.motion.acceleration_margin)
    np.testing.assert_allclose(L.max_velocity[MOTOR_DOFS], cfg.motion.velocity_margin * kin.max_velocity[MOTOR_DOFS])
    np.testing.assert_allclose(L.max_acceleration[MOTOR_DOFS], cfg.motion.acceleration_margin * kin.max_acceleration[MOTOR_DOFS])
    np.testing.assert_array_equal(L.max_velocity[:3], kin.max_velocity[:3])  # the base: kinematic, unchanged
    np.testing.assert_array_equal(L.max_jerk, kin.max_jerk)
    with pytest.raises(ValueError, match="velocity_margin"):
        MotionLimits.from_kinematics(kin, 1.2)


def test_a_rest_to_rest_plan_stays_inside_the_margin_sample_by_sample(kin):
    cfg = ExecutorConfig()
    L = MotionLimits.from_kinematics(kin, cfg.motion.velocity_margin, cfg.motion.acceleration_margin)
    start = kin.lower + 0.3 * (kin.upper - kin.lower)
    goal = start.copy()
    goal[4:] = kin.lower[4:] + 0.7 * (kin.upper[4:] - kin.lower[4:])  # the arm only (the base and torso stay)
    tr = plan(L, start, goal)
    vmax = acc_max = 0.0
    for t in np.arange(0.0, tr.duration_s, 1.0 / 240.0):
        _, v, a = tr.sample(t)
        vmax = max(vmax, float(np.max(np.abs(v[MOTOR_DOFS]) / kin.max_velocity[MOTOR_DOFS])))
        acc_max = max(acc_max, float(np.max(np.abs(a[MOTOR_DOFS]) / kin.max_acceleration[MOTOR_DOFS])))
    assert vmax <= cfg.motion.velocity_margin + TOL and acc_max <= cfg.motion.acceleration_margin + TOL
    assert vmax > cfg.motion.velocity_margin - 0.02  # the plan uses what the margin leaves (a long move cruises)
    slower = plan(MotionLimits.from_kinematics(kin), start, goal)
    assert tr.duration_s > slower.duration_s  # the margin costs time


@pytest.fixture()
def scene():
    with TableScene(SceneConfig(n_cups=2)) as s:
        s.reset(1001)
        yield s


def test_an_executed_pick_keeps_every_reference_inside_the_margin_and_the_motors_follow(scene, monkeypatch):
    samples = []
    tick = SafetyMonitor.tick

    def recording(self, sample, phase):
        samples.append((np.array(sample.velocity), np.array(sample.acceleration)))
        tick(self, sample, phase)

    monkeypatch.setattr(SafetyMonitor, "tick", recording)
    ex = PickExecutor(scene)
    r = ex.run(1, "wrap")
    assert r["success"], r["message"]
    v = np.array([s[0] for s in samples])[:, MOTOR_DOFS]
    a = np.array([s[1] for s in samples])[:, MOTOR_DOFS]
    kin, cfg = ex.kin, ex.cfg
    assert np.all(np.abs(v) <= cfg.motion.velocity_margin * kin.max_velocity[MOTOR_DOFS] * (1 + TOL) + TOL)
    assert np.all(np.abs(a) <= cfg.motion.acceleration_margin * kin.max_acceleration[MOTOR_DOFS] * (1 + TOL) + TOL)
    s = r["safety"]
    assert (s["limit_violations"], s["collisions"]) == (0, 0), s["events"]
    assert s["max_velocity_ratio"] < 1.0 and s["max_tracking_error_rad"] < 0.1


def _sample(dofs, velocity) -> MotionSample:
    z = np.zeros(len(dofs))
    return MotionSample(np.asarray(dofs, float), np.asarray(velocity, float), z, z.copy(), False, 0.0, False)


def test_the_monitor_counts_a_reference_beyond_the_margin_and_a_measured_speed_beyond_the_limit(scene):
    import pybullet as p

    ex = PickExecutor(scene)
    monitor = SafetyMonitor(scene, ex.kin, ex.limits)
    d = ex.current_dofs()
    i = DOF_NAMES.index("arm_3_joint")
    ok = np.zeros(len(d))
    ok[i] = 0.89 * ex.kin.max_velocity[i]
    monitor.tick(_sample(d, ok), "test")
    assert monitor.limit_violations == 0, monitor.events
    over = ok.copy()
    over[i] = 0.95 * ex.kin.max_velocity[i]  # inside the hardware's limit, beyond the plans' margin
    monitor.tick(_sample(d, over), "test")
    assert monitor.limit_violations == 1 and "arm_3_joint:velocity" in monitor.violation_kinds
    # the measured joint moving at 1.1 x its URDF limit (the reference inside the margin)
    j = scene.robot.joint_index["arm_5_joint"]
    limit = scene.robot.joint_limits["arm_5_joint"][3]
    p.resetJointState(scene.robot.body_id, j, float(d[3 + ARM_JOINT_NAMES.index("arm_5_joint")]),
                      targetVelocity=1.1 * limit, physicsClientId=scene.client)
    monitor.tick(_sample(d, ok), "test")
    r = monitor.report()
    assert r["limit_violations"] == 2 and "arm_5_joint:measured_velocity" in r["violation_kinds"]
    assert r["max_velocity_ratio"] == pytest.approx(1.1, rel=1e-3)
