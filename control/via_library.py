"""The planner's via-chain experience: the chains of collision-free reach paths it tries first.

The reach planner (:class:`control.reach.ReachPlanner`) tries, in order, the direct joint
segment, a via above the pre-grasp, *remembered via chains* (re-checked against the current
scene, their base replaced by the goal's), and only then RRT-Connect. From TIAGo's tucked arm
the first two rarely work, so a planner without experience runs RRT-Connect for most picks
(1-10 s of wall time each, and a new, random-looking path every time). The package ships the
experience instead -- in the spirit of experience-based planners such as OMPL's
Lightning/Thunder frameworks: the via chains RRT-Connect found for picks from the tucked arm
in scenes that are never used for evaluation (``python -m control.experience`` rebuilds it).
Every chain is collision-checked for the scene at hand before it is used, so experience only
changes which valid path is found first and how fast.

A :class:`ViaLibrary` is an object that a planner is given (one per executor, fresh from the
shipped file unless passed in): nothing is shared between planners unless the caller shares
it, so an episode's or a test's result never depends on what ran before it.

File format (JSON, ``via_experience.json`` beside this module)::

    {"format": "teleop-intent/via-experience/1",
     "joint_names": ["torso_lift_joint", "arm_1_joint", ..., "arm_7_joint"],
     "chains": [[[q_torso, q_arm1, ..., q_arm7], ...], ...],   # one list of configurations per chain
     "provenance": {...}}                                    # how it was built
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from control.kinematics import ARM_JOINT_NAMES, N_DOF

FORMAT = "teleop-intent/via-experience/1"
EXPERIENCE_FILE = Path(__file__).with_name("via_experience.json")
MAX_CHAINS = 64
MAX_CHAIN_LENGTH = 16


class ExperienceError(ValueError):
    """A via-experience file that is not one."""


def load_experience(path: str | Path = EXPERIENCE_FILE) -> list[list[np.ndarray]]:
    """The chains of an experience file as full dof vectors (base x, y, yaw = 0: the
    planner puts the goal's base in). Validated; raises :class:`ExperienceError`."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except OSError as exc:
        raise ExperienceError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise ExperienceError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ExperienceError(f"{path}: not a via-experience file (format must be {FORMAT!r})")
    if raw.get("joint_names") != list(ARM_JOINT_NAMES):
        raise ExperienceError(f"{path}: joint_names must be {list(ARM_JOINT_NAMES)}, got {raw.get('joint_names')}")
    chains = raw.get("chains")
    if not isinstance(chains, list) or len(chains) > MAX_CHAINS:
        raise ExperienceError(f"{path}: 'chains' must be a list of at most {MAX_CHAINS} chains")
    out = []
    n = len(ARM_JOINT_NAMES)
    for k, chain in enumerate(chains):
        if not isinstance(chain, list) or not 1 <= len(chain) <= MAX_CHAIN_LENGTH:
            raise ExperienceError(f"{path}: chain {k} must hold 1-{MAX_CHAIN_LENGTH} configurations")
        configs = []
        for q in chain:
            if (not isinstance(q, list) or len(q) != n
                    or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in q)):
                raise ExperienceError(f"{path}: chain {k} has a configuration that is not {n} finite numbers")
            d = np.zeros(N_DOF)
            d[3:] = q
            configs.append(d)
        out.append(configs)
    return out


def save_experience(chains: list[list[np.ndarray]], path: str | Path, provenance: dict) -> None:
    data = {"format": FORMAT, "joint_names": list(ARM_JOINT_NAMES),
            "chains": [[[round(float(v), 5) for v in np.asarray(d)[3:]] for d in chain] for chain in chains],
            "provenance": provenance}
    Path(path).write_text(json.dumps(data, indent=1) + "\n")


def shipped_experience() -> list[list[np.ndarray]]:
    """The package's experience (empty if the file is absent, e.g. while rebuilding it)."""
    if not EXPERIENCE_FILE.is_file():
        return []
    return load_experience(EXPERIENCE_FILE)


class ViaLibrary:
    """Via chains a planner tries before RRT-Connect: the given experience, then the chains of
    the planner's own RRT paths, most recent first, at most ``size`` of those."""

    def __init__(self, chains: list[list[np.ndarray]] | None = None, size: int = 24):
        self.chains = [[np.asarray(v, float).copy() for v in chain] for chain in (chains or [])]
        self.size = size

    @classmethod
    def shipped(cls, size: int = 24) -> ViaLibrary:
        return cls(shipped_experience(), size)

    def remember(self, via: list[np.ndarray]) -> None:
        """A new RRT path's vias, tried first from now on (the oldest beyond ``size`` dropped)."""
        self.chains.insert(0, [np.asarray(v, float).copy() for v in via])
        del self.chains[self.size:]

    def snapshot(self) -> list[list[np.ndarray]]:
        """A copy of the chains (:meth:`restore` puts it back)."""
        return [[v.copy() for v in chain] for chain in self.chains]

    def restore(self, snapshot: list[list[np.ndarray]]) -> None:
        self.chains = [[np.asarray(v, float).copy() for v in chain] for chain in snapshot]
