import dataclasses

import numpy as np
import pinocchio as pin
import pybullet as p
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from control.base_placement import BasePlacementConfig, place_base
from control.grasps import hand_rotation
from control.kinematics import ARM_JOINT_NAMES, DOF_NAMES, HAND_FRAME

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _random_dofs(kin, u):
    u = np.asarray(u)
    d = kin.lower + u * (kin.upper - kin.lower)
    d[:2] = (u[:2] - 0.5) * 2.0  # base within +-1 m
    return d


unit = st.lists(st.floats(0.0, 1.0), min_size=len(DOF_NAMES), max_size=len(DOF_NAMES))


def test_reduced_model_shape(kin):
    # planar base stored as (x, y, cos, sin): nq = 12 != nv = 11
    assert kin.model.nq == 12 and kin.model.nv == 11
    names = set(kin.model.names)
    assert set(ARM_JOINT_NAMES) <= names
    assert not any(n.startswith(("wheel", "head", "hand")) for n in names)
    d = kin.neutral_dofs()
    np.testing.assert_allclose(kin.dofs_from_q(kin.q_from_dofs(d)), d)


def _set_pb(robot, dofs):
    robot.set_base_pose(*dofs[:3])
    for n, v in zip(ARM_JOINT_NAMES, dofs[3:]):
        p.resetJointState(robot.body_id, robot.joint_index[n], float(v), physicsClientId=robot.client)


@FAST
@given(unit)
def test_fk_agrees_with_pybullet(kin, pb_robot, u):
    dofs = _random_dofs(kin, u)
    _set_pb(pb_robot, dofs)
    for frame in (HAND_FRAME, "arm_4_link", "arm_7_link"):
        T = kin.frame_pose(dofs, frame)
        Tpb = pb_robot.link_pose(frame)
        assert np.linalg.norm(Tpb[:3, 3] - T.translation) < 1e-3
        assert np.linalg.norm(pin.log3(Tpb[:3, :3].T @ T.rotation)) < 1e-3


@FAST
@given(unit, unit)
def test_ik_reaches_random_poses_and_pybullet_agrees(kin, pb_robot, u_target, u_seed):
    target_dofs = _random_dofs(kin, u_target)
    target_dofs[3:] = np.clip(target_dofs[3:], kin.lower[3:] + 0.2, kin.upper[3:] - 0.2)
    target = kin.hand_pose(target_dofs)
    seed = target_dofs.copy()
    # a nearby but different start: the solver has to move every joint
    seed[3:] += (np.asarray(u_seed[3:]) - 0.5) * 0.4
    r = kin.ik(target, seed)
    assert r.success, r.message
    assert r.iterations >= 1 and r.residual < 2e-3
    assert kin.within_limits(r.dofs)
    np.testing.assert_allclose(r.dofs[:3], seed[:3])  # base fixed unless move_base
    _set_pb(pb_robot, r.dofs)
    assert np.linalg.norm(pb_robot.link_pose(HAND_FRAME)[:3, 3] - target.translation) < 1e-3


def test_ik_unreachable_is_a_clear_failure(kin):
    d = kin.neutral_dofs()
    target = pin.SE3(hand_rotation(np.array([1.0, 0, 0])), np.array([2.5, 0.0, 0.9]))
    r = kin.ik(target, d)
    assert not r.success
    assert "did not converge" in r.message and r.position_error_m > 0.5
    assert kin.within_limits(r.dofs)  # never a configuration outside the limits


def test_remembered_ik_answers_equal_fresh_solves_and_count_their_work():
    """A repeated solve returns the first answer (a copy) and counts the first solve's
    iterations again; any different argument is solved afresh."""
    from control.kinematics import TiagoKinematics

    kin = TiagoKinematics()
    rng = np.random.default_rng(3)
    d = kin.neutral_dofs()
    target = kin.hand_pose(np.concatenate([d[:3], np.clip(d[3:] + rng.uniform(-0.3, 0.3, 8), kin.lower[3:], kin.upper[3:])]))
    far = pin.SE3(hand_rotation(np.array([1.0, 0, 0])), np.array([2.5, 0.0, 0.9]))
    questions = [(target, d, {}), (target, d, {"move_torso": False}), (far, d, {"max_iterations": 35}),
                 (target, d + 0.01, {})]
    first = []
    for t, seed, kw in questions:
        n0 = kin.n_iterations
        first.append((kin.ik(t, seed, **kw), kin.n_iterations - n0))
    assert len({r.iterations for r, _ in first}) > 1 and first[0][0].success and not first[2][0].success
    for (t, seed, kw), (r0, work0) in zip(questions, first):
        n0 = kin.n_iterations
        r = kin.ik(t, seed.copy(), **kw)
        assert kin.n_iterations - n0 == work0 == r0.iterations
        assert r.success == r0.success and np.array_equal(r.dofs, r0.dofs) and r.dofs is not r0.dofs
        r.dofs[:] = 0.0  # the caller's copy: the remembered answer is unchanged
    fresh = TiagoKinematics()
    for (t, seed, kw), (r0, _) in zip(questions, first):
        r = fresh.ik(t, seed, **kw)
        assert np.array_equal(r.dofs, r0.dofs) and r.iterations == r0.iterations


def test_eigh_is_numpys_eigh_bit_for_bit_and_raises_where_it_does():
    """The IK's direct call of NumPy's symmetric eigensolver gives exactly np.linalg.eigh's
    answer (the IK's results, and with them every plan, do not change), and a matrix it cannot
    decompose raises LinAlgError as np.linalg.eigh does."""
    import warnings

    import pytest

    from control.kinematics import _eigh

    rng = np.random.default_rng(0)
    for _ in range(200):
        J = rng.normal(size=(6, 8)) * rng.uniform(0.0, 1.0, size=8)  # columns frozen / scaled as in the IK
        A = J @ J.T
        lam, Q = _eigh(A)
        lam_ref, Q_ref = np.linalg.eigh(A)
        assert np.array_equal(lam, lam_ref) and np.array_equal(Q, Q_ref)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(np.linalg.LinAlgError):
            _eigh(np.full((6, 6), np.nan))


def test_place_base_reaches_a_cup_pose_and_rejects_far_one(kin):
    R = hand_rotation(np.array([1.0, 0, 0]))
    near = pin.SE3(R, np.array([0.62, -0.05, 0.9]))
    plan = place_base(kin, [near], BasePlacementConfig())
    assert plan.success, plan.message
    assert plan.base_xyyaw[0] <= 0.5 - 0.3 - 0.03 + 1e-9  # behind the table edge
    assert np.linalg.norm(kin.hand_pose(plan.dofs[0]).translation - near.translation) < 1e-3
    assert plan.margin_rad >= BasePlacementConfig().joint_margin_rad
    far = pin.SE3(R, np.array([1.9, 0.0, 0.9]))  # a cup placed out of reach behind the table
    bad = place_base(kin, [far], BasePlacementConfig())
    assert not bad.success and "unreachable" in bad.message
    assert bad.base_xyyaw is None and bad.dofs == []


def test_place_base_tests_the_first_solution_before_solving_the_others(kin):
    """accept_first (a necessary condition of accept on the first pose's solution) and the first
    solution's joint margin reject a candidate before its other poses are solved: the same base
    and solutions win, with fewer IK solves; and a search that finds nothing still says why."""
    from control.base_placement import base_candidates
    from control.grasps import hand_rotation

    R = hand_rotation(np.array([1.0, 0, 0]))
    g = pin.SE3(R, np.array([0.62, -0.05, 0.9]))
    poses = [g, pin.SE3(R, g.translation - [0.06, 0, 0]), pin.SE3(R, g.translation + [0, 0, 0.05])]
    cfg = BasePlacementConfig()
    bases = base_candidates(g.translation[:2], np.zeros(3), cfg)[:12]
    # a stand-in for "this configuration clears the obstacles": a joint above a threshold (arm_6
    # > -1 and arm_7 > 1 reject the first candidates and pass a later one; arm_7 > 3 rejects all)
    for joint, threshold, succeeds in ((9, -1.0, True), (10, 1.0, True), (10, 3.0, False)):
        def ok(d, j=joint, th=threshold):
            return d[j] > th

        def accept(sols, ok=ok):
            return all(ok(s) for s in sols)

        kin._solved.clear()
        plain = place_base(kin, poses, cfg, np.zeros(3), accept=accept, bases=bases)
        kin._solved.clear()
        early = place_base(kin, poses, cfg, np.zeros(3), accept=accept, bases=bases, accept_first=ok)
        assert plain.success == early.success == succeeds
        assert early.ik_calls < plain.ik_calls
        if succeeds:
            assert np.array_equal(plain.base_xyyaw, early.base_xyyaw)
            assert all(np.array_equal(a, b) for a, b in zip(plain.dofs, early.dofs, strict=True))
        else:
            assert "rejected" in early.message and early.dofs == []


def test_wrist_beyond_reach_never_rejects_a_reachable_pose_and_prunes_only_doomed_solves(kin, monkeypatch):
    """The reach bound holds for every configuration's own hand pose (torso fixed there or
    free), comes within 1 cm of the arm's real stretch, and place_base with it finds the same
    bases, solutions and messages as without it, with fewer IK solves."""
    from control.base_placement import base_candidates
    from control.grasps import hand_rotation
    from control.kinematics import TiagoKinematics

    rng = np.random.default_rng(7)
    axis_xy, radius, height, stretch, joint_in_hand = kin._reach
    longest = 0.0
    for _ in range(3000):
        d = _random_dofs(kin, rng.uniform(0.0, 1.0, len(DOF_NAMES)))
        pose = kin.hand_pose(d)
        assert not kin.wrist_beyond_reach(pose, d[:3], d[3], margin_m=0.0)
        assert not kin.wrist_beyond_reach(pose, d[:3], None, margin_m=0.0)
        c, s = np.cos(d[2]), np.sin(d[2])
        ax = d[:2] + np.array([[c, -s], [s, c]]) @ axis_xy
        w = (pose * joint_in_hand).translation
        longest = max(longest, np.hypot(np.linalg.norm(w[:2] - ax) - radius, w[2] - height - d[3]))
    assert stretch - 0.01 < longest <= stretch
    R = hand_rotation(np.array([1.0, 0, 0]))
    cfg = BasePlacementConfig()
    for at in ([0.62, -0.05, 0.9], [0.75, 0.2, 0.85], [1.9, 0.0, 0.9], [0.7, 0.1, 1.6]):
        g = pin.SE3(R, np.array(at))
        poses = [g, pin.SE3(R, g.translation - [0.06, 0, 0])]
        bases = base_candidates(g.translation[:2], np.zeros(3), cfg)[:40] + [np.array([-0.6, 0.0, 0.0])]
        for torso in (None, 0.1):
            fresh = TiagoKinematics()
            pruned = place_base(fresh, poses, cfg, np.zeros(3), bases=bases, torso_m=torso)
            with monkeypatch.context() as mp:
                mp.setattr(TiagoKinematics, "wrist_beyond_reach", lambda *a, **k: False)
                plain = place_base(TiagoKinematics(), poses, cfg, np.zeros(3), bases=bases, torso_m=torso)
            assert (pruned.success, pruned.message) == (plain.success, plain.message)
            if plain.success:
                assert np.array_equal(pruned.base_xyyaw, plain.base_xyyaw)
                assert all(np.array_equal(a, b) for a, b in zip(pruned.dofs, plain.dofs, strict=True))
            assert pruned.ik_calls <= plain.ik_calls
        if at[0] > 1.5 or at[2] > 1.5:  # beyond reach from every base: not one solve
            assert pruned.ik_calls == 0 < plain.ik_calls


def test_inverted_hook_is_reachable_and_its_thumb_clears_the_table(kin, pb_robot):
    """The inverted handle hook (hand upside down) is reachable from the start pose with joint
    margin via INVERTED_HAND_READY_POSTURES, and its lowest point -- the open thumb -- lies
    hand_high_extent_m below the frame (measured with a plane in PyBullet, within 4 mm)."""
    from control.base_placement import INVERTED_HAND_READY_POSTURES
    from control.grasps import GraspConfig, handle_grasp
    from control.perception import CupEstimate

    cfg = GraspConfig(handle_hook="inverted")
    yaw = np.radians(75.0)  # handle pointing to the robot's left: the upright hook's wrist is beyond the cup
    pos = np.array([0.69, 0.10, 0.80])
    u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    cup = CupEstimate(index=0, position_m=pos, radius_m=0.04, height_m=0.095, table_z_m=0.80, n_body_points=200,
                      has_handle=True, handle_center_m=pos + 0.06 * u + np.array([0, 0, 0.05]), handle_yaw_rad=yaw)
    for offset in cfg.handle_yaw_offsets_rad:  # as grasp_candidates orders them
        g = handle_grasp(cup, dataclasses.replace(cfg, handle_yaw_offset_rad=offset))
        rp = place_base(kin, [g.grasp_pose, g.pregrasp_pose, g.lift_pose], BasePlacementConfig(),
                        bases=[np.zeros(3)], torso_m=0.2, seeds=list(INVERTED_HAND_READY_POSTURES))
        if rp.success:
            break
    assert rp.success, rp.message
    assert np.allclose(kin.hand_pose(rp.dofs[0]).rotation[:, 2], [0, 0, -1], atol=1e-3)
    dofs = rp.dofs[0]
    _set_pb(pb_robot, dofs)
    c = pb_robot.client
    frame_z = float(kin.hand_pose(dofs).translation[2])
    top_z = frame_z - cfg.hand_high_extent_m
    plane = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[1, 1, 0.01], physicsClientId=c), -1,
                              [0.5, 0.0, top_z - 0.01], physicsClientId=c)
    try:
        names = {j: n for n, j in pb_robot.link_index.items()}
        pts = [q for q in p.getClosestPoints(pb_robot.body_id, plane, 0.05, physicsClientId=c)
               if names.get(q[3], "").startswith("hand_")]
        lowest = min(pts, key=lambda q: q[8])
        assert -0.001 <= lowest[8] <= 0.004
        assert "thumb" in names[lowest[3]]
    finally:
        p.removeBody(plane, physicsClientId=c)
