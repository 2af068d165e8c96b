"""Pinhole cameras rendered with PyBullet's TinyRenderer (CPU, headless).

Poses are 4x4 ``world_T_camera`` matrices in the optical convention (x right, y down,
z forward). Depth is metric distance along the optical axis, recovered from the z-buffer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fov_v_deg: float  # vertical field of view
    near_m: float = 0.05
    far_m: float = 4.0

    @property
    def focal_px(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.fov_v_deg) / 2)

    @property
    def intrinsics(self) -> np.ndarray:
        """K for pixel centres at integer coordinates (column, row)."""
        f = self.focal_px
        return np.array([[f, 0, self.width / 2 - 0.5], [0, f, self.height / 2 - 0.5], [0, 0, 1.0]])

    @property
    def fov_h_deg(self) -> float:
        return math.degrees(2 * math.atan(self.width / 2 / self.focal_px))

    def projection_matrix(self) -> list[float]:
        return p.computeProjectionMatrixFOV(self.fov_v_deg, self.width / self.height, self.near_m, self.far_m)

    def depth_from_zbuffer(self, zbuf: np.ndarray) -> np.ndarray:
        n, f = self.near_m, self.far_m
        depth = f * n / (f - (f - n) * zbuf)
        return depth.astype(np.float32)

    def project(self, camera_T_points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of camera-frame points (N, 3)."""
        uvw = camera_T_points @ self.intrinsics.T
        return uvw[:, :2] / uvw[:, 2:3]


@dataclass(frozen=True)
class Lighting:
    direction: tuple[float, float, float] = (0.4, -0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.55
    diffuse: float = 0.55
    specular: float = 0.15
    shadow: bool = False

    @staticmethod
    def random(rng: np.random.Generator) -> Lighting:
        az, el = rng.uniform(-math.pi, math.pi), rng.uniform(0.5, 1.4)
        warm = rng.uniform(-0.12, 0.12)
        return Lighting(
            direction=(math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)),
            color=(1.0 + warm, 1.0, 1.0 - warm),
            ambient=float(rng.uniform(0.4, 0.7)),
            diffuse=float(rng.uniform(0.35, 0.7)),
            specular=float(rng.uniform(0.05, 0.3)),
        )


def view_matrix(world_T_camera: np.ndarray) -> list[float]:
    eye = world_T_camera[:3, 3]
    forward, down = world_T_camera[:3, 2], world_T_camera[:3, 1]
    return p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist())


def render(client: int, camera: PinholeCamera, world_T_camera: np.ndarray, lighting: Lighting = Lighting(),
           segmentation: bool = True) -> dict[str, np.ndarray]:
    """Render RGB (uint8), metric depth (float32 m) and optionally the raw segmentation buffer."""
    flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK
    _, _, rgba, zbuf, seg = p.getCameraImage(
        camera.width, camera.height, view_matrix(world_T_camera), camera.projection_matrix(),
        lightDirection=list(lighting.direction), lightColor=list(lighting.color),
        lightAmbientCoeff=lighting.ambient, lightDiffuseCoeff=lighting.diffuse,
        lightSpecularCoeff=lighting.specular, shadow=int(lighting.shadow),
        renderer=p.ER_TINY_RENDERER, flags=flags, physicsClientId=client,
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)
    out = {"rgb": np.ascontiguousarray(rgba[..., :3]),
           "depth_m": camera.depth_from_zbuffer(np.asarray(zbuf, dtype=np.float64).reshape(camera.height, camera.width))}
    if segmentation:
        out["segmentation"] = np.asarray(seg, dtype=np.int64).reshape(camera.height, camera.width)
    return out


def split_segmentation(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object ids and link indices from an ``OBJECT_AND_LINKINDEX`` segmentation buffer."""
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    link = np.where(seg >= 0, (seg >> 24) - 1, -2)
    return body, link


def depth_to_mm(depth_m: np.ndarray, max_mm: int = 65535) -> np.ndarray:
    mm = np.rint(depth_m * 1000.0)
    return np.clip(mm, 0, max_mm).astype(np.uint16)
