"""The planner's collision model rebuilt in PyBullet: the reference the Coal checker is held to.

``control.checker.ClearanceChecker`` computes robot-obstacle distances with Coal on a Pinocchio
model of the simulation URDF. :class:`PyBulletClearance` answers the same question the plain
way: the simulation's TIAGo (``sim.robot.Tiago``, the same URDF and load posture) and the
checker's obstacles in a PyBullet client of their own, one ``getClosestPoints`` call per
obstacle, the target's slack added, the floor counted for the arm and hand only, capped at the
query radius, and the arm / hand against the robot's own body (the checker's self pairs, with its
self slack). Used by ``tests/control/test_planning.py`` and ``benchmarks/bench_checker.py``;
the planner itself does not use it (it is ~3x slower per query).
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pybullet as p

from control.checker import SELF_SLACK_M
from control.kinematics import ARM_JOINT_NAMES


class PyBulletClearance:
    """``clearance(dofs, query_m, with_target)`` of a ``ClearanceChecker``, computed in PyBullet."""

    def __init__(self, checker):
        from sim.robot import Tiago  # the same loader as the simulation

        self.checker = checker
        self.client = c = p.connect(p.DIRECT)
        self.robot = Tiago(c)
        self.bodies: list[tuple[int, str]] = []
        for geom, placement, role in checker.obstacles:
            if isinstance(geom, coal.Box):
                shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(geom.halfSide), physicsClientId=c)
            elif isinstance(geom, coal.Cylinder):
                shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=geom.radius, height=2 * geom.halfLength,
                                               physicsClientId=c)
            else:
                raise TypeError(f"no PyBullet shape for obstacle geometry {type(geom).__name__}")
            xyzw = pin.Quaternion(placement.rotation).coeffs()
            body = p.createMultiBody(0, shape, -1, placement.translation.tolist(), xyzw.tolist(), physicsClientId=c)
            self.bodies.append((body, role))
        self.arm_links = {j for n, j in self.robot.link_index.items() if n.startswith(("arm_", "hand_", "wrist_"))}
        self.joint_ids = [self.robot.joint_index[n] for n in ARM_JOINT_NAMES]
        L = self.robot.link_index
        self.self_pairs = [(L[a], L[b]) for a, b in checker.self_link_pairs]

    def clearance(self, dofs: np.ndarray, query_m: float = 0.1, with_target: bool = True) -> float:
        c, robot, target = self.client, self.robot, self.checker._target_role
        robot.set_base_pose(*dofs[:3])
        p.resetJointStatesMultiDof(robot.body_id, self.joint_ids, [[float(v)] for v in dofs[3:]], physicsClientId=c)
        best = query_m
        for body, role in self.bodies:
            if role == target and not with_target:
                continue
            slack = self.checker.target_slack_m if role == target else 0.0
            for q in p.getClosestPoints(robot.body_id, body, query_m, physicsClientId=c):
                if role == "floor" and q[3] not in self.arm_links:
                    continue  # the base stands on the floor
                best = min(best, q[8] + slack)
        for a, b in self.self_pairs:
            for q in p.getClosestPoints(robot.body_id, robot.body_id, query_m, linkIndexA=a, linkIndexB=b,
                                        physicsClientId=c):
                best = min(best, q[8] + SELF_SLACK_M)
        return float(best)

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)
