"""Planning beside the control loop: the live console's plans, made on a worker thread while the
loop keeps ticking the robot's current motion.

On the ``wall`` clock (:mod:`control.plan_clock`) a plan made in the loop holds it for the plan's
wall time: the page, the estimator and the physics stop with it. :class:`BesideRequests` makes the
session's goal, hedge and confirmation plans on a thread instead, on a view of the session
(:meth:`control.session.PickSession.planning_view`: its own command state, and the trajectory as
:meth:`control.motion.OnlineTrajectory.predicted` says it will be when the plan is applied), while
the loop ticks the real trajectory; the phase logic is held meanwhile, exactly as on the other
clocks. A plan finished by the step it was made for is applied there (its trajectory calls
replayed); a late one is made again for a later step (``horizon_growth`` times the time it took),
after ``max_tries`` for where the current segment comes to rest. Its charge is the simulated time
the loop ran while it was made: in a paced loop (``scenarios.live_episode.run_paced``) its wall time.

A request while a plan is made: a hedge waits; the same goal is that plan; a confirmation of that
goal follows it; anything else supersedes it (the plan in progress is dropped when it ends and the
newest request is made then). Only a confirmation follows a confirmation, and nothing a regrasp's
plan (the hand closed on a cup, the robot at rest: beside the loop as well, the hand held meanwhile).
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

from control.plan_clock import PendingPlan, PlanRecord, PlanRequests, steps_until

PLANNER_NICE = 10  # the planning thread's priority below the loop's (where the OS allows it)


@dataclass
class _Try:
    """One try of a request, running on the thread."""

    kind: str
    key: tuple
    fn: object
    record: PlanRecord
    start_step: int  # the session's step when the try began
    k: int  # made for the state ``k`` steps after ``start_step``
    ghost: object  # the predicted trajectory the view plans on
    expected: tuple  # (position, velocity, acceleration) it was made from
    at_rest: bool
    future: Future
    then_confirm: tuple | None = None


@dataclass
class BesideRequests(PlanRequests):
    """:class:`control.plan_clock.PlanRequests` whose plans run beside the loop (module doc)."""

    running: _Try | None = None
    queued: tuple | None = None  # (kind, key, fn): the request to make once the running try ends
    _pool: ThreadPoolExecutor = field(default_factory=lambda: ThreadPoolExecutor(
        1, thread_name_prefix="plan-beside", initializer=_lower_priority))

    def busy(self) -> bool:
        return self.running is not None or self.pending is not None

    def run(self, kind: str, key: tuple, fn):
        """Starts the request's plan (True: asked; the plan is applied later), or answers it from
        the plan in progress."""
        if self.running is not None:
            return self._while_running(kind, key, fn)
        if self.pending is not None:
            out = self._while_pending(kind, key)
            if out is not None:
                return out
        self._begin(kind, key, fn)
        return True

    def _while_running(self, kind: str, key: tuple, fn):
        r = self.running
        final = r.kind == "confirm" or r.then_confirm is not None or (self.queued or ("",))[0] == "confirm"
        if kind == "hedge" or r.kind == "regrasp" or (final and kind != "confirm"):
            return False  # (a hedge waits; a confirmed goal is final; a regrasp is the confirmed cup's)
        if kind == "confirm" and r.kind == "goal" and r.key == key[:2] and self.queued is None:
            r.then_confirm = key
            return True
        if kind == "goal" and r.kind == "goal" and r.key == key:
            self.queued = None
            return True
        self.queued = (kind, key, fn)
        return True

    def _begin(self, kind: str, key: tuple, fn) -> None:
        """A request's first try: for now at rest, else ``horizon_s`` ahead."""
        horizon_s = 0.0 if self.session.traj.finished else self.clock.horizon_s
        self._start(kind, key, fn, PlanRecord(kind, 0.0, 0.0, 0.0, 0), horizon_s)

    def _start(self, kind: str, key: tuple, fn, record: PlanRecord, horizon_s: float, then_confirm=None) -> None:
        s, real = self.session, self.session.traj
        k = real.steps_to_rest() if record.tries >= self.clock.max_tries else steps_until(horizon_s, real.dt_s)
        ghost = real.predicted(k)
        expected = (ghost.position.copy(), ghost.velocity.copy(), ghost.acceleration.copy())
        view = s.planning_view(ghost)
        future = self._pool.submit(_plan_on, fn, view, len(view.trail))
        self.running = _Try(kind, key, fn, record, s.steps, k, ghost, expected, ghost.finished, future, then_confirm)

    def apply_due(self) -> bool:
        self._collect()
        return super().apply_due()

    def _collect(self) -> None:
        """The running try, if it has ended: pending for its step, made again if late, or dropped
        for the request that superseded it."""
        r, s = self.running, self.session
        if r is None or not r.future.done():
            return
        self.running = None
        s.goals.traj = s.traj  # (the planner's trajectory is the robot's again)
        _, command, work_s, wall_s = r.future.result()  # (the plan's exception, if it raised one)
        rec = r.record
        rec.tries += 1
        rec.work_s += work_s
        rec.wall_s += wall_s
        rec.charged_s += (s.steps - r.start_step) * s.traj.dt_s
        if self.queued is not None:
            rec.superseded = True
            self._keep(rec)
            queued, self.queued = self.queued, None
            self._begin(*queued)
        elif s.steps <= r.start_step + r.k or r.at_rest:
            self._keep(rec)
            self.pending = PendingPlan(r.kind, r.key, max(r.start_step + r.k, s.steps), command, r.ghost.ops,
                                       r.expected, rec, r.then_confirm)
        else:  # late: made again for later, from where the robot is now
            again_s = self.clock.horizon_growth * (s.steps - r.start_step) * s.traj.dt_s
            self._start(r.kind, r.key, r.fn, rec, max(self.clock.horizon_s, again_s), r.then_confirm)

    def _keep(self, rec: PlanRecord) -> None:
        if rec.work_s > 0 or rec.charged_s > 0:
            self.records.append(rec)

    def decided(self, state: dict) -> dict:
        r = self.running
        if r is None:
            return super().decided(state)
        out = dict(state)
        if r.kind in ("goal", "confirm"):
            out["goal"] = tuple(r.key[:2])
        if r.kind == "confirm" or r.then_confirm is not None:
            out.update(confirmed=True, confirmed_goal=tuple((r.then_confirm or r.key)[:2]))
        return out

    def wait(self) -> None:
        """Until the running try has ended (the tests step the loop against it)."""
        if self.running is not None:
            self.running.future.exception()

    def close(self) -> None:
        self._pool.shutdown(wait=True)


def _lower_priority() -> None:
    """The planning thread yields the cores to the loop and the estimator (Linux: a thread's own nice)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), PLANNER_NICE)
    except (AttributeError, OSError):  # (no per-thread priority here: the plan just competes)
        pass


def _plan_on(fn, view, n_trail: int):
    """``fn`` on the view, on the thread: what it returns, the command state it leaves, its work and wall."""
    w0, t0 = view.work_s(), time.perf_counter()
    out = fn(view)
    command = view.command_state()
    command["trail_new"] = command["trail"][n_trail:]
    return out, command, view.work_s() - w0, time.perf_counter() - t0
