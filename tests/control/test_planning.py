"""The planner's collision model and its shortcuts agree with plain PyBullet queries."""

import numpy as np
import pytest

from control.checker import bisection_order
from control.collision_reference import PyBulletClearance
from control.executor import PickExecutor
from control.motion import CONTROL_DT_S
from control.perception import estimate_cups
from sim.scene import SceneConfig, TableScene


@pytest.fixture(scope="module")
def scene():
    s = TableScene(SceneConfig(n_cups=2))
    yield s
    s.close()


@pytest.mark.parametrize("n", [2, 3, 5, 10, 17, 64])
def test_bisection_order_visits_every_sample_once(n):
    order = bisection_order(n)
    assert sorted(order) == list(range(n)) and order[:2] == [0, n - 1]


def test_clearance_matches_pybullet_closest_points(scene):
    """The Coal checker gives the distances PyBullet's getClosestPoints gives between the
    simulation's TIAGo (same URDF, same posture of the locked joints) and the same obstacles:
    the target's slack added (or the target ignored), the floor counted for the arm and hand
    only, capped at the query (control.collision_reference)."""
    est = estimate_cups(scene.reset(1004))
    ex = PickExecutor(scene)
    ch = ex.checker_for(est)
    ch.set_target(1)
    ch.target_slack_m = 0.015
    ref = PyBulletClearance(ch)
    rng = np.random.default_rng(0)
    kin = ex.kin
    reach = [np.concatenate([[0.0, 0.0, 0.0], rng.uniform(kin.lower[3:], kin.upper[3:])]) for _ in range(150)]
    moved = [np.concatenate([rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.5, 0.5, 1), d[3:]]) for d in reach[:50]]
    diffs, near = [], 0
    for k, d in enumerate(reach + moved):
        with_target = k % 4 != 3
        expected = ref.clearance(d, query_m=0.05, with_target=with_target)
        diffs.append(ch.clearance(d, query_m=0.05, with_target=with_target) - expected)
        near += expected < 0.05
    ref.close()
    diffs = np.abs(diffs)
    assert near >= 30  # the test configurations do come near the table, the cups and the floor
    assert diffs.max() < 1.5e-3 and np.mean(diffs) < 2e-4
    ch.close()


def test_clearance_is_the_exhaustive_minimum_over_every_pair(scene):
    """The bounds that spare Coal calls (per-axis gaps, then sphere-to-box; sphere-to-sphere for
    the robot's own body) never drop a pair that matters: clearance() equals the minimum of
    every checked pair's Coal distance (obstacles with their slack, the body with SELF_SLACK_M),
    capped at the query."""
    import pinocchio as pin

    from control.checker import SELF_SLACK_M

    est, ex, ch = _checker_for_cup_1(scene)
    ch.target_slack_m = 0.015
    kin = ex.kin
    rng = np.random.default_rng(3)
    near = 0
    for k in range(120):
        d = np.concatenate([rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.4, 0.4, 1), rng.uniform(kin.lower[3:], kin.upper[3:])])
        with_target = k % 3 != 2
        got = ch.clearance(d, query_m=0.05, with_target=with_target)
        _forward_kinematics(ch, d)
        pin.updateGeometryPlacements(ch.model, ch.data, ch.gmodel, ch.gdata)
        slack = ch._slack(with_target)[0]
        obstacles = [pin.computeDistance(ch.gmodel, ch.gdata, int(ch._pair[g, o])).min_distance - ch._margin[g] + slack[o]
                     for g in range(len(ch._margin)) for o in range(len(ch.obstacles)) if ch._has_pair[g, o]]
        body = [pin.computeDistance(ch.gmodel, ch.gdata, pair).min_distance - ch._margin[i] - ch._margin[j] + SELF_SLACK_M
                for i, j, pair in ch._self_pairs]
        assert got == pytest.approx(min([0.05, *obstacles, *body]), abs=2e-6)
        near += got < 0.05
    assert near >= 20  # the configurations do come near the table, the cups, the floor or the body
    ch.close()


def _checker_for_cup_1(scene):
    """The perceived cups of scene 1004, an executor and its checker set up for reaching cup 1."""
    est = estimate_cups(scene.reset(1004))
    ex = PickExecutor(scene)
    ch = ex.checker_for(est)
    ch.set_target(1)
    return est, ex, ch


def _forward_kinematics(ch, d) -> None:
    """The checker's model placed at the 11 dofs ``d`` (its joints in ``ch.data``)."""
    import pinocchio as pin

    q = ch._q.copy()
    q[ch._root_iq:ch._root_iq + 4] = [d[0], d[1], np.cos(d[2]), np.sin(d[2])]
    q[ch._arm_iq] = d[3:]
    pin.forwardKinematics(ch.model, ch.data, q)


def test_hand_clearance_is_the_hands_share_of_the_clearance(scene):
    """hand_clearance(hand pose) is the exact distance of the hand's own elements (wrist, palm,
    fingers) to the obstacles -- so no configuration with that hand pose has more clearance --
    and moving the hand by the IK's tolerance changes it by less than HAND_POSE_TOLERANCE_M."""
    import pinocchio as pin

    from control.checker import HAND_POSE_TOLERANCE_M

    est, ex, ch = _checker_for_cup_1(scene)
    kin = ex.kin
    rng = np.random.default_rng(2)
    slack = ch._slack(False)[0]
    near = 0
    for _ in range(150):
        d = np.concatenate([rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.4, 0.4, 1), rng.uniform(kin.lower[3:], kin.upper[3:])])
        pose = kin.hand_pose(d)
        hand = ch.hand_clearance(pose, query_m=0.05, with_target=False)
        assert hand >= ch.clearance(d, query_m=0.05, with_target=False) - 2e-6
        # exhaustively, over the hand's elements at this configuration
        _forward_kinematics(ch, d)
        pin.updateGeometryPlacements(ch.model, ch.data, ch.gmodel, ch.gdata)
        exact = min([0.05] + [pin.computeDistance(ch.gmodel, ch.gdata, int(ch._pair[g, k])).min_distance - ch._margin[g] + slack[k]
                              for g in ch._hand_elements for k in range(len(ch.obstacles)) if ch._has_pair[g, k]])
        assert hand == pytest.approx(exact, abs=2e-6)
        near += hand < 0.05
        # the IK's tolerance (0.1 mm, 1e-3 rad) moves the answer by less than the allowance
        shaken = pose * pin.exp6(pin.Motion(rng.normal(size=3) * 1e-4 / np.sqrt(3), rng.normal(size=3) * 1e-3 / np.sqrt(3)))
        assert abs(ch.hand_clearance(shaken, query_m=0.05, with_target=False) - hand) < HAND_POSE_TOLERANCE_M
    assert near >= 10  # the hand does come near the table, the cups or the floor
    ch.close()


def test_forearm_blocked_only_where_every_wrist_posture_collides(scene):
    """forearm_blocked(pose) places the arm_5 / arm_6 links as forward kinematics does for any
    (arm_6, arm_7) with the hand frame at the pose, and answers True only where every such wrist
    posture brings them closer than the clearance to an obstacle (checked on a dense grid of
    postures), so a grasp it drops has no configuration that clears it."""
    import pinocchio as pin

    est, ex, ch = _checker_for_cup_1(scene)
    kin = ex.kin
    rng = np.random.default_rng(5)
    j5, j6, j7 = ch._wrist.joints
    (lo6, hi6), (lo7, hi7) = ch._wrist.limits_rad
    hand_id = ch.model.getFrameId("hand_grasping_frame")

    def wrist_links(hand, q6, q7):  # the placements forearm_blocked uses
        joint6 = ch._wrist.arm6_joint(hand * ch._joint_in_hand, q7)
        return ch._wrist.arm5_joint(joint6, q6), joint6

    for _ in range(20):  # the placement formula is the forward kinematics'
        d = np.concatenate([rng.uniform(-0.2, 0.2, 3), rng.uniform(kin.lower[3:], kin.upper[3:])])
        _forward_kinematics(ch, d)
        pin.updateFramePlacements(ch.model, ch.data)
        joint5, joint6 = wrist_links(ch.data.oMf[hand_id], d[9], d[10])
        assert np.allclose(joint5.homogeneous, ch.data.oMi[j5].homogeneous, atol=1e-9)
        assert np.allclose(joint6.homogeneous, ch.data.oMi[j6].homogeneous, atol=1e-9)

    m = 0.014
    found = {True: 0, False: 0}
    for _ in range(400):  # hand poses around the cups, approach roughly horizontal
        cup = est[rng.integers(len(est))]
        yaw = rng.uniform(-np.pi, np.pi)
        at = cup.position_m + np.array([*(0.09 * rng.uniform(0.5, 1.5) * np.array([np.cos(yaw), np.sin(yaw)])),
                                        rng.uniform(0.02, 0.1)])
        rot = pin.utils.rpyToMatrix(rng.normal(0, 0.3), rng.normal(0, 0.3), yaw + np.pi)
        pose = pin.SE3(rot, at)
        if ch.hand_clearance(pose, query_m=m + 0.011, with_target=False) < m:
            continue  # (the hand alone decides those)
        blocked = ch.forearm_blocked(pose, m, query_m=m + 0.011, with_target=False)
        if found[blocked] >= 3:
            continue
        found[blocked] += 1
        if blocked:  # every wrist posture on a grid far finer than the proof's cells collides
            for q6 in np.linspace(lo6, hi6, 41):
                for q7 in np.linspace(lo7, hi7, 61):
                    joint5, joint6 = wrist_links(pose, q6, q7)
                    assert min(ch._link_distance("arm_5", joint5, 0.05, False),
                               ch._link_distance("arm_6", joint6, 0.05, False)) < m
        if found[True] >= 3 and found[False] >= 3:
            break
    assert found[True] >= 1 and found[False] >= 3  # both answers occur among these poses
    ch.close()


def test_remembered_clearance_answers_equal_fresh_queries(scene):
    """Repeated questions are answered from memory, for the same target and slack only, and
    every question still counts as a query (the work-counted planning limit)."""
    est = estimate_cups(scene.reset(1004))
    ex = PickExecutor(scene)
    rng = np.random.default_rng(1)
    kin = ex.kin
    configs = [np.concatenate([np.zeros(3), rng.uniform(kin.lower[3:], kin.upper[3:])]) for _ in range(200)]
    ch = ex.checker_for(est)
    asked = []
    for target, slack in ((1, 0.015), (0, 0.015), (1, 0.0)):
        ch.set_target(target)
        ch.target_slack_m = slack
        for d in configs:
            asked.append(((target, slack, 0.05, True), d, ch.clearance(d, query_m=0.05)))
            asked.append(((target, slack, 0.05, False), d, ch.clearance(d, query_m=0.05, with_target=False)))
    n0 = ch.n_queries
    for (target, slack, query_m, with_target), d, first in reversed(asked):  # from memory
        ch.set_target(target)
        ch.target_slack_m = slack
        assert ch.clearance(d.copy(), query_m=query_m, with_target=with_target) == first
    assert ch.n_queries == n0 + len(asked)
    ch._answers.clear()  # and afresh, in another order
    for (target, slack, query_m, with_target), d, first in asked[::3]:
        ch.set_target(target)
        ch.target_slack_m = slack
        # (Coal's penetration depths depend on the solver's last support points to its EPA
        # tolerance, 1e-6 m: asked in another order, overlapping configurations may differ so much)
        assert ch.clearance(d, query_m=query_m, with_target=with_target) == pytest.approx(first, abs=2e-6)
    # some configurations come near cup 1: their answers differ with the target and its slack,
    # so a memory that mixed those questions up would have failed above
    per_config = {}
    for (_, _, _, with_target), d, first in asked:
        if with_target:
            per_config.setdefault(d.tobytes(), set()).add(first)
    assert sum(len(v) > 1 for v in per_config.values()) >= 3
    ch.close()


def test_fingers_close_until_contact_and_hold(scene):
    """A finger touching the cup keeps its reference (where it touched + the squeeze) instead of
    ratcheting on; the others keep closing."""
    scene.reset(1005)
    hand = PickExecutor(scene).hand
    hand.reset_close()
    name = next(n for n in hand.finger_names if "little" in n)
    refs = hand.close_fingers(0.5, None)  # no cup: plain ramp
    assert refs[name] == pytest.approx(0.5 * (hand.finger_open[name] + hand.finger_closed[name]))
    hand._held[name] = 0.1  # as if the little finger had touched at 0.07 rad
    refs = hand.close_fingers(0.9, None)
    assert refs[name] == pytest.approx(0.1)
    other = next(n for n in hand.finger_names if "index" in n)
    assert refs[other] == pytest.approx(0.1 * hand.finger_open[other] + 0.9 * hand.finger_closed[other])


def test_excluded_approach_is_not_planned_again(scene):
    est = estimate_cups(scene.reset(1006))
    ex = PickExecutor(scene)
    start = ex.current_dofs()
    first = ex.plan_pick(est[1], "wrap", start, 1, est)
    assert first.success
    again = ex.plan_pick(est[1], "wrap", start, 1, est, exclude_approach=[first.grasp.approach_dir])
    assert again.success  # this cup has another reachable approach, at least RegraspConfig.exclude_rad away
    cos = float(again.grasp.approach_dir @ first.grasp.approach_dir)
    assert cos < np.cos(ex.cfg.regrasp.exclude_rad) + 1e-9
    every = [g.approach_dir for g in [first.grasp, again.grasp]]
    for _ in range(40):  # excluding each found approach in turn runs out of approaches: a clear failure
        last = ex.plan_pick(est[1], "wrap", start, 1, est, exclude_approach=every)
        if not last.success:
            break
        assert all(float(last.grasp.approach_dir @ a) < np.cos(ex.cfg.regrasp.exclude_rad) + 1e-9 for a in every)
        every.append(last.grasp.approach_dir)
    assert not last.success and "no reachable" in last.message


def test_unseen_handle_is_assumed_behind_the_cup(scene):
    from control.grasps import handle_in_the_way, wrap_grasp

    est = estimate_cups(scene.reset(1006))[1]
    hidden = type(est)(**{**est.__dict__, "has_handle": False, "handle_yaw_rad": None, "handle_center_m": None})
    robot_xy = np.zeros(2)
    d = hidden.position_m[:2] - robot_xy
    y0 = float(np.arctan2(d[1], d[0]))
    # approaching from the far side puts the palm on the hidden handle; from the front it is
    # on the far side of the cup, away from palm and fingers
    assert handle_in_the_way(hidden, wrap_grasp(hidden, y0 + np.pi), robot_xy)
    assert not handle_in_the_way(hidden, wrap_grasp(hidden, y0), robot_xy)


def test_a_held_finger_whose_contact_is_gone_closes_on(scene):
    """A finger held at its first contact keeps its reference while the contact lasts (here
    none: the hold starts now) for ``finger_reclose_after_s``, then closes on at the ramp's
    rate (the part slipped off it), never past the ramp's goal."""
    scene.reset(1005)
    hand = PickExecutor(scene).hand
    hand.reset_close()
    name = next(n for n in hand.finger_names if "little" in n)
    hand._held[name] = 0.1
    slip = int(hand.cfg.finger_reclose_after_s / CONTROL_DT_S)
    for _ in range(slip + 1):
        refs = hand.close_fingers(1.0, None)
    assert refs[name] == pytest.approx(0.1)
    rate = (hand.finger_closed[name] - hand.finger_open[name]) * CONTROL_DT_S / hand.cfg.close_s
    refs = hand.close_fingers(1.0, None)
    assert refs[name] == pytest.approx(0.1 + rate)
    for _ in range(int(2 * hand.cfg.close_s / CONTROL_DT_S)):
        refs = hand.close_fingers(0.8, None)
    goal = 0.2 * hand.finger_open[name] + 0.8 * hand.finger_closed[name]
    assert refs[name] == pytest.approx(goal)


def test_regrasp_filters_drop_the_handle_in_the_way_and_a_failed_hook(scene):
    """``skip_handle_in_the_way`` (a felt or failed handle) leaves only wraps with the handle out
    of the fingers' way; ``exclude_hooks`` plans the other hook form."""
    from control.grasps import handle_in_the_way

    est = estimate_cups(scene.reset(1005))
    ex = PickExecutor(scene)
    start = ex.current_dofs()
    wrap = ex.plan_pick(est[0], "wrap", start, 0, est, skip_handle_in_the_way=True)
    assert wrap.success and not handle_in_the_way(est[0], wrap.grasp, start[:2])
    first = ex.plan_pick(est[0], "handle", start, 0, est)
    assert first.success and first.grasp.hook
    other = ex.plan_pick(est[0], "handle", start, 0, est, exclude_hooks=(first.grasp.hook,))
    assert other.success and other.grasp.hook != first.grasp.hook  # this handle takes either hook form
    none = ex.plan_pick(est[0], "handle", start, 0, est, exclude_hooks=("upright", "inverted"))
    assert not none.success
