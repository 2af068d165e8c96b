"""The planner's collision model of what the robot knows (Coal, on a Pinocchio model of TIAGo)."""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Callable

import coal
import numpy as np
import pinocchio as pin

from control.base_drive import drive_legs
from control.kinematics import ARM_JOINT_NAMES, HAND_FRAME, N_DOF
from control.obstacles import known_obstacles
from control.perception import CupEstimate

MAX_REMEMBERED_ANSWERS = 200_000  # clearance answers a checker keeps (~60 MB at most; an episode asks < 100k)
# How far the hand's collision elements can lie from where a grasp pose puts them once the IK has
# solved for it: the IK stops within 0.1 mm and 1e-3 rad, and the elements lie within 0.18 m of
# the hand frame (0.28 mm); a hand that comes closer than the clearance minus this to an obstacle
# at the exact grasp pose comes closer than the clearance at the solved one.
HAND_POSE_TOLERANCE_M = 0.001
# A distance between the arm (arm_3 outward) or hand and the robot's own base, torso or head
# counts this much more than one to an obstacle: a reach keeps 1.5 cm from the robot's body
# (2.5 from obstacles), an approach or lift 5 mm (PyBullet loads TIAGo without self-collision,
# so nothing else would stop the arm passing through its own torso). A check whose minimum is
# under the slack (the session's way back, 5 mm) counts the body as is: with the slack it would
# let the palm 5 mm into the torso column.
SELF_SLACK_M = 0.01


@dataclasses.dataclass(frozen=True)
class Wrist:
    """The forearm's last links with the hand frame held at a pose (``ClearanceChecker.forearm_blocked``):
    arm_6 turns with arm_7 only, arm_5 with arm_6 and arm_7, both about axes through the wrist
    centre (the two joints' common origin)."""

    joints: tuple[int, int, int]  # Pinocchio joint ids of arm_5, arm_6, arm_7
    placements: tuple[pin.SE3, pin.SE3]  # arm_6's and arm_7's joint placements in their parent joints
    limits_rad: tuple[tuple[float, float], ...]  # (lower, upper) of arm_6 and arm_7
    reach_m: dict[str, float]  # per link ("arm_5", "arm_6"): how far its points lie from the wrist centre

    def arm6_joint(self, joint7: pin.SE3, q7: float) -> pin.SE3:
        """World placement of the arm_6 joint (the arm_6 link's frame) when the arm_7 joint's
        frame is ``joint7`` and arm_7 is at ``q7``."""
        return joint7 * (self.placements[1] * pin.SE3(pin.utils.rotate("z", q7), np.zeros(3))).inverse()

    def arm5_joint(self, joint6: pin.SE3, q6: float) -> pin.SE3:
        """World placement of the arm_5 joint (the arm_5 link's frame) when the arm_6 joint's
        frame is ``joint6`` and arm_6 is at ``q6``."""
        return joint6 * (self.placements[0] * pin.SE3(pin.utils.rotate("z", q6), np.zeros(3))).inverse()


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
        obstacles = known_obstacles(table_front_x_m, table_size_m, table_top_z_m, cups)
        self._floor = len(obstacles) - 1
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
        # the arm's distal links and the hand against the robot's own base, torso and head
        self._self_pairs = []  # (distal element, body element, pair index)
        for i in np.flatnonzero(self._distal_element):
            for j in np.flatnonzero(self._body_element):
                self.gmodel.addCollisionPair(pin.CollisionPair(int(j), int(i)))
                self._self_pairs.append((int(i), int(j), n_pairs))
                n_pairs += 1
        self._self_i = np.array([i for i, _, _ in self._self_pairs], int)
        link = [go.name.rsplit("_", 1)[0] for go in self.gmodel.geometryObjects]  # "arm_5_link_0" -> "arm_5_link"
        self.self_link_pairs = sorted({(link[i], link[j]) for i, j, _ in self._self_pairs})  # (arm / hand, body)
        self._self_j = np.array([j for _, j, _ in self._self_pairs], int)
        self._self_radius_i = self._radius_margin[self._self_i, 0]  # (bounding sphere + mesh margin per pair)
        self._self_radius_j = self._radius_margin[self._self_j, 0]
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
        # called after every clearance() with (checker, dofs, query_m, with_target, answer):
        # what a benchmark counts or records, without patching this class
        self.query_observers: list[Callable] = []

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
        # self-collision: elements the torso and base carry, and the arm's from arm_3 outward
        body_joints = {m.getJointId("root_joint"), m.getJointId("torso_lift_joint")}
        distal_joints = {m.getJointId(f"arm_{k}_joint") for k in range(3, 8)}
        self._body_element = np.array([j in body_joints for j in joints])
        # (not the fingers: the tucked arm's little finger lies within 3 mm of the torso's convex
        # hull, and the palm and wrist around them come first anyway)
        names = [go.name for go in self.gmodel.geometryObjects]
        self._distal_element = np.array([j in distal_joints and (not n.startswith("hand_") or n.startswith("hand_palm"))
                                         for j, n in zip(joints, names)])
        hand = m.frames[m.getFrameId(HAND_FRAME)]
        self._joint_in_hand = hand.placement.inverse()  # the hand's parent joint, seen from the hand frame
        self._hand_elements = np.flatnonzero(self._element_joint == hand.parentJoint)  # wrist, palm, fingers
        # the forearm's links below the wrist: arm_6 turns with arm_7 only, arm_5 with arm_6 and
        # arm_7, both about axes through the wrist centre (the two joints' common origin), so
        # with the hand frame at a pose they move only with those two joints (forearm_blocked)
        j5, j6, j7 = (m.getJointId(f"arm_{k}_joint") for k in (5, 6, 7))
        if hand.parentJoint != j7 or np.linalg.norm(m.jointPlacements[j7].translation) > 1e-12:
            raise ValueError("the checker expects the hand frame on arm_7_joint, at the wrist centre")
        self._subset_elements = {"hand": self._hand_elements, "arm_5": np.flatnonzero(self._element_joint == j5),
                                 "arm_6": np.flatnonzero(self._element_joint == j6)}
        # how far each of those links' points can lie from the wrist centre (its bounding spheres' reach)
        wrist_in_j5 = m.jointPlacements[j6].translation
        reach_m = {name: float(max((np.linalg.norm(self._centre_h[g, :3] - w) + self._radius_margin[g, 0]
                                    for g in self._subset_elements[name]), default=0.0))
                   for name, w in (("arm_5", wrist_in_j5), ("arm_6", np.zeros(3)))}
        self._wrist = Wrist(
            joints=(j5, j6, j7), placements=(m.jointPlacements[j6].copy(), m.jointPlacements[j7].copy()),
            limits_rad=tuple((float(m.lowerPositionLimit[m.joints[j].idx_q]), float(m.upperPositionLimit[m.joints[j].idx_q]))
                             for j in (j6, j7)),
            reach_m=reach_m)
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

    def clearance(self, dofs: np.ndarray, query_m: float = 0.1, with_target: bool = True,
                  self_slack_m: float = SELF_SLACK_M) -> float:
        """Smallest robot-obstacle distance, at most ``query_m``; distances to the target cup
        count ``target_slack_m`` more (the hand must come close to the cup it is about to grasp),
        those to the robot's own base, torso and head ``self_slack_m`` more.

        The obstacles never move, so an answer is remembered per (configuration, query): a plan
        asks ~45 % of its questions more than once (segment ends shared by chains and grasp
        candidates). ``n_queries`` counts every question, remembered or not, so the work-counted
        planning limit, and with it every plan, is the same as without the memory."""
        self.n_queries += 1
        dofs = np.asarray(dofs, float)
        answer = self._clearance(dofs, query_m, with_target, self_slack_m)
        for observe in self.query_observers:
            observe(self, dofs, query_m, with_target, answer)
        return answer

    def _clearance(self, dofs: np.ndarray, query_m: float, with_target: bool, self_slack_m: float) -> float:
        key = (dofs.tobytes(), query_m, with_target, self._target_role, self.target_slack_m, self_slack_m)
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
        best = self._nearest(None, centre, None, query_m, with_target)
        best = self._self_nearest(centre, best, self_slack_m)
        self._remember(key, best)
        return best

    def _self_nearest(self, centre: np.ndarray, best: float, slack_m: float = SELF_SLACK_M) -> float:
        """``best`` or, if smaller, the arm's / hand's distance to the robot's own base, torso
        and head plus ``slack_m`` (pairs whose bounding spheres cannot beat ``best`` skipped);
        the elements placed by the last forward kinematics."""
        apart = centre[self._self_i] - centre[self._self_j]
        gap = np.sqrt((apart * apart).sum(axis=1))  # (np.linalg.norm's own sum, without its wrapper)
        bound = gap - self._self_radius_i - self._self_radius_j + slack_m
        order = np.flatnonzero(bound < best)
        if not len(order):
            return best
        pin.updateGeometryPlacements(self.model, self.data, self.gmodel, self.gdata)
        for n in order[np.argsort(bound[order], kind="stable")]:
            if bound[n] >= best:
                break
            i, j, pair = self._self_pairs[n]
            best = min(best, self._exact_distance(pair) - self._margin[i] - self._margin[j] + slack_m)
        return float(best)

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
        # the largest per-axis gap is at most the bound below (exactly so in floating point:
        # sqrt(x * x) == x), so only the pairs it leaves under query_m need the bound itself
        top = e.max(axis=0)
        offset = offsets[subset]
        rows, obstacles = np.nonzero(top + offset < query_m)
        best = query_m
        if len(rows):
            bound = np.sqrt(np.square(np.maximum(e[:, rows, obstacles], 0.0)).sum(axis=0))  # outside the box
            bound += np.minimum(top[rows, obstacles], 0.0)  # inside it
            bound += offset[rows, obstacles]
            near = bound < query_m
            rows, obstacles, bound = rows[near], obstacles[near], bound[near]
            if joint is None:
                pin.updateGeometryPlacements(self.model, self.data, self.gmodel, self.gdata)
            for n in np.argsort(bound, kind="stable"):
                if bound[n] >= best:
                    break  # no pair left can come closer
                g, k = (rows[n] if elements is None else int(elements[rows[n]])), obstacles[n]
                if joint is not None:
                    self.gdata.oMg[g] = joint * self._element_placement[g]
                best = min(best, self._exact_distance(int(self._pair[g, k])) - self._margin[g] + slack[k])
        if key is not None:
            self._remember(key, best)
        return float(best)

    def _exact_distance(self, pair: int) -> float:
        """Coal's distance of collision pair ``pair`` (elements as last placed), started from
        Coal's default guess (see __init__)."""
        request = self._requests[pair]
        request.cached_support_func_guess, request.cached_gjk_guess = self._support_guess0, self._gjk_guess0
        return pin.computeDistance(self.gmodel, self.gdata, pair).min_distance

    def _remember(self, key: tuple, answer: float) -> None:
        """Keeps ``answer`` under ``key`` (the memory is emptied when it is full)."""
        if len(self._answers) >= MAX_REMEMBERED_ANSWERS:
            self._answers.clear()
        self._answers[key] = float(answer)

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

    def hand_obstacle(self, hand_pose: pin.SE3, query_m: float = 0.1, with_target: bool = True) -> str | None:
        """The role (``table``, ``cupK``, ``floor``) of the obstacle nearest the hand's elements with
        the hand frame at ``hand_pose``, None beyond ``query_m``: a failure's diagnosis (exhaustive,
        neither counted nor remembered, so no plan changes with it)."""
        joint, (slack, _) = hand_pose * self._joint_in_hand, self._slack(with_target)
        best, role = query_m, None
        for g in (int(i) for i in self._hand_elements):
            self.gdata.oMg[g] = joint * self._element_placement[g]
            for k in np.flatnonzero(self._has_pair[g] & np.isfinite(slack)):
                d = self._exact_distance(int(self._pair[g, k])) - self._margin[g] + slack[k]
                if d < best:
                    best, role = d, self.roles[k]
        return role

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
        wrist = self._wrist
        (lo6, hi6), (lo7, hi7) = wrist.limits_rad
        reach5, reach6 = wrist.reach_m["arm_5"], wrist.reach_m["arm_6"]
        joint7 = hand_pose * self._joint_in_hand
        arm6_at: dict[float, tuple[float, pin.SE3]] = {}  # arm_6 link distance and joint placement, per arm_7 angle

        def distances(q6: float, q7: float) -> tuple[float, float]:
            if q7 not in arm6_at:
                joint6 = wrist.arm6_joint(joint7, q7)
                arm6_at[q7] = (self._link_distance("arm_6", joint6, query_m, with_target), joint6)
            d6, joint6 = arm6_at[q7]
            return self._link_distance("arm_5", wrist.arm5_joint(joint6, q6), query_m, with_target), d6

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
                     resolution: float = 0.06, with_target: bool = True,
                     self_slack_m: float = SELF_SLACK_M, max_samples: int | None = None) -> bool:
        """True if every sample (at most ``resolution`` rad / m apart) clears the obstacles
        (the robot's own body counting ``self_slack_m`` more).

        Samples are visited coarse-to-fine (end points, then bisection order), so a blocked
        segment is usually rejected after a few queries. ``max_samples``: only the first that
        many (a quick rejection: False means blocked, True only not rejected yet).

        The path checked is the one the robot executes: where the base would move sideways,
        its turn, drive and turn (:func:`control.base_drive.drive_legs`), each leg so."""
        d0, d1 = np.asarray(d0, float), np.asarray(d1, float)
        legs = drive_legs(d0, d1) if len(d0) == N_DOF else [(d0, d1)]
        if len(legs) > 1:
            return all(self.segment_free(a, b, min_clearance_m, resolution, with_target, self_slack_m, max_samples)
                       for a, b in legs)
        n = max(2, int(np.ceil(np.max(np.abs(d1 - d0)) / resolution)) + 1)
        q = min_clearance_m + 0.01
        for k in bisection_order(n)[:max_samples]:
            s = k / (n - 1)
            if self.clearance(d0 + (d1 - d0) * s, query_m=q, with_target=with_target,
                              self_slack_m=self_slack_m) < min_clearance_m:
                return False
        return True

    @property
    def n_remembered(self) -> int:
        """Answers in the memory (those computed since it was last emptied)."""
        return len(self._answers)

    def forget(self) -> None:
        """Empties the memory of answers (a benchmark replaying questions computes each again)."""
        self._answers.clear()

    def close(self) -> None:
        """Frees the remembered answers (the model itself holds no external resource)."""
        self._answers.clear()


def bisection_order(n: int) -> list[int]:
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
