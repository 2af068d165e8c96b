"""Collision-free joint paths for the reach: RRT-Connect, shortcutting and straightening.

Pure functions over joint-space paths (lists of 11-dof configurations, :mod:`control.kinematics`'s
dofs); the caller supplies the collision check (``segment_free(a, b)``) and executes the path's
corners as chained Ruckig targets (:mod:`control.motion`)."""

from __future__ import annotations

import numpy as np


def rrt_connect(start, goal, segment_free, lower, upper, rng: np.random.Generator,
                max_iterations: int = 400, step: float = 0.4) -> list[np.ndarray] | None:
    """Bidirectional RRT (RRT-Connect) in joint space; ``segment_free(a, b)`` checks a straight
    segment. Returns the joint path start -> goal (shortcut), or ``None`` if none was found.

    The path's corners are executed as chained Ruckig targets (no Ruckig waypoints)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    if segment_free(start, goal):
        return [start, goal]
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    trees = (([start], [-1]), ([goal], [-1]))

    def nearest(tree, q):
        nodes = np.asarray(tree[0])
        return int(np.argmin(np.linalg.norm(nodes - q, axis=1)))

    def extend(tree, q):
        i = nearest(tree, q)
        a = tree[0][i]
        d = q - a
        n = np.linalg.norm(d)
        b = q if n <= step else a + d * (step / n)
        if not segment_free(a, b):
            return None
        tree[0].append(b)
        tree[1].append(i)
        return len(tree[0]) - 1

    def path_to_root(tree, i):
        out = []
        while i != -1:
            out.append(tree[0][i])
            i = tree[1][i]
        return out

    t_start, t_goal = trees
    for it in range(max_iterations):
        grow, other = (t_start, t_goal) if it % 2 == 0 else (t_goal, t_start)
        q = rng.uniform(lower, upper)
        ig = extend(grow, q)
        if ig is None:
            continue
        target = grow[0][ig]
        for _ in range(50):  # connect: greedy extension of the other tree towards the new node
            io = extend(other, target)
            if io is None:
                break
            if np.linalg.norm(other[0][io] - target) < 1e-9:
                i_s, i_g = (ig, io) if grow is t_start else (io, ig)
                path = path_to_root(t_start, i_s)[::-1] + path_to_root(t_goal, i_g)[1:]
                return shortcut(path, segment_free, rng)
    return None


def greedy_shortcut(path: list[np.ndarray], segment_free) -> list[np.ndarray]:
    """From each corner of a joint path, straight to the farthest corner it sees."""
    path = list(path)
    out, i = [path[0]], 0
    while i < len(path) - 1:
        for j in range(len(path) - 1, i, -1):
            if j == i + 1 or segment_free(path[i], path[j]):
                out.append(path[j])
                i = j
                break
    return out


def straighten_dof(path: list[np.ndarray], dof: int) -> list[np.ndarray]:
    """The same joint path with one dof moving monotonically from its start to its goal value,
    each corner's share in proportion to the other dofs' travel up to it.

    For the torso (0.07 m/s, by far the slowest dof): a via chain found in another scene keeps
    that scene's torso heights, and every 0.1 m down and up again costs ~1.5 s of reach. The
    result still has to be collision-checked by the caller."""
    return straighten_dofs(path, [dof])


def straighten_dofs(path: list[np.ndarray], dofs, fraction: float = 1.0) -> list[np.ndarray]:
    """The same joint path with the dofs ``dofs`` moved ``fraction`` of the way from their
    values at each corner toward a monotonic profile from their start to their goal values
    (each corner's share in proportion to the *other* dofs' travel up to it); the other dofs,
    the start and the goal are kept. ``fraction`` 1 is :func:`straighten_dof` for a group.

    Every corner's new value lies between its old one and the straight profile's, so between
    values the path already had or its ends: within the joint limits whenever the path is.
    The result still has to be collision-checked by the caller."""
    a = np.asarray(path, float)
    dofs = sorted({int(d) for d in dofs})
    others = np.delete(a, dofs, axis=1)
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(others, axis=0), axis=1))])
    share = travel / travel[-1] if travel[-1] > 1e-12 else np.linspace(0.0, 1.0, len(a))
    out = a.copy()
    straight = a[0, dofs] + share[:, None] * (a[-1, dofs] - a[0, dofs])
    out[:, dofs] = (1.0 - fraction) * a[:, dofs] + fraction * straight
    out[0], out[-1] = a[0], a[-1]
    return list(out)


def shortcut(path: list[np.ndarray], segment_free, rng: np.random.Generator, tries: int = 60) -> list[np.ndarray]:
    """Shorten a joint path: greedy (:func:`greedy_shortcut`), then random shortcutting
    (drop corners whose neighbours see each other)."""
    path = greedy_shortcut(path, segment_free)
    for _ in range(tries):
        if len(path) <= 2:
            break
        i, j = sorted(rng.choice(len(path), size=2, replace=False))
        if j - i < 2:
            continue
        if segment_free(path[i], path[j]):
            path = path[:i + 1] + path[j:]
    return path
