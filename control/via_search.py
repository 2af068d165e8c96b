"""The via library searched lazily, best first: which remembered chain a reach takes, asking few questions.

Every way a remembered chain can serve a reach -- start -> the chain's corners up to corner j ->
pre-grasp, as remembered or with the torso straightened (:func:`control.paths.straighten_dof`) -- is a
*candidate*. Each candidate's stop-at-every-corner duration has a lower bound that costs no
clearance query (:func:`stop_duration_bound_s`: per segment its slowest dof's own time-optimal
rest-to-rest motion). Candidates are checked in the order of that bound, all their unknown
segments together coarse to fine (most blocked candidates fail within a few queries), and the search
stops at the first clear candidate whose duration is within ``slack_s`` of the bound of every
candidate not yet checked: none of those could be more than ``slack_s`` faster stopping at its corners.
Before this, every chain was checked in full (about 3,000 queries a reach, ``docs/notes/issue-33-profile.md``).
"""

from __future__ import annotations

import numpy as np

from control.base_drive import drive_legs
from control.checker import ClearanceChecker, bisection_order
from control.kinematics import N_DOF
from control.motion import MotionLimits
from control.paths import greedy_shortcut, straighten_dof


def rest_to_rest_s(distance: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Time-optimal duration of a jerk-limited rest-to-rest motion of each dof over ``distance``
    (elementwise; the limits broadcast): what Ruckig's ``independent_min_durations`` gives from rest."""
    d = np.abs(distance)
    # velocity limit reached: with the acceleration limit (v >= a^2 / j) or without it
    acc_reached = v * j >= a * a
    t_cruise = np.where(acc_reached, v / a + a / j, 2.0 * np.sqrt(v / j))  # accelerate to v and back: time
    d_cruise = v * t_cruise  # ... and the distance it covers
    t_v = d / v + t_cruise
    # the peak velocity vp < v: with the acceleration limit reached (vp >= a^2 / j) or not
    # (with it: d = vp (vp / a + a / j); without: d = 2 vp sqrt(vp / j))
    vp_acc = 0.5 * (-(a * a / j) + np.sqrt((a * a / j) ** 2 + 4.0 * a * d))
    t_acc = 2.0 * (vp_acc / a + a / j)
    vp_jerk = np.cbrt((0.5 * d) ** 2 * j)
    t_jerk = 4.0 * np.sqrt(vp_jerk / j)
    t_short = np.where(vp_acc >= a * a / j, t_acc, t_jerk)
    return np.where(d >= d_cruise, t_v, t_short)


def stop_duration_bound_s(limits: MotionLimits, paths: list[list[np.ndarray]]) -> np.ndarray:
    """For each joint path, a lower bound on its execution stopping at every corner (what
    :meth:`control.reach.ReachPlanner.path_duration_s` computes with Ruckig): the sum over its
    segments of the slowest dof's own time-optimal duration. No Ruckig call: one array operation."""
    deltas = np.concatenate([np.diff(np.asarray(p, float), axis=0) for p in paths])
    seg = rest_to_rest_s(deltas, limits.max_velocity, limits.max_acceleration, limits.max_jerk).max(axis=1)
    starts = np.cumsum([0] + [len(p) - 1 for p in paths[:-1]])
    return np.add.reduceat(seg, starts)


class SegmentAnswers:
    """One reach search's answers to "does this straight segment clear ``m``" (keyed by its ends;
    the checker's answers depend on nothing asked before, so an answer never goes stale).
    Samples as :meth:`ClearanceChecker.segment_free` at ``resolution``: the same clearances."""

    def __init__(self, checker: ClearanceChecker, m: float, resolution: float = 0.06):
        self.checker, self.m, self.resolution = checker, m, resolution
        self.known: dict[tuple[bytes, bytes], bool] = {}
        self.clear_points: set[bytes] = set()  # configurations found clear of ``m``

    @staticmethod
    def key(a, b) -> tuple[bytes, bytes]:
        return np.asarray(a, float).tobytes(), np.asarray(b, float).tobytes()

    def free(self, a, b) -> bool:
        """One segment, checked in full (or answered from before)."""
        return self.all_free([(a, b)])

    def _legs(self, segments):
        """The straight segments executed: a segment whose base would move sideways is its turn,
        drive and turn (:func:`control.base_drive.drive_legs`, as ``ClearanceChecker.segment_free``
        checks it), unless its answer is known as a whole (e.g. the direct segment, blocked)."""
        for a, b in segments:
            a, b = np.asarray(a, float), np.asarray(b, float)
            if len(a) != N_DOF or self.key(a, b) in self.known:
                yield a, b
            else:
                yield from drive_legs(a, b)

    def all_free(self, segments) -> bool:
        """True if every segment clears; the unknown ones' samples taken together coarse to fine
        (both ends of each, then each one's midpoint, ...), so a blocked one is usually found
        after a few queries; the segment found blocked is remembered so, and all of them clear
        when every sample was."""
        todo, seen = [], set()
        for a, b in self._legs(segments):
            k = self.key(a, b)
            if k in seen:
                continue
            seen.add(k)
            if k in self.known:
                if not self.known[k]:
                    return False
                continue
            todo.append((np.asarray(a, float), np.asarray(b, float), k))
        orders = []
        for a, b, k in todo:
            n = max(2, int(np.ceil(np.max(np.abs(b - a)) / self.resolution)) + 1)
            orders.append([(a, b, k, i / (n - 1)) for i in bisection_order(n)])
        q = self.m + 0.01
        for rank in range(max((len(o) for o in orders), default=0)):
            for o in orders:
                if rank < len(o):
                    a, b, k, s = o[rank]
                    d = a if s == 0.0 else b if s == 1.0 else a + (b - a) * s  # (a corner: exactly it)
                    key = d.tobytes()
                    if key in self.clear_points:  # (a corner candidates share, asked once)
                        continue
                    if self.checker.clearance(d, query_m=q) < self.m:
                        self.known[k] = False
                        return False
                    self.clear_points.add(key)
        for _, _, k in todo:
            self.known[k] = True
        return True


def chain_candidates(start: np.ndarray, d_pre: np.ndarray, chains: list[list[np.ndarray]], torso_dof: int
                     ) -> list[list[np.ndarray]]:
    """Every path a remembered chain gives from ``start`` to ``d_pre``: through its corners up to
    each corner j (its base replaced by the goal's), as remembered and, where that changes it,
    with the torso straightened. In library order (chains, then j, remembered before straightened)."""
    out = []
    for chain in chains:
        corners = [np.concatenate([d_pre[:3], c[3:]]) for c in chain]
        for j in range(len(corners)):
            path = [start, *corners[:j + 1], d_pre]
            out.append(path)
            straight = straighten_dof(path, torso_dof)
            if not np.allclose(np.asarray(straight)[:, torso_dof], np.asarray(path)[:, torso_dof], atol=1e-4):
                out.append(straight)
    return out


def best_first_path(candidates: list[list[np.ndarray]], bounds: np.ndarray, answers: SegmentAnswers,
                    duration_s, slack_s: float) -> tuple[list[np.ndarray] | None, float, int]:
    """The path of the first clear candidate (in the order of ``bounds``, ties in the given order),
    its corners shortcut where the segment between them clears, that is within ``slack_s`` of the
    bound of every candidate not yet checked; of the clear ones checked until then, the fastest by
    ``duration_s(path)``. Returns (path, its duration, candidates checked); (None, inf, n) if none is clear."""
    order = np.argsort(bounds, kind="stable")
    best, best_s = None, np.inf
    for n, k in enumerate(order):
        if best is not None and best_s <= bounds[k] + slack_s:
            return best, best_s, n
        path = candidates[k]
        if not answers.all_free(zip(path[:-1], path[1:])):
            continue
        path = greedy_shortcut(path, answers.free)
        s = duration_s(path)
        if s < best_s:
            best, best_s = path, s
    return best, best_s, len(order)
