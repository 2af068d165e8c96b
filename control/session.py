"""One pick, driven tick by tick, whose goal may change at any tick: the tele-operation loop.

A proactive controller learns its goal while moving: an early estimate, later estimates, then
the user's confirmation. :class:`PickSession` keeps one Ruckig update loop alive across all of
them (every pick of every command runs through it; ``PickExecutor.run`` is a thin driver):

* :meth:`set_goal` (cup, affordance) heads for that goal, re-targeting the running motion
  (position, velocity and acceleration continuous); its plan comes from
  :class:`control.goals.GoalPlanner` (the goal's rest plan joined, or a plan from here).
* :meth:`set_hedge` (probabilities per cup), before any commit: toward what serves the likely cups.
* :meth:`confirm` (cup, affordance) is the user's confirmation: only from then on may the hand
  close, and only on the confirmed cup. A confirmation that changes the goal takes the confirmed
  goal's rest plan -- the path and grasp a reactive robot takes -- joined from the moving state,
  else that grasp planned from the moving state; where neither works, the robot **recovers**: it
  brakes within its limits on its current
  segment, backs out along the way it came (each leg re-checked) until the rest plan can be
  joined from a standstill (at the latest where the session started), and executes it. So a
  wrong early commit costs time, never the task nor a wrong grasp.
* :meth:`tick` advances one 240 Hz control tick (reference to the motors, one physics step, the
  safety monitor) and returns the phase: ``idle``, ``hedge``, ``reach``, ``approach``, ``wait``
  (at the grasp pose, waiting for the confirmation), ``close``, ``regrasp`` (the hand opens and
  backs out for another grasp), ``lift``, ``held`` or ``failed``.

The hand may move from the pre-grasp to the grasp pose before the confirmation
(``approach_before_confirmation``); it never closes before it.
"""

from __future__ import annotations

import time

import numpy as np

from control.goals import GoalPlanner
from control.motion import CONTROL_DT_S, OnlineTrajectory, PlanningError, blend_due
from control.perception import CupEstimate
from control.pick_plan import PickPlan
from control.safety import SafetyConfig, SafetyMonitor

RETREAT_CLEARANCE_M = 0.005  # a leg of the way back re-checked against everything but the cup it came from
# ... and against the robot's own body, without the checker's self slack (1 cm, more than these 5 mm)
TRAIL_STEP = 0.05  # rad / m (max over dofs) between the points of the way the robot came


class PickSession:
    def __init__(self, executor, estimates: list[CupEstimate | None], approach_before_confirmation: bool = True,
                 join_rest_plans: bool = True, replan_retargets: bool = True, replan_work_s: float = 6.0,
                 safety: SafetyConfig | None = None):
        self.ex = executor
        self.estimates = estimates
        self.approach_early = approach_before_confirmation
        self.traj = OnlineTrajectory(executor.limits, executor.current_dofs())
        self.goals = GoalPlanner(executor, estimates, self.traj, join_rest_plans, replan_retargets, replan_work_s)
        self.monitor = SafetyMonitor(executor.scene, executor.kin, executor.limits, safety)
        self.fingers = dict(executor.hand.finger_open)
        self.phase = "idle"
        self.goal: tuple[int, str] | None = None
        self.plan: PickPlan | None = None
        self.queue: list[np.ndarray] = []
        self._blends: list[float] = []  # per queued target: the blend at the target before it
        self.confirmed = False
        self.confirmed_goal: tuple[int, str] | None = None
        self.message = ""
        self.cause = ""  # the physical cause of the last goal that could not be planned (control.grasp_search.CAUSES)
        self.helper: int | None = None
        self.regrasps = 0
        self.recoveries = 0  # goals reached by braking and backing out to their rest plan
        self.first_close_s: float | None = None  # simulated time the hand first began to close
        self._close_ticks = self._open_ticks = 0
        self._closed_refs: dict[str, float] = {}
        self._hedge_plans: dict[int, PickPlan | None] = {}
        self._hedge_cup: int | None = None
        # the way the robot came: (a point it passed, the cup it was heading for), every TRAIL_STEP
        # and wherever a motion toward a new target began
        self.trail: list[tuple[np.ndarray, int | None]] = [(self.traj.position.copy(), None)]

    # ------------------------------------------------------------------ planning side (GoalPlanner)
    def rest_plan(self, cup: int, affordance: str) -> PickPlan:
        return self.goals.rest_plan(cup, affordance)

    def plan_ahead(self, goals: list[tuple[int, str]], order: list[int] = ()) -> None:
        if self.goal is not None:
            raise RuntimeError("plan_ahead: call once, before any goal is planned")
        self.goals.plan_ahead(goals, order)

    @property
    def planning_ahead(self) -> bool:
        return self.goals.planning_ahead

    def prefer(self, order: list[int]) -> None:
        self.goals.prefer(order)

    def close(self) -> None:
        """Stops the plan-ahead worker, if any (the session itself holds nothing else)."""
        self.goals.close()

    # ------------------------------------------------------------------ goals
    def set_goal(self, cup: int, affordance: str, rest_grasp_only: bool = False) -> bool:
        """Head for (cup, affordance); True when a plan was found (a failed plan keeps the
        current motion; it fails the session only for the confirmed goal)."""
        if self.phase in ("close", "lift", "held", "failed"):
            return False  # the hand is closing or holding: too late to change
        if self.goal == (cup, affordance) and self.plan is not None:
            return True
        beside = self.phase in ("approach", "wait")
        if beside:  # the hand is beside another cup: back out the way it came, join the goal's rest plan
            return self._retreat_to_rest_plan(cup, affordance)
        plan = self.goals.plan_for_goal(cup, affordance, beside_a_cup=False, rest_grasp_only=rest_grasp_only)
        if not plan.success:
            self.message, self.cause = plan.message, plan.cause
            return False
        return self._execute(cup, affordance, plan, plan.reach_targets(), list(plan.blend_rad))

    def _execute(self, cup: int, affordance: str, plan: PickPlan, queue: list[np.ndarray], blends: list[float]) -> bool:
        try:
            self._set_target(queue[0])
        except PlanningError as exc:  # keep the current motion
            self.message = str(exc)
            return False
        self.goal, self.plan, self.queue, self._blends = (cup, affordance), plan, queue[1:], blends
        self.monitor.set_grasped(self.ex.hand.cup_body_near(self.estimates[plan.cup_index]))
        self.phase = "reach"
        return True

    def _set_target(self, target: np.ndarray) -> None:
        self.traj.set_target(target)
        cup = self.plan.cup_index if self.plan is not None else None
        self.trail.append((self.traj.position.copy(), cup))

    def _retreat_to_rest_plan(self, cup: int, affordance: str) -> bool:
        """Brake on the current straight segment (a curved re-target runs on to its previewed
        target), back out along the trail (each leg re-checked) to the first point from which
        the goal's rest plan can be joined at a standstill, then follow it."""
        sp = self.goals.rest_plan(cup, affordance)
        if not sp.success:
            self.message, self.cause = sp.message, sp.cause
            return False
        moving = not self.traj.finished
        stop, brake = self._braking() if moving else (self.traj.position.copy(), False)
        legs = self._retreat_legs(sp, stop)
        if legs is None:
            return False  # (the current motion goes on)
        if brake:
            self.traj.brake()
        points, joined = legs
        self.recoveries += 1
        queue = [*points, *joined.reach_targets()]
        blends = [0.0] * len(points) + list(joined.blend_rad)
        self.goal, self.plan = (cup, affordance), joined
        if moving:  # the current motion ends (at rest) before the way back begins
            self.queue, self._blends = queue, [0.0, *blends]
        else:
            self._set_target(queue[0])
            self.queue, self._blends = queue[1:], blends
        self.monitor.set_grasped(self.ex.hand.cup_body_near(self.estimates[joined.cup_index]))
        self.phase = "reach"
        return True

    def _braking(self) -> tuple[np.ndarray | None, bool]:
        """(where the robot will stop, whether to brake for that). On a straight segment it brakes
        along it (None: the stop lies on that segment, ahead of the trail's last point); in a
        re-target every dof brakes if that short curve, previewed, stays clear (that stop), else
        the motion runs on to its target, as it was previewed when planned (that target)."""
        if self.traj.mode == "line" and self.traj.n_segments == 1:
            return None, True
        preview = self.traj.copy_state()  # (the base's turn, drive, turn: the stop may lie on another leg than the trail's)
        if self.traj.mode == "line":
            preview.brake()
            preview.run_to_end()
            return preview.position.copy(), True
        preview.brake()
        checker = self.ex.checker_for(self.estimates)
        checker.set_target(None)  # (the brake's curve keeps clear of every cup, the one it headed for too)
        for k, s in enumerate(preview.run_to_end(int(10 / CONTROL_DT_S))):
            if k % 3 == 0 and checker.clearance(s.position, query_m=0.05, self_slack_m=0.0) < RETREAT_CLEARANCE_M:
                return self.traj.target.copy(), False
        return preview.target.copy(), True

    def _retreat_legs(self, sp: PickPlan, stop: np.ndarray | None) -> tuple[list[np.ndarray], PickPlan] | None:
        """The way back from ``stop`` (None: where the current straight segment brakes to, ahead
        of the trail's last point on that segment) as points to stop at: the trail walked back
        to the latest point from which ``sp`` can be joined at a standstill (at the latest the
        session's start), shortcut where a straight leg is clear; and that join."""
        k, joined = len(self.trail) - 1, None
        while k >= 0:
            joined = self.goals.join(sp, self.trail[k][0], None, None, max_options=1)
            if joined is not None:
                break
            k -= 1
        if joined is None:
            self.message = "no way back to the rest plan (the session's start does not join it)"
            return None
        back = [pos for pos, _ in self.trail[k:]][::-1]  # newest first, ending at the junction
        if stop is None:
            return self._shortcut(back, cup=self.trail[-1][1]), joined
        at_stop = self.goals.join(sp, stop, None, None, max_options=1)
        if at_stop is not None:
            return [], at_stop
        path = self._shortcut([stop, *back], cup=self.trail[-1][1])
        return (path[1:], joined) if path is not None else None

    def _shortcut(self, polyline: list[np.ndarray], cup: int | None) -> list[np.ndarray] | None:
        """``polyline`` (the way the robot came, reversed) with the corners a clear straight leg
        can skip dropped; each leg kept clear of everything but ``cup`` (the cup the hand was
        heading for) by ``RETREAT_CLEARANCE_M``. None, with a message, if a leg of the trail
        itself is not clear."""
        checker = self.ex.checker_for(self.estimates)

        def clear(a, b, retraced: bool) -> bool:
            # a leg that retraces the trail may pass the cup it came from as close as it came; a
            # shortcut across the trail keeps clear of that cup too (one cut through it: seed 200 trial 1)
            checker.set_target(cup)
            checker.target_slack_m = 0.0
            return checker.segment_free(a, b, RETREAT_CLEARANCE_M, with_target=not retraced, self_slack_m=0.0)

        out, i = [polyline[0]], 0
        while i < len(polyline) - 1:
            j = next(j for j in range(len(polyline) - 1, i, -1)
                     if j == i + 1 or clear(polyline[i], polyline[j], retraced=False))
            if j == i + 1 and not clear(polyline[i], polyline[j], retraced=True):
                self.message = (f"no way back: the trail's leg {i} comes within {RETREAT_CLEARANCE_M * 1e3:.0f} mm "
                                "of an obstacle")
                return None
            out.append(polyline[j])
            i = j
        return out

    def set_hedge(self, probabilities: dict[int, float]) -> None:
        """Before any commit: move toward what serves the likely cups.

        Each candidate cup's wrap pick is planned once from the start. If the most probable
        cup's reach begins with a via configuration (typically the arm leaving its tucked pose,
        shared by the cups' paths), the robot moves there: the collision-checked first segment
        of that path. Otherwise (a direct reach) base and torso move toward the
        probability-weighted mean of the candidates' pre-grasp placements, the arm kept as it
        is. The target only changes when the most probable cup does.

        The plans are made as the decision needs them (the most probable cup's first, the others
        only for the mean): the same targets as with every candidate planned at once, without
        waiting for plans the via case never reads (issue 26: hedge's wall went there)."""
        if self.goal is not None or self.phase not in ("idle", "hedge"):
            return
        best = self._hedge_best(probabilities)
        if best is None or probabilities[best] <= 0:
            return  # (no candidate has a plan, or none a probability)
        if self.phase == "hedge" and self._hedge_cup == best:
            return
        plan = self._hedge_plans[best]
        if plan.dofs_via and self.phase == "idle":  # the first segment was checked from this start
            target = plan.dofs_via[0].copy()
        else:
            if self.phase == "hedge" and self._hedge_cup is not None and self._hedge_plans[self._hedge_cup].dofs_via:
                return  # already on the first via of another cup's path: stay on that checked segment
            w = {c: p_ for c, p_ in probabilities.items() if self._hedge_plan(c) is not None}
            target = self.traj.position.copy() if self.traj.finished else self.traj.target.copy()
            target[:4] = sum(p_ * self._hedge_plans[c].dofs_pregrasp[:4] for c, p_ in w.items()) / sum(w.values())
            # (base x, y, yaw and torso toward the weighted mean; the arm stays as it is)
        self._set_target(np.clip(target, self.ex.kin.lower, self.ex.kin.upper))
        self._hedge_cup = best
        self.phase = "hedge"

    def _hedge_plan(self, cup: int) -> PickPlan | None:
        """The cup's wrap rest plan (planned on first use), None where it failed."""
        if cup not in self._hedge_plans:
            plan = self.goals.rest_plan(cup, "wrap")  # (from the start, at rest: shared with set_goal's joins)
            self._hedge_plans[cup] = plan if plan.success else None
        return self._hedge_plans[cup]

    def _hedge_best(self, probabilities: dict[int, float]) -> int | None:
        """The most probable cup whose plan succeeded (the first given among equals): cups are
        planned in that order until one succeeds."""
        order = sorted(probabilities, key=lambda c: -probabilities[c])  # (stable: ties keep the given order)
        return next((c for c in order if self._hedge_plan(c) is not None), None)

    def confirm(self, cup: int, affordance: str) -> bool:
        """The user's confirmation: from now on the hand may close, and only on ``cup``.

        Re-targets first if the current goal is another cup or another affordance (a goal that
        was substituted by the same cup's other affordance stays), along the confirmed goal's
        rest plan: joined from the moving state, else its grasp planned from the moving state, else
        joined after braking and backing out (see the module
        doc). The session fails only if that rest plan itself is not feasible (then a reactive
        robot fails as well); it never grasps an unconfirmed cup."""
        self.confirmed, self.confirmed_goal = True, (cup, affordance)
        try:
            if self._serves(cup, affordance):
                return True
            if self.phase in ("close", "lift", "held"):
                self.phase, self.message = "failed", "confirmation came after the hand closed on another goal"
                return False
            if self.set_goal(cup, affordance, rest_grasp_only=True) or self._same_grasp_from_here(cup, affordance) \
                    or self._retreat_to_rest_plan(cup, affordance):
                return True
            self.phase = "failed"
            self.message = f"confirmed cup {cup} ({affordance}): {self.message}"
            return False
        finally:
            self.close()  # the goal is final: no other rest plan is needed (the worker's core is free again)

    def _same_grasp_from_here(self, cup: int, affordance: str) -> bool:
        """The confirmed goal's rest-plan grasp, planned from the moving robot (not beside a cup)."""
        rest = self.goals.rest_plan(cup, affordance)
        if not rest.success or self.phase in ("approach", "wait"):
            return False
        plan = self.goals.same_grasp_from_here(rest)
        return plan.success and self._execute(cup, affordance, plan, plan.reach_targets(), list(plan.blend_rad))

    def _serves(self, cup: int, affordance: str) -> bool:
        """The current plan picks ``cup`` the way its confirmed goal is picked (the affordance
        asked, or the one the goal's rest plan substituted for it)."""
        if self.goal is None or self.goal[0] != cup or self.plan is None:
            return False
        return self.goal[1] == affordance or self.plan.affordance == self.goals.rest_plan(cup, affordance).affordance

    # ------------------------------------------------------------------ control tick
    def tick(self) -> str:
        ex = self.ex
        s = self.traj.step()
        ex.apply(s.position, s.velocity, self.fingers)
        ex.scene.step(1)
        self.monitor.tick(s, self.phase)
        if np.max(np.abs(s.position - self.trail[-1][0])) > TRAIL_STEP:
            self.trail.append((s.position.copy(), self.plan.cup_index if self.plan is not None else None))
        if self.phase == "reach":
            self._tick_reach(s)
        elif self.phase == "approach" and s.finished:
            self.phase = "wait"
        if self.phase == "wait" and self.confirmed:
            self.phase, self._close_ticks = "close", 0
            ex.hand.reset_close()
            if self.first_close_s is None:
                self.first_close_s = float(ex.scene.t_s)
        if self.phase == "close":
            self._tick_close()
        elif self.phase == "regrasp":
            self._tick_regrasp(s)
        elif self.phase == "lift":
            self._tick_lift(s)
        return self.phase

    def _tick_reach(self, s) -> None:
        if self.queue and blend_due(self.traj, self._blends[0]):
            self._next_target()  # pass the via configuration without stopping
        elif s.finished:
            if self.queue:
                self._next_target()
            elif self.confirmed or self.approach_early:
                self._set_target(self.plan.dofs_grasp)
                self.phase = "approach"

    def _tick_close(self) -> None:
        ex = self.ex
        n_close = max(1, int(ex.cfg.hand.close_s / CONTROL_DT_S))
        self._close_ticks += 1
        cup_body = ex.hand.cup_body_near(self.estimates[self.plan.cup_index])
        self.fingers = ex.hand.close_fingers(min(1.0, self._close_ticks / n_close), cup_body)
        if self._close_ticks < n_close + int(ex.cfg.hand.settle_s / CONTROL_DT_S):
            return
        self._try_attach()
        if self.helper is None and self.plan.affordance == "wrap" and self.regrasps < ex.cfg.regrasp.max_regrasps:
            t0 = time.perf_counter()
            new = ex.plan_regrasp(self.plan, self.estimates, cup_body)
            self.goals.plan_wall_s += time.perf_counter() - t0
            self.goals.n_plans += 1
            if new is not None:  # open while backing out, then reach and approach anew
                self._begin_regrasp(new, [self.plan.dofs_pregrasp])
                return
        self._set_target(self.plan.dofs_lift)
        self.phase = "lift"

    def _tick_regrasp(self, s) -> None:
        n_open = max(1, int(self.ex.cfg.hand.open_s / CONTROL_DT_S))
        self._open_ticks += 1
        self.fingers = self.ex.hand.opening(self._closed_refs, min(1.0, self._open_ticks / n_open))
        if s.finished and self._open_ticks >= n_open:
            self._next_target()
            self.phase = "reach"

    def _tick_lift(self, s) -> None:
        self._try_attach()
        if s.finished and self.helper is None and self.plan.affordance == "handle" \
                and self.regrasps < self.ex.cfg.regrasp.max_regrasps:
            new = self._plan_after_empty_hook()
            if new is not None and new.success:
                self.goals.fallbacks += new.affordance == "wrap"
                self._begin_regrasp(new, [self.plan.dofs_grasp, self.plan.dofs_pregrasp])
                return
        if s.finished:
            self.phase = "held"

    def _plan_after_empty_hook(self) -> PickPlan | None:
        """The handle hook caught nothing, not even while lifting: the same cup's body by a wrap
        without the handle in the fingers' way (they close on it), the other hook form, or that
        wrap entered from above (a hook turned far about the vertical may close on the wall beside
        the handle, where a neighbouring cup stands within every wrap's horizontal back-off)."""
        ex, plan = self.ex, self.plan
        t0 = time.perf_counter()
        est = self.estimates[plan.cup_index]
        new = ex.plan_pick(est, "wrap", plan.dofs_pregrasp, plan.cup_index, self.estimates, skip_handle_in_the_way=True)
        if not new.success and plan.grasp.hook:
            new = ex.plan_pick(est, "handle", plan.dofs_pregrasp, plan.cup_index, self.estimates,
                               exclude_hooks=(plan.grasp.hook,))
        if not new.success:  # a neighbour within every wrap's back-off: come down onto the body from above
            new = ex.plan_pick(est, "wrap", plan.dofs_pregrasp, plan.cup_index, self.estimates,
                               skip_handle_in_the_way=True, descend=True)
        self.goals.plan_wall_s += time.perf_counter() - t0
        self.goals.n_plans += 1
        return new

    def _try_attach(self) -> None:
        """Engage the grasp helper on the cup the closed fingers touch on the planned part (found
        by contact, the one nearest the perceived position if several are touched: if perception
        was wrong, that is the wrong cup, and the scenario's ground-truth check counts it)."""
        ex = self.ex
        if not ex.cfg.hand.grasp_helper or self.helper is not None or self.plan is None:
            return
        est = self.estimates[self.plan.cup_index]
        touched = [(float(np.linalg.norm(cup.position_m[:2] - est.position_m[:2])), cup.body_id)
                   for cup in ex.scene.cups
                   if len(ex.hand.fingers_on_part(cup.body_id, self.plan.affordance)) >= ex.cfg.hand.min_finger_contacts]
        if touched:
            self.helper = ex.hand.attach(min(touched)[1])

    def _begin_regrasp(self, new: PickPlan, back_out: list[np.ndarray]) -> None:
        """Open the hand while moving back through ``back_out`` (the old plan's poses), then
        reach and approach ``new``."""
        self.regrasps += 1
        self._closed_refs, self._open_ticks = dict(self.fingers), 0
        self._set_target(back_out[0])
        self.plan, self.queue = new, [*back_out[1:], *new.reach_targets()]
        self._blends = [0.0] * len(self.queue)
        self.phase = "regrasp"

    def _next_target(self) -> None:
        self._set_target(self.queue.pop(0))
        self._blends.pop(0)

    # ------------------------------------------------------------------ report
    @property
    def grasp_used(self) -> str | None:
        return self.plan.affordance if self.plan is not None else None

    def grasp_way(self) -> dict | None:
        """How the final plan picks its cup: grasp, hook, base placement, approach, which search found it."""
        p = self.plan
        if p is None or p.grasp is None:
            return None
        g = p.grasp
        return {"affordance": p.affordance, "search": p.search, "hook": g.hook or None,
                "yaw_offset_rad": float(g.yaw_offset_rad), "approach_dir": [round(float(v), 4) for v in g.approach_dir],
                "grasp_position_m": [round(float(v), 4) for v in g.grasp_pose.translation],
                "base_xyyaw": [round(float(v), 4) for v in p.base_xyyaw]}

    def summary(self) -> dict:
        g = self.goals
        return {"phase": self.phase, "message": self.message, "plans": g.n_plans,
                "plan_wall_s": round(g.plan_wall_s, 3), "handle_to_wrap_fallbacks": g.fallbacks,
                "wrap_to_handle_fallbacks": g.wrap_to_handle_fallbacks,
                "limit_violation_ticks": self.monitor.limit_violations, "grasp_helper_engaged": self.helper is not None,
                "regrasps": self.regrasps, "joined_rest_plans": g.joined_plans,
                "replanned_retargets": g.replanned_retargets, "recoveries": self.recoveries, "first_close_s": self.first_close_s,
                "plans_ahead": g.plans_ahead, "plans_ahead_by_worker_wall": g.plans_ahead_by_worker_wall,
                "plan_ahead_wall_s": round(g.plan_ahead_wall_s, 3),
                "reach_vias": len(self.plan.dofs_via) if self.plan is not None else None,
                "blend_rad": list(self.plan.blend_rad) if self.plan is not None else None,
                "goal": list(self.goal) if self.goal else None, "wide_plans": g.wide_plans,
                "grasp_way": self.grasp_way(), "failure_cause": self.cause if self.phase == "failed" else None}
