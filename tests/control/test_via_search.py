"""Issue 33: the via library searched lazily, best first (control.via_search). Its duration bound is
Ruckig's own per-dof minimum, and the path it takes is within ``ReachConfig.library_slack_s`` of
every clear chain's, asking far fewer questions than checking every chain."""

import hashlib

import numpy as np
import pytest

from control.config import ExecutorConfig
from control.executor import PickExecutor
from control.motion import MotionLimits
from control.perception import estimate_cups
from control.reach import TORSO_DOF, ReachPlanner
from control.ruckig_plans import min_duration_s
from control.session import PickSession
from control.via_library import ViaLibrary
from control.via_search import best_first_path, chain_candidates, rest_to_rest_s, stop_duration_bound_s
from sim.scene import SceneConfig, TableScene


def test_bound_is_ruckigs_per_dof_minimum(kin):
    limits = MotionLimits.from_kinematics(kin, 0.9, 0.9)
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = rng.uniform(limits.min_position, limits.max_position)
        b = np.clip(a + rng.normal(0, 1, len(a)) * rng.choice([1e-3, 0.05, 0.5, 2.0]),
                    limits.min_position, limits.max_position)
        want = min_duration_s(limits, a, b)
        got = rest_to_rest_s(b - a, limits.max_velocity, limits.max_acceleration, limits.max_jerk).max()
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


def made_up(p_clear: float, salt: int):
    """Answers per segment drawn from a hash of its ends (whatever the scene, a fixed answer)."""
    class Answers:
        def __init__(self):
            self.asked = 0

        def clear(self, a, b) -> bool:
            h = hashlib.sha256(np.asarray(a, float).tobytes() + np.asarray(b, float).tobytes() + bytes([salt]))
            return int.from_bytes(h.digest()[:4], "little") / 2 ** 32 < p_clear

        def all_free(self, segments) -> bool:
            segments = list(segments)
            self.asked += len(segments)
            return all(self.clear(a, b) for a, b in segments)

        def free(self, a, b) -> bool:
            return self.all_free([(a, b)])
    return Answers()


@pytest.mark.parametrize("p_clear", [0.3, 0.6, 0.85])
def test_lazy_choice_within_slack_of_every_clear_candidate(kin, p_clear):
    cfg = ExecutorConfig()
    limits = MotionLimits.from_kinematics(kin)
    reach = ReachPlanner(kin, limits, cfg, ViaLibrary.shipped())
    rng = np.random.default_rng(int(p_clear * 100))
    slack = cfg.reach.library_slack_s
    for trial in range(8):
        start, d_pre = reach.library.chains[0][0].copy(), reach.library.chains[-1][-1].copy()
        start[3:] += rng.normal(0, 0.05, len(start) - 3)
        d_pre[:3] = rng.normal(0, 0.1, 3)
        cands = chain_candidates(start, d_pre, reach.library.chains, TORSO_DOF)
        bounds = stop_duration_bound_s(limits, cands)
        answers = made_up(p_clear, trial)
        path, s, n = best_first_path(cands, bounds, answers, reach.path_duration_s, slack)
        clear = [c for c in cands if all(answers.clear(a, b) for a, b in zip(c[:-1], c[1:]))]
        if not clear:
            assert path is None and n == len(cands)
            continue
        every = min(reach.path_duration_s(c) for c in clear)
        assert s <= every + slack + 1e-9
        assert all(answers.clear(a, b) for a, b in zip(path[:-1], path[1:]))  # (shortcuts are checked too)


@pytest.fixture(scope="module")
def scene():
    s = TableScene(SceneConfig(n_cups=3))
    yield s
    s.close()


@pytest.mark.parametrize("seed", [2701, 2703])
def test_lazy_library_asks_few_questions_for_a_reach_as_fast(scene, seed):
    """On a real scene: the lazy search's reach is within the slack of the fastest clear candidate
    (every candidate checked in full), with under a third of the questions."""
    estimates = estimate_cups(scene.reset(seed))
    s = PickSession(PickExecutor(scene), estimates)
    try:
        ex, start = s.ex, s.goals.rest_dofs
        cup = next(i for i, e in enumerate(estimates) if e is not None)
        plan = ex.plan_pick(estimates[cup], "wrap", start, cup, estimates, polish_reach=False)
        assert plan.success and plan.dofs_via
        checker, m = ex.reach_checker(estimates, cup), ex.cfg.clearance.reach_m
        d_pre = plan.dofs_pregrasp
        cands = chain_candidates(start, d_pre, ex.reach.library.chains, TORSO_DOF)
        q0 = checker.n_queries
        clear = [c for c in cands if all(checker.segment_free(a, b, m) for a, b in zip(c[:-1], c[1:]))]
        q_every = checker.n_queries - q0
        every = min(ex.reach.path_duration_s(c) for c in clear)
        path = [start, *plan.dofs_via, d_pre]
        assert ex.reach.path_duration_s(path) <= every + ex.cfg.reach.library_slack_s + 1e-9
        assert all(checker.segment_free(a, b, m) for a, b in zip(path[:-1], path[1:]))
        checker.forget()
        q0 = checker.n_queries
        again = ex.reach.via_path(checker, plan.grasp, start, d_pre, m)
        assert same(again, plan.dofs_via)
        assert checker.n_queries - q0 < q_every / 3, (checker.n_queries - q0, q_every)
    finally:
        s.close()


def same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
