"""TIAGo's hey5 hand in PyBullet: a guarded close, the contacts it feels, and the grasp helper.

Everything here reads the simulator's contacts (touch), never ground truth: which finger
touches which part of which cup, where the fingers felt a handle, and, once closed finger links
touch the right part, a force-limited palm-cup constraint at their current relative pose (the
grasp helper, docs/control.md).
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pybullet as p

from control.config import HandConfig
from control.motion import CONTROL_DT_S
from control.perception import CupEstimate

PART_LINK = MappingProxyType({"handle": 1, "wrap": -1})  # cup multibody link of each graspable affordance


class Hand:
    """The finger joints and links of ``robot`` (a :class:`sim.robot.Tiago`) in ``scene``."""

    def __init__(self, scene, cfg: HandConfig):
        r = scene.robot
        self.scene, self.robot, self.client, self.cfg = scene, r, scene.client, cfg
        self.finger_names = list(r.hand_joint_names)
        self.finger_closed = {n: r.joint_limits[n][1] for n in self.finger_names}
        self.finger_open = {n: max(r.joint_limits[n][0], 0.0) for n in self.finger_names}
        self.hand_links = {j for name, j in r.link_index.items() if name.startswith("hand_")}
        self.finger_links = {r.link_index[n.replace("_joint", "_link")] for n in self.finger_names}
        self.palm_link = r.link_index["hand_palm_link"]
        # finger (thumb, index, middle, ring, little) of each flexion joint and finger link
        self._joint_finger = {n: n.split("_")[1] for n in self.finger_names}
        self._link_finger = {j: name.split("_")[1] for name, j in r.link_index.items()
                             if name.startswith("hand_") and name.split("_")[1] in set(self._joint_finger.values())}
        self.reset_close()

    def reset_close(self) -> None:
        """Forget the held fingers (before a new closing of the hand)."""
        self._held: dict[str, float] = {}  # finger joint -> reference held since its first contact
        self._last_touch: dict[str, int] = {}  # finger joint -> close tick of its last contact
        self._close_tick = 0

    def close_fingers(self, a: float, cup_body: int | None) -> dict[str, float]:
        """Finger references for closure fraction ``a``, closing *until contact*: a finger
        (its three flexion joints) that touches the cup keeps its reference where the finger
        is at that first contact, plus ``finger_squeeze_rad`` (a guarded close, as a
        current-limited hand does); the others keep closing. Without this the free-closing
        fingers push the light cup away (it slides ~2 cm) and lose the contact before the grasp
        check. A held finger that has lost its contact for ``finger_reclose_after_s`` (the part
        slipped off it) closes on at the ramp's rate until it touches again, as a
        current-limited finger follows a part that gives way."""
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
                rate = (self.finger_closed[n] - self.finger_open[n]) * CONTROL_DT_S / self.cfg.close_s
                self._held[n] = min(self.finger_closed[n], self._held[n] + rate)
        out = {}
        for n in self.finger_names:
            goal = (1 - a) * self.finger_open[n] + a * self.finger_closed[n]
            out[n] = min(goal, self._held[n]) if n in self._held else goal
        return out

    def opening(self, closed_refs: dict[str, float], a: float) -> dict[str, float]:
        """Finger references a fraction ``a`` of the way from ``closed_refs`` back to open."""
        return {n: (1 - a) * closed_refs[n] + a * self.finger_open[n] for n in closed_refs}

    def contacts(self, cup_body: int) -> list[tuple[int, int]]:
        """(robot link, cup link) of every contact between the hand and ``cup_body``."""
        pts = p.getContactPoints(self.robot.body_id, cup_body, physicsClientId=self.client)
        return [(q[3], q[4]) for q in pts if q[3] in self.hand_links]

    def fingers_on_part(self, cup_body: int, affordance: str) -> set[int]:
        """Finger links touching the part of ``cup_body`` that ``affordance`` grasps."""
        part = PART_LINK[affordance]
        return {rl for rl, cl in self.contacts(cup_body) if rl in self.finger_links and cl == part}

    def felt_handle_points(self, cup_body: int) -> list[np.ndarray]:
        """World points where the hand touches the handle of ``cup_body``."""
        return [np.asarray(q[6], float) for q in p.getContactPoints(self.robot.body_id, cup_body, physicsClientId=self.client)
                if q[3] in self.hand_links and q[4] == PART_LINK["handle"]]

    def cup_body_near(self, est: CupEstimate | None) -> int | None:
        """The simulated cup body nearest a perceived cup (for contact tests only)."""
        if est is None or not self.scene.cups:
            return None
        return min(self.scene.cups, key=lambda c: float(np.linalg.norm(c.position_m[:2] - est.position_m[:2]))).body_id

    def attach(self, cup_body: int) -> int:
        """The grasp helper: a fixed palm-cup constraint at their current relative pose (COM
        frames, as PyBullet wants), force-limited to ``helper_max_force_n``."""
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
