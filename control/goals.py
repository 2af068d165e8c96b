"""Plans for a session's goals: from rest once per goal, joined or re-planned from the moving robot.

Each goal (cup, affordance) is planned once from where the session started, at rest
(:meth:`GoalPlanner.rest_plan`; by the plan-ahead worker, :mod:`control.plan_ahead`, where one
runs). A goal set while the robot moves joins that plan's collision-checked path where a clear
straight segment from the current reference reaches one of its corners (:meth:`join_rest_plan`)
-- a wrong early commit then costs the detour, and the path is the one a robot that knew the goal
at rest would take --; a re-target may instead use a plan of its own from the moving state when
that reach is faster (:meth:`plan_for_goal`). A handle-grasp that cannot be planned falls back to
a wrap of the same cup, and a wrap to the perceived handle (the grasp substitution).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from control.motion import CONTROL_DT_S, OnlineTrajectory
from control.perception import CupEstimate
from control.pick_plan import PickPlan
from control.plan_ahead import PlanAhead
from control.plan_clock import AheadSchedule
from control.ruckig_plans import min_duration_s


def _state_key(checker, pos, v0, a0) -> tuple:
    """What a preview's answer depends on besides the plan: the checker and the motion state."""
    return (checker, *(None if x is None else np.asarray(x, float).tobytes() for x in (pos, v0, a0)))


class GoalPlanner:
    """The planning half of a :class:`control.session.PickSession` (``traj``: its update loop)."""

    def __init__(self, executor, estimates: list[CupEstimate | None], traj: OnlineTrajectory,
                 join_rest_plans: bool = True, replan_retargets: bool = True, replan_work_s: float = 6.0):
        self.ex, self.estimates, self.traj = executor, estimates, traj
        self.join_rest_plans = join_rest_plans
        self.replan_retargets = replan_retargets
        # the planning limit of a re-target's plan from the moving state (work-counted, as
        # PlanningBudget.max_work_s): the join is there already, so only a short search is worth it
        self.replan_work_s = replan_work_s
        # whether a re-target that joins its rest plan also races a plan of its own from the moving
        # state: on a clock that charges planning (control.plan_clock) that plan's seconds of search
        # cost more than its reach can save, so only a failed join plans from here (PickSession sets it)
        self.race_joins = True
        self.rest_dofs = traj.position.copy()  # where the session started, at rest
        self._join_preview: tuple[PickPlan, np.ndarray, int] | None = None  # (joined plan, from, its ticks)
        self.rest_plans: dict[tuple[int, str], PickPlan] = {}
        self._rest_experience = executor.experience()  # the planner's experience at the start
        self._handle_unplannable: dict[int, str] = {}  # cup -> why its handle-grasp failed to plan
        self._ahead: PlanAhead | None = None
        self.fallbacks = 0  # handle goals planned as wraps
        self.wrap_to_handle_fallbacks = 0  # wrap goals planned as handle hooks
        self.wide_plans = 0  # rest plans found only by the wider search (control.config.WideSearchConfig)
        self.n_plans = 0
        self.plan_wall_s = 0.0
        self.joined_plans = 0  # goals served by joining a rest plan's path
        self.replanned_retargets = 0  # re-targets whose plan from the moving state beat the join
        self.early_plans_dropped = 0  # plans from the moving state made during a join, of another grasp (dropped)
        self.plans_ahead = 0  # rest plans of the goals handed to the worker, whoever computed them
        self.plans_ahead_by_worker_wall = 0  # of those, the worker's (timing decides: a wall-clock count)
        self.plan_ahead_wall_s = 0.0
        # the charged plan clock (control.plan_clock): its "now" while planning (None: another clock),
        # the plan-ahead worker on that clock, the rest plans computed so far (whoever needed them)
        self.clock_now_s = None
        self.schedule: AheadSchedule | None = None
        self._answers: dict[tuple[int, str], tuple[PickPlan, dict]] = {}
        self.offline_work_s = 0.0  # work done here in the worker's stead (on the worker's clock, not the session's)
        self.rest_charge_s = 0.0  # what the rest plans cost the session on its clock (made here, or waited for)

    # ------------------------------------------------------------------ state of the motion
    def at_rest(self) -> bool:
        return self.traj.finished and np.allclose(self.traj.position, self.rest_dofs, atol=1e-9)

    def motion_state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(velocity, acceleration) a plan from the current reference starts with (None at rest)."""
        return (self.traj.velocity, self.traj.acceleration) if not self.traj.finished else (None, None)

    def preview_state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(velocity, acceleration) a preview from the current reference starts with (None at a standstill)."""
        moving = not self.traj.finished and bool(np.any(np.abs(self.traj.velocity) > 1e-9))
        return (self.traj.velocity, self.traj.acceleration) if moving else (None, None)

    # ------------------------------------------------------------------ plans with substitution
    def plan(self, cup: int, affordance: str, from_rest: bool = False) -> PickPlan:
        """Plan (cup, affordance) from the current reference (or, ``from_rest``, from the
        session's start at rest); when no grasp of that affordance is feasible, the same cup by
        its other affordance (the plan's ``affordance`` then says which)."""
        est = self.estimates[cup] if 0 <= cup < len(self.estimates) else None
        t0 = time.perf_counter()
        start, moving = (self.rest_dofs, (None, None)) if from_rest else (self.traj.position, self.motion_state())
        if affordance == "handle" and cup in self._handle_unplannable:
            # a handle that could not be planned for once (it points to the side the wrist
            # cannot come from, or at the other cup) is not searched again in this session
            plan = PickPlan(False, self._handle_unplannable[cup], cup, affordance)
        else:
            plan = self.ex.plan_pick(est, affordance, start, cup, self.estimates, *moving)
            if not plan.success and affordance == "handle":
                self._handle_unplannable[cup] = plan.message
        if not plan.success and affordance == "handle":
            wrap = self.ex.plan_pick(est, "wrap", start, cup, self.estimates, *moving)
            if wrap.success:
                self.fallbacks += 1
                plan = wrap
        elif not plan.success and affordance == "wrap" and est is not None and est.has_handle \
                and cup not in self._handle_unplannable:
            # no wrap reaches the body between the other cups: hook the perceived handle instead
            hook = self.ex.plan_pick(est, "handle", start, cup, self.estimates, *moving)
            if hook.success:
                self.wrap_to_handle_fallbacks += 1
                plan = hook
            else:
                self._handle_unplannable[cup] = hook.message
        if not plan.success and from_rest and est is not None and self.ex.cfg.wide.enabled:
            plan = self._wide(est, cup, affordance, start, plan)
        if not plan.success and from_rest and est is not None:
            plan = self._from_above(cup, affordance, start, plan)
        self.n_plans += 1
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def _wide(self, est: CupEstimate, cup: int, affordance: str, start: np.ndarray, failed: PickPlan) -> PickPlan:
        """A rest plan whose grasp and substitute both failed: both once more over the wider grid of
        base placements (the asked grasp first); a failure says why each search failed."""
        asked = [affordance] + [a for a in ("handle", "wrap") if a != affordance and (a == "wrap" or est.has_handle)]
        wide = None
        for a in asked:
            plan = self.ex.plan_pick(est, a, start, cup, self.estimates, wide=True)
            if plan.success:
                self.wide_plans += 1
                if a != affordance:
                    self.fallbacks += affordance == "handle"
                    self.wrap_to_handle_fallbacks += affordance == "wrap"
                return plan
            wide = wide or plan
        return PickPlan(False, f"{failed.message}; from the wider grid of base placements: {wide.message}", cup,
                        affordance, search="wide", cause=wide.cause or failed.cause)

    def _from_above(self, cup: int, affordance: str, start: np.ndarray, failed: PickPlan) -> PickPlan:
        """A rest plan no grasp of which fits (every search above failed): the cup's body by a wrap
        entered straight down from above, for where a neighbouring cup stands within every
        grasp's horizontal back-off; a failure says why each search failed."""
        plan = self.ex.plan_pick(self.estimates[cup], "wrap", start, cup, self.estimates, descend=True)
        if not plan.success:
            return PickPlan(False, f"{failed.message}; with the hand coming down from above: {plan.message}", cup,
                            affordance, search=failed.search, cause=failed.cause or plan.cause)
        self.fallbacks += affordance == "handle"
        return plan

    # ------------------------------------------------------------------ rest plans
    def rest_plan(self, cup: int, affordance: str) -> PickPlan:
        """The plan for (cup, affordance) from the robot at rest where the session started
        (planned once, on first use; by the :meth:`plan_ahead` worker if it has it)."""
        key = (cup, affordance)
        if key not in self.rest_plans:
            t0 = time.perf_counter()
            if self.clock_now_s is not None:
                plan, effects, ahead = self._rest_plan_charged(key)
            else:
                ahead, answer = self._ahead.take(key) if self._ahead is not None else (False, None)
                plan, effects = answer if ahead else self.rest_plan_now(key)
                if not ahead and self._ahead is not None and self._ahead.has(key):
                    self.offline_work_s += effects["work_s"]  # (the worker's key made here: its work, not the session's)
            self.rest_plans[key] = plan
            for c, why in effects["handle_unplannable"].items():
                self._handle_unplannable.setdefault(c, why)
            self.fallbacks += effects["fallbacks"]
            self.wrap_to_handle_fallbacks += effects["wrap_to_handle_fallbacks"]
            self.wide_plans += effects["wide_plans"]
            self.n_plans += effects["plans"]
            self.plan_wall_s += time.perf_counter() - t0  # (here: waiting for the worker's answer)
            # (which process computed a key is up to timing, the plan is not: only the wall fields say who)
            self.plans_ahead += self._ahead is not None and self._ahead.has(key)
            if ahead:
                self.plans_ahead_by_worker_wall += 1
                self.plan_ahead_wall_s += effects["wall_s"]
        return self.rest_plans[key]

    def _rest_plan_charged(self, key: tuple[int, str]) -> tuple[PickPlan, dict, bool]:
        """A rest plan on the charged clock: the worker's, once it has it on that clock (waited
        for if it is making it), else made by the session; charged to the session accordingly."""
        now = self.clock_now_s()
        ready = self.schedule.when(key, now) if self.schedule is not None and self.schedule.has(key) else None
        plan, effects, by_worker = self._answer(key)
        self.rest_charge_s += max(0.0, ready - now) if ready is not None else effects["work_s"]
        return plan, effects, by_worker

    def _answer(self, key: tuple[int, str]) -> tuple[PickPlan, dict, bool]:
        """``key``'s rest plan and effects, computed once by whichever process gets to it (the same
        plan either way); made here, its work is counted apart from the session's (``offline_work_s``)."""
        if key not in self._answers:
            ahead, answer = self._ahead.take(key) if self._ahead is not None else (False, None)
            if not ahead:
                answer = self.rest_plan_now(key)
                self.offline_work_s += answer[1]["work_s"]  # (charged by the schedule, not by the counters)
            self._answers[key] = (*answer, ahead)
        return self._answers[key]

    def rest_plan_now(self, key: tuple[int, str]) -> tuple[PickPlan, dict]:
        """Plans ``key`` from rest as a pure function of the session's start: with the planner's
        experience of then and no handle marked unplannable yet (the collision checker's answers
        depend on nothing asked before) -- so the worker and this process make the same plan.
        Returns it with what it changed in the session (applied by :meth:`rest_plan`)."""
        live_experience, live_handles = self.ex.experience(), self._handle_unplannable
        counts = (self.fallbacks, self.wrap_to_handle_fallbacks, self.n_plans, self.plan_wall_s, self.wide_plans)
        self.ex.restore_experience(self._rest_experience)
        self._handle_unplannable = {}
        t0, work0 = time.perf_counter(), self.ex.work_s(self.estimates)
        try:
            plan = self.plan(*key, from_rest=True)
            work_s = self.ex.work_s(self.estimates) - work0  # (whose clock it is on is up to the caller)
            effects = {"handle_unplannable": self._handle_unplannable, "fallbacks": self.fallbacks - counts[0],
                       "wrap_to_handle_fallbacks": self.wrap_to_handle_fallbacks - counts[1],
                       "plans": self.n_plans - counts[2], "wall_s": time.perf_counter() - t0,
                       "wide_plans": self.wide_plans - counts[4], "work_s": work_s}
        finally:
            self.ex.restore_experience(live_experience)
            self._handle_unplannable = live_handles
            self.fallbacks, self.wrap_to_handle_fallbacks, self.n_plans, self.plan_wall_s, self.wide_plans = counts
        return plan, effects

    def plan_ahead(self, goals: list[tuple[int, str]], order: list[int] = ()) -> None:
        """Starts a worker process that computes the rest plans of ``goals`` while this process
        goes on, the cups in ``order`` first (:meth:`prefer`); the same plans, only the wall time
        changes. On the charged clock the worker is also a second planner on that clock
        (:class:`control.plan_clock.AheadSchedule`), from now. Call once, before any goal is planned."""
        if self._ahead is not None or self.rest_plans:
            raise RuntimeError("plan_ahead: call once, before any goal is planned")
        self.ex.checker_for(self.estimates)  # (built here, so the worker inherits it)
        self._ahead = PlanAhead(self.rest_plan_now, goals, order)
        if self.clock_now_s is not None:
            self.schedule = AheadSchedule(goals, self.clock_now_s(), order, lambda key: self._answer(key)[1]["work_s"])

    @property
    def planning_ahead(self) -> bool:
        return self._ahead is not None

    def prefer(self, order: list[int]) -> None:
        if self._ahead is not None:
            self._ahead.prefer(order)
        if self.schedule is not None:
            self.schedule.prefer(self.clock_now_s(), order)

    def close(self) -> None:
        """Stops the plan-ahead worker, if any (on every clock)."""
        if self._ahead is not None:
            self._ahead.close()
            self._ahead = None
        self.schedule = None

    # ------------------------------------------------------------------ joining and re-planning
    def join_rest_plan(self, cup: int, affordance: str) -> PickPlan | None:
        """The rest plan for (cup, affordance), entered from the current reference at one of its
        corners (the start included) that a clear straight segment reaches; junctions in order of
        their stop-at-every-corner duration from the current motion state, each previewed as
        executed with each via's largest clear blend; of the first three that work the shortest
        reach wins. None if no junction is clear."""
        sp = self.rest_plan(cup, affordance)
        if not sp.success:
            return None
        if self.at_rest():
            return sp  # still at rest where it was planned
        t0 = time.perf_counter()
        # one option: the first clear corner in duration order, previewed (each further option's
        # preview cost 300-600 queries and rarely changed the choice)
        found = self.join(sp, self.traj.position, *self.preview_state(), max_options=1)
        self.plan_wall_s += time.perf_counter() - t0
        return found

    def join(self, sp: PickPlan, pos: np.ndarray, v0, a0, max_options: int = 3) -> PickPlan | None:
        """``sp`` entered from ``pos`` (moving with ``v0``, ``a0``, or at rest) at its best clear corner."""
        ex = self.ex
        checker = ex.reach_checker(self.estimates, sp.cup_index)
        m = ex.cfg.clearance.reach_m
        chain = [self.rest_dofs, *sp.reach_targets()]
        # the corners by duration, each checked only when its turn comes (the same order as
        # checking all and sorting the clear ones: a stable sort), up to max_options that work
        order = sorted(range(len(chain)), key=lambda j: ex.reach.path_duration_s([pos, *chain[j:]], v0, a0))
        options: list[tuple[int, int, tuple[float, ...], bool]] = []  # (ticks, junction, blends, previewed?)
        for j in (j for j in order if checker.segment_free(pos, chain[j], m)):
            rest = chain[j:]
            if v0 is None and len(rest) == 1:  # a checked straight segment from rest
                options.append((int(ex.reach.path_duration_s([pos, *rest]) / CONTROL_DT_S), j, (), False))
            else:
                ticks, blends = ex.reach.via_blends(checker, pos, v0, a0, rest)
                if ticks:
                    options.append((ticks, j, blends, True))
            if len(options) >= max_options:
                break
        if not options:
            return None
        ticks, j, blend, previewed = min(options)
        joined = dataclasses.replace(sp, dofs_via=[d.copy() for d in chain[j:-1]], blend_rad=blend)
        # its preview is reach_ticks_from_here's from this state: kept, not asked again
        self._join_preview = (joined, _state_key(checker, pos, v0, a0), ticks) if previewed else None
        return joined

    def plan_from_here(self, cup: int, affordance: str, max_work_s: float, polish_reach: bool = True,
                       only_grasp=None) -> PickPlan:
        """``plan_pick`` of exactly (cup, affordance) from the current motion state within
        ``max_work_s`` of planning work (no substitution; a failure marks nothing); ``only_grasp``:
        that grasp pose only."""
        t0 = time.perf_counter()
        plan = self.ex.plan_pick(self.estimates[cup], affordance, self.traj.position, cup, self.estimates,
                                 *self.motion_state(), max_work_s=max_work_s, polish_reach=polish_reach,
                                 only_grasp=only_grasp)
        self.n_plans += 1
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def same_grasp_from_here(self, rest: PickPlan) -> PickPlan:
        """A plan from the current motion state to ``rest``'s very grasp (the hand at the pose a
        reactive robot grasps at; base and arm posture may differ), within ``replan_work_s``."""
        t0 = time.perf_counter()
        plan = self.ex.plan_pick(self.estimates[rest.cup_index], rest.affordance, self.traj.position,
                                 rest.cup_index, self.estimates, *self.motion_state(), max_work_s=self.replan_work_s,
                                 only_grasp=rest.grasp)
        self.n_plans += 1
        plan = self.cleared_from_here(plan)
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def polish_from_here(self, plan: PickPlan) -> PickPlan:
        t0 = time.perf_counter()
        self.ex.polish_reach(plan, self.estimates, self.traj.position, *self.motion_state())
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def cannot_beat(self, plan: PickPlan, ticks: int) -> bool:
        """True if ``plan``'s reach from the current motion state takes more than ``ticks``
        however it is executed (its slowest dof alone needs longer)."""
        v0, a0 = self.preview_state()
        bound_s = min_duration_s(self.ex.limits, self.traj.position, plan.dofs_pregrasp, v0, a0)
        return bound_s >= (ticks + 2) * CONTROL_DT_S

    def reach_ticks_from_here(self, plan: PickPlan) -> int:
        """Control ticks ``plan``'s reach takes from the current motion state, previewed as
        executed; 0 if that execution does not stay clear."""
        ex = self.ex
        v0, a0 = self.preview_state()
        checker = ex.reach_checker(self.estimates, plan.cup_index)
        known = self._join_preview
        if known is not None and known[0] is plan and known[1] == _state_key(checker, self.traj.position, v0, a0):
            return known[2]  # (the join previewed it so, from this very state)
        ticks, _ = ex.reach.preview_clear(checker, self.traj.position, v0, a0, plan.reach_targets(), plan.blend_rad,
                                          ex.cfg.clearance.plan_m)
        return ticks

    def plan_for_goal(self, cup: int, affordance: str, beside_a_cup: bool, rest_grasp_only: bool = False) -> PickPlan:
        """The plan :meth:`control.session.PickSession.set_goal` executes for (cup, affordance).
        ``beside_a_cup``: the hand is at another cup's pre-grasp or grasp (no join: it backs out
        first). ``rest_grasp_only``: only the rest plan's own path (the grasp a robot that knew
        the goal at rest makes), never a plan of its own from the moving state."""
        plan = None
        if self.join_rest_plans and not beside_a_cup:
            at_rest = self.at_rest()
            early = None
            race = self.replan_retargets and self.race_joins and not rest_grasp_only
            if not at_rest and race and self._ahead is not None \
                    and (cup, affordance) not in self.rest_plans:
                # the plan from here first, while the worker finishes the rest plan (a pure
                # function of the state; what it leaves in the planner's experience is put there
                # only if and when it is used, below: the order changes no plan)
                before = self.ex.experience()
                self.prefer([cup])
                early = (self.plan_from_here(cup, affordance, self.replan_work_s, polish_reach=False),
                         self.ex.experience())
                self.ex.restore_experience(before)
            plan = joined = self.join_rest_plan(cup, affordance)
            if plan is None and at_rest:
                plan = self.rest_plans[(cup, affordance)]  # failed from here already: the same search again would too
            elif plan is not None and not at_rest and race:
                plan = self._faster_of(plan, cup, affordance, early)
            if plan is not None and plan is joined and not at_rest:
                self.joined_plans += 1
        if plan is None and not rest_grasp_only:
            plan = self.cleared_from_here(self.plan(cup, affordance))
        return plan if plan is not None else PickPlan(False, f"no clear junction to cup {cup}'s rest plan",
                                                      cup, affordance)

    def cleared_from_here(self, plan: PickPlan) -> PickPlan:
        """``plan`` if its reach, executed from the current motion state (a curve, when the robot
        moves), stays clear as previewed; else a failure saying so. (A plan's own checks cover
        its straight segments; a direct reach from a moving robot is previewed nowhere else.)"""
        if not plan.success or self.preview_state()[0] is None or self.reach_ticks_from_here(plan):
            return plan
        return PickPlan(False, f"cup {plan.cup_index}: its reach from the moving robot would not stay clear",
                        plan.cup_index, plan.affordance)

    def _faster_of(self, joined: PickPlan, cup: int, affordance: str, early) -> PickPlan:
        """A re-target: the joined rest plan or a plan of its own from the moving state, the
        faster reach of the two, both previewed as executed from this motion state (the arm,
        out of its tucked pose already, often has a much shorter path of its own)."""
        t_join = self.reach_ticks_from_here(joined)
        if early is not None and joined.affordance == affordance and _same_grasp(early[0], joined):
            fresh, experience = early  # (the joined grasp's own search from here would find it so)
            self.ex.restore_experience(experience)
        else:
            self.early_plans_dropped += early is not None
            # the joined plan's own grasp from here (new bases and arm postures for that one grasp
            # pose): a search over every grasp candidate asked 2,000-8,000 queries a re-target and
            # was thrown away whenever the join won (issue-33-profile.md)
            fresh = self.plan_from_here(cup, joined.affordance, self.replan_work_s, polish_reach=False,
                                        only_grasp=joined.grasp)
        # a reach that cannot beat the join's however it is executed loses to it: its polish is skipped
        can_win = fresh.success and not (t_join and self.cannot_beat(fresh, t_join))
        if can_win:
            self.polish_from_here(fresh)
        t_fresh = self.reach_ticks_from_here(fresh) if can_win else 0
        if t_fresh and (not t_join or t_fresh < t_join):
            self.replanned_retargets += 1
            return fresh
        return joined


def _same_grasp(plan: PickPlan, other: PickPlan) -> bool:
    """``plan`` succeeded with ``other``'s very grasp pose: a search over every grasp candidate from
    here that met it first gives what the search for that one grasp gives (the same bases and IK
    seeds before it); a plan of another grasp is not what a session without the worker makes."""
    return bool(plan.success and plan.grasp is not None and other.grasp is not None
                and np.allclose(plan.grasp.grasp_pose.homogeneous, other.grasp.grasp_pose.homogeneous, atol=1e-9))
