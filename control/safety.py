"""The safety monitor: every control tick of every pick, read from the simulator.

Per tick (:meth:`SafetyMonitor.tick`, after the physics step):

* **limits** -- the commanded reference against the Ruckig limits (position, velocity,
  acceleration, jerk), the *measured* torso and arm positions against the URDF limits (within
  ``joint_limit_tol_rad``) and their measured velocities against the URDF velocity limits (within
  ``velocity_tol`` of them): a tick breaking any of these is one limit violation;
* **tracking error** -- measured minus commanded, arm (rad) and torso (m) (the maxima are reported,
  and a tick above ``max_tracking_error_rad`` / ``max_torso_tracking_error_m`` is a violation too: the robot is then not where the
  checked plan put it);
* **collisions** -- PyBullet's contacts of the robot (penetration or touch, distance <= 0) with
  the table (top and legs), with any cup other than the one being grasped, with the distractors,
  and between the arm / hand and the base, torso and head (self-collision; TIAGo is loaded
  without PyBullet's self-collision, so those pairs are asked directly where their bounding boxes
  meet): a tick with any is one collision;
* **the base** -- its measured pose (PyBullet's) against the last tick's: the speed sideways in
  its own frame (a differential drive such as TIAGo's PMB2 has none; above ``max_base_lateral_mps``
  a tick is a violation), the forward speed and the yaw rate (their maxima are reported);
* **clearances** -- the smallest distance of the robot to the table and to the other cups
  (PyBullet ``getClosestPoints``, asked only for the robot links whose bounding boxes come within
  ``query_m`` of the obstacle; farther than that reads as ``query_m``).

Nothing here changes the motion: a violation or a collision is counted, named in
``report()["events"]`` (the first few, with the tick and the phase) and so never silent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from control.kinematics import ARM_JOINT_NAMES, TiagoKinematics
from control.motion import CONTROL_DT_S, MotionLimits

SELF_ARM_LINKS = ("arm_4_link", "arm_5_link", "arm_6_link", "arm_7_link", "wrist_ft_link", "hand_palm_link")
SELF_BODY_LINKS = ("base_link", "torso_fixed_column_link", "torso_fixed_link", "torso_lift_link", "head_1_link",
                   "head_2_link")
MAX_EVENTS = 20


@dataclass
class SafetyConfig:
    joint_limit_tol_rad: float = 1e-3  # measured joints may overshoot a position limit by this much
    velocity_tol: float = 0.05  # measured joint speed may exceed the URDF limit by this fraction
    max_tracking_error_rad: float = 0.1  # arm: beyond it the robot is off its checked path
    max_torso_tracking_error_m: float = 0.02
    query_m: float = 0.05  # clearances farther than this read as this
    contact_m: float = 0.0  # a contact at this distance or closer is a collision
    max_base_lateral_mps: float = 1e-9  # the base's measured sideways speed: 0 but for rounding (~1e-14 seen)


class SafetyMonitor:
    """Watches one pick in ``scene`` (a reset :class:`sim.scene.TableScene`)."""

    def __init__(self, scene, kin: TiagoKinematics, limits: MotionLimits, cfg: SafetyConfig | None = None):
        self.scene, self.client, self.robot, self.limits = scene, scene.client, scene.robot, limits
        self.cfg = cfg or SafetyConfig()
        r = self.robot
        self._joints = [r.joint_index[n] for n in ARM_JOINT_NAMES]
        self._lower, self._upper = kin.lower[3:].copy(), kin.upper[3:].copy()
        self._urdf_speed = np.array([r.joint_limits[n][3] for n in ARM_JOINT_NAMES])
        self._max_speed = self._urdf_speed * (1 + self.cfg.velocity_tol)
        legs = list(getattr(scene, "table_leg_ids", []))
        self._table_bodies = [scene.table_id, *legs]
        self._table_boxes = {b: p.getAABB(b, physicsClientId=scene.client) for b in self._table_bodies}  # (static)
        self._cup_bodies = {c.body_id: c.index for c in scene.cups}
        self._distractors = set(getattr(scene, "distractor_ids", []))
        names = {j: n for n, j in r.link_index.items()}
        self._link_name = names
        arm = [r.link_index[n] for n in SELF_ARM_LINKS if n in r.link_index]
        body = [r.link_index[n] for n in SELF_BODY_LINKS if n in r.link_index]
        self._self_links = arm + body  # each link's box read once a tick; pairs index into this list
        self._self_a = np.repeat(np.arange(len(arm)), len(body))
        self._self_b = len(arm) + np.tile(np.arange(len(body)), len(arm))
        self.grasped_body: int | None = None
        self.n_ticks = self.limit_violations = self.collisions = 0
        self.max_tracking_error = self.max_torso_tracking_error_m = self.max_velocity_ratio = 0.0
        self.min_table_clearance_m = self.min_other_cup_clearance_m = self.cfg.query_m
        self.base_lateral_speed_max_mps = self.base_forward_speed_max_mps = self.base_yaw_rate_max_radps = 0.0
        self._base_before = self._base_pose()
        self.violation_kinds: set[str] = set()
        self.touched: set[str] = set()
        self.events: list[str] = []

    def set_grasped(self, cup_body: int | None) -> None:
        """The cup the robot is going for (its contacts and distance are not counted)."""
        self.grasped_body = cup_body

    # ------------------------------------------------------------------ per tick
    def tick(self, sample, phase: str) -> None:
        """Check the state after the physics step that executed ``sample`` (a
        :class:`control.motion.MotionSample`, the commanded reference)."""
        self.n_ticks += 1
        kinds = self._limit_kinds(sample)
        if kinds:
            self.limit_violations += 1
            self.violation_kinds.update(kinds)
            self._event(f"limit {', '.join(sorted(kinds))}", phase)
        touched = self._contacts()
        if touched:
            self.collisions += 1
            self.touched.update(touched)
            self._event(f"contact with {', '.join(sorted(touched))}", phase)
        self._clearances()

    def _limit_kinds(self, sample) -> list[str]:
        kinds = self.limits.violations(sample.position, sample.velocity, sample.acceleration, sample.jerk)
        if self._base_speeds() > self.cfg.max_base_lateral_mps:
            kinds.append("base:lateral_speed")
        states = p.getJointStates(self.robot.body_id, self._joints, physicsClientId=self.client)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        tol = self.cfg.joint_limit_tol_rad
        kinds += [f"{ARM_JOINT_NAMES[i]}:measured_position"
                  for i in np.flatnonzero((q < self._lower - tol) | (q > self._upper + tol))]
        kinds += [f"{ARM_JOINT_NAMES[i]}:measured_velocity" for i in np.flatnonzero(np.abs(qd) > self._max_speed)]
        self.max_velocity_ratio = max(self.max_velocity_ratio, float(np.max(np.abs(qd) / self._urdf_speed)))
        err = np.abs(q - np.asarray(sample.position)[3:])
        self.max_torso_tracking_error_m = max(self.max_torso_tracking_error_m, float(err[0]))
        self.max_tracking_error = max(self.max_tracking_error, float(err[1:].max()))
        if err[1:].max() > self.cfg.max_tracking_error_rad:
            kinds.append("arm:tracking_error")
        if err[0] > self.cfg.max_torso_tracking_error_m:
            kinds.append("torso_lift_joint:tracking_error")
        return kinds

    def _base_pose(self) -> np.ndarray:
        """(x, y, yaw) of the robot's base as the simulator has it."""
        xyz, quat = p.getBasePositionAndOrientation(self.robot.body_id, physicsClientId=self.client)
        return np.array([xyz[0], xyz[1], p.getEulerFromQuaternion(quat)[2]])

    def _base_speeds(self) -> float:
        """This tick's measured base motion (the maxima kept); returns its speed sideways."""
        now, before = self._base_pose(), self._base_before
        self._base_before = now
        dx, dy = now[:2] - before[:2]
        c, s = np.cos(before[2]), np.sin(before[2])  # (the heading the tick began with)
        lateral, forward = abs(-s * dx + c * dy) / CONTROL_DT_S, abs(c * dx + s * dy) / CONTROL_DT_S
        yaw_rate = abs(np.arctan2(np.sin(now[2] - before[2]), np.cos(now[2] - before[2]))) / CONTROL_DT_S
        self.base_lateral_speed_max_mps = max(self.base_lateral_speed_max_mps, float(lateral))
        self.base_forward_speed_max_mps = max(self.base_forward_speed_max_mps, float(forward))
        self.base_yaw_rate_max_radps = max(self.base_yaw_rate_max_radps, float(yaw_rate))
        return float(lateral)

    def _contacts(self) -> set[str]:
        """What the robot touches that it must not (names), from this step's contacts."""
        out = set()
        c, rid, touch = self.client, self.robot.body_id, self.cfg.contact_m
        for q in p.getContactPoints(bodyA=rid, physicsClientId=c):
            body = q[2]
            if q[8] > touch or body == rid or body == self.grasped_body:
                continue
            if body in self._table_bodies:
                out.add("table")
            elif body in self._cup_bodies:
                out.add(f"cup {self._cup_bodies[body]}")
            elif body in self._distractors:
                out.add("distractor")
        boxes = np.array([p.getAABB(rid, link, physicsClientId=c) for link in self._self_links])  # (links, 2, 3)
        lo, hi = boxes[:, 0], boxes[:, 1]
        a, b = self._self_a, self._self_b  # (indices into _self_links)
        meet = np.all((lo[a] - touch <= hi[b]) & (lo[b] - touch <= hi[a]), axis=1)
        for n in np.flatnonzero(meet):
            la, lb = self._self_links[a[n]], self._self_links[b[n]]
            if any(q[8] <= touch for q in p.getClosestPoints(rid, rid, touch, linkIndexA=la, linkIndexB=lb,
                                                             physicsClientId=c)):
                out.add(f"self ({self._link_name[la]} / {self._link_name[lb]})")
        return out

    def _clearances(self) -> None:
        q = self.cfg.query_m
        for body in self._table_bodies:
            self.min_table_clearance_m = min(self.min_table_clearance_m, self._distance(body, q))
        for body in self._cup_bodies:
            if body != self.grasped_body:
                self.min_other_cup_clearance_m = min(self.min_other_cup_clearance_m, self._distance(body, q))

    def _distance(self, body: int, query_m: float) -> float:
        """Smallest robot-``body`` distance, at most ``query_m``: only the robot links whose
        bounding boxes come within ``query_m`` of the body's are asked (a broad-phase query)."""
        c, rid = self.client, self.robot.body_id
        lo, hi = self._table_boxes[body] if body in self._table_boxes else p.getAABB(body, physicsClientId=c)
        near = p.getOverlappingObjects([v - query_m for v in lo], [v + query_m for v in hi], physicsClientId=c) or ()
        best = query_m
        for b, link in near:
            if b != rid:
                continue
            for q in p.getClosestPoints(rid, body, query_m, linkIndexA=link, physicsClientId=c):
                best = min(best, q[8])
        return float(best)

    def _event(self, what: str, phase: str) -> None:
        if len(self.events) < MAX_EVENTS:
            self.events.append(f"t {self.scene.t_s:.3f} s ({phase}): {what}")

    # ------------------------------------------------------------------ report
    def report(self) -> dict:
        """The episode's ``"safety"`` entry (docs/control.md)."""
        return {"limit_violations": int(self.limit_violations), "collisions": int(self.collisions),
                "max_tracking_error_rad": float(self.max_tracking_error),
                "max_torso_tracking_error_m": float(self.max_torso_tracking_error_m),
                "max_velocity_ratio": float(self.max_velocity_ratio),
                "min_table_clearance_m": float(self.min_table_clearance_m),
                "min_other_cup_clearance_m": float(self.min_other_cup_clearance_m),
                "base_lateral_speed_max_mps": float(self.base_lateral_speed_max_mps),
                "base_forward_speed_max_mps": float(self.base_forward_speed_max_mps),
                "base_yaw_rate_max_radps": float(self.base_yaw_rate_max_radps),
                "violation_kinds": sorted(self.violation_kinds), "touched": sorted(self.touched),
                "events": list(self.events), "ticks": int(self.n_ticks)}
