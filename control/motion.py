"""Jerk-limited, time-synchronised joint motion with Ruckig (base + torso + arm together).

Over the 11 controller dofs of :mod:`control.kinematics`:

* offline plans (``Ruckig.calculate``): :mod:`control.ruckig_plans`;
* :class:`OnlineTrajectory` -- the control loop: ``Ruckig.update`` once per control tick.
  From rest it follows straight joint-space segments to the target (Ruckig on the path
  parameter; the base, a differential drive, turns, drives and turns where it would otherwise
  move sideways: :mod:`control.base_drive`); :meth:`OnlineTrajectory.set_target` may be called
  at any tick (another cup, another affordance) and the motion continues from the current
  position, velocity and acceleration (torso and arm in Ruckig, the base on its own route), so
  position, velocity and acceleration stay continuous and the jerk stays bounded.

Every Ruckig input field is assigned as a whole list (element-wise assignment on the bound
vectors silently does nothing).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization, Trajectory

from control.base_drive import BASE_DOFS, BaseRoute, drive_corners
from control.kinematics import DOF_NAMES, TiagoKinematics

CONTROL_DT_S = 1.0 / 240.0
MOTOR_DOFS = slice(3, None)  # torso and arm: the dofs after the planar base (x, y, yaw)


@dataclasses.dataclass
class MotionLimits:
    """Per-dof kinematic limits, in the order of ``DOF_NAMES``."""

    min_position: np.ndarray
    max_position: np.ndarray
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray
    _bounds_cache: tuple | None = dataclasses.field(default=None, init=False, repr=False, compare=False)  # (see _bounds)

    @classmethod
    def from_kinematics(cls, kin: TiagoKinematics, velocity_margin: float = 1.0,
                        acceleration_margin: float = 1.0) -> MotionLimits:
        """The robot's limits; the torso and arm dofs (the URDF's joints, driven by motors) at
        ``velocity_margin`` / ``acceleration_margin`` of their hardware velocity / acceleration
        limits (the base, set kinematically, keeps the PMB2 controller's)."""
        for name, m in (("velocity_margin", velocity_margin), ("acceleration_margin", acceleration_margin)):
            if not 0.0 < m <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {m}")
        vel, acc = kin.max_velocity.copy(), kin.max_acceleration.copy()
        vel[MOTOR_DOFS] *= velocity_margin
        acc[MOTOR_DOFS] *= acceleration_margin
        return cls(kin.lower.copy(), kin.upper.copy(), vel, acc, kin.max_jerk.copy())

    @property
    def n_dof(self) -> int:
        return len(self.max_velocity)

    def subset(self, dofs: slice) -> MotionLimits:
        """The limits of some of the dofs (e.g. torso and arm, ``MOTOR_DOFS``)."""
        return MotionLimits(*(np.asarray(a, float)[dofs].copy() for a in (
            self.min_position, self.max_position, self.max_velocity, self.max_acceleration, self.max_jerk)))

    def violations(self, position, velocity, acceleration, jerk=None, tol: float = 1e-6) -> list[str]:
        """Names of the limits a state breaks (empty when within every limit)."""
        kinds = ("position", "velocity", "acceleration") + (("jerk",) if jerk is not None else ())
        lo, hi = self._bounds(tol, len(kinds))
        x = np.concatenate([np.asarray(v, float).ravel() for v in (position, velocity, acceleration, jerk)[:len(kinds)]])
        bad = (x < lo) | (x > hi)
        if not bad.any():  # (the common case, once per control tick: one vectorised test)
            return []
        n = len(bad) // len(kinds)
        return [f"{DOF_NAMES[i % n] if n == len(DOF_NAMES) else i % n}:{kinds[i // n]}" for i in np.flatnonzero(bad)]

    def _bounds(self, tol: float, n_kinds: int) -> tuple[np.ndarray, np.ndarray]:
        """The bounds :meth:`violations` tests, each limit widened by ``tol`` times max(|limit|, 1),
        for the first ``n_kinds`` of position, velocity, acceleration, jerk (concatenated);
        recomputed whenever a limit array changed."""
        arrays = (self.min_position, self.max_position, self.max_velocity, self.max_acceleration, self.max_jerk)
        key = (tol, n_kinds, *(np.asarray(a, float).tobytes() for a in arrays))
        cached = self._bounds_cache
        if cached is None or cached[0] != key:
            pairs = [(self.min_position, self.max_position), (-self.max_velocity, self.max_velocity),
                     (-self.max_acceleration, self.max_acceleration), (-self.max_jerk, self.max_jerk)][:n_kinds]
            widen = [tol * np.maximum(np.abs(upper), 1.0) for _, upper in pairs]
            bounds = (np.concatenate([lower - w for (lower, _), w in zip(pairs, widen)]),
                      np.concatenate([upper + w for (_, upper), w in zip(pairs, widen)]))
            cached = self._bounds_cache = (key, bounds)
        return cached[1]


def fill_input(inp: InputParameter, limits: MotionLimits, pos, vel, acc, target) -> None:
    n = limits.n_dof
    inp.current_position = [float(v) for v in pos]
    inp.current_velocity = [float(v) for v in vel]
    inp.current_acceleration = [float(v) for v in acc]
    inp.target_position = [float(v) for v in target]
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = [float(v) for v in limits.max_velocity]
    inp.max_acceleration = [float(v) for v in limits.max_acceleration]
    inp.max_jerk = [float(v) for v in limits.max_jerk]
    inp.min_position = [float(v) for v in limits.min_position]
    inp.max_position = [float(v) for v in limits.max_position]
    # phase synchronisation where Ruckig manages it (it silently falls back to time
    # synchronisation in ~10 % of rest-to-rest moves; OnlineTrajectory therefore plans straight
    # segments on the path parameter, see there)
    inp.synchronization = Synchronization.Phase


class PlanningError(RuntimeError):
    """Ruckig refused the input (e.g. a target outside the position limits)."""


def check_target(limits: MotionLimits, target) -> np.ndarray:
    target = np.asarray(target, dtype=float)
    if target.shape != (limits.n_dof,):
        raise ValueError(f"target must have shape ({limits.n_dof},), got {target.shape}")
    bad = (target < limits.min_position) | (target > limits.max_position)
    if np.any(bad):
        names = [DOF_NAMES[i] for i in np.flatnonzero(bad)] if limits.n_dof == len(DOF_NAMES) else list(np.flatnonzero(bad))
        raise PlanningError(f"target outside the position limits for {names}")
    return target


RANGE_MARGIN = 1e-12  # rad / m: how close a closed-form range may come to a limit (beyond the test's own tolerance) before the trajectory is sampled


def position_ranges(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Each dof's smallest and largest position over ``traj`` (a single-section Ruckig
    trajectory), from its pieces in closed form: the brake phases, the seven constant-jerk
    phases and the constant-acceleration rest up to the trajectory's end, each a cubic whose
    extremes lie at its ends or where its velocity (a quadratic) is zero. Every position
    ``traj.at_time`` gives lies in this range (up to rounding, ~1e-15)."""
    rows = []
    for q in traj.profiles[0]:  # per dof, its 10 pieces' durations, start states and jerks
        b = q.brake
        rows.append([*b.t, *q.t, max(traj.duration - b.duration - sum(q.t), 0.0),  # (the rest)
                     *b.p, *q.p, *b.v, *q.v, *b.a, *q.a, *b.j, *q.j, 0.0])
    m = np.array(rows)
    T, P0, V0, A0, J = m[:, :10], m[:, 10:20], m[:, 20:30], m[:, 30:40], m[:, 40:50]
    # where the velocity is zero inside a piece: J/2 s^2 + A0 s + V0 = 0 (A0 s + V0 = 0 when J = 0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # (inf / NaN roots are dropped below)
        disc = A0 * A0 - 2.0 * J * V0
        sq = np.sqrt(disc)  # (NaN where negative: no root)
        quad = J != 0
        s = np.stack([T, np.where(quad, (-A0 + sq) / J, -V0 / A0), np.where(quad, (-A0 - sq) / J, np.nan)])
    s[1:][~((s[1:] > 0) & (s[1:] < T))] = 0.0  # roots outside the piece (or none): its start instead
    x = P0 + s * (V0 + s * (A0 / 2 + s * J / 6))  # (3, dofs, 10): each piece's end and velocity roots
    return np.minimum(x.min(axis=(0, 2)), P0.min(axis=1)), np.maximum(x.max(axis=(0, 2)), P0.max(axis=1))


def position_limit_violations(limits: MotionLimits, traj: Trajectory, tol: float = 1e-9,
                               sample: bool = True) -> list[int]:
    """Dofs that leave their position limits anywhere on the trajectory (Ruckig's position
    extrema, and with ``sample`` samples every 2 ms: the extrema of unsynchronised re-plans
    from a moving start were seen to miss the sampled minimum by ~2 cm)."""
    lo, hi = limits.min_position - tol, limits.max_position + tol
    bad = {i for i, e in enumerate(traj.position_extrema) if e.min < lo[i] or e.max > hi[i]}
    if sample and len(traj.profiles) == 1:
        # a sample can only leave the limits where the closed-form range comes within
        # RANGE_MARGIN of them: elsewhere the samples add nothing (the same dofs come out;
        # checked on random trajectories in tests/control/test_motion.py)
        r_lo, r_hi = position_ranges(traj)
        sample = bool(np.any((r_lo < lo + RANGE_MARGIN) | (r_hi > hi - RANGE_MARGIN)))
    if sample:  # (one array of all samples: the per-sample test was most of a re-target's cost)
        at = traj.at_time
        p = np.array([at(float(t))[0] for t in np.linspace(0.0, traj.duration, max(50, int(traj.duration / 0.002)))])
        bad |= set(np.flatnonzero(((p < lo) | (p > hi)).any(axis=0)).tolist())
    return sorted(bad)


@dataclasses.dataclass
class MotionSample:
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    finished: bool
    calculation_us: float
    new_calculation: bool


class OnlineTrajectory:
    """Ruckig's ``update`` loop: one jerk-limited step per control tick, re-targetable any time.

    * A target set while at rest is reached along **straight joint-space segments**: the corners
      of :func:`control.base_drive.drive_corners` (one segment unless the base would have to move
      sideways: then turn, drive, turn, the torso and arm on the last leg). On each, Ruckig plans
      the path parameter s in [0, 1] (one dof) with the tightest of the per-dof limits scaled by
      the segment (v_s = min_i v_i / |d_i|, likewise a, j), so every dof stays within its limits
      and the executed path is exactly the segments the collision checker validated.
      (Ruckig's own phase synchronisation falls back to time synchronisation -- curved paths,
      up to 0.15 rad off the segment -- in ~10 % of random rest-to-rest moves.)
    * A target set while moving is a re-target: torso and arm are handed to Ruckig together from
      the current position, velocity and acceleration (time-synchronised), so position, velocity
      and acceleration stay continuous and the jerk bounded; the base follows its own
      :class:`control.base_drive.BaseRoute` (on along its line, or braking along it and then
      turn, drive, turn), so it never moves sideways. (Limits of another size than the 11
      controller dofs have no base: every dof goes to Ruckig.)
    """

    def __init__(self, limits: MotionLimits, start_position, dt_s: float = CONTROL_DT_S):
        self.limits = limits
        self.dt_s = dt_s
        n = limits.n_dof
        self.has_base = n == len(DOF_NAMES)
        self._free = MOTOR_DOFS if self.has_base else slice(0, n)  # the dofs a re-target hands to Ruckig
        self._free_limits = limits.subset(self._free)
        m = self._free_limits.n_dof
        self.otg = Ruckig(m, dt_s)
        self.inp = InputParameter(m)
        self.out = OutputParameter(m)
        start = np.asarray(start_position, dtype=float)
        fill_input(self.inp, self._free_limits, start[self._free], np.zeros(m), np.zeros(m), start[self._free])
        self.base = BaseRoute(limits.max_velocity[BASE_DOFS], limits.max_acceleration[BASE_DOFS],
                              limits.max_jerk[BASE_DOFS], dt_s) if self.has_base else None
        self.otg_line = Ruckig(1, dt_s)
        self.inp_line = InputParameter(1)
        self.out_line = OutputParameter(1)
        self.position, self.velocity, self.acceleration = start.copy(), np.zeros(n), np.zeros(n)
        self.target = start.copy()
        self.finished = True
        self.mode = "line"
        self._seg_start = start.copy()
        self._seg_delta = np.zeros(n)
        self._legs: list[np.ndarray] = []  # line mode: the corners after the current segment's end
        self.n_segments = 1  # line mode: the straight segments the target is reached by (1: the direct one)
        self._free_done = True
        self._braking = False
        self.calculation_us: list[float] = []
        self.ops: list[tuple] | None = None  # a prediction's record of its set_target / brake calls
        self._rest_position, self._calls = start.copy(), []  # where it last rested, its calls since

    def set_target(self, target_position) -> None:
        """Change the goal; the next :meth:`step` re-plans from the current state."""
        self._record(("set_target", np.array(target_position, float)))
        self.target = check_target(self.limits, target_position).copy()
        self._braking = False
        if self.finished:
            self.mode = "line"
            self._legs = drive_corners(self.position, self.target) if self.has_base else [self.target]
            self.n_segments = len(self._legs)
            self.finished = not self._next_line()
            return
        self.mode = "free"
        self._retarget_free()
        if self.base is not None:
            b = BASE_DOFS
            self.base.start(self.position[b], self.velocity[b], self.acceleration[b], self.target[b])
        self.finished = False

    def _next_line(self) -> bool:
        """Start the next straight segment from rest (False when none is left that moves)."""
        L = self.limits
        while self._legs:
            end = self._legs.pop(0)
            self._seg_start, self._seg_delta = self.position.copy(), end - self.position
            d = np.abs(self._seg_delta)
            moving = d > 1e-12
            if not np.any(moving):
                continue
            il = self.inp_line
            il.control_interface = ControlInterface.Position
            il.current_position, il.current_velocity, il.current_acceleration = [0.0], [0.0], [0.0]
            il.target_position, il.target_velocity, il.target_acceleration = [1.0], [0.0], [0.0]
            il.max_velocity = [float(np.min(L.max_velocity[moving] / d[moving]))]
            il.max_acceleration = [float(np.min(L.max_acceleration[moving] / d[moving]))]
            il.max_jerk = [float(np.min(L.max_jerk[moving] / d[moving]))]
            return True
        return False

    def _retarget_free(self) -> None:
        """Torso and arm (every dof without a base) to Ruckig from the current state."""
        f, fl = self._free, self._free_limits
        m = fl.n_dof
        self._free_done = False
        self.inp.control_interface = ControlInterface.Position
        self.inp.current_position = [float(v) for v in self.position[f]]
        self.inp.current_velocity = [float(v) for v in self.velocity[f]]
        self.inp.current_acceleration = [float(v) for v in self.acceleration[f]]
        self.inp.target_position = [float(v) for v in self.target[f]]
        self.inp.target_velocity = [0.0] * m
        self.inp.target_acceleration = [0.0] * m
        # as in plan(): a synchronised re-plan from a moving state may overshoot a position
        # limit (community Ruckig ignores them); such dofs brake unsynchronised instead
        self.inp.per_dof_synchronization = [Synchronization.Time] * m
        check = Trajectory(m)
        if self.otg.calculate(self.inp, check) in (Result.Working, Result.Finished):
            bad = position_limit_violations(fl, check)
            if bad:
                self.inp.per_dof_synchronization = [Synchronization.No if i in bad else Synchronization.Time
                                                    for i in range(m)]
                if self.otg.calculate(self.inp, check) in (Result.Working, Result.Finished) and \
                        position_limit_violations(fl, check):
                    names = [DOF_NAMES[f][i] if self.has_base else str(i) for i in bad]
                    raise PlanningError(f"re-target: the current motion cannot be stopped within the "
                                        f"position limits of {names}")

    def brake(self) -> bool:
        """Stop as fast as the limits allow; the stop becomes the target. On a straight segment
        (a target set at rest) the robot brakes along it, so it stays on the segment the collision
        checker validated; in a re-target torso and arm brake from their current velocity and
        acceleration and the base along its line (a short curve: preview it, see
        ``control.retreat``). False at rest."""
        self._record(("brake",))
        if self.finished:
            return False
        self._braking = True
        if self.mode == "line":
            self._legs = []
            self.inp_line.control_interface = ControlInterface.Velocity
            self.inp_line.target_velocity, self.inp_line.target_acceleration = [0.0], [0.0]
            return True
        m = self._free_limits.n_dof
        self.inp.control_interface = ControlInterface.Velocity
        self.inp.target_velocity, self.inp.target_acceleration = [0.0] * m, [0.0] * m
        if self.base is not None:
            self.base.brake()
        return True

    def copy_state(self) -> OnlineTrajectory:
        """A new loop in this one's motion state, heading for the same target: on straight segments
        the same segment state (it brakes where this one would), in a re-target a re-target from
        the same position, velocity and acceleration (e.g. to preview braking)."""
        other = OnlineTrajectory(self.limits, self.position, self.dt_s)
        if self.finished:
            return other
        if self.mode == "line":
            other.mode, other.finished, other.target = "line", False, self.target.copy()
            other._seg_start, other._seg_delta = self._seg_start.copy(), self._seg_delta.copy()
            other._legs, other.n_segments = [c.copy() for c in self._legs], self.n_segments
            for name in ("current_position", "current_velocity", "current_acceleration", "target_position",
                         "max_velocity", "max_acceleration", "max_jerk"):
                setattr(other.inp_line, name, list(getattr(self.inp_line, name)))
            other.velocity, other.acceleration = self.velocity.copy(), self.acceleration.copy()
            return other
        other.velocity, other.acceleration, other.finished = self.velocity.copy(), self.acceleration.copy(), False
        other.set_target(self.target)
        return other

    def step(self) -> MotionSample:
        n = self.limits.n_dof
        if self.finished:  # at rest: hold
            z = np.zeros(n)
            return MotionSample(self.position.copy(), z, z.copy(), z.copy(), True, 0.0, False)
        self._record(("steps", 1))
        if self.mode == "line":
            pos, vel, acc, jerk, calc_us, new_calc = self._step_line()
        else:
            pos, vel, acc, jerk, calc_us, new_calc = self._step_free()
        if new_calc:
            self.calculation_us.append(calc_us)
        if self.finished:
            if self._braking:  # where the brake stopped
                self.target, self._braking = pos.copy(), False
            pos, vel, acc = self.target.copy(), np.zeros(n), np.zeros(n)
        self.position, self.velocity, self.acceleration = pos, vel, acc
        return MotionSample(pos, vel, acc, jerk, self.finished, calc_us, new_calc)

    def predicted(self, n_steps: int) -> OnlineTrajectory:
        """This loop as it will be after ``n_steps`` more :meth:`step` calls with nothing changed: a
        copy to plan from, exactly in the state those steps give (it replays this loop's calls
        since it was last at rest: Ruckig computes the same from the same inputs). The copy records
        its own :meth:`set_target` and :meth:`brake` calls in ``ops``, to be replayed on this loop
        once it is there (from the same state they give the same motion)."""
        other = self._replayed()
        for _ in range(n_steps):
            if other.finished:
                break
            other.step()
        other.ops = []
        return other

    def steps_to_rest(self) -> int:
        """How many more :meth:`step` calls, with nothing changed, until this loop is at rest."""
        other, n = self._replayed(), 0
        while not other.finished:
            other.step()
            n += 1
        return n

    def _replayed(self) -> OnlineTrajectory:
        other = OnlineTrajectory(self.limits, self._rest_position, self.dt_s)
        for call in self._calls:
            if call[0] == "steps":
                for _ in range(call[1]):
                    other.step()
            else:
                getattr(other, call[0])(*call[1:])
        return other

    def _record(self, call: tuple) -> None:
        """This loop's calls since it was last at rest (what :meth:`predicted` replays)."""
        if self.ops is not None and call[0] != "steps":
            self.ops.append(call)
        if self.finished:
            self._rest_position, self._calls = self.position.copy(), []
        if call[0] == "steps" and self._calls and self._calls[-1][0] == "steps":
            self._calls[-1] = ("steps", self._calls[-1][1] + 1)
        else:
            self._calls.append(call)

    def _step_line(self) -> tuple:
        result = self.otg_line.update(self.inp_line, self.out_line)
        if result not in (Result.Working, Result.Finished):
            raise PlanningError(f"Ruckig update failed: {result}")
        o, d = self.out_line, self._seg_delta
        s, sd, sdd, sddd = o.new_position[0], o.new_velocity[0], o.new_acceleration[0], o.new_jerk[0]
        pos, vel, acc, jerk = self._seg_start + s * d, sd * d, sdd * d, sddd * d
        calc = (float(o.calculation_duration), bool(o.new_calculation))
        o.pass_to_input(self.inp_line)
        if result == Result.Finished:
            n = self.limits.n_dof
            if not self._braking:
                pos = self._seg_start + d  # (exactly the corner: the next segment starts there)
            vel, acc = np.zeros(n), np.zeros(n)
            self.position = pos
            self.finished = self._braking or not self._next_line()
            self.inp_line.control_interface = ControlInterface.Position
        return pos, vel, acc, jerk, *calc

    def _step_free(self) -> tuple:
        n, f = self.limits.n_dof, self._free
        pos, vel, acc, jerk = self.position.copy(), np.zeros(n), np.zeros(n), np.zeros(n)
        calc_us, new_calc = 0.0, False
        if not self._free_done:
            result = self.otg.update(self.inp, self.out)
            if result not in (Result.Working, Result.Finished):
                raise PlanningError(f"Ruckig update failed: {result}")
            o = self.out
            pos[f], vel[f], acc[f], jerk[f] = o.new_position, o.new_velocity, o.new_acceleration, o.new_jerk
            calc_us, new_calc = float(o.calculation_duration), bool(o.new_calculation)
            o.pass_to_input(self.inp)
            self._free_done = result == Result.Finished
            if self._free_done:
                vel[f], acc[f] = 0.0, 0.0
                if not self._braking:
                    pos[f] = self.target[f]
                self.inp.control_interface = ControlInterface.Position
        if self.base is not None:
            b = BASE_DOFS
            pos[b], vel[b], acc[b], jerk[b], base_us, base_new = self.base.step()
            calc_us, new_calc = calc_us + base_us, new_calc or base_new
            if self.base.finished and not self._braking:
                pos[b] = self.target[b]
        self.finished = self._free_done and (self.base is None or self.base.finished)
        return pos, vel, acc, jerk, calc_us, new_calc

    def run_to_end(self, max_steps: int = 100_000) -> list[MotionSample]:
        samples = []
        for _ in range(max_steps):
            s = self.step()
            samples.append(s)
            if s.finished:
                break
        return samples


def blend_due(traj: OnlineTrajectory, blend_rad: float) -> bool:
    """True when a moving trajectory is within ``blend_rad`` (max-abs over dofs) of its target:
    the moment to hand it the next via target so that it passes the via without stopping."""
    return bool(blend_rad > 0 and not traj.finished
                and np.max(np.abs(traj.target - traj.position)) < blend_rad)
