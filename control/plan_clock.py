"""Planning on the simulated clock: what a plan costs in time, and the robot moving meanwhile.

``free`` is the paused clock: a plan is ready the instant it is asked for (simulated times
exclude planning). ``charged`` charges each plan its planning work -- collision queries x
``query_cost_s`` + IK iterations x ``ik_iteration_cost_s``, the costs of
``control.config.PlanningBudget`` (measured on the reference 2-core machine), the measure the
planning limit uses -- so the same settings give the same episode on any machine and under
any load. ``wall`` charges the plan's measured wall time (the live
loop runs this way; its episodes depend on the machine).

While a plan is computed the robot keeps its current motion: the segment it is on runs to its
end (no next via, no phase change), or it stands still. A plan asked for at t is made for the
state the robot will have when it is applied (:meth:`control.motion.OnlineTrajectory.predicted`
gives that state exactly): first for t + ``horizon_s`` (for t itself at rest); a plan whose
charge overruns the time it was made for is late and is made again for a later instant (the
charge so far plus ``horizon_growth`` times the last charge less the rest plans it obtained, which
the next try has; at least ``horizon_s``), at most ``max_tries`` times, then
for where the current segment comes to rest, which holds however long the plan takes. Each
try is charged. So every plan applied was made from the exact state it is applied in.

The plan-ahead worker (:mod:`control.plan_ahead`) is a second planner on the same clock
(:class:`AheadSchedule`): its rest plans become available one after another at the simulated
times their charges add up to, each started at the worker's preference of that instant; a
rest plan the session needs before the worker has it waits for it (if the worker is on it) or
is made by the session itself (charged there).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

PLAN_CLOCKS = ("charged", "free", "wall")


@dataclass(frozen=True)
class PlanClock:
    """How planning is charged to the simulated clock (see the module doc)."""

    mode: str = "free"  # "charged" | "free" | "wall"
    horizon_s: float = 0.1  # a plan asked for while moving is first made for this much later
    horizon_growth: float = 1.5  # a late plan is made again this many times its charge later
    max_tries: int = 3  # late plans before the plan is made for where the current segment stops

    def __post_init__(self):
        if self.mode not in PLAN_CLOCKS:
            raise ValueError(f"plan clock {self.mode!r}: give one of {', '.join(PLAN_CLOCKS)}")

    def charge_s(self, work_s: float, wall_s: float) -> float:
        """What a plan of this work and wall time costs on the simulated clock."""
        return {"free": 0.0, "charged": work_s, "wall": wall_s}[self.mode]


class AheadSchedule:
    """The plan-ahead worker on the simulated clock: from ``start_s`` it makes ``keys`` one after
    another, each time the first free key of the group ranked best by the latest :meth:`prefer`
    (a key's group is ``key[0]``, as :class:`control.plan_ahead.PlanAhead`); a key takes its
    charge (``charge_of(key)``, which may compute the plan to know it)."""

    def __init__(self, keys, start_s: float, order, charge_of: Callable[[tuple], float]):
        self.keys = [tuple(k) for k in keys]
        self.charge_of = charge_of
        self.preferences: list[tuple[float, list[int]]] = [(start_s, list(order))]
        self.ready_s: dict[tuple, float] = {}  # key -> when the worker had it
        self.claimed: set[tuple] = set()  # keys the session made itself
        self.current: tuple[tuple, float] | None = None  # (key, started at)
        self.free_at_s = start_s

    def has(self, key) -> bool:
        return tuple(key) in self.keys

    def prefer(self, t_s: float, order) -> None:
        self.preferences.append((t_s, list(order)))

    def _next_key(self, t_s: float) -> tuple | None:
        order = next(o for s, o in reversed(self.preferences) if s <= t_s)
        rank = {g: n for n, g in enumerate(order)}
        free = [k for k in self.keys if k not in self.ready_s and k not in self.claimed]
        return min(free, key=lambda k: (rank.get(k[0], len(rank)), self.keys.index(k)), default=None)

    def advance(self, t_s: float) -> None:
        """The worker's progress up to ``t_s``."""
        while True:
            if self.current is None:
                key = self._next_key(self.free_at_s)
                if key is None or self.free_at_s > t_s:
                    return
                self.current = (key, self.free_at_s)
            key, start_s = self.current
            end_s = start_s + self.charge_of(key)
            if end_s > t_s:
                return
            self.ready_s[key], self.free_at_s, self.current = end_s, end_s, None

    def when(self, key, t_s: float) -> float | None:
        """When the worker has ``key``, asked at ``t_s`` (<= t_s: it has it; later: it is making it
        and the asker waits); None: the worker has not begun it -- the asker makes it (claimed)."""
        key = tuple(key)
        self.advance(t_s)
        if key in self.ready_s:
            return self.ready_s[key]
        if self.current is not None and self.current[0] == key:
            return self.current[1] + self.charge_of(key)
        self.claimed.add(key)
        return None


@dataclass
class PlanRecord:
    """One request's planning, as the episode reports it."""

    kind: str
    charged_s: float
    wall_s: float
    work_s: float
    tries: int
    superseded: bool = False


@dataclass
class PendingPlan:
    """A request's plan, made for the state the robot has ``apply_step`` control steps into the
    session; applied then (its motion commands replayed on the real trajectory)."""

    kind: str
    key: tuple
    apply_step: int
    command: dict  # the session's command state after the plan (PickSession.command_state)
    ops: list  # the trajectory calls the plan made (OnlineTrajectory.predicted's record)
    expected: tuple  # (position, velocity, acceleration) the plan was made from
    record: PlanRecord
    then_confirm: tuple | None = None  # a confirmation that arrived for this very goal meanwhile


@dataclass
class PlanRequests:
    """The session's planning requests on its clock (``session``: a ``control.session.PickSession``)."""

    session: object
    clock: PlanClock
    pending: PendingPlan | None = None
    records: list[PlanRecord] = field(default_factory=list)
    _request_s: float = 0.0  # when the request being planned was asked (session time)
    _elapsed_s: float = 0.0  # planner time spent on it before the current try
    _work0: float = 0.0  # the session's work when the current try began
    _in_try: bool = False

    def now_s(self) -> float:
        """The planner's simulated time: while it plans, the request's time + the tries so far +
        this try's work so far; else the session's."""
        if not self._in_try:
            return float(self.session.ex.scene.t_s)
        return self._request_s + self._elapsed_s + (self.session.work_s() - self._work0)

    def busy(self) -> bool:
        """A plan is being made or waits for its step: the robot keeps its current motion."""
        return self.pending is not None

    def run(self, kind: str, key: tuple, fn: Callable[[object], object]):
        """Plan ``fn(session)`` (a session method's body) on this clock; returns what it returns."""
        s = self.session
        if self.clock.mode == "free":
            w0, t0 = s.work_s(), time.perf_counter()
            out = fn(s)
            if s.work_s() > w0:  # (a request that planned nothing is not a plan)
                self.records.append(PlanRecord(kind, 0.0, time.perf_counter() - t0, s.work_s() - w0, 1))
            return out
        if self.pending is not None:
            out = self._while_pending(kind, key)
            if out is not None:
                return out
        return self._plan(kind, key, fn)

    def _while_pending(self, kind: str, key: tuple):
        """A request while another is planned: hedges wait; the same goal again is that plan; a
        confirmation of the goal being planned follows it; anything else supersedes it."""
        p = self.pending
        if kind == "hedge":
            return False
        if kind == "goal" and p.kind == "goal" and p.key == key:
            return True
        if kind == "confirm" and p.kind == "goal" and p.key == key[:2]:
            p.then_confirm = key
            return True
        if self.records and self.records[-1] is p.record:
            p.record.superseded = True
        self.pending = None
        return None

    def _plan(self, kind: str, key: tuple, fn):
        s, clock, dt = self.session, self.clock, self.session.traj.dt_s
        real, n0 = s.traj, s.steps
        self._request_s, self._elapsed_s = float(s.ex.scene.t_s), 0.0
        record = PlanRecord(kind, 0.0, 0.0, 0.0, 0)
        horizon_s = 0.0 if real.finished else clock.horizon_s
        k = None
        while True:
            if k is None:
                k = steps_until(max(horizon_s, self._elapsed_s), dt)
            ghost = real.predicted(k)
            expected = (ghost.position.copy(), ghost.velocity.copy(), ghost.acceleration.copy())
            at_rest = ghost.finished  # (there and from then on, until the plan is applied)
            rest0 = s.goals.rest_charge_s
            out, command, work_s, wall_s = self._try(fn, ghost)
            charge = clock.charge_s(work_s, wall_s)
            # the next try has this one's rest plans: it is expected to cost the rest of this one
            again_s = max(clock.horizon_s, clock.horizon_growth * (charge - (s.goals.rest_charge_s - rest0)))
            self._elapsed_s += charge
            record.tries += 1
            record.work_s += work_s
            record.wall_s += wall_s
            done = steps_until(self._elapsed_s, dt)
            if done <= k or at_rest:  # made for a state the robot is in when it is ready
                break
            if record.tries >= clock.max_tries:
                k = real.steps_to_rest()  # where the current segment stops: holds however late
            else:
                k, horizon_s = None, self._elapsed_s + again_s
        record.charged_s = self._elapsed_s
        if record.work_s > 0 or record.charged_s > 0:
            self.records.append(record)
        self.pending = PendingPlan(kind, key, n0 + max(k, done), command, ghost.ops, expected, record)
        if self.pending.apply_step <= s.steps:
            self.apply_due()
        return out

    def _try(self, fn, ghost):
        s = self.session
        saved, real = s.command_state(), s.traj
        s.use_trajectory(ghost)
        self._work0, t0 = s.work_s(), time.perf_counter()
        self._in_try = True
        try:
            out = fn(s)
        finally:
            self._in_try = False
            command = s.command_state()
            command["trail_new"] = command["trail"][len(saved["trail"]):]
            s.use_trajectory(real)
            s.set_command_state(saved)
        return out, command, s.work_s() - self._work0, time.perf_counter() - t0

    def decided(self, state: dict) -> dict:
        """``state`` (the session's goal, confirmed, confirmed_goal) as decided: a plan waiting for
        its step included (its goal is the robot's once it is applied)."""
        p = self.pending
        out = {k: (p.command if p is not None else state)[k] for k in ("goal", "confirmed", "confirmed_goal")}
        if p is not None and p.then_confirm is not None:
            out.update(confirmed=True, confirmed_goal=tuple(p.then_confirm[:2]))
        return out

    def close(self) -> None:
        """Nothing runs beside the session here (:class:`control.plan_beside.BesideRequests` does)."""

    def apply_due(self) -> bool:
        """Applies the pending plan if its step has come; True if one was applied."""
        s, p = self.session, self.pending
        if p is None or s.steps < p.apply_step:
            return False
        self.pending = None
        traj = s.traj
        if not all(np.array_equal(a, b) for a, b in zip((traj.position, traj.velocity, traj.acceleration), p.expected)):
            raise RuntimeError("plan clock: the robot is not where its plan was made for (a prediction bug)")
        for op in p.ops:
            getattr(traj, op[0])(*op[1:])
        s.set_command_state(p.command, replayed=True)
        if p.then_confirm is not None:
            s.confirm(*p.then_confirm[:2])
        return True

    def summary(self) -> dict:
        return {"plan_clock": self.clock.mode,
                "plans_charged_s": [round(r.charged_s, 4) for r in self.records],
                "plans_wall_s": [round(r.wall_s, 4) for r in self.records],
                "plans_work_s": [round(r.work_s, 4) for r in self.records],
                "plan_tries": [r.tries for r in self.records],
                "plans_superseded": sum(r.superseded for r in self.records),
                "plan_kinds": [r.kind for r in self.records]}


def steps_until(t_s: float, dt_s: float) -> int:
    """Control steps until ``t_s`` has passed (a charge is never rounded down)."""
    return max(0, math.ceil(t_s / dt_s - 1e-9))
