"""Base placement: where TIAGo's base stands so the arm reaches a grasp's poses with joint margin.

Candidate placements on a grid behind the table edge, ordered by the PMB2's travel time
(:func:`base_candidates`), each tried with the arm IK of :class:`control.kinematics.TiagoKinematics`
from a few ready postures (:func:`place_base`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from control.base_drive import drive_time_s
from control.kinematics import BASE_ANGULAR_LIMITS, BASE_LINEAR_LIMITS, IKResult, TiagoKinematics

# Arm postures used as IK seeds / null-space posture targets for forward reaching
# (found by random-restart IK over the cup region, chosen for joint-limit margin).
READY_POSTURES = (
    np.array([0.25, 1.6, -0.2, -1.6, 1.6, 1.6, -0.9, -0.6]),
    np.array([0.25, 2.3, 0.3, 0.8, 2.0, 0.8, -0.9, 1.3]),
    np.array([0.25, 0.6, -0.4, -1.6, 1.5, -1.4, 0.9, 0.0]),
)
# The same for the inverted handle hook (hand z down, thumb below; control.grasps): found by
# random-restart IK (150 iterations, 30 restarts) for inverted hooks at cups 0.58-0.75 m ahead,
# +-0.15 m sideways, handles pointing 20-200 deg (world); one per family of solutions
# (handles pointing left 45-90 deg / 90-120 deg / toward the robot 140-180 deg).
INVERTED_HAND_READY_POSTURES = (
    np.array([0.25, 2.44, 0.7, 1.32, 1.95, -1.43, -0.58, -0.85]),
    np.array([0.25, 0.44, -0.3, -2.05, 1.95, 0.92, -0.89, 0.74]),
    np.array([0.25, 0.53, 0.66, -1.56, 2.25, 1.54, 0.68, 0.68]),
)


@dataclasses.dataclass
class BasePlacementConfig:
    """The base grid behind the table edge and the arm solves tried from each placement."""

    base_radius_m: float = 0.30  # PMB2 footprint radius (0.27 m) plus a margin
    table_front_x_m: float = 0.50  # the base must stay behind the table's front edge
    table_margin_m: float = 0.03
    joint_margin_rad: float = 0.05  # reachable "with margin": arm joints this far from limits
    standoffs_m: tuple[float, ...] = (0.0, 0.1, 0.2)
    lateral_offsets_m: tuple[float, ...] = (0.0, 0.15, -0.15, 0.3, -0.3)
    yaw_offsets_rad: tuple[float, ...] = (0.0, -0.5, 0.5)
    # an arm solve gives up after this many iterations (converging solves take 5 median, at most
    # 25 in 96 %; failing ones 32)
    ik_iterations: int = 25
    # the grasp pose's solve from each seed stops here first and goes on (to ik_iterations) only
    # when it came this close (6D residual, m / rad): on the bench's rest plans 88 % of the arm IK
    # iterations went to solves that fail, whose residual after 12 is 0.24 median, while 50 of 59
    # solves converging after the 12th were below 0.13 there (issue-33-profile.md)
    ik_probe_iterations: int = 12
    ik_near_miss_residual: float = 0.15
    # for the grasp the search chose, this many places the PMB2 drives to faster are tried
    # (drive_candidates), each at least this much faster than the placement chosen
    drive_alternatives: int = 4
    drive_min_gain_s: float = 0.25


@dataclasses.dataclass
class ReachPlan:
    """Where the base stands and the arm configurations reaching every requested pose from there."""

    success: bool
    base_xyyaw: np.ndarray | None
    dofs: list[np.ndarray]  # one configuration per requested pose (same base)
    ik: list[IKResult]
    margin_rad: float
    message: str
    ik_calls: int = 0


def _arm_margin(kin: TiagoKinematics, dofs: np.ndarray) -> tuple[float, float]:
    d = np.asarray(dofs)
    m = np.minimum(d - kin.lower, kin.upper - d)
    return float(m[4:].min()), float(m[3])


def travel_time_s(distance: float, v_max: float, a_max: float) -> float:
    """Rest-to-rest time of one dof with velocity and acceleration limits (jerk ignored)."""
    d = abs(float(distance))
    if d * a_max < v_max * v_max:
        return 2.0 * np.sqrt(d / a_max)
    return d / v_max + v_max / a_max


def _grid(target: np.ndarray, x_max: float, cfg: BasePlacementConfig) -> list[tuple[np.ndarray, float]]:
    """The grid behind the table edge: (x, y), yaw offset; ``standoffs_m`` back,
    ``lateral_offsets_m`` sideways from the target, facing it plus ``yaw_offsets_rad``."""
    return [(np.array([x_max - back, target[1] + lat]), dyaw)
            for lat in cfg.lateral_offsets_m for back in cfg.standoffs_m for dyaw in cfg.yaw_offsets_rad]


def _facing(target: np.ndarray, xy: np.ndarray, dyaw: float, start: np.ndarray) -> np.ndarray:
    """The base pose at ``xy`` facing ``target`` plus ``dyaw``, its yaw on the start yaw's branch."""
    d = target - xy
    yaw = float(np.arctan2(d[1], d[0])) + dyaw
    dy = float(np.arctan2(np.sin(yaw - start[2]), np.cos(yaw - start[2])))
    return np.array([xy[0], xy[1], start[2] + dy])


def base_candidates(target_xy: np.ndarray, start_xyyaw: np.ndarray,
                    cfg: BasePlacementConfig = BasePlacementConfig()) -> list[np.ndarray]:
    """Base poses to try for a grasp at ``target_xy``, cheapest travel first.

    The start pose itself comes first when it stands behind the table edge (no base motion:
    the arm alone reaches), then the grid behind the table edge (:func:`_grid`), ordered by the
    base's rest-to-rest travel time were it holonomic (the dofs synchronised: the slowest counts).
    The order is what decides which grasp the search meets first, so it is kept as it was for
    the holonomic base; the PMB2 drives to the placement chosen (turn, drive, turn), and
    :func:`drive_candidates` offers the places nearer by that drive for the grasp chosen.
    """
    start = np.asarray(start_xyyaw, float)
    x_max = cfg.table_front_x_m - cfg.base_radius_m - cfg.table_margin_m
    target = np.asarray(target_xy, float)[:2]
    out: list[tuple[float, np.ndarray]] = []
    if start[0] <= x_max + 1e-9:
        out.append((-1.0, start.copy()))
    v, a = BASE_LINEAR_LIMITS[0] / np.sqrt(2), BASE_LINEAR_LIMITS[1] / np.sqrt(2)
    for xy, dyaw in _grid(target, x_max, cfg):
        pose = _facing(target, xy, dyaw, start)
        t = max(travel_time_s(xy[0] - start[0], v, a), travel_time_s(xy[1] - start[1], v, a),
                travel_time_s(pose[2] - start[2], BASE_ANGULAR_LIMITS[0], BASE_ANGULAR_LIMITS[1]))
        out.append((t + 0.05 * abs(dyaw), pose))
    out.sort(key=lambda c: c[0])
    return [b for _, b in out]


def drive_candidates(target_xy: np.ndarray, start_xyyaw: np.ndarray, than_xyyaw: np.ndarray,
                     cfg: BasePlacementConfig = BasePlacementConfig()) -> list[np.ndarray]:
    """Base poses the PMB2 drives to faster than to ``than_xyyaw`` (turn, drive, turn:
    :func:`control.base_drive.drive_time_s`), fastest first, at most ``cfg.drive_alternatives``:
    the start turned in place to face the target, the points of the start heading's line at the
    grid's standoffs facing it (no turn before the drive), and the grid facing the target.
    A function of the target, the start and ``than_xyyaw`` only."""
    start = np.asarray(start_xyyaw, float)
    x_max = cfg.table_front_x_m - cfg.base_radius_m - cfg.table_margin_m
    target = np.asarray(target_xy, float)[:2]
    limit = drive_time_s(start, than_xyyaw) - cfg.drive_min_gain_s
    spots = _drive_straight_spots(start, x_max, cfg) + [xy for xy, dyaw in _grid(target, x_max, cfg) if dyaw == 0.0]
    out: list[tuple[float, np.ndarray]] = []
    for xy in spots:
        pose = _facing(target, xy, 0.0, start)
        t = drive_time_s(start, pose)
        if t < limit and not any(np.allclose(pose, b, atol=1e-9) for _, b in out) \
                and not np.allclose(pose, than_xyyaw, atol=1e-9):
            out.append((t, pose))
    out.sort(key=lambda c: c[0])
    return [b for _, b in out[:cfg.drive_alternatives]]


def _grasp_solve(kin: TiagoKinematics, pose: pin.SE3, seed: np.ndarray, move_torso: bool,
                 cfg: BasePlacementConfig) -> IKResult:
    """The first pose's arm solve from ``seed``: a short one, continued from where it got (the
    posture still pulled toward ``seed``) only for a near miss (``ik_near_miss_residual``)."""
    probe = min(cfg.ik_probe_iterations, cfg.ik_iterations)
    r = kin.ik(pose, seed, move_torso=move_torso, max_iterations=probe)
    if r.success or probe >= cfg.ik_iterations or r.residual >= cfg.ik_near_miss_residual:
        return r
    more = kin.ik(pose, r.dofs, move_torso=move_torso, max_iterations=cfg.ik_iterations - probe, posture_dofs=seed)
    return dataclasses.replace(more, iterations=r.iterations + more.iterations)


def _drive_straight_spots(start: np.ndarray, x_max: float, cfg: BasePlacementConfig) -> list[np.ndarray]:
    """Where the PMB2 stands without a sideways detour (no turn before it drives): the start
    itself (turning in place) and the points of its heading's line at the grid's standoffs."""
    c, s = np.cos(start[2]), np.sin(start[2])
    out = [start[:2].copy()] if start[0] <= x_max + 1e-9 else []
    if abs(c) > 0.5:  # (a heading along the table edge meets the standoffs far off)
        out += [start[:2] + (x_max - back - start[0]) / c * np.array([c, s]) for back in cfg.standoffs_m]
    return out


def place_base(kin: TiagoKinematics, poses: list[pin.SE3],
               cfg: BasePlacementConfig = BasePlacementConfig(),
               start_xyyaw: np.ndarray | None = None, accept=None, *,
               bases: list[np.ndarray] | None = None, torso_m: float | None = None,
               seeds: list[np.ndarray] | None = None, accept_first=None) -> ReachPlan:
    """Where the base must stand so every pose in ``poses`` is reachable with joint margin.

    Candidate base poses: ``bases`` if given, else :func:`base_candidates` (the start pose
    first, then the grid behind the table edge in order of travel time). For each candidate
    and arm seed (``seeds``, default :data:`READY_POSTURES`; IK seed and null-space posture),
    the arm IK (base fixed; the torso fixed at ``torso_m`` when given) is solved for every pose
    in turn, each seeded by the previous solution. The first candidate whose solutions all
    keep ``joint_margin_rad`` from the arm joint limits (and, if given, pass
    ``accept(solutions) -> bool``, e.g. a collision check) wins; otherwise a clear failure
    (unreachable / too close to limits / rejected) is returned.

    The first pose's solution is tested before the other poses are solved: a solution without
    the joint margin fails the candidate's margin test whatever the others give, and so does one
    that fails ``accept_first(solution) -> bool`` (a necessary condition of ``accept``, e.g. the
    grasp configuration itself clears the obstacles), so neither costs the remaining solves. The
    candidate that wins is the same as without these tests; only a failure's message (which
    test the rejected candidates failed) can differ.
    """
    start = np.zeros(3) if start_xyyaw is None else np.asarray(start_xyyaw, float)
    target = poses[0].translation
    cands = bases if bases is not None else base_candidates(target[:2], start, cfg)
    seeds = list(READY_POSTURES) if seeds is None else list(seeds)
    move_torso = torso_m is None
    best = None
    rejected = 0
    calls = 0
    for base in cands:
        if kin.wrist_beyond_reach(poses[0], base, torso_m):
            continue  # every solve of the first pose from here would fail (and nothing else would change)
        for ready in seeds:
            seed = np.concatenate([np.asarray(base, float)[:3], ready])
            if not move_torso:
                seed[3] = torso_m
            calls += 1
            r = _grasp_solve(kin, poses[0], seed, move_torso, cfg)
            if not r.success:
                continue
            arm_m = _arm_margin(kin, r.dofs)[0]
            if arm_m < cfg.joint_margin_rad:  # the chain's margin is at most this one's
                if best is None or arm_m > best:
                    best = arm_m
                continue
            if accept_first is not None and not accept_first(r.dofs):
                rejected += 1
                continue
            sols, results = [r.dofs], [r]
            for pose in poses[1:]:
                calls += 1
                rr = kin.ik(pose, sols[-1], move_torso=move_torso, max_iterations=cfg.ik_iterations)
                if not rr.success:
                    break
                sols.append(rr.dofs)
                results.append(rr)
            if len(sols) < len(poses):
                continue
            arm_m = min([arm_m] + [_arm_margin(kin, s)[0] for s in sols[1:]])  # (the first one's is known)
            if arm_m >= cfg.joint_margin_rad:
                if accept is None or accept(sols):
                    return ReachPlan(True, np.asarray(base, float)[:3].copy(), sols, results, arm_m, "reachable",
                                     ik_calls=calls)
                rejected += 1
                continue
            if best is None or arm_m > best:
                best = arm_m
    if rejected:
        msg = (f"target reachable from {rejected} base placements, but each was rejected "
               f"(collision check)")
    elif best is not None:
        msg = (f"target reachable only {best:.3f} rad from an arm joint limit "
               f"(< {cfg.joint_margin_rad} rad margin) from every base placement tried")
    else:
        msg = (f"target at {np.round(target, 3).tolist()} unreachable: IK failed from all "
               f"{len(cands)} base placements x {len(seeds)} postures tried")
    return ReachPlan(False, None, [], [], float("nan"), msg, ik_calls=calls)
