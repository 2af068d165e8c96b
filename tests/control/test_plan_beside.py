"""Planning beside the control loop (control.plan_beside): the loop ticks the robot's current
motion while a plan is made on a thread; the plan is the one the loop would make, applied at the
step it was made for; a late one is made again; a newer request supersedes the one in progress.

The thread is held by a gate the test opens, and the test waits for it to end before the next
tick, so every step here is fixed (no timing is measured)."""

import threading

import numpy as np
import pytest

from control.executor import PickExecutor
from control.perception import estimate_cups
from control.plan_clock import PlanClock
from control.session import PickSession
from control.via_library import ViaLibrary
from sim.scene import SceneConfig, TableScene


@pytest.fixture(scope="module")
def scene():
    with TableScene(SceneConfig(n_cups=2)) as s:
        yield s


class GatedSession(PickSession):
    """A session whose goal plans wait for ``gate`` (on the planning thread)."""

    def __init__(self, *args, **kw):
        self.gate = threading.Event()
        self.gate.set()
        super().__init__(*args, **kw)

    def _set_goal(self, *args, **kw):
        assert self.gate.wait(60), "the test never opened the gate"
        return super()._set_goal(*args, **kw)


def _session(scene, clock="wall", beside=True):
    obs = scene.reset(1001)
    ex = PickExecutor(scene, library=ViaLibrary())
    session = GatedSession(ex, estimate_cups(obs), plan_clock=PlanClock(clock))
    if beside:
        session.plan_beside_the_loop()
    return session


def _ticks(session, n):
    for _ in range(n):
        session.tick()


def _until_applied(session, limit=240 * 10):
    for n in range(limit):
        session.requests.wait()
        session.tick()
        if not session.requests.busy():
            return n + 1
    raise AssertionError("the plan was never applied")


def test_the_loop_ticks_while_a_plan_is_made_and_it_is_the_plan_made_in_the_loop(scene):
    session = _session(scene)
    session.gate.clear()
    assert session.set_goal(0, "wrap") is True  # (asked: the plan comes later)
    assert session.requests.busy() and session.decided()["goal"] == (0, "wrap")
    start = session.traj.position.copy()
    _ticks(session, 30)  # the plan is held at the gate: the robot stands as it stood, the clock runs
    assert session.steps == 30 and session.phase == "idle" and session.goal is None
    assert np.array_equal(session.traj.position, start)
    session.gate.set()
    _until_applied(session)
    assert session.phase == "reach" and session.goal == (0, "wrap")
    record = session.requests.records[-1]
    assert record.kind == "goal" and record.tries == 1 and record.charged_s >= 30 / 240
    beside_plan = session.plan
    session.close()

    in_loop = _session(scene, clock="free", beside=False)
    in_loop.set_goal(0, "wrap")
    assert np.array_equal(in_loop.plan.dofs_grasp, beside_plan.dofs_grasp)
    assert np.array_equal(in_loop.plan.base_xyyaw, beside_plan.base_xyyaw)
    in_loop.close()


def test_a_late_plan_is_made_again_for_later_and_applied_where_it_was_made_for(scene):
    session = _session(scene)
    session.set_goal(0, "wrap")
    _until_applied(session)
    _ticks(session, 60)  # moving toward cup 0
    assert not session.traj.finished
    session.gate.clear()
    session.confirm(1, "wrap")  # a re-target from the moving robot, its plan held at the gate
    n_horizon = round(session.requests.clock.horizon_s * 240)
    _ticks(session, n_horizon + 10)  # past the step the first try was made for
    assert session.goal == (0, "wrap") and not session.traj.finished  # still on the old motion
    session.gate.set()
    _until_applied(session)  # (raises if the robot is not where the plan was made for)
    record = session.requests.records[-1]
    assert record.kind == "confirm" and record.tries == 2
    assert session.decided()["confirmed_goal"] == (1, "wrap") and session.goal == (1, "wrap")
    for _ in range(240 * 20):
        if session.tick() in ("held", "failed"):
            break
    assert session.phase == "held"
    session.close()


def test_a_newer_goal_supersedes_the_plan_in_progress_and_a_hedge_waits(scene):
    session = _session(scene)
    session.gate.clear()
    session.set_goal(0, "wrap")
    session.set_hedge({0: 0.5, 1: 0.5})  # waits: nothing queued
    assert session.requests.queued is None
    session.set_goal(1, "wrap")  # supersedes: made once the one in progress ends
    assert session.decided()["goal"] == (0, "wrap")  # (the one in progress, until it ends)
    session.gate.set()
    _until_applied(session)
    assert session.goal == (1, "wrap") and session.phase == "reach"
    assert [r.kind for r in session.requests.records] == ["goal", "goal"]
    assert session.summary()["plans_superseded"] == 1
    session.close()


def test_only_the_wall_clock_plans_beside_the_loop(scene):
    session = _session(scene, clock="charged", beside=False)
    with pytest.raises(RuntimeError, match="wall clock"):
        session.plan_beside_the_loop()
    session.close()
