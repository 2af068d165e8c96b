"""First grasps that hold: the pickup trials that needed a regrasp in every mode.

* seed 200 trial 1 / seed 300 trial 0 (handle): the perceived handle lay ~4 mm too close to the
  wall (the seen points are the tube's side, not its outer line); at a hook turned 0.6-0.9 rad
  that put the bar nearer the finger roots and the index tip closed past it onto the wall. The
  estimate is now unbiased and the hook places the bar where it really was at yaw offset 0
  (``GraspConfig.handle_bar_in_hand_m`` y 0.02 -> 0.016).
* seed 400 trial 2 (wrap, handle hidden behind the cup): every reachable wrap has part of the
  hidden-handle cone in the way; the first one tried pointed its fingers straight behind the
  cup, where the handle most likely is, and closed on it.

The scenes are those trials' (their scene config and seed), seen with ground-truth masks:
without the fixes 400-2 regrasps and 200-1 lifts nothing.
"""

import numpy as np
import pytest

from control.executor import PickExecutor
from control.grasps import grasp_candidates, handle_in_the_way, handle_in_the_way_share, wrap_grasp
from control.perception import CupEstimate, estimate_cups
from sim.scene import SceneConfig, TableScene


def test_perceived_handle_centre_is_not_biased_toward_the_wall():
    errors = []
    with TableScene(SceneConfig(n_cups=2)) as scene:
        for seed in range(1000, 1012):
            for est in estimate_cups(scene.reset(seed)):
                if est is None or not est.has_handle:
                    continue
                cup = min(scene.cups, key=lambda c: np.linalg.norm(c.position_m[:2] - est.position_m[:2]))
                true_r = cup.radius_m + cup.handle_reach_m - cup.handle_tube_m  # axis to the tube's centre line
                errors.append(float(np.linalg.norm(est.handle_center_m[:2] - est.position_m[:2])) - true_r)
    assert len(errors) >= 10
    assert abs(np.median(errors)) < 0.002, np.round(np.array(errors) * 1000, 1)  # was -3.6 mm


def _hidden_handle_cup() -> CupEstimate:
    return CupEstimate(index=0, position_m=np.array([0.65, 0.0, 0.80]), radius_m=0.04, height_m=0.095,
                       table_z_m=0.80, n_body_points=200, has_handle=False)


def test_share_of_the_hidden_handle_cone_in_the_way():
    cup, robot = _hidden_handle_cup(), np.zeros(2)
    frontal = wrap_grasp(cup, 0.0)  # palm toward the robot's side, fingers to the right, handle beyond
    from_right = wrap_grasp(cup, np.pi / 2)  # fingers pointing straight behind the cup
    assert handle_in_the_way_share(cup, frontal, robot) == 0.0 and not handle_in_the_way(cup, frontal, robot)
    assert handle_in_the_way_share(cup, from_right, robot) > 0.8
    # a seen handle: 0 or 1, as handle_in_the_way
    seen = CupEstimate(**{**cup.__dict__, "has_handle": True, "handle_yaw_rad": 0.0,
                          "handle_center_m": np.array([0.705, 0.0, 0.85])})
    for g in (frontal, from_right, wrap_grasp(cup, -np.pi / 2)):
        assert handle_in_the_way_share(seen, g, robot) == float(handle_in_the_way(seen, g, robot))


def test_wraps_with_the_hidden_handle_in_the_way_come_least_in_the_way_first():
    cup, robot = _hidden_handle_cup(), np.zeros(2)
    cands = grasp_candidates(cup, "wrap", robot)
    in_way = [g for g in cands if handle_in_the_way(cup, g, robot)]
    assert in_way and len(in_way) < len(cands)
    assert cands[:len(cands) - len(in_way)] == [g for g in cands if not handle_in_the_way(cup, g, robot)]
    shares = [handle_in_the_way_share(cup, g, robot) for g in in_way]
    assert shares == sorted(shares) and shares[0] < shares[-1]


@pytest.mark.parametrize("n_cups, scene_seed, cup, affordance", [
    (2, 1279384390, 0, "wrap"),  # seed 400 trial 2: hidden handle behind the cup
    (3, 113524992, 2, "handle"),  # seed 200 trial 1: inverted hook turned -0.6 rad
])
def test_regrasp_trials_hold_at_the_first_grasp(n_cups, scene_seed, cup, affordance):
    with TableScene(SceneConfig(n_cups=n_cups)) as scene:
        scene.reset(scene_seed)
        r = PickExecutor(scene).run(cup, affordance)
    assert r["success"], r["message"]
    assert r["regrasps"] == 0
    assert r["limit_violations"] == 0 and r["collisions"] == 0
