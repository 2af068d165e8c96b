import numpy as np
import pytest

from control.grasps import GraspConfig, GraspError, grasp_candidates, handle_grasp, wrap_grasp
from control.perception import estimate_cups, estimation_errors, fit_vertical_circle
from sim.scene import SceneConfig, TableScene


@pytest.fixture(scope="module")
def scene_obs():
    scene = TableScene(SceneConfig(n_cups=3))
    obs = scene.reset(3)
    yield scene, obs
    scene.close()


def test_circle_fit_recovers_an_arc():
    a = np.linspace(-1.0, 1.2, 40)
    xy = np.stack([0.3 + 0.04 * np.cos(a), -0.1 + 0.04 * np.sin(a)], axis=1)
    c, r = fit_vertical_circle(xy)
    np.testing.assert_allclose(c, [0.3, -0.1], atol=1e-9)
    assert abs(r - 0.04) < 1e-9


def test_perceived_cups_close_to_ground_truth(scene_obs):
    scene, obs = scene_obs
    est = estimate_cups(obs)
    errs = estimation_errors(est, scene.cups)
    assert all(e["seen"] for e in errs)
    for e in errs:
        assert e["position_xy_error_m"] < 0.01
        assert abs(e["radius_error_m"]) < 0.006
        assert abs(e["height_error_m"]) < 0.01
        if e["has_handle"]:
            assert e["handle_position_error_m"] < 0.03
            assert e["handle_yaw_error_rad"] < 0.35


def test_perception_uses_only_the_observation(scene_obs):
    scene, obs = scene_obs
    est = estimate_cups(obs)
    blank = dict(obs, affordance=np.zeros_like(obs["affordance"]))  # nothing labelled: nothing found
    assert all(e is None for e in estimate_cups(blank))
    moved = dict(obs, depth_m=obs["depth_m"] * 1.1)  # depth drives the 3-D estimate
    est2 = estimate_cups(moved)
    assert any(np.linalg.norm(a.position_m - b.position_m) > 0.02 for a, b in zip(est, est2))


def test_grasp_frames(scene_obs):
    _, obs = scene_obs
    cup = estimate_cups(obs)[0]
    cfg = GraspConfig()
    g = wrap_grasp(cup, 0.3, cfg)
    R, t = g.grasp_pose.rotation, g.grasp_pose.translation
    np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-12)  # fingers curl about the vertical
    to_axis = cup.position_m[:2] - t[:2]
    # the palm (hand y) faces the cup axis; the frame stands radius + gap off the axis (plus the x offset)
    assert np.dot(R[:2, 1], to_axis / np.linalg.norm(to_axis)) > 0.95
    assert abs(np.dot(to_axis, R[:2, 1]) - (cup.radius_m + cfg.wrap_palm_gap_m)) < 1e-9
    assert t[2] - cup.table_z_m >= cfg.hand_low_extent_m + cfg.table_clearance_m - 1e-12
    # pre-grasp backs off along the approach, lift raises by lift_height_m
    d = g.grasp_pose.translation - g.pregrasp_pose.translation
    assert np.dot(d[:2], g.approach_dir[:2]) == pytest.approx(cfg.pregrasp_distance_m)
    assert g.lift_pose.translation[2] - t[2] == pytest.approx(cfg.lift_height_m)


def test_handle_grasp_needs_a_handle_and_contain_is_never_grasped(scene_obs):
    _, obs = scene_obs
    cup = estimate_cups(obs)[0]
    with pytest.raises(GraspError):
        grasp_candidates(cup, "contain", np.zeros(2))
    no_handle = type(cup)(**{**cup.__dict__, "has_handle": False, "handle_center_m": None, "handle_yaw_rad": None})
    with pytest.raises(GraspError, match="no handle"):
        handle_grasp(no_handle)
