"""Grasp, pre-grasp and lift poses of the hey5 hand from perceived cup affordances.

Hand frame: ``hand_grasping_frame`` of the URDF. Measured on the PyBullet model (see
docs/control.md): the palm's inner surface lies within 3 mm of the frame's x-z plane and
faces +y; the palm spans x in [-0.13, 0]; the four fingers start at x ~ 0.01, extend along
+x, are spread along z (index +0.04..+0.06, middle ~0, ring ~-0.03, little ~-0.065, thumb
above at +0.07..+0.12) and curl towards +y about z. The lowest point of the open hand is
~8.5 cm below the frame when z points up (little fingertip).

Both grasps keep the frame's z axis vertical (fingers curl about a vertical axis):

* **wrap-grasp** (affordance 2): the palm faces the cup's axis from approach direction
  ``a`` (frame y = a), the fingers wrap around the body; the frame stands ``radius + gap``
  from the axis.
* **handle-grasp** (affordance 3): a hook around the handle's outer (vertical) bar. The palm
  faces the cup from outside the handle (frame y = -handle direction) and the bar lies
  between the palm and the curling fingers. Two hooks of opposite chirality:
  ``upright`` (hand z up, thumb above; fingers along ``z x handle``) and ``inverted`` (hand
  upside down, thumb below, frame raised so the open thumb clears the table; fingers along
  ``handle x z``). The wrist (hand -x) lies on opposite sides of the handle, so the hook whose
  forearm points more toward the robot is tried first (:func:`forearm_toward_robot`): the
  upright hook for handles pointing to the robot's right, the inverted one for handles
  pointing to its left.
* **contain** (affordance 1) is never grasped.

The pre-grasp is the grasp backed off along the approach direction (and raised a little);
the lift pose is the grasp raised by ``lift_height_m``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from control.perception import CupEstimate

AFFORDANCES = ("handle", "wrap")
HANDLE_HOOKS = ("upright", "inverted")
UNSEEN_HANDLE_CONE_RAD = 0.7  # an unseen handle points away from the camera, within this of the view line


@dataclasses.dataclass
class GraspConfig:
    pregrasp_distance_m: float = 0.06  # back-off along the approach direction
    pregrasp_raise_m: float = 0.02  # pre-grasp slightly higher than the grasp
    lift_height_m: float = 0.14  # hand lift; the cup must rise >= 10 cm (a finger may catch the handle ~2-4 cm late)
    wrap_palm_gap_m: float = 0.006  # palm stops this far from the perceived body surface
    wrap_center_x_m: float = -0.01  # cup axis position along the hand x (palm side < 0)
    # bar centre in the hand frame (x, y). It was (0.045, 0.02) with a handle perceived ~4 mm too
    # close to the wall (control.perception.HANDLE_RADIAL_OFFSET_M), so the true bar of a hook
    # at yaw offset 0 sat at y ~0.016 -- where the hooks were tuned --, and at offsets of 0.6-0.9
    # rad ~3 mm nearer the finger roots, where the index tip closed past it onto the wall (seed
    # 200 trial 1, seed 300 trial 0). With the unbiased estimate the bar is placed there itself
    # (with it at y 0.02, seed 300 trial 8's upright hook pushed the handle away and turned the cup)
    handle_bar_in_hand_m: tuple[float, float] = (0.045, 0.016)
    handle_yaw_offset_rad: float = 0.0  # hand turned about the vertical (see handle_grasp)
    handle_yaw_offsets_rad: tuple[float, ...] = (0.0, -0.3, 0.3, -0.6, 0.6, -0.9, 0.9, -1.2, 1.2)  # candidates, best first
    handle_hook: str = "upright"  # "upright" (thumb up) | "inverted" (hand upside down, thumb down)
    handle_hooks: tuple[str, ...] = ("upright", "inverted")  # hook forms tried (the wrist-side one first)
    inverted_bar_below_frame_m: float = 0.045  # inverted hook: bar this far below the frame (index finger's middle)
    hand_low_extent_m: float = 0.085  # lowest hand point (little fingertip) below the frame (z up)
    hand_high_extent_m: float = 0.115  # highest hand point (open thumb) above the frame (z up; closest-point probe)
    table_clearance_m: float = 0.02  # kept between the lowest hand point and the table
    # a wrap entered from above (from_above): the pre-grasp this far straight above the grasp, so
    # the open hand's lowest point (hand_low_extent_m below the frame) passes over the cups' rims
    descent_m: float = 0.10


@dataclasses.dataclass
class GraspPlan:
    cup_index: int
    affordance: str  # "handle" | "wrap"
    grasp_pose: pin.SE3  # world pose of hand_grasping_frame at the grasp
    pregrasp_pose: pin.SE3
    lift_pose: pin.SE3
    approach_dir: np.ndarray  # unit, horizontal: the hand moves along it from pre-grasp to grasp
    hook: str = ""  # handle grasps: "upright" | "inverted" (HANDLE_HOOKS)
    yaw_offset_rad: float = 0.0  # handle grasps: the hand's turn about the vertical (handle_yaw_offset_rad)
    descent_m: float = 0.0  # > 0: entered straight down from this far above the grasp (from_above)

    def to_json(self) -> dict:
        return {"cup_index": self.cup_index, "affordance": self.affordance,
                "grasp_position_m": [float(v) for v in self.grasp_pose.translation],
                "pregrasp_position_m": [float(v) for v in self.pregrasp_pose.translation],
                "approach_dir": [float(v) for v in self.approach_dir]} | ({"hook": self.hook} if self.hook else {})


class GraspError(ValueError):
    """The requested grasp does not exist for this cup (e.g. no visible handle)."""


def hand_rotation(toward: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """Rotation of the hand frame with y along ``toward`` and z along ``up`` (x = y cross z)."""
    y = np.asarray(toward, float)
    y = y - (y @ up) * up
    y /= np.linalg.norm(y)
    x = np.cross(y, up)
    return np.column_stack([x, y, up])


def _poses(cfg: GraspConfig, R: np.ndarray, grasp_p: np.ndarray, approach: np.ndarray):
    grasp = pin.SE3(R, grasp_p)
    pre = pin.SE3(R, grasp_p - cfg.pregrasp_distance_m * approach + np.array([0, 0, cfg.pregrasp_raise_m]))
    lift = pin.SE3(R, grasp_p + np.array([0, 0, cfg.lift_height_m]))
    return grasp, pre, lift


def wrap_grasp(cup: CupEstimate, approach_yaw_rad: float, cfg: GraspConfig = GraspConfig()) -> GraspPlan:
    """Wrap the hand around the body, approaching horizontally along ``approach_yaw_rad``."""
    a = np.array([np.cos(approach_yaw_rad), np.sin(approach_yaw_rad), 0.0])
    R = hand_rotation(a)
    axis = cup.position_m[:2]
    z = cup.table_z_m + max(0.5 * cup.height_m, cfg.hand_low_extent_m + cfg.table_clearance_m)
    xy = axis - (cup.radius_m + cfg.wrap_palm_gap_m) * a[:2] - cfg.wrap_center_x_m * R[:2, 0]
    grasp, pre, lift = _poses(cfg, R, np.array([xy[0], xy[1], z]), a)
    return GraspPlan(cup.index, "wrap", grasp, pre, lift, a)


def handle_grasp(cup: CupEstimate, cfg: GraspConfig = GraspConfig()) -> GraspPlan:
    """Hook the fingers around the handle's outer bar, approaching it from outside."""
    if not cup.has_handle:
        raise GraspError(f"cup {cup.index} presents no handle-grasp affordance (no handle pixels seen)")
    # the palm faces the cup from outside the handle, turned by handle_yaw_offset_rad about the
    # vertical so the closing fingertips land on the bar rather than on the cup wall behind it
    if cfg.handle_hook not in HANDLE_HOOKS:
        raise GraspError(f"handle_hook must be one of {HANDLE_HOOKS}, got {cfg.handle_hook!r}")
    yaw = cup.handle_yaw_rad + np.pi + cfg.handle_yaw_offset_rad
    a = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    inverted = cfg.handle_hook == "inverted"
    R = hand_rotation(a, np.array([0.0, 0.0, -1.0 if inverted else 1.0]))
    bx, by = cfg.handle_bar_in_hand_m
    p = cup.handle_center_m - bx * R[:, 0] - by * R[:, 1]
    if inverted:  # the open thumb is the lowest point; the index finger meets the bar
        p[2] = max(cup.handle_center_m[2] + cfg.inverted_bar_below_frame_m,
                   cup.table_z_m + cfg.hand_high_extent_m + cfg.table_clearance_m)
    else:
        p[2] = max(cup.handle_center_m[2], cup.table_z_m + cfg.hand_low_extent_m + cfg.table_clearance_m)
    grasp, pre, lift = _poses(cfg, R, p, a)
    return GraspPlan(cup.index, "handle", grasp, pre, lift, a, hook=cfg.handle_hook,
                     yaw_offset_rad=cfg.handle_yaw_offset_rad)


def from_above(g: GraspPlan, descent_m: float) -> GraspPlan:
    """``g`` entered by a vertical descent: its pre-grasp ``descent_m`` straight above the grasp.
    Where a neighbouring cup stands within the horizontal back-off of the pre-grasp, the column
    above the grasp is still free."""
    pre = pin.SE3(g.grasp_pose.rotation, g.grasp_pose.translation + np.array([0.0, 0.0, descent_m]))
    return dataclasses.replace(g, pregrasp_pose=pre, descent_m=descent_m)


def forearm_toward_robot(cup: CupEstimate, hook: str, robot_xy: np.ndarray) -> float:
    """Cosine between the forearm (hand -x, at yaw offset 0) of a handle hook and the
    direction from the cup to the robot: the hook's fingers point along ``z x handle`` when
    upright and the other way when inverted, so the wrist lies on opposite sides."""
    u = np.array([np.cos(cup.handle_yaw_rad), np.sin(cup.handle_yaw_rad)])
    fingers = np.array([-u[1], u[0]]) * (1.0 if hook == "upright" else -1.0)
    to_robot = np.asarray(robot_xy, float)[:2] - cup.position_m[:2]
    return float(-fingers @ to_robot / max(np.linalg.norm(to_robot), 1e-9))


def _segment_point_distance_xy(p0: np.ndarray, p1: np.ndarray, q: np.ndarray) -> float:
    d = p1 - p0
    t = float(np.clip((q - p0) @ d / max(d @ d, 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p0 + t * d - q))


def neighbour_clearance_xy(plan: GraspPlan, others: list[CupEstimate], forearm_m: float = 0.35) -> float:
    """Smallest horizontal gap between the hand/forearm line and another perceived cup.

    The forearm is modelled as the segment from the pre-grasp and grasp frames back along the
    wrist direction (-x of the hand frame); cups as discs of radius + 3.5 cm (handle reach).
    """
    gap = np.inf
    for pose in (plan.pregrasp_pose, plan.grasp_pose):
        g = pose.translation[:2]
        w = -pose.rotation[:2, 0]
        tip = g + pose.rotation[:2, 0] * 0.10  # fingertips
        for cup in others:
            c = cup.position_m[:2]
            r = cup.radius_m + 0.035
            gap = min(gap, _segment_point_distance_xy(tip, g + w * forearm_m, c) - r)
    return float(gap)


def grasp_candidates(cup: CupEstimate, affordance: str, robot_xy: np.ndarray,
                     cfg: GraspConfig = GraspConfig(),
                     others: list[CupEstimate] | None = None) -> list[GraspPlan]:
    """Grasps to try, best first.

    Wrap: approach yaws from -90 to +180 degrees around the robot-to-cup direction, ordered by
    the horizontal clearance of hand and forearm to the other perceived cups (largest first;
    yaws whose clearance is under 1 cm, or with the handle in the way, go last).
    """
    if affordance not in AFFORDANCES:
        raise GraspError(f"affordance must be one of {AFFORDANCES} (contain is never grasped), got {affordance!r}")
    others = [o for o in (others or []) if o is not None and o.index != cup.index]
    if affordance == "handle":
        hooks = sorted(cfg.handle_hooks, key=lambda h: -forearm_toward_robot(cup, h, robot_xy))
        return [handle_grasp(cup, dataclasses.replace(cfg, handle_hook=h, handle_yaw_offset_rad=o))
                for h in hooks for o in cfg.handle_yaw_offsets_rad]
    d = cup.position_m[:2] - np.asarray(robot_xy, float)[:2]
    yaw0 = float(np.arctan2(d[1], d[0]))
    plans = [wrap_grasp(cup, yaw0 + o, cfg) for o in np.radians(np.arange(-90, 181, 15))]
    if not others:
        scored = [(1.0, g) for g in sorted(plans, key=lambda g: abs(float(np.arctan2(g.approach_dir[1],
                                                                                     g.approach_dir[0])) - yaw0))]
    else:
        scored = [(neighbour_clearance_xy(g, others), g) for g in plans]
    # a handle should not be where the palm lands or where the fingers close (they would touch
    # the handle instead of the body), and the hand/forearm line should clear the other cups by
    # 1 cm (a conservative 2-D model; the collision checker decides): such yaws go last
    # among the yaws with the handle in the way, those where it is in the way for the smaller
    # share of the directions an unseen handle may point to come first (seed 400 trial 2: the
    # first wrap's fingers pointed straight behind the cup, where a hidden handle most likely is,
    # and closed on it; a wrap with only the edge of that cone in the fingers' region holds)
    scored.sort(key=lambda sg: (sg[0] < 0.01, handle_in_the_way(cup, sg[1], robot_xy),
                                handle_in_the_way_share(cup, sg[1], robot_xy),
                                -min(sg[0], 0.08)))  # beyond 8 cm: yaw order
    return [g for _, g in scored]


def _handle_yaws(cup: CupEstimate, robot_xy: np.ndarray | None, n_unseen: int) -> list[float]:
    """Directions the handle may point to: the perceived one, or for an unseen handle
    ``n_unseen`` directions evenly over +-``UNSEEN_HANDLE_CONE_RAD`` around the robot-to-cup
    direction (it hides behind the body, pointing away from the robot's camera)."""
    if cup.has_handle and cup.handle_yaw_rad is not None:
        return [cup.handle_yaw_rad]
    if robot_xy is None:
        return []
    d = cup.position_m[:2] - np.asarray(robot_xy, float)[:2]
    y0 = float(np.arctan2(d[1], d[0]))
    return [float(v) for v in y0 + np.linspace(-UNSEEN_HANDLE_CONE_RAD, UNSEEN_HANDLE_CONE_RAD, n_unseen)]


def _in_the_way(plan: GraspPlan, yaw: float) -> bool:
    a = plan.approach_dir[:2]
    x = plan.grasp_pose.rotation[:2, 0]
    u = np.array([np.cos(yaw), np.sin(yaw)])
    return bool(u @ -a > 0.3 or (u @ x > 0.3 and u @ a < 0.6))


def handle_in_the_way(cup: CupEstimate, plan: GraspPlan, robot_xy: np.ndarray | None = None) -> bool:
    """For a wrap-grasp: does the handle point at the palm (``-approach``) or into the region
    where the fingers close (hand +x, not on the far side of the cup)?

    A seen handle is tested at its perceived direction. An unseen one hides behind the body,
    i.e. points away from the robot's camera: it is tested at the robot-to-cup direction and
    +-``UNSEEN_HANDLE_CONE_RAD`` around it (needs ``robot_xy``)."""
    return any(_in_the_way(plan, yaw) for yaw in _handle_yaws(cup, robot_xy, 3))


def handle_in_the_way_share(cup: CupEstimate, plan: GraspPlan, robot_xy: np.ndarray | None = None,
                            n_unseen: int = 15) -> float:
    """The share of the handle's possible directions (:func:`_handle_yaws`) for which it is in
    the way of a wrap-grasp (:func:`handle_in_the_way`): 0 or 1 for a seen handle; for an unseen
    one, how much of the cone behind the cup lies at the palm or in the fingers' closing region."""
    yaws = _handle_yaws(cup, robot_xy, n_unseen)
    return float(np.mean([_in_the_way(plan, yaw) for yaw in yaws])) if yaws else 0.0
