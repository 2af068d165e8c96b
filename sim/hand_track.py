"""The user's hand as a 3-D track, from the head-mounted D435's depth stream (or RGB + hand mask).

No ground truth is read: each frame goes through the same steps a real recording would.

1. The desk plane, fitted once per reach (RANSAC then least squares) on the first frame's points
   within ``max_range_m``; the hand and the arm are what rises ``min_height_m`` above it.
2. The arm: what stands above the desk in the first frame apart from the arm is a desk object;
   its pixels count again only where something comes ``moved_m`` nearer than it was (the hand
   in front of it). Of the connected blobs left, the arm is the one nearest the user's shoulder
   in the image (the arm always enters from the shoulder's side).
3. The hand: the far end of the arm, by geodesic (within-blob) distance from where the arm
   leaves the image nearest the shoulder (or from its pixels nearest the shoulder if it is all
   in view): the ``tip_layers`` farthest layers are the fingertips (``tip_m``), the
   ``hand_layers`` farthest the hand (``hand_m``, their centroid, and ``hand_extent_m``).

Positions are in the D435's optical frame (x right, y down, z forward), metres. Holes (depth 0)
and sensor noise are handled by taking medians over pixels; a frame with no arm gives NaN.

The shoulder's image position comes from the nominal set-up (``sim.user``'s default person,
the HMD and the D435 mount): a per-person head pitch moves it by a few pixels only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.ndimage

from sim.user import UserStyle, room_T_hand_camera, shoulder_m

_KERNEL = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class HandTrackConfig:
    min_height_m: float = 0.035  # above the desk plane: hand and arm (desk objects are lower or apart)
    max_range_m: float = 1.3  # farther points (the room's walls) are never the hand
    tip_layers: int = 3  # geodesic layers (about 1 px each) at the arm's far end: the fingertips
    hand_layers: int = 9  # ... and the whole hand
    min_blob_px: int = 6  # fewer pixels above the desk: no hand in view
    plane_iterations: int = 64
    plane_tolerance_m: float = 0.01
    seed_fraction: float = 0.03  # share of the arm's pixels nearest the shoulder the walk starts from
    moved_m: float = 0.03  # a desk object's pixel nearer than in the first frame by this: the hand
    depth_edge_m: float = 0.025  # a jump between neighbouring pixels that separates two blobs


@dataclass(frozen=True)
class HandObservation:
    """One frame of the track (NaN where ``valid`` is False)."""

    tip_m: np.ndarray  # (3,) fingertips' centre, D435 frame
    hand_m: np.ndarray  # (3,) the hand's centroid
    hand_extent_m: float  # the hand region's spread: the diagonal of its 3-D bounding box (metres)
    n_arm_px: int  # pixels of the arm blob
    valid: bool


def nominal_shoulder_camera_m() -> np.ndarray:
    """The user's right shoulder in the D435 frame for the nominal set-up (sim.user defaults)."""
    style = UserStyle()
    camera_T_room = np.linalg.inv(room_T_hand_camera(style))
    return camera_T_room[:3, :3] @ shoulder_m(style) + camera_T_room[:3, 3]


D435_NATIVE_WIDTH = 640
D435_NATIVE_FOCAL_PX = 384.0  # sim.hand_camera's geometry (a test checks the two agree)


def intrinsics_for(width: int, height: int) -> np.ndarray:
    """K of a hand image of this size in the recordings' geometry (sim.hand_camera, which this
    module does not import: it would load PyBullet for two numbers)."""
    f = D435_NATIVE_FOCAL_PX * width / D435_NATIVE_WIDTH
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def pixel_rays(width: int, height: int, intrinsics: np.ndarray) -> np.ndarray:
    """(H, W, 3) each pixel's ray scaled to z = 1."""
    k = np.asarray(intrinsics, float)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    return np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones(u.shape)], -1)


def backproject(depth_mm: np.ndarray, intrinsics: np.ndarray, rays: np.ndarray | None = None) -> np.ndarray:
    """(H, W) uint16 mm -> (H, W, 3) points in the camera frame, metres (z = 0 where invalid)."""
    h, w = depth_mm.shape
    rays = pixel_rays(w, h, intrinsics) if rays is None else rays
    return rays * (depth_mm.astype(np.float64) / 1000.0)[..., None]


def fit_plane(points: np.ndarray, rng: np.random.Generator, iterations: int, tolerance_m: float
              ) -> tuple[np.ndarray, float]:
    """Dominant plane n . p + d = 0 of (N, 3) points, n oriented toward the camera (d > 0)."""
    if len(points) < 3:
        raise ValueError("too few valid depth pixels to find the desk plane")
    best, best_count = None, -1
    for _ in range(iterations):
        s = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(s[1] - s[0], s[2] - s[0])
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n = n / norm
        count = int((np.abs(points @ n - n @ s[0]) < tolerance_m).sum())
        if count > best_count:
            best, best_count = (n, float(-n @ s[0])), count
    if best is None:
        raise ValueError("the depth pixels are collinear: no desk plane")
    n, d = best
    inliers = points[np.abs(points @ n + d) < tolerance_m]
    centre = inliers.mean(0)
    n = np.linalg.eigh(np.cov((inliers - centre).T))[1][:, 0]  # the least-spread direction
    d = float(-n @ centre)
    return (n, d) if d > 0 else (-n, -d)


def geodesic_layers(blob: np.ndarray, seed: np.ndarray) -> tuple[np.ndarray, int]:
    """Within-blob 8-connected distance (in steps of one pixel) from the seed pixels; -1 outside.
    Works on the blob's bounding box."""
    ys, xs = np.nonzero(blob)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    box = blob[y0:y1, x0:x1].astype(np.uint8)
    reached = (seed[y0:y1, x0:x1] & blob[y0:y1, x0:x1]).astype(np.uint8)
    steps = np.full(box.shape, -1, np.int32)
    steps[reached > 0] = 0
    k = 0
    while True:
        grown = cv2.dilate(reached, _KERNEL) & box
        new = grown > reached
        if not new.any():
            break
        k += 1
        steps[new] = k
        reached = grown
    dist = np.full(blob.shape, -1, np.int32)
    dist[y0:y1, x0:x1] = steps
    return dist, k


class HandTracker:
    """Streaming hand track: ``reset()`` per reach, then ``step(depth_mm)`` per frame."""

    def __init__(self, intrinsics: np.ndarray, config: HandTrackConfig | None = None, seed: int = 0):
        self.intrinsics = np.asarray(intrinsics, float)
        self.config = config or HandTrackConfig()
        self.seed = seed
        s = nominal_shoulder_camera_m()
        self.shoulder_px = (self.intrinsics @ (s / max(s[2], 1e-3)))[:2]
        self._rays: np.ndarray | None = None  # per-pixel rays and distances to the shoulder, per image size
        self._shoulder_dist_px: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        self.plane: tuple[np.ndarray, float] | None = None
        self.static_z_m: np.ndarray | None = None  # desk objects' depth in the first frame, inf elsewhere
        self._rng = np.random.default_rng(self.seed)

    def step(self, depth_mm: np.ndarray) -> HandObservation:
        cfg = self.config
        h, w = depth_mm.shape
        if self._rays is None or self._rays.shape[:2] != (h, w):
            self._rays = pixel_rays(w, h, self.intrinsics)
            v, u = np.mgrid[0:h, 0:w]
            self._shoulder_dist_px = np.hypot(u - self.shoulder_px[0], v - self.shoulder_px[1])
        points = backproject(depth_mm, self.intrinsics, self._rays)
        valid = (depth_mm > 0) & (points[..., 2] < cfg.max_range_m)
        if self.plane is None:
            self.plane = fit_plane(points[valid], self._rng, cfg.plane_iterations, cfg.plane_tolerance_m)
        n, d = self.plane
        above = valid & (points @ n + d > cfg.min_height_m)
        if self.static_z_m is None:
            arm = self._arm_blob(above, points[..., 2])
            static = above & ~(arm if arm is not None else False)
            # a margin of 2 px: the sensor drops edge pixels at random, so an object's rim may
            # be missing from the first frame and come back later
            z = np.where(static, points[..., 2], np.inf).astype(np.float32)
            self.static_z_m = cv2.erode(z, np.ones((5, 5), np.uint8))
            return self._observe(points, above, arm)
        moving = above & (points[..., 2] < self.static_z_m - cfg.moved_m)
        return self._observe(points, moving, self._arm_blob(moving))

    def _arm_blob(self, above: np.ndarray, z_m: np.ndarray | None = None) -> np.ndarray | None:
        """The blob above the desk nearest the shoulder; with ``z_m``, cut along depth edges first
        (the first frame: a desk object beside the resting hand stands apart in depth)."""
        edge = np.zeros_like(above)
        for axis in (0, 1) if z_m is not None else ():
            jump = np.abs(np.diff(z_m, axis=axis)) > self.config.depth_edge_m
            if axis == 0:
                edge[1:] |= jump
                edge[:-1] |= jump
            else:
                edge[:, 1:] |= jump
                edge[:, :-1] |= jump
        closed = cv2.morphologyEx((above & ~edge).astype(np.uint8), cv2.MORPH_CLOSE, _KERNEL) & above
        k, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=4)
        big = [i for i in range(1, k) if stats[i, cv2.CC_STAT_AREA] >= self.config.min_blob_px]
        if not big:
            return None
        nearest = scipy.ndimage.minimum(self._shoulder_dist_px, labels, big)
        best = labels == big[int(np.argmin(nearest))]
        if z_m is None:
            return best
        return (cv2.dilate(best.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0) & above

    def _observe(self, points: np.ndarray, above: np.ndarray, blob: np.ndarray | None) -> HandObservation:
        if blob is None:
            nan = np.full(3, np.nan)
            return HandObservation(nan, nan, float("nan"), 0, False)
        ys, xs = np.nonzero(blob)
        h, w = blob.shape
        on_border = (xs <= 1) | (ys <= 1) | (xs >= w - 2) | (ys >= h - 2)
        if on_border.any():  # the arm leaves the image toward the shoulder: start there
            ys, xs = ys[on_border], xs[on_border]
        to_shoulder = self._shoulder_dist_px[ys, xs]
        n_seed = max(1, int(self.config.seed_fraction * len(xs)))
        near = np.argpartition(to_shoulder, n_seed - 1)[:n_seed]
        seed = np.zeros_like(blob)
        seed[ys[near], xs[near]] = True
        dist, far = geodesic_layers(blob, seed)
        tip = points[(dist >= far - self.config.tip_layers + 1) & above]
        hand = points[(dist >= far - self.config.hand_layers + 1) & above]
        if len(tip) == 0 or len(hand) == 0:
            nan = np.full(3, np.nan)
            return HandObservation(nan, nan, float("nan"), int(blob.sum()), False)
        extent = float(np.linalg.norm(np.ptp(hand, axis=0)))
        return HandObservation(np.median(tip, 0), np.median(hand, 0), extent, int(blob.sum()), True)


def track_depth(depth_mm: np.ndarray, intrinsics: np.ndarray | None = None,
                config: HandTrackConfig | None = None) -> dict[str, np.ndarray]:
    """A whole reach (T, H, W) -> ``tip_m`` (T, 3), ``hand_m`` (T, 3), ``hand_extent_m`` (T,),
    ``valid`` (T,); intrinsics default to the recordings' geometry for the image size."""
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 3 or depth_mm.dtype != np.uint16:
        raise ValueError(f"hand depth must be (T, H, W) uint16 mm, got {depth_mm.dtype} {depth_mm.shape}")
    k = intrinsics_for(depth_mm.shape[2], depth_mm.shape[1]) if intrinsics is None else intrinsics
    tracker = HandTracker(k, config)
    obs = [tracker.step(f) for f in depth_mm]
    return {"tip_m": np.stack([o.tip_m for o in obs]), "hand_m": np.stack([o.hand_m for o in obs]),
            "hand_extent_m": np.array([o.hand_extent_m for o in obs]), "valid": np.array([o.valid for o in obs])}


def grip_path_camera_m(trial: dict) -> np.ndarray:
    """The recorded grip path (room frame) in the D435 frame: the track's ground truth, for
    checking it (never an input)."""
    camera_T_room = np.linalg.inv(np.asarray(trial["room_T_hand_camera"], float))
    return (camera_T_room[:3, :3] @ np.asarray(trial["grip_center_m"], float).T).T + camera_T_room[:3, 3]
