"""Reach paths: collision-checked joint paths from the robot's state to a pre-grasp, and how they run.

Cheapest first (:meth:`ReachPlanner.via_path`): the direct segment, a via above the
pre-grasp, remembered via chains (:class:`control.via_library.ViaLibrary`), RRT-Connect. A found
path is then polished (:meth:`ReachPlanner.polish`): vias straightened where that is faster and
stays clear, and each via's blend, previewed as the Ruckig update loop will execute it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from control.base_drive import drive_legs
from control.checker import ClearanceChecker, bisection_order
from control.config import ExecutorConfig
from control.grasps import GraspPlan
from control.kinematics import DOF_NAMES, TiagoKinematics
from control.motion import CONTROL_DT_S, MotionLimits, OnlineTrajectory, PlanningError, blend_due
from control.paths import rrt_connect, straighten_dof, straighten_dofs
from control.pick_plan import PickPlan
from control.ruckig_plans import plan as ruckig_plan
from control.via_library import ViaLibrary
from control.via_search import SegmentAnswers, best_first_path, chain_candidates, stop_duration_bound_s

TORSO_DOF = DOF_NAMES.index("torso_lift_joint")  # in the 11 planned dofs (x, y, yaw, torso, 7 arm joints)


def _ticks_before_blend(traj: OnlineTrajectory, blend_rad: float, step_max: np.ndarray) -> int:
    """Ticks during which :func:`control.motion.blend_due` cannot become true: each dof needs at
    least (its distance to the target - the blend) / ``step_max`` ticks to come within the blend."""
    if blend_rad <= 0:
        return 1 << 30  # (never due)
    gap = float(np.max((np.abs(traj.target - traj.position) - blend_rad) / step_max))
    return max(0, int(gap))


class _OutOfQueries(Exception):
    """An RRT-Connect search used up ``ReachConfig.rrt_max_queries``."""


class ReachPlanner:
    """Finds and polishes reach paths for one robot (its kinematics, limits and via library).
    ``stats`` counts which kind of path each search returned."""

    def __init__(self, kin: TiagoKinematics, limits: MotionLimits, cfg: ExecutorConfig, library: ViaLibrary):
        self.kin, self.limits, self.cfg, self.library = kin, limits, cfg, library
        self.stats = {"direct_checks": 0, "via_paths": 0, "library_paths": 0, "rrt_paths": 0, "library_candidates": 0}

    def polish(self, plan: PickPlan, checker: ClearanceChecker, start, velocity=None, acceleration=None) -> PickPlan:
        """The last step of a pick plan (in place): a reach with vias straightened where that is
        faster and stays clear, and each via's blend (:meth:`_faster_reach`), for the motion
        state the plan was made from. A pure function of the plan and that state. ``checker``:
        the one set up for reaching the plan's cup."""
        if plan.success and plan.dofs_via:
            plan.dofs_via, plan.blend_rad = self._faster_reach(checker, np.asarray(start, float), velocity,
                                                               acceleration, plan.dofs_via, plan.dofs_pregrasp)
        return plan

    def via_blends(self, checker: ClearanceChecker, start, velocity, acceleration, targets
                    ) -> tuple[int, tuple[float, ...]]:
        """The blend of each via of a reach: all start at the largest candidate; wherever the
        previewed execution comes too close to an obstacle, the blend of the via being passed
        there is lowered one step (candidates, then 0: stop at it), and the preview runs again.
        Returns (the reach's duration in control ticks, 0 if not even stopping at every via
        stays clear from this motion state; the blends). Each via gets what its own corner
        allows (one blend for all lost ~0.1-0.5 s per reach where one corner was tight)."""
        levels = (*self.cfg.reach.blend_candidates_rad, 0.0)
        step = [0] * (len(targets) - 1)
        while True:
            blends = tuple(levels[k] for k in step)
            ticks, passing = self.preview_clear(checker, start, velocity, acceleration, targets, blends,
                                                 self.cfg.clearance.plan_m)
            if ticks or passing is None or step[passing] == len(levels) - 1:
                return ticks, (blends if ticks else tuple(0.0 for _ in step))
            step[passing] += 1

    def _faster_reach(self, checker: ClearanceChecker, start, velocity, acceleration, vias: list[np.ndarray],
                      d_pre: np.ndarray) -> tuple[list[np.ndarray], tuple[float, ...]]:
        """The vias of a found reach path, straightened where that is faster and stays clear
        (:meth:`_straighten_reach`), and each via's blend (:meth:`_via_blends`). Of the path as
        found and its straightened variant, the one whose previewed (checked) execution is
        shorter is returned; the found path's preview is skipped when the straightened one is
        already no slower than the found one could be with every via at the largest blend."""
        found = [np.asarray(v, float) for v in vias]
        straight = self._straighten_reach(checker, start, velocity, acceleration, found, d_pre)
        if straight is not found:
            ticks, blends = self.via_blends(checker, start, velocity, acceleration, [*straight, d_pre])
            if ticks and ticks <= self._preview_ticks(start, velocity, acceleration, [*found, d_pre]):
                return straight, blends
            ticks0, blends0 = self.via_blends(checker, start, velocity, acceleration, [*found, d_pre])
            if ticks and (not ticks0 or ticks < ticks0):
                return straight, blends
            return found, blends0
        return found, self.via_blends(checker, start, velocity, acceleration, [*found, d_pre])[1]

    def _preview_ticks(self, start, velocity, acceleration, targets, blend: float | None = None) -> float:
        """Control ticks of the reach through ``targets`` as it would be executed with every via
        at ``blend`` (default: the largest blend), without clearance checks (no queries); inf if
        Ruckig cannot run it. Stepped at ``StraightenConfig.preview_dt_s`` (it only ranks candidates:
        the path that is used is previewed at the control rate)."""
        blend = self.cfg.reach.blend_rad if blend is None else blend
        dt = self.cfg.straighten.preview_dt_s
        try:
            ticks, _ = self.preview_clear(None, start, velocity, acceleration, targets,
                                           tuple([blend] * (len(targets) - 1)), 0.0, dt_s=dt)
        except PlanningError:
            return float("inf")
        return ticks * dt / CONTROL_DT_S if ticks else float("inf")

    def _straighten_reach(self, checker: ClearanceChecker, start, velocity, acceleration,
                          vias: list[np.ndarray], d_pre: np.ndarray) -> list[np.ndarray]:
        """Local optimisation of a reach path's vias (start and pre-grasp kept): each dof that
        travels more than it has to (by ``StraightenConfig.min_excess``; most excess first; torso
        and arm, the base stays parked), is moved ``fractions`` of the way toward its monotone
        start -> goal profile (:func:`control.paths.straighten_dofs`); a change is kept when the
        unchecked preview (:meth:`_preview_ticks`) gets shorter and every changed segment clears
        ``ClearanceConfig.reach_m`` (:meth:`_segments_free`); up to ``passes`` rounds
        (another only after one that changed something). At most ``max_queries``
        clearance queries (a hard bound: the candidate being checked when they are used up is
        rejected). Returns ``vias`` itself when nothing was changed. New values lie between old ones and the straight profile's, so
        within the joint limits."""
        cfg = self.cfg
        if not vias or cfg.straighten.max_queries <= 0:
            return vias
        m = cfg.clearance.reach_m
        q0 = checker.n_queries
        path = [np.asarray(start, float), *vias, np.asarray(d_pre, float)]
        best = self._preview_ticks(start, velocity, acceleration, path[1:])
        changed = False
        for _ in range(cfg.straighten.passes):
            a = np.asarray(path)
            excess = np.abs(np.diff(a, axis=0)).sum(axis=0) - np.abs(a[-1] - a[0])  # travel beyond |goal - start|
            groups = [[int(d)] for d in 3 + np.argsort(-excess[3:], kind="stable") if excess[d] > cfg.straighten.min_excess]
            # (the base is left where the path parks it: a differential drive whose travel were
            # spread over the vias would turn, drive and turn at every one of them)
            moves = [(dofs, f) for dofs in groups for f in cfg.straighten.fractions]
            improved = False
            for dofs, f in moves:
                if checker.n_queries - q0 >= cfg.straighten.max_queries:
                    return path[1:-1] if changed else vias
                cand = straighten_dofs(path, dofs, f)
                segments = [(c0, c1) for c0, c1, p0, p1 in zip(cand[:-1], cand[1:], path[:-1], path[1:])
                            if not (np.allclose(c0, p0) and np.allclose(c1, p1))]
                if not segments:  # (the path as it is: e.g. a smaller fraction of a dof already straight)
                    continue
                t = self._preview_ticks(start, velocity, acceleration, cand[1:])
                if not t < best - 1:
                    continue
                if self._segments_free(checker, segments, m, q0 + cfg.straighten.max_queries,
                                       known_clear=(path[0], path[-1])):
                    path, best, changed, improved = cand, t, True, True
            if not improved:
                break
        return path[1:-1] if changed else vias

    @staticmethod
    def _segments_free(checker: ClearanceChecker, segments, m: float, max_queries: int,
                       resolution: float = 0.06, known_clear=()) -> bool:
        """True if every segment clears ``m`` at samples ``resolution`` apart (as
        :meth:`ClearanceChecker.segment_free`), the segments' samples taken coarse-to-fine
        together (both ends of every segment, then every segment's midpoint, ...: a blocked
        path is usually rejected after a few queries). False, too, once ``checker.n_queries``
        reaches ``max_queries`` before every sample was checked. Configurations in
        ``known_clear`` (and repeated ones: the corner two segments share) are not queried."""
        orders = []
        for d0, d1 in (leg for a, b in segments for leg in drive_legs(a, b)):  # (the legs executed)
            n = max(2, int(np.ceil(np.max(np.abs(d1 - d0)) / resolution)) + 1)
            orders.append([(d0, d1, k / (n - 1)) for k in bisection_order(n)])
        samples = [s for rank in range(max((len(o) for o in orders), default=0))
                   for o in orders if rank < len(o) for s in [o[rank]]]
        q, seen = m + 0.01, {np.asarray(d, float).tobytes() for d in known_clear}
        for d0, d1, s in samples:
            d = d0 + (d1 - d0) * s
            if d.tobytes() in seen:
                continue
            seen.add(d.tobytes())
            if checker.n_queries >= max_queries or checker.clearance(d, query_m=q) < m:
                return False
        return True

    def preview_clear(self, checker: ClearanceChecker | None, start, velocity, acceleration, targets,
                       blend_rad: tuple[float, ...], m: float, dt_s: float = CONTROL_DT_S) -> tuple[int, int | None]:
        """Run the reach as it will be executed (same Ruckig loop, via target k switched
        ``blend_rad[k]`` early) and check the clearance wherever it leaves the checked straight
        segments (every ``ReachConfig.blend_check_every`` ticks). Returns (the reach's duration in control
        ticks if it stays clear, else 0; the via whose blend was being passed where it did not,
        None when none was: a curve from the start's motion). ``checker`` None: no checks
        (the duration only). ``dt_s``: the update loop's step (ticks counted in it)."""
        traj = OnlineTrajectory(self.limits, start, dt_s)
        if velocity is not None and np.any(np.abs(velocity) > 1e-9):
            traj.velocity = np.asarray(velocity, float).copy()
            traj.acceleration = np.zeros(len(start)) if acceleration is None else np.asarray(acceleration, float).copy()
            traj.finished = False
        queue = [np.asarray(t, float) for t in targets]
        traj.set_target(queue.pop(0))
        k, current, passing = 0, 0, None  # current: index of the target; passing: the via being blended
        # blend_due is asked only from the first tick it could be true: no dof moves more than its
        # velocity limit a tick (10 % spare), so until then the answer is False: the same preview
        step_max = 1.1 * self.limits.max_velocity * dt_s
        due_from = 0
        for _ in range(int(3 * self.cfg.max_phase_s / dt_s)):
            s = traj.step()
            k += 1
            if checker is not None and traj.mode == "free" and k % self.cfg.reach.blend_check_every == 0 and checker.clearance(
                    s.position, query_m=m + 0.01) < m:
                return 0, passing
            due = bool(queue) and k >= due_from and blend_due(traj, blend_rad[current])
            if queue and not due and k >= due_from:
                due_from = k + _ticks_before_blend(traj, blend_rad[current], step_max)
            if due:
                traj.set_target(queue.pop(0))
                passing, current, due_from = current, current + 1, k
            elif s.finished:
                if not queue:
                    return k, None  # clear: the number of control ticks the reach takes (> 0)
                traj.set_target(queue.pop(0))
                passing, current, due_from = None, current + 1, k
        return 0, None

    def via_path(self, checker: ClearanceChecker, g: GraspPlan, start: np.ndarray, d_pre: np.ndarray,
                  m: float, rrt: bool = True) -> list[np.ndarray] | None:
        """Intermediate configurations so that every straight joint segment start -> ... ->
        pre-grasp clears the known obstacles by ``m``; ``[]`` when the direct segment is clear.

        Cheapest first: the direct segment; then one via configuration, the pre-grasp raised
        by ``ReachConfig.via_raise_m`` (same base, IK from the pre-grasp: the hand comes down onto the
        pre-grasp from above the cups); then the via library (lazily, best first); only where no
        remembered chain is clear, RRT-Connect with random shortcutting (seeded, reproducible) as
        the fallback (``rrt`` False: not even then, None)."""
        self.stats["direct_checks"] += 1
        if checker.segment_free(start, d_pre, m):
            return []
        if not np.array_equal(start[:3], d_pre[:3]):
            # a differential drive: the base to its placement first (turn, drive, turn), the arm as
            # it is, then the arm's path at the placement (a path that moved the base on every
            # via would turn, drive and turn on every one)
            parked = np.concatenate([d_pre[:3], start[3:]])
            if checker.segment_free(start, parked, m):
                rest = self.via_path(checker, g, parked, d_pre, m)
                if rest and checker.segment_free(start, rest[0], m):
                    return rest  # (the arm to its first via on the base's last leg, where that is clear)
                if rest is not None:
                    return [parked, *rest]
        def raised(d: np.ndarray, pose: pin.SE3, dz: float) -> np.ndarray | None:
            r = self.kin.ik(pin.SE3(pose.rotation, pose.translation + np.array([0.0, 0.0, dz])), d,
                            move_torso=False, max_iterations=60)
            if not r.success or self.kin.limit_margin(r.dofs) < 0.02:
                return None
            out = r.dofs
            out[:3] = d[:3]
            return out

        ups = [raised(d_pre, g.pregrasp_pose, dz) for dz in self.cfg.reach.via_raise_m]
        ups = [u for u in ups if u is not None and checker.segment_free(u, d_pre, m)]
        for up in ups:  # one via: above the pre-grasp
            if checker.segment_free(start, up, m):
                self.stats["via_paths"] += 1
                return [up]
        if ups:  # two vias: the start posture's hand lifted (base moved to the goal), then above the pre-grasp
            s_base = start.copy()
            s_base[:3] = d_pre[:3]
            for dz in self.cfg.reach.via_raise_m:
                lift0 = raised(s_base, self.kin.hand_pose(s_base), dz)
                if lift0 is None or not checker.segment_free(start, lift0, m):
                    continue
                for up in ups:
                    if checker.segment_free(lift0, up, m):
                        self.stats["via_paths"] += 1
                        return [lift0, up]
        # experience: the via library, searched lazily best first (control.via_search); RRT-Connect
        # only where no remembered chain is clear (a chain is a path found before, its RRT rival
        # is a random-looking detour: OMPL's RRT-Connect ran 0.3-1.9 s slower, issue-33-profile.md)
        answers = SegmentAnswers(checker, m)
        answers.known[SegmentAnswers.key(start, d_pre)] = False  # (the direct segment, blocked)
        best = self._library_path(start, d_pre, answers)
        if best is not None:
            self.stats["library_paths"] += 1
            return self._parked(start, best, d_pre, answers.free)
        via = self._rrt_via(checker, start, d_pre, m) if rrt else None
        return None if via is None else self._parked(start, via, d_pre, answers.free)

    @staticmethod
    def _parked(start: np.ndarray, vias: list[np.ndarray], d_pre: np.ndarray, free) -> list[np.ndarray]:
        """``vias`` with the base where the pre-grasp has it (the base moves on the first segment
        only), else where the start has it (on the last only), when every segment stays clear: a
        differential drive turns, drives and turns for every via whose base moved sideways."""
        if all(np.array_equal(v[:3], d_pre[:3]) for v in vias):
            return vias
        for base in (d_pre[:3], start[:3]):
            cand = [np.concatenate([base, v[3:]]) for v in vias]
            if all(free(a, b) for a, b in zip([start, *cand], [*cand, d_pre])):
                return cand
        return vias

    def _library_path(self, start: np.ndarray, d_pre: np.ndarray, answers: SegmentAnswers) -> list[np.ndarray] | None:
        """The vias of the path the via library gives here (:func:`control.via_search.best_first_path`
        within ``ReachConfig.library_slack_s``), None if no remembered chain is clear."""
        cands = chain_candidates(start, d_pre, list(self.library.chains), TORSO_DOF)
        if not cands:
            return None
        bounds = stop_duration_bound_s(self.limits, cands)
        path, _, n = best_first_path(cands, bounds, answers, self.path_duration_s, self.cfg.reach.library_slack_s)
        self.stats["library_candidates"] += n
        return None if path is None else [np.asarray(d, float) for d in path[1:-1]]

    def _rrt_via(self, checker: ClearanceChecker, start: np.ndarray, d_pre: np.ndarray,
                 m: float) -> list[np.ndarray] | None:
        """Via configurations of a new RRT-Connect path start -> pre-grasp (None if none was
        found); the chain is remembered in the via library."""
        self.stats["rrt_paths"] += 1
        lo, hi = self.kin.lower.copy(), self.kin.upper.copy()
        same_base = np.allclose(start[:3], d_pre[:3], atol=1e-6)
        lo[:3] = np.minimum(start[:3], d_pre[:3]) - (0.0 if same_base else 0.05)
        hi[:3] = np.maximum(start[:3], d_pre[:3]) + (0.0 if same_base else 0.05)
        if np.array_equal(start[:2], d_pre[:2]):  # the base only turns: no via moves it sideways (a PMB2)
            lo[:2] = hi[:2] = start[:2]
        if abs(start[3] - d_pre[3]) < 1e-6:  # torso kept: the slow torso stays out of the search too
            lo[3] = hi[3] = start[3]

        cap = checker.n_queries + self.cfg.reach.rrt_max_queries

        def planner(resolution: float):
            def free(a, b):
                if checker.n_queries >= cap:
                    raise _OutOfQueries
                return checker.segment_free(a, b, m, resolution=resolution)

            return rrt_connect(start, d_pre, free, lo, hi, np.random.default_rng(self.cfg.reach.rrt_seed),
                               max_iterations=self.cfg.reach.rrt_iterations, step=0.5)

        def fine_ok(path) -> bool:  # every segment re-checked with samples <= 0.015 rad apart
            return all(checker.segment_free(a, b, m, resolution=0.015) for a, b in zip(path[:-1], path[1:]))

        try:
            path = planner(self.cfg.reach.rrt_resolution)
            if path is not None and not fine_ok(path):
                path = planner(0.04)
                if path is not None and not fine_ok(path):
                    path = None
        except _OutOfQueries:
            path = None
        if path is None:
            return None
        if abs(start[3] - d_pre[3]) >= 1e-6:
            path = self._fastest_variant([np.asarray(d) for d in path], fine_ok)
        via = [np.asarray(d) for d in path[1:-1]]
        if via:
            self.library.remember(via)
        return via

    def _fastest_variant(self, path: list[np.ndarray], fine_ok) -> list[np.ndarray]:
        """The faster of a valid joint path and its torso-straightened variant
        (:func:`control.paths.straighten_dof`); the variant only if ``fine_ok(variant)`` (every
        segment clears)."""
        candidates = [path]
        straight = straighten_dof(path, TORSO_DOF)
        if not np.allclose(np.asarray(straight)[:, TORSO_DOF], np.asarray(path)[:, TORSO_DOF], atol=1e-4) \
                and fine_ok(straight):
            candidates.append(straight)
        return min(candidates, key=self.path_duration_s)

    def path_duration_s(self, path: list[np.ndarray], start_velocity: np.ndarray | None = None,
                        start_acceleration: np.ndarray | None = None) -> float:
        """Execution time of a joint path stopping at every corner (Ruckig, this robot's
        limits; the first segment from the given motion state): an upper bound that ranks
        candidate paths (blending through the vias only shortens it). inf if unplannable."""
        total = 0.0
        try:
            legs = [leg for a, b in zip(path[:-1], path[1:]) for leg in drive_legs(a, b)]  # (as executed)
            for k, (a, b) in enumerate(legs):
                v, acc = (start_velocity, start_acceleration) if k == 0 else (None, None)
                total += ruckig_plan(self.limits, a, b, v, acc).duration_s
        except PlanningError:
            return float("inf")
        return total
