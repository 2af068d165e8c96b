"""Cup and handle 3D estimates from the robot's own camera: depth + affordance masks.

Inputs are what the robot perceives (an observation of :class:`sim.scene.TableScene`, or the
same keys from the affordance network): ``depth_m`` (or ``depth_mm``), ``affordance`` labels
(0 bg, 1 contain, 2 wrap-grasp, 3 handle-grasp), per-cup instance pixels (``cup_instance``,
or the boxes ``cup_bboxes_px`` when no instance map is given), ``intrinsics`` and
``world_T_camera``. No simulator ground truth is read here; :func:`estimation_errors`
compares an estimate with the ground truth afterwards.

Per cup (upright on the table):

* body: the wrap-grasp pixels (outer wall) are back-projected to world points and a vertical
  circle is fitted to their x, y (algebraic least squares, radius clipped to a plausible
  mug range); the rim height is a high percentile of the points' z; the table plane is the
  median z of background pixels just below the cup's box.
* handle (if any handle-grasp pixels are seen, counting only those within
  ``HANDLE_MAX_REACH_M`` of the wall and between table and rim): direction = horizontal
  direction from the body axis to the handle points' centroid; position = the outer arc middle, i.e. the 95th
  percentile radial extent of the handle points minus 1 mm, at their median z (the camera sees
  the tube's side, not its outermost line: that percentile lies ~4 mm inside the outer edge, i.e.
  about on the tube's centre line; see ``HANDLE_RADIAL_OFFSET_M``).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from sim import labels

MIN_BODY_PIXELS = 12
MIN_HANDLE_PIXELS = 4
RADIUS_RANGE_M = (0.025, 0.06)
# from the 95th percentile radial extent of the seen handle points to the outer arc's tube
# centre. It was one tube radius (5 mm), but the seen points are the tube's side facing the
# camera, whose 95th percentile lies ~4 mm inside the outer edge: the handle came out 3.7 mm
# (median; p5 -8.6, p95 -1.0) too close to the wall over the pickup scenario's 92 seen handles
# with the learned masks, 3.6 mm (p5 -7.9, p95 -0.8) over 95 with ground-truth masks. At a hook
# turned 0.6-0.9 rad that bias moves the bar ~4 mm toward the finger roots, and the index tip
# then closed past it onto the wall (seed 200 trial 1, seed 300 trial 0). With 1 mm: median +0.3.
HANDLE_RADIAL_OFFSET_M = 0.001
HANDLE_MAX_REACH_M = 0.05  # farthest a handle point may lie off the perceived wall (mugs: 2.2-3.2 cm + tube)
TABLE_MARGIN_M = 0.004  # body points this close to the table plane are table, not cup


@dataclasses.dataclass
class CupEstimate:
    index: int
    position_m: np.ndarray  # centre of the bottom, on the table (world)
    radius_m: float
    height_m: float
    table_z_m: float
    n_body_points: int
    has_handle: bool
    handle_center_m: np.ndarray | None = None
    handle_yaw_rad: float | None = None
    n_handle_points: int = 0

    def to_json(self) -> dict:
        return {
            "index": self.index,
            "position_m": [float(v) for v in self.position_m],
            "radius_m": float(self.radius_m),
            "height_m": float(self.height_m),
            "has_handle": self.has_handle,
            "handle_center_m": None if self.handle_center_m is None else [float(v) for v in self.handle_center_m],
            "handle_yaw_rad": None if self.handle_yaw_rad is None else float(self.handle_yaw_rad),
        }


def backproject(depth_m: np.ndarray, intrinsics: np.ndarray, world_T_camera: np.ndarray,
                mask: np.ndarray) -> np.ndarray:
    """World points (N, 3) of the masked pixels with valid depth."""
    v, u = np.nonzero(mask & (depth_m > 0) & np.isfinite(depth_m))
    d = depth_m[v, u].astype(np.float64)
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    pc = np.stack([(u - cx) * d / fx, (v - cy) * d / fy, d], axis=1)
    return pc @ world_T_camera[:3, :3].T + world_T_camera[:3, 3]


def fit_vertical_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Kasa algebraic circle fit: centre (2,) and radius."""
    A = np.column_stack([2 * xy[:, 0], 2 * xy[:, 1], np.ones(len(xy))])
    b = (xy ** 2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:2]
    r = float(np.sqrt(max(sol[2] + c @ c, 0.0)))
    return c, r


def robust_circle_fit(xy: np.ndarray, iterations: int = 2) -> tuple[np.ndarray, float]:
    """Kasa fit, then refits on the points within max(4 mm, 2.5 MAD) of the circle (mask
    pixels that belong to something else lie off the cup's wall)."""
    center, radius = fit_vertical_circle(xy)
    for _ in range(iterations):
        res = np.abs(np.linalg.norm(xy - center, axis=1) - radius)
        keep = res < max(0.004, 2.5 * float(np.median(res)) * 1.4826)
        if keep.sum() < max(MIN_BODY_PIXELS, len(xy) // 2):
            break
        center, radius = fit_vertical_circle(xy[keep])
    return center, radius


def _depth_m(obs: dict) -> np.ndarray:
    if "depth_m" in obs:
        return np.asarray(obs["depth_m"], dtype=np.float64)
    return np.asarray(obs["depth_mm"], dtype=np.float64) / 1000.0


def estimate_cups(obs: dict) -> list[CupEstimate | None]:
    """One estimate per cup box (``None`` where the cup is not seen well enough)."""
    depth = _depth_m(obs)
    aff = np.asarray(obs["affordance"])
    K = np.asarray(obs["intrinsics"], dtype=np.float64)
    T = np.asarray(obs["world_T_camera"], dtype=np.float64)
    boxes = np.asarray(obs["cup_bboxes_px"])
    inst = obs.get("cup_instance")
    h, w = depth.shape
    out: list[CupEstimate | None] = []
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        if x0 < 0:
            out.append(None)
            continue
        in_box = np.zeros((h, w), bool)
        in_box[y0:y1 + 1, x0:x1 + 1] = True
        member = in_box & (np.asarray(inst) == i) if inst is not None else in_box
        body_mask = member & (aff == labels.WRAP_GRASP)
        body_pts = backproject(depth, K, T, body_mask)
        if len(body_pts) < MIN_BODY_PIXELS:
            out.append(None)
            continue
        # The mask's outline is where a learned mask bleeds onto the table behind the cup and
        # where depth mixes cup and background: fit the inner pixels when enough remain.
        rim_z = float(np.percentile(body_pts[:, 2], 98))  # the whole mask: erosion would lower the rim
        inner = cv2.erode(body_mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        inner_pts = backproject(depth, K, T, inner)
        if len(inner_pts) >= MIN_BODY_PIXELS:
            body_pts = inner_pts
        # table plane: background pixels in a band just below / around the box
        band = np.zeros((h, w), bool)
        band[y1 + 1:min(h, y1 + 6), max(0, x0 - 3):min(w, x1 + 4)] = True
        band[y0:y1 + 1, max(0, x0 - 4):x0] = True
        band[y0:y1 + 1, x1 + 1:min(w, x1 + 5)] = True
        bg = backproject(depth, K, T, band & (aff == labels.BACKGROUND))
        zmin = float(np.percentile(body_pts[:, 2], 2))
        if len(bg):
            near = bg[np.abs(bg[:, 2] - zmin) < 0.05]
            table_z = float(np.median(near[:, 2])) if len(near) >= 3 else zmin
        else:
            table_z = zmin
        above = body_pts[body_pts[:, 2] > table_z + TABLE_MARGIN_M]  # points on the table are not the cup
        if len(above) >= MIN_BODY_PIXELS:
            body_pts = above
        center, radius = robust_circle_fit(body_pts[:, :2])
        mean_xy = body_pts[:, :2].mean(axis=0)
        if not (RADIUS_RANGE_M[0] <= radius <= RADIUS_RANGE_M[1]):
            # arc too short or noisy: push the visible surface's centroid back by a prior radius
            radius = float(np.clip(radius, *RADIUS_RANGE_M))
            view = mean_xy - T[:2, 3]
            view /= np.linalg.norm(view)
            center = mean_xy + view * radius * 0.8
        # the rim (labelled wrap-grasp) may be seen from above: a contain pixel raises it
        est = CupEstimate(index=i, position_m=np.array([center[0], center[1], table_z]), radius_m=radius,
                          height_m=max(rim_z - table_z, 0.0), table_z_m=table_z,
                          n_body_points=len(body_pts), has_handle=False)
        handle_pts = backproject(depth, K, T, member & (aff == labels.HANDLE_GRASP))
        # a handle stands at most HANDLE_MAX_REACH_M off the wall, between table and rim: handle
        # pixels whose depth lies beyond are a learned mask bled onto what is behind the cup
        # (seed 500 trial 7: points 10 cm out put the handle 7 cm off and the hook closed on air)
        off_axis = np.linalg.norm(handle_pts[:, :2] - center, axis=1)
        handle_pts = handle_pts[(off_axis <= radius + HANDLE_MAX_REACH_M)
                                & (handle_pts[:, 2] > table_z + TABLE_MARGIN_M) & (handle_pts[:, 2] <= rim_z + 0.01)]
        if len(handle_pts) >= MIN_HANDLE_PIXELS:
            rel = handle_pts[:, :2] - center
            d = rel.mean(axis=0)
            if np.linalg.norm(d) > 1e-6:
                u = d / np.linalg.norm(d)
                reach = float(np.percentile(rel @ u, 95))
                z = float(np.median(handle_pts[:, 2]))
                hc = np.array([*(center + u * (reach - HANDLE_RADIAL_OFFSET_M)), z])
                est.has_handle = True
                est.handle_center_m = hc
                est.handle_yaw_rad = float(np.arctan2(u[1], u[0]))
                est.n_handle_points = len(handle_pts)
        out.append(est)
    return out


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def estimation_errors(estimates: list[CupEstimate | None], cups) -> list[dict]:
    """Per-cup error of an estimate against ground truth ``CupSpec`` objects (metres, rad)."""
    rows = []
    for est, cup in zip(estimates, cups):
        if est is None:
            rows.append({"index": cup.index, "seen": False})
            continue
        row = {
            "index": cup.index,
            "seen": True,
            "position_error_m": float(np.linalg.norm(est.position_m - cup.position_m)),
            "position_xy_error_m": float(np.linalg.norm(est.position_m[:2] - cup.position_m[:2])),
            "radius_error_m": float(est.radius_m - cup.radius_m),
            "height_error_m": float(est.height_m - cup.height_m),
            "has_handle": est.has_handle,
        }
        if est.has_handle:
            row["handle_position_error_m"] = float(np.linalg.norm(est.handle_center_m - cup.handle_center_m()))
            row["handle_yaw_error_rad"] = abs(_wrap(est.handle_yaw_rad - cup.handle_yaw_rad))
        rows.append(row)
    return rows
