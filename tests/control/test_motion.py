import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from ruckig import InputParameter

from control.base_drive import drive_legs, lateral_speed_mps
from control.kinematics import N_DOF
from control.motion import CONTROL_DT_S, MotionLimits, OnlineTrajectory, PlanningError, fill_input
from control.paths import rrt_connect
from control.ruckig_plans import plan

FAST = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
unit = st.lists(st.floats(0.0, 1.0), min_size=N_DOF, max_size=N_DOF)
signed = st.lists(st.floats(-1.0, 1.0), min_size=N_DOF, max_size=N_DOF)


def _limits(kin) -> MotionLimits:
    L = MotionLimits.from_kinematics(kin)
    L.min_position[:2], L.max_position[:2] = -1.0, 1.0
    return L


def _inside(L, u, margin=0.05):
    u = np.asarray(u)
    span = L.max_position - L.min_position
    return L.min_position + margin * span + u * (1 - 2 * margin) * span


def _check_samples(L, pos, vel, acc, t, tol=1e-6):
    """Samples at times ``t``: every one within the position, velocity and acceleration limits,
    the jerk between them within its limit, and all from one motion (the positions integrate
    the velocities and those the accelerations, trapezoid rule, up to the jerk's share)."""
    t = np.asarray(t, float)
    assert pos.shape == vel.shape == acc.shape == (len(t), N_DOF) and len(t) > 2
    for k in range(len(pos)):
        assert not L.violations(pos[k], vel[k], acc[k], tol=tol), L.violations(pos[k], vel[k], acc[k])
    dt = np.diff(t)[:, None]
    assert np.all(dt > 0)
    jerk = np.diff(acc, axis=0) / dt
    assert np.all(np.abs(jerk) <= L.max_jerk * (1 + 1e-3) + 1e-6)
    # (exact for constant jerk; a jerk switch inside a step costs at most j dt^2 / 2, j dt^3 / 2)
    dv = np.diff(vel, axis=0) - (acc[1:] + acc[:-1]) / 2 * dt
    dp = np.diff(pos, axis=0) - (vel[1:] + vel[:-1]) / 2 * dt
    assert np.all(np.abs(dv) <= L.max_jerk * dt**2 / 2 + 1e-9), np.abs(dv).max()
    assert np.all(np.abs(dp) <= L.max_jerk * dt**3 / 2 + 1e-9), np.abs(dp).max()


def test_inputs_are_really_assigned(kin):
    L = MotionLimits.from_kinematics(kin)
    inp = InputParameter(N_DOF)
    fill_input(inp, L, np.zeros(N_DOF), np.zeros(N_DOF), np.zeros(N_DOF), np.ones(N_DOF) * 0.1)
    np.testing.assert_allclose(inp.max_velocity, L.max_velocity)
    np.testing.assert_allclose(inp.max_jerk, L.max_jerk)
    np.testing.assert_allclose(inp.target_position, 0.1)
    inp.max_velocity[0] = 123.0  # element-wise assignment is silently lost (Ruckig binding copies)
    assert inp.max_velocity[0] != 123.0


@FAST
@given(unit, signed, signed, unit)
def test_planned_trajectory_within_all_limits(kin, u0, v0, a0, u1):
    L = _limits(kin)
    start = _inside(L, u0, 0.2)
    vel = np.asarray(v0) * L.max_velocity * 0.3
    acc = np.asarray(a0) * L.max_acceleration * 0.3
    target = _inside(L, u1)
    # A start moving toward a limit faster than it can brake before it cannot stay within the
    # limits (and plan() says so, see the test below); keep the states that can, with margin:
    # braking distance <= v^2 / 2a + |v| a / j + a0^2-term, conservatively.
    room = np.where(vel < 0, start - L.min_position, L.max_position - start)
    a = L.max_acceleration
    brake = vel**2 / (2 * a) + np.abs(vel) * a / L.max_jerk + np.abs(acc) ** 2 / (2 * L.max_jerk) * 4
    assume(np.all(brake < 0.8 * room))
    traj = plan(L, start, target, vel, acc)
    assert traj.duration_s > 0
    ts = np.append(np.arange(0.0, traj.duration_s - 1e-4, 1e-3), traj.duration_s)
    samples = [traj.sample(t) for t in ts]
    pos, v, a = (np.array(x) for x in zip(*samples))
    _check_samples(L, pos, v, a, ts)
    np.testing.assert_allclose(pos[-1], target, atol=1e-8)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-8)


def test_unstoppable_start_is_a_clear_failure(kin):
    L = _limits(kin)
    start = _inside(L, np.zeros(N_DOF), 0.2)
    start[7] = L.min_position[7] + 0.1  # arm_4 0.1 rad above its lower limit ...
    vel = np.zeros(N_DOF)
    vel[7] = -0.8 * L.max_velocity[7]  # ... at 3.7 rad/s toward it: braking needs > 1 rad
    with pytest.raises(PlanningError, match="cannot be stopped within the position limits"):
        plan(L, start, _inside(L, np.zeros(N_DOF)), vel, np.zeros(N_DOF))


@FAST
@given(unit, unit, unit, st.integers(1, 400))
def test_retargeting_is_continuous(kin, u0, u1, u2, switch_tick):
    L = _limits(kin)
    otg = OnlineTrajectory(L, _inside(L, u0))
    otg.set_target(_inside(L, u1))
    pos, vel, acc = [otg.position], [otg.velocity], [otg.acceleration]
    for k in range(switch_tick + 800):
        if k == switch_tick:
            otg.set_target(_inside(L, u2))  # another cup: re-plan from the current state
        s = otg.step()
        assert np.all(np.abs(s.jerk) <= L.max_jerk * (1 + 1e-6) + 1e-9)
        pos.append(s.position)
        vel.append(s.velocity)
        acc.append(s.acceleration)
    pos, vel, acc = np.array(pos), np.array(vel), np.array(acc)
    dt = CONTROL_DT_S
    _check_samples(L, pos, vel, acc, dt * np.arange(len(pos)))
    # no jump in position, velocity or acceleration at any tick, the re-target included
    assert np.all(np.abs(np.diff(pos, axis=0)) <= L.max_velocity * dt * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(np.diff(vel, axis=0)) <= L.max_acceleration * dt * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(np.diff(acc, axis=0)) <= L.max_jerk * dt * (1 + 1e-6) + 1e-9)


def test_target_outside_limits_is_refused(kin):
    L = _limits(kin)
    bad = L.max_position + 0.1
    try:
        plan(L, _inside(L, np.full(N_DOF, 0.5)), bad)
    except PlanningError as exc:
        assert "outside the position limits" in str(exc)
    else:
        raise AssertionError("a target outside the joint limits must be refused")


def test_rrt_connect_goes_around_an_obstacle():
    # 2-D toy: a wall at x in [0.4, 0.6] for y < 0.8 between start and goal
    def free_point(q):
        return not (0.4 <= q[0] <= 0.6 and q[1] < 0.8)

    def segment_free(a, b):
        return all(free_point(a + (b - a) * s) for s in np.linspace(0, 1, 50))

    start, goal = np.array([0.1, 0.1]), np.array([0.9, 0.1])
    path = rrt_connect(start, goal, segment_free, np.zeros(2), np.ones(2), np.random.default_rng(0),
                       max_iterations=2000, step=0.2)
    assert path is not None
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose(path[-1], goal)
    assert len(path) >= 3  # the straight segment is blocked
    assert all(segment_free(a, b) for a, b in zip(path[:-1], path[1:]))


@FAST
@given(unit, unit, unit)
def test_chained_segments_follow_straight_joint_lines(kin, u0, u1, u2):
    # the collision checker validates straight joint-space segments: execution must follow them,
    # also for a segment that starts where the previous one stopped (phase synchronisation)
    L = _limits(kin)
    pts = [_inside(L, u) for u in (u0, u1, u2)]
    otg = OnlineTrajectory(L, pts[0])
    for a, b in zip(pts[:-1], pts[1:]):
        otg.set_target(b)
        # the legs the checker checks: the straight segment, or the base's turn, drive, turn
        legs = [(p, q) for p, q in drive_legs(a, b) if (q - p) @ (q - p) >= 1e-12]
        samples = otg.run_to_end()
        for s in samples:
            off = min(np.abs((s.position - p) - np.clip((s.position - p) @ (q - p) / ((q - p) @ (q - p)), 0, 1)
                             * (q - p)).max() for p, q in legs) if legs else 0.0
            assert off < 1e-4  # round-off ~1e-6; the bug this guards against gave 5e-2
            assert lateral_speed_mps(s.position, s.velocity) < 1e-9  # a differential drive
        np.testing.assert_allclose(samples[-1].position, b, atol=1e-12)


def test_straighten_dof_moves_one_dof_monotonically_and_keeps_the_others():
    from control.paths import straighten_dof

    path = [np.array([0.0, 0.3, 0.0]), np.array([1.0, 0.1, 0.0]), np.array([1.0, 0.4, 2.0]), np.array([3.0, 0.3, 2.0])]
    out = straighten_dof(path, 1)
    np.testing.assert_allclose(np.delete(np.array(out), 1, axis=1), np.delete(np.array(path), 1, axis=1))
    np.testing.assert_allclose(out[1][1], 0.3)  # start and goal equal: the dof stays put
    path[-1][1] = 0.5
    out = np.array(straighten_dof(path, 1))[:, 1]
    assert out[0] == 0.3 and out[-1] == 0.5 and np.all(np.diff(out) >= 0)
    # shares follow the other dofs' travel: 1, 2, 2 of 5
    np.testing.assert_allclose(out, 0.3 + 0.2 * np.array([0.0, 1.0, 3.0, 5.0]) / 5.0)


def test_rest_to_rest_plans_never_leave_the_position_limits(kin):
    """plan() trusts Ruckig's position extrema from rest (it samples only from a moving start)."""
    from control.motion import position_limit_violations

    lim = MotionLimits.from_kinematics(kin)
    lo, hi = lim.min_position.copy(), lim.max_position.copy()
    lo[:3], hi[:3] = -1.0, 1.0
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
        a = np.where(rng.random(len(a)) < 0.5, lo + 1e-3, a)  # many dofs next to a limit
        b = np.where(rng.random(len(b)) < 0.5, hi - 1e-3, b)
        assert position_limit_violations(lim, plan(lim, a, b).trajectory, sample=True) == []


def test_straighten_dofs_moves_a_group_part_way_and_stays_within_the_path_values():
    from control.paths import straighten_dof, straighten_dofs

    rng = np.random.default_rng(5)
    path = [rng.uniform(-2, 2, 5) for _ in range(6)]
    a = np.array(path)
    np.testing.assert_allclose(np.array(straighten_dofs(path, [1, 3], 0.0)), a)  # fraction 0: unchanged
    full = np.array(straighten_dofs(path, [1, 3], 1.0))
    half = np.array(straighten_dofs(path, [1, 3], 0.5))
    np.testing.assert_allclose(full[[0, -1]], a[[0, -1]])  # start and goal kept
    np.testing.assert_allclose(np.delete(full, [1, 3], axis=1), np.delete(a, [1, 3], axis=1))  # other dofs kept
    for d in (1, 3):  # fully straightened: monotone from the start's value to the goal's
        steps = np.diff(full[:, d]) * np.sign(a[-1, d] - a[0, d])
        assert np.all(steps >= -1e-12)
    np.testing.assert_allclose(half, 0.5 * (a + full))  # half way between the path and its straight profile
    # every new value lies between the old one and the straight profile's (so within any box
    # the path and its ends lie in: the joint limits)
    lo, hi = np.minimum(a, full), np.maximum(a, full)
    assert np.all(half >= lo - 1e-12) and np.all(half <= hi + 1e-12)
    np.testing.assert_allclose(np.array(straighten_dofs(path, [2])), np.array(straighten_dof(path, 2)))


def test_closed_form_ranges_hold_every_sample_and_leave_the_limit_test_unchanged(monkeypatch):
    """position_ranges bounds every at_time sample (brake phases, unsynchronised dofs and the
    rest included), so the limit test samples only trajectories near a limit and finds the same
    dofs as sampling every one: limits put right at, just inside and just outside the samples'
    extremes, and around the test's own 1e-9 tolerance."""
    from ruckig import Result, Ruckig, Synchronization, Trajectory

    from control import motion

    rng = np.random.default_rng(7)
    n = 11
    otg = Ruckig(n)
    checked = 0
    for _ in range(250):
        inp = InputParameter(n)
        inp.current_position = rng.uniform(-1, 1, n).tolist()
        inp.current_velocity = (rng.uniform(-1.5, 1.5, n) * (rng.random(n) < 0.7)).tolist()  # (above the limits: brake)
        inp.current_acceleration = (rng.uniform(-3, 3, n) * (rng.random(n) < 0.5)).tolist()
        inp.target_position = rng.uniform(-1, 1, n).tolist()
        inp.max_velocity = rng.uniform(0.3, 1.2, n).tolist()
        inp.max_acceleration = rng.uniform(0.5, 3, n).tolist()
        inp.max_jerk = rng.uniform(2, 20, n).tolist()
        inp.per_dof_synchronization = [Synchronization.No if rng.random() < 0.3 else Synchronization.Time
                                       for _ in range(n)]
        traj = Trajectory(n)
        if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
            continue
        times = np.linspace(0.0, traj.duration, max(50, int(traj.duration / 0.002)))
        samples = np.array([traj.at_time(float(t))[0] for t in times])
        lo, hi = motion.position_ranges(traj)
        assert np.all(lo <= samples.min(axis=0)) and np.all(samples.max(axis=0) <= hi)
        offsets = [0.0, 1e-9, -1e-9, 1.0001e-9, 0.9999e-9, -1.0001e-9, -0.9999e-9, 1e-12, -1e-12, 1e-3, -1e-3]
        ones = np.ones(n)
        limits = MotionLimits(samples.min(axis=0) + rng.choice(offsets, n), samples.max(axis=0) + rng.choice(offsets, n),
                              ones, ones, ones)
        fast = motion.position_limit_violations(limits, traj)
        with monkeypatch.context() as m:
            m.setattr(motion, "RANGE_MARGIN", np.inf)  # (always sample)
            assert fast == motion.position_limit_violations(limits, traj)
        checked += 1
    assert checked > 200


def test_min_duration_bounds_every_executed_chain_from_a_moving_state(kin):
    """min_duration_s (the slowest dof's own time-optimal duration) is a lower bound on any
    executed reach: from a moving state, through random vias switched early (blends), to the goal."""
    from control.motion import blend_due
    from control.ruckig_plans import min_duration_s

    L = _limits(kin)
    rng = np.random.default_rng(5)
    lo, span = L.min_position, L.max_position - L.min_position
    checked = 0
    for _ in range(60):
        traj = OnlineTrajectory(L, lo + (0.2 + 0.6 * rng.random(N_DOF)) * span)
        traj.set_target(lo + (0.2 + 0.6 * rng.random(N_DOF)) * span)
        for _ in range(int(rng.integers(10, 120))):
            traj.step()
        if traj.finished:
            continue
        goal = lo + (0.2 + 0.6 * rng.random(N_DOF)) * span
        bound = min_duration_s(L, traj.position, goal, traj.velocity, traj.acceleration)
        assert bound > 0.1  # (a real bound: every goal is tenths of the span away)
        targets = [*(lo + (0.2 + 0.6 * rng.random(N_DOF)) * span for _ in range(int(rng.integers(0, 3)))), goal]
        blend = 0.5 * rng.random()
        traj.set_target(targets.pop(0))
        ticks = 0
        while True:
            s = traj.step()
            ticks += 1
            if targets and (s.finished or blend_due(traj, blend)):
                traj.set_target(targets.pop(0))
            elif s.finished:
                break
        assert ticks * CONTROL_DT_S >= bound - 1e-9
        checked += 1
    assert checked > 40


def test_violations_names_each_broken_limit_and_follows_changed_limits(kin):
    """The vectorised per-tick limit test names exactly the dofs and kinds outside each limit
    (widened by tol x max(|limit|, 1)), and sees a limit array changed in place."""
    from control.kinematics import DOF_NAMES

    L = _limits(kin)
    rng = np.random.default_rng(3)

    def reference(pos, vel, acc, jerk, tol):
        out = []
        for kind, x, lo, hi in (("position", pos, L.min_position, L.max_position),
                                ("velocity", vel, -L.max_velocity, L.max_velocity),
                                ("acceleration", acc, -L.max_acceleration, L.max_acceleration),
                                ("jerk", jerk, -L.max_jerk, L.max_jerk))[:4 if jerk is not None else 3]:
            scale = np.maximum(np.abs(hi), 1.0)
            out += [f"{DOF_NAMES[i]}:{kind}" for i in range(N_DOF) if x[i] < lo[i] - tol * scale[i] or x[i] > hi[i] + tol * scale[i]]
        return out

    seen = 0
    for k in range(4000):
        if k == 2500:  # a limit changed in place: the cached bounds must follow
            L.max_velocity[4] *= 0.5
        pos = rng.uniform(L.min_position - 0.01, L.max_position + 0.01)
        vel, acc, jerk = (rng.uniform(-1.02, 1.02, N_DOF) * lim for lim in (L.max_velocity, L.max_acceleration, L.max_jerk))
        j, tol = (jerk, 1e-6) if k % 1000 < 900 else (None, 1e-2)  # (runs of calls alike, as per tick)
        got = L.violations(pos, vel, acc, j, tol=tol)
        assert got == reference(pos, vel, acc, j, tol)
        seen += bool(got)
    assert 0 < seen < 4000
    assert L.violations(_inside(L, np.full(N_DOF, 0.5)), np.zeros(N_DOF), np.zeros(N_DOF), np.zeros(N_DOF)) == []


def test_the_base_never_moves_sideways_through_retargets_and_brakes(kin):
    """A differential drive (TIAGo's PMB2): at every tick of random motions -- targets set at rest,
    re-targets while moving, brakes, their ends -- the base's lateral speed in its own frame is 0
    (<= 1e-9 m/s, rounding aside), both as commanded and as the positions move tick to tick, and
    its forward speed and yaw rate stay within the PMB2's 1.0 m/s and 1.05 rad/s."""
    L = _limits(kin)
    rng = np.random.default_rng(33)
    worst, moved = 0.0, 0.0
    for _ in range(12):
        traj = OnlineTrajectory(L, _inside(L, rng.uniform(0.3, 0.7, N_DOF)))
        for _ in range(5):
            if rng.random() < 0.25 and not traj.finished:
                traj.brake()
            else:
                traj.set_target(_inside(L, rng.uniform(0.2, 0.8, N_DOF)))
            before = traj.position.copy()
            for _ in range(int(rng.integers(30, 400))):
                s = traj.step()
                dx, dy = s.position[:2] - before[:2]
                c, sn = np.cos(before[2]), np.sin(before[2])
                worst = max(worst, lateral_speed_mps(s.position, s.velocity), abs(-sn * dx + c * dy) / CONTROL_DT_S)
                moved = max(moved, abs(c * dx + sn * dy) / CONTROL_DT_S)
                assert np.hypot(*s.velocity[:2]) <= 1.0 + 1e-9 and abs(s.velocity[2]) <= 1.05 + 1e-9
                before = s.position.copy()
                if s.finished:
                    break
    assert worst <= 1e-9, worst
    assert moved > 0.1  # (the base did drive)
