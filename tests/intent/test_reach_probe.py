"""scripts/reach_probe.py: the kinematic probe learns the target from a reach's early grip path,
and only from it (labels that do not follow the path stay near chance)."""

import importlib.util
import sys
from pathlib import Path

import numpy as np

from sim.user import ReachGoal, generate_reach, perceived_target_m, user_style

_spec = importlib.util.spec_from_file_location("reach_probe", Path(__file__).resolve().parents[2] / "scripts" / "reach_probe.py")
reach_probe = importlib.util.module_from_spec(_spec)
sys.modules["reach_probe"] = reach_probe  # (dataclasses look their module up)
_spec.loader.exec_module(reach_probe)


def _camera() -> np.ndarray:
    """A robot head camera 1.2 m up, looking along +x, 30 deg down (optical frame)."""
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    z = np.array([c, 0.0, -s])
    x = np.array([0.0, -1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = [0.0, 0.0, 1.2]
    return T


def _trials(n: int, seed: int, targets: list[int] | None = None) -> list[dict]:
    """Two cups, 0 to the robot's right (-y), 1 to its left; ana reaches for the target."""
    rng = np.random.default_rng(seed)
    style, T = user_style("ana"), _camera()
    out = []
    for k in range(n):
        cups = np.stack([rng.uniform(0.8, 1.0, 2), [-0.25, 0.25] + rng.uniform(-0.05, 0.05, 2), [0.75, 0.75]], 1)
        target = int(rng.integers(2)) if targets is None else targets[k]
        goal_world = cups[target] + [0, 0, 0.05]
        goal = ReachGoal(perceived_target_m(goal_world, T, style), "wrap", 0.08)
        grip = generate_reach(style, goal, rng, n_frames=16)["grip_center_m"]
        out.append({"grip_m": grip, "cups_m": cups, "world_T_camera": T, "target": target, "grasp": "wrap",
                    "style": style, "goal_world_m": goal_world})
    return out


def test_probe_reads_the_target_from_the_path_and_nothing_else():
    cfg = reach_probe.ProbeConfig(Path("unused"), [], steps=300)
    train = reach_probe.reach_paths(_trials(120, 0), cfg, None)
    test = reach_probe.reach_paths(_trials(60, 1), cfg, None)
    model = reach_probe.fit(train, 12, cfg)
    assert reach_probe.top1(model, test, 12) >= 0.9
    # the same paths with labels that ignore them: nothing to learn beyond chance
    rng = np.random.default_rng(2)
    shuffled = [(p, c, int(rng.integers(2))) for p, c, _ in train]
    test_shuffled = [(p, c, int(rng.integers(2))) for p, c, _ in test]
    assert reach_probe.top1(reach_probe.fit(shuffled, 12, cfg), test_shuffled, 12) <= 0.7


def test_resampled_reaches_go_to_the_recorded_target():
    trials = _trials(4, 3, targets=[0, 1, 0, 1])
    cfg = reach_probe.ProbeConfig(Path("unused"), [], people="population", resample=5)
    paths = reach_probe.reach_paths(trials, cfg, np.random.default_rng(0))
    assert len(paths) == 20 and [t for _, _, t in paths] == [t for t in (0, 1, 0, 1) for _ in range(5)]
    # the population's people differ, so do their paths; each heads for its scene's target:
    # every reach to the left cup ends up further left by frame 15 than every reach to the right one
    assert not np.allclose(paths[0][0], paths[1][0])
    left = [p[15, 1] for p, _, t in paths if t == 1]
    right = [p[15, 1] for p, _, t in paths if t == 0]
    assert min(left) > max(right) + 0.02
