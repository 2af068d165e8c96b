"""Plans computed ahead in a forked worker (control.plan_ahead) are the plans the session would make itself."""

import os
import signal
import time

import numpy as np
import pytest

from control import plan_ahead
from control.executor import PickExecutor
from control.perception import estimate_cups
from control.plan_ahead import PlanAhead
from control.session import PickSession
from control.via_library import ViaLibrary
from sim.scene import SceneConfig, TableScene

pytestmark = pytest.mark.skipif(not plan_ahead.fork_available(), reason="needs the fork start method")


def _timed(key):
    """A stand-in plan: the key's value, and when the worker finished it."""
    time.sleep(0.05 * key[1])
    if key[1] < 0:
        raise ValueError("no plan for a negative key")
    return key[1], time.monotonic()


def test_the_worker_takes_the_preferred_cups_first_and_answers_each_key_once():
    keys = [(0, 1), (1, 1), (2, 1)]
    ahead = PlanAhead(_timed, keys, order=[2, 0])
    try:
        # the parent asks for cup 1 while the worker is on cup 2: the parent computes it
        answers = {(1, 1): ahead.take((1, 1))}
        ahead._proc.join(10)  # (the worker ends when no key is left to claim)
        answers.update({k: ahead.take(k) for k in [(0, 1), (2, 1)]})
    finally:
        ahead.close()
    assert answers[(1, 1)] == (False, None)
    assert answers[(2, 1)][0] and answers[(0, 1)][0]
    assert answers[(2, 1)][1][1] < answers[(0, 1)][1][1]  # preferred order: cup 2, then cup 0
    assert ahead.take((0, 1)) == (False, None)  # taken once; a closed worker answers nothing


def test_a_key_the_worker_fails_on_or_a_dead_worker_leaves_the_parent_to_compute():
    ahead = PlanAhead(_timed, [(0, -1), (1, 1)])
    try:
        assert ahead.take((0, -1)) == (False, None)  # it raised in the worker (or the parent claimed it)
        ahead._proc.join(10)
        assert ahead.take((1, 1))[0]
        assert ahead.take((5, 5)) == (False, None)  # not one of its keys
    finally:
        ahead.close()
    slow = PlanAhead(_timed, [(0, 200), (1, 1)])
    try:
        t0 = time.monotonic()
        while slow._claims[0] != plan_ahead.WORKER and time.monotonic() - t0 < 10:
            time.sleep(0.01)  # (until the worker has claimed the first key)
        os.kill(slow._proc.pid, signal.SIGKILL)
        t0 = time.monotonic()
        assert slow.take((0, 200)) == (False, None)
        assert time.monotonic() - t0 < 3.0  # no hang on a worker that is gone
        assert slow.take((1, 1)) == (False, None)
    finally:
        slow.close()


def test_without_fork_the_parent_computes_everything(monkeypatch):
    monkeypatch.setattr(plan_ahead, "fork_available", lambda: False)
    ahead = PlanAhead(_timed, [(0, 1)])
    assert not ahead.running and ahead.take((0, 1)) == (False, None)


def test_a_clearance_answer_depends_on_the_configuration_alone():
    """Coal would warm-start each pair from its last answer (~2e-6 m on overlapping pairs): the
    checker starts every distance from the default guess, so the order of the questions is moot."""
    with TableScene(SceneConfig(n_cups=3)) as scene:
        estimates = estimate_cups(scene.reset(1001))
        ex = PickExecutor(scene)
        rng = np.random.default_rng(3)
        lower, upper = ex.kin.lower, ex.kin.upper
        configs = []
        for _ in range(150):  # arm postures over and into the table, cups and floor
            d = ex.kin.neutral_dofs().copy()
            d[:3] = [0.2, rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)]
            d[3:] = rng.uniform(lower[3:], upper[3:])
            configs.append(d)
        answers = []
        for order in (range(150), range(149, -1, -1)):
            checker = ex.checker_for(list(estimates))  # (a new list: a new checker, nothing remembered)
            answers.append({n: checker.clearance(configs[n], query_m=0.3) for n in order})
        assert answers[0] == answers[1]
        assert min(answers[0].values()) < 0  # (overlapping pairs were asked)


def _same_plan(a, b) -> None:
    assert (a.success, a.message, a.cup_index, a.affordance) == (b.success, b.message, b.cup_index, b.affordance)
    for name in ("base_xyyaw", "dofs_pregrasp", "dofs_grasp", "dofs_lift"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert len(a.dofs_via) == len(b.dofs_via) and all(np.array_equal(u, v) for u, v in zip(a.dofs_via, b.dofs_via))
    assert tuple(a.blend_rad) == tuple(b.blend_rad)


@pytest.mark.determinism  # (.ci/run runs these again on one busy core, another hash seed)
def test_rest_plans_from_the_worker_are_the_ones_the_session_makes_itself():
    with TableScene(SceneConfig(n_cups=2)) as scene:
        def session(ahead: bool) -> PickSession:
            estimates = estimate_cups(scene.reset(1001))
            s = PickSession(PickExecutor(scene, library=ViaLibrary()), estimates)
            if ahead:
                s.plan_ahead([(0, "wrap"), (1, "wrap")], order=[0])
            return s

        def run(s: PickSession) -> dict:
            assert s.set_goal(1, "wrap")  # (planned here: the worker is on cup 0)
            for _ in range(72):
                s.tick()
            assert s.set_goal(0, "wrap")  # a re-target: cup 0's rest plan, then a plan from the moving state
            return {k: s.rest_plan(*k) for k in [(0, "wrap"), (1, "wrap")]}

        serial = session(ahead=False)
        plans_serial = run(serial)
        parallel = session(ahead=True)
        try:
            plans_parallel = run(parallel)
        finally:
            parallel.close()
        # both goals were handed to the worker (the count the episode reports); it computed cup 0's
        assert parallel.goals.plans_ahead == 2 and serial.goals.plans_ahead == 0
        assert parallel.goals.plans_ahead_by_worker_wall == 1 and serial.goals.plans_ahead_by_worker_wall == 0
        for k in plans_serial:
            assert plans_serial[k].success
            _same_plan(plans_serial[k], plans_parallel[k])
        _same_plan(serial.plan, parallel.plan)  # and so the plan the robot follows
        # the same plans made, and with the worker one more: the plan from the moving state made
        # while cup 0's rest plan was joined, dropped because it found another grasp than the join's
        assert parallel.goals.early_plans_dropped == 1 and serial.goals.early_plans_dropped == 0
        assert serial.goals.n_plans == parallel.goals.n_plans - parallel.goals.early_plans_dropped


def _big(key):
    """A stand-in plan larger than a pipe holds: its send waits for a reader."""
    return bytes(2 << 20)


def _parent_with_a_worker(pids) -> None:
    """A process that starts a worker and never reads its answers (it is killed by the test)."""
    ahead = PlanAhead(_big, [(0, 1), (1, 1)])
    pids.put(ahead._proc.pid)
    time.sleep(120)


def _ended(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_a_worker_whose_parent_dies_ends_instead_of_waiting_on_the_pipe():
    ctx = plan_ahead.mp.get_context("fork")
    pids = ctx.Queue()
    parent = ctx.Process(target=_parent_with_a_worker, args=(pids,))
    parent.start()
    worker = pids.get(timeout=30)
    time.sleep(0.5)  # (the worker is now blocked sending its first answer)
    assert not _ended(worker)
    os.kill(parent.pid, signal.SIGKILL)
    parent.join(10)
    deadline = time.monotonic() + 10
    while not _ended(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    ended = _ended(worker)
    if not ended:
        os.kill(worker, signal.SIGKILL)
    assert ended, "the worker outlived its parent, blocked on the pipe"
