"""Procedurally built cups whose parts carry affordance labels.

Each cup is one PyBullet multibody with three parts, so that the segmentation buffer
(``ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX``) yields per-pixel affordance labels:

=========  ==============================================  ==============
link       geometry                                        affordance
=========  ==============================================  ==============
base (-1)  outer wall, outer bottom, rim                   wrap-grasp
0          inner wall and inner bottom                     contain
1          C-shaped handle (swept tube)                    handle-grasp
=========  ==============================================  ==============

Collision: the body is a solid cylinder (grasping from outside), the handle a chain of small
boxes along its arc, so fingers can pass through the handle's opening. The cup frame has its
origin at the centre of the bottom, z up, and the handle pointing along local +x; the
multibody is yawed by ``handle_yaw_rad`` in the world.

Sizes are drawn within the ranges of real mugs: radius 3.5-4.5 cm, height 8-11 cm, wall
4-6 mm, handle reaching 2.2-3.2 cm out from the wall, 4.5-6.5 cm tall, tube radius 4.5-6 mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from sim import labels
from sim.textures import make_texture, random_color, texture_file

CUP_LINK_AFFORDANCE = {-1: labels.WRAP_GRASP, 0: labels.CONTAIN, 1: labels.HANDLE_GRASP}
_SEGMENTS = 28


@dataclass
class CupSpec:
    """Ground truth of one cup (world frame, metres, radians)."""

    index: int
    position_m: np.ndarray  # centre of the cup's bottom, on the table top
    radius_m: float  # outer radius
    height_m: float
    wall_m: float
    handle_yaw_rad: float  # world yaw of the direction the handle points to
    handle_reach_m: float  # how far the handle's outer edge stands off the wall
    handle_height_m: float  # vertical extent of the handle's arc
    handle_tube_m: float  # tube radius of the handle
    color: np.ndarray  # base RGB in [0, 1]
    texture_seed: int = 0
    body_id: int = -1
    extra: dict = field(default_factory=dict)

    @property
    def handle_center_z_m(self) -> float:
        return 0.55 * self.height_m

    def handle_direction(self) -> np.ndarray:
        return np.array([math.cos(self.handle_yaw_rad), math.sin(self.handle_yaw_rad), 0.0])

    def handle_center_m(self) -> np.ndarray:
        """World position of the middle of the handle's outer arc (where fingers pinch)."""
        r = self.radius_m + self.handle_reach_m - self.handle_tube_m
        return self.position_m + r * self.handle_direction() + np.array([0, 0, self.handle_center_z_m])

    def footprint_radius_m(self) -> float:
        return self.radius_m + self.handle_reach_m + self.handle_tube_m

    def to_json(self, bbox_px: list[int]) -> dict:
        return {
            "index": self.index,
            "bbox_px": [int(v) for v in bbox_px],
            "position_m": [float(v) for v in self.position_m],
            "radius_m": float(self.radius_m),
            "height_m": float(self.height_m),
            "handle_yaw_rad": float(self.handle_yaw_rad),
            "handle_center_m": [float(v) for v in self.handle_center_m()],
            "color": [float(v) for v in self.color],
        }


def sample_cup_geometry(rng: np.random.Generator, index: int, family: str = "train") -> CupSpec:
    return CupSpec(
        index=index,
        position_m=np.zeros(3),
        radius_m=float(rng.uniform(0.035, 0.045)),
        height_m=float(rng.uniform(0.08, 0.11)),
        wall_m=float(rng.uniform(0.004, 0.006)),
        handle_yaw_rad=float(rng.uniform(-math.pi, math.pi)),
        handle_reach_m=float(rng.uniform(0.022, 0.032)),
        handle_height_m=float(rng.uniform(0.045, 0.065)),
        handle_tube_m=float(rng.uniform(0.0045, 0.006)),
        color=random_color(rng, family),
        texture_seed=int(rng.integers(2**31)),
    )


# ---------------------------------------------------------------- meshes
def _surface_of_revolution(profile_rz: np.ndarray, v_coord: np.ndarray, outward: bool):
    """Triangles of a surface of revolution around z from a polyline of (r, z) points."""
    n = _SEGMENTS
    angles = np.linspace(0, 2 * np.pi, n + 1)
    verts, normals, uvs, idx = [], [], [], []
    for k, (r, z) in enumerate(profile_rz):
        for i, a in enumerate(angles):
            c, s = math.cos(a), math.sin(a)
            verts.append([r * c, r * s, z])
            normals.append([c if outward else -c, s if outward else -s, 0.0])
            uvs.append([i / n, v_coord[k]])
    m = n + 1
    for k in range(len(profile_rz) - 1):
        for i in range(n):
            a, b, c2, d = k * m + i, k * m + i + 1, (k + 1) * m + i, (k + 1) * m + i + 1
            idx += [a, b, d, a, d, c2] if outward else [a, d, b, a, c2, d]
    return verts, normals, uvs, idx


def _disc(radius_in: float, radius_out: float, z: float, up: bool, v0: float = 0.0):
    n = _SEGMENTS
    verts, normals, uvs, idx = [], [], [], []
    nz = 1.0 if up else -1.0
    for i in range(n + 1):
        a = 2 * np.pi * i / n
        c, s = math.cos(a), math.sin(a)
        verts += [[radius_in * c, radius_in * s, z], [radius_out * c, radius_out * s, z]]
        normals += [[0, 0, nz], [0, 0, nz]]
        uvs += [[i / n, v0], [i / n, v0 + 0.05]]
    for i in range(n):
        a, b, c2, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        idx += [a, b, d, a, d, c2] if up else [a, d, b, a, c2, d]
    return verts, normals, uvs, idx


def _merge(*parts):
    verts, normals, uvs, idx = [], [], [], []
    for v, n, u, i in parts:
        off = len(verts)
        verts += v
        normals += n
        uvs += u
        idx += [off + k for k in i]
    return verts, normals, uvs, idx


def handle_centerline(spec: CupSpec, n: int = 14) -> np.ndarray:
    """Points of the handle's centreline in the cup frame (handle along +x)."""
    s = np.linspace(-math.pi / 2, math.pi / 2, n)
    r0 = spec.radius_m - 0.5 * spec.wall_m
    a = spec.handle_reach_m - spec.handle_tube_m + 0.5 * spec.wall_m
    b = 0.5 * spec.handle_height_m
    return np.stack([r0 + a * np.cos(s), np.zeros_like(s), spec.handle_center_z_m + b * np.sin(s)], axis=1)


def _tube(centerline: np.ndarray, radius: float, sides: int = 8):
    verts, normals, uvs, idx = [], [], [], []
    for k, c in enumerate(centerline):
        t = centerline[min(k + 1, len(centerline) - 1)] - centerline[max(k - 1, 0)]
        t /= np.linalg.norm(t)
        n1 = np.array([0.0, 1.0, 0.0])
        n2 = np.cross(t, n1)
        for i in range(sides + 1):
            a = 2 * np.pi * i / sides
            nrm = math.cos(a) * n1 + math.sin(a) * n2
            verts.append((c + radius * nrm).tolist())
            normals.append(nrm.tolist())
            uvs.append([i / sides, k / (len(centerline) - 1)])
    m = sides + 1
    for k in range(len(centerline) - 1):
        for i in range(sides):
            a, b, c2, d = k * m + i, k * m + i + 1, (k + 1) * m + i, (k + 1) * m + i + 1
            idx += [a, d, b, a, c2, d]
    return verts, normals, uvs, idx


def cup_meshes(spec: CupSpec) -> dict[int, tuple]:
    """Visual meshes (verts, normals, uvs, indices) per link of the cup multibody."""
    r, h, t = spec.radius_m, spec.height_m, spec.wall_m
    ri, tb = r - t, 1.2 * t
    outer = _merge(
        _surface_of_revolution(np.array([[r, 0.0], [r, h]]), np.array([0.0, 1.0]), outward=True),
        _disc(0.0, r, 0.0, up=False),
        _disc(ri, r, h, up=True, v0=0.95),
    )
    inner = _merge(
        _surface_of_revolution(np.array([[ri, tb], [ri, h]]), np.array([0.0, 1.0]), outward=False),
        _disc(0.0, ri, tb, up=True),
    )
    handle = _tube(handle_centerline(spec), spec.handle_tube_m)
    return {-1: outer, 0: inner, 1: handle}


def build_cup(client: int, spec: CupSpec, family: str = "train") -> int:
    """Create the cup multibody in ``client`` at ``spec.position_m``; returns the body id."""
    meshes = cup_meshes(spec)
    rng = np.random.default_rng(spec.texture_seed)
    tex_outer = p.loadTexture(str(texture_file(make_texture(rng, spec.color, family))), physicsClientId=client)
    inner_color = np.clip(spec.color * rng.uniform(0.75, 1.0) + rng.uniform(0, 0.15), 0, 1)
    tex_inner = p.loadTexture(str(texture_file(make_texture(rng, inner_color, family))), physicsClientId=client)

    def visual(link):
        v, n, u, i = meshes[link]
        return p.createVisualShape(p.GEOM_MESH, vertices=v, normals=n, uvs=u, indices=i,
                                   rgbaColor=[1, 1, 1, 1], physicsClientId=client)

    body_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=spec.radius_m, height=spec.height_m,
                                      collisionFramePosition=[0, 0, spec.height_m / 2], physicsClientId=client)
    line = handle_centerline(spec, n=8)
    boxes, positions, orientations = [], [], []
    for a, b in zip(line[:-1], line[1:]):
        d = b - a
        length = float(np.linalg.norm(d))
        pitch = -math.atan2(d[2], d[0])
        boxes.append([length / 2 + 0.001, spec.handle_tube_m, spec.handle_tube_m])
        positions.append(((a + b) / 2).tolist())
        orientations.append(p.getQuaternionFromEuler([0, pitch, 0]))
    handle_col = p.createCollisionShapeArray([p.GEOM_BOX] * len(boxes), halfExtents=boxes,
                                             collisionFramePositions=positions,
                                             collisionFrameOrientations=orientations, physicsClientId=client)
    body = p.createMultiBody(
        baseMass=0.25,
        baseCollisionShapeIndex=body_col,
        baseVisualShapeIndex=visual(-1),
        basePosition=spec.position_m.tolist(),
        baseOrientation=p.getQuaternionFromEuler([0, 0, spec.handle_yaw_rad]),
        baseInertialFramePosition=[0, 0, spec.height_m / 2],
        linkMasses=[0.01, 0.03],
        linkCollisionShapeIndices=[-1, handle_col],
        linkVisualShapeIndices=[visual(0), visual(1)],
        linkPositions=[[0, 0, 0], [0, 0, 0]],
        linkOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
        linkInertialFramePositions=[[0, 0, spec.height_m / 2], [spec.radius_m + 0.015, 0, spec.handle_center_z_m]],
        linkInertialFrameOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
        linkParentIndices=[0, 0],
        linkJointTypes=[p.JOINT_FIXED, p.JOINT_FIXED],
        linkJointAxis=[[0, 0, 1], [0, 0, 1]],
        physicsClientId=client,
    )
    p.changeVisualShape(body, -1, textureUniqueId=tex_outer, physicsClientId=client)
    p.changeVisualShape(body, 0, textureUniqueId=tex_inner, physicsClientId=client)
    p.changeVisualShape(body, 1, textureUniqueId=tex_outer, physicsClientId=client)
    for link in (-1, 0, 1):
        p.changeDynamics(body, link, lateralFriction=1.0, spinningFriction=0.001, rollingFriction=0.0001,
                         physicsClientId=client)
    spec.body_id = body
    return body
