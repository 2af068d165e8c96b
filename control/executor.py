"""Execute a pick on :class:`sim.scene.TableScene`: perceive, plan, move, close the hand, lift.

Pipeline (everything the robot uses comes from its own camera; ground truth is only read
to report errors and to judge success):

1. **Perceive** -- :func:`control.perception.estimate_cups` on the head camera's depth and
   affordance masks.
2. **Plan** -- grasp / pre-grasp / lift hand poses for the requested affordance
   (:mod:`control.grasps`), base placement and arm IK for them
   (:func:`control.kinematics.place_base`; the start pose with the torso kept first), a
   collision-checked reach path (direct, a raised via, a remembered via chain, RRT-Connect).
3. **Reach** -- one Ruckig ``update`` loop (:class:`control.motion.OnlineTrajectory`) over the
   11 dofs (planar base, torso, arm) to the pre-grasp configuration, at 240 Hz. The base is
   moved kinematically (``Tiago.set_base_pose``) along the trajectory; torso and arm get
   the trajectory's positions and velocities as references of PyBullet's joint motors.
   A re-target (another cup) can come at any tick: the target of the same update loop is
   changed and the motion continues from the current position/velocity/acceleration.
4. **Approach** -- same loop, target = grasp configuration.
5. **Close** -- the 14 hey5 finger flexion joints are driven toward their closed limit, each
   finger held where it first touches the cup (guarded close). A wrap-grasp that closed
   without a finger on the body opens, backs out and tries another approach (``regrasp``).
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

import collections
import dataclasses
import time

import coal
import numpy as np
import pinocchio as pin
import pybullet as p

from control.experience import shipped_experience
from control.grasps import AFFORDANCES, GraspConfig, GraspError, GraspPlan, grasp_candidates, handle_in_the_way
from control.kinematics import (
    ARM_JOINT_NAMES,
    DOF_NAMES,
    HAND_FRAME,
    INVERTED_HAND_READY_POSTURES,
    READY_POSTURES,
    BasePlacementConfig,
    TiagoKinematics,
    base_candidates,
    place_base,
)
from control.motion import (
    CONTROL_DT_S,
    MotionLimits,
    OnlineTrajectory,
    PlanningError,
    blend_due,
    greedy_shortcut,
    min_duration_s,
    rrt_connect,
    straighten_dof,
    straighten_dofs,
)
from control.motion import plan as ruckig_plan
from control.perception import CupEstimate, estimate_cups, estimation_errors
from control.plan_ahead import PlanAhead

MAX_REMEMBERED_ANSWERS = 200_000  # clearance answers a checker keeps (~60 MB at most; an episode asks < 100k)
# How far the hand's collision elements can lie from where a grasp pose puts them once the IK has
# solved for it: the IK stops within 0.1 mm and 1e-3 rad, and the elements lie within 0.18 m of
# the hand frame (0.28 mm); a hand that comes closer than the clearance minus this to an obstacle
# at the exact grasp pose comes closer than the clearance at the solved one.
HAND_POSE_TOLERANCE_M = 0.001
TORSO_DOF = DOF_NAMES.index("torso_lift_joint")  # in the 11 planned dofs (x, y, yaw, torso, 7 arm joints)
PART_LINK = {"handle": 1, "wrap": -1}  # cup multibody link of each graspable affordance
# Via chains of RRT-Connect paths: the package's shipped experience (control.experience,
# found in scenes never used for evaluation), then the chains of this process's own RRT paths
# (most recent first). A plan tries them (re-checked against its own obstacles) before
# searching anew. Experience only changes which valid path is found first and how fast:
# every path that is used is collision-checked for the current scene.
_VIA_LIBRARY: list[list[np.ndarray]] = shipped_experience()


def via_library_snapshot() -> list[list[np.ndarray]]:
    """A copy of the remembered via chains (restore it to give several runs the same experience)."""
    return [[v.copy() for v in chain] for chain in _VIA_LIBRARY]


def restore_via_library(snapshot: list[list[np.ndarray]]) -> None:
    _VIA_LIBRARY[:] = [[v.copy() for v in chain] for chain in snapshot]


@dataclasses.dataclass
class ExecutorConfig:
    hand_close_s: float = 0.45  # ramp of the finger references from open to closed
    hand_settle_s: float = 0.1  # fingers keep squeezing before the contact check
    hold_s: float = 0.5  # held in the air after the lift
    lift_success_m: float = 0.10  # the cup's bottom must rise at least this much (hand lift 0.12)
    grasp_helper: bool = True  # contact-gated palm-cup constraint (docs/control.md)
    helper_max_force_n: float = 60.0
    max_regrasps: int = 1  # wrap closed without a finger on the body: open, back out, another approach
    hand_open_s: float = 0.3
    regrasp_exclude_rad: float = 0.35  # approaches this close to a failed one are not retried
    # a wrap whose fingers met the handle and has no other reachable wrap hooks that felt handle
    # (seed 300 trial 3: a hidden handle straight behind the cup, the only reachable wraps close on it)
    regrasp_hook_felt_handle: bool = True
    felt_handle_min_reach_m: float = 0.02  # a felt handle's bar at least this far out from the wall (mugs: 2.2-3.2 cm)
    finger_squeeze_rad: float = 0.03  # a finger that touches the cup is held this far past where it is
    # a held finger whose contact is gone this long closes on (the part slipped off it: seed 300
    # trial 6's hook lost the handle when the ring finger pushed the body, and lifted nothing)
    finger_reclose_after_s: float = 0.05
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
    # a pick plan gives up after this much planning work (as MoveIt's allowed_planning_time; a
    # hopeless search took up to 175 s), counted in seconds of this 2-core machine's cost per
    # collision query and per IK iteration (least squares over 24 pickup plans: 0.29 ms and
    # 0.13 ms, residual <= 0.8 s) rather than in wall time: the same scene then plans the same
    # on any machine and under any load (with a wall-clock limit, trials whose search needs
    # 11-15 s passed or failed with the load)
    max_plan_work_s: float = 15.0
    plan_query_cost_s: float = 0.29e-3
    plan_ik_iteration_cost_s: float = 0.13e-3
    max_plan_wall_s: float = 120.0  # safety net only (a very slow machine): far above max_plan_work_s here
    grid_seeds: int = 4  # IK seeds per grid base (the last grasp posture, then the ready postures)
    handle_grid_bases: int = 20  # base placements tried for a handle-grasp (nearest first)
    handle_torso_free_bases: int = 10  # of those, tried again with the torso free (after all with it kept)
    # a handle hook whose forearm (hand -x) points more than ~117 deg away from the base is not
    # tried there (the wrist would come from beyond the cup; planned hooks measured >= -0.24)
    handle_min_forearm_cos: float = -0.45
    # the same for a wrap: over 4 crowded 3-cup scenes (seeds 200/300/500, 1750 grasp x base
    # pairs each) no wrap with the forearm below -0.36 had an IK solution, and skipping those
    # below -0.45 saves ~1/3 of the IK time of a wrap search that fails (4.5-6.4 of ~15 s)
    wrap_min_forearm_cos: float = -0.45
    # handle hooks turned further than this about the vertical are tried only after every
    # placement failed for the others (tried among them, a 1.2 rad hook won for seed 1000 and
    # closed on the body, where a less turned hook from a farther placement picks the cup)
    handle_late_yaw_offset_rad: float = 1.0
    preferred_grid_bases: int = 6  # base grid size for the preferred grasps before the others are tried
    keep_torso: bool = True  # try torso-fixed reaches first (the torso lifts at only 0.07 m/s)
    max_reach_m: float = 1.04  # base centre -> grasp point, horizontal (sampled FK maximum)
    via_raise_m: tuple[float, ...] = (0.10, 0.18)  # raised pre-grasps tried as the one via configuration
    via_library_size: int = 24  # RRT via chains remembered for later plans
    # a remembered chain whose stop-at-every-corner execution takes this much longer than the
    # straight segment is raced against a fresh RRT-Connect path (the faster one is used):
    # three held-out trials' best chains took 6-7 s where a new search found 2-4 s
    library_rrt_extra_s: float = 3.0
    # ... and a wrap plan whose reach is still that slow is kept while this many further grasp
    # candidates / placements are tried for a faster one (two of those trials: 6-7 s -> 2-3 s).
    # Not for handle hooks: whether a hook holds depends on its exact pose, and the first
    # candidate is the one the order prefers (bench seed 1016: a faster later hook caught nothing)
    slow_reach_more_candidates: int = 3
    rrt_resolution: float = 0.1  # RRT tree edges sampled this coarsely; the final path is re-checked finely
    blend_rad: float = 0.5  # pass via configurations without stopping (checked by a preview, else 0)
    blend_check_every: int = 3  # preview ticks between clearance checks where the path leaves the segments
    # after a reach path is found (any source): each dof that travels more than its start->goal
    # distance -- a remembered chain keeps the detours of the scene it was found in (seed 100
    # trial 3: the wrist went 2.1 rad up and 2 rad down again) -- is moved toward its monotone
    # profile (fully, half, a quarter of the way), the base as one group, one at a time, while
    # every segment stays clear and the (unchecked) preview of the blended execution gets
    # shorter; at most this many clearance queries (0: off). The faster of the two previewed
    # reaches is used. Held-out rest plans (benchmarks.bench_reach): 3.07 -> 2.63 s mean (2.60 s
    # with the finer blend_fractions below).
    straighten_max_queries: int = 400
    straighten_fractions: tuple[float, ...] = (1.0, 0.5, 0.25)
    straighten_min_excess: float = 0.05  # rad / m a dof travels beyond |goal - start| to be tried
    straighten_passes: int = 2  # rounds over the dofs (another only after one that changed something)
    straighten_preview_dt_s: float = 1.0 / 60.0  # the unchecked previews that rank candidates step this coarsely

    # of blend_rad: the blends a via is tried with, largest first (then 0): 0.5, 0.35, 0.3, 0.225,
    # 0.15 rad. Was (1, 0.6, 0.3): a corner that failed 0.3 rad was cut to 0.15 where 0.225
    # passes (the old steps are kept: with only 0.5/0.35/0.225/0.1, two held-out reaches got
    # 0.03-0.05 s slower)
    blend_fractions: tuple[float, ...] = (1.0, 0.7, 0.6, 0.45, 0.3)

    @property
    def blend_candidates_rad(self) -> tuple[float, ...]:
        """Blends a previewed reach tries, largest first (then 0: stop at every via)."""
        return tuple(f * self.blend_rad for f in self.blend_fractions)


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
    # per via: its target is switched to the next one this far (max-abs, rad/m) before reaching it
    blend_rad: tuple[float, ...] = ()

    def reach_targets(self) -> list[np.ndarray]:
        return [*self.dofs_via, self.dofs_pregrasp]


class ClearanceChecker:
    """Collision model of what the robot knows, for checking planned joint paths.

    Robot-obstacle distances are computed with Coal (Pinocchio's collision library) on a
    Pinocchio model of the same simulation URDF as the PyBullet robot: every collision
    element of TIAGo (meshes as their convex hulls, as PyBullet loads them, primitives as they
    are; head, fingers and wheels locked in the PyBullet robot's load posture) against the
    obstacles: the table (the map: front edge, size and legs from the scene config, top height
    as perceived), the floor (counted only for the arm and hand: the base stands on it) and,
    per *perceived* cup, a cylinder (radius + 5 mm) and a box for the handle (a ring of boxes
    when no handle was seen). The target cup (``target``, settable per query) is an obstacle
    for the reach (with ``target_slack_m``) and ignored for the approach and lift segments.

    A query bounds every robot-element / obstacle pair from below by the signed distance of
    the element's bounding sphere to the obstacle's bounding box (one NumPy pass) and asks
    Coal only for the pairs that can still beat the best distance so far, nearest bound first
    (~1.7 exact distances per query on the pickup scenes): the answer is the same minimum an
    exhaustive search gives, in ~1/3 of the time the PyBullet checker took per query. PyBullet's
    URDF convex hulls carry a 1 mm collision margin; it is subtracted here, so distances agree
    with PyBullet's to 0.5 mm (p99; ``tests/control/test_planning.py`` checks it). Straight
    joint-space segments are sampled coarse-to-fine (midpoints first), so a blocked segment is
    usually rejected after a few samples.
    """

    # PyBullet's collision margin around URDF mesh (convex hull) shapes
    MESH_MARGIN_M = 0.001

    def __init__(self, table_front_x_m: float, table_size_m, table_top_z_m: float,
                 cups: list[CupEstimate | None], target: int | None):
        self._build_robot()
        obstacles: list[tuple[coal.CollisionGeometry, pin.SE3, str]] = []
        depth, width = table_size_m
        cx = table_front_x_m + depth / 2
        level = np.eye(3)
        obstacles.append((coal.Box(depth, width, 0.04), pin.SE3(level, np.array([cx, 0.0, table_top_z_m - 0.02])), "table"))
        leg_h = (table_top_z_m - 0.04) / 2
        for sx in (-1, 1):  # the table's legs (same layout as sim.scene)
            for sy in (-1, 1):
                at = np.array([cx + sx * (depth / 2 - 0.04), sy * (width / 2 - 0.04), leg_h])
                obstacles.append((coal.Box(0.04, 0.04, 2 * leg_h), pin.SE3(level, at), "table"))
        for est in cups:
            if est is None:
                continue
            h = est.height_m
            obstacles.append((coal.Cylinder(est.radius_m + 0.005, h),
                              pin.SE3(level, np.array([*est.position_m[:2], est.position_m[2] + h / 2])), f"cup{est.index}"))
            # the handle: a box from the wall to the perceived outer arc (a ring of boxes
            # around the body when no handle was seen, since it may hide behind the cup)
            yaws = [est.handle_yaw_rad] if est.has_handle else list(np.linspace(-np.pi, np.pi, 8, endpoint=False))
            for yaw in yaws:
                reach = 0.035
                u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
                pos = est.position_m + u * (est.radius_m + reach / 2) + np.array([0, 0, 0.55 * h])
                obstacles.append((coal.Box(reach, 0.024, 0.07), pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw), pos),
                                  f"cup{est.index}"))
        self._floor = len(obstacles)
        obstacles.append((coal.Box(6.0, 6.0, 0.02), pin.SE3(level, np.array([0.0, 0.0, -0.01])), "floor"))
        self.obstacles = obstacles  # (Coal geometry, world placement, role) per obstacle
        self.roles = [role for _, _, role in obstacles]
        lo, hi = [], []
        for geom, M, _ in obstacles:  # world AABB of each obstacle
            geom.computeLocalAABB()
            a, b = np.array(geom.aabb_local.min_), np.array(geom.aabb_local.max_)
            corners = np.array([[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])])
            world = corners @ M.rotation.T + M.translation
            lo.append(world.min(axis=0))
            hi.append(world.max(axis=0))
        self._obstacle_lo, self._obstacle_hi = np.array(lo).T.copy(), np.array(hi).T.copy()  # (3, n_obstacles)
        # every robot element / obstacle pair (the floor: arm and hand elements only)
        n_robot = self.gmodel.ngeoms
        self._pair = np.full((n_robot, len(obstacles)), -1)
        ids = [self.gmodel.addGeometryObject(pin.GeometryObject(f"obstacle_{k}", 0, 0, M, geom))
               for k, (geom, M, _) in enumerate(obstacles)]
        n_pairs = 0
        for i in range(n_robot):
            for k, oid in enumerate(ids):
                if k == self._floor and not self._arm_element[i]:
                    continue
                self.gmodel.addCollisionPair(pin.CollisionPair(i, oid))
                self._pair[i, k] = n_pairs  # (pairs are numbered in the order they are added)
                n_pairs += 1
        self._has_pair = self._pair >= 0
        self.gdata = pin.GeometryData(self.gmodel)
        # Coal warm-starts a pair's distance from where the last one of that pair ended (the
        # support vertices of its convex hulls), which moves an overlapping pair's answer by up
        # to ~2e-6 m with what was asked before; every distance starts from the default guess
        # instead, so an answer is a function of the configuration alone: the same in any order,
        # any process (control.plan_ahead) and with or without the memory below
        self._requests = [self.gdata.distanceRequests[k] for k in range(len(self.gdata.distanceRequests))]
        self._support_guess0 = np.array(self._requests[0].cached_support_func_guess)
        self._gjk_guess0 = np.array(self._requests[0].cached_gjk_guess)
        # the obstacles never move: placed once (a query places the robot's elements)
        pin.updateGeometryPlacements(self.model, self.data, self.gmodel, self.gdata, pin.neutral(self.model))
        self._obstacle_lo3, self._obstacle_hi3 = self._obstacle_lo[:, None, :], self._obstacle_hi[:, None, :]
        self.target_slack_m = 0.0
        self.target: int | None = None
        self.set_target(target)
        self.n_queries = 0
        self._answers: dict[tuple, float] = {}  # (configuration, query) -> clearance (see clearance)
        self._slack_cache: dict[tuple, np.ndarray] = {}

    def _build_robot(self) -> None:
        from sim.robot import HOME_POSTURE, simulation_urdf  # the same URDF and posture as the simulation

        urdf = str(simulation_urdf("simple"))
        full = pin.buildModelFromUrdf(urdf, pin.JointModelPlanar())
        geoms = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.COLLISION)
        q_ref = pin.neutral(full)  # what sim.robot.Tiago loads: every joint at 0, the head tilted
        for name, value in HOME_POSTURE.items():
            q_ref[full.joints[full.getJointId(name)].idx_q] = value
        keep = set(ARM_JOINT_NAMES) | {"root_joint"}
        locked = [full.getJointId(n) for n in full.names[1:] if n not in keep]
        self.model, self.gmodel = pin.buildReducedModel(full, geoms, locked, q_ref)
        m = self.model
        self.data = m.createData()
        self._root_iq = m.joints[m.getJointId("root_joint")].idx_q
        self._arm_iq = np.array([m.joints[m.getJointId(n)].idx_q for n in ARM_JOINT_NAMES])
        self._q = pin.neutral(m)
        centres, radii, margins, joints, arm = [], [], [], [], []
        for go in self.gmodel.geometryObjects:
            if isinstance(go.geometry, coal.BVHModelBase):  # a mesh: its convex hull
                go.geometry.buildConvexHull(True, "Qt")
                go.geometry = go.geometry.convex
                margins.append(self.MESH_MARGIN_M)
            else:
                margins.append(0.0)
            go.geometry.computeLocalAABB()
            a, b = np.array(go.geometry.aabb_local.min_), np.array(go.geometry.aabb_local.max_)
            centres.append(go.placement.act((a + b) / 2))  # bounding sphere, in the parent joint's frame
            radii.append(float(np.linalg.norm(b - a) / 2))
            joints.append(go.parentJoint)
            arm.append(go.name.startswith(("arm_", "hand_", "wrist_")))
        self._centre_h = np.hstack([np.array(centres), np.ones((len(centres), 1))])  # homogeneous
        self._radius_margin = (np.array(radii) + np.array(margins))[:, None]
        self._margin = np.array(margins)
        self._element_joint = np.array(joints)
        self._arm_element = np.array(arm)
        self._moving_joints = sorted(set(joints) - {0})
        hand = m.frames[m.getFrameId(HAND_FRAME)]
        self._joint_in_hand = hand.placement.inverse()  # the hand's parent joint, seen from the hand frame
        self._hand_elements = np.flatnonzero(self._element_joint == hand.parentJoint)  # wrist, palm, fingers
        # the forearm's links below the wrist: arm_6 turns with arm_7 only, arm_5 with arm_6 and
        # arm_7, both about axes through the wrist centre (the two joints' common origin), so
        # with the hand frame at a pose they move only with those two joints (forearm_blocked)
        j5, j6, j7 = (m.getJointId(f"arm_{k}_joint") for k in (5, 6, 7))
        if hand.parentJoint != j7 or np.linalg.norm(m.jointPlacements[j7].translation) > 1e-12:
            raise ValueError("the checker expects the hand frame on arm_7_joint, at the wrist centre")
        self._wrist_joints = (j5, j6, j7)
        self._wrist_placements = (m.jointPlacements[j6].copy(), m.jointPlacements[j7].copy())
        self._wrist_limits = [(float(m.lowerPositionLimit[m.joints[j].idx_q]), float(m.upperPositionLimit[m.joints[j].idx_q]))
                              for j in (j6, j7)]
        self._subset_elements = {"hand": self._hand_elements, "arm_5": np.flatnonzero(self._element_joint == j5),
                                 "arm_6": np.flatnonzero(self._element_joint == j6)}
        # how far each of those links' points can lie from the wrist centre (its bounding spheres' reach)
        wrist_in_j5 = m.jointPlacements[j6].translation
        self._wrist_reach_m = {
            name: float(max((np.linalg.norm(self._centre_h[g, :3] - w) + self._radius_margin[g, 0]
                             for g in self._subset_elements[name]), default=0.0))
            for name, w in (("arm_5", wrist_in_j5), ("arm_6", np.zeros(3)))}
        self._element_rows = np.arange(len(joints))
        self._element_placement = [go.placement.copy() for go in self.gmodel.geometryObjects]  # in the parent joint
        self._placements = np.zeros((m.njoints, 3, 4))  # each joint's world placement (rows 0-2), per query
        self._placements[0] = np.eye(3, 4)

    def set_target(self, target: int | None) -> None:
        self.target = target
        self._target_role = None if target is None else f"cup{target}"

    def _slack(self, with_target: bool) -> tuple[np.ndarray, dict[str | None, np.ndarray]]:
        """Per obstacle: what its distance counts extra (the target's slack; inf: ignored); and
        per robot element (all: None, or a subset's) and obstacle, what a bounding box's distance
        to the element's sphere centre counts in the element / obstacle lower bound: minus the
        sphere radius and the mesh margin, plus the slack (inf where the pair is not checked)."""
        key = (self._target_role, self.target_slack_m, with_target)
        s = self._slack_cache.get(key)
        if s is None:
            extra = self.target_slack_m if with_target else np.inf
            slack = np.array([extra if r == self._target_role else 0.0 for r in self.roles])
            offset = np.where(self._has_pair, slack - self._radius_margin, np.inf)
            s = (slack, {None: offset, **{name: offset[rows] for name, rows in self._subset_elements.items()}})
            self._slack_cache[key] = s
        return s

    def clearance(self, dofs: np.ndarray, query_m: float = 0.1, with_target: bool = True) -> float:
        """Smallest robot-obstacle distance, at most ``query_m``; distances to the target cup
        count ``target_slack_m`` more (the hand must come close to the cup it is about to grasp).

        The obstacles never move, so an answer is remembered per (configuration, query): a plan
        asks ~45 % of its questions more than once (segment ends shared by chains and grasp
        candidates). ``n_queries`` counts every question, remembered or not, so the work-counted
        planning limit, and with it every plan, is the same as without the memory."""
        self.n_queries += 1
        dofs = np.asarray(dofs, float)
        key = (dofs.tobytes(), query_m, with_target, self._target_role, self.target_slack_m)
        known = self._answers.get(key)
        if known is not None:
            return known
        q, i = self._q, self._root_iq
        q[i:i + 4] = [dofs[0], dofs[1], np.cos(dofs[2]), np.sin(dofs[2])]
        q[self._arm_iq] = dofs[3:]
        pin.forwardKinematics(self.model, self.data, q)
        placements, oMi = self._placements, self.data.oMi
        for j in self._moving_joints:
            placements[j] = oMi[j].homogeneous[:3]
        # every element's bounding-sphere centre in the world: its joint's placement times its
        # local centre (all joints x all centres in one product, then each element's own)
        centre = (placements @ self._centre_h.T)[self._element_joint, :, self._element_rows]  # (elements, 3)
        return self._nearest(key, centre, None, query_m, with_target)

    def _nearest(self, key: tuple | None, centre: np.ndarray, subset: str | None, query_m: float,
                 with_target: bool, joint: pin.SE3 | None = None) -> float:
        """The smallest distance (at most ``query_m``) of the robot's elements (``subset``: None
        for all, else one of ``_subset_elements``), whose bounding-sphere centres are ``centre``
        (elements x 3, world), to the obstacles; their placements are the last forward
        kinematics', or ``joint`` times their own (a subset placed by :meth:`hand_clearance` or
        :meth:`forearm_blocked`; the obstacles are placed once, when the checker is built).
        Remembered under ``key`` (None: not remembered)."""
        elements = None if subset is None else self._subset_elements[subset]
        slack, offsets = self._slack(with_target)
        # signed distance of each bounding sphere to each obstacle's bounding box: a lower
        # bound on the element / obstacle distance
        c = centre.T[:, :, None]  # (3, elements, 1)
        e = np.maximum(self._obstacle_lo3 - c, c - self._obstacle_hi3)  # (3, elements, obstacles)
        bound = np.sqrt(np.square(np.maximum(e, 0.0)).sum(axis=0))  # outside the box
        bound += np.minimum(e.max(axis=0), 0.0)  # inside it
        bound += offsets[subset]
        rows, obstacles = np.nonzero(bound < query_m)
        best = query_m
        if len(rows):
            bound = bound[rows, obstacles]
            if joint is None:
                pin.updateGeometryPlacements(self.model, self.data, self.gmodel, self.gdata)
            for n in np.argsort(bound, kind="stable"):
                if bound[n] >= best:
                    break  # no pair left can come closer
                g, k = (rows[n] if elements is None else int(elements[rows[n]])), obstacles[n]
                if joint is not None:
                    self.gdata.oMg[g] = joint * self._element_placement[g]
                pair = int(self._pair[g, k])
                request = self._requests[pair]  # Coal starts from its default guess (see __init__)
                request.cached_support_func_guess, request.cached_gjk_guess = self._support_guess0, self._gjk_guess0
                d = pin.computeDistance(self.gmodel, self.gdata, pair).min_distance
                best = min(best, d - self._margin[g] + slack[k])
        if key is not None:
            self._remember(key, best)
        return float(best)

    def _remember(self, key: tuple, answer: float) -> None:
        """Keeps ``answer`` under ``key`` (the memory is emptied when it is full)."""
        if len(self._answers) >= MAX_REMEMBERED_ANSWERS:
            self._answers.clear()
        self._answers[key] = float(answer)

    def _arm6_joint(self, joint7: pin.SE3, q7: float) -> pin.SE3:
        """World placement of the arm_6 joint (the arm_6 link's frame) when the arm_7 joint's
        frame is ``joint7`` and arm_7 is at ``q7``."""
        return joint7 * (self._wrist_placements[1] * pin.SE3(pin.utils.rotate("z", q7), np.zeros(3))).inverse()

    def _arm5_joint(self, joint6: pin.SE3, q6: float) -> pin.SE3:
        """World placement of the arm_5 joint (the arm_5 link's frame) when the arm_6 joint's
        frame is ``joint6`` and arm_6 is at ``q6``."""
        return joint6 * (self._wrist_placements[0] * pin.SE3(pin.utils.rotate("z", q6), np.zeros(3))).inverse()

    def _link_distance(self, link: str, joint: pin.SE3, query_m: float, with_target: bool) -> float:
        """:meth:`_nearest` of one link's elements (``"arm_5"``, ``"arm_6"``) with its frame at ``joint``
        (not remembered)."""
        centre = self._centre_h[self._subset_elements[link]] @ joint.homogeneous[:3].T
        return self._nearest(None, centre, link, query_m, with_target, joint)

    def hand_clearance(self, hand_pose: pin.SE3, query_m: float = 0.1, with_target: bool = True) -> float:
        """Smallest distance from the hand's own elements (those its frame's parent joint carries:
        wrist, palm, fingers) to the obstacles, at most ``query_m``, with the hand frame at
        ``hand_pose`` whatever the arm does: every configuration that puts the hand there has a
        :meth:`clearance` no larger. Counted and remembered like :meth:`clearance`."""
        self.n_queries += 1
        key = ("hand", hand_pose.homogeneous.tobytes(), query_m, with_target, self._target_role, self.target_slack_m)
        known = self._answers.get(key)
        if known is not None:
            return known
        joint = hand_pose * self._joint_in_hand
        centre = self._centre_h[self._hand_elements] @ joint.homogeneous[:3].T  # (hand elements, 3)
        return self._nearest(key, centre, "hand", query_m, with_target, joint)

    def forearm_blocked(self, hand_pose: pin.SE3, clearance_m: float, query_m: float = 0.1,
                        with_target: bool = True, max_evaluations: int = 4000) -> bool:
        """True only if no wrist posture clears the forearm: with the hand frame at ``hand_pose``,
        every (arm_6, arm_7) within their limits puts the arm_5 or the arm_6 link closer than
        ``clearance_m`` to an obstacle, so no configuration with the hand there has a
        :meth:`clearance` of ``clearance_m`` (whatever the base, torso and other arm joints do).

        Proved by branch and bound over the two joints: in a cell of half-widths (h6, h7) around
        a posture, a link's points move at most ``reach * (h6 + h7)`` from where they are at the
        posture (rotations about axes through the wrist centre; ``reach``: the link's farthest
        point from it; arm_6 turns with arm_7 only), and a distance moves no more than the
        points, so a cell whose posture's distance plus that is below ``clearance_m`` is blocked
        throughout. Cells are visited coarse to fine; a posture that clears, or a cell still
        undecided after ``max_evaluations`` postures or below 0.004 rad, answers False.
        Counted as one query and remembered like :meth:`clearance`."""
        self.n_queries += 1
        key = ("forearm", hand_pose.homogeneous.tobytes(), clearance_m, query_m, with_target, self._target_role,
               self.target_slack_m, max_evaluations)
        known = self._answers.get(key)
        if known is not None:
            return bool(known)
        (lo6, hi6), (lo7, hi7) = self._wrist_limits
        reach5, reach6 = self._wrist_reach_m["arm_5"], self._wrist_reach_m["arm_6"]
        joint7 = hand_pose * self._joint_in_hand
        arm6_at: dict[float, tuple[float, pin.SE3]] = {}  # arm_6 link distance and joint placement, per arm_7 angle

        def distances(q6: float, q7: float) -> tuple[float, float]:
            if q7 not in arm6_at:
                joint6 = self._arm6_joint(joint7, q7)
                arm6_at[q7] = (self._link_distance("arm_6", joint6, query_m, with_target), joint6)
            d6, joint6 = arm6_at[q7]
            return self._link_distance("arm_5", self._arm5_joint(joint6, q6), query_m, with_target), d6

        n6, n7 = 4, 6  # the first cells: about 0.7 rad square
        h6, h7 = (hi6 - lo6) / (2 * n6), (hi7 - lo7) / (2 * n7)
        cells = collections.deque((lo6 + (2 * i + 1) * h6, lo7 + (2 * j + 1) * h7, h6, h7)
                                  for i in range(n6) for j in range(n7))
        blocked, evaluations = True, 0
        while cells:
            c6, c7, h6, h7 = cells.popleft()
            d5, d6 = distances(c6, c7)
            evaluations += 1
            if min(d5, d6) >= clearance_m:  # this posture clears the forearm
                blocked = False
                break
            if min(d5 + reach5 * (h6 + h7), d6 + reach6 * h7) < clearance_m:
                continue  # blocked throughout the cell
            if evaluations + len(cells) + 4 > max_evaluations or h6 + h7 < 0.004:
                blocked = False  # undecided: not proved
                break
            cells.extend((c6 + s6 * h6 / 2, c7 + s7 * h7 / 2, h6 / 2, h7 / 2) for s6 in (-1, 1) for s7 in (-1, 1))
        self._remember(key, blocked)
        return blocked

    def segment_clearance(self, d0: np.ndarray, d1: np.ndarray, n: int = 24) -> float:
        return min(self.clearance(d0 + (d1 - d0) * s) for s in np.linspace(0.0, 1.0, n))

    def segment_free(self, d0: np.ndarray, d1: np.ndarray, min_clearance_m: float,
                     resolution: float = 0.06, with_target: bool = True) -> bool:
        """True if every sample (at most ``resolution`` rad / m apart) clears the obstacles.

        Samples are visited coarse-to-fine (end points, then bisection order), so a blocked
        segment is usually rejected after a few queries."""
        d0, d1 = np.asarray(d0, float), np.asarray(d1, float)
        n = max(2, int(np.ceil(np.max(np.abs(d1 - d0)) / resolution)) + 1)
        q = min_clearance_m + 0.01
        for k in _bisection_order(n):
            s = k / (n - 1)
            if self.clearance(d0 + (d1 - d0) * s, query_m=q, with_target=with_target) < min_clearance_m:
                return False
        return True

    def close(self) -> None:
        """Frees the remembered answers (the model itself holds no external resource)."""
        self._answers.clear()


def _bisection_order(n: int) -> list[int]:
    """Indices 0..n-1: both ends, then midpoints of ever finer halvings (each exactly once)."""
    order, seen = [0, n - 1], {0, n - 1}
    step = n - 1
    while step > 1:
        half = step / 2
        k = half
        while k < n - 1:
            i = int(round(k))
            if i not in seen:
                seen.add(i)
                order.append(i)
            k += step
        step = half
    order += [i for i in range(n) if i not in seen]
    return order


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
        # finger (thumb, index, middle, ring, little) of each flexion joint and finger link
        self._joint_finger = {n: n.split("_")[1] for n in self.finger_names}
        self.reset_close()
        self._link_finger = {j: name.split("_")[1] for name, j in r.link_index.items()
                             if name.startswith("hand_") and name.split("_")[1] in set(self._joint_finger.values())}
        self._checker: ClearanceChecker | None = None
        self._checker_key = None
        self._checker_estimates = None
        self._seed_cache: list[np.ndarray] = []
        self.stats = {"ik_calls": 0, "direct_checks": 0, "via_paths": 0, "library_paths": 0,
                      "rrt_paths": 0}

    # ------------------------------------------------------------------ state
    def experience(self) -> tuple[list[list[np.ndarray]], list[np.ndarray]]:
        """A copy of what the next plan starts from besides the scene: the remembered via chains
        and the IK seeds (the last grasp posture); :meth:`restore_experience` puts it back."""
        return via_library_snapshot(), [d.copy() for d in self._seed_cache]

    def restore_experience(self, experience: tuple[list[list[np.ndarray]], list[np.ndarray]]) -> None:
        restore_via_library(experience[0])
        self._seed_cache = [d.copy() for d in experience[1]]

    def current_dofs(self) -> np.ndarray:
        q = self.robot.joint_positions(ARM_JOINT_NAMES)
        return self.kin.dofs_from_dict(q, self.robot.base_xy_yaw)

    # ------------------------------------------------------------------ planning
    def checker_for(self, estimates: list[CupEstimate | None]) -> ClearanceChecker:
        """The collision model of these perceived cups (built once, reused by every re-plan)."""
        key = id(estimates)
        if self._checker is None or self._checker_key != key:
            if self._checker is not None:
                self._checker.close()
            seen = [e for e in estimates if e is not None]
            table_z = float(np.median([e.table_z_m for e in seen])) if seen else self.scene.config.table_height_m
            self._checker = ClearanceChecker(self.scene.config.table_front_x_m, self.scene.config.table_size_m,
                                             table_z, estimates, target=None)
            self._checker_key, self._checker_estimates = key, estimates  # (keep the list alive: its id is the key)
        return self._checker

    def reach_checker(self, estimates: list[CupEstimate | None], cup_index: int) -> ClearanceChecker:
        """The collision model set up for reaching cup ``cup_index``: keep
        ``min_reach_clearance_m`` from everything, but only ``target_clearance_m`` from the target."""
        checker = self.checker_for(estimates)
        checker.set_target(cup_index)
        checker.target_slack_m = max(0.0, self.cfg.min_reach_clearance_m - self.cfg.target_clearance_m)
        return checker

    def plan_pick(self, est: CupEstimate | None, affordance: str, start_dofs: np.ndarray,
                  cup_index: int, estimates: list[CupEstimate | None],
                  start_velocity: np.ndarray | None = None,
                  start_acceleration: np.ndarray | None = None,
                  exclude_approach: list[np.ndarray] | None = None,
                  skip_handle_in_the_way: bool = False,
                  exclude_hooks: tuple[str, ...] = (),
                  max_work_s: float | None = None, polish_reach: bool = True) -> PickPlan:
        """Grasp, base placement, IK and a collision-checked joint path for one cup, within
        ``max_work_s`` of planning work (default and upper bound ``ExecutorConfig.max_plan_work_s``).

        Cheapest motion first: (1) the base stays where it is and the torso keeps its height
        (the arm alone reaches), (2) the base moves (candidates by travel time), torso kept,
        (3) the torso moves too. Within a tier, grasp candidates in their order; per
        candidate the arm IK is seeded by the last successful grasp posture, then the ready
        postures. The first candidate whose poses clear the obstacles and that has a
        collision-free reach path (direct, via a raised pre-grasp, or RRT-Connect) wins.
        ``polish_reach=False``: its vias are returned as found, without :meth:`polish_reach`
        (which the caller may apply later: the same plan)."""
        t_plan0 = time.perf_counter()
        work_limit_s = self.cfg.max_plan_work_s if max_work_s is None else min(max_work_s, self.cfg.max_plan_work_s)
        if affordance not in AFFORDANCES:
            return PickPlan(False, f"affordance must be one of {AFFORDANCES}", cup_index, affordance)
        if est is None:
            return PickPlan(False, f"cup {cup_index} not perceived (no wrap-grasp pixels)", cup_index, affordance)
        try:
            cands = grasp_candidates(est, affordance, start_dofs[:2], self.grasp_cfg, others=estimates)
        except GraspError as exc:
            return PickPlan(False, str(exc), cup_index, affordance)
        if exclude_approach:  # approaches that already failed (see plan_regrasp)
            cos = np.cos(self.cfg.regrasp_exclude_rad)
            cands = [g for g in cands if all(float(g.approach_dir @ np.asarray(a)) < cos for a in exclude_approach)]
        if skip_handle_in_the_way and affordance == "wrap":  # (the handle was felt or failed: see plan_regrasp)
            cands = [g for g in cands if not handle_in_the_way(est, g, start_dofs[:2])]
        cands = [g for g in cands if g.hook not in exclude_hooks]  # hook forms that already failed
        m = self.cfg.min_plan_clearance_m
        checker = self.reach_checker(estimates, cup_index)
        work0 = (checker.n_queries, self.kin.n_iterations)

        def work_s() -> float:  # this plan's work so far, in seconds of the reference machine
            return ((checker.n_queries - work0[0]) * self.cfg.plan_query_cost_s
                    + (self.kin.n_iterations - work0[1]) * self.cfg.plan_ik_iteration_cost_s)

        start = np.asarray(start_dofs, float).copy()
        bc = self.base_cfg
        x_max = bc.table_front_x_m - bc.base_radius_m - bc.table_margin_m

        def accept(sols) -> bool:
            d_grasp, d_pre, d_lift = sols
            return (checker.clearance(d_pre) >= self.cfg.min_reach_clearance_m
                    and checker.segment_free(d_pre, d_grasp, m, with_target=False)
                    and checker.segment_free(d_grasp, d_lift, m, with_target=False))

        def grasp_clear(d_grasp) -> bool:  # necessary for accept: its pre-grasp -> grasp segment ends here
            return checker.clearance(d_grasp, query_m=m + 0.01, with_target=False) >= m

        hand_blocked: dict[int, bool] = {}

        def hand_in_contact(g: GraspPlan) -> bool:  # no base or arm posture can make grasp_clear true
            if id(g) not in hand_blocked:
                d = checker.hand_clearance(g.grasp_pose, query_m=m + 0.01, with_target=False)
                hand_blocked[id(g)] = d < m - HAND_POSE_TOLERANCE_M or checker.forearm_blocked(
                    g.grasp_pose, m - HAND_POSE_TOLERANCE_M, query_m=m + 0.01, with_target=False)
            return hand_blocked[id(g)]

        def reachable(bases: list[np.ndarray], g: GraspPlan) -> list[np.ndarray]:
            t = g.grasp_pose.translation[:2]
            return [b for b in bases if np.linalg.norm(t - b[:2]) <= self.cfg.max_reach_m]

        seeds = [*self._seed_cache, *READY_POSTURES]
        inverted_seeds = [*self._seed_cache, *INVERTED_HAND_READY_POSTURES]  # hand upside down (inverted hook)
        # tiers: (base poses, torso fixed?); within a tier bases outer (cheapest travel first),
        # grasp candidates inner
        grid = [b for b in base_candidates(est.position_m[:2], start[:3], bc) if not np.allclose(b, start[:3])]
        if affordance == "handle":  # a handle the arm cannot come to from nearby is left (fall back to wrap)
            grid = grid[:self.cfg.handle_grid_bases]
        tiers = []
        if start[0] <= x_max + 1e-9:
            tiers.append(([start[:3].copy()], self.cfg.keep_torso))
        tiers.append((grid, self.cfg.keep_torso))
        if self.cfg.keep_torso:
            free = grid[:self.cfg.handle_torso_free_bases] if affordance == "handle" else grid
            tiers.append(([start[:3].copy()] + free if start[0] <= x_max + 1e-9 else free, False))
        # grasps whose approach has a seen handle in the way (wrap) are tried only after every
        # tier failed for the others (those get the nearer part of the base grid)
        clean = [g for g in cands if not handle_in_the_way(est, g, start[:2])] if affordance == "wrap" else cands
        rest = [g for g in cands if g not in clean]
        stages = [(clean, tiers)]
        if affordance == "handle":
            late = [g for g in cands if abs(g.yaw_offset_rad) > self.cfg.handle_late_yaw_offset_rad]
            first = [g for g in cands if abs(g.yaw_offset_rad) <= self.cfg.handle_late_yaw_offset_rad]
            stages = [(first, tiers)] + ([(late, tiers)] if late else [])
        if rest:  # near bases for the clean grasps, then for the others, then the far bases
            k = self.cfg.preferred_grid_bases
            near = [(b if len(b) == 1 else b[:k], t) for b, t in tiers]
            far = [(b[k:], t) for b, t in tiers if len(b) > 1]
            stages = [(clean, near), (rest, near), (clean, far), (rest, far)]
        msg = ""
        # a wrap candidate whose reach path is slow (library_rrt_extra_s over the straight
        # segment) is kept while up to slow_reach_more_candidates further candidates are tried
        slow: tuple[float, PickPlan] | None = None
        n_slow = 0

        def finish(plan: PickPlan) -> PickPlan:
            self._seed_cache = [plan.dofs_grasp[3:].copy()]
            if polish_reach:
                self.polish_reach(plan, estimates, start, start_velocity, start_acceleration)
            return plan

        for group, group_tiers in stages:
            for bases, keep_torso in group_tiers:
                for base in bases:
                    for g in group:
                        if np.linalg.norm(g.grasp_pose.translation[:2] - base[:2]) > self.cfg.max_reach_m:
                            msg = msg or (f"target at {np.round(g.grasp_pose.translation, 3).tolist()} unreachable: "
                                          f"out of reach (> {self.cfg.max_reach_m} m from the base placements)")
                            continue
                        to_base = base[:2] - g.grasp_pose.translation[:2]
                        min_cos = self.cfg.handle_min_forearm_cos if g.affordance == "handle" else self.cfg.wrap_min_forearm_cos
                        if -g.grasp_pose.rotation[:2, 0] @ to_base < min_cos * np.linalg.norm(to_base):
                            msg = msg or (f"every {g.affordance} grasp would need the wrist beyond the cup "
                                          "(forearm pointing away from the base)")
                            continue
                        if work_s() > work_limit_s or time.perf_counter() - t_plan0 > self.cfg.max_plan_wall_s:
                            if slow is not None:
                                return finish(slow[1])
                            return PickPlan(False, f"no {affordance} grasp for cup {cup_index} found within the "
                                            f"{work_limit_s:.0f} s planning limit"
                                            + (f" ({msg})" if msg else ""), cup_index, affordance)
                        if hand_in_contact(g):
                            msg = msg or f"every {g.affordance} grasp's hand or forearm would touch a known obstacle"
                            continue
                        form_seeds = inverted_seeds if g.hook == "inverted" else seeds
                        rp = place_base(self.kin, [g.grasp_pose, g.pregrasp_pose, g.lift_pose], bc,
                                        start_xyyaw=start[:3], accept=accept, accept_first=grasp_clear, bases=[base],
                                        torso_m=float(start[3]) if keep_torso else None,
                                        seeds=form_seeds if len(bases) == 1 else form_seeds[:self.cfg.grid_seeds])
                        self.stats["ik_calls"] += rp.ik_calls
                        if not rp.success:
                            if "out of reach" in msg or not msg or ("unreachable" in msg and "unreachable" not in rp.message):
                                msg = rp.message
                            continue
                        d_grasp, d_pre, d_lift = (d.copy() for d in rp.dofs)
                        # keep the yaw targets on the branch of the current yaw
                        for d in (d_grasp, d_pre, d_lift):
                            d[2] = start[2] + np.arctan2(np.sin(d[2] - start[2]), np.cos(d[2] - start[2]))
                        via = self._via_path(checker, g, start, d_pre, self.cfg.min_reach_clearance_m)
                        if via is None:
                            msg = "no collision-free joint path to the pre-grasp found (direct, raised via, RRT-Connect)"
                            continue
                        plan = PickPlan(True, "planned", cup_index, affordance, g, rp.base_xyyaw, d_pre, d_grasp,
                                        d_lift, [r.iterations for r in rp.ik], dofs_via=via)
                        reach_s = self.path_duration_s([start, *via, d_pre])
                        if slow is not None and slow[0] < reach_s:
                            reach_s, plan = slow
                        if affordance == "wrap" and n_slow < self.cfg.slow_reach_more_candidates \
                                and reach_s > self.path_duration_s([start, d_pre]) + self.cfg.library_rrt_extra_s:
                            slow, n_slow = (reach_s, plan), n_slow + 1
                            continue
                        return finish(plan)
        if slow is not None:
            return finish(slow[1])
        return PickPlan(False, f"no reachable, collision-free {affordance} grasp for cup {cup_index}: {msg}",
                        cup_index, affordance)

    def polish_reach(self, plan: PickPlan, estimates: list[CupEstimate | None], start, velocity=None,
                     acceleration=None) -> PickPlan:
        """The last step of :meth:`plan_pick` (in place): a reach with vias straightened where
        that is faster and stays clear, and each via's blend (:meth:`_faster_reach`), for the
        motion state the plan was made from. A pure function of the plan and that state."""
        if plan.success and plan.dofs_via:
            checker = self.reach_checker(estimates, plan.cup_index)
            plan.dofs_via, plan.blend_rad = self._faster_reach(checker, np.asarray(start, float), velocity,
                                                               acceleration, plan.dofs_via, plan.dofs_pregrasp)
        return plan

    def _via_blends(self, checker: ClearanceChecker, start, velocity, acceleration, targets
                    ) -> tuple[int, tuple[float, ...]]:
        """The blend of each via of a reach: all start at the largest candidate; wherever the
        previewed execution comes too close to an obstacle, the blend of the via being passed
        there is lowered one step (candidates, then 0: stop at it), and the preview runs again.
        Returns (the reach's duration in control ticks, 0 if not even stopping at every via
        stays clear from this motion state; the blends). Each via gets what its own corner
        allows (one blend for all lost ~0.1-0.5 s per reach where one corner was tight)."""
        levels = (*self.cfg.blend_candidates_rad, 0.0)
        step = [0] * (len(targets) - 1)
        while True:
            blends = tuple(levels[k] for k in step)
            ticks, passing = self._preview_clear(checker, start, velocity, acceleration, targets, blends,
                                                 self.cfg.min_plan_clearance_m)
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
            ticks, blends = self._via_blends(checker, start, velocity, acceleration, [*straight, d_pre])
            if ticks and ticks <= self._preview_ticks(start, velocity, acceleration, [*found, d_pre]):
                return straight, blends
            ticks0, blends0 = self._via_blends(checker, start, velocity, acceleration, [*found, d_pre])
            if ticks and (not ticks0 or ticks < ticks0):
                return straight, blends
            return found, blends0
        return found, self._via_blends(checker, start, velocity, acceleration, [*found, d_pre])[1]

    def _preview_ticks(self, start, velocity, acceleration, targets, blend: float | None = None) -> float:
        """Control ticks of the reach through ``targets`` as it would be executed with every via
        at ``blend`` (default: the largest blend), without clearance checks (no queries); inf if
        Ruckig cannot run it. Stepped at ``straighten_preview_dt_s`` (it only ranks candidates:
        the path that is used is previewed at the control rate)."""
        blend = self.cfg.blend_rad if blend is None else blend
        dt = self.cfg.straighten_preview_dt_s
        try:
            ticks, _ = self._preview_clear(None, start, velocity, acceleration, targets,
                                           tuple([blend] * (len(targets) - 1)), 0.0, dt_s=dt)
        except PlanningError:
            return float("inf")
        return ticks * dt / CONTROL_DT_S if ticks else float("inf")

    def _straighten_reach(self, checker: ClearanceChecker, start, velocity, acceleration,
                          vias: list[np.ndarray], d_pre: np.ndarray) -> list[np.ndarray]:
        """Local optimisation of a reach path's vias (start and pre-grasp kept): each dof that
        travels more than it has to (by ``straighten_min_excess``; most excess first), then the
        base as a group, is moved ``straighten_fractions`` of the way toward its monotone
        start -> goal profile (:func:`control.motion.straighten_dofs`); a change is kept when the
        unchecked preview (:meth:`_preview_ticks`) gets shorter and every changed segment clears
        ``min_reach_clearance_m`` (:meth:`_segments_free`); up to ``straighten_passes`` rounds
        (another only after one that changed something). At most ``straighten_max_queries``
        clearance queries (a hard bound: the candidate being checked when they are used up is
        rejected). Returns ``vias`` itself when nothing was changed. New values lie between old ones and the straight profile's, so
        within the joint limits."""
        cfg = self.cfg
        if not vias or cfg.straighten_max_queries <= 0:
            return vias
        m = cfg.min_reach_clearance_m
        q0 = checker.n_queries
        path = [np.asarray(start, float), *vias, np.asarray(d_pre, float)]
        best = self._preview_ticks(start, velocity, acceleration, path[1:])
        changed = False
        for _ in range(cfg.straighten_passes):
            a = np.asarray(path)
            excess = np.abs(np.diff(a, axis=0)).sum(axis=0) - np.abs(a[-1] - a[0])  # travel beyond |goal - start|
            groups = [[int(d)] for d in 3 + np.argsort(-excess[3:], kind="stable") if excess[d] > cfg.straighten_min_excess]
            if np.any(np.abs(a[-1, :3] - a[0, :3]) > 1e-6):
                groups.append([0, 1, 2])  # the base: its travel spread over the reach
            moves = [(dofs, f) for dofs in groups for f in cfg.straighten_fractions]
            improved = False
            for dofs, f in moves:
                if checker.n_queries - q0 >= cfg.straighten_max_queries:
                    return path[1:-1] if changed else vias
                cand = straighten_dofs(path, dofs, f)
                segments = [(c0, c1) for c0, c1, p0, p1 in zip(cand[:-1], cand[1:], path[:-1], path[1:])
                            if not (np.allclose(c0, p0) and np.allclose(c1, p1))]
                t = self._preview_ticks(start, velocity, acceleration, cand[1:])
                if not t < best - 1:
                    continue
                if self._segments_free(checker, segments, m, q0 + cfg.straighten_max_queries,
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
        for d0, d1 in segments:
            n = max(2, int(np.ceil(np.max(np.abs(d1 - d0)) / resolution)) + 1)
            orders.append([(d0, d1, k / (n - 1)) for k in _bisection_order(n)])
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

    def _preview_clear(self, checker: ClearanceChecker | None, start, velocity, acceleration, targets,
                       blend_rad: tuple[float, ...], m: float, dt_s: float = CONTROL_DT_S) -> tuple[int, int | None]:
        """Run the reach as it will be executed (same Ruckig loop, via target k switched
        ``blend_rad[k]`` early) and check the clearance wherever it leaves the checked straight
        segments (every ``blend_check_every`` ticks). Returns (the reach's duration in control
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
        for _ in range(int(3 * self.cfg.max_phase_s / dt_s)):
            s = traj.step()
            k += 1
            if checker is not None and traj.mode == "free" and k % self.cfg.blend_check_every == 0 and checker.clearance(
                    s.position, query_m=m + 0.01) < m:
                return 0, passing
            if queue and blend_due(traj, blend_rad[current]):
                traj.set_target(queue.pop(0))
                passing, current = current, current + 1
            elif s.finished:
                if not queue:
                    return k, None  # clear: the number of control ticks the reach takes (> 0)
                traj.set_target(queue.pop(0))
                passing, current = None, current + 1
        return 0, None

    def _via_path(self, checker: ClearanceChecker, g: GraspPlan, start: np.ndarray, d_pre: np.ndarray,
                  m: float) -> list[np.ndarray] | None:
        """Intermediate configurations so that every straight joint segment start -> ... ->
        pre-grasp clears the known obstacles by ``m``; ``[]`` when the direct segment is clear.

        Cheapest first: the direct segment; then one via configuration, the pre-grasp raised
        by ``via_raise_m`` (same base, IK from the pre-grasp: the hand comes down onto the
        pre-grasp from above the cups); only then RRT-Connect with random shortcutting
        (seeded, reproducible) as the fallback."""
        self.stats["direct_checks"] += 1
        if checker.segment_free(start, d_pre, m):
            return []
        def raised(d: np.ndarray, pose: pin.SE3, dz: float) -> np.ndarray | None:
            r = self.kin.ik(pin.SE3(pose.rotation, pose.translation + np.array([0.0, 0.0, dz])), d,
                            move_torso=False, max_iterations=60)
            if not r.success or self.kin.limit_margin(r.dofs) < 0.02:
                return None
            out = r.dofs
            out[:3] = d[:3]
            return out

        ups = [raised(d_pre, g.pregrasp_pose, dz) for dz in self.cfg.via_raise_m]
        ups = [u for u in ups if u is not None and checker.segment_free(u, d_pre, m)]
        for up in ups:  # one via: above the pre-grasp
            if checker.segment_free(start, up, m):
                self.stats["via_paths"] += 1
                return [up]
        if ups:  # two vias: the start posture's hand lifted (base moved to the goal), then above the pre-grasp
            s_base = start.copy()
            s_base[:3] = d_pre[:3]
            for dz in self.cfg.via_raise_m:
                lift0 = raised(s_base, self.kin.hand_pose(s_base), dz)
                if lift0 is None or not checker.segment_free(start, lift0, m):
                    continue
                for up in ups:
                    if checker.segment_free(lift0, up, m):
                        self.stats["via_paths"] += 1
                        return [lift0, up]
        # experience: via chains of earlier RRT paths (this process), re-validated here
        # (every chain that works here is a candidate; the one whose stop-at-every-via
        # execution is shortest wins -- the first that works is often a long detour)
        def free(a, b):
            return checker.segment_free(a, b, m)

        best, best_s = None, np.inf
        for chain in list(_VIA_LIBRARY):
            chain = [np.concatenate([d_pre[:3], c[3:]]) for c in chain]
            if not free(start, chain[0]):
                continue
            for j, c in enumerate(chain):
                if j > 0 and not free(chain[j - 1], c):
                    break
                if free(c, d_pre):
                    path = self._fastest_variant([start, *chain[:j + 1], d_pre], free)
                    t = self.path_duration_s(path)
                    if t < best_s:
                        best, best_s = path[1:-1], t
                    break
        if best is not None and best_s <= self.path_duration_s([start, d_pre]) + self.cfg.library_rrt_extra_s:
            self.stats["library_paths"] += 1
            return best
        rrt = self._rrt_via(checker, start, d_pre, m)
        if best is not None and (rrt is None or self.path_duration_s([start, *rrt, d_pre]) >= best_s):
            self.stats["library_paths"] += 1
            return best
        return rrt

    def _rrt_via(self, checker: ClearanceChecker, start: np.ndarray, d_pre: np.ndarray,
                 m: float) -> list[np.ndarray] | None:
        """Via configurations of a new RRT-Connect path start -> pre-grasp (None if none was
        found); the chain is remembered in the via library."""
        self.stats["rrt_paths"] += 1
        lo, hi = self.kin.lower.copy(), self.kin.upper.copy()
        same_base = np.allclose(start[:3], d_pre[:3], atol=1e-6)
        lo[:3] = np.minimum(start[:3], d_pre[:3]) - (0.0 if same_base else 0.05)
        hi[:3] = np.maximum(start[:3], d_pre[:3]) + (0.0 if same_base else 0.05)
        if abs(start[3] - d_pre[3]) < 1e-6:  # torso kept: the slow torso stays out of the search too
            lo[3] = hi[3] = start[3]

        def planner(resolution: float):
            def free(a, b):
                return checker.segment_free(a, b, m, resolution=resolution)

            return rrt_connect(start, d_pre, free, lo, hi, np.random.default_rng(self.cfg.planner_seed),
                               max_iterations=self.cfg.planner_iterations, step=0.5)

        def fine_ok(path) -> bool:  # every segment re-checked with samples <= 0.015 rad apart
            return all(checker.segment_free(a, b, m, resolution=0.015) for a, b in zip(path[:-1], path[1:]))

        path = planner(self.cfg.rrt_resolution)
        if path is not None and not fine_ok(path):
            path = planner(0.04)
            if path is not None and not fine_ok(path):
                path = None
        if path is None:
            return None
        if abs(start[3] - d_pre[3]) >= 1e-6:
            path = self._fastest_variant([np.asarray(d) for d in path], fine_ok=fine_ok)
        via = [np.asarray(d) for d in path[1:-1]]
        if via:
            _VIA_LIBRARY.insert(0, [v.copy() for v in via])
            del _VIA_LIBRARY[self.cfg.via_library_size:]
        return via

    def _fastest_variant(self, path: list[np.ndarray], free=None, fine_ok=None) -> list[np.ndarray]:
        """The faster of a valid joint path and its torso-straightened variant
        (:func:`control.motion.straighten_dof`), each with the corners it does not need dropped
        (a chain found elsewhere often has some; each one saves a stop or a blend). The variant
        is used only if every segment clears: ``free(a, b)`` per segment (then shortcut with it)
        or ``fine_ok(path)`` for the whole path (kept as it is)."""
        candidates = [path]
        straight = straighten_dof(path, TORSO_DOF)
        if not np.allclose(np.asarray(straight)[:, TORSO_DOF], np.asarray(path)[:, TORSO_DOF], atol=1e-4):
            if free is not None and all(free(a, b) for a, b in zip(straight[:-1], straight[1:])):
                candidates.append(straight)
            elif free is None and fine_ok(straight):
                candidates.append(straight)
        if free is not None:
            candidates = [greedy_shortcut(c, free) for c in candidates]
        return min(candidates, key=self.path_duration_s)

    def path_duration_s(self, path: list[np.ndarray], start_velocity: np.ndarray | None = None,
                        start_acceleration: np.ndarray | None = None) -> float:
        """Execution time of a joint path stopping at every corner (Ruckig, this robot's
        limits; the first segment from the given motion state): an upper bound that ranks
        candidate paths (blending through the vias only shortens it). inf if unplannable."""
        total = 0.0
        try:
            for k, (a, b) in enumerate(zip(path[:-1], path[1:])):
                v, acc = (start_velocity, start_acceleration) if k == 0 else (None, None)
                total += ruckig_plan(self.limits, a, b, v, acc).duration_s
        except PlanningError:
            return float("inf")
        return total

    # ------------------------------------------------------------------ hand
    def close_fingers(self, refs: dict[str, float], a: float, cup_body: int | None) -> dict[str, float]:
        """Finger references for closure fraction ``a``, closing *until contact*: a finger
        (its three flexion joints) that touches the cup keeps its reference where the finger
        is at that first contact, plus ``finger_squeeze_rad`` (a guarded close, as a
        current-limited hand does); the others keep closing. Without this the free-closing fingers push the light cup
        away (it slides ~2 cm) and lose the contact before the grasp check. A held finger
        that has lost its contact for ``finger_reclose_after_s`` (the part slipped off it)
        closes on at the ramp's rate until it touches again, as a current-limited finger
        follows a part that gives way."""
        out = {}
        touching: set[str] = set()
        if cup_body is not None:
            names = self._link_finger
            touching = {names[q[3]] for q in p.getContactPoints(self.robot.body_id, cup_body, physicsClientId=self.client)
                        if q[3] in names}
        self._close_tick += 1
        new = [n for n in self.finger_names if self._joint_finger[n] in touching and n not in self._held]
        if new:
            measured = self.robot.joint_positions(new)
            for n in new:  # held where the first contact found it (no ratchet into the cup)
                self._held[n] = min(self.finger_closed[n], measured[n] + self.cfg.finger_squeeze_rad)
        slip_ticks = int(self.cfg.finger_reclose_after_s / CONTROL_DT_S)
        for n in self._held:
            if self._joint_finger[n] in touching:
                self._last_touch[n] = self._close_tick
            elif self._close_tick - self._last_touch.setdefault(n, self._close_tick) > slip_ticks:
                rate = (self.finger_closed[n] - self.finger_open[n]) * CONTROL_DT_S / self.cfg.hand_close_s
                self._held[n] = min(self.finger_closed[n], self._held[n] + rate)
        for n in self.finger_names:
            goal = (1 - a) * self.finger_open[n] + a * self.finger_closed[n]
            out[n] = min(goal, self._held[n]) if n in self._held else goal
        return out

    def reset_close(self) -> None:
        """Forget the held fingers (before a new closing of the hand)."""
        self._held: dict[str, float] = {}  # finger joint -> reference held since its first contact
        self._last_touch: dict[str, int] = {}  # finger joint -> close tick of its last contact
        self._close_tick = 0

    def plan_regrasp(self, plan: PickPlan, estimates: list[CupEstimate | None], cup_body: int) -> PickPlan | None:
        """After a wrap-grasp closed without a finger on the body: a new grasp from the old
        pre-grasp, for a handle placed where the fingers felt it.

        The hand's contacts with the cup's handle link tell where the handle is (touch, not
        ground truth): the perceived cup gets that handle, approaches within
        ``regrasp_exclude_rad`` of the failed one are not tried again, and neither are the
        wraps that would put the felt handle at the palm or in the fingers' way (their fingers
        close on it again: seed 300 trial 3). If no other wrap is reachable, the felt handle
        is hooked instead (a handle-grasp, ``regrasp_hook_felt_handle``)."""
        est = estimates[plan.cup_index]
        pts = [q[6] for q in p.getContactPoints(self.robot.body_id, cup_body, physicsClientId=self.client)
               if q[3] in self.hand_links and q[4] == PART_LINK["handle"]]
        if est is None:
            return None
        hinted = est
        if pts:
            c = np.mean(np.asarray(pts, float), axis=0)
            d = c[:2] - est.position_m[:2]
            if np.linalg.norm(d) > 1e-3:
                yaw = float(np.arctan2(d[1], d[0]))
                u = d / np.linalg.norm(d)
                # the touched point lies on the handle's tube, maybe where the arc meets the wall:
                # the outer bar is taken at least felt_handle_min_reach_m out from the perceived wall
                reach = max(float(np.linalg.norm(d)), est.radius_m + self.cfg.felt_handle_min_reach_m)
                centre = np.array([*(est.position_m[:2] + reach * u), c[2]])
                hinted = dataclasses.replace(est, has_handle=True, handle_yaw_rad=yaw, handle_center_m=centre)
        new_estimates = [hinted if e is est else e for e in estimates]
        felt = hinted is not est
        new = self.plan_pick(hinted, "wrap", plan.dofs_pregrasp, plan.cup_index, new_estimates,
                             exclude_approach=[plan.grasp.approach_dir], skip_handle_in_the_way=felt)
        if not new.success and felt and self.cfg.regrasp_hook_felt_handle:
            new = self.plan_pick(hinted, "handle", plan.dofs_pregrasp, plan.cup_index, new_estimates)
        return new if new.success else None

    def cup_body_near(self, est: CupEstimate | None) -> int | None:
        """The simulated cup body nearest a perceived cup (for contact tests only)."""
        if est is None or not self.scene.cups:
            return None
        return min(self.scene.cups, key=lambda c: float(np.linalg.norm(c.position_m[:2] - est.position_m[:2]))).body_id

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
            "plan_time_us": None, "ruckig_update_us_max": None, "ik_time_ms": None, "t_lift_5cm_s": None,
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
        queue, blends = plan.reach_targets(), list(plan.blend_rad)  # blends[0]: at the current target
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

        lift_watch: list = []  # [cup body, its start height] once the hand closes

        def tick(sample) -> None:
            pos, vel = sample.position, sample.velocity
            self._apply(pos, vel, fingers)
            sc.step(1)
            ticks[0] += 1
            if lift_watch and report.get("t_lift_5cm_s") is None:  # the scenario's completion criterion
                z = p.getBasePositionAndOrientation(lift_watch[0], physicsClientId=self.client)[0][2]
                if z - lift_watch[1] >= 0.05:
                    report["t_lift_5cm_s"] = sc.t_s - t_start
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
                    blends = [0.0] * (len(queue) - 1)  # (the preview did not include the back-out)
                else:
                    phase = "reach"
                    queue, blends = new.reach_targets(), list(new.blend_rad)
                traj.set_target(queue.pop(0))
                report["phase_reached"] = phase
            s = traj.step()
            tick(s)
            if phase == "reach" and queue and blend_due(traj, blends[0]):
                traj.set_target(queue.pop(0))  # pass the via configuration without stopping
                blends.pop(0)
            elif s.finished:
                if queue:
                    traj.set_target(queue.pop(0))
                    blends.pop(0)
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
        lift_watch[:] = [target_cup.body_id, p.getBasePositionAndOrientation(
            target_cup.body_id, physicsClientId=self.client)[0][2]]
        helper = [None]
        part = PART_LINK[plan.affordance]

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

        report["regrasps"] = 0
        for attempt in range(1 + cfg.max_regrasps):
            # close the hand (arm holds the grasp configuration)
            report["phase_reached"] = "close"
            n_close = max(1, int(cfg.hand_close_s / CONTROL_DT_S))
            self.reset_close()
            for i in range(n_close + int(cfg.hand_settle_s / CONTROL_DT_S)):
                a = min(1.0, (i + 1) / n_close)
                fingers.update(self.close_fingers(fingers, a, target_cup.body_id))
                tick(traj.step())
            contacts = self._hand_contacts(target_cup.body_id)
            finger_on_part = {rl for rl, cl in contacts if rl in self.finger_links and cl == part}
            report["finger_links_on_part"] = len(finger_on_part)
            report["hand_contacts"] = len(contacts)
            wrong_part = {cl for _, cl in contacts if cl != part}
            report["contacts_on_other_parts"] = sorted(int(c) for c in wrong_part)
            try_attach()
            if helper[0] is not None or attempt == cfg.max_regrasps or plan.affordance != "wrap":
                break
            t1 = time.perf_counter()
            new = self.plan_regrasp(plan, estimates, target_cup.body_id)
            report["regrasp_plan_ms"] = (time.perf_counter() - t1) * 1e3
            if new is None:
                break
            # open the hand while backing out to the pre-grasp, then reach and approach anew
            report["regrasps"] += 1
            report["phase_reached"] = "regrasp"
            n_open = max(1, int(cfg.hand_open_s / CONTROL_DT_S))
            closed_refs = dict(fingers)
            traj.set_target(plan.dofs_pregrasp)
            for i in range(int(cfg.max_phase_s / CONTROL_DT_S)):
                a = min(1.0, (i + 1) / n_open)
                fingers.update({n: (1 - a) * closed_refs[n] + a * self.finger_open[n] for n in closed_refs})
                s = traj.step()
                tick(s)
                if s.finished and i + 1 >= n_open:
                    break
            for target in [*new.reach_targets(), new.dofs_grasp]:  # (stopping at each, as checked)
                traj.set_target(target)
                for _ in range(int(cfg.max_phase_s / CONTROL_DT_S)):
                    s = traj.step()
                    tick(s)
                    if s.finished:
                        break
            plan = state["plan"] = new
            part = PART_LINK[plan.affordance]  # (a regrasp may hook the felt handle)
            report["plan"] = new.grasp.to_json() | {"base_xyyaw": [float(v) for v in new.base_xyyaw]}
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
      a wrap-grasp of the same cup (noted in ``fallbacks``); that cup's handle is then not
      searched again in this session (it failed for its orientation, not for the start). A failed plan keeps the current
      motion; it fails the session only for the confirmed goal.
    * Each goal is planned once from where the session started, at rest (:meth:`rest_plan`,
      on first use). :meth:`set_goal` from a moving robot
      joins that plan's collision-checked path where a straight (and previewed) segment from
      the current reference reaches it -- a wrong early commit then costs the detour, not a
      search from a moving state, and the path is the one a robot that knew the goal at rest
      would take -- and plans from the current state only when no junction is clear
      (``join_rest_plans=False``: always plan from the current state). With
      ``replan_retargets`` (default) a re-target from a robot away from its start plans from
      the current state as well and keeps the faster of the two reaches, both previewed as
      executed from the current motion state: the arm, out of its tucked pose already, often
      has a much shorter path of its own than the rest plan's (``replanned_retargets``).
    * :meth:`set_hedge` (probabilities per cup), before any commit: the robot moves along the
      first (checked) segment of the most probable cup's reach -- typically the arm leaving
      its tucked pose, which the cups' paths share --, or, for a direct reach, base and torso
      toward the probability-weighted mean of the candidates' pre-grasp placements.
    * :meth:`confirm` (cup, affordance) is the user's confirmation: only from then on may the
      hand close, and only on the confirmed cup.
    * :meth:`tick` advances one 240 Hz control tick (reference to the motors, one physics step)
      and returns the phase: ``idle``, ``hedge``, ``reach``, ``approach``, ``wait`` (at the
      grasp pose, waiting for the confirmation), ``close``, ``regrasp`` (a wrap-grasp closed
      without a finger on the body: the hand opens and backs out, then ``reach`` /
      ``approach`` / ``close`` again with another approach, at most ``max_regrasps`` times),
      ``lift``, ``held`` or ``failed``.

    The hand may move from the pre-grasp to the grasp pose before the confirmation
    (``approach_before_confirmation``); it never closes before it.
    """

    def __init__(self, executor: PickExecutor, estimates: list[CupEstimate | None],
                 approach_before_confirmation: bool = True, join_rest_plans: bool = True,
                 replan_retargets: bool = True, replan_work_s: float = 6.0):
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
        self.wrap_to_handle_fallbacks = 0  # wrap goals picked by the handle (no wrap reachable)
        self.n_plans = 0
        self.plan_wall_s = 0.0
        self.violation_ticks = 0
        self.helper: int | None = None
        self._close_ticks = 0
        self._hedge_plans: dict[int, PickPlan | None] = {}
        self._hedge_cup: int | None = None
        self._blends: list[float] = []  # per queued target: the blend at the target before it
        self.regrasps = 0
        self._handle_unplannable: dict[int, str] = {}  # cup -> why its handle-grasp failed to plan
        self._closed_refs: dict[str, float] = {}
        self._open_ticks = 0
        self._rest_dofs = self.traj.position.copy()  # where the session started, at rest
        self._rest_plans: dict[tuple[int, str], PickPlan] = {}  # goals planned from there
        # the planner's experience at the start: remembered via chains and IK seeds
        self._rest_experience = executor.experience()
        self.join_rest_plans = join_rest_plans
        self.joined_plans = 0  # set_goal calls served by joining a rest plan's path
        self.replan_retargets = replan_retargets
        # the planning limit of that second plan (work-counted, as ExecutorConfig.max_plan_work_s):
        # the join is there already, so a search from the moving state is worth only a short one
        self.replan_work_s = replan_work_s
        self.replanned_retargets = 0  # re-targets whose plan from the moving state beat the join
        self._ahead: PlanAhead | None = None  # the rest plans' worker process (plan_ahead)
        self.plans_ahead = 0  # rest plans taken from it
        self.plan_ahead_wall_s = 0.0  # the worker's planning wall time of those

    # ------------------------------------------------------------------ goals
    def _plan(self, cup: int, affordance: str, from_rest: bool = False) -> PickPlan:
        """Plan (cup, affordance) from the current reference (position, velocity, acceleration),
        or with ``from_rest`` from where the session started, at rest."""
        est = self.estimates[cup] if 0 <= cup < len(self.estimates) else None
        t0 = time.perf_counter()
        if from_rest:
            start, moving = self._rest_dofs, (None, None)
        else:
            start = self.traj.position
            moving = self._motion_state()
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
            # no wrap reaches the body between the other cups (seed 500 trial 7): hook the
            # perceived handle instead, as a handle-grasp that cannot be planned falls back to a wrap
            hook = self.ex.plan_pick(est, "handle", start, cup, self.estimates, *moving)
            if hook.success:
                self.wrap_to_handle_fallbacks += 1
                plan = hook
            else:
                self._handle_unplannable[cup] = hook.message
        self.n_plans += 1
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def rest_plan(self, cup: int, affordance: str) -> PickPlan:
        """The plan for (cup, affordance) from the robot at rest where the session started
        (planned once, on first use; by the :meth:`plan_ahead` worker if it has it)."""
        key = (cup, affordance)
        if key not in self._rest_plans:
            t0 = time.perf_counter()
            ahead, answer = self._ahead.take(key) if self._ahead is not None else (False, None)
            plan, effects = answer if ahead else self._rest_plan_now(key)
            self._rest_plans[key] = plan
            for c, why in effects["handle_unplannable"].items():
                self._handle_unplannable.setdefault(c, why)
            self.fallbacks += effects["fallbacks"]
            self.wrap_to_handle_fallbacks += effects["wrap_to_handle_fallbacks"]
            self.n_plans += effects["plans"]
            self.plan_wall_s += time.perf_counter() - t0  # (here: waiting for the worker's answer)
            if ahead:
                self.plans_ahead += 1
                self.plan_ahead_wall_s += effects["wall_s"]
        return self._rest_plans[key]

    def _rest_plan_now(self, key: tuple[int, str]) -> tuple[PickPlan, dict]:
        """Plans ``key`` from rest as a pure function of the session's start: with the
        experience the planner had then (the plan a robot that knew this goal at rest would
        make, whatever was planned since) and no handle marked unplannable yet (the collision
        checker's answers depend on nothing asked before) -- so the :meth:`plan_ahead` worker and
        this process make the same plan. Returns it with what it changed in the session
        (applied by :meth:`rest_plan`)."""
        live_experience, live_handles = self.ex.experience(), self._handle_unplannable
        counts = (self.fallbacks, self.wrap_to_handle_fallbacks, self.n_plans, self.plan_wall_s)
        self.ex.restore_experience(self._rest_experience)
        self._handle_unplannable = {}
        t0 = time.perf_counter()
        try:
            plan = self._plan(*key, from_rest=True)
            effects = {"handle_unplannable": self._handle_unplannable, "fallbacks": self.fallbacks - counts[0],
                       "wrap_to_handle_fallbacks": self.wrap_to_handle_fallbacks - counts[1],
                       "plans": self.n_plans - counts[2], "wall_s": time.perf_counter() - t0}
        finally:
            self.ex.restore_experience(live_experience)
            self._handle_unplannable = live_handles
            self.fallbacks, self.wrap_to_handle_fallbacks, self.n_plans, self.plan_wall_s = counts
        return plan, effects

    def plan_ahead(self, goals: list[tuple[int, str]], order: list[int] = ()) -> None:
        """Starts a worker process that computes the rest plans of ``goals`` (cup, affordance)
        while this process goes on (:class:`control.plan_ahead.PlanAhead`): those of the cups
        in ``order`` first (see :meth:`prefer`), else in the order given; :meth:`rest_plan`
        takes its answers. The plans are the same as without it; only the wall time changes
        (a second core plans). Call once, before any goal is planned."""
        if self._ahead is not None or self.goal is not None or self._rest_plans:
            raise RuntimeError("plan_ahead: call once, before any goal is planned")
        self.ex.checker_for(self.estimates)  # (built here, so the worker inherits it)
        self._ahead = PlanAhead(self._rest_plan_now, goals, order)

    @property
    def planning_ahead(self) -> bool:
        return self._ahead is not None

    def prefer(self, order: list[int]) -> None:
        """The :meth:`plan_ahead` worker's next plans: the cups in ``order`` first, in that order."""
        if self._ahead is not None:
            self._ahead.prefer(order)

    def close(self) -> None:
        """Stops the :meth:`plan_ahead` worker, if any (the session itself holds nothing else)."""
        if self._ahead is not None:
            self._ahead.close()
            self._ahead = None

    def _join_rest_plan(self, cup: int, affordance: str) -> PickPlan | None:
        """The rest plan for (cup, affordance), entered from the current reference at one of
        its corners (the start configuration included: the robot left it along a checked
        segment) that a clear straight segment reaches. Junctions are taken in order of their
        stop-at-every-corner Ruckig duration from the current motion state; each is previewed
        as executed with each via's largest blend whose curve stays clear (``_via_blends``), and
        of the first three that work the shortest previewed reach wins. None if no junction is
        clear."""
        sp = self.rest_plan(cup, affordance)
        if not sp.success:
            return None
        pos = self.traj.position
        if self.traj.finished and np.allclose(pos, self._rest_dofs, atol=1e-9):
            return sp  # still at rest where it was planned
        t0 = time.perf_counter()
        ex, cfg = self.ex, self.ex.cfg
        checker = ex.reach_checker(self.estimates, sp.cup_index)
        m = cfg.min_reach_clearance_m
        v0, a0 = self._preview_state()
        chain = [self._rest_dofs, *sp.reach_targets()]
        clear = [j for j in range(len(chain)) if checker.segment_free(pos, chain[j], m)]
        # the junction whose path (from the current motion state) is shortest first
        clear.sort(key=lambda j: ex.path_duration_s([pos, *chain[j:]], v0, a0))
        # each junction is previewed as executed (each via with the largest blend that stays
        # clear, as in plan_pick); of the first few that work, the one whose reach is shortest
        options: list[tuple[int, int, tuple[float, ...]]] = []  # (ticks, junction, blends)
        for j in clear:
            rest = chain[j:]
            if v0 is None and len(rest) == 1:  # a checked straight segment from rest
                options.append((int(ex.path_duration_s([pos, *rest]) / CONTROL_DT_S), j, ()))
            else:
                ticks, blends = ex._via_blends(checker, pos, v0, a0, rest)
                if ticks:
                    options.append((ticks, j, blends))
            if len(options) >= 3:
                break
        found = None
        if options:
            _, j, blend = min(options)
            found = dataclasses.replace(sp, dofs_via=[d.copy() for d in chain[j:-1]], blend_rad=blend)
        self.plan_wall_s += time.perf_counter() - t0
        return found

    def _plan_from_here(self, cup: int, affordance: str, max_work_s: float, polish_reach: bool = True) -> PickPlan:
        """``plan_pick`` of exactly (cup, affordance) from the current motion state within
        ``max_work_s`` of planning work (no fallback, and a failure marks nothing); with
        ``polish_reach=False`` its reach is left for :meth:`_polish_from_here`."""
        t0 = time.perf_counter()
        plan = self.ex.plan_pick(self.estimates[cup], affordance, self.traj.position, cup, self.estimates,
                                 *self._motion_state(), max_work_s=max_work_s, polish_reach=polish_reach)
        self.n_plans += 1
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def _motion_state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(velocity, acceleration) a plan from the current reference starts with (None at rest)."""
        return (self.traj.velocity, self.traj.acceleration) if not self.traj.finished else (None, None)

    def _preview_state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(velocity, acceleration) a preview of a reach from the current reference starts with
        (None at a standstill, where the preview starts from rest)."""
        moving = not self.traj.finished and bool(np.any(np.abs(self.traj.velocity) > 1e-9))
        return (self.traj.velocity, self.traj.acceleration) if moving else (None, None)

    def _polish_from_here(self, plan: PickPlan) -> PickPlan:
        """:meth:`PickExecutor.polish_reach` of a plan made from the current motion state."""
        t0 = time.perf_counter()
        self.ex.polish_reach(plan, self.estimates, self.traj.position, *self._motion_state())
        self.plan_wall_s += time.perf_counter() - t0
        return plan

    def _cannot_beat(self, plan: PickPlan, ticks: int) -> bool:
        """True if ``plan``'s reach, however it is executed from the current motion state, takes
        more than ``ticks`` control ticks: its slowest dof alone needs longer
        (:func:`control.motion.min_duration_s`, a bound on any path within the limits)."""
        v0, a0 = self._preview_state()
        bound_s = min_duration_s(self.ex.limits, self.traj.position, plan.dofs_pregrasp, v0, a0)
        return bound_s >= (ticks + 2) * CONTROL_DT_S

    def _reach_ticks_from_here(self, plan: PickPlan) -> int:
        """Control ticks ``plan``'s reach takes from the current motion state, previewed as it
        will be executed (its vias with their blends); 0 if that execution does not stay clear."""
        ex = self.ex
        v0, a0 = self._preview_state()
        ticks, _ = ex._preview_clear(ex.reach_checker(self.estimates, plan.cup_index), self.traj.position,
                                     v0, a0, plan.reach_targets(), plan.blend_rad, ex.cfg.min_plan_clearance_m)
        return ticks

    def set_goal(self, cup: int, affordance: str) -> bool:
        """Head for (cup, affordance); True when a plan was found."""
        if self.phase in ("close", "lift", "held"):
            return False  # the hand is closing or holding: too late to change
        if self.goal == (cup, affordance) and self.plan is not None:
            return True
        plan = None
        if self.join_rest_plans and self.phase not in ("approach", "wait"):  # (beside another cup: back out, plan anew)
            at_rest = self.traj.finished and np.allclose(self.traj.position, self._rest_dofs, atol=1e-9)
            early = None
            if not at_rest and self.replan_retargets and self._ahead is not None \
                    and (cup, affordance) not in self._rest_plans:
                # the plan from here first, while the plan_ahead worker finishes the rest plan
                # (a pure function of the state; what it leaves in the planner's experience is
                # put there only if and when it is used, below: the order changes no plan)
                before = self.ex.experience()
                self.prefer([cup])
                early = (self._plan_from_here(cup, affordance, self.replan_work_s, polish_reach=False),
                         self.ex.experience())
                self.ex.restore_experience(before)
            plan = joined = self._join_rest_plan(cup, affordance)
            if plan is None and at_rest:
                plan = self._rest_plans[(cup, affordance)]  # failed from here already: the same search again would too
            elif plan is not None and not at_rest and self.replan_retargets:
                # a re-target: the rest plan's path is the one a robot at rest would take, but
                # the arm is already out of its tucked pose, from where a plan of its own is often
                # much shorter (seed 100 trial 7: the reach ends at 3.4 s instead of 5.2 s); the
                # faster of the two, both previewed as executed from this motion state
                t_join = self._reach_ticks_from_here(plan)
                if early is not None and plan.affordance == affordance:
                    fresh, experience = early
                    self.ex.restore_experience(experience)
                else:
                    fresh = self._plan_from_here(cup, plan.affordance, self.replan_work_s, polish_reach=False)
                # a reach that cannot beat the join's however it is executed loses to it, polished
                # or not: its polish (straightening, blend previews: about half a plan's work) is skipped
                can_win = fresh.success and not (t_join and self._cannot_beat(fresh, t_join))
                if can_win:
                    self._polish_from_here(fresh)
                t_fresh = self._reach_ticks_from_here(fresh) if can_win else 0
                if t_fresh and (not t_join or t_fresh < t_join):
                    plan = fresh
                    self.replanned_retargets += 1
            if plan is not None and plan is joined and not at_rest:
                self.joined_plans += 1
        if plan is None:
            plan = self._plan(cup, affordance)
        old = self.plan
        if not plan.success:
            self.message = plan.message
            if self.confirmed:
                self.phase = "failed"
            return False
        queue, blends = plan.reach_targets(), list(plan.blend_rad)
        if old is not None and self.phase in ("approach", "wait"):
            queue = [old.dofs_pregrasp, *queue]  # back out to the old pre-grasp first
            blends = [0.0] * (len(queue) - 1)  # (the preview did not include the back-out)
        try:
            self.traj.set_target(queue[0])
        except PlanningError as exc:  # keep the current motion
            self.message = str(exc)
            if self.confirmed:
                self.phase = "failed"
            return False
        self.goal, self.plan, self.queue, self._blends = (cup, affordance), plan, queue[1:], blends
        self.phase = "reach"
        return True

    def set_hedge(self, probabilities: dict[int, float]) -> None:
        """Before any commit: move toward what serves the likely cups.

        Each candidate cup's wrap pick is planned once from the start. If the most probable
        cup's reach begins with a via configuration (typically the arm leaving its tucked pose,
        shared by the cups' paths), the robot moves there: the collision-checked first segment
        of that path, so a later ``set_goal`` re-plans from a robot that is already on its way.
        Otherwise (a direct reach) base and torso move toward the probability-weighted mean of
        the candidates' pre-grasp placements, the arm kept as it is. The target only changes
        when the most probable cup does."""
        if self.goal is not None or self.phase not in ("idle", "hedge"):
            return
        for cup in probabilities:
            if cup not in self._hedge_plans:
                plan = self.rest_plan(cup, "wrap")  # (from the start, at rest: shared with set_goal's joins)
                self._hedge_plans[cup] = plan if plan.success else None
        w = {c: p_ for c, p_ in probabilities.items() if self._hedge_plans.get(c) is not None}
        total = sum(w.values())
        if total <= 0:
            return
        best = max(w, key=w.get)
        if self.phase == "hedge" and self._hedge_cup == best:
            return
        plan = self._hedge_plans[best]
        if plan.dofs_via and self.phase == "idle":  # the first segment was checked from this start
            target = plan.dofs_via[0].copy()
        else:
            target = self.traj.position.copy() if self.traj.finished else self.traj.target.copy()
            mean = sum(p_ * self._hedge_plans[c].dofs_pregrasp[:4] for c, p_ in w.items()) / total
            if self.phase == "hedge" and self._hedge_cup is not None and self._hedge_plans[self._hedge_cup].dofs_via:
                return  # already on the first via of another cup's path: stay on that checked segment
            target[:4] = mean  # base x, y, yaw and torso; the arm stays as it is
        self.traj.set_target(np.clip(target, self.ex.kin.lower, self.ex.kin.upper))
        self._hedge_cup = best
        self.phase = "hedge"

    def confirm(self, cup: int, affordance: str) -> bool:
        """The user's confirmation: from now on the hand may close, and only on ``cup``.

        Re-targets first if the current goal is another cup or another affordance (a handle
        goal that fell back to a wrap-grasp of the same cup stays). If the confirmed cup
        cannot be planned for, the session fails: it never grasps an unconfirmed cup."""
        self.confirmed = True
        try:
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
        finally:
            self.close()  # the goal is final: no other rest plan is needed (the worker's core is free again)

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
        if self.phase == "reach" and self.queue and blend_due(self.traj, self._blends[0]):
            self._next_target()  # pass the via configuration without stopping
        elif self.phase == "reach" and s.finished:
            if self.queue:
                self._next_target()
            elif self.confirmed or self.approach_early:
                self.traj.set_target(self.plan.dofs_grasp)
                self.phase = "approach"
        elif self.phase == "approach" and s.finished:
            self.phase = "wait"
        if self.phase == "wait" and self.confirmed:
            self.phase, self._close_ticks = "close", 0
            ex.reset_close()
        if self.phase == "close":
            n_close = max(1, int(ex.cfg.hand_close_s / CONTROL_DT_S))
            self._close_ticks += 1
            a = min(1.0, self._close_ticks / n_close)
            cup_body = ex.cup_body_near(self.estimates[self.plan.cup_index])
            self.fingers = ex.close_fingers(self.fingers, a, cup_body)
            if self._close_ticks >= n_close + int(ex.cfg.hand_settle_s / CONTROL_DT_S):
                self._try_attach()
                if self.helper is None and self.plan.affordance == "wrap" and self.regrasps < ex.cfg.max_regrasps:
                    t0 = time.perf_counter()
                    new = ex.plan_regrasp(self.plan, self.estimates, cup_body)
                    self.plan_wall_s += time.perf_counter() - t0
                    self.n_plans += 1
                    if new is not None:  # open while backing out, then reach and approach anew
                        return self._begin_regrasp(new, [self.plan.dofs_pregrasp])
                self.traj.set_target(self.plan.dofs_lift)
                self.phase = "lift"
        elif self.phase == "regrasp":
            n_open = max(1, int(ex.cfg.hand_open_s / CONTROL_DT_S))
            self._open_ticks += 1
            a = min(1.0, self._open_ticks / n_open)
            self.fingers = {n: (1 - a) * self._closed_refs[n] + a * ex.finger_open[n] for n in self._closed_refs}
            if s.finished and self._open_ticks >= n_open:
                self._next_target()
                self.phase = "reach"
        elif self.phase == "lift":
            self._try_attach()
            if s.finished and self.helper is None and self.plan.affordance == "handle" \
                    and self.regrasps < ex.cfg.max_regrasps:
                # the handle hook caught nothing, not even while lifting: go back down the lift
                # and out along the approach, then wrap the same cup's body instead -- not with the
                # handle in the fingers' way (they close on it: seed 300 trial 6) -- or, if no such
                # wrap is reachable, hook the handle with the other hand form (seed 200 trial 1: the
                # inverted hook's index finger passed over a low handle; the upright one holds it)
                t0 = time.perf_counter()
                est = self.estimates[self.plan.cup_index]
                new = ex.plan_pick(est, "wrap", self.plan.dofs_pregrasp, self.plan.cup_index, self.estimates,
                                   skip_handle_in_the_way=True)
                if not new.success and self.plan.grasp.hook:
                    new = ex.plan_pick(est, "handle", self.plan.dofs_pregrasp, self.plan.cup_index, self.estimates,
                                       exclude_hooks=(self.plan.grasp.hook,))
                self.plan_wall_s += time.perf_counter() - t0
                self.n_plans += 1
                if new.success:
                    self.fallbacks += new.affordance == "wrap"
                    return self._begin_regrasp(new, [self.plan.dofs_grasp, self.plan.dofs_pregrasp])
            if s.finished:
                self.phase = "held"
        return self.phase

    def _begin_regrasp(self, new: PickPlan, back_out: list[np.ndarray]) -> str:
        """Open the hand while moving back through ``back_out`` (the old plan's poses), then
        reach and approach ``new``."""
        self.regrasps += 1
        self._closed_refs, self._open_ticks = dict(self.fingers), 0
        self.traj.set_target(back_out[0])
        self.plan, self.queue = new, [*back_out[1:], *new.reach_targets()]
        self._blends = [0.0] * len(self.queue)
        self.phase = "regrasp"
        return self.phase

    def _next_target(self) -> None:
        self.traj.set_target(self.queue.pop(0))
        self._blends.pop(0)

    def summary(self) -> dict:
        return {"phase": self.phase, "message": self.message, "plans": self.n_plans,
                "plan_wall_s": round(self.plan_wall_s, 3), "handle_to_wrap_fallbacks": self.fallbacks,
                "wrap_to_handle_fallbacks": self.wrap_to_handle_fallbacks,
                "limit_violation_ticks": self.violation_ticks, "grasp_helper_engaged": self.helper is not None,
                "regrasps": self.regrasps, "joined_rest_plans": self.joined_plans,
                "replanned_retargets": self.replanned_retargets,
                "plans_ahead": self.plans_ahead, "plan_ahead_wall_s": round(self.plan_ahead_wall_s, 3),
                "reach_vias": len(self.plan.dofs_via) if self.plan is not None else None,
                "blend_rad": list(self.plan.blend_rad) if self.plan is not None else None,
                "goal": list(self.goal) if self.goal else None}
