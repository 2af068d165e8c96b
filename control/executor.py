"""Execute a pick on :class:`sim.scene.TableScene`: perceive, plan, move, close the hand, lift.

Pipeline (everything the robot uses comes from its own camera; ground truth is only read
to report errors and to judge success):

1. **Perceive** -- :func:`control.perception.estimate_cups` on the head camera's depth and
   affordance masks.
2. **Plan** -- grasp / pre-grasp / lift hand poses for the requested affordance
   (:mod:`control.grasps`), base placement and arm IK for them
   (:func:`control.kinematics.place_base`).
3. **Reach** -- one Ruckig ``update`` loop (:class:`control.motion.OnlineTrajectory`) over the
   11 dofs (planar base, torso, arm) to the pre-grasp configuration, at 240 Hz. The base is
   moved kinematically (``Tiago.set_base_pose``) along the trajectory; torso and arm get
   the trajectory's positions and velocities as references of PyBullet's joint motors.
   A re-target (another cup) can come at any tick: the target of the same update loop is
   changed and the motion continues from the current position/velocity/acceleration.
4. **Approach** -- same loop, target = grasp configuration.
5. **Close** -- the 14 hey5 finger flexion joints are driven to their closed limit.
6. **Grasp check / helper** -- contacts between the hand and the target cup are read; only
   if closed finger links touch the right part of the right cup (the cup's handle link for
   handle-grasp, its body for wrap-grasp) *and* that contact is there, a fixed constraint
   between palm and cup (the current relative pose, no snapping; force-limited) may be
   engaged (``grasp_helper``, see docs/control.md). Without a valid contact nothing is attached.
7. **Lift** by ``lift_height_m`` and **hold**; success = the cup's bottom rose by at least
   ``lift_success_m`` and is still touching the hand at the end.

Every control tick is checked: the reference against position/velocity/acceleration/jerk
limits, the measured joint positions against the URDF limits, tracking error, and the
minimum distance (PyBullet ``getClosestPoints``) between the robot and the table and the
other cups.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pybullet as p

from control.grasps import AFFORDANCES, GraspConfig, GraspError, GraspPlan, grasp_candidates
from control.kinematics import ARM_JOINT_NAMES, BasePlacementConfig, TiagoKinematics, place_base
from control.motion import CONTROL_DT_S, MotionLimits, OnlineTrajectory, PlanningError, rrt_connect
from control.perception import CupEstimate, estimate_cups, estimation_errors

PART_LINK = {"handle": 1, "wrap": -1}  # cup multibody link of each graspable affordance


@dataclasses.dataclass
class ExecutorConfig:
    hand_close_s: float = 0.6  # ramp of the finger references from open to closed
    hand_settle_s: float = 0.3  # fingers keep squeezing before the contact check
    hold_s: float = 0.5  # held in the air after the lift
    lift_success_m: float = 0.10  # the cup's bottom must rise at least this much (hand lift 0.12)
    grasp_helper: bool = True  # contact-gated palm-cup constraint (docs/control.md)
    helper_max_force_n: float = 60.0
    min_finger_contacts: int = 1  # distinct finger links on the right part
    clearance_query_m: float = 0.10  # getClosestPoints search radius
    clearance_every: int = 1  # ticks between clearance queries (1 = every tick)
    max_phase_s: float = 30.0
    joint_limit_tol_rad: float = 1e-3  # measured joints may overshoot a limit by this much
    min_plan_clearance_m: float = 0.015  # approach / lift segments vs known obstacles (target cup ignored)
    min_reach_clearance_m: float = 0.025  # reach path (start -> pre-grasp): long, fast, tracking error ~5 mm
    target_clearance_m: float = 0.01  # reach path vs the target cup itself (the pre-grasp is next to it)
    planner_seed: int = 0
    planner_iterations: int = 1500


@dataclasses.dataclass
class PickPlan:
    success: bool
    message: str
    cup_index: int
    affordance: str
    grasp: GraspPlan | None = None
    base_xyyaw: np.ndarray | None = None
    dofs_pregrasp: np.ndarray | None = None
    dofs_grasp: np.ndarray | None = None
    dofs_lift: np.ndarray | None = None
    ik_iterations: list[int] = dataclasses.field(default_factory=list)
    dofs_via: list[np.ndarray] = dataclasses.field(default_factory=list)  # before the pre-grasp

    def reach_targets(self) -> list[np.ndarray]:
        return [*self.dofs_via, self.dofs_pregrasp]


class ClearanceChecker:
    """Collision model of what the robot knows, for checking planned joint paths.

    A second headless PyBullet client holds TIAGo (same simulation URDF), the table (the
    map: front edge, size and legs from the scene config, top height as perceived; the floor is
    queried only for links above the base) and, per
    *perceived* cup, a cylinder (radius + 5 mm) and a box for the handle (a ring of boxes
    when no handle was seen). The target cup is an obstacle for the reach, and ignored for
    the approach and lift segments. Straight joint-space segments are sampled; the executor
    searches a chain of them (RRT-Connect) when the direct one comes closer than
    ``min_plan_clearance_m``.
    """

    def __init__(self, table_front_x_m: float, table_size_m, table_top_z_m: float,
                 cups: list[CupEstimate | None], target: int | None):
        from sim.robot import Tiago  # the same loader as the simulation

        self.client = p.connect(p.DIRECT)
        self.robot = Tiago(self.client)
        depth, width = table_size_m
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[depth / 2, width / 2, 0.02],
                                     physicsClientId=self.client)
        cx = table_front_x_m + depth / 2
        self.table = p.createMultiBody(0, col, -1, [cx, 0, table_top_z_m - 0.02], physicsClientId=self.client)
        self.obstacles = [self.table]
        # the table's legs (same layout as sim.scene) and the floor
        leg_h = (table_top_z_m - 0.04) / 2
        for sx in (-1, 1):
            for sy in (-1, 1):
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.02, 0.02, leg_h], physicsClientId=self.client)
                self.obstacles.append(p.createMultiBody(
                    0, col, -1, [cx + sx * (depth / 2 - 0.04), sy * (width / 2 - 0.04), leg_h],
                    physicsClientId=self.client))
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[3.0, 3.0, 0.01], physicsClientId=self.client)
        self.floor = p.createMultiBody(0, col, -1, [0, 0, -0.01], physicsClientId=self.client)
        self.target_slack_m = 0.0
        self.target_bodies: list[int] = []  # the target cup's shapes (ignored near the grasp)
        for est in cups:
            if est is None:
                continue
            first = len(self.obstacles)
            h = est.height_m
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=est.radius_m + 0.005, height=h,
                                         physicsClientId=self.client)
            self.obstacles.append(p.createMultiBody(0, col, -1, [*est.position_m[:2], est.position_m[2] + h / 2],
                                                    physicsClientId=self.client))
            # the handle: a box from the wall to the perceived outer arc (a ring of boxes
            # around the body when no handle was seen, since it may hide behind the cup)
            yaws = [est.handle_yaw_rad] if est.has_handle else list(np.linspace(-np.pi, np.pi, 8, endpoint=False))
            for yaw in yaws:
                reach = 0.035
                u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
                c = est.position_m + u * (est.radius_m + reach / 2) + np.array([0, 0, 0.55 * h])
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[reach / 2, 0.012, 0.035],
                                             physicsClientId=self.client)
                self.obstacles.append(p.createMultiBody(0, col, -1, c.tolist(), p.getQuaternionFromEuler([0, 0, yaw]),
                                                        physicsClientId=self.client))
            if est.index == target:
                self.target_bodies = self.obstacles[first:]
        self.joint_ids = [self.robot.joint_index[n] for n in ARM_JOINT_NAMES]
        self.arm_links = {j for n, j in self.robot.link_index.items() if n.startswith(("arm_", "hand_", "wrist_"))}

    def set_dofs(self, dofs: np.ndarray) -> None:
        self.robot.set_base_pose(float(dofs[0]), float(dofs[1]), float(dofs[2]))
        # one call for all joints: resetJointState per joint costs ~0.1 ms each on this model
        p.resetJointStatesMultiDof(self.robot.body_id, self.joint_ids, [[float(v)] for v in dofs[3:]],
                                   physicsClientId=self.client)

    def clearance(self, dofs: np.ndarray, query_m: float = 0.1, with_target: bool = True) -> float:
        """Smallest robot-obstacle distance; distances to the target cup count ``target_slack_m``
        more (the hand must come close to the cup it is about to grasp)."""
        self.set_dofs(dofs)
        best = query_m
        for b in self.obstacles:
            is_target = b in self.target_bodies
            if is_target and not with_target:
                continue
            slack = self.target_slack_m if is_target else 0.0
            for q in p.getClosestPoints(self.robot.body_id, b, query_m, physicsClientId=self.client):
                best = min(best, q[8] + slack)
        # the floor: only the arm and hand count (the base stands on it)
        for q in p.getClosestPoints(self.robot.body_id, self.floor, query_m, physicsClientId=self.client):
            if q[3] in self.arm_links:
                best = min(best, q[8])
        return float(best)

    def segment_clearance(self, d0: np.ndarray, d1: np.ndarray, n: int = 24) -> float:
        return min(self.clearance(d0 + (d1 - d0) * s) for s in np.linspace(0.0, 1.0, n))

    def segment_free(self, d0: np.ndarray, d1: np.ndarray, min_clearance_m: float,
                     resolution: float = 0.06, with_target: bool = True) -> bool:
        """True if every sample (at most ``resolution`` rad / m apart) clears the obstacles."""
        n = max(2, int(np.ceil(np.max(np.abs(d1 - d0)) / resolution)) + 1)
        for s in np.linspace(0.0, 1.0, n):
            if self.clearance(d0 + (d1 - d0) * s, query_m=min_clearance_m + 0.01, with_target=with_target) < min_clearance_m:
                return False
        return True

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)


class PickExecutor:
    """Plans and executes picks on a reset :class:`sim.scene.TableScene`."""

    def __init__(self, scene, kin: TiagoKinematics | None = None, config: ExecutorConfig | None = None,
                 grasp_config: GraspConfig | None = None, base_config: BasePlacementConfig | None = None):
        self.scene = scene
        self.robot = scene.robot
        self.client = scene.client
        self.kin = kin or TiagoKinematics()
        self.cfg = config or ExecutorConfig()
        self.grasp_cfg = grasp_config or GraspConfig()
        self.base_cfg = base_config or BasePlacementConfig(table_front_x_m=scene.config.table_front_x_m)
        self.limits = MotionLimits.from_kinematics(self.kin)
        r = self.robot
        self.finger_names = list(r.hand_joint_names)
        self.finger_closed = {n: r.joint_limits[n][1] for n in self.finger_names}
        self.finger_open = {n: max(r.joint_limits[n][0], 0.0) for n in self.finger_names}
        self.hand_links = {j for name, j in r.link_index.items() if name.startswith("hand_")}
        self.finger_links = {r.link_index[n.replace("_joint", "_link")] for n in self.finger_names}
        self.palm_link = r.link_index["hand_palm_link"]

    # ------------------------------------------------------------------ state
    def current_dofs(self) -> np.ndarray:
        q = self.robot.joint_positions(ARM_JOINT_NAMES)
        return self.kin.dofs_from_dict(q, self.robot.base_xy_yaw)

    # ------------------------------------------------------------------ planning
    def plan_pick(self, est: CupEstimate | None, affordance: str, start_dofs: np.ndarray,
                  cup_index: int, estimates: list[CupEstimate | None]) -> PickPlan:
        """Grasp, base placement, IK and a collision-checked joint path for one cup."""
        if affordance not in AFFORDANCES:
            return PickPlan(False, f"affordance must be one of {AFFORDANCES}", cup_index, affordance)
        if est is None:
            return PickPlan(False, f"cup {cup_index} not perceived (no wrap-grasp pixels)", cup_index, affordance)
        try:
            cands = grasp_candidates(est, affordance, start_dofs[:2], self.grasp_cfg, others=estimates)
        except GraspError as exc:
            return PickPlan(False, str(exc), cup_index, affordance)
        m = self.cfg.min_plan_clearance_m
        checker = ClearanceChecker(self.scene.config.table_front_x_m, self.scene.config.table_size_m,
                                   est.table_z_m, estimates, target=cup_index)
        # reach: keep min_reach_clearance_m from everything, but only target_clearance_m from the target
        checker.target_slack_m = max(0.0, self.cfg.min_reach_clearance_m - self.cfg.target_clearance_m)
        start = np.asarray(start_dofs, float)

        def accept(sols) -> bool:
            d_grasp, d_pre, d_lift = sols
            return (checker.clearance(d_pre) >= self.cfg.min_reach_clearance_m
                    and checker.segment_free(d_pre, d_grasp, m, with_target=False)
                    and checker.segment_free(d_grasp, d_lift, m, with_target=False))

        msg = ""
        try:
            for g in cands:
                rp = place_base(self.kin, [g.grasp_pose, g.pregrasp_pose, g.lift_pose], self.base_cfg,
                                start_xyyaw=start[:3], accept=accept)
                if not rp.success:
                    msg = rp.message
                    continue
                d_grasp, d_pre, d_lift = (d.copy() for d in rp.dofs)
                # keep the yaw targets on the branch of the current yaw
                for d in (d_grasp, d_pre, d_lift):
                    d[2] = start[2] + np.arctan2(np.sin(d[2] - start[2]), np.cos(d[2] - start[2]))
                via = self._via_path(checker, g, start, d_pre, self.cfg.min_reach_clearance_m)
                if via is None:
                    msg = "no collision-free joint path to the pre-grasp found (RRT-Connect)"
                    continue
                return PickPlan(True, "planned", cup_index, affordance, g, rp.base_xyyaw, d_pre, d_grasp, d_lift,
                                [r.iterations for r in rp.ik], dofs_via=via)
        finally:
            checker.close()
        return PickPlan(False, f"no reachable, collision-free {affordance} grasp for cup {cup_index}: {msg}",
                        cup_index, affordance)

    def _via_path(self, checker: ClearanceChecker, g: GraspPlan, start: np.ndarray, d_pre: np.ndarray,
                  m: float) -> list[np.ndarray] | None:
        """Intermediate configurations so that every straight joint segment start -> ... ->
        pre-grasp clears the known obstacles by ``m`` (RRT-Connect + shortcutting, seeded for
        reproducibility); ``[]`` when the direct segment is already clear."""
        lo, hi = self.kin.lower.copy(), self.kin.upper.copy()
        lo[:3] = np.minimum(start[:3], d_pre[:3]) - 0.05
        hi[:3] = np.maximum(start[:3], d_pre[:3]) + 0.05

        def planner(resolution: float):
            def free(a, b):
                return checker.segment_free(a, b, m, resolution=resolution)

            return rrt_connect(start, d_pre, free, lo, hi, np.random.default_rng(self.cfg.planner_seed),
                               max_iterations=self.cfg.planner_iterations, step=0.5)

        def fine_ok(path) -> bool:  # every segment re-checked with samples <= 0.015 rad apart
            return all(checker.segment_free(a, b, m, resolution=0.015) for a, b in zip(path[:-1], path[1:]))

        path = planner(0.06)
        if path is not None and not fine_ok(path):
            path = planner(0.02)
            if path is not None and not fine_ok(path):
                path = None
        return None if path is None else [np.asarray(d) for d in path[1:-1]]

    # ------------------------------------------------------------------ helpers
    def _apply(self, pos: np.ndarray, vel: np.ndarray, fingers: dict[str, float]) -> None:
        self.robot.set_base_pose(float(pos[0]), float(pos[1]), float(pos[2]))
        names = list(ARM_JOINT_NAMES)
        targets = {n: float(v) for n, v in zip(names, pos[3:])}
        vels = {n: float(v) for n, v in zip(names, vel[3:])}
        targets.update(fingers)
        vels.update({n: 0.0 for n in fingers})
        self.robot.set_joint_targets(targets, vels)

    def _min_distance(self, body: int, links: set[int] | None = None) -> float:
        pts = p.getClosestPoints(self.robot.body_id, body, self.cfg.clearance_query_m, physicsClientId=self.client)
        d = [q[8] for q in pts if links is None or q[3] in links]
        return float(min(d)) if d else float(self.cfg.clearance_query_m)

    def _hand_contacts(self, cup_body: int) -> list[tuple[int, int]]:
        """(robot link, cup link) of every contact between the hand and ``cup_body``."""
        pts = p.getContactPoints(self.robot.body_id, cup_body, physicsClientId=self.client)
        return [(q[3], q[4]) for q in pts if q[3] in self.hand_links]

    # ------------------------------------------------------------------ execution
    def run(self, cup_index: int, affordance: str, retarget_at_s: float | None = None,
            retarget_cup: int | None = None, frame_callback=None, frame_every: int = 8) -> dict:
        sc, cfg, kin = self.scene, self.cfg, self.kin
        t_start = sc.t_s
        obs = sc.observe()
        estimates = estimate_cups(obs)
        perception = estimation_errors(estimates, sc.cups)
        report = {
            "success": False, "cup": cup_index, "affordance": affordance,
            "t_complete_s": None, "max_tracking_error_rad": 0.0, "max_torso_tracking_error_m": 0.0,
            "limit_violations": 0, "min_clearance_m": float(cfg.clearance_query_m),
            "min_table_clearance_m": float(cfg.clearance_query_m),
            "min_other_cup_clearance_m": float(cfg.clearance_query_m),
            "plan_time_us": None, "ruckig_update_us_max": None, "ik_time_ms": None,
            "perception": perception, "retargeted": False, "grasp_helper_engaged": False,
            "phase_reached": "plan", "message": "",
        }
        if not 0 <= cup_index < len(sc.cups):
            report["message"] = f"cup {cup_index} does not exist (scene has {len(sc.cups)} cups)"
            return report
        start = self.current_dofs()
        t0 = time.perf_counter()
        plan = self.plan_pick(estimates[cup_index], affordance, start, cup_index, estimates)
        report["ik_time_ms"] = (time.perf_counter() - t0) * 1e3
        if not plan.success:
            report["message"] = plan.message
            return report
        report["plan"] = plan.grasp.to_json() | {"base_xyyaw": [float(v) for v in plan.base_xyyaw]}
        traj = OnlineTrajectory(self.limits, start)
        queue = plan.reach_targets()
        traj.set_target(queue.pop(0))
        report["via_configurations"] = len(plan.dofs_via)
        fingers = dict(self.finger_open)
        stats = {"track": 0.0, "torso": 0.0, "viol": 0, "table": np.inf, "others": np.inf, "viol_kinds": set()}
        ticks = [0]
        retarget_pending = retarget_at_s is not None and retarget_cup is not None

        def cup_bodies(target_idx: int) -> tuple[list[int], int]:
            others = [c.body_id for c in sc.cups if c.index != target_idx]
            return others + list(getattr(sc, "distractor_ids", [])), sc.cups[target_idx].body_id

        state = {"plan": plan}
        # every static body except the table top, the floor and the cups: the table's legs
        n_bodies = p.getNumBodies(physicsClientId=self.client)
        skip = {self.robot.body_id, sc.table_id, getattr(sc, "floor_id", -1)} | {c.body_id for c in sc.cups}
        skip |= set(getattr(sc, "distractor_ids", []))
        table_parts = [b for b in (p.getBodyUniqueId(i, physicsClientId=self.client) for i in range(n_bodies))
                       if b not in skip]

        def tick(sample) -> None:
            pos, vel = sample.position, sample.velocity
            self._apply(pos, vel, fingers)
            sc.step(1)
            ticks[0] += 1
            # limits of the reference, of the measured joints; tracking error
            kinds = self.limits.violations(pos, vel, sample.acceleration, sample.jerk)
            q = self.robot.joint_positions(ARM_JOINT_NAMES)
            meas = np.array([q[n] for n in ARM_JOINT_NAMES])
            tol = cfg.joint_limit_tol_rad
            meas_bad = np.flatnonzero((meas < kin.lower[3:] - tol) | (meas > kin.upper[3:] + tol))
            kinds += [f"{ARM_JOINT_NAMES[i]}:measured_position" for i in meas_bad]
            if kinds:
                stats["viol"] += 1
                stats["viol_kinds"].update(kinds)
            err = np.abs(meas - pos[3:])
            stats["torso"] = max(stats["torso"], float(err[0]))
            stats["track"] = max(stats["track"], float(err[1:].max()))
            if ticks[0] % cfg.clearance_every == 0:
                d_table = self._min_distance(sc.table_id)
                if d_table < stats["table"]:
                    stats["table"] = d_table
                    stats["table_phase"] = report["phase_reached"]
                others, _ = cup_bodies(state["plan"].cup_index)
                for b in others:
                    stats["others"] = min(stats["others"], self._min_distance(b))
                for b in table_parts:  # the table's legs
                    stats["table"] = min(stats["table"], self._min_distance(b))
            if frame_callback is not None and ticks[0] % frame_every == 0:
                frame_callback(sc)

        def run_until_finished(name: str) -> bool:
            report["phase_reached"] = name
            for _ in range(int(cfg.max_phase_s / CONTROL_DT_S)):
                s = traj.step()
                tick(s)
                if s.finished:
                    return True
            report["message"] = f"phase {name} did not finish in {cfg.max_phase_s} s"
            return False

        # reach -> approach, one Ruckig update loop; a re-target may come at any tick. During
        # the approach (hand next to the first cup) the hand first backs out to that cup's
        # pre-grasp ("backout"), then reaches for the new cup.
        phase = "reach"
        report["phase_reached"] = phase
        n_max = int(3 * cfg.max_phase_s / CONTROL_DT_S)
        for _ in range(n_max):
            if retarget_pending and sc.t_s - t_start >= retarget_at_s:
                retarget_pending = False
                report["retargeted"] = True
                report["retarget_t_s"] = sc.t_s - t_start
                ok_idx = 0 <= retarget_cup < len(estimates)
                t1 = time.perf_counter()
                new = self.plan_pick(estimates[retarget_cup] if ok_idx else None, affordance,
                                     traj.position, retarget_cup, estimates)
                report["retarget_plan_ms"] = (time.perf_counter() - t1) * 1e3
                if not new.success:
                    # stop smoothly where we are and report the failure (no wild motion)
                    report["message"] = f"re-target to cup {retarget_cup} failed: {new.message}"
                    report["retarget_failed"] = True
                    traj.set_target(np.clip(traj.position, kin.lower, kin.upper))
                    run_until_finished("stop")
                    return self._finish(report, stats, traj, t_start)
                old = state["plan"]
                state["plan"] = new
                report["cup"] = retarget_cup
                report["plan"] = new.grasp.to_json() | {"base_xyyaw": [float(v) for v in new.base_xyyaw]}
                if phase == "approach":
                    phase = "backout"
                    queue = [old.dofs_pregrasp] + new.reach_targets()
                else:
                    phase = "reach"
                    queue = new.reach_targets()
                traj.set_target(queue.pop(0))
                report["phase_reached"] = phase
            s = traj.step()
            tick(s)
            if s.finished:
                if queue:
                    traj.set_target(queue.pop(0))
                elif phase in ("reach", "backout"):
                    phase = "approach"
                    traj.set_target(state["plan"].dofs_grasp)
                else:
                    break
                report["phase_reached"] = phase
        else:
            report["message"] = "reach/approach did not finish"
            return self._finish(report, stats, traj, t_start)
        plan = state["plan"]
        target_cup = sc.cups[plan.cup_index]
        z0 = sc.cup_poses()[plan.cup_index]["position_m"][2]
        # close the hand (arm holds the grasp configuration)
        report["phase_reached"] = "close"
        n_close = max(1, int(cfg.hand_close_s / CONTROL_DT_S))
        for i in range(n_close + int(cfg.hand_settle_s / CONTROL_DT_S)):
            a = min(1.0, (i + 1) / n_close)
            fingers.update({n: (1 - a) * self.finger_open[n] + a * self.finger_closed[n] for n in self.finger_names})
            tick(traj.step())
        contacts = self._hand_contacts(target_cup.body_id)
        part = PART_LINK[plan.affordance]
        finger_on_part = {rl for rl, cl in contacts if rl in self.finger_links and cl == part}
        report["finger_links_on_part"] = len(finger_on_part)
        report["hand_contacts"] = len(contacts)
        wrong_part = {cl for _, cl in contacts if cl != part}
        report["contacts_on_other_parts"] = sorted(int(c) for c in wrong_part)
        helper = [None]

        def try_attach() -> None:
            # the helper engages only once closed finger links touch the right part of the right cup
            if not cfg.grasp_helper or helper[0] is not None:
                return
            on_part = {rl for rl, cl in self._hand_contacts(target_cup.body_id)
                       if rl in self.finger_links and cl == part}
            if len(on_part) >= cfg.min_finger_contacts:
                helper[0] = self._attach(target_cup.body_id)
                report["grasp_helper_engaged"] = True
                report["grasp_helper_t_s"] = sc.t_s - t_start
                report["finger_links_on_part"] = max(report["finger_links_on_part"], len(on_part))

        try_attach()
        # lift (the helper may still engage on the first ticks, when the hook catches) and hold
        traj.set_target(plan.dofs_lift)
        report["phase_reached"] = "lift"
        for _ in range(int(cfg.max_phase_s / CONTROL_DT_S)):
            s = traj.step()
            tick(s)
            try_attach()
            if s.finished:
                break
        else:
            report["message"] = "lift did not finish"
            return self._finish(report, stats, traj, t_start, helper[0])
        report["phase_reached"] = "hold"
        for _ in range(int(cfg.hold_s / CONTROL_DT_S)):
            tick(traj.step())
        z1 = sc.cup_poses()[plan.cup_index]["position_m"][2]
        touching = len(self._hand_contacts(target_cup.body_id)) > 0
        report["cup_lift_m"] = float(z1 - z0)
        report["cup_touching_hand"] = touching
        ok = (z1 - z0) >= cfg.lift_success_m and (touching or helper[0] is not None)
        report["success"] = bool(ok)
        if ok:
            report["t_complete_s"] = sc.t_s - t_start
            report["message"] = "picked"
        else:
            report["message"] = (f"cup rose {100 * (z1 - z0):.1f} cm (needs {100 * cfg.lift_success_m:.0f} cm); "
                                 f"fingers on the {plan.affordance} part: {len(finger_on_part)}")
        return self._finish(report, stats, traj, t_start, helper[0])

    def _attach(self, cup_body: int) -> int:
        """Fixed palm-cup constraint at their current relative pose (COM frames, as PyBullet wants)."""
        c = self.client
        ls = p.getLinkState(self.robot.body_id, self.palm_link, physicsClientId=c)
        pc, oc = ls[0], ls[1]
        cp, co = p.getBasePositionAndOrientation(cup_body, physicsClientId=c)
        ip, io = p.invertTransform(pc, oc)
        rp, ro = p.multiplyTransforms(ip, io, cp, co)
        cid = p.createConstraint(self.robot.body_id, self.palm_link, cup_body, -1, p.JOINT_FIXED, [0, 0, 0],
                                 parentFramePosition=rp, childFramePosition=[0, 0, 0],
                                 parentFrameOrientation=ro, childFrameOrientation=[0, 0, 0, 1],
                                 physicsClientId=c)
        p.changeConstraint(cid, maxForce=self.cfg.helper_max_force_n, physicsClientId=c)
        return cid

    def _finish(self, report, stats, traj, t_start, helper=None) -> dict:
        report["max_tracking_error_rad"] = float(stats["track"])
        report["max_torso_tracking_error_m"] = float(stats["torso"])
        report["limit_violations"] = int(stats["viol"])
        report["limit_violation_kinds"] = sorted(stats["viol_kinds"])
        q = self.cfg.clearance_query_m
        report["min_table_clearance_m"] = float(min(stats["table"], q))
        report["min_table_clearance_phase"] = stats.get("table_phase")
        report["min_other_cup_clearance_m"] = float(min(stats["others"], q))
        report["min_clearance_m"] = float(min(stats["table"], stats["others"], q))  # table (top, legs), other cups
        us = traj.calculation_us
        report["plan_time_us"] = float(np.median(us)) if us else None
        report["ruckig_update_us_max"] = float(np.max(us)) if us else None
        report["t_elapsed_s"] = self.scene.t_s - t_start
        return report


class PickSession:
    """A pick driven tick by tick, whose goal may change at any tick (the tele-operation loop).

    ``PickExecutor.run`` executes one pick to the end; a proactive tele-operation controller
    instead learns its goal while moving: an early estimate, later estimates, then the user's
    confirmation. This class keeps one Ruckig update loop (:class:`OnlineTrajectory`) alive
    across all of them:

    * :meth:`set_goal` (cup, affordance) plans with :meth:`PickExecutor.plan_pick` from the
      trajectory's current reference and re-targets the running motion (position, velocity
      and acceleration continuous). When the hand is already beside another cup it first
      backs out to that cup's pre-grasp. A handle-grasp that cannot be planned falls back to
      a wrap-grasp of the same cup (noted in ``fallbacks``). A failed plan keeps the current
      motion; it fails the session only for the confirmed goal.
    * :meth:`set_hedge` (probabilities per cup) moves the base and torso toward the
      probability-weighted mean of the candidate cups' pre-grasp base placements, arm kept as
      it is (a pose that serves the likely cups; used before any commit).
    * :meth:`confirm` (cup, affordance) is the user's confirmation: only from then on may the
      hand close, and only on the confirmed cup.
    * :meth:`tick` advances one 240 Hz control tick (reference to the motors, one physics step)
      and returns the phase: ``idle``, ``hedge``, ``reach``, ``approach``, ``wait`` (at the
      grasp pose, waiting for the confirmation), ``close``, ``lift``, ``held`` or ``failed``.

    The hand may move from the pre-grasp to the grasp pose before the confirmation
    (``approach_before_confirmation``); it never closes before it.
    """

    def __init__(self, executor: PickExecutor, estimates: list[CupEstimate | None],
                 approach_before_confirmation: bool = True):
        self.ex = executor
        self.estimates = estimates
        self.approach_early = approach_before_confirmation
        self.traj = OnlineTrajectory(executor.limits, executor.current_dofs())
        self.fingers = dict(executor.finger_open)
        self.phase = "idle"
        self.goal: tuple[int, str] | None = None
        self.plan: PickPlan | None = None
        self.queue: list[np.ndarray] = []
        self.confirmed = False
        self.message = ""
        self.fallbacks = 0
        self.n_plans = 0
        self.plan_wall_s = 0.0
        self.violation_ticks = 0
        self.helper: int | None = None
        self._close_ticks = 0
        self._hedge_plans: dict[int, PickPlan | None] = {}

    # ------------------------------------------------------------------ goals
    def _plan(self, cup: int, affordance: str) -> PickPlan:
        est = self.estimates[cup] if 0 <= cup < len(self.estimates) else None
        t0 = time.perf_counter()
        plan = self.ex.plan_pick(est, affordance, self.traj.position, cup, self.estimates)
        if not plan.success and affordance == "handle":
            wrap = self.ex.plan_pick(est, "wrap", self.traj.position, cup, self.estimates)
            if wrap.success:
                self.fallbacks += 1
                plan = wrap
        self.n_plans += 1
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def set_goal(self, cup: int, affordance: str) -> bool:
        """Head for (cup, affordance); True when a plan was found."""
        if self.phase in ("close", "lift", "held"):
            return False  # the hand is closing or holding: too late to change
        if self.goal == (cup, affordance) and self.plan is not None:
            return True
        plan = self._plan(cup, affordance)
        old = self.plan
        if not plan.success:
            self.message = plan.message
            if self.confirmed:
                self.phase = "failed"
            return False
        queue = plan.reach_targets()
        if old is not None and self.phase in ("approach", "wait"):
            queue = [old.dofs_pregrasp, *queue]  # back out to the old pre-grasp first
        try:
            self.traj.set_target(queue[0])
        except PlanningError as exc:  # keep the current motion
            self.message = str(exc)
            if self.confirmed:
                self.phase = "failed"
            return False
        self.goal, self.plan, self.queue = (cup, affordance), plan, queue[1:]
        self.phase = "reach"
        return True

    def set_hedge(self, probabilities: dict[int, float]) -> None:
        if self.goal is not None or self.phase not in ("idle", "hedge"):
            return
        for cup in probabilities:
            if cup not in self._hedge_plans:
                plan = self._plan(cup, "wrap")
                self._hedge_plans[cup] = plan if plan.success else None
        w = {c: p_ for c, p_ in probabilities.items() if self._hedge_plans.get(c) is not None}
        total = sum(w.values())
        if total <= 0:
            return
        target = self.traj.position.copy() if self.traj.finished else self.traj.target.copy()
        mean = sum(p_ * self._hedge_plans[c].dofs_pregrasp[:4] for c, p_ in w.items()) / total
        target[:4] = mean  # base x, y, yaw and torso; the arm stays as it is
        self.traj.set_target(np.clip(target, self.ex.kin.lower, self.ex.kin.upper))
        self.phase = "hedge"

    def confirm(self, cup: int, affordance: str) -> bool:
        """The user's confirmation: from now on the hand may close, and only on ``cup``.

        Re-targets first if the current goal is another cup or another affordance (a handle
        goal that fell back to a wrap-grasp of the same cup stays). If the confirmed cup
        cannot be planned for, the session fails: it never grasps an unconfirmed cup."""
        self.confirmed = True
        same_cup = self.goal is not None and self.goal[0] == cup and self.plan is not None
        same_grasp = same_cup and (self.goal[1] == affordance or self.plan.affordance == "wrap")
        if not same_grasp:
            if self.phase in ("close", "lift", "held"):
                self.phase, self.message = "failed", "confirmation came after the hand closed on another goal"
                return False
            if not self.set_goal(cup, affordance):  # (a failed session never closes the hand)
                self.phase = "failed"
                self.message = f"confirmed cup {cup} ({affordance}): {self.message}"
                return False
        return True

    # ------------------------------------------------------------------ control tick
    def _try_attach(self) -> None:
        """Engage the grasp helper on the cup the closed fingers touch on the planned part.

        Goals are indices of *perceived* cups, which need not be the simulator's order: the
        touched cup is found by contact (physics), the one nearest the perceived position if
        several are touched. If perception was wrong, that is the wrong cup, and the scenario's
        ground-truth check counts a wrong-cup grasp."""
        ex = self.ex
        if not ex.cfg.grasp_helper or self.helper is not None or self.plan is None:
            return
        part = PART_LINK[self.plan.affordance]
        est = self.estimates[self.plan.cup_index]
        touched = []
        for cup in ex.scene.cups:
            on_part = {rl for rl, cl in ex._hand_contacts(cup.body_id) if rl in ex.finger_links and cl == part}
            if len(on_part) >= ex.cfg.min_finger_contacts:
                touched.append((float(np.linalg.norm(cup.position_m[:2] - est.position_m[:2])), cup.body_id))
        if touched:
            self.helper = ex._attach(min(touched)[1])

    def tick(self) -> str:
        ex = self.ex
        s = self.traj.step()
        ex._apply(s.position, s.velocity, self.fingers)
        ex.scene.step(1)
        if ex.limits.violations(s.position, s.velocity, s.acceleration, s.jerk):
            self.violation_ticks += 1
        if self.phase == "reach" and s.finished:
            if self.queue:
                self.traj.set_target(self.queue.pop(0))
            elif self.confirmed or self.approach_early:
                self.traj.set_target(self.plan.dofs_grasp)
                self.phase = "approach"
        elif self.phase == "approach" and s.finished:
            self.phase = "wait"
        if self.phase == "wait" and self.confirmed:
            self.phase, self._close_ticks = "close", 0
        if self.phase == "close":
            n_close = max(1, int(ex.cfg.hand_close_s / CONTROL_DT_S))
            self._close_ticks += 1
            a = min(1.0, self._close_ticks / n_close)
            self.fingers = {n: (1 - a) * ex.finger_open[n] + a * ex.finger_closed[n] for n in ex.finger_names}
            if self._close_ticks >= n_close + int(ex.cfg.hand_settle_s / CONTROL_DT_S):
                self._try_attach()
                self.traj.set_target(self.plan.dofs_lift)
                self.phase = "lift"
        elif self.phase == "lift":
            self._try_attach()
            if s.finished:
                self.phase = "held"
        return self.phase

    def summary(self) -> dict:
        return {"phase": self.phase, "message": self.message, "plans": self.n_plans,
                "plan_wall_s": round(self.plan_wall_s, 3), "handle_to_wrap_fallbacks": self.fallbacks,
                "limit_violation_ticks": self.violation_ticks, "grasp_helper_engaged": self.helper is not None,
                "goal": list(self.goal) if self.goal else None}
