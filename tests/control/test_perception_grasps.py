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


def _cup_with_handle(handle_yaw_rad: float):
    from control.perception import CupEstimate

    pos = np.array([0.65, 0.0, 0.80])
    u = np.array([np.cos(handle_yaw_rad), np.sin(handle_yaw_rad), 0.0])
    return CupEstimate(index=0, position_m=pos, radius_m=0.04, height_m=0.095, table_z_m=0.80, n_body_points=200,
                       has_handle=True, handle_center_m=pos + 0.06 * u + np.array([0, 0, 0.05]),
                       handle_yaw_rad=handle_yaw_rad)


@pytest.mark.parametrize("hook", ["upright", "inverted"])
@pytest.mark.parametrize("yaw_offset_rad", [0.0, 0.6, -1.2])
def test_handle_hook_frames(hook, yaw_offset_rad):
    cfg = GraspConfig(handle_hook=hook, handle_yaw_offset_rad=yaw_offset_rad)
    cup = _cup_with_handle(1.2)
    g = handle_grasp(cup, cfg)
    R, t = g.grasp_pose.rotation, g.grasp_pose.translation
    # fingers curl about the vertical: hand z up (thumb above) or down (thumb below)
    np.testing.assert_allclose(R[:, 2], [0, 0, 1 if hook == "upright" else -1], atol=1e-12)
    # the palm faces the cup from outside the handle (-handle direction), turned by the offset
    palm = 1.2 + np.pi + yaw_offset_rad
    np.testing.assert_allclose(R[:, 1], [np.cos(palm), np.sin(palm), 0.0], atol=1e-12)
    assert g.hook == hook and g.to_json()["hook"] == hook and g.yaw_offset_rad == yaw_offset_rad
    # the bar sits at handle_bar_in_hand_m in the hand's horizontal plane
    bar = R.T @ (cup.handle_center_m - t)
    np.testing.assert_allclose(bar[:2], cfg.handle_bar_in_hand_m, atol=1e-12)
    low = cfg.hand_low_extent_m if hook == "upright" else cfg.hand_high_extent_m  # little finger / thumb
    assert t[2] - cup.table_z_m >= low + cfg.table_clearance_m - 1e-12
    if hook == "inverted":  # the fingers (below the frame) reach down to the bar
        assert 0.0 < t[2] - cup.handle_center_m[2] < 0.085


def test_handle_hooks_have_opposite_chirality_and_the_wrist_side_comes_first():
    from control.grasps import forearm_toward_robot

    robot_xy = np.zeros(2)
    for yaw in np.radians([60.0, 90.0, 120.0, -60.0, -90.0, -120.0]):
        cup = _cup_with_handle(float(yaw))
        up, inv = (handle_grasp(cup, GraspConfig(handle_hook=h)) for h in ("upright", "inverted"))
        # same palm direction, fingers (hand x) the other way round: the wrist is on the other side
        np.testing.assert_allclose(up.grasp_pose.rotation[:, 0], -inv.grasp_pose.rotation[:, 0], atol=1e-12)
        to_robot = (robot_xy - cup.position_m[:2]) / np.linalg.norm(cup.position_m[:2])
        for g in (up, inv):
            assert forearm_toward_robot(cup, g.hook, robot_xy) == pytest.approx(-g.grasp_pose.rotation[:2, 0] @ to_robot)
        first = grasp_candidates(cup, "handle", robot_xy)[0]
        # a handle pointing to the robot's left (+y) puts the upright hook's wrist beyond the cup
        assert first.hook == ("inverted" if yaw > 0 else "upright")
        assert -first.grasp_pose.rotation[:2, 0] @ to_robot > 0.3


def test_handle_pixels_bled_beyond_the_cup_are_not_the_handle(scene_obs):
    """Handle-labelled pixels whose depth lies far behind the cup (a learned mask bleeding onto
    what is behind it) must not move the handle estimate (without the reach limit they move it
    ~17 cm here)."""
    from sim import labels

    scene, obs = scene_obs
    est = estimate_cups(obs)
    k = next(i for i, e in enumerate(est) if e is not None and e.has_handle)
    x0, y0, x1, y1 = obs["cup_bboxes_px"][k]
    aff, inst, depth = obs["affordance"].copy(), np.asarray(obs["cup_instance"]).copy(), obs["depth_m"].copy()
    body = (inst == k) & (aff == labels.WRAP_GRASP)
    bled = np.zeros(aff.shape, bool)
    bled[y0:y1 + 1, x0:x1 + 1] = aff[y0:y1 + 1, x0:x1 + 1] == labels.BACKGROUND
    assert bled.sum() >= 4
    depth[bled] = float(np.median(depth[body])) + 0.15  # something 15 cm behind the cup's front
    aff[bled], inst[bled] = labels.HANDLE_GRASP, k
    est2 = estimate_cups(dict(obs, affordance=aff, cup_instance=inst, depth_m=depth))[k]
    assert est2.has_handle
    assert np.linalg.norm(est2.handle_center_m - est[k].handle_center_m) < 0.01
