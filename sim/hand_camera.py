"""The HMD-mounted Intel RealSense D435 that looks forward-down at the user's own arm.

Geometry: the D435 depth stream at 640 x 480 has fx = fy ~ 384 px (about 80 x 64 deg field of
view). The recordings use that geometry scaled down to the IEN's input size (default 80 x 60,
i.e. 1/8: fx = fy = 48 px), rendered directly at that size with TinyRenderer.

Depth model (``depth_to_d435_mm``):
- z-depth along the optical axis, quantised to 1 mm, uint16 (0 = invalid / no return);
- noise: RMS error sigma_z = z^2 * s / (f * B) with subpixel s = 0.08, baseline B = 50 mm and
  the sensor's native f = 384 px (the noise is the sensor's, whatever size we store);
  ~1.0 mm at 0.5 m, ~4.2 mm at 1 m;
- invalid pixels: out of range (z < 0.17 m, the D435's minimum at low resolution, or
  z > 3.0 m, and where nothing is hit), at depth edges (a jump of > max(2 cm, 4 % of z) to a
  4-neighbour drops the pixel with probability 0.6, the occlusion/"flying pixel" band of stereo
  matching), in the left-edge band that only the left imager sees (column < f * B / z, the
  D435's left invalid band), and 0.3 % random dropouts.

RGB model (``rgb_sensor``): exposure gain, white-balance gains, gamma, Gaussian read noise and a
little shot noise, on top of the renderer's randomised lighting.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sim.camera import Lighting, PinholeCamera, render

D435_NATIVE_WIDTH = 640
D435_NATIVE_HEIGHT = 480
D435_NATIVE_FOCAL_PX = 384.0
D435_BASELINE_M = 0.050
D435_SUBPIXEL = 0.08
D435_MIN_Z_M = 0.17
D435_MAX_Z_M = 3.0


@dataclass(frozen=True)
class HandCameraConfig:
    width: int = 80
    height: int = 60
    edge_drop_probability: float = 0.6
    dropout_probability: float = 0.003

    def validate(self) -> None:
        if not (16 <= self.width <= 640 and 12 <= self.height <= 480):
            raise ValueError(f"hand camera size {self.width}x{self.height} out of range (16..640 x 12..480)")
        if abs(self.width / self.height - D435_NATIVE_WIDTH / D435_NATIVE_HEIGHT) > 0.02:
            raise ValueError("hand camera must keep the D435's 4:3 aspect ratio")

    @property
    def focal_px(self) -> float:
        return D435_NATIVE_FOCAL_PX * self.width / D435_NATIVE_WIDTH

    @property
    def pinhole(self) -> PinholeCamera:
        fov_v = float(np.degrees(2 * np.arctan(self.height / 2 / self.focal_px)))
        return PinholeCamera(self.width, self.height, fov_v, near_m=0.05, far_m=6.0)

    @property
    def intrinsics(self) -> np.ndarray:
        return self.pinhole.intrinsics


def depth_noise_sd_m(z_m: np.ndarray) -> np.ndarray:
    """D435 RMS depth error at distance z (metres)."""
    return np.asarray(z_m) ** 2 * D435_SUBPIXEL / (D435_NATIVE_FOCAL_PX * D435_BASELINE_M)


def depth_to_d435_mm(depth_m: np.ndarray, hit: np.ndarray, cfg: HandCameraConfig, rng: np.random.Generator) -> np.ndarray:
    """Ideal z-depth (metres) -> D435-like uint16 millimetres with noise and invalid pixels."""
    z = depth_m.astype(np.float64)
    noisy = z + rng.standard_normal(z.shape) * depth_noise_sd_m(z)
    invalid = ~hit | (z < D435_MIN_Z_M) | (z > D435_MAX_Z_M)
    # depth edges: jumps to any 4-neighbour
    jump = np.zeros(z.shape, bool)
    thr = np.maximum(0.02, 0.04 * z)
    for axis in (0, 1):
        d = np.abs(np.diff(z, axis=axis))
        if axis == 0:
            big = d > np.minimum(thr[1:], thr[:-1])
            jump[1:] |= big
            jump[:-1] |= big
        else:
            big = d > np.minimum(thr[:, 1:], thr[:, :-1])
            jump[:, 1:] |= big
            jump[:, :-1] |= big
    invalid |= jump & (rng.random(z.shape) < cfg.edge_drop_probability)
    cols = np.arange(z.shape[1])[None, :]
    invalid |= cols < cfg.focal_px * D435_BASELINE_M / np.maximum(z, 1e-3)
    invalid |= rng.random(z.shape) < cfg.dropout_probability
    mm = np.rint(noisy * 1000.0)
    mm[invalid] = 0
    return np.clip(mm, 0, 65535).astype(np.uint16)


@dataclass(frozen=True)
class SensorRGB:
    """Per-trial colour-camera response."""

    exposure: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gamma: float = 1.0
    read_noise: float = 2.0  # sd in 8-bit levels

    @staticmethod
    def random(rng: np.random.Generator) -> SensorRGB:
        return SensorRGB(
            exposure=float(rng.uniform(0.7, 1.3)),
            white_balance=tuple(float(v) for v in rng.uniform([0.88, 0.95, 0.85], [1.12, 1.05, 1.15])),
            gamma=float(rng.uniform(0.85, 1.15)),
            read_noise=float(rng.uniform(1.0, 4.0)),
        )


def rgb_sensor(rgb: np.ndarray, sensor: SensorRGB, rng: np.random.Generator) -> np.ndarray:
    x = rgb.astype(np.float32) / 255.0
    x = np.clip(x * sensor.exposure * np.asarray(sensor.white_balance, np.float32), 0, 1) ** sensor.gamma
    x = x * 255.0
    x += rng.standard_normal(x.shape).astype(np.float32) * (sensor.read_noise + 0.15 * np.sqrt(x))
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def render_hand_camera(client: int, cfg: HandCameraConfig, room_T_camera: np.ndarray, lighting: Lighting,
                       sensor: SensorRGB, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One frame: ``rgb`` (sensor-processed), ``depth_mm`` (D435 model), ``depth_m`` (ideal),
    ``segmentation`` (body/link buffer, for ground truth)."""
    cam = cfg.pinhole
    out = render(client, cam, room_T_camera, lighting, segmentation=True)
    seg = out["segmentation"]
    hit = seg >= 0
    return {
        "rgb": rgb_sensor(out["rgb"], sensor, rng),
        "depth_mm": depth_to_d435_mm(out["depth_m"], hit, cfg, rng),
        "depth_m": out["depth_m"],
        "segmentation": seg,
    }


def resize_depth_mm(depth_mm: np.ndarray, width: int, height: int) -> np.ndarray:
    """Downscale a depth image keeping invalid pixels invalid (nearest neighbour)."""
    return cv2.resize(depth_mm, (width, height), interpolation=cv2.INTER_NEAREST)
