"""The way back: a robot whose hand is beside the wrong cup brakes and backs out along the way it
came (``PickSession.trail``), each leg re-checked, to where the goal's rest plan joins at a
standstill (``control.session.PickSession._retreat_to_rest_plan``)."""

from __future__ import annotations

import numpy as np

from control.motion import CONTROL_DT_S, OnlineTrajectory
from control.pick_plan import PickPlan

RETREAT_CLEARANCE_M = 0.005  # a leg of the way back re-checked against everything but the cup it came from
# ... and against the robot's own body, without the checker's self slack (1 cm, more than these 5 mm)


def braking(traj: OnlineTrajectory, checker) -> tuple[np.ndarray | None, bool]:
    """(where the robot will stop, whether to brake for that). On a straight segment it brakes
    along it (None: the stop lies on that segment, ahead of the trail's last point); in a
    re-target every dof brakes if that short curve, previewed, stays clear (that stop), else
    the motion runs on to its target, as it was previewed when planned (that target). A target
    reached by several straight segments (the base's turn, drive and turn) stops where a copy of
    that segment state brakes: the stop may lie on another leg than the trail's last point."""
    if traj.mode == "line" and traj.n_segments == 1:
        return None, True
    preview = traj.copy_state()
    preview.brake()
    if traj.mode == "line":
        preview.run_to_end()
        return preview.position.copy(), True
    checker.set_target(None)  # (the brake's curve keeps clear of every cup, the one it headed for too)
    for k, s in enumerate(preview.run_to_end(int(10 / CONTROL_DT_S))):
        if k % 3 == 0 and checker.clearance(s.position, query_m=0.05, self_slack_m=0.0) < RETREAT_CLEARANCE_M:
            return traj.target.copy(), False
    return preview.target.copy(), True


def retreat_legs(goals, checker, trail: list, sp: PickPlan, stop: np.ndarray | None
                 ) -> tuple[tuple[list[np.ndarray], PickPlan] | None, str]:
    """The way back from ``stop`` (None: where the current straight segment brakes to, ahead
    of the trail's last point on that segment) as points to stop at: the trail walked back
    to the latest point from which ``sp`` can be joined at a standstill (at the latest the
    session's start), shortcut where a straight leg is clear; and that join. (None, why) if
    there is none. ``goals``: the session's ``control.goals.GoalPlanner``."""
    k, joined = len(trail) - 1, None
    while k >= 0:
        joined = goals.join(sp, trail[k][0], None, None, max_options=1)
        if joined is not None:
            break
        k -= 1
    if joined is None:
        return None, "no way back to the rest plan (the session's start does not join it)"
    back = [pos for pos, _ in trail[k:]][::-1]  # newest first, ending at the junction
    if stop is None:
        path, why = shortcut(checker, back, cup=trail[-1][1])
        return ((path, joined) if path is not None else None), why
    at_stop = goals.join(sp, stop, None, None, max_options=1)
    if at_stop is not None:
        return ([], at_stop), ""
    path, why = shortcut(checker, [stop, *back], cup=trail[-1][1])
    return ((path[1:], joined) if path is not None else None), why


def shortcut(checker, polyline: list[np.ndarray], cup: int | None) -> tuple[list[np.ndarray] | None, str]:
    """``polyline`` (the way the robot came, reversed) with the corners a clear straight leg
    can skip dropped; each leg kept clear of everything but ``cup`` (the cup the hand was
    heading for) by ``RETREAT_CLEARANCE_M``. (None, why) if a leg of the trail itself is not clear."""

    def clear(a, b, retraced: bool) -> bool:
        # a leg that retraces the trail may pass the cup it came from as close as it came; a
        # shortcut across the trail keeps clear of that cup too (one cut through it: seed 200 trial 1)
        checker.set_target(cup)
        checker.target_slack_m = 0.0
        return checker.segment_free(a, b, RETREAT_CLEARANCE_M, with_target=not retraced, self_slack_m=0.0)

    out, i = [polyline[0]], 0
    while i < len(polyline) - 1:
        j = next(j for j in range(len(polyline) - 1, i, -1)
                 if j == i + 1 or clear(polyline[i], polyline[j], retraced=False))
        if j == i + 1 and not clear(polyline[i], polyline[j], retraced=True):
            return None, f"no way back: the trail's leg {i} comes within {RETREAT_CLEARANCE_M * 1e3:.0f} mm of an obstacle"
        out.append(polyline[j])
        i = j
    return out, ""
