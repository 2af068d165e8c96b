"""The pick executor: TIAGo in a :class:`sim.scene.TableScene`, its planner and its hand.

Everything the robot uses comes from its own camera (:func:`control.perception.estimate_cups`);
ground truth is only read to report errors and to judge success. :class:`PickExecutor` holds
the robot's parts -- kinematics, motion limits, the collision model of what it perceived
(:mod:`control.checker`), the grasp search (:mod:`control.grasp_search`), the reach paths
(:mod:`control.reach`) with their via experience (:mod:`control.via_library`), the hand
(:mod:`control.hand`) -- and :meth:`PickExecutor.run` executes one pick to the end through
:class:`control.session.PickSession`, the same state machine (and safety monitor) every
tele-operation episode runs: perceive, plan, reach, approach, close the hand, lift, hold.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pybullet as p

from control.base_placement import BasePlacementConfig
from control.checker import ClearanceChecker
from control.config import ExecutorConfig
from control.grasp_search import GraspSearch
from control.grasps import GraspConfig
from control.hand import Hand
from control.hooks import PlanningHooks, PlanRecord
from control.kinematics import ARM_JOINT_NAMES, TiagoKinematics
from control.motion import CONTROL_DT_S, MotionLimits
from control.perception import CupEstimate, estimate_cups, estimation_errors
from control.pick_plan import PickPlan
from control.reach import ReachPlanner
from control.session import PickSession
from control.via_library import ViaLibrary


class PickExecutor:
    """Plans and executes picks on a reset :class:`sim.scene.TableScene`.

    ``library``: the via experience its reach planner starts from (default: a fresh copy of the
    shipped one, so no executor inherits another's). ``hooks``: observers of its planning work."""

    def __init__(self, scene, kin: TiagoKinematics | None = None, config: ExecutorConfig | None = None,
                 grasp_config: GraspConfig | None = None, base_config: BasePlacementConfig | None = None,
                 library: ViaLibrary | None = None, hooks: PlanningHooks | None = None):
        self.scene, self.robot, self.client = scene, scene.robot, scene.client
        self.kin = kin or TiagoKinematics()
        self.cfg = config or ExecutorConfig()
        self.grasp_cfg = grasp_config or GraspConfig()
        self.base_cfg = base_config or BasePlacementConfig(table_front_x_m=scene.config.table_front_x_m)
        self.limits = MotionLimits.from_kinematics(self.kin, self.cfg.motion.velocity_margin, self.cfg.motion.acceleration_margin)
        self.hooks = hooks or PlanningHooks()
        if hooks is not None:
            self.kin.solve_observers = hooks.ik_solves
        self.library = library if library is not None else ViaLibrary.shipped(self.cfg.reach.via_library_size)
        self.reach = ReachPlanner(self.kin, self.limits, self.cfg, self.library)
        self.grasps = GraspSearch(self.kin, self.cfg, self.grasp_cfg, self.base_cfg, self.reach)
        self.hand = Hand(scene, self.cfg.hand)
        self._checker: ClearanceChecker | None = None
        self._checker_estimates = None

    @property
    def stats(self) -> dict:
        """Counts of the planner's work: IK calls and the kinds of reach path found."""
        return {"ik_calls": self.grasps.ik_calls, **self.reach.stats}

    # ------------------------------------------------------------------ state
    def experience(self) -> tuple[list[list[np.ndarray]], list[np.ndarray]]:
        """A copy of what the next plan starts from besides the scene: the remembered via chains
        and the IK seeds (the last grasp posture); :meth:`restore_experience` puts it back."""
        return self.library.snapshot(), [d.copy() for d in self.grasps.seed_cache]

    def restore_experience(self, experience: tuple[list[list[np.ndarray]], list[np.ndarray]]) -> None:
        self.library.restore(experience[0])
        self.grasps.seed_cache = [d.copy() for d in experience[1]]

    def current_dofs(self) -> np.ndarray:
        q = self.robot.joint_positions(ARM_JOINT_NAMES)
        return self.kin.dofs_from_dict(q, self.robot.base_xy_yaw)

    def apply(self, pos: np.ndarray, vel: np.ndarray, fingers: dict[str, float]) -> None:
        """One tick's references: the base set kinematically, torso, arm and fingers to their motors."""
        self.robot.set_base_pose(float(pos[0]), float(pos[1]), float(pos[2]))
        names = list(ARM_JOINT_NAMES)
        targets = {n: float(v) for n, v in zip(names, pos[3:])}
        vels = {n: float(v) for n, v in zip(names, vel[3:])}
        targets.update(fingers)
        vels.update({n: 0.0 for n in fingers})
        self.robot.set_joint_targets(targets, vels)

    # ------------------------------------------------------------------ planning
    def checker_for(self, estimates: list[CupEstimate | None]) -> ClearanceChecker:
        """The collision model of these perceived cups (built once, reused by every re-plan)."""
        if self._checker is None or self._checker_estimates is not estimates:
            if self._checker is not None:
                self._checker.close()
            seen = [e for e in estimates if e is not None]
            table_z = float(np.median([e.table_z_m for e in seen])) if seen else self.scene.config.table_height_m
            self._checker = ClearanceChecker(self.scene.config.table_front_x_m, self.scene.config.table_size_m,
                                             table_z, estimates, target=None)
            self._checker.query_observers = self.hooks.clearance_queries
            self._checker_estimates = estimates
        return self._checker

    def reach_checker(self, estimates: list[CupEstimate | None], cup_index: int) -> ClearanceChecker:
        """The collision model set up for reaching cup ``cup_index``: keep
        ``ClearanceConfig.reach_m`` from everything, but only ``target_m`` from the target."""
        checker = self.checker_for(estimates)
        checker.set_target(cup_index)
        checker.target_slack_m = max(0.0, self.cfg.clearance.reach_m - self.cfg.clearance.target_m)
        return checker

    def plan_pick(self, est: CupEstimate | None, affordance: str, start_dofs: np.ndarray, cup_index: int,
                  estimates: list[CupEstimate | None], start_velocity: np.ndarray | None = None,
                  start_acceleration: np.ndarray | None = None, **options) -> PickPlan:
        """:meth:`control.grasp_search.GraspSearch.plan_pick` with this robot's collision model
        (``options``: its keyword arguments); reported to ``hooks.plans``."""
        checker = self.reach_checker(estimates, cup_index)
        work0 = self._work(checker)
        plan = self.grasps.plan_pick(est, affordance, start_dofs, cup_index, estimates, checker,
                                     start_velocity, start_acceleration, **options)
        self._report("plan", plan, cup_index, affordance, start_velocity, checker, work0)
        return plan

    def polish_reach(self, plan: PickPlan, estimates: list[CupEstimate | None], start, velocity=None,
                     acceleration=None) -> PickPlan:
        """:meth:`control.reach.ReachPlanner.polish` of a plan made with ``polish_reach=False``."""
        checker = self.reach_checker(estimates, plan.cup_index)
        work0 = self._work(checker)
        self.reach.polish(plan, checker, start, velocity, acceleration)
        self._report("polish", plan, plan.cup_index, plan.affordance, velocity, checker, work0)
        return plan

    def work_s(self, estimates: list[CupEstimate | None]) -> float:
        """This executor's planning work so far, work-counted (``PlanningBudget``: collision queries
        x ``query_cost_s`` + IK iterations x ``ik_iteration_cost_s``), as its plans' limit counts it."""
        b = self.cfg.budget
        return self.checker_for(estimates).n_queries * b.query_cost_s + self.kin.n_iterations * b.ik_iteration_cost_s

    def _work(self, checker: ClearanceChecker) -> tuple:
        return checker.n_queries, self.kin.n_iterations, self.grasps.ik_calls, time.perf_counter()

    def _report(self, stage, plan, cup, affordance, velocity, checker, work0) -> None:
        if not self.hooks.plans:
            return
        q0, it0, calls0, t0 = work0
        still = velocity is None or not np.any(np.abs(np.asarray(velocity, float)) > 1e-9)
        self.hooks.plan_done(PlanRecord(stage, int(cup), affordance, bool(still), bool(plan.success),
                                        "planned" if plan.success else plan.message, self.grasps.ik_calls - calls0,
                                        self.kin.n_iterations - it0, checker.n_queries - q0,
                                        time.perf_counter() - t0, id(plan)))

    def plan_regrasp(self, plan: PickPlan, estimates: list[CupEstimate | None], cup_body: int) -> PickPlan | None:
        """After a wrap-grasp closed without a finger on the body: a new grasp from the old
        pre-grasp, for a handle placed where the fingers felt it (touch, not ground truth).
        Approaches within ``RegraspConfig.exclude_rad`` of the failed one are not tried again, nor
        wraps with the felt handle in the fingers' way; with no other wrap reachable, the felt
        handle is hooked instead (``RegraspConfig.hook_felt_handle``)."""
        est = estimates[plan.cup_index]
        if est is None:
            return None
        pts = self.hand.felt_handle_points(cup_body)
        hinted = est
        if pts:
            c = np.mean(np.asarray(pts, float), axis=0)
            d = c[:2] - est.position_m[:2]
            if np.linalg.norm(d) > 1e-3:
                u = d / np.linalg.norm(d)
                # the touched point lies on the handle's tube, maybe where the arc meets the wall:
                # the outer bar is taken at least RegraspConfig.felt_handle_min_reach_m out from the perceived wall
                reach = max(float(np.linalg.norm(d)), est.radius_m + self.cfg.regrasp.felt_handle_min_reach_m)
                centre = np.array([*(est.position_m[:2] + reach * u), c[2]])
                hinted = dataclasses.replace(est, has_handle=True, handle_yaw_rad=float(np.arctan2(d[1], d[0])),
                                             handle_center_m=centre)
        new_estimates = [hinted if e is est else e for e in estimates]
        felt = hinted is not est
        new = self.plan_pick(hinted, "wrap", plan.dofs_pregrasp, plan.cup_index, new_estimates,
                             exclude_approach=[plan.grasp.approach_dir], skip_handle_in_the_way=felt)
        if not new.success and felt and self.cfg.regrasp.hook_felt_handle:
            new = self.plan_pick(hinted, "handle", plan.dofs_pregrasp, plan.cup_index, new_estimates)
        return new if new.success else None

    # ------------------------------------------------------------------ one pick to the end
    def run(self, cup_index: int, affordance: str, retarget_at_s: float | None = None,
            retarget_cup: int | None = None, frame_callback=None, frame_every: int = 8) -> dict:
        """Pick cup ``cup_index`` by ``affordance`` (the goal known and confirmed at once), or
        with ``retarget_at_s`` / ``retarget_cup``: head for ``cup_index`` unconfirmed and
        confirm ``retarget_cup`` at that time (a re-target while moving). Returns the report."""
        sc = self.scene
        t_start = sc.t_s
        estimates = estimate_cups(sc.observe())
        report = _new_report(cup_index, affordance, estimation_errors(estimates, sc.cups))
        if not 0 <= cup_index < len(sc.cups):
            report["message"] = f"cup {cup_index} does not exist (scene has {len(sc.cups)} cups)"
            return report
        session = PickSession(self, estimates)
        t0 = time.perf_counter()
        retarget = retarget_at_s is not None and retarget_cup is not None
        ok = session.confirm(cup_index, affordance) if not retarget else session.set_goal(cup_index, affordance)
        report["ik_time_ms"] = (time.perf_counter() - t0) * 1e3
        if not ok:
            report["message"] = session.message
            return report
        report["plan"] = _plan_json(session.plan)
        report["via_configurations"] = len(session.plan.dofs_via)
        lift = _LiftWatch(sc, session)
        for tick in range(int(3 * self.cfg.max_phase_s / CONTROL_DT_S)):
            if retarget and sc.t_s - t_start >= retarget_at_s:
                retarget = False
                report.update(retargeted=True, retarget_t_s=sc.t_s - t_start, cup=retarget_cup)
                t1 = time.perf_counter()
                session.confirm(retarget_cup, affordance)
                report["retarget_plan_ms"] = (time.perf_counter() - t1) * 1e3
            phase = session.tick()
            lift.update(t_start)
            if frame_callback is not None and (tick + 1) % frame_every == 0:
                frame_callback(sc)
            if phase in ("held", "failed"):
                break
        else:
            session.message = session.message or f"pick did not finish ({session.phase})"
        if session.phase == "held":
            for _ in range(int(self.cfg.lift.hold_s / CONTROL_DT_S)):
                session.tick()
                lift.update(t_start)
        return self._finish(report, session, lift, t_start)

    def _finish(self, report: dict, session: PickSession, lift: _LiftWatch, t_start: float) -> dict:
        sc, plan = self.scene, session.plan
        safety = session.monitor.report()
        report.update(phase_reached=session.phase, safety=safety, limit_violations=safety["limit_violations"],
                      collisions=safety["collisions"], max_tracking_error_rad=safety["max_tracking_error_rad"],
                      max_torso_tracking_error_m=safety["max_torso_tracking_error_m"],
                      min_table_clearance_m=safety["min_table_clearance_m"],
                      min_other_cup_clearance_m=safety["min_other_cup_clearance_m"],
                      min_clearance_m=min(safety["min_table_clearance_m"], safety["min_other_cup_clearance_m"]),
                      grasp_helper_engaged=session.helper is not None, regrasps=session.regrasps,
                      t_lift_5cm_s=lift.t_lift_5cm_s, t_elapsed_s=sc.t_s - t_start, session=session.summary())
        us = session.traj.calculation_us
        report["plan_time_us"] = float(np.median(us)) if us else None
        report["ruckig_update_us_max"] = float(np.max(us)) if us else None
        if plan is not None:
            report["plan"] = _plan_json(plan)
            body = sc.cups[plan.cup_index].body_id if plan.cup_index < len(sc.cups) else None
            z1 = sc.cup_poses()[plan.cup_index]["position_m"][2] if body is not None else lift.z0
            touching = body is not None and len(self.hand.contacts(body)) > 0
            report["cup_lift_m"] = float(z1 - lift.z0)
            report["cup_touching_hand"] = touching
            report["finger_links_on_part"] = len(self.hand.fingers_on_part(body, plan.affordance)) if body is not None else 0
            report["grasp_used"] = plan.affordance
            ok = session.phase == "held" and (z1 - lift.z0) >= self.cfg.lift.success_m and (touching or session.helper is not None)
            report["success"] = bool(ok)
            if ok:
                report["t_complete_s"] = sc.t_s - t_start
                report["message"] = "picked"
            elif session.phase == "held":
                report["message"] = (f"cup rose {100 * (z1 - lift.z0):.1f} cm (needs {100 * self.cfg.lift.success_m:.0f} "
                                     f"cm); fingers on the {plan.affordance} part: {report['finger_links_on_part']}")
        if not report["success"] and not report["message"]:
            report["message"] = session.message
        return report


class _LiftWatch:
    """When the goal cup first stood 5 cm above its start (the scenario's completion criterion)."""

    def __init__(self, scene, session: PickSession):
        self.scene, self.session = scene, session
        self.z0_all = [c["position_m"][2] for c in scene.cup_poses()]
        self.z0 = self.z0_all[session.plan.cup_index] if session.plan.cup_index < len(self.z0_all) else 0.0
        self.t_lift_5cm_s: float | None = None

    def update(self, t_start: float) -> None:
        plan = self.session.plan
        if self.t_lift_5cm_s is not None or plan is None or plan.cup_index >= len(self.scene.cups):
            return
        body = self.scene.cups[plan.cup_index].body_id
        z = p.getBasePositionAndOrientation(body, physicsClientId=self.scene.client)[0][2]
        if z - self.z0_all[plan.cup_index] >= 0.05:
            self.t_lift_5cm_s = self.scene.t_s - t_start


def _plan_json(plan: PickPlan) -> dict:
    return plan.grasp.to_json() | {"base_xyyaw": [float(v) for v in plan.base_xyyaw]}


def _new_report(cup_index: int, affordance: str, perception: list[dict]) -> dict:
    return {"success": False, "cup": cup_index, "affordance": affordance, "t_complete_s": None,
            "max_tracking_error_rad": 0.0, "limit_violations": 0, "collisions": 0, "plan_time_us": None,
            "ruckig_update_us_max": None, "ik_time_ms": None, "t_lift_5cm_s": None, "perception": perception,
            "retargeted": False, "grasp_helper_engaged": False, "phase_reached": "plan", "message": ""}
