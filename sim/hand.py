"""The user's room: an articulated forearm + hand at a cluttered desk, in its own PyBullet
DIRECT client (the hand never exists in the robot's world, and no cup exists here).

Hand frame: origin at the wrist, x along the fingers, y toward the thumb (a right hand), z out
of the back of the hand (palm faces -z). The hand is one multibody: palm (base), four fingers
with two flexing segments each (MCP and PIP/DIP joints about the hand's y axis), a thumb with
opposition (about the palm's long axis) and flexion. Forearm (skin + sleeve) and upper arm are
capsules posed by a two-link arm solution from the shoulder to the wrist, elbow down and out.

Primitive shapes only, so TinyRenderer draws a frame in a few milliseconds at 80 x 60.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim.camera import Lighting
from sim.hand_camera import HandCameraConfig, SensorRGB, render_hand_camera
from sim.textures import make_texture, texture_file
from sim.user import ARM_FOREARM_M, ARM_UPPER_M, DESK_HEIGHT_M, UserStyle, rotation_from_ypr, shoulder_m

FINGERS = ("index", "middle", "ring", "little")
_FINGER_Y = (0.029, 0.010, -0.009, -0.027)
_FINGER_LEN = ((0.046, 0.047), (0.050, 0.052), (0.047, 0.049), (0.037, 0.038))
_FINGER_R = (0.0085, 0.0088, 0.0083, 0.0074)


def _quat(R: np.ndarray) -> list[float]:
    """Rotation matrix -> PyBullet quaternion (x, y, z, w)."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    return q


def _z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is ``direction``."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], 1)


_CAPSULE_ALONG_X = p.getQuaternionFromEuler([0, math.pi / 2, 0])


class HandModel:
    """Articulated right hand + arm in ``client``; ``set_pose`` places it for one frame."""

    def __init__(self, client: int, style: UserStyle):
        self.client, self.style = client, style
        s = style.body.hand_scale
        skin = [*style.appearance.skin_rgb, 1.0]
        sleeve = [*style.appearance.sleeve_rgb, 1.0]
        c = client

        def capsule(radius, length, rgba, along_x=True):
            kw = dict(visualFramePosition=[length / 2, 0, 0], visualFrameOrientation=_CAPSULE_ALONG_X) if along_x else {}
            return p.createVisualShape(p.GEOM_CAPSULE, radius=radius, length=length, rgbaColor=rgba,
                                       physicsClientId=c, **kw)

        palm = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.046 * s, 0.041 * s, 0.013 * s], rgbaColor=skin,
                                   visualFramePosition=[0.046 * s, 0, 0], physicsClientId=c)
        vis, pos, orn, parents, axes = [], [], [], [], []
        self.joint: dict[str, int] = {}
        self.tip_link: dict[str, tuple[int, float]] = {}
        for k, name in enumerate(FINGERS):
            l1, l2 = (v * s for v in _FINGER_LEN[k])
            r = _FINGER_R[k] * s
            vis += [capsule(r, l1, skin), capsule(r * 0.92, l2, skin)]
            pos += [[0.090 * s, _FINGER_Y[k] * s, 0.0], [l1, 0, 0]]
            orn += [[0, 0, 0, 1], [0, 0, 0, 1]]
            parents += [0, len(parents) + 1]
            axes += [[0, 1, 0], [0, 1, 0]]
            self.joint[f"{name}_mcp"] = len(vis) - 2
            self.joint[f"{name}_pip"] = len(vis) - 1
            self.tip_link[name] = (len(vis) - 1, l2)
        # thumb: metacarpal from the base of the palm, pointing forward-left; opposition about
        # the palm's long axis, then flexion toward the index finger
        t1, t2 = 0.046 * s, 0.058 * s
        vis += [capsule(0.0105 * s, t1, skin), capsule(0.0095 * s, t2, skin)]
        pos += [[0.022 * s, 0.034 * s, -0.006 * s], [t1, 0, 0]]
        orn += [list(p.getQuaternionFromEuler([0, 0, math.radians(50)])), list(p.getQuaternionFromEuler([0, 0, math.radians(-10)]))]
        parents += [0, len(parents) + 1]
        axes += [[-math.cos(math.radians(50)), math.sin(math.radians(50)), 0.0], [0, 0, -1]]
        self.joint["thumb_cmc"] = len(vis) - 2
        self.joint["thumb_mcp"] = len(vis) - 1
        self.tip_link["thumb"] = (len(vis) - 1, t2)
        n = len(vis)
        self.body = p.createMultiBody(
            0, -1, palm, [0, 0, 1], linkMasses=[0.01] * n, linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=vis, linkPositions=pos, linkOrientations=orn,
            linkInertialFramePositions=[[0, 0, 0]] * n, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=parents, linkJointTypes=[p.JOINT_REVOLUTE] * n, linkJointAxis=axes,
            physicsClientId=c)
        # arm: forearm skin near the wrist, sleeve toward the elbow, upper arm in the sleeve
        self.upper_len = ARM_UPPER_M * s
        self.fore_len = ARM_FOREARM_M * s
        skin_len = max(0.02, (1 - style.appearance.sleeve_fraction) * self.fore_len)
        sleeve_len = self.fore_len - skin_len
        self.forearm_skin_len, self.forearm_sleeve_len = skin_len, sleeve_len
        self.forearm_skin = p.createMultiBody(0, -1, capsule(0.024 * s, skin_len, skin, along_x=False), [0, 0, 1],
                                              physicsClientId=c)
        self.forearm_sleeve = p.createMultiBody(0, -1, capsule(0.034 * s, max(sleeve_len, 0.01), sleeve, along_x=False),
                                                [0, 0, 1], physicsClientId=c)
        self.upper_arm = p.createMultiBody(0, -1, capsule(0.042 * s, self.upper_len, sleeve, along_x=False), [0, 0, 1],
                                           physicsClientId=c)
        self.skin_bodies = (self.body, self.forearm_skin)
        self.arm_bodies = (self.body, self.forearm_skin, self.forearm_sleeve, self.upper_arm)
        self._build_aperture_table()

    # ------------------------------------------------------------------ fingers
    # joint angles (rad) of a fully open hand and of a closed pinch (thumb tip on index tip)
    _OPEN = {"index_mcp": 0.05, "index_pip": 0.15, "thumb_cmc": 0.25, "thumb_mcp": 0.05}
    _PINCH = {"index_mcp": 0.80, "index_pip": 1.10, "thumb_cmc": 1.60, "thumb_mcp": 0.20}

    def _finger_angles(self, opening: float, curl: float) -> dict[str, float]:
        """Opening 0 = closed pinch, 1 = fully open; ``curl`` folds middle/ring/little into the palm."""
        o = float(np.clip(opening, 0.0, 1.0))
        a = {k: self._OPEN[k] + (self._PINCH[k] - self._OPEN[k]) * (1 - o) for k in self._OPEN}
        for name in FINGERS[1:]:
            a[f"{name}_mcp"] = (1 - curl) * a["index_mcp"] + curl * 1.45
            a[f"{name}_pip"] = (1 - curl) * a["index_pip"] + curl * 1.55
        return a

    def _set_fingers(self, angles: dict[str, float]) -> None:
        for name, q in angles.items():
            p.resetJointState(self.body, self.joint[name], q, physicsClientId=self.client)

    def _tips_local(self) -> dict[str, np.ndarray]:
        """Fingertip positions in the hand frame (base must be at the identity)."""
        out = {}
        for name, (link, length) in self.tip_link.items():
            st = p.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.client)
            R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
            out[name] = np.array(st[4]) + R @ np.array([length, 0, 0])
        return out

    def _build_aperture_table(self) -> None:
        """Thumb-index tip distance and grip centre as functions of the opening parameter."""
        p.resetBasePositionAndOrientation(self.body, [0, 0, 0], [0, 0, 0, 1], physicsClientId=self.client)
        self._open_grid = np.linspace(0, 1, 41)
        aps, grips = [], []
        for o in self._open_grid:
            self._set_fingers(self._finger_angles(o, 0.0))
            tips = self._tips_local()
            aps.append(np.linalg.norm(tips["thumb"] - tips["index"]))
            grips.append((tips["thumb"] + tips["index"]) / 2)
        self._aperture_grid = np.maximum.accumulate(np.array(aps))
        self._grip_grid = np.array(grips)

    @property
    def aperture_range_m(self) -> tuple[float, float]:
        return float(self._aperture_grid[0]), float(self._aperture_grid[-1])

    def opening_for_aperture(self, aperture_m: float) -> float:
        return float(np.interp(aperture_m, self._aperture_grid, self._open_grid))

    def grip_center_local(self, opening: float) -> np.ndarray:
        return np.array([np.interp(opening, self._open_grid, self._grip_grid[:, j]) for j in range(3)])

    def measured_aperture_m(self) -> float:
        """Thumb-index tip distance of the current pose (world frame)."""
        tips = {}
        for name in ("thumb", "index"):
            link, length = self.tip_link[name]
            st = p.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.client)
            R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
            tips[name] = np.array(st[4]) + R @ np.array([length, 0, 0])
        return float(np.linalg.norm(tips["thumb"] - tips["index"]))

    # ------------------------------------------------------------------ pose
    def set_pose(self, grip_center_m: np.ndarray, R_hand: np.ndarray, aperture_m: float, curl: float) -> dict:
        """Place hand and arm so the thumb-index midpoint is at ``grip_center_m``."""
        c = self.client
        o = self.opening_for_aperture(aperture_m)
        self._set_fingers(self._finger_angles(o, curl))
        wrist = np.asarray(grip_center_m, float) - R_hand @ self.grip_center_local(o)
        p.resetBasePositionAndOrientation(self.body, wrist.tolist(), _quat(R_hand), physicsClientId=c)
        shoulder = shoulder_m(self.style)
        elbow = self._elbow(shoulder, wrist)
        fore = wrist - elbow
        fore_dir = fore / np.linalg.norm(fore)
        # skin part next to the wrist, the sleeve from the elbow
        skin_start = wrist - fore_dir * self.forearm_skin_len
        p.resetBasePositionAndOrientation(self.forearm_skin, ((skin_start + wrist) / 2).tolist(), _quat(_z_to(fore_dir)),
                                          physicsClientId=c)
        p.resetBasePositionAndOrientation(self.forearm_sleeve, ((elbow + skin_start) / 2).tolist(), _quat(_z_to(fore_dir)),
                                          physicsClientId=c)
        up = elbow - shoulder
        p.resetBasePositionAndOrientation(self.upper_arm, ((shoulder + elbow) / 2).tolist(), _quat(_z_to(up)),
                                          physicsClientId=c)
        return {"wrist_m": wrist, "elbow_m": elbow, "opening": o}

    def _elbow(self, shoulder: np.ndarray, wrist: np.ndarray) -> np.ndarray:
        l1, l2 = self.upper_len, self.fore_len
        v = wrist - shoulder
        d = float(np.clip(np.linalg.norm(v), abs(l1 - l2) + 1e-3, l1 + l2 - 1e-3))
        u = v / np.linalg.norm(v)
        a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
        r = math.sqrt(max(l1 * l1 - a * a, 0.0))
        pref = np.array([-0.1, -0.45, -1.0])  # elbow down, out to the right, slightly back
        n = pref - (pref @ u) * u
        n /= max(np.linalg.norm(n), 1e-9)
        return shoulder + a * u + r * n


# ---------------------------------------------------------------------- the room
_DESK_COLORS = ((0.76, 0.60, 0.42), (0.55, 0.38, 0.24), (0.92, 0.92, 0.90), (0.45, 0.45, 0.47),
                (0.12, 0.12, 0.13), (0.85, 0.80, 0.70))


@dataclass
class RoomInfo:
    clutter_ids: list[int]
    desk_rgb: tuple[float, float, float]


class UserRoom:
    """The user's room with one user's arm, a D435 on the HMD and randomised clutter/lighting.

    ``reset(style, seed)`` rebuilds the room; ``render(kinematics_frame)`` poses the hand and
    returns ``rgb``, ``depth_mm``, ``hand_mask`` (ground truth: skin of hand and forearm),
    ``arm_mask`` (hand, forearm and sleeves).
    """

    def __init__(self, camera: HandCameraConfig | None = None):
        self.camera = camera or HandCameraConfig()
        self.camera.validate()
        self.client = p.connect(p.DIRECT)
        self.hand: HandModel | None = None
        self.style: UserStyle | None = None

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> UserRoom:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def reset(self, style: UserStyle, seed: int, room_T_camera: np.ndarray) -> RoomInfo:
        c = self.client
        rng = np.random.default_rng([int(seed), 0x2002])
        self.rng = np.random.default_rng([int(seed), 0x2003])
        p.resetSimulation(physicsClientId=c)
        self.style = style
        self.room_T_camera = room_T_camera
        self.lighting = Lighting.random(rng)
        self.sensor = SensorRGB.random(rng)
        info = self._build_room(rng)
        self.hand = HandModel(c, style)
        return info

    def _box(self, half, pos, rgb, yaw=0.0, texture_rng=None, family="train") -> int:
        c = self.client
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=[*rgb, 1.0], physicsClientId=c)
        body = p.createMultiBody(0, -1, vis, list(pos), p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=c)
        if texture_rng is not None:
            tex = p.loadTexture(str(texture_file(make_texture(texture_rng, np.asarray(rgb), family, size=32))),
                                physicsClientId=c)
            p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=c)
        return body

    def _build_room(self, rng: np.random.Generator) -> RoomInfo:
        wall = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.0, 0.4), rng.uniform(0.5, 0.95))
        floor = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.1, 0.5), rng.uniform(0.2, 0.6))
        self._box([3, 3, 0.01], [0, 0, -0.01], floor, texture_rng=rng)
        back = rng.uniform(1.5, 2.3)
        self._box([0.02, 3, 1.5], [back, 0, 1.5], wall, texture_rng=rng if rng.random() < 0.5 else None)
        self._box([3, 0.02, 1.5], [0, rng.uniform(1.0, 1.6), 1.5], wall)
        self._box([3, 0.02, 1.5], [0, -rng.uniform(1.0, 1.6), 1.5], wall)
        desk = np.array(_DESK_COLORS[int(rng.integers(len(_DESK_COLORS)))]) * rng.uniform(0.85, 1.1, 3)
        desk = tuple(float(v) for v in np.clip(desk, 0, 1))
        depth = rng.uniform(0.7, 0.9)
        self._box([depth / 2, 0.8, 0.015], [0.05 + depth / 2, 0, DESK_HEIGHT_M - 0.015], desk,
                  texture_rng=rng if rng.random() < 0.6 else None)
        clutter = []
        # a monitor at the back, a keyboard, books, papers, a phone, a plant, a lamp, boxes;
        # kept out of the rest hand's area (x 0.05-0.35, y -0.35..-0.02); no cylinders (no cup-like things)
        top = DESK_HEIGHT_M
        if rng.random() < 0.8:
            y = rng.uniform(-0.25, 0.25)
            clutter.append(self._box([0.02, 0.27, 0.17], [0.72, y, top + 0.28], (0.05, 0.05, 0.06), yaw=rng.uniform(-0.2, 0.2)))
            clutter.append(self._box([0.06, 0.05, 0.05], [0.73, y, top + 0.05], (0.1, 0.1, 0.1)))
        if rng.random() < 0.7:
            clutter.append(self._box([0.07, 0.22, 0.012], [0.45, rng.uniform(-0.05, 0.25), top + 0.012],
                                     (0.1, 0.1, 0.1) if rng.random() < 0.6 else (0.85, 0.85, 0.85), yaw=rng.uniform(-0.15, 0.15)))
        for _ in range(int(rng.integers(2, 7))):
            kind = rng.choice(["book", "paper", "box", "phone", "plant"])
            for _try in range(20):
                x, y = rng.uniform(0.1, 0.8), rng.uniform(-0.75, 0.75)
                if not (x < 0.38 and -0.38 < y < 0.0):
                    break
            color = tuple(float(v) for v in colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.2, 0.9), rng.uniform(0.2, 0.95)))
            yaw = rng.uniform(-math.pi, math.pi)
            if kind == "book":
                h = rng.uniform(0.01, 0.03)
                clutter.append(self._box([rng.uniform(0.07, 0.12), rng.uniform(0.05, 0.09), h], [x, y, top + h], color, yaw, rng))
            elif kind == "paper":
                clutter.append(self._box([0.105, 0.148, 0.001], [x, y, top + 0.001], (0.95, 0.95, 0.93), yaw))
            elif kind == "box":
                hx, hy, hz = rng.uniform(0.03, 0.10, 3)
                clutter.append(self._box([hx, hy, hz], [x, y, top + hz], color, yaw, rng))
            elif kind == "phone":
                clutter.append(self._box([0.038, 0.075, 0.004], [x, y, top + 0.004], (0.05, 0.05, 0.05), yaw))
            else:
                r = rng.uniform(0.05, 0.10)
                pot = self._box([0.05, 0.05, 0.05], [x, y, top + 0.05], color, yaw)
                vis = p.createVisualShape(p.GEOM_SPHERE, radius=r, rgbaColor=[0.15, rng.uniform(0.35, 0.6), 0.15, 1],
                                          physicsClientId=self.client)
                leaves = p.createMultiBody(0, -1, vis, [x, y, top + 0.1 + r], physicsClientId=self.client)
                clutter += [pot, leaves]
        return RoomInfo(clutter_ids=clutter, desk_rgb=desk)

    def render(self, grip_center_m: np.ndarray, R_hand: np.ndarray, aperture_m: float, curl: float) -> dict:
        pose = self.hand.set_pose(grip_center_m, R_hand, aperture_m, curl)
        frame = render_hand_camera(self.client, self.camera, self.room_T_camera, self.lighting, self.sensor, self.rng)
        seg = frame.pop("segmentation")
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        frame["hand_mask"] = np.isin(body, self.hand.skin_bodies)
        frame["arm_mask"] = np.isin(body, self.hand.arm_bodies)
        frame.update(pose)
        return frame


def render_reach(room: UserRoom, kin: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Render every frame of a reach (``sim.user.generate_reach`` output) in ``room``."""
    T = len(kin["t_s"])
    W, H = room.camera.width, room.camera.height
    out = {"hand_rgb": np.zeros((T, H, W, 3), np.uint8), "hand_depth_mm": np.zeros((T, H, W), np.uint16),
           "hand_mask": np.zeros((T, H, W), bool), "arm_mask": np.zeros((T, H, W), bool),
           "wrist_position_m": np.zeros((T, 3)), "wrist_rotation": np.zeros((T, 3, 3))}
    for i in range(T):
        R = rotation_from_ypr(kin["yaw_rad"][i], kin["pitch_rad"][i], kin["roll_rad"][i])
        f = room.render(kin["grip_center_m"][i], R, float(kin["aperture_m"][i]), float(kin["curl"][i]))
        out["hand_rgb"][i] = f["rgb"]
        out["hand_depth_mm"][i] = f["depth_mm"]
        out["hand_mask"][i] = f["hand_mask"]
        out["arm_mask"][i] = f["arm_mask"]
        out["wrist_position_m"][i] = f["wrist_m"]
        out["wrist_rotation"][i] = R
    return out
