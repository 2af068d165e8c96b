"""PickSession: a re-target from a moving robot joins the new goal's plan from rest."""

import numpy as np
import pytest

from control.base_drive import drive_legs
from control.executor import PickExecutor
from control.perception import estimate_cups
from control.session import PickSession
from control.via_library import ViaLibrary
from sim.scene import SceneConfig, TableScene


@pytest.fixture(scope="module")
def scene():
    with TableScene(SceneConfig(n_cups=2)) as s:
        yield s


def _start(scene, join: bool, replan: bool = False) -> tuple[PickSession, list]:
    obs = scene.reset(1001)
    est = estimate_cups(obs)
    return PickSession(PickExecutor(scene, library=ViaLibrary()), est, join_rest_plans=join, replan_retargets=replan), est


def _confirm_and_lift(session: PickSession, scene, cup: int) -> None:
    """Confirm ``cup`` (wrap) and run the session until the hand holds it: it must rise > 5 cm."""
    session.confirm(cup, "wrap")
    z0 = scene.cup_poses()[cup]["position_m"][2]
    for _ in range(240 * 15):
        if session.tick() in ("held", "failed"):
            break
    assert session.phase == "held", session.message
    assert scene.cup_poses()[cup]["position_m"][2] - z0 > 0.05


def test_retarget_from_a_moving_robot_joins_the_rest_plan_and_picks(scene):
    session, _ = _start(scene, join=True)
    assert session.set_goal(1, "wrap")  # at rest: the rest plan itself
    assert session.plan is session.rest_plan(1, "wrap")
    for _ in range(72):  # 0.3 s on the way to cup 1
        session.tick()
    assert not session.traj.finished and np.any(np.abs(session.traj.velocity) > 1e-3)
    plans_before = session.goals.n_plans
    assert session.set_goal(0, "wrap")
    rest0 = session.rest_plan(0, "wrap")
    assert session.goals.joined_plans == 1
    assert session.goals.n_plans == plans_before + 1  # cup 0 planned once, from rest; no search from the moving state
    np.testing.assert_allclose(session.plan.dofs_pregrasp, rest0.dofs_pregrasp)
    path = [session.traj.target, *session.queue]
    chain = [session.goals.rest_dofs, *rest0.reach_targets()]
    assert all(any(np.allclose(q, c) for c in chain) for q in path)  # a suffix of the rest plan's path
    _confirm_and_lift(session, scene, 0)
    assert session.monitor.limit_violations == 0


def test_without_joining_a_retarget_plans_from_the_moving_state(scene):
    session, _ = _start(scene, join=False)
    assert session.set_goal(1, "wrap")
    # 0.25 s on the way to cup 1 (with the plans at 0.9 of the limits, issue 26, the motion state
    # at 0.3 s gives a reach whose preview from there does not stay clear: no plan from there)
    for _ in range(60):
        session.tick()
    assert session.set_goal(0, "wrap")
    assert session.goals.joined_plans == 0 and session.goals.n_plans == 2 and not session.goals.rest_plans


def test_a_retarget_takes_the_faster_of_the_join_and_a_plan_from_the_moving_state(scene):
    def moving_to_cup_1(replan: bool) -> PickSession:
        session, _ = _start(scene, join=True, replan=replan)
        assert session.set_goal(1, "wrap")
        for _ in range(72):  # 0.3 s on the way to cup 1
            session.tick()
        return session

    joined = moving_to_cup_1(replan=False)
    here = joined.traj.position.copy()
    assert joined.set_goal(0, "wrap")
    t_join = joined.goals.reach_ticks_from_here(joined.plan)  # (set_goal re-targets; the motion state is unchanged)
    both = moving_to_cup_1(replan=True)
    np.testing.assert_allclose(both.traj.position, here)
    plans_before = both.goals.n_plans
    assert both.set_goal(0, "wrap")
    assert both.goals.n_plans == plans_before + 2  # cup 0 from rest (for the join) and from here
    t_chosen = both.goals.reach_ticks_from_here(both.plan)
    assert 0 < t_chosen <= t_join
    assert (both.goals.replanned_retargets, both.goals.joined_plans) in ((1, 0), (0, 1))
    if both.goals.replanned_retargets:  # the plan of its own is not a suffix of the rest plan's path
        assert t_chosen < t_join
    _confirm_and_lift(both, scene, 0)
    assert both.monitor.limit_violations == 0


def test_hedge_moves_along_the_likely_cups_path_and_its_plans_serve_the_commit(scene):
    session, _ = _start(scene, join=True)
    session.set_hedge({0: 0.3, 1: 0.7})
    assert session.phase == "hedge" and session.goal is None
    plans = session.goals.n_plans
    assert plans == 1  # the most probable cup's wrap, from rest (the others' only where the rule reads them)
    first = session.rest_plan(1, "wrap")  # the most probable cup's
    expected = first.dofs_via[0] if first.dofs_via else None
    if expected is not None:
        np.testing.assert_allclose(session.traj.target, expected)
    session.set_hedge({0: 0.35, 1: 0.65})  # the same most probable cup: nothing new
    assert session.goals.n_plans == plans
    for _ in range(48):
        assert session.tick() == "hedge"
    assert session.set_goal(1, "wrap")
    assert session.goals.n_plans == plans  # the hedge's rest plan is the one joined: no new search
    _confirm_and_lift(session, scene, 1)


def test_each_via_gets_its_own_blend_and_the_previewed_reach_stays_clear(scene):
    session, est = _start(scene, join=True)
    plan = session.rest_plan(1, "wrap")
    assert plan.success and len(plan.blend_rad) == len(plan.dofs_via) >= 1
    ex = session.ex
    levels = (*ex.cfg.reach.blend_candidates_rad, 0.0)
    assert all(b in levels for b in plan.blend_rad)
    checker = ex.reach_checker(est, 1)
    start, targets = session.goals.rest_dofs, plan.reach_targets()
    ticks, _ = ex.reach.preview_clear(checker, start, None, None, targets, plan.blend_rad, ex.cfg.clearance.plan_m)
    assert ticks > 0
    # no slower than one blend for every via (the largest that stays clear)
    for b in levels:
        uniform, _ = ex.reach.preview_clear(checker, start, None, None, targets, (b,) * len(plan.dofs_via),
                                            ex.cfg.clearance.plan_m)
        if uniform or b == 0.0:
            assert ticks <= uniform
            break


@pytest.mark.determinism  # (.ci/run runs these again on one busy core, another hash seed)
def test_the_planning_limit_counts_work_so_the_same_scene_plans_the_same(scene):
    session, est = _start(scene, join=True)
    ex = session.ex
    checker = ex.checker_for(est)

    def work_of_a_plan():
        ex.restore_experience(([], []))
        q0, i0 = checker.n_queries, ex.kin.n_iterations
        plan = ex.plan_pick(est[1], "wrap", ex.current_dofs(), 1, est)
        return plan, checker.n_queries - q0, ex.kin.n_iterations - i0

    first, second = work_of_a_plan(), work_of_a_plan()
    assert first[0].success and second[0].success
    assert first[1:] == second[1:] and first[1] > 0 and first[2] > 0  # deterministic work counters
    np.testing.assert_allclose(first[0].dofs_pregrasp, second[0].dofs_pregrasp)
    ex.cfg.budget.max_work_s = -1.0  # no budget at all: a clear failure, whatever the wall clock says
    try:
        plan, _, _ = work_of_a_plan()
    finally:
        ex.cfg.budget.max_work_s = 15.0
    assert not plan.success and "planning limit" in plan.message


def test_straightened_reach_stays_clear_within_limits_bounded_and_faster():
    """The shipped chain for seed 1008's cup 2 (three cups) swings joints it need not swing (on the
    PMB2 base, parked at its placement: the chain is the arm's); straightening
    them must keep every segment clear (checked here more finely than the planner samples),
    every via within the joint limits, the work within its query bound, and the previewed
    execution clear and shorter -- and plan_pick must use it."""
    with TableScene(SceneConfig(n_cups=3)) as scene:
        _check_straightened_reach(scene)


def _check_straightened_reach(scene) -> None:
    from control.config import ExecutorConfig, StraightenConfig

    est = estimate_cups(scene.reset(1008))
    ex = PickExecutor(scene, config=ExecutorConfig(straighten=StraightenConfig(max_queries=0)))
    start = ex.current_dofs()
    found = ex.plan_pick(est[2], "wrap", start, 2, est)
    assert found.success and found.dofs_via
    ex.cfg.straighten.max_queries = budget = 300
    checker = ex.reach_checker(est, 2)
    q0 = checker.n_queries
    vias = ex.reach._straighten_reach(checker, start, None, None, found.dofs_via, found.dofs_pregrasp)
    assert vias is not found.dofs_via and len(vias) == len(found.dofs_via)  # this scene is changed
    assert checker.n_queries - q0 <= budget
    m = ex.cfg.clearance.reach_m
    path = [start, *vias, found.dofs_pregrasp]
    for v in vias:
        assert np.all(v[3:] >= ex.kin.lower[3:]) and np.all(v[3:] <= ex.kin.upper[3:])
    for a, b in (leg for p, q in zip(path[:-1], path[1:]) for leg in drive_legs(p, q)):  # (as executed)
        n = int(np.ceil(np.max(np.abs(b - a)) / 0.02)) + 1
        assert checker.segment_clearance(a, b, n) >= m - 0.002
    t_found, _ = ex.reach.via_blends(checker, start, None, None, found.reach_targets())
    t_new, blends = ex.reach.via_blends(checker, start, None, None, path[1:])
    # (< 0.9 with the plans at the limits themselves; 762 / 845 ticks = 0.90 with them at 0.9 of
    # the limits, issue 26: the blended reach gains a little less)
    assert 0 < t_new < 0.92 * t_found
    ex.cfg.straighten.max_queries = budget
    ex.library.restore(ViaLibrary.shipped().chains)
    plan = ex.plan_pick(est[2], "wrap", start, 2, est)
    assert len(plan.dofs_via) == len(vias) and all(np.allclose(a, b) for a, b in zip(plan.dofs_via, vias))
    assert plan.blend_rad == blends


def test_straightening_keeps_the_path_where_a_straighter_one_is_blocked():
    """With every clearance query blocked, no straightened variant may be taken; with no query
    budget left none is even checked."""
    from control.config import ExecutorConfig
    from control.kinematics import TiagoKinematics
    from control.motion import MotionLimits
    from control.reach import ReachPlanner

    class Blocked:
        n_queries = 0

        def clearance(self, dofs, query_m=0.1, with_target=True):
            self.n_queries += 1
            return 0.0

    kin = TiagoKinematics()
    reach = ReachPlanner(kin, MotionLimits.from_kinematics(kin), ExecutorConfig(), ViaLibrary())
    start = np.array([0, 0, 0, 0.2, 0.2, -1.34, -0.2, 1.94, -1.57, 1.37, 0.0])
    goal = np.array([0, 0, 0, 0.2, 0.32, -0.21, -1.75, 2.19, -1.46, -1.0, -0.32])
    vias = [np.array([0, 0, 0, 0.2, 0.33, 0.31, 0.67, 0.87, 0.52, -0.17, 1.12]),
            np.array([0, 0, 0, 0.2, 0.52, 0.25, -1.88, 0.79, -1.05, 0.35, 0.05])]
    checker = Blocked()
    assert reach._straighten_reach(checker, start, None, None, vias, goal) is vias
    assert 0 < checker.n_queries <= len(reach.cfg.straighten.fractions) * 12  # each variant rejected at its first sample
    reach.cfg.straighten.max_queries, n = 0, checker.n_queries
    assert reach._straighten_reach(checker, start, None, None, vias, goal) is vias and checker.n_queries == n


def test_the_way_back_keeps_the_palm_out_of_the_torso_column(scene):
    """A recovery's way back (seed 500 trial 7 of the study: from the brake's stop past two trail
    points) whose straight shortcut passes the palm 4.8 mm into the torso column: that leg
    passes the checker's 1 cm self slack at 5 mm, so the way back must count the body as is and
    keep to the trail."""
    from control.retreat import RETREAT_CLEARANCE_M, shortcut

    stop = np.array([-0.0355, -0.0776, 0.2155, 0.3226, 2.1201, -0.1050, 1.0000, 2.1889, 0.0995, -0.4278, 1.3650])
    near = np.array([-0.0135, -0.0611, 0.0602, 0.2663, 2.0396, -0.3754, -0.4722, 2.0826, -0.2945, -0.1304, 0.7634])
    far = np.array([-0.0130, -0.0590, 0.0566, 0.2647, 2.0233, -0.4292, -0.4791, 2.0798, -0.3025, -0.1006, 0.7473])
    # (the study's trail came from a holonomic base; a differential drive's trail here moves the arm
    # with the base parked, so the three share the middle point's base: the palm's way is the same)
    stop[:3] = far[:3] = near[:3]
    scene.reset(1001)
    session = PickSession(PickExecutor(scene, library=ViaLibrary()), [])
    way, why = shortcut(session.ex.checker_for([]), [stop, near, far], cup=None)
    assert way is not None and len(way) == 3, why  # by the trail, not straight to ``far``
    checker = session.ex.checker_for([])
    line = [stop + (far - stop) * s for s in np.linspace(0.0, 1.0, 201)]
    assert min(checker.clearance(d, self_slack_m=0.0) for d in line) < 0.0  # the palm in the column
    assert min(checker.clearance(d) for d in line) >= RETREAT_CLEARANCE_M  # what the slack lets pass
