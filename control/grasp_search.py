"""The grasp search of one pick: grasp candidates x base placements x arm IK x a reach path.

Cheapest motion first: (1) the base stays where it is and the torso keeps its height (the arm
alone reaches), (2) the base moves (candidates by travel time), torso kept, (3) the torso moves
too. Within a tier, bases outer, grasp candidates inner; per candidate the arm IK is seeded by
the last successful grasp posture, then the ready postures. The first candidate whose poses
clear the obstacles and that has a collision-free reach path wins (docs/control.md has the
order's details and the reasons for each pruning rule).
"""

from __future__ import annotations

import collections
import dataclasses
import time
import types

import numpy as np

from control.base_placement import (
    INVERTED_HAND_READY_POSTURES,
    READY_POSTURES,
    BasePlacementConfig,
    base_candidates,
    drive_candidates,
    place_base,
)
from control.checker import HAND_POSE_TOLERANCE_M, ClearanceChecker
from control.config import ExecutorConfig
from control.grasps import (
    AFFORDANCES,
    GraspConfig,
    GraspError,
    GraspPlan,
    from_above,
    grasp_candidates,
    handle_in_the_way,
)
from control.kinematics import TiagoKinematics
from control.perception import CupEstimate
from control.pick_plan import PickPlan
from control.reach import ReachPlanner

# A failed search's physical cause: the deepest stage any (grasp, base placement) reached, deepest
# first, with what the failure message says about it
CAUSES = types.MappingProxyType({
    "no_path": "the grasp poses are reachable, but no collision-free way to a pre-grasp was found",
    "arm_blocked": "the hand fits, but every arm posture reaching it would touch a known obstacle",
    "joint_limits": "reachable only at the arm's joint limits",
    "ik_failed": "unreachable: out of the arm's reach from every base placement tried",
    "hand_blocked": "no gap for the hand: every grasp's hand or forearm would touch a known obstacle",
    "wrist_beyond_cup": "every grasp would need the wrist beyond the cup (forearm pointing away from the base)",
    "beyond_reach": "unreachable: the cup is out of reach of every base placement",
})


def _among(base: np.ndarray, bases: list[np.ndarray]) -> bool:
    return any(np.allclose(base, b) for b in bases)


class GraspSearch:
    """Plans picks for one robot; remembers the last grasp posture as the next search's first IK seed."""

    def __init__(self, kin: TiagoKinematics, cfg: ExecutorConfig, grasp_cfg: GraspConfig,
                 base_cfg: BasePlacementConfig, reach: ReachPlanner):
        self.kin, self.cfg, self.grasp_cfg, self.base_cfg, self.reach = kin, cfg, grasp_cfg, base_cfg, reach
        self.seed_cache: list[np.ndarray] = []
        self.ik_calls = 0

    def plan_pick(self, est: CupEstimate | None, affordance: str, start_dofs: np.ndarray, cup_index: int,
                  estimates: list[CupEstimate | None], checker: ClearanceChecker,
                  start_velocity: np.ndarray | None = None, start_acceleration: np.ndarray | None = None,
                  exclude_approach: list[np.ndarray] | None = None, skip_handle_in_the_way: bool = False,
                  exclude_hooks: tuple[str, ...] = (), max_work_s: float | None = None,
                  polish_reach: bool = True, only_grasp: GraspPlan | None = None, wide: bool = False,
                  descend: bool = False) -> PickPlan:
        """Grasp, base placement, IK and a collision-checked joint path for one cup, within
        ``max_work_s`` of planning work (default and upper bound ``PlanningBudget.max_work_s``).
        ``checker``: the collision model set up for reaching this cup. ``polish_reach=False``: the
        vias are returned as found, without :meth:`ReachPlanner.polish` (which the caller may apply
        later: the same plan). ``only_grasp``: that grasp pose only (another plan's), from new bases
        and arm postures. ``wide``: only the placements of the wider grid the standard search does
        not try (``WideSearchConfig``), within its ``plan_work_s``. ``descend``: every grasp entered
        straight down from above (:func:`control.grasps.from_above`; an ``only_grasp`` entered so is too)."""
        t_plan0 = time.perf_counter()
        work_limit_s = self.cfg.budget.max_work_s if max_work_s is None else min(max_work_s, self.cfg.budget.max_work_s)
        if wide:
            work_limit_s = self.cfg.wide.plan_work_s if max_work_s is None else min(max_work_s, self.cfg.wide.plan_work_s)
        if affordance not in AFFORDANCES:
            return PickPlan(False, f"affordance must be one of {AFFORDANCES}", cup_index, affordance)
        if est is None:
            return PickPlan(False, f"cup {cup_index} not perceived (no wrap-grasp pixels)", cup_index, affordance)
        start = np.asarray(start_dofs, float).copy()
        try:
            cands = self._candidates(est, affordance, start, estimates, exclude_approach, skip_handle_in_the_way,
                                     exclude_hooks)
            if descend or (only_grasp is not None and only_grasp.descent_m > 0):
                cands = [from_above(g, self.grasp_cfg.descent_m) for g in cands]
            if only_grasp is not None:
                cands = [g for g in cands if np.allclose(g.grasp_pose.homogeneous, only_grasp.grasp_pose.homogeneous,
                                                         atol=1e-9)]
        except GraspError as exc:
            return PickPlan(False, str(exc), cup_index, affordance)
        search = _Search(self, checker, est, affordance, cup_index, start, work_limit_s, t_plan0)
        plan = search.run(self._stages(est, affordance, cands, start, wide))
        plan.search = "wide" if wide else "above" if descend else "standard"
        if plan.success:
            self.seed_cache = [plan.dofs_grasp[3:].copy()]
            if polish_reach:
                self.reach.polish(plan, checker, start, start_velocity, start_acceleration)
        return plan

    def _candidates(self, est, affordance, start, estimates, exclude_approach, skip_handle_in_the_way,
                    exclude_hooks) -> list[GraspPlan]:
        cands = grasp_candidates(est, affordance, start[:2], self.grasp_cfg, others=estimates)
        if exclude_approach:  # approaches that already failed (see PickExecutor.plan_regrasp)
            cos = np.cos(self.cfg.regrasp.exclude_rad)
            cands = [g for g in cands if all(float(g.approach_dir @ np.asarray(a)) < cos for a in exclude_approach)]
        if skip_handle_in_the_way and affordance == "wrap":  # (the handle was felt or failed)
            cands = [g for g in cands if not handle_in_the_way(est, g, start[:2])]
        return [g for g in cands if g.hook not in exclude_hooks]  # hook forms that already failed

    def _tiers(self, est, affordance, start, wide: bool = False) -> list[tuple[list[np.ndarray], bool]]:
        """(base poses, torso kept?) in the order they are tried; ``wide``: the wider grid's
        placements the standard tiers leave out, torso kept, then free."""
        bc, cfg = self.base_cfg, self.cfg
        x_max = bc.table_front_x_m - bc.base_radius_m - bc.table_margin_m
        grid = [b for b in base_candidates(est.position_m[:2], start[:3], bc) if not np.allclose(b, start[:3])]
        if affordance == "handle":  # a handle the arm cannot come to from nearby is left (fall back to wrap)
            grid = grid[:cfg.search.handle_grid_bases]
        free = grid[:cfg.search.handle_torso_free_bases] if affordance == "handle" else grid
        if wide:
            wide_bc = dataclasses.replace(bc, lateral_offsets_m=cfg.wide.lateral_offsets_m,
                                          yaw_offsets_rad=cfg.wide.yaw_offsets_rad)
            every = [b for b in base_candidates(est.position_m[:2], start[:3], wide_bc) if not np.allclose(b, start[:3])]
            kept = [b for b in every if not _among(b, grid)]
            return [(kept, cfg.search.keep_torso)] + ([([b for b in every if not _among(b, free)], False)]
                                               if cfg.search.keep_torso else [])
        tiers = []
        if start[0] <= x_max + 1e-9:
            tiers.append(([start[:3].copy()], cfg.search.keep_torso))
        tiers.append((grid, cfg.search.keep_torso))
        if cfg.search.keep_torso:
            tiers.append(([start[:3].copy()] + free if start[0] <= x_max + 1e-9 else free, False))
        return tiers

    def _stages(self, est, affordance, cands, start, wide: bool = False) -> list[tuple[list[GraspPlan], list]]:
        """(grasp candidates, tiers) in the order they are tried: wraps whose approach has a seen
        handle in the way only after the others had the near bases; handle hooks turned far
        about the vertical only after the others failed everywhere."""
        tiers = self._tiers(est, affordance, start, wide)
        clean = [g for g in cands if not handle_in_the_way(est, g, start[:2])] if affordance == "wrap" else cands
        rest = [g for g in cands if g not in clean]
        stages = [(clean, tiers)]
        if affordance == "handle":
            late_rad = self.cfg.search.handle_late_yaw_offset_rad
            late = [g for g in cands if abs(g.yaw_offset_rad) > late_rad]
            first = [g for g in cands if abs(g.yaw_offset_rad) <= late_rad]
            stages = [(first, tiers)] + ([(late, tiers)] if late else [])
        if rest:  # near bases for the clean grasps, then for the others, then the far bases
            k = self.cfg.search.preferred_grid_bases
            near = [(b if len(b) == 1 else b[:k], t) for b, t in tiers]
            far = [(b[k:], t) for b, t in tiers if len(b) > 1]
            stages = [(clean, near), (rest, near), (clean, far), (rest, far)]
        return stages


class _Search:
    """One :meth:`GraspSearch.plan_pick` call's loop over candidates and bases, with its work
    counter, its first failure message and the slow-reach candidate kept while a faster is sought."""

    def __init__(self, owner: GraspSearch, checker: ClearanceChecker, est, affordance, cup_index, start,
                 work_limit_s: float, t_plan0: float):
        self.o, self.checker, self.est, self.affordance, self.cup = owner, checker, est, affordance, cup_index
        self.start, self.work_limit_s, self.t_plan0 = start, work_limit_s, t_plan0
        self.work0 = (checker.n_queries, owner.kin.n_iterations)
        self.msg = ""
        self.slow: tuple[float, PickPlan] | None = None  # a wrap whose reach is slow, kept while others are tried
        self.n_slow = 0
        self._hand_blocked: dict[int, bool] = {}
        self.causes: collections.Counter = collections.Counter()  # (grasp, base) attempts per CAUSES key
        self.blocked: list[GraspPlan] = []  # grasps whose hand or forearm touches an obstacle wherever the base is
        self.no_chain: list[tuple] = []  # (grasp, placement, arm solutions) placed, but no remembered chain reaches them
        m = owner.cfg.clearance.plan_m
        self.m = m

    def work_s(self) -> float:
        """This plan's work so far, in seconds of the reference machine (machine-independent)."""
        cfg = self.o.cfg
        return ((self.checker.n_queries - self.work0[0]) * cfg.budget.query_cost_s
                + (self.o.kin.n_iterations - self.work0[1]) * cfg.budget.ik_iteration_cost_s)

    def accept(self, sols) -> bool:
        d_grasp, d_pre, d_lift = sols
        c, m = self.checker, self.m
        return (c.clearance(d_pre) >= self.o.cfg.clearance.reach_m
                and c.segment_free(d_pre, d_grasp, m, with_target=False)
                and c.segment_free(d_grasp, d_lift, m, with_target=False))

    def grasp_clear(self, d_grasp) -> bool:  # necessary for accept: its pre-grasp -> grasp segment ends here
        return self.checker.clearance(d_grasp, query_m=self.m + 0.01, with_target=False) >= self.m

    def hand_in_contact(self, g: GraspPlan) -> bool:
        """No base or arm posture can make :meth:`grasp_clear` true for ``g``."""
        if id(g) not in self._hand_blocked:
            m, c = self.m, self.checker
            d = c.hand_clearance(g.grasp_pose, query_m=m + 0.01, with_target=False)
            self._hand_blocked[id(g)] = d < m - HAND_POSE_TOLERANCE_M or c.forearm_blocked(
                g.grasp_pose, m - HAND_POSE_TOLERANCE_M, query_m=m + 0.01, with_target=False)
        return self._hand_blocked[id(g)]

    def out_of_limits(self) -> bool:
        return self.work_s() > self.work_limit_s or time.perf_counter() - self.t_plan0 > self.o.cfg.budget.max_wall_s

    def pruned(self, g: GraspPlan, base: np.ndarray) -> bool:
        """``g`` cannot be reached from ``base`` (too far, or the wrist beyond the cup)."""
        cfg = self.o.cfg
        if np.linalg.norm(g.grasp_pose.translation[:2] - base[:2]) > cfg.search.max_reach_m:
            self.causes["beyond_reach"] += 1
            self.msg = self.msg or (f"target at {np.round(g.grasp_pose.translation, 3).tolist()} unreachable: "
                                    f"out of reach (> {cfg.search.max_reach_m} m from the base placements)")
            return True
        to_base = base[:2] - g.grasp_pose.translation[:2]
        min_cos = cfg.search.handle_min_forearm_cos if g.affordance == "handle" else cfg.search.wrap_min_forearm_cos
        if -g.grasp_pose.rotation[:2, 0] @ to_base < min_cos * np.linalg.norm(to_base):
            self.causes["wrist_beyond_cup"] += 1
            self.msg = self.msg or (f"every {g.affordance} grasp would need the wrist beyond the cup "
                                    "(forearm pointing away from the base)")
            return True
        return False

    def run(self, stages) -> PickPlan:
        for group, group_tiers in stages:
            for bases, keep_torso in group_tiers:
                for base in bases:
                    for g in group:
                        if self.pruned(g, base):
                            continue
                        if self.out_of_limits():
                            return self.slow[1] if self.slow is not None else self._failure(
                                f"no {self.affordance} grasp for cup {self.cup} found within the "
                                f"{self.work_limit_s:.0f} s planning limit", limit=True)
                        if self.hand_in_contact(g):
                            self.causes["hand_blocked"] += 1
                            if g not in self.blocked:
                                self.blocked.append(g)
                            self.msg = self.msg or f"every {g.affordance} grasp's hand or forearm would touch a known obstacle"
                            continue
                        plan = self.try_grasp(g, base, keep_torso, single_base=len(bases) == 1)
                        if plan is not None:
                            return plan
                # the tier's placements all tried with the via library only: RRT-Connect for the
                # first ones no remembered chain reached, before the next (costlier) tier
                plan = self.with_new_path() if self.slow is None else None
                if plan is not None:
                    return plan
        if self.slow is not None:
            return self.slow[1]
        return self._failure(f"no reachable, collision-free {self.affordance} grasp for cup {self.cup}")

    def with_new_path(self) -> PickPlan | None:
        """After a tier's candidates were tried with the via library only: the placed ones that no
        remembered chain reached, in the order they were met, each with an RRT-Connect path of its
        own (the first ``ReachConfig.rrt_fallbacks`` of them); the first that gets one is the plan
        (or the slow one kept). The tier's others are not tried again."""
        waiting, self.no_chain = self.no_chain, []
        for g, rp, sols in waiting[:self.o.cfg.reach.rrt_fallbacks]:
            if self.out_of_limits():
                break
            plan = self.with_path(g, rp, sols, rrt=True)
            if plan is not None:
                return plan
        return None

    def _failure(self, message: str, limit: bool = False) -> PickPlan:
        """The failed plan, its message naming the physical cause (the deepest stage reached, the
        obstacles that block the hand, the attempts per stage) and the first detail met."""
        cause = next((c for c in CAUSES if self.causes[c]), "")
        text = CAUSES.get(cause, "no grasp candidate was tried")
        if cause == "hand_blocked" or (self.blocked and cause in ("beyond_reach", "wrist_beyond_cup")):
            roles = sorted({self.checker.hand_obstacle(g.grasp_pose, self.m + 0.01, with_target=False)
                            for g in self.blocked} - {None})
            text = text.replace("a known obstacle", " or ".join(r.replace("cup", "cup ") for r in roles) or "a known obstacle")
        tried = ", ".join(f"{k} {n}" for k, n in self.causes.most_common())
        detail = f"; first: {self.msg}" if self.msg and self.msg not in text else ""
        message = f"{message}{' (' + text + ')' if limit else ': ' + text} [attempts: {tried or 'none'}{detail}]"
        return PickPlan(False, message, self.cup, self.affordance, cause="planning_limit" if limit else cause)

    def placed(self, g: GraspPlan, base: np.ndarray, keep_torso: bool, single_base: bool) -> tuple | None:
        """(``place_base``'s answer, the grasp, pre-grasp and lift configurations) of ``g`` from
        ``base``; None (the cause counted) where the arm does not reach it so."""
        o, start = self.o, self.start
        seeds = [*o.seed_cache, *(INVERTED_HAND_READY_POSTURES if g.hook == "inverted" else READY_POSTURES)]
        rp = place_base(o.kin, [g.grasp_pose, g.pregrasp_pose, g.lift_pose], o.base_cfg,
                        start_xyyaw=start[:3], accept=self.accept, accept_first=self.grasp_clear, bases=[base],
                        torso_m=float(start[3]) if keep_torso else None,
                        seeds=seeds if single_base else seeds[:o.cfg.search.grid_seeds])
        o.ik_calls += rp.ik_calls
        if not rp.success:
            self.causes["arm_blocked" if "rejected" in rp.message else
                        "joint_limits" if "joint limit" in rp.message else "ik_failed"] += 1
            msg = self.msg
            if "out of reach" in msg or not msg or ("unreachable" in msg and "unreachable" not in rp.message):
                self.msg = rp.message
            return None
        d_grasp, d_pre, d_lift = (d.copy() for d in rp.dofs)
        for d in (d_grasp, d_pre, d_lift):  # keep the yaw targets on the branch of the current yaw
            d[2] = start[2] + np.arctan2(np.sin(d[2] - start[2]), np.cos(d[2] - start[2]))
        return rp, (d_grasp, d_pre, d_lift)

    def nearer_drive(self, plan: PickPlan) -> PickPlan:
        """``plan``'s grasp from a place the PMB2 drives to faster than to its placement
        (:func:`control.base_placement.drive_candidates`, fastest first), torso as the plan has it:
        the first whose reach (by the via library, no RRT) is ``BasePlacementConfig.drive_min_gain_s``
        faster; else ``plan``. The grasp stays the one the search's order chose (which grasp it
        meets first decides whether a hook holds); only where the base stands for it changes."""
        o, start, g = self.o, self.start, plan.grasp
        keep_torso = bool(plan.dofs_grasp[3] == start[3])
        reach_s = o.reach.path_duration_s([start, *plan.dofs_via, plan.dofs_pregrasp])
        for base in drive_candidates(self.est.position_m[:2], start[:3], plan.base_xyyaw, o.base_cfg):
            if self.out_of_limits():
                break
            if self.pruned(g, base):
                continue
            found = self.placed(g, base, keep_torso, single_base=False)
            if found is None:
                continue
            rp, (d_grasp, d_pre, d_lift) = found
            via = o.reach.via_path(self.checker, g, start, d_pre, o.cfg.clearance.reach_m, rrt=False)
            if via is None or o.reach.path_duration_s([start, *via, d_pre]) > reach_s - o.base_cfg.drive_min_gain_s:
                continue
            return PickPlan(True, "planned", self.cup, self.affordance, g, rp.base_xyyaw, d_pre, d_grasp, d_lift,
                            [r.iterations for r in rp.ik], dofs_via=via)
        return plan

    def try_grasp(self, g: GraspPlan, base: np.ndarray, keep_torso: bool, single_base: bool) -> PickPlan | None:
        """The plan of ``g`` from ``base`` if it is the search's answer; None to go on."""
        found = self.placed(g, base, keep_torso, single_base)
        if found is None:
            return None
        rp, (d_grasp, d_pre, d_lift) = found
        plan = self.with_path(g, rp, (d_grasp, d_pre, d_lift), rrt=False)
        if plan is None and self.slow is None:
            # RRT-Connect only once no candidate has a remembered chain (with_new_path): its
            # paths are slow detours and cost thousands of queries (issue-33-profile.md)
            self.no_chain.append((g, rp, (d_grasp, d_pre, d_lift)))
        return plan

    def with_path(self, g: GraspPlan, rp, sols, rrt: bool) -> PickPlan | None:
        """The plan of ``g`` placed as ``rp`` (arm solutions ``sols``) with a reach path, if it is the
        search's answer; None to go on (no path; or a slow wrap kept while others are tried)."""
        o, start = self.o, self.start
        d_grasp, d_pre, d_lift = sols
        via = o.reach.via_path(self.checker, g, start, d_pre, o.cfg.clearance.reach_m, rrt=rrt)
        if via is None:
            self.causes["no_path"] += 1
            self.msg = "no collision-free joint path to the pre-grasp found (direct, raised via, RRT-Connect)"
            return None
        plan = PickPlan(True, "planned", self.cup, self.affordance, g, rp.base_xyyaw, d_pre, d_grasp, d_lift,
                        [r.iterations for r in rp.ik], dofs_via=via)
        if not np.array_equal(plan.base_xyyaw, start[:3]):
            plan = self.nearer_drive(plan)
        reach_s = o.reach.path_duration_s([start, *plan.dofs_via, plan.dofs_pregrasp])
        if self.slow is not None and self.slow[0] < reach_s:
            reach_s, plan = self.slow
        if self.affordance == "wrap" and self.n_slow < o.cfg.search.slow_reach_more_candidates \
                and reach_s > o.reach.path_duration_s([start, d_pre]) + o.cfg.reach.library_rrt_extra_s:
            self.slow, self.n_slow = (reach_s, plan), self.n_slow + 1
            return None
        return plan
