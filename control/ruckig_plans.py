"""Offline Ruckig plans over the controller dofs (:mod:`control.motion`'s limits): one
time-optimal trajectory from a start state to a target at rest (:func:`plan`), a lower bound on
any motion's duration (:func:`min_duration_s`), consecutive segments (:func:`plan_chain`).
Ruckig's intermediate waypoints are not used (in the free version they call a cloud service and
fail offline). These plan all dofs together, the base as a holonomic joint: they time and rank
candidate paths leg by leg (the legs :func:`control.base_drive.drive_legs` gives), while the
robot itself runs :class:`control.motion.OnlineTrajectory`."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from control.kinematics import DOF_NAMES
from control.motion import MotionLimits, PlanningError, check_target, fill_input, position_limit_violations


@dataclasses.dataclass
class PlannedTrajectory:
    trajectory: Trajectory
    duration_s: float
    plan_time_us: float

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) at time ``t_s`` (clamped to the duration)."""
        p, v, a = self.trajectory.at_time(float(np.clip(t_s, 0.0, self.duration_s)))
        return np.array(p), np.array(v), np.array(a)


def plan(limits: MotionLimits, start_position, target_position, start_velocity=None,
         start_acceleration=None) -> PlannedTrajectory:
    """Time-optimal, time-synchronised, jerk-limited trajectory to ``target_position`` (at rest).

    Ruckig's community version ignores position limits. From a moving start, time
    synchronisation can stretch a dof's profile so that it overshoots past its limit (seen:
    arm_4 started 0.55 rad inside its lower limit, moving toward it at 0.47 rad/s, with its
    target near the limit). The plan's exact position extrema are therefore checked; dofs
    that leave their limits are re-planned without synchronisation (each then brakes as early
    as its own limits allow), and a start state that cannot be stopped within the limits at
    all raises :class:`PlanningError`.
    """
    n = limits.n_dof
    target = check_target(limits, target_position)
    vel = np.zeros(n) if start_velocity is None else start_velocity
    acc = np.zeros(n) if start_acceleration is None else start_acceleration
    otg = Ruckig(n)
    inp = InputParameter(n)
    fill_input(inp, limits, start_position, vel, acc, target)
    traj = Trajectory(n)
    t0 = time.perf_counter()
    result = otg.calculate(inp, traj)
    dt_us = (time.perf_counter() - t0) * 1e6
    if result in (Result.Working, Result.Finished):
        # (from rest, the time-synchronised profiles were never seen to leave the extrema:
        # sampling them cost ~4 ms per plan, most of the ranking of candidate paths)
        moving = bool(np.any(np.abs(vel) > 0) or np.any(np.abs(acc) > 0))
        bad = position_limit_violations(limits, traj, sample=moving)
        if bad:
            inp.per_dof_synchronization = [Synchronization.No if i in bad else Synchronization.Time for i in range(n)]
            result = otg.calculate(inp, traj)
            if result in (Result.Working, Result.Finished) and position_limit_violations(limits, traj):
                names = [DOF_NAMES[i] if n == len(DOF_NAMES) else str(i) for i in position_limit_violations(limits, traj)]
                raise PlanningError(f"the start state cannot be stopped within the position limits of {names}")
    if result not in (Result.Working, Result.Finished):
        raise PlanningError(f"Ruckig failed: {result}")
    return PlannedTrajectory(traj, float(traj.duration), dt_us)


def min_duration_s(limits: MotionLimits, start_position, target_position, start_velocity=None,
                   start_acceleration=None) -> float:
    """A lower bound on how long any motion within ``limits`` takes from the start state to the
    target at rest, whatever its path (vias, blends, re-targets): the slowest dof's own
    time-optimal duration (Ruckig's ``independent_min_durations``, before synchronisation)."""
    n = limits.n_dof
    vel = np.zeros(n) if start_velocity is None else start_velocity
    acc = np.zeros(n) if start_acceleration is None else start_acceleration
    inp = InputParameter(n)
    fill_input(inp, limits, start_position, vel, acc, target_position)
    traj = Trajectory(n)
    if Ruckig(n).calculate(inp, traj) not in (Result.Working, Result.Finished):
        return 0.0  # (no bound)
    return float(max(traj.independent_min_durations))


def plan_chain(limits: MotionLimits, start_position, targets) -> list[PlannedTrajectory]:
    """Consecutive segments through ``targets`` (each ends at rest; no Ruckig waypoints)."""
    out, pos = [], np.asarray(start_position, float)
    for target in targets:
        seg = plan(limits, pos, target)
        out.append(seg)
        pos = seg.sample(seg.duration_s)[0]
    return out
