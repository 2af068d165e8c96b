"""The plan clock (control.plan_clock): planning charged to the simulated time, the robot keeping
its motion meanwhile, the plan made for the state it is applied in; the plan-ahead worker on it."""

import subprocess
import sys

import numpy as np
import pytest

from control.executor import PickExecutor
from control.kinematics import TiagoKinematics
from control.motion import CONTROL_DT_S, MotionLimits, OnlineTrajectory
from control.perception import estimate_cups
from control.plan_clock import AheadSchedule, PlanClock
from control.session import PickSession
from control.via_library import ViaLibrary
from sim.scene import SceneConfig, TableScene


@pytest.fixture(scope="module")
def scene():
    with TableScene(SceneConfig(n_cups=2)) as s:
        yield s


def test_a_prediction_is_exactly_where_the_steps_go():
    """Position, velocity, acceleration and rest after k steps, bit for bit, on straight
    segments, re-targets, brakes and their ends (a plan made for it is made for the real state)."""
    kin = TiagoKinematics()
    limits = MotionLimits.from_kinematics(kin)
    lo, hi = kin.lower.copy(), kin.upper.copy()
    lo[:3], hi[:3] = -1.0, 1.0
    rng = np.random.default_rng(7)
    for _ in range(25):
        traj = OnlineTrajectory(limits, (lo + hi) / 2)
        for _ in range(4):
            if rng.random() < 0.25 and not traj.finished:
                traj.brake()
            else:
                traj.set_target(lo + (hi - lo) * rng.uniform(0.2, 0.8, 11))
            for _ in range(int(rng.integers(0, 3))):
                traj.step()
            k = int(rng.integers(0, 900))
            ahead, to_rest = traj.predicted(k), traj.steps_to_rest()
            for _ in range(k):
                traj.step()
            assert np.array_equal(ahead.position, traj.position) and np.array_equal(ahead.velocity, traj.velocity)
            assert np.array_equal(ahead.acceleration, traj.acceleration) and ahead.finished == traj.finished
            assert traj.finished == (k >= to_rest)


def test_the_worker_on_the_clock_makes_its_keys_in_the_preferred_order_of_each_instant():
    charge = {(0, "wrap"): 1.0, (1, "wrap"): 2.0, (2, "wrap"): 0.5}
    sched = AheadSchedule(list(charge), 10.0, [1, 0, 2], charge.__getitem__)
    sched.prefer(10.5, [2, 0, 1])  # while it makes cup 1's plan: takes effect at its next key
    assert sched.when((1, "wrap"), 11.0) == 12.0  # being made: ready at 10 + 2
    assert sched.when((2, "wrap"), 12.6) == 12.5  # next by the preference of 12.0
    assert sched.when((0, "wrap"), 12.6) == 13.5  # being made from 12.5
    late = AheadSchedule(list(charge), 0.0, [0, 1, 2], charge.__getitem__)
    assert late.when((2, "wrap"), 0.5) is None  # not begun: the asker makes it ...
    assert late.when((1, "wrap"), 3.5) == 3.0  # ... and the worker never does (0 then 1)


class FixedWorkSession(PickSession):
    """A session whose planner reports ``work_s`` of work for each confirmation's plan."""

    def __init__(self, *args, fixed_work_s: float, **kw):
        self.fixed_work_s, self.reported = fixed_work_s, 0.0
        super().__init__(*args, **kw)

    def work_s(self) -> float:
        return self.reported

    def _confirm(self, cup, affordance):
        self.reported += self.fixed_work_s
        return super()._confirm(cup, affordance)


def _ticks_to_hold(scene, clock: str, fixed_work_s: float | None = None) -> tuple[int, PickSession]:
    obs = scene.reset(1001)
    est = estimate_cups(obs)
    ex = PickExecutor(scene, library=ViaLibrary())
    kw = dict(plan_clock=PlanClock(clock))
    session = FixedWorkSession(ex, est, fixed_work_s=fixed_work_s, **kw) if fixed_work_s is not None \
        else PickSession(ex, est, **kw)
    session.confirm(1, "wrap")
    for n in range(240 * 20):
        if session.tick() in ("held", "failed"):
            return n, session
    raise AssertionError(session.message)


@pytest.mark.slow
def test_a_plan_that_takes_longer_completes_later_by_that_amount(scene):
    fast, s_fast = _ticks_to_hold(scene, "charged", fixed_work_s=0.5)
    slow, s_slow = _ticks_to_hold(scene, "charged", fixed_work_s=1.25)
    free, s_free = _ticks_to_hold(scene, "free")
    assert slow - fast == round(0.75 / CONTROL_DT_S)  # the robot stood still while it planned
    assert fast - free == round(0.5 / CONTROL_DT_S)
    assert s_slow.summary()["plans_charged_s"][0] == pytest.approx(1.25)
    assert s_free.summary()["plans_charged_s"] == [0.0] and s_free.summary()["plans_work_s"][0] > 0


@pytest.mark.slow
@pytest.mark.determinism
def test_a_charged_plan_costs_the_same_under_load(scene):
    quiet, s_quiet = _ticks_to_hold(scene, "charged")
    burn = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        busy, s_busy = _ticks_to_hold(scene, "charged")
    finally:
        burn.kill()
    assert busy == quiet
    assert s_busy.summary()["plans_charged_s"] == s_quiet.summary()["plans_charged_s"]
    assert s_quiet.summary()["plans_charged_s"][0] > 0.1  # (a real plan: seconds of work)


def test_an_unknown_clock_is_refused():
    with pytest.raises(ValueError, match="charged, free, wall"):
        PlanClock("paused")
