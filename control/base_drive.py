"""How TIAGo's PMB2 base moves: a differential drive, never sideways.

The base is the first three controller dofs (x, y, yaw; :data:`control.kinematics.DOF_NAMES`).
A differential drive can turn in place or drive along its heading (forwards or backwards), so
every base motion here is one of these two *pure* legs:

* :func:`drive_corners` -- the configurations a motion from rest to rest passes: where the
  base's translation is not along its heading, it turns in place to the travel direction (the
  nearer of driving forwards or backwards), drives straight, and turns to the goal's yaw; the
  torso and arm move on the last leg (the start posture, usually tucked, is kept while the
  base turns and drives). Each leg is a straight joint-space segment: what
  :class:`control.motion.OnlineTrajectory` executes from rest and what
  :meth:`control.checker.ClearanceChecker.segment_free` checks (:func:`drive_legs`).
* :class:`BaseRoute` -- the base on its own while the arm re-targets from a moving state: it
  goes on along the line it is moving on when the route to the new goal begins with that line,
  else brakes along it and then follows :func:`drive_corners` from where it stopped. Its
  behaviour is a function of the base's position, velocity and acceleration and the goal only,
  so a preview started from the same state moves the same way.
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from control.kinematics import BASE_ANGULAR_LIMITS, BASE_LINEAR_LIMITS

BASE_DOFS = slice(0, 3)  # x (m), y (m), yaw (rad)
ALIGNED_RAD = 1e-10  # a translation this close to the heading is driven as it is (lateral speed <= 1e-10 x forward)
ROUNDING_M = 1e-12  # a translation shorter than this is rounding residue (a join corner's), moved with the turn
PARALLEL_TOL = 1e-9  # two leg directions (unit vectors) this close are the same line


def _drive_yaw(yaw_rad: float, dx: float, dy: float) -> float:
    """The yaw to drive (dx, dy) from: the travel direction or its opposite (backwards), the one
    nearer ``yaw_rad`` within the base's +-pi yaw limits; ``yaw_rad`` itself when aligned."""
    h = float(np.arctan2(dy, dx))
    options = [y for y in (h, h - np.pi, h + np.pi) if -np.pi <= y <= np.pi]
    best = min(options, key=lambda y: abs(y - yaw_rad))
    return yaw_rad if abs(best - yaw_rad) < ALIGNED_RAD else best


def drive_corners(start, target) -> list[np.ndarray]:
    """The corners (configurations, ``target`` last) a differential-drive base passes from
    ``start`` to ``target`` at rest, every leg a pure turn in place or a pure drive along the
    heading; ``[target]`` when the straight segment is one already. Works on full dof vectors
    (base first) and on base-only 3-vectors."""
    start, target = np.asarray(start, float), np.asarray(target, float)
    dx, dy = target[0] - start[0], target[1] - start[1]
    if np.hypot(dx, dy) < ROUNDING_M:
        return [target]  # a turn in place (torso and arm along)
    yaw = _drive_yaw(float(start[2]), dx, dy)
    if yaw == start[2] and target[2] == start[2]:
        return [target]  # a drive along the heading (torso and arm along)
    corners = []
    if yaw != start[2]:
        turn = start.copy()
        turn[2] = yaw
        corners.append(turn)
    drive = (corners[-1] if corners else start).copy()
    drive[:2] = target[:2]
    if target[2] == yaw:
        corners.append(target)  # no turn at the end: the arm moves along the drive
    else:
        corners += [drive, target]
    return corners


def drive_legs(start, target) -> list[tuple[np.ndarray, np.ndarray]]:
    """The straight segments of :func:`drive_corners` as (from, to) pairs."""
    pts = [np.asarray(start, float), *drive_corners(start, target)]
    return list(zip(pts[:-1], pts[1:]))


def lateral_speed_mps(xyyaw, velocity) -> float:
    """The base's speed sideways in its own frame (0 for a differential drive)."""
    yaw, vx, vy = float(xyyaw[2]), float(velocity[0]), float(velocity[1])
    return abs(-np.sin(yaw) * vx + np.cos(yaw) * vy)


def _rest_to_rest_s(distance: float, v_max: float, a_max: float) -> float:
    """Rest-to-rest time along one line with velocity and acceleration limits (jerk ignored)."""
    d = abs(float(distance))
    if d * a_max < v_max * v_max:
        return 2.0 * np.sqrt(d / a_max)
    return d / v_max + v_max / a_max


def drive_time_s(start_xyyaw, goal_xyyaw) -> float:
    """How long the base takes from one pose to another at rest, by its turn, drive and turn
    within the base dofs' limits (jerk ignored): what orders the base placements."""
    s2 = np.sqrt(2.0)
    vmax = np.array([BASE_LINEAR_LIMITS[0] / s2, BASE_LINEAR_LIMITS[0] / s2, BASE_ANGULAR_LIMITS[0]])
    amax = np.array([BASE_LINEAR_LIMITS[1] / s2, BASE_LINEAR_LIMITS[1] / s2, BASE_ANGULAR_LIMITS[1]])
    total = 0.0
    for a, b in drive_legs(np.asarray(start_xyyaw, float)[:3], np.asarray(goal_xyyaw, float)[:3]):
        w = b - a
        dist = float(np.linalg.norm(w))
        if dist > 0:
            v, acc, _ = _line_limits(w / dist, vmax, amax, amax)
            total += _rest_to_rest_s(dist, v, acc)
    return total


def _line_limits(direction: np.ndarray, vmax, amax, jmax) -> tuple[float, float, float]:
    """Limits of the path parameter along ``direction`` so every dof stays within its own."""
    moving = np.abs(direction) > 1e-15
    d = np.abs(direction[moving])
    return (float(np.min(np.asarray(vmax)[moving] / d)), float(np.min(np.asarray(amax)[moving] / d)),
            float(np.min(np.asarray(jmax)[moving] / d)))


class BaseRoute:
    """The base's own jerk-limited motion, one pure leg at a time (one Ruckig path parameter
    along the leg's line), toward a goal; ``vmax``, ``amax``, ``jmax``: the base dofs' limits."""

    def __init__(self, vmax, amax, jmax, dt_s: float):
        self.vmax, self.amax, self.jmax = (np.asarray(v, float).copy() for v in (vmax, amax, jmax))
        self.otg, self.inp, self.out = Ruckig(1, dt_s), InputParameter(1), OutputParameter(1)
        self.position, self.velocity, self.acceleration = np.zeros(3), np.zeros(3), np.zeros(3)
        self.goal = np.zeros(3)
        self.finished = True
        self._origin, self._dir, self._end = np.zeros(3), np.zeros(3), None  # the current line; its corner
        self._corners: list[np.ndarray] = []
        self._braking = False

    def start(self, position, velocity, acceleration, goal) -> None:
        """Head for ``goal`` (x, y, yaw) from this motion state (a pure leg's, or rest)."""
        self.position, self.velocity, self.acceleration = (np.asarray(v, float).copy()
                                                           for v in (position, velocity, acceleration))
        self.goal = np.asarray(goal, float).copy()
        self._braking, self.finished = False, False
        moving = self.velocity if np.any(self.velocity != 0) else self.acceleration
        if not np.any(moving != 0):
            self._corners = drive_corners(self.position, self.goal)
            self._next_leg()
            return
        u = moving / np.linalg.norm(moving)
        corners = drive_corners(self.position, self.goal)
        w = corners[0] - self.position
        dist = float(np.linalg.norm(w))
        if dist > 0 and np.linalg.norm(np.cross(u, w / dist)) < PARALLEL_TOL:
            self._line(u, corners[0], float(w @ u))  # the route goes on along this very line
            self._corners = corners[1:]
        else:  # stop on this line first, then the route from there
            self._line(u, None, None)
            self._corners = []
            self._braking = True

    def brake(self) -> None:
        """Stop along the current line as fast as the limits allow; the stop becomes the goal."""
        if self.finished:
            return
        self._corners, self._braking, self._end = [], True, None
        self.inp.control_interface = ControlInterface.Velocity
        self.inp.target_velocity, self.inp.target_acceleration = [0.0], [0.0]
        self.goal = None  # (set where it stops)

    def _line(self, u: np.ndarray, end: np.ndarray | None, s_end: float | None) -> None:
        self._origin, self._dir, self._end = self.position.copy(), u, end
        v, a, j = _line_limits(u, self.vmax, self.amax, self.jmax)
        inp = self.inp
        inp.current_position = [0.0]
        inp.current_velocity = [float(self.velocity @ u)]
        inp.current_acceleration = [float(self.acceleration @ u)]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
        inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
        if end is None:
            inp.control_interface = ControlInterface.Velocity
        else:
            inp.control_interface = ControlInterface.Position
            inp.target_position = [s_end]

    def _next_leg(self) -> None:
        while self._corners:
            end = self._corners.pop(0)
            w = end - self.position
            dist = float(np.linalg.norm(w))
            if dist > 0:
                self.velocity, self.acceleration = np.zeros(3), np.zeros(3)
                self._line(w / dist, end, dist)
                return
        self.finished = True
        self.velocity, self.acceleration = np.zeros(3), np.zeros(3)

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, bool]:
        """One control tick: (position, velocity, acceleration, jerk, Ruckig's calculation in us,
        whether it calculated anew). At rest it holds."""
        z = np.zeros(3)
        if self.finished:
            return self.position.copy(), z, z.copy(), z.copy(), 0.0, False
        result = self.otg.update(self.inp, self.out)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"Ruckig update failed on the base's leg: {result}")
        o, u = self.out, self._dir
        s = o.new_position[0]
        pos, vel, acc, jerk = self._origin + s * u, o.new_velocity[0] * u, o.new_acceleration[0] * u, o.new_jerk[0] * u
        calc = (float(o.calculation_duration), bool(o.new_calculation))
        o.pass_to_input(self.inp)
        if result == Result.Finished:
            if self._end is not None:
                pos = self._end.copy()  # (exactly the corner: the next leg starts there)
            vel, acc = z, z.copy()
            self.position, self.velocity, self.acceleration = pos, vel, acc
            if self._braking and self.goal is not None:  # stopped on the line: now the route from here
                self._braking = False
                self._corners = drive_corners(pos, self.goal)
            elif self._braking:
                self.goal, self._braking = pos.copy(), False
            self._next_leg()
        else:
            self.position, self.velocity, self.acceleration = pos, vel, acc
        return pos.copy(), vel.copy(), acc.copy(), jerk, *calc
